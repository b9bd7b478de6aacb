//! `nirf detect` and `nirf eval` as people run them: the coarse stage finds the camera of a
//! simulated phone scan, the baseline runs, and bad input gets errors that name the problem.

use std::path::Path;

use nirf_tof::bundle::BundleWriter;
use nirf_tof::{Encoding, FrameData, PhaseFrame, Pose, SensorSpec};

mod run_nirf;
use run_nirf::{nirf, text};

/// The names of the entries of `dir`, sorted.
fn sorted_names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// The names of the scan records under an eval's `out_dir/scans/`, sorted.
fn record_names(out_dir: &Path) -> Vec<String> {
    sorted_names(&out_dir.join("scans"))
}

fn simulate(dir: &Path, name: &str, seed: &str, cameras: &str, frames: &str) -> String {
    simulate_with(
        dir,
        name,
        &["--cameras", cameras, "--seed", seed, "--frames", frames],
    )
}

fn simulate_with(dir: &Path, name: &str, extra: &[&str]) -> String {
    let scan = dir.join(name);
    let s = scan.to_str().expect("utf-8").to_string();
    let mut args = vec![
        "simulate",
        "--preset",
        "axon40",
        "--no-noise-free",
        "--out",
        &s,
    ];
    args.extend_from_slice(extra);
    let out = nirf(&args);
    assert!(out.status.success(), "{}", text(&out));
    s
}

/// The distance between `a` and `b` in the plane of the truth's screen (depth along its
/// normal left out, as scoring does: ToF range is biased by millimetres).
fn on_screen(a: &serde_json::Value, b: &serde_json::Value, truth: &serde_json::Value) -> f64 {
    let v =
        |p: &serde_json::Value| -> [f64; 3] { [0, 1, 2].map(|k| p[k].as_f64().expect("number")) };
    let c: Vec<[f64; 3]> = (0..4)
        .map(|k| v(&truth["screen"]["corners_m"][k]))
        .collect();
    let e1 = [c[1][0] - c[0][0], c[1][1] - c[0][1], c[1][2] - c[0][2]];
    let e2 = [c[3][0] - c[0][0], c[3][1] - c[0][1], c[3][2] - c[0][2]];
    let n = [
        e1[1] * e2[2] - e1[2] * e2[1],
        e1[2] * e2[0] - e1[0] * e2[2],
        e1[0] * e2[1] - e1[1] * e2[0],
    ];
    let norm = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    let (pa, pb) = (v(a), v(b));
    let d = [pa[0] - pb[0], pa[1] - pb[1], pa[2] - pb[2]];
    let along = (d[0] * n[0] + d[1] * n[1] + d[2] * n[2]) / norm;
    let lateral = (0..3)
        .map(|k| (d[k] - along * n[k] / norm).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(along.abs() < 0.05, "{along} m off the screen's plane");
    lateral
}

/// How far the detection nearest to `camera` (a position) lies from it, metres.
fn nearest_detection(found: &serde_json::Value, camera: &serde_json::Value) -> f64 {
    found["cameras"]
        .as_array()
        .expect("a list of cameras")
        .iter()
        .map(|c| distance(&c["position_m"], camera))
        .fold(f64::INFINITY, f64::min)
}

fn distance(a: &serde_json::Value, b: &serde_json::Value) -> f64 {
    (0..3)
        .map(|k| {
            let d = a[k].as_f64().expect("number") - b[k].as_f64().expect("number");
            d * d
        })
        .sum::<f64>()
        .sqrt()
}

#[test]
fn the_coarse_stage_puts_a_detection_on_the_hidden_camera_of_a_phone_scan() {
    let dir = tempfile::tempdir().expect("tmp");
    let scan = simulate(dir.path(), "scan", "1", "1", "120");
    let report = dir.path().join("report.png");
    let out = nirf(&[
        "detect",
        &scan,
        "--stages",
        "s1",
        "--json",
        "--report",
        report.to_str().expect("utf-8"),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    // The report outlines the detections (here the coarse stage's cells) in red.
    let bytes = std::fs::read(&report).expect("report written");
    let mut reader = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .expect("a PNG");
    let mut pixels = vec![0u8; reader.output_buffer_size().expect("size")];
    let info = reader.next_frame(&mut pixels).expect("decodes");
    assert_eq!(info.color_type, png::ColorType::Rgb);
    let red = pixels[..info.buffer_size()]
        .chunks(3)
        .filter(|p| p == &[255, 40, 40])
        .count();
    assert!(red > 50, "{red} red pixels");
    let found: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(found["format"], "nirf-detections/1");
    let truth: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("scan.truth.json")).expect("truth"))
            .expect("truth JSON");
    let camera = &truth["cameras"][0]["position_m"];
    let cameras = found["cameras"].as_array().expect("list");
    let nearest = nearest_detection(&found, camera);
    // Within the match radius of a phone (8 mm).
    assert!(
        nearest < 0.008,
        "nearest detection {nearest} m from the camera: {found}"
    );
    // The strongest detection (most time slots) is the camera.
    assert!(
        distance(&cameras[0]["position_m"], camera) < 0.008,
        "{found}"
    );
    // The screen found is the truth's, to within a few millimetres at each corner.
    for k in 0..4 {
        let d = distance(
            &found["screen"]["corners_m"][k],
            &truth["screen"]["corners_m"][k],
        );
        assert!(d < 0.012, "corner {k} off by {d} m");
    }

    // The baseline runs on the same scan and reports in the same format.
    let out = nirf(&["detect", &scan, "--method", "combined-filter", "--json"]);
    assert!(out.status.success(), "{}", text(&out));
    let baseline: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(baseline["format"], "nirf-detections/1");
}

#[test]
fn the_detectors_thresholds_come_from_a_settings_file_and_a_mistyped_key_is_refused() {
    let dir = tempfile::tempdir().expect("tmp");
    let scan = simulate(dir.path(), "scan", "1", "1", "120");
    let cameras = |extra: &[&str], env: &[(&str, &str)]| -> usize {
        let mut args = vec!["detect", &scan, "--stages", "s1", "--json"];
        args.extend_from_slice(extra);
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_nirf"))
            .args(&args)
            .env("RUST_LOG", "warn")
            .envs(env.iter().copied())
            .output()
            .expect("nirf runs");
        assert!(out.status.success(), "{}", text(&out));
        let found: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
        found["cameras"].as_array().expect("list").len()
    };
    assert!(cameras(&[], &[]) >= 1);
    // A cell must now be seen in more slots than the scan has: nothing is suspicious.
    let strict = dir.path().join("strict.toml");
    std::fs::write(&strict, "[detect.coarse]\nmin_slots = 1000\n").expect("write");
    let strict_arg = strict.to_str().expect("utf-8");
    assert_eq!(cameras(&["--config", strict_arg], &[]), 0);
    // The variable overrides the file.
    assert!(
        cameras(
            &["--config", strict_arg],
            &[("NIRF__DETECT__COARSE__MIN_SLOTS", "3")]
        ) >= 1
    );
    assert_eq!(
        cameras(&[], &[("NIRF__DETECT__COARSE__MIN_SLOTS", "1000")]),
        0
    );
    // A key the detector does not have is an error naming it and the file, not ignored.
    let typo = dir.path().join("typo.toml");
    std::fs::write(&typo, "[detect.pattern]\nmin_contrst = 2.0\n").expect("write");
    let out = nirf(&["detect", &scan, "--config", typo.to_str().expect("utf-8")]);
    assert!(!out.status.success());
    let message = text(&out);
    assert!(
        message.contains("min_contrst") && message.contains("typo.toml"),
        "{message}"
    );
}

#[test]
fn a_screen_on_a_steel_wall_is_found_by_its_depth_or_by_four_corners() {
    let dir = tempfile::tempdir().expect("tmp");
    let scan = simulate_with(
        dir.path(),
        "steel",
        &[
            "--wall",
            "steel",
            "--cameras",
            "1",
            "--seed",
            "1",
            "--frames",
            "120",
        ],
    );
    let truth: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("steel.truth.json")).expect("truth"))
            .expect("truth JSON");
    // The steel wall is no brighter than the panel, so the finder outlines the screen in
    // depth: the wall stands 15 to 30 cm behind it.
    let out = nirf(&["detect", &scan, "--stages", "s1", "--json"]);
    assert!(out.status.success(), "{}", text(&out));
    // Within 13 mm, under a tenth of the screen's width: the grid's corners, not the camera's
    // position, which is checked to 8 mm below.
    let assert_corners = |found: &serde_json::Value, how: &str| {
        for k in 0..4 {
            let d = distance(
                &found["screen"]["corners_m"][k],
                &truth["screen"]["corners_m"][k],
            );
            assert!(d < 0.013, "corner {k} off by {d} m {how}: {found}");
        }
    };
    let found: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_corners(&found, "without a prompt");
    // An operator's clicks on frame 60: the truth's corners, a few pixels off, out of order.
    let bundle = nirf_tof::Bundle::open(Path::new(&scan)).expect("bundle");
    let pose = bundle.manifest().frames[60].pose.expect("pose");
    let spec = bundle.sensor().clone();
    let nudges = [[2.0, -2.0], [-2.0, 1.0], [1.0, 2.0], [-1.0, -2.0]];
    let mut clicks = Vec::new();
    for k in [2, 0, 3, 1] {
        let c = &truth["screen"]["corners_m"][k];
        let world = nalgebra::Vector3::new(
            c[0].as_f64().expect("x"),
            c[1].as_f64().expect("y"),
            c[2].as_f64().expect("z"),
        );
        let cam = pose.world_to_camera(&world);
        let (u, v) = spec
            .intrinsics
            .project([cam.x, cam.y, cam.z])
            .expect("in front");
        clicks.push(format!("{:.0},{:.0}", u + nudges[k][0], v + nudges[k][1]));
    }
    let corners = clicks.join(",");
    let out = nirf(&[
        "detect",
        &scan,
        "--stages",
        "s1",
        "--json",
        "--prompt-frame",
        "60",
        "--prompt-corners",
        &corners,
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let found: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_corners(&found, "with the corners");
    // The coarse stage has a detection on the camera (the fine stage would weed out the
    // rest).
    let camera = &truth["cameras"][0]["position_m"];
    let nearest = found["cameras"]
        .as_array()
        .expect("list")
        .iter()
        .map(|c| on_screen(&c["position_m"], camera, &truth))
        .fold(f64::INFINITY, f64::min);
    assert!(
        nearest < 0.008,
        "nearest detection {nearest} m off: {found}"
    );
    // A malformed prompt is named.
    let out = nirf(&[
        "detect",
        &scan,
        "--stages",
        "s1",
        "--prompt-corners",
        "1,2,3",
    ]);
    assert!(!out.status.success());
    assert!(
        text(&out).contains("--prompt-corners") && text(&out).contains("expected 8 numbers"),
        "{}",
        text(&out)
    );
}

/// Both stages with a small field trained first (150 steps on 60 frames).
#[test]
fn a_scan_without_poses_is_placed_from_its_screen_and_its_camera_found() {
    let dir = tempfile::tempdir().expect("tmp");
    let scan = simulate_with(dir.path(), "scan", &["--seed", "11", "--no-poses"]);
    let out = nirf(&["detect", &scan, "--stages", "s1", "--json"]);
    assert!(out.status.success(), "{}", text(&out));
    let found: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let truth: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("scan.truth.json")).expect("truth"))
            .expect("truth JSON");
    // The poses found put the world in the screen's frame, which is the simulator's: the
    // detection is compared where it is.
    let camera = &truth["cameras"][0]["position_m"];
    let nearest = nearest_detection(&found, camera);
    assert!(
        nearest < 0.008,
        "nearest detection {nearest} m from the camera: {found}"
    );
}

fn detect_both_stages(scan: &str) -> serde_json::Value {
    let out = nirf(&[
        "detect",
        scan,
        "--iters",
        "150",
        "--batch-rays",
        "1024",
        "--max-cells",
        "60000",
        "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    serde_json::from_slice(&out.stdout).expect("JSON")
}

#[test]
fn both_stages_confirm_the_camera_on_tracked_poses_and_raise_nothing_on_a_bare_screen() {
    let dir = tempfile::tempdir().expect("tmp");
    // Tracked poses, as a phone gives them: the detector aligns them to the screen's outline.
    let frames = ["--frames", "60"];
    let scan = simulate_with(
        dir.path(),
        "cam",
        &[&frames[..], &["--seed", "1000"]].concat(),
    );
    let found = detect_both_stages(&scan);
    let truth: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("cam.truth.json")).expect("truth"))
            .expect("truth JSON");
    let cameras = found["cameras"].as_array().expect("list");
    assert_eq!(cameras.len(), 1, "{found}");
    let d = on_screen(
        &cameras[0]["position_m"],
        &truth["cameras"][0]["position_m"],
        &truth,
    );
    assert!(d < 0.008, "{d} m from the camera on the screen: {found}");
    let votes = &cameras[0]["votes"];
    let (slots, agreeing) = (
        votes["time_slots"].as_u64().expect("slots"),
        votes["agreeing"].as_u64().expect("agreeing"),
    );
    assert!(slots >= 3 && 2 * agreeing > slots, "{votes}");

    let bare = simulate_with(
        dir.path(),
        "bare",
        &[&frames[..], &["--seed", "2", "--cameras", "0"]].concat(),
    );
    let found = detect_both_stages(&bare);
    assert_eq!(
        found["cameras"].as_array().expect("list").len(),
        0,
        "{found}"
    );
}

#[test]
fn a_bundle_with_no_screen_in_view_is_refused_with_the_reason() {
    let dir = tempfile::tempdir().expect("tmp");
    let scan = dir.path().join("wall");
    let spec = SensorSpec::nimbus_3d();
    let writer =
        BundleWriter::create(&scan, spec.clone(), Encoding::PhasorF32Npy, None).expect("writer");
    let mut entries = Vec::new();
    for k in 0..4u64 {
        // A bright, even wall filling the view: nothing dark to be a screen.
        let mut f = PhaseFrame::zeros(spec.width, spec.height);
        f.p1.iter_mut().for_each(|x| *x = 800.0);
        f.p2.iter_mut().for_each(|x| *x = 300.0);
        f.amplitude = f.p1.iter().zip(&f.p2).map(|(a, b)| a.hypot(*b)).collect();
        let pose = Pose::at([0.01 * k as f64, 0.0, -0.6]);
        entries.push(
            writer
                .write_frame(k, 0.1 * k as f64, Some(pose), &FrameData::Phase(f))
                .expect("frame"),
        );
    }
    writer.finish(entries).expect("manifest");
    let out = nirf(&["detect", scan.to_str().expect("utf-8"), "--stages", "s1"]);
    assert!(!out.status.success());
    let t = text(&out);
    assert!(t.contains("no screen"), "{t}");
}

#[test]
fn a_model_trained_on_another_scan_is_refused() {
    let dir = tempfile::tempdir().expect("tmp");
    let a = simulate(dir.path(), "a", "3", "1", "12");
    let b = simulate(dir.path(), "b", "4", "1", "12");
    let model = dir.path().join("model");
    let m = model.to_str().expect("utf-8");
    let out = nirf(&[
        "train",
        &a,
        "--out",
        m,
        "--iters",
        "2",
        "--batch-rays",
        "64",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let out = nirf(&["detect", &b, "--model", m]);
    assert!(!out.status.success());
    let t = text(&out);
    assert!(
        t.contains("trained on scan") && t.contains("--model"),
        "{t}"
    );
    let out = nirf(&["detect", &a, "--stages", "s1,s3"]);
    assert!(!out.status.success());
    assert!(
        text(&out).contains("unknown stage \"s3\""),
        "{}",
        text(&out)
    );
}

#[test]
fn eval_quick_writes_a_table_and_one_record_per_scan() {
    let dir = tempfile::tempdir().expect("tmp");
    let out_dir = dir.path().join("eval");
    let o = out_dir.to_str().expect("utf-8");
    let out = nirf(&[
        "eval",
        "--quick",
        "--group",
        "no-camera",
        "--method",
        "combined-filter",
        "--scans",
        "1",
        "--frames",
        "12",
        "--out",
        o,
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let table = std::fs::read_to_string(out_dir.join("table.md")).expect("table");
    for preset in ["axon20", "axon30", "axon40", "mix4", "fold4", "tv65"] {
        assert!(
            table.contains(&format!("| no-camera | {preset} no camera | 1 |")),
            "{table}"
        );
    }
    let records = std::fs::read_dir(out_dir.join("scans"))
        .expect("scans")
        .count();
    assert_eq!(records, 6);
    // The TV is swept from 2 m, where its whole outline is in view: its screen is found,
    // the corners within 3 cm of the truth's (1.43 x 0.805 m about the origin; tracked
    // poses drift by millimetres).
    let tv: serde_json::Value = serde_json::from_slice(
        &std::fs::read(out_dir.join("scans/no-camera-tv65-no-camera-1000-combined-filter.json"))
            .expect("the TV's record"),
    )
    .expect("JSON");
    assert!(tv["outcome"].get("error").is_none(), "{tv}");
    let corners = tv["detections"]["screen"]["corners_m"]
        .as_array()
        .expect("the TV's corners");
    assert_eq!(corners.len(), 4, "{tv}");
    for (corner, truth) in corners.iter().zip([
        [-0.715, -0.4025],
        [0.715, -0.4025],
        [0.715, 0.4025],
        [-0.715, 0.4025],
    ]) {
        for axis in 0..3 {
            let want = truth.get(axis).copied().unwrap_or(0.0);
            let got = corner[axis].as_f64().expect("a number");
            assert!(
                (got - want).abs() < 0.03,
                "corner {corner} against {truth:?}: {tv}"
            );
        }
    }
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out_dir.join("summary.json")).expect("summary"))
            .expect("JSON");
    // No cameras in any scan: the detection rate has no trials.
    for row in summary.as_array().expect("rows") {
        assert_eq!(row["detection"]["total"], 0);
    }
    // The group's bar chart, and none for the groups that did not run.
    let chart = std::fs::read(out_dir.join("chart_no-camera.png")).expect("the chart");
    assert_eq!(&chart[1..4], b"PNG");
    assert!(!out_dir.join("chart_panels.png").exists());
    let out = nirf(&["eval", "--quick", "--group", "wall", "--out", o]);
    assert!(!out.status.success());
    assert!(
        text(&out).contains("unknown group \"wall\""),
        "{}",
        text(&out)
    );
}

#[test]
fn eval_shards_fill_one_table_and_a_resumed_run_runs_only_what_is_missing() {
    let dir = tempfile::tempdir().expect("tmp");
    let out_dir = dir.path().join("eval");
    let o = out_dir.to_str().expect("utf-8");
    let eval = |extra: &[&str]| {
        let base = [
            "eval",
            "--quick",
            "--group",
            "no-camera",
            "--method",
            "combined-filter",
            "--scans",
            "1",
            "--out",
            o,
        ];
        nirf(&[&base[..], extra].concat())
    };
    let records = || record_names(&out_dir);
    let table = || std::fs::read_to_string(out_dir.join("table.md")).expect("table");
    let presets = ["axon20", "axon30", "axon40", "mix4", "fold4", "tv65"];
    // The plan runs nothing and writes nothing.
    let out = eval(&["--frames", "12", "--plan"]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        text(&out).contains("6 rows, 6 scans (6 distinct), 1 methods: 6 records, 0 already there, 6 to run; fields: 0 needed"),
        "{}",
        text(&out)
    );
    assert!(
        text(&out).contains("| no-camera | fold4 no camera | 1 | 0 | 1 | 0 | 0 |"),
        "{}",
        text(&out)
    );
    assert!(!out_dir.exists());
    // Shard 0 of 2 takes plan entries 0, 2 and 4 (each its own scan); its table says what
    // is missing.
    let out = eval(&["--frames", "12", "--shard", "0/2"]);
    assert!(out.status.success(), "{}", text(&out));
    let first = records();
    assert_eq!(first.len(), 3, "{first:?}");
    for preset in ["axon20", "axon40", "fold4"] {
        assert!(first.iter().any(|n| n.contains(preset)), "{first:?}");
    }
    assert!(table().contains("3 of 6 records"), "{}", table());
    assert!(
        table().contains("incomplete: 3 records missing"),
        "{}",
        table()
    );
    assert!(!table().contains("axon30 no camera"), "{}", table());
    // What is left for a resumed run, as its plan says.
    let out = eval(&["--frames", "12", "--plan", "--resume"]);
    assert!(
        text(&out).contains("6 records, 3 already there, 3 to run"),
        "{}",
        text(&out)
    );
    assert!(
        text(&out).contains("| no-camera | axon30 no camera | 1 | 0 | 1 | 0 | 0 |"),
        "{}",
        text(&out)
    );
    // Shard 1 of 2 runs the other three and its table holds all six.
    let out = eval(&["--frames", "12", "--shard", "1/2"]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("3 scans run"), "{}", text(&out));
    assert_eq!(records().len(), 6);
    assert!(table().contains("6 of 6 records"), "{}", table());
    assert!(!table().contains("incomplete"), "{}", table());
    for preset in presets {
        assert!(
            table().contains(&format!("| no-camera | {preset} no camera | 1 |")),
            "{}",
            table()
        );
    }
    // Resuming a complete run runs nothing and leaves the records as they were.
    let before =
        std::fs::read(out_dir.join("scans/no-camera-mix4-no-camera-1000-combined-filter.json"))
            .expect("a record");
    let out = eval(&["--frames", "12", "--resume"]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("0 scans run"), "{}", text(&out));
    assert_eq!(
        std::fs::read(out_dir.join("scans/no-camera-mix4-no-camera-1000-combined-filter.json"))
            .expect("a record"),
        before
    );
    // A lost record is run again by a resumed run, and only it.
    std::fs::remove_file(out_dir.join("scans/no-camera-mix4-no-camera-1000-combined-filter.json"))
        .expect("remove");
    let out = eval(&["--frames", "12", "--resume"]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("1 scans run"), "{}", text(&out));
    assert_eq!(records().len(), 6);
    // Merging builds the same table from the records alone.
    std::fs::remove_file(out_dir.join("table.md")).expect("remove");
    let out = eval(&["--frames", "12", "--merge"]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("0 scans run"), "{}", text(&out));
    assert!(table().contains("6 of 6 records"), "{}", table());
    // Records from other settings are not mixed in: the run stops before computing anything.
    let out = eval(&["--frames", "13", "--resume"]);
    assert!(!out.status.success());
    assert!(
        text(&out).contains("other settings (frames 12, this run's 13)"),
        "{}",
        text(&out)
    );
    assert_eq!(records().len(), 6);
    for bad in ["2/2", "1", "a/3", "0/0"] {
        let out = eval(&["--frames", "12", "--shard", bad]);
        assert!(!out.status.success(), "--shard {bad}");
        assert!(text(&out).contains("expected K/N"), "{}", text(&out));
    }
}

#[test]
fn exact_poses_are_the_truths_poses_and_tracked_ones_are_not() {
    let dir = tempfile::tempdir().expect("tmp");
    let poses_of = |name: &str, extra: &[&str]| {
        let scan = simulate_with(
            dir.path(),
            name,
            &[&["--frames", "3", "--seed", "5"], extra].concat(),
        );
        let manifest: serde_json::Value = serde_json::from_slice(
            &std::fs::read(Path::new(&scan).join("capture.json")).expect("manifest"),
        )
        .expect("JSON");
        let truth: serde_json::Value = serde_json::from_slice(
            &std::fs::read(dir.path().join(format!("{name}.truth.json"))).expect("truth"),
        )
        .expect("JSON");
        (0..3)
            .map(|k| {
                distance(
                    &manifest["frames"][k]["pose"]["position_m"],
                    &truth["true_poses"][k]["pose"]["position_m"],
                )
            })
            .fold(0.0, f64::max)
    };
    assert!(poses_of("exact", &["--exact-poses"]) < 1e-12);
    assert!(poses_of("tracked", &[]) > 1e-4);
}

#[test]
fn the_ablation_trains_its_scan_once_and_a_resumed_run_reads_the_field_back() {
    let dir = tempfile::tempdir().expect("tmp");
    let out_dir = dir.path().join("eval");
    let o = out_dir.to_str().expect("utf-8");
    let eval = |extra: &[&str]| {
        let base = [
            "eval", "--quick", "--group", "ablation", "--method", "nirf", "--scans", "1",
            "--frames", "12", "--iters", "3", "--out", o,
        ];
        nirf(&[&base[..], extra].concat())
    };
    let fields = || sorted_names(&out_dir.join("fields"));
    // The full row and "without S1" score one scan with one field; "without S2" needs none.
    let out = eval(&[]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        text(&out).contains("fields: 1 trained, 1 read back"),
        "{}",
        text(&out)
    );
    let cached = fields();
    assert_eq!(cached.len(), 1, "{cached:?}");
    for row in ["full", "without-s1", "without-s2"] {
        let record = out_dir.join(format!("scans/ablation-{row}-1000-nirf.json"));
        assert!(record.is_file(), "{}", record.display());
    }
    // A resumed run that lost one record reads the field back instead of training it.
    std::fs::remove_file(out_dir.join("scans/ablation-without-s1-1000-nirf.json")).expect("rm");
    let out = eval(&["--resume"]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        text(&out).contains("1 scans run") && text(&out).contains("fields: 0 trained, 1 read back"),
        "{}",
        text(&out)
    );
    // The contrast margins count the fine stage's cells of every record in the table, the
    // one run now and those read back alike.
    let table = std::fs::read_to_string(out_dir.join("table.md")).expect("table");
    let margins: Vec<&str> = table
        .lines()
        .skip_while(|l| !l.contains("against the threshold"))
        .filter(|l| l.starts_with("| ablation | "))
        .collect();
    let mut traced = 0;
    for row in ["full", "without-s1", "without-s2"] {
        let record: serde_json::Value = serde_json::from_slice(
            &std::fs::read(out_dir.join(format!("scans/ablation-{row}-1000-nirf.json")))
                .expect("record"),
        )
        .expect("JSON");
        let cells = record["fine"].as_array().map_or(0, |f| {
            f.iter()
                .filter(|c| c["contrast_quartiles"][1].is_number())
                .count()
        });
        traced += cells;
        let condition = record["outcome"]["condition"].as_str().expect("condition");
        let listed = margins
            .iter()
            .find(|l| l.starts_with(&format!("| ablation | {condition} | ")))
            .map(|l| {
                let parts: Vec<&str> = l.split('|').map(str::trim).collect();
                let count = |k: usize| parts[k].parse::<usize>().expect("a count");
                count(3) + count(6)
            })
            .unwrap_or(0);
        assert_eq!(listed, cells, "{row}: {table}");
    }
    assert!(traced > 0, "{table}");
    // Another seed is another scan, and another field.
    let out = eval(&["--seed", "1001", "--resume"]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        text(&out).contains("fields: 1 trained, 1 read back"),
        "{}",
        text(&out)
    );
    assert_eq!(fields().len(), 2, "{:?}", fields());
    // A damaged cached field stops the run and is named, not silently trained again.
    let meta = out_dir.join("fields").join(&cached[0]).join("field.json");
    assert!(meta.is_file(), "{}", meta.display());
    std::fs::write(&meta, b"{ not json").expect("damage");
    std::fs::remove_file(out_dir.join("scans/ablation-full-1000-nirf.json")).expect("rm");
    let out = eval(&["--resume"]);
    assert!(!out.status.success());
    assert!(
        text(&out).contains("cached field") && text(&out).contains(&cached[0]),
        "{}",
        text(&out)
    );
}

#[test]
fn field_study_cameras_alike_in_lens_and_view_are_scored_on_scans_of_their_own() {
    let dir = tempfile::tempdir().expect("tmp");
    let out_dir = dir.path().join("eval");
    let o = out_dir.to_str().expect("utf-8");
    let out = nirf(&[
        "eval",
        "--quick",
        "--group",
        "field-study",
        "--row",
        "tv65 camera 9",
        "--row",
        "tv65 camera 10",
        "--method",
        "combined-filter",
        "--scans",
        "1",
        "--frames",
        "12",
        "--out",
        o,
    ]);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(
        record_names(&out_dir),
        [
            "field-study-tv65-camera-10-10001000-combined-filter.json",
            "field-study-tv65-camera-9-9001000-combined-filter.json",
        ]
    );
    let table = std::fs::read_to_string(out_dir.join("table.md")).expect("table");
    assert!(
        table.contains("seeds from 1000 (field-study camera id: from seed + id x 1000000)"),
        "{table}"
    );
    // Where the combined filter lost each camera: every frame that had it in view is
    // accounted for, and from 2 m none is kept (LAPD looks no further than 150 cm).
    assert!(
        table.contains("Where the combined filter lost the true cameras")
            && table.contains("| out of range |"),
        "{table}"
    );
    for name in record_names(&out_dir) {
        let record: serde_json::Value = serde_json::from_slice(
            &std::fs::read(out_dir.join("scans").join(&name)).expect("record"),
        )
        .expect("JSON");
        let traces = record["baseline_trace"].as_array().expect("traces");
        assert_eq!(traces.len(), 1, "{name}: {record}");
        let in_view = traces[0]["in_view"].as_u64().expect("in view");
        let fates = traces[0]["fates"].as_object().expect("fates");
        let total: u64 = fates.values().map(|v| v.as_u64().expect("count")).sum();
        assert!(
            in_view > 0 && total == in_view,
            "{name}: {fates:?} of {in_view}"
        );
        assert_eq!(fates["kept"], 0, "{name}: {fates:?}");
    }
}
