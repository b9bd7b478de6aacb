//! `nirf simulate`: write a simulated scan, its truth and its noise-free phase outputs.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use nirf_tof::Encoding;
use nirf_tof::scene::{
    CameraPlacement, Content, PanelPreset, Protector, SceneConfig, WallMaterial,
};
use nirf_tof::sensor::Hdr;
use nirf_tof::simulate::{SimulationConfig, Simulator};
use nirf_tof::trajectory::TrackingNoise;

/// What is simulated: the screen, its surroundings, the cameras, the sweep's length and the
/// seed (shared by `nirf simulate` and `nirf demo`).
#[derive(Debug, Args)]
pub struct SceneArgs {
    /// Panel preset: axon20, axon30, axon40, mix4, fold4, tv65.
    #[arg(long, default_value = "axon40")]
    preset: String,
    /// Wall behind the screen: paper, wood, steel, cement, glass.
    #[arg(long, default_value = "paper")]
    wall: String,
    /// Ambient light, lux (darkness 5, low 150, medium 550, sunlight 2800).
    #[arg(long, default_value_t = 150.0)]
    ambient_lux: f64,
    /// Screen protector: none, or KIND-MATERIAL with KIND normal|anti-blue|privacy and
    /// MATERIAL plastic|glass (e.g. privacy-glass).
    #[arg(long, default_value = "none")]
    protector: String,
    /// Screen content: off, video, static-red, static-green, static-blue, static-white.
    #[arg(long, default_value = "off")]
    content: String,
    /// Number of hidden cameras (at least as many as --camera and --field-study-camera give).
    #[arg(long, default_value_t = 1)]
    cameras: usize,
    /// A camera at screen position u,v (0..1 from the top-left), optionally with lens
    /// diameter in mm, full field of view in degrees and depth behind the surface in mm:
    /// u,v[,lens_mm[,fov_deg[,depth_mm]]]. Repeatable.
    #[arg(long = "camera", value_name = "U,V[,LENS,FOV,DEPTH]")]
    camera: Vec<String>,
    /// A camera of the field-study table (1..=18), placed at random. Repeatable.
    #[arg(long = "field-study-camera", value_name = "ID")]
    field_study_camera: Vec<usize>,
    /// Translucent windows without a camera behind them.
    #[arg(long, default_value_t = 0)]
    decoys: usize,
    /// Seed of every random draw: the same seed gives the same bytes.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Number of frames.
    #[arg(long, default_value_t = 120)]
    frames: usize,
}

/// Arguments of `nirf simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Output bundle: a directory, or a path ending in .tar.
    #[arg(long)]
    out: PathBuf,
    /// Truth file (default: <out>.truth.json beside the bundle).
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Frame encoding: taps4_u16_png, phasor_f32_npy, depth_amplitude_u16_png.
    #[arg(long, default_value = "taps4_u16_png")]
    encoding: String,
    /// Write no poses into the manifest (they are then estimated from the data).
    #[arg(long)]
    no_poses: bool,
    /// Write the exact sensor poses instead of tracked ones (no tracking noise or drift): for
    /// measuring what the detector does once poses are as good as they can be.
    #[arg(long)]
    exact_poses: bool,
    /// Skip the noise-free phase outputs beside the truth.
    #[arg(long)]
    no_noise_free: bool,
    /// Two-exposure HDR (long and 0.3x short), as the Nimbus in automatic mode.
    #[arg(long)]
    hdr: bool,
    /// Also measure how far each hidden camera's return stands above the sensor's noise
    /// over the sweep (its highest and median per-frame signal-to-noise ratio and the
    /// frames where it reaches 3 and 6): what any detector has to work with. Renders every
    /// frame again without any camera and once with each camera alone.
    #[arg(long)]
    visibility: bool,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    json: bool,
}

fn parse_camera(text: &str) -> anyhow::Result<CameraPlacement> {
    let parts: Vec<f64> = text
        .split(',')
        .map(|p| {
            p.trim()
                .parse::<f64>()
                .with_context(|| format!("--camera {text}: \"{p}\" is not a number"))
        })
        .collect::<anyhow::Result<_>>()?;
    if !(2..=5).contains(&parts.len()) {
        bail!(
            "--camera {text}: expected u,v[,lens_mm[,fov_deg[,depth_mm]]], got {} numbers",
            parts.len()
        );
    }
    let (u, v) = (parts[0], parts[1]);
    if !(0.0..=1.0).contains(&u) || !(0.0..=1.0).contains(&v) {
        bail!("--camera {text}: u and v must lie in 0..1, got {u}, {v}");
    }
    let check = |k: usize, name: &str, lo: f64, hi: f64| -> anyhow::Result<Option<f64>> {
        match parts.get(k) {
            Some(&x) if !(lo..=hi).contains(&x) => {
                bail!("--camera {text}: {name} {x} outside {lo}..{hi}")
            }
            other => Ok(other.copied()),
        }
    };
    Ok(CameraPlacement {
        screen_uv: Some([u, v]),
        lens_diameter_mm: check(2, "lens diameter (mm)", 0.2, 30.0)?,
        fov_deg: check(3, "field of view (degrees)", 10.0, 179.0)?,
        depth_mm: check(4, "depth behind the surface (mm)", 0.0, 100.0)?,
    })
}

/// Tracking without noise or drift: the written poses are the exact ones.
pub fn exact_tracking() -> TrackingNoise {
    TrackingNoise {
        position_m: 0.0,
        orientation_deg: 0.0,
        position_drift_m: 0.0,
        orientation_drift_deg: 0.0,
    }
}

impl SceneArgs {
    /// The simulation these arguments describe, with the simulator's defaults for the rest
    /// (tracked poses, taps, noise-free outputs).
    pub fn simulation(&self) -> anyhow::Result<SimulationConfig> {
        let preset = PanelPreset::from_name(&self.preset).with_context(|| {
            format!(
                "--preset {}: expected one of axon20, axon30, axon40, mix4, fold4, tv65",
                self.preset
            )
        })?;
        let wall = WallMaterial::from_name(&self.wall).with_context(|| {
            format!(
                "--wall {}: expected one of paper, wood, steel, cement, glass",
                self.wall
            )
        })?;
        let protector =
            Protector::parse(&self.protector).map_err(|m| anyhow::anyhow!("--protector: {m}"))?;
        let content = Content::from_name(&self.content).with_context(|| {
            format!("--content {}: expected off, video, static-red, static-green, static-blue or static-white", self.content)
        })?;
        if !self.ambient_lux.is_finite() || self.ambient_lux < 0.0 {
            bail!(
                "--ambient-lux {}: expected a non-negative number of lux",
                self.ambient_lux
            );
        }
        if self.frames == 0 {
            bail!("--frames 0: expected at least one frame");
        }
        let mut placements: Vec<CameraPlacement> = self
            .camera
            .iter()
            .map(|c| parse_camera(c))
            .collect::<anyhow::Result<_>>()?;
        for &id in &self.field_study_camera {
            placements.push(
                CameraPlacement::field_study(id)
                    .with_context(|| format!("--field-study-camera {id}: expected 1..=18"))?,
            );
        }
        Ok(SimulationConfig {
            scene: SceneConfig {
                preset,
                wall,
                ambient_lux: self.ambient_lux,
                protector,
                content,
                cameras: self.cameras.max(placements.len()),
                placements,
                decoy_regions: self.decoys,
            },
            seed: self.seed,
            frames: self.frames,
            ..SimulationConfig::default()
        })
    }
}

/// Builds the simulation configuration from the command line.
pub fn config_from_args(args: &SimulateArgs) -> anyhow::Result<SimulationConfig> {
    let encoding = Encoding::from_name(&args.encoding).with_context(|| {
        format!(
            "--encoding {}: expected taps4_u16_png, phasor_f32_npy or depth_amplitude_u16_png",
            args.encoding
        )
    })?;
    let mut sensor_model = nirf_tof::SensorModel::default();
    if args.hdr {
        sensor_model.hdr = Some(Hdr { short_ratio: 0.3 });
    }
    Ok(SimulationConfig {
        encoding,
        write_poses: !args.no_poses,
        write_noise_free: !args.no_noise_free,
        sensor_model,
        tracking: if args.exact_poses {
            exact_tracking()
        } else {
            TrackingNoise::default()
        },
        ..args.scene.simulation()?
    })
}

/// Runs `nirf simulate`.
pub fn run(args: SimulateArgs) -> anyhow::Result<()> {
    let config = config_from_args(&args)?;
    if args.out.exists() && args.out.is_file() && args.out.extension().is_none_or(|e| e != "tar") {
        bail!(
            "--out {}: a file is in the way (expected a directory or a .tar path)",
            args.out.display()
        );
    }
    let sim = Simulator::new(config);
    let bar = crate::progress::bar(args.scene.frames as u64, "simulate", "frames");
    let report = sim
        .write(&args.out, args.truth.as_deref(), &|| bar.inc(1))
        .with_context(|| format!("writing the scan to {}", args.out.display()))?;
    bar.finish_and_clear();
    tracing::info!(
        bundle = %report.bundle.display(),
        truth = %report.truth.display(),
        frames = report.frames,
        seconds = report.seconds,
        saturated_share = report.saturated_share,
        cameras = sim.scene().cameras.len(),
        "scan simulated"
    );
    let visibility = args.visibility.then(|| sim.camera_visibility());
    for v in visibility.iter().flatten() {
        tracing::info!(
            camera = v.camera,
            lens_mm = v.lens_mm,
            peak_snr = v.peak_snr,
            median_snr = v.median_snr,
            frames_over_3 = v.frames_over_3,
            frames_over_6 = v.frames_over_6,
            "camera visibility"
        );
    }
    if args.json {
        let mut out = serde_json::to_value(&report)?;
        if let (Some(v), Some(map)) = (&visibility, out.as_object_mut()) {
            map.insert("camera_visibility".into(), serde_json::to_value(v)?);
        }
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "wrote {} frames to {} ({:.1} MB) and truth to {} in {:.2} s; {:.2}% of pixels saturated",
            report.frames,
            report.bundle.display(),
            report.bundle_bytes as f64 / 1e6,
            report.truth.display(),
            report.seconds,
            100.0 * report.saturated_share
        );
        for v in visibility.iter().flatten() {
            println!(
                "camera {} ({:.1} mm lens, {:.0} degrees): signal-to-noise peak {:.2}, median \
                 {:.2}; at least 3 in {} frames, 6 in {} frames of {}",
                v.camera,
                v.lens_mm,
                v.fov_deg,
                v.peak_snr,
                v.median_snr,
                v.frames_over_3,
                v.frames_over_6,
                report.frames
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_arguments_parse_and_bad_ones_are_named() {
        let c = parse_camera("0.5,0.1,3,78,2").expect("parses");
        assert_eq!(c.screen_uv, Some([0.5, 0.1]));
        assert_eq!(c.lens_diameter_mm, Some(3.0));
        assert_eq!(c.depth_mm, Some(2.0));
        assert!(
            parse_camera("0.5")
                .expect_err("short")
                .to_string()
                .contains("expected u,v")
        );
        assert!(
            parse_camera("1.5,0.2")
                .expect_err("range")
                .to_string()
                .contains("0..1")
        );
        assert!(
            parse_camera("0.5,x")
                .expect_err("nan")
                .to_string()
                .contains("\"x\"")
        );
        assert!(
            parse_camera("0.5,0.5,3,200")
                .expect_err("fov")
                .to_string()
                .contains("field of view")
        );
    }
}
