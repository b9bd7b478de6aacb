//! A simulated scan, end to end: rays gathered through the found slab, a short training,
//! held-out frames scored against the noise-free truth, and a checkpoint round trip.

use burn::prelude::*;
use nirf_field::checkpoint::{self, CHECKPOINT_FORMAT, CheckpointMeta};
use nirf_field::fit::{FitSettings, PoseSource, fit, frames_and_poses};
use nirf_field::host_render::host_field;
use nirf_field::pose_init::initial_poses;
use nirf_field::quality::{evaluate, evaluate_frames, render_counts, training_neighbours};
use nirf_field::scan::{FieldLayout, LayoutConfig, ScanData};
use nirf_field::slab::SlabConfig;
use nirf_field::training::{TrainConfig, Trainer};
use nirf_tof::simulate::{SimulationConfig, Simulator};
use nirf_tof::truth::Truth;
use nirf_tof::{Bundle, Pose};

struct Trained {
    _dir: tempfile::TempDir,
    untrained: nirf_field::NirfField,
    data: ScanData,
    layout: FieldLayout,
    trainer: Trainer,
    noise_free: std::path::PathBuf,
}

/// Simulates a scan into a fresh directory and opens it.
fn simulated(config: SimulationConfig) -> (tempfile::TempDir, Bundle) {
    let dir = tempfile::tempdir().expect("tmp");
    let out = dir.path().join("scan");
    Simulator::new(config)
        .write(&out, None, &|| {})
        .expect("simulate");
    let bundle = Bundle::open(&out).expect("open");
    (dir, bundle)
}

/// A small scan (12 frames) written without poses.
fn simulated_without_poses() -> (tempfile::TempDir, Bundle) {
    simulated(SimulationConfig {
        frames: 12,
        seed: 1,
        write_poses: false,
        write_noise_free: false,
        ..SimulationConfig::default()
    })
}

fn train(iterations: usize) -> Trained {
    let (dir, bundle) = simulated(SimulationConfig {
        frames: 36,
        seed: 8,
        ..SimulationConfig::default()
    });
    let data = ScanData::from_bundle(&bundle, &SlabConfig::default()).expect("a screen in view");
    assert_eq!(data.heldout, vec![5, 11, 17, 23, 29, 35]);
    let layout = FieldLayout::for_slab(
        &data.slab,
        data.frames.len(),
        data.sensor.modulation_hz,
        &LayoutConfig {
            max_cells: 60_000,
            samples: 32,
            ..LayoutConfig::default()
        },
    );
    let set = data.training_set();
    assert!(
        set.rays.len() > 30 * 1000,
        "{} training rays",
        set.rays.len()
    );
    let config = TrainConfig {
        iterations,
        batch_rays: 1024,
        learning_rate: 0.02,
        halve_every: iterations / 2,
        seed: 2,
        blend_penalty: 0.01,
        relative_floor: Some(0.3),
        pose_refinement: None,
        lobe_refit_every: 0,
        fused_gradients: true,
    };
    let mut trainer = Trainer::new(
        layout.field.clone(),
        layout.grid,
        layout.sampling,
        config,
        Device::flex().autodiff(),
    );
    let untrained = trainer.inference_field();
    for _ in 0..iterations {
        trainer.step(&set).expect("step");
    }
    let truth = Truth::read(dir.path().join("scan.truth.json")).expect("truth");
    let noise_free = dir
        .path()
        .join(truth.noise_free.expect("noise-free outputs"));
    Trained {
        _dir: dir,
        untrained,
        data,
        layout,
        trainer,
        noise_free,
    }
}

#[test]
fn a_short_training_on_a_simulated_scan_is_scored_and_checkpointed() {
    let t = train(150);
    let device = Device::flex();
    let field = t.trainer.inference_field();
    let q = evaluate(&field, &t.layout, &t.data, Some(&t.noise_free)).expect("scored");
    eprintln!("quality after 150 steps: {q:?}");
    assert_eq!(q.frames, 6);
    assert!(q.pixels > 3000, "{} held-out pixels", q.pixels);
    let measurement = q.measurement_rel_error.expect("a noise-free truth");
    assert!(
        measurement > 0.01 && measurement < 0.5,
        "measurement error {measurement}"
    );
    // The split by brightness: the total lies between its parts, and bright pixels are few.
    let (lo, hi) = (
        q.heldout_rel_error_plain.min(q.heldout_rel_error_bright),
        q.heldout_rel_error_plain.max(q.heldout_rel_error_bright),
    );
    assert!(
        lo - 1e-12 <= q.heldout_rel_error && q.heldout_rel_error <= hi + 1e-12,
        "{q:?}"
    );
    assert!(q.bright_share > 0.0 && q.bright_share < 0.5, "{q:?}");
    // The outline and the inside split the same pixels: the total's square is their
    // norm-weighted mean, so it lies between theirs, and some error sits on each.
    assert!(q.outline_share > 0.0 && q.outline_share < 1.0, "{q:?}");
    assert!(
        q.outline_error_share > 0.0 && q.outline_error_share < 1.0,
        "{q:?}"
    );
    let (lo, hi) = (
        q.heldout_rel_error_outline.min(q.heldout_rel_error_inside),
        q.heldout_rel_error_outline.max(q.heldout_rel_error_inside),
    );
    assert!(
        lo <= q.heldout_rel_error + 1e-12 && q.heldout_rel_error <= hi + 1e-12,
        "{q:?}"
    );
    // Per frame: one entry per held-out frame, pixels adding up, shares adding up to one,
    // and the total a weighted mean of the frames' squared errors.
    assert_eq!(
        q.per_frame.iter().map(|f| f.frame).collect::<Vec<_>>(),
        t.data.heldout
    );
    assert_eq!(
        q.per_frame.iter().map(|f| f.pixels).sum::<usize>(),
        q.pixels
    );
    let shares: f64 = q.per_frame.iter().map(|f| f.error_share).sum();
    assert!((shares - 1.0).abs() < 1e-9, "shares add up to {shares}");
    let sq = |f: &nirf_field::quality::FrameQuality| f.rel_error * f.rel_error;
    let (lo, hi) = q.per_frame.iter().fold((f64::MAX, 0.0f64), |(lo, hi), f| {
        (lo.min(sq(f)), hi.max(sq(f)))
    });
    let total = q.heldout_rel_error * q.heldout_rel_error;
    assert!(lo <= total + 1e-12 && total <= hi + 1e-12, "{q:?}");
    assert!(
        q.per_frame
            .iter()
            .all(|f| f.measurement_rel_error.is_some_and(|m| m > 0.0)),
        "{q:?}"
    );
    // The training frames beside the held-out ones are scored the same way, and training
    // brings them closer to the truth than the field it started from.
    let neighbours = training_neighbours(&t.data);
    assert_eq!(
        neighbours,
        t.data.heldout.iter().map(|k| k - 1).collect::<Vec<_>>()
    );
    let score = |field: &nirf_field::NirfField, frames: &[usize]| {
        evaluate_frames(field, &t.layout, &t.data, frames, Some(&t.noise_free))
            .expect("frames scored")
    };
    let fit = score(&field, &neighbours);
    eprintln!("training frames: {fit:?}");
    assert_eq!(fit.frames, neighbours.len());
    let fit_before = score(&t.untrained, &neighbours);
    assert!(
        fit.heldout_rel_error_plain < 0.6 * fit_before.heldout_rel_error_plain,
        "training frames' plain panel: {} after, {} before",
        fit.heldout_rel_error_plain,
        fit_before.heldout_rel_error_plain
    );
    // Scoring the held-out frames by name gives the held-out score; a frame past the scan
    // is named in the error.
    let again = score(&field, &t.data.heldout);
    assert_eq!(again, q);
    let past = t.data.frames.len() + 3;
    let err = evaluate_frames(&field, &t.layout, &t.data, &[past], None)
        .expect_err("a frame past the scan");
    assert!(err.to_string().contains(&format!("frame {past}")), "{err}");
    // Training must bring the held-out frames clearly closer to the truth than the field it
    // started from: on the plain panel, which the balanced loss fits (and where a camera's
    // return sits), by a large factor, and overall. The quality targets are measured by
    // `nirf train`, not here.
    let before = evaluate(&t.untrained, &t.layout, &t.data, Some(&t.noise_free)).expect("scored");
    eprintln!("untrained: {before:?}");
    assert!(
        q.heldout_rel_error_plain < 0.6 * before.heldout_rel_error_plain,
        "plain panel: {} after, {} before",
        q.heldout_rel_error_plain,
        before.heldout_rel_error_plain
    );
    assert!(
        q.heldout_rel_error < before.heldout_rel_error,
        "{} after, {} before",
        q.heldout_rel_error,
        before.heldout_rel_error
    );

    // Checkpoint round trip: the same weights, the same predictions.
    let dir = tempfile::tempdir().expect("tmp");
    let meta = CheckpointMeta {
        format: CHECKPOINT_FORMAT.into(),
        sensor: t.data.sensor.clone(),
        layout: t.layout.clone(),
        slab: t.data.slab.clone(),
        poses: t.data.poses.clone(),
        amplitude_ref: t.data.amplitude_ref,
        iterations: t.trainer.iteration(),
        scan: "test".into(),
    };
    checkpoint::save(dir.path(), &field, &meta).expect("saved");
    let (loaded, meta_back) = checkpoint::load(dir.path(), &device).expect("loaded");
    assert_eq!(meta_back, meta);
    let a: Vec<f32> = field.grid.val().into_data().try_to_vec().expect("f32");
    let b: Vec<f32> = loaded.grid.val().into_data().try_to_vec().expect("f32");
    assert_eq!(a, b, "grid weights differ after loading");
    let rays = &t.data.frames[5].rays;
    let host = |f: &nirf_field::NirfField| host_field(f, &t.layout.field).expect("host field");
    let (p1a, p2a) = render_counts(&host(&field), &t.layout, rays, t.data.amplitude_ref);
    let (p1b, p2b) = render_counts(&host(&loaded), &t.layout, rays, t.data.amplitude_ref);
    assert_eq!((p1a, p2a), (p1b, p2b), "predictions differ after loading");

    // Another format version is refused by name.
    let path = dir.path().join(checkpoint::META_FILE);
    let text = std::fs::read_to_string(&path)
        .expect("meta")
        .replace(CHECKPOINT_FORMAT, "nirf-field/9");
    std::fs::write(&path, text).expect("write");
    let e = checkpoint::load(dir.path(), &device).expect_err("wrong version");
    assert!(
        e.to_string().contains(&format!(
            "format is \"nirf-field/9\", expected \"{CHECKPOINT_FORMAT}\""
        )),
        "{e}"
    );
    std::fs::remove_file(dir.path().join(checkpoint::WEIGHTS_FILE)).expect("rm");
    std::fs::write(
        &path,
        std::fs::read_to_string(&path)
            .expect("meta")
            .replace("nirf-field/9", CHECKPOINT_FORMAT),
    )
    .expect("w");
    let e = checkpoint::load(dir.path(), &device).expect_err("no weights");
    assert!(
        e.to_string().contains("field.bpk") && e.to_string().contains("not found"),
        "{e}"
    );
}

#[test]
fn a_bundle_without_poses_gets_them_from_the_screen() {
    let (dir, bundle) = simulated_without_poses();
    assert!(!bundle.manifest().has_poses());
    let data = ScanData::from_bundle(&bundle, &SlabConfig::default()).expect("poses from the data");
    let report = data.pose_init.clone().expect("found from the data");
    assert_eq!(report.placed + report.borrowed, 12);
    assert!(report.placed >= 10, "{report:?}");
    // The outline's rectangle, x along the image's x axis, is the dark panel as found: the
    // active area (held landscape) with its bezel (3 mm a side on this preset) less the
    // mixed pixels at the edge.
    let truth = Truth::read(dir.path().join("scan.truth.json")).expect("truth");
    let [w, h] = report.median_size_m;
    let (bw, bh) = (w - truth.screen.width_m, h - truth.screen.height_m);
    assert!(
        bw.abs() < 0.006 && bh.abs() < 0.006,
        "{report:?} against {} x {}",
        truth.screen.width_m,
        truth.screen.height_m
    );
    let exact: Vec<_> = truth.true_poses.iter().map(|p| p.pose).collect();
    // The world frame is the screen's, as the simulator's is: where each frame's pose puts
    // the screen's corners in the image is where the exact pose puts them, to a pixel or
    // two. (The sensor's position itself is known only to centimetres: one frame's depth
    // tilts the plane by degrees, which swings the sensor around the screen's centre,
    // where it changes little of what the frame sees.)
    let spec = bundle.sensor();
    let project = |pose: &Pose, p: &[f64; 3]| {
        let c = pose.world_to_camera(&nalgebra::Vector3::from(*p));
        spec.intrinsics.project([c.x, c.y, c.z]).expect("in front")
    };
    let mut offs = Vec::new();
    for (p, t) in data.poses.iter().zip(&exact) {
        for corner in &truth.screen.corners_m {
            let (a, b) = (project(p, corner), project(t, corner));
            offs.push((a.0 - b.0).hypot(a.1 - b.1));
        }
    }
    let (median, worst) = median_and_worst(offs);
    eprintln!("{report:?}; corners off by {median:.2} px (median), {worst:.2} px at most");
    // Posed from the plane alone they were up to 8 px off.
    assert!(
        median < 2.0 && worst < 5.0,
        "corners {median:.2} px off (median), {worst:.2} px at most"
    );
    // The direction each placed sensor sees the screen's centre from (the world's origin)
    // is the exact pose's to a few degrees: the tilt comes from the wall behind the screen.
    // From the outline alone it was 7.4 degrees off (median) and 11.7 at most. (The wall's
    // direction in the screen's frame is a median over only 12 outlines here; over a
    // 120-frame sweep the error is about a degree.)
    assert!(report.levelled >= 10, "{report:?}");
    let tilts: Vec<f64> = data
        .poses
        .iter()
        .zip(&exact)
        .map(|(p, t)| p.position().angle(&t.position()).to_degrees())
        .collect();
    let (median, worst) = median_and_worst(tilts);
    eprintln!("seen from {median:.2} deg off the exact direction (median), {worst:.2} at most");
    assert!(
        median < 4.5 && worst < 6.5,
        "seen from {median:.2} deg off (median), {worst:.2} at most"
    );
    // Rays gathered from those poses meet the screen: training can start from them.
    assert!(data.training_set().rays.len() > 10_000);
}

#[test]
fn exact_poses_are_used_as_given_and_tracked_ones_are_smoothed_and_aligned() {
    let exact_tracking = nirf_tof::trajectory::TrackingNoise {
        position_m: 0.0,
        orientation_deg: 0.0,
        position_drift_m: 0.0,
        orientation_drift_deg: 0.0,
    };
    let (dir, bundle) = simulated(SimulationConfig {
        frames: 24,
        seed: 4,
        tracking: exact_tracking,
        write_noise_free: false,
        ..SimulationConfig::default()
    });
    let truth = Truth::read(dir.path().join("scan.truth.json")).expect("truth");
    let exact: Vec<Pose> = truth.true_poses.iter().map(|p| p.pose).collect();
    // The largest distance, millimetres, between `poses` and the exact ones.
    let worst_mm = |poses: &[Pose]| {
        poses
            .iter()
            .zip(&exact)
            .map(|(p, t)| (p.position() - t.position()).norm() * 1000.0)
            .fold(0.0, f64::max)
    };
    let as_given = FitSettings {
        pose_source: PoseSource::AsGiven,
        ..FitSettings::with_iters(1)
    };
    let data = ScanData::from_bundle(&bundle, &as_given.slab_config()).expect("a screen");
    assert_eq!(data.poses.len(), exact.len());
    assert!(worst_mm(&data.poses) < 1e-9, "{} mm", worst_mm(&data.poses));
    let (_, read, _) =
        frames_and_poses(&bundle, None, PoseSource::AsGiven).expect("frames and poses");
    assert!(worst_mm(&read) < 1e-9, "{} mm", worst_mm(&read));
    // Taken as tracking, the same poses are smoothed: the hand's shake is smoothed away,
    // moving them by tenths of a millimetre or more.
    let tracked = ScanData::from_bundle(&bundle, &FitSettings::with_iters(1).slab_config())
        .expect("a screen");
    assert!(
        worst_mm(&tracked.poses) > 0.1,
        "{} mm",
        worst_mm(&tracked.poses)
    );
    // Poses as given from a bundle that has none is refused, naming the bundle.
    let (_posed_dir, posed_by_data) = simulated_without_poses();
    let Err(from_fit) = fit(&posed_by_data, &as_given, &mut |_, _| {}) else {
        panic!("a field fitted to poses as given from a bundle without any");
    };
    let Err(from_read) = frames_and_poses(&posed_by_data, None, PoseSource::AsGiven) else {
        panic!("poses as given read from a bundle without any");
    };
    for e in [from_fit, from_read] {
        let text = e.to_string();
        assert!(
            text.contains("poses as given") && text.contains(&posed_by_data.location()),
            "{text}"
        );
    }
}

#[test]
fn a_bundle_without_poses_or_a_screen_in_view_is_refused_by_name() {
    let spec = nirf_tof::SensorSpec::nimbus_3d();
    let n = spec.pixel_count();
    // Every pixel alike: no dark screen against a brighter background.
    let frame = nirf_tof::PhaseFrame {
        width: spec.width,
        height: spec.height,
        p1: vec![300.0; n],
        p2: vec![40.0; n],
        amplitude: vec![302.6; n],
        valid: vec![true; n],
        saturated: vec![false; n],
    };
    let e = initial_poses(&spec, &[frame.clone(), frame], &SlabConfig::default())
        .expect_err("nothing to place the sensor by");
    let text = e.to_string();
    assert!(
        text.contains("no poses in the bundle") && text.contains("2 frames"),
        "{text}"
    );
}

/// The median and the largest of `values` (not empty).
fn median_and_worst(mut values: Vec<f64>) -> (f64, f64) {
    values.sort_by(f64::total_cmp);
    (values[values.len() / 2], values[values.len() - 1])
}
