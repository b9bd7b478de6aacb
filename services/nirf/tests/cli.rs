//! The `nirf` binary as people run it: simulate, inspect, and clear errors for bad input.

use std::path::Path;

mod run_nirf;
use run_nirf::{nirf, text};

fn png_size(path: &Path) -> (u32, u32) {
    let bytes = std::fs::read(path).expect("preview exists");
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let reader = decoder.read_info().expect("a PNG");
    (reader.info().width, reader.info().height)
}

#[test]
fn simulate_then_inspect_a_scan() {
    let dir = tempfile::tempdir().expect("tmp");
    let scan = dir.path().join("scan");
    let s = scan.to_str().expect("utf-8");
    let out = nirf(&[
        "simulate",
        "--preset",
        "axon40",
        "--wall",
        "cement",
        "--ambient-lux",
        "550",
        "--protector",
        "privacy-glass",
        "--content",
        "video",
        "--cameras",
        "1",
        "--seed",
        "7",
        "--frames",
        "6",
        "--out",
        s,
        "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON report");
    assert_eq!(report["frames"], 6);
    let truth: serde_json::Value = serde_json::from_slice(
        &std::fs::read(dir.path().join("scan.truth.json")).expect("truth beside the bundle"),
    )
    .expect("json");
    assert_eq!(truth["format"], "nirf-truth/1");
    assert_eq!(truth["conditions"]["protector"], "privacy-glass");
    assert_eq!(truth["cameras"].as_array().expect("list").len(), 1);
    assert!(dir.path().join("scan.noise_free/000005.npy").is_file());

    let previews = dir.path().join("prev");
    let out = nirf(&[
        "inspect",
        s,
        "--frame",
        "3",
        "--out",
        previews.to_str().expect("utf-8"),
        "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON summary");
    assert_eq!(summary["frames"], 6);
    assert_eq!(summary["poses"], true);
    assert_eq!(summary["sensor"]["width"], 352);
    let share = summary["saturated_share"]
        .as_f64()
        .expect("raw taps show saturation");
    assert!((0.0..0.2).contains(&share), "{share}");
    assert!(summary["frame_distance_median_m"].as_f64().expect("number") > 0.3);
    for name in ["amplitude", "p1", "p2", "p1_minus_p2"] {
        assert_eq!(
            png_size(&previews.join(format!("frame0003_{name}.png"))),
            (704, 572),
            "{name}"
        );
    }
    assert!(png_size(&previews.join("frame0003_overview.png")).0 > 704);

    // The text summary names what people look for.
    let out = nirf(&["inspect", s]);
    let t = text(&out);
    for part in [
        "pieye-nimbus-3d 352x286",
        "frames     6",
        "saturation",
        "poses",
    ] {
        assert!(t.contains(part), "{part:?} missing from:\n{t}");
    }
}

#[test]
fn a_tar_bundle_without_poses_is_written_and_read() {
    let dir = tempfile::tempdir().expect("tmp");
    let tar = dir.path().join("scan.tar");
    let out = nirf(&[
        "simulate",
        "--preset",
        "tv65",
        "--field-study-camera",
        "5",
        "--frames",
        "2",
        "--no-poses",
        "--encoding",
        "depth_amplitude_u16_png",
        "--out",
        tar.to_str().expect("utf-8"),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(dir.path().join("scan.truth.json").is_file());
    let out = nirf(&["inspect", tar.to_str().expect("utf-8"), "--json"]);
    assert!(out.status.success(), "{}", text(&out));
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(summary["poses"], false);
    assert_eq!(summary["encoding"], "depth_amplitude_u16_png");
}

#[test]
fn bad_arguments_and_bundles_are_named() {
    let dir = tempfile::tempdir().expect("tmp");
    let out_dir = dir.path().join("x");
    let o = out_dir.to_str().expect("utf-8");
    for (args, expect) in [
        (
            vec!["simulate", "--preset", "iphone", "--out", o],
            "--preset iphone",
        ),
        (
            vec!["simulate", "--wall", "marble", "--out", o],
            "--wall marble",
        ),
        (
            vec!["simulate", "--protector", "privacy", "--out", o],
            "KIND-MATERIAL",
        ),
        (
            vec!["simulate", "--camera", "2,0.5", "--out", o],
            "u and v must lie in 0..1",
        ),
        (
            vec!["simulate", "--field-study-camera", "19", "--out", o],
            "expected 1..=18",
        ),
        (
            vec!["simulate", "--frames", "0", "--out", o],
            "at least one frame",
        ),
        (
            vec![
                "train",
                o,
                "--out",
                o,
                "--iters",
                "20",
                "--pose-start",
                "20",
            ],
            "--pose-start 20: the training has 20 steps",
        ),
        (
            vec![
                "train",
                o,
                "--out",
                o,
                "--pose-start",
                "5",
                "--no-pose-refinement",
            ],
            "'--pose-start <POSE_START>' cannot be used with '--no-pose-refinement'",
        ),
        (
            vec!["bench", "train", o, "--iters", "20", "--pose-start", "20"],
            "--pose-start 20: the benchmark has 20 steps",
        ),
    ] {
        let out = nirf(&args);
        assert!(!out.status.success(), "{args:?} was accepted");
        assert!(text(&out).contains(expect), "{args:?}: {}", text(&out));
    }
    let scan = dir.path().join("scan");
    let s = scan.to_str().expect("utf-8");
    assert!(
        nirf(&["simulate", "--frames", "2", "--out", s, "--no-noise-free"])
            .status
            .success()
    );
    let out = nirf(&["inspect", s, "--frame", "9"]);
    assert!(
        text(&out).contains("--frame 9: the bundle has 2 frames"),
        "{}",
        text(&out)
    );
    std::fs::write(scan.join("frames/000001.png"), b"not a png").expect("write");
    let out = nirf(&["inspect", s, "--frame", "1"]);
    assert!(!out.status.success());
    assert!(
        text(&out).contains("frames/000001.png: frames[1]: not a readable PNG"),
        "{}",
        text(&out)
    );
    let out = nirf(&[
        "inspect",
        dir.path().join("nowhere").to_str().expect("utf-8"),
    ]);
    assert!(text(&out).contains("nowhere"), "{}", text(&out));
}

/// `nirf train` on `scan` into `model` with a small field and `extra` flags; its JSON report.
fn train_small(scan: &str, model: &str, extra: &[&str]) -> serde_json::Value {
    let mut args = vec![
        "train",
        scan,
        "--out",
        model,
        "--batch-rays",
        "256",
        "--samples",
        "16",
        "--max-cells",
        "20000",
        "--json",
    ];
    args.extend_from_slice(extra);
    let out = nirf(&args);
    assert!(out.status.success(), "{}", text(&out));
    serde_json::from_slice(&out.stdout).expect("one JSON object")
}

#[test]
fn train_then_render_a_scan() {
    let dir = tempfile::tempdir().expect("tmp");
    let scan = dir.path().join("scan");
    let s = scan.to_str().expect("utf-8");
    assert!(
        nirf(&["simulate", "--frames", "12", "--seed", "4", "--out", s])
            .status
            .success()
    );
    let model = dir.path().join("model");
    let m = model.to_str().expect("utf-8");
    let report = train_small(s, m, &["--iters", "20"]);
    assert_eq!(report["iterations"], 20);
    for key in [
        "seconds",
        "heldout_rel_error",
        "measurement_rel_error",
        "pose_error_mm",
        "pose_error_deg",
    ] {
        assert!(
            report[key].as_f64().is_some(),
            "{key} missing from {report}"
        );
    }
    // The poses the bundle carries are off by tracking noise: millimetres, tenths of a degree.
    let mm = report["pose_error_mm"].as_f64().expect("number");
    assert!((0.5..30.0).contains(&mm), "{mm} mm");
    // They were refined with the field (20 steps: from the fifth on), by a little.
    assert_eq!(report["pose_refined"], true, "{report}");
    assert_eq!(report["poses_from_data"], false, "{report}");
    let turned = report["pose_correction_median_mrad"]
        .as_f64()
        .expect("number");
    assert!(turned > 0.0 && turned < 20.0, "{report}");
    assert!(model.join("field.bpk").is_file() && model.join("field.json").is_file());
    // The frame as a preview, and as numbers: P1 and P2 in counts where rays meet the slab,
    // NaN elsewhere, at the level of the simulator's noise-free outputs, and which pixels see
    // the screen.
    let png = dir.path().join("frame.png");
    let npy = dir.path().join("frame.npy");
    let out = nirf(&[
        "render",
        m,
        "--frame",
        "3",
        "--out",
        png.to_str().expect("utf-8"),
        "--npy",
        npy.to_str().expect("utf-8"),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(png_size(&png), (704, 572));
    let rendered = nirf_tof::bundle::npy::read(&std::fs::read(&npy).expect("npy"), "frame", "x")
        .expect("a valid npy");
    assert_eq!(rendered.shape, vec![286, 352, 3]);
    let truth_path = dir.path().join("scan.noise_free/000003.npy");
    let truth = nirf_tof::bundle::npy::read(&std::fs::read(&truth_path).expect("truth"), "t", "x")
        .expect("a valid npy");
    let channels = truth.data.len() / (286 * 352);
    let (mut rendered_amp, mut truth_amp, mut missed, mut screen) = (Vec::new(), Vec::new(), 0, 0);
    for i in 0..286 * 352 {
        let (p1, p2, on) = (
            rendered.data[3 * i],
            rendered.data[3 * i + 1],
            rendered.data[3 * i + 2],
        );
        if p1.is_nan() {
            assert!(p2.is_nan(), "pixel {i}: P1 missing but P2 {p2}");
            assert_eq!(on, 0.0, "pixel {i} misses the slab but meets the screen");
            missed += 1;
            continue;
        }
        if on == 1.0 {
            screen += 1;
            rendered_amp.push(p1.hypot(p2));
            truth_amp.push(truth.data[channels * i].hypot(truth.data[channels * i + 1]));
        } else {
            assert_eq!(on, 0.0, "pixel {i}: screen flag {on}");
        }
    }
    let shown: usize = text(&out)
        .split(" screen pixels")
        .next()
        .and_then(|s| s.rsplit('(').next())
        .and_then(|s| s.parse().ok())
        .expect("the pixel count printed");
    assert_eq!(286 * 352 - missed, shown);
    assert!(
        missed > 0 && screen > 1000 && screen < shown,
        "{shown} rendered, {screen} on the screen, {missed} missed"
    );
    let median = |v: &mut Vec<f32>| {
        v.sort_by(f32::total_cmp);
        v[v.len() / 2]
    };
    // In counts, not training units (where the median is 1): a field of 20 steps is only
    // roughly fitted, so within a factor of 10 of the truth's level.
    let (r, t) = (median(&mut rendered_amp), median(&mut truth_amp));
    assert!(t > 20.0, "truth's median {t} counts");
    assert!(
        r > t / 10.0 && r < t * 10.0,
        "median amplitude {r} against {t}"
    );
    // The field's density as glTF: the screen's sheet gives a surface.
    let glb = dir.path().join("density.glb");
    let out = nirf(&["mesh", m, "--out", glb.to_str().expect("utf-8"), "--json"]);
    assert!(out.status.success(), "{}", text(&out));
    let mesh: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert!(mesh["triangles"].as_u64().unwrap_or(0) > 100, "{mesh}");
    let bytes = std::fs::read(&glb).expect("glb written");
    let parsed = nirf_mesh::glb::parse_glb(&bytes).expect("a valid GLB");
    assert_eq!(
        parsed.json["accessors"][0]["count"].as_u64(),
        mesh["vertices"].as_u64()
    );
    let out = nirf(&[
        "render",
        m,
        "--frame",
        "99",
        "--out",
        png.to_str().expect("utf-8"),
    ]);
    assert!(
        text(&out).contains("--frame 99: the field was trained on 12 frames"),
        "{}",
        text(&out)
    );
    let out = nirf(&["train", s, "--out", m, "--device", "cuda"]);
    assert!(text(&out).contains("device cuda"), "{}", text(&out));
}

#[test]
fn pose_agreement_is_nil_for_exact_poses_and_shows_a_trackers_noise() {
    let dir = tempfile::tempdir().expect("tmp");
    let figures = |name: &str, simulate: &[&str]| {
        let scan = dir.path().join(name);
        let s = scan.to_str().expect("utf-8");
        let mut args = vec!["simulate", "--frames", "12", "--seed", "5", "--out", s];
        args.extend_from_slice(simulate);
        assert!(nirf(&args).status.success());
        let model = dir.path().join(format!("{name}-model"));
        let m = model.to_str().expect("utf-8");
        let report = train_small(
            s,
            m,
            &["--iters", "5", "--no-pose-refinement", "--poses-as-given"],
        );
        let figure = |key: &str| {
            report[key]
                .as_f64()
                .unwrap_or_else(|| panic!("{key} missing from {report}"))
        };
        (
            figure("screen_agreement_unrefined_px"),
            figure("view_direction_error_unrefined_mrad"),
            figure("screen_agreement_px"),
        )
    };
    // The simulator's own poses agree with themselves.
    let (image, view, refined) = figures("exact", &["--exact-poses"]);
    assert!(
        image < 1e-6 && view < 1e-6,
        "exact poses: {image} px, {view} mrad"
    );
    assert!((refined - image).abs() < 1e-12, "nothing refined them");
    // A tracker's (2 mm and 0.15 degrees of white noise, a drift of 5 mm and 0.3 degrees
    // over the sweep) misplaces the screen by a pixel or so and the view by a few
    // milliradians, a common error of the whole sweep set aside.
    let (image, view, _) = figures("tracked", &[]);
    assert!((0.2..5.0).contains(&image), "tracked poses: {image} px");
    assert!((1.0..20.0).contains(&view), "tracked poses: {view} mrad");
}

#[test]
fn a_scan_without_poses_is_trained_from_poses_found_in_it() {
    let dir = tempfile::tempdir().expect("tmp");
    let scan = dir.path().join("scan");
    let s = scan.to_str().expect("utf-8");
    let args = [
        "simulate",
        "--frames",
        "12",
        "--seed",
        "6",
        "--no-poses",
        "--out",
        s,
    ];
    assert!(nirf(&args).status.success());
    let model = dir.path().join("model");
    let m = model.to_str().expect("utf-8");
    let report = train_small(s, m, &["--iters", "10", "--no-pose-refinement"]);
    assert_eq!(report["poses_from_data"], true, "{report}");
    assert_eq!(report["pose_refined"], false, "{report}");
    assert!(report["pose_correction_median_mm"].is_null(), "{report}");
    // Found in the screen's frame, which is the simulator's world frame: they place the
    // screen consistently over the frames, to a pixel or so.
    let spread = report["screen_reprojection_spread_px"]
        .as_f64()
        .expect("a number");
    assert!(spread < 2.0, "{report}");
    // The checkpoint keeps them, for detection.
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(model.join("field.json")).expect("meta"))
            .expect("JSON");
    assert_eq!(meta["poses"].as_array().map(Vec::len), Some(12));
    // There are no poses to use as given: refused, naming the bundle, before any training.
    let out = nirf(&["train", s, "--out", m, "--poses-as-given"]);
    assert!(
        !out.status.success(),
        "poses as given from a bundle without any"
    );
    assert!(
        text(&out).contains("poses as given were asked for, but the bundle has none")
            && text(&out).contains(s),
        "{}",
        text(&out)
    );
}

#[test]
fn migrate_creates_the_schema_once_and_refuses_bad_urls() {
    let dir = tempfile::tempdir().expect("tmp");
    let url = format!("sqlite://{}", dir.path().join("db/nirf.db").display());
    for _ in 0..2 {
        let out = nirf(&["migrate", "--database-url", &url, "--json"]);
        assert!(out.status.success(), "{}", text(&out));
        let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
        assert_eq!(report["version"], 1, "{report}");
    }
    assert!(dir.path().join("db/nirf.db").exists());

    let out = nirf(&[
        "migrate",
        "--database-url",
        "mysql://root:hunter2@localhost/x",
    ]);
    assert!(!out.status.success());
    let t = text(&out);
    assert!(
        t.contains("expected a postgres://... or sqlite://... URL"),
        "{t}"
    );
    assert!(!t.contains("hunter2"), "the password is printed: {t}");
}

/// `nirf simulate --visibility` reports each camera's signal-to-noise over the sweep: a
/// large lens behind a phone stands out, and a scan without a camera reports none.
#[test]
fn simulate_reports_how_far_each_camera_stands_above_the_noise() {
    let dir = tempfile::tempdir().expect("tmp");
    let run = |name: &str, extra: &[&str]| -> serde_json::Value {
        let scan = dir.path().join(name);
        let mut args = vec![
            "simulate",
            "--seed",
            "7",
            "--frames",
            "24",
            "--no-noise-free",
            "--visibility",
            "--json",
            "--out",
            scan.to_str().expect("utf-8"),
        ];
        args.extend_from_slice(extra);
        let out = nirf(&args);
        assert!(out.status.success(), "{}", text(&out));
        serde_json::from_slice(&out.stdout).expect("JSON report")
    };
    let report = run("big", &["--camera", "0.3,0.4,3,120"]);
    let cameras = report["camera_visibility"].as_array().expect("a list");
    assert_eq!(cameras.len(), 1, "{report}");
    let peak = cameras[0]["peak_snr"].as_f64().expect("number");
    let over_6 = cameras[0]["frames_over_6"].as_u64().expect("count");
    assert!(peak > 6.0 && over_6 >= 1, "{report}");
    assert!((cameras[0]["lens_mm"].as_f64().expect("number") - 3.0).abs() < 1e-9);
    let report = run("none", &["--cameras", "0"]);
    assert_eq!(
        report["camera_visibility"],
        serde_json::json!([]),
        "{report}"
    );
}
