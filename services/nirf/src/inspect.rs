//! `nirf inspect`: what a bundle holds, and PNG previews of one frame.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use nirf_tof::Bundle;
use nirf_tof::preview::{RgbImage, amplitude_preview, signed_preview};
use serde::Serialize;

/// Arguments of `nirf inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// The bundle: a directory or a .tar.
    bundle: PathBuf,
    /// The frame to preview (position in the manifest).
    #[arg(long, default_value_t = 0)]
    frame: usize,
    /// Where to write the previews (default: no previews).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    json: bool,
}

/// Minimum and maximum of a quantity.
#[derive(Debug, Clone, Copy, Serialize)]
struct Range {
    min: f64,
    max: f64,
}

impl Range {
    fn of(values: impl Iterator<Item = f64>) -> Option<Self> {
        values.fold(None, |acc, v| match acc {
            None => Some(Range { min: v, max: v }),
            Some(r) => Some(Range {
                min: r.min.min(v),
                max: r.max.max(v),
            }),
        })
    }
}

/// The summary `inspect` prints.
#[derive(Debug, Serialize)]
struct Summary {
    bundle: String,
    scan_id: Option<String>,
    encoding: String,
    sensor: nirf_tof::SensorSpec,
    unambiguous_range_m: f64,
    frames: usize,
    time_s: Option<Range>,
    poses: bool,
    position_x_m: Option<Range>,
    position_y_m: Option<Range>,
    position_z_m: Option<Range>,
    rotation_from_first_deg: Option<Range>,
    saturated_share: Option<f64>,
    frame: usize,
    frame_saturated_share: Option<f64>,
    frame_amplitude_median: f64,
    frame_amplitude_p99: f64,
    frame_distance_median_m: f64,
    previews: Vec<String>,
}

fn quantile(mut v: Vec<f64>, q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Runs `nirf inspect`.
pub fn run(args: InspectArgs) -> anyhow::Result<()> {
    let bundle = Bundle::open(&args.bundle)
        .with_context(|| format!("opening bundle {}", args.bundle.display()))?;
    let m = bundle.manifest();
    if args.frame >= bundle.len() {
        bail!(
            "--frame {}: the bundle has {} frames (0..{})",
            args.frame,
            bundle.len(),
            bundle.len() - 1
        );
    }
    let poses: Vec<_> = m.frames.iter().filter_map(|f| f.pose).collect();
    let axis = |k: usize| Range::of(poses.iter().map(|p| p.position_m[k]));
    let rotation = poses
        .first()
        .and_then(|first| Range::of(poses.iter().map(|p| first.difference(p).1)));

    // Saturation is only known from raw taps: read every frame once.
    let raw = m.encoding == nirf_tof::Encoding::Taps4U16Png;
    let bar = crate::progress::bar(bundle.len() as u64, "reading", "frames");
    let mut saturated = 0usize;
    let mut frame_sat = None;
    let mut chosen = None;
    for k in 0..bundle.len() {
        if !raw && k != args.frame {
            continue;
        }
        let data = bundle
            .read_frame(k)
            .with_context(|| format!("reading frame {k} of {}", bundle.location()))?;
        if let nirf_tof::FrameData::Taps(t) = &data {
            saturated += t.saturated_count();
            if k == args.frame {
                frame_sat = Some(t.saturated_share());
            }
        }
        if k == args.frame {
            chosen = Some(data.phase_frame());
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let frame = chosen.context("the chosen frame was not read")?;
    let pixels = bundle.sensor().pixel_count() * bundle.len();
    let amps: Vec<f64> = frame
        .amplitude
        .iter()
        .zip(&frame.valid)
        .filter(|(_, v)| **v)
        .map(|(&a, _)| f64::from(a))
        .collect();
    let dist: Vec<f64> = frame
        .distance_m(m.sensor.modulation_hz)
        .iter()
        .zip(&frame.valid)
        .filter(|(_, v)| **v)
        .map(|(&d, _)| f64::from(d))
        .collect();

    let mut previews = Vec::new();
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let diff: Vec<f32> = frame.p1.iter().zip(&frame.p2).map(|(a, b)| a - b).collect();
        let (w, h) = (frame.width, frame.height);
        let images = [
            ("amplitude", amplitude_preview(&frame)),
            ("p1", signed_preview(w, h, &frame.p1)),
            ("p2", signed_preview(w, h, &frame.p2)),
            ("p1_minus_p2", signed_preview(w, h, &diff)),
        ];
        for (name, img) in &images {
            let path = dir.join(format!("frame{:04}_{name}.png", args.frame));
            std::fs::write(&path, img.upscaled(2).to_png())
                .with_context(|| format!("writing {}", path.display()))?;
            previews.push(path.display().to_string());
        }
        let sheet: Vec<RgbImage> = images.iter().map(|(_, i)| i.clone()).collect();
        let path = dir.join(format!("frame{:04}_overview.png", args.frame));
        std::fs::write(&path, RgbImage::montage(&sheet, 2, 6).to_png())
            .with_context(|| format!("writing {}", path.display()))?;
        previews.push(path.display().to_string());
    }

    let summary = Summary {
        bundle: bundle.location(),
        scan_id: m.scan_id.clone(),
        encoding: m.encoding.name().into(),
        sensor: m.sensor.clone(),
        unambiguous_range_m: m.sensor.unambiguous_range_m(),
        frames: bundle.len(),
        time_s: Range::of(m.frames.iter().map(|f| f.time_s)),
        poses: m.has_poses(),
        position_x_m: axis(0),
        position_y_m: axis(1),
        position_z_m: axis(2),
        rotation_from_first_deg: rotation,
        saturated_share: raw.then(|| saturated as f64 / pixels.max(1) as f64),
        frame: args.frame,
        frame_saturated_share: frame_sat,
        frame_amplitude_median: quantile(amps.clone(), 0.5),
        frame_amplitude_p99: quantile(amps, 0.99),
        frame_distance_median_m: quantile(dist, 0.5),
        previews,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print_summary(&summary);
    }
    Ok(())
}

fn print_summary(s: &Summary) {
    let i = &s.sensor.intrinsics;
    println!(
        "bundle     {} ({}, {})",
        s.bundle,
        nirf_tof::bundle::manifest::CAPTURE_FORMAT,
        s.encoding
    );
    if let Some(id) = &s.scan_id {
        println!("scan id    {id}");
    }
    println!(
        "sensor     {} {}x{}, fx {:.1} fy {:.1} cx {:.1} cy {:.1}, {:.2} MHz (unambiguous {:.2} m), {}-bit taps",
        s.sensor.model,
        s.sensor.width,
        s.sensor.height,
        i.fx,
        i.fy,
        i.cx,
        i.cy,
        s.sensor.modulation_hz / 1e6,
        s.unambiguous_range_m,
        s.sensor.adc_bits
    );
    match s.time_s {
        Some(t) => println!("frames     {} over {:.2}..{:.2} s", s.frames, t.min, t.max),
        None => println!("frames     {}", s.frames),
    }
    if s.poses {
        let show = |r: Option<Range>| {
            r.map(|r| format!("{:+.3}..{:+.3}", r.min, r.max))
                .unwrap_or_default()
        };
        println!(
            "poses      x {} m, y {} m, z {} m; rotation from the first frame up to {:.1} deg",
            show(s.position_x_m),
            show(s.position_y_m),
            show(s.position_z_m),
            s.rotation_from_first_deg.map(|r| r.max).unwrap_or(0.0)
        );
    } else {
        println!("poses      none (to be estimated from the data)");
    }
    match s.saturated_share {
        Some(share) => println!("saturation {:.3}% of pixels over all frames", 100.0 * share),
        None => println!("saturation unknown (only raw taps show it)"),
    }
    println!(
        "frame {}    amplitude median {:.1}, p99 {:.1} counts; median distance {:.3} m{}",
        s.frame,
        s.frame_amplitude_median,
        s.frame_amplitude_p99,
        s.frame_distance_median_m,
        s.frame_saturated_share
            .map(|x| format!("; {:.3}% saturated", 100.0 * x))
            .unwrap_or_default()
    );
    for p in &s.previews {
        println!("preview    {p}");
    }
}
