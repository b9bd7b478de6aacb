//! Simulated scans: a scene, a hand-held sweep, the sensor, written as a bundle with its
//! truth and noise-free phase outputs.
//!
//! Every random draw comes from the seed through labelled streams ([`SeededRng`]), and each
//! frame has its own stream, so the same configuration writes the same bytes however many
//! threads render it.

use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::bundle::{BundleError, BundleWriter, Encoding, FrameData, Result, npy};
use crate::frame::{PhaseFrame, TapFrame};
use crate::pose::Pose;
use crate::render::{Phenomena, Renderer};
use crate::scene::{Scene, SceneConfig};
use crate::seeded_rng::SeededRng;
use crate::sensor::{SensorModel, SensorSpec, SignalImage};
use crate::trajectory::{self, SweepConfig, TrackingNoise, TrajectoryFrame};
use crate::truth::{TRUTH_FORMAT, Truth, TruthPose};

/// Everything that defines a simulated scan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SimulationConfig {
    /// The scene.
    pub scene: SceneConfig,
    /// The seed of every random draw.
    pub seed: u64,
    /// Number of frames.
    pub frames: usize,
    /// Frame encoding.
    pub encoding: Encoding,
    /// Whether the manifest carries (noisy, tracked) poses.
    pub write_poses: bool,
    /// Whether noise-free phase outputs are written beside the truth.
    pub write_noise_free: bool,
    /// The sensor.
    pub sensor: SensorSpec,
    /// How it digitises light.
    pub sensor_model: SensorModel,
    /// What the light model includes.
    pub phenomena: Phenomena,
    /// The sweep (by default the phone or TV sweep of the preset).
    pub sweep: Option<SweepConfig>,
    /// Tracking noise of written poses.
    pub tracking: TrackingNoise,
    /// Optional free text for the manifest.
    pub scan_id: Option<String>,
}

impl Default for SimulationConfig {
    fn default() -> Self {
        Self {
            scene: SceneConfig::default(),
            seed: 0,
            frames: 120,
            encoding: Encoding::Taps4U16Png,
            write_poses: true,
            write_noise_free: true,
            sensor: SensorSpec::nimbus_3d(),
            sensor_model: SensorModel::default(),
            phenomena: Phenomena::default(),
            sweep: None,
            tracking: TrackingNoise::default(),
            scan_id: None,
        }
    }
}

/// What writing a scan took.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SimulationReport {
    /// Frames written.
    pub frames: usize,
    /// Wall time, seconds.
    pub seconds: f64,
    /// Bytes of frame files written (the bundle, not the noise-free truth).
    pub bundle_bytes: u64,
    /// Share of pixels with a saturated tap, over all frames.
    pub saturated_share: f64,
    /// Where the bundle is.
    pub bundle: PathBuf,
    /// Where the truth is.
    pub truth: PathBuf,
}

/// A configured simulation: the scene and trajectory are fixed at construction.
#[derive(Debug, Clone)]
pub struct Simulator {
    config: SimulationConfig,
    scene: Scene,
    trajectory: Vec<TrajectoryFrame>,
    tracked: Vec<Pose>,
}

/// The truth file that goes with a bundle at `out`: `<stem>.truth.json` beside it.
pub fn default_truth_path(out: &Path) -> PathBuf {
    let stem = bundle_stem(out);
    out.parent()
        .unwrap_or(Path::new(""))
        .join(format!("{stem}.truth.json"))
}

fn bundle_stem(out: &Path) -> String {
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_else(|| "scan".into());
    name.strip_suffix(".tar").unwrap_or(&name).to_string()
}

/// How far one hidden camera's return stands above the sensor's noise over a scan: what any
/// detector has to work with. Per frame, the camera's signal is the change its cat-eye
/// return makes to the phasor (`P1 + i P2`, electrons) at the pixel where that change is
/// largest, and its ratio to the noise of one phase output there (shot noise of the two
/// taps it differences, and their read noise) is the frame's signal-to-noise ratio.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraVisibility {
    /// The camera's index in the truth's list.
    pub camera: usize,
    /// Its lens diameter, millimetres.
    pub lens_mm: f64,
    /// Its full field of view, degrees.
    pub fov_deg: f64,
    /// Its cat-eye gain ([`crate::scene::HiddenCamera::retro_gain`]).
    pub retro_gain: f64,
    /// The highest frame's ratio.
    pub peak_snr: f64,
    /// The median frame's ratio.
    pub median_snr: f64,
    /// Frames whose ratio reaches 3.
    pub frames_over_3: usize,
    /// Frames whose ratio reaches 6.
    pub frames_over_6: usize,
}

impl Simulator {
    /// Each hidden camera's [`CameraVisibility`] over this scan's exact trajectory: every
    /// frame is rendered once without any camera and once with each camera alone.
    pub fn camera_visibility(&self) -> Vec<CameraVisibility> {
        let spec = &self.config.sensor;
        let model = &self.config.sensor_model;
        let renderer = |scene| Renderer {
            phenomena: Phenomena {
                camera_retro: true,
                ..self.config.phenomena
            },
            ..Renderer::new(scene, spec, model)
        };
        let mut without_cameras = self.scene.clone();
        without_cameras.cameras.clear();
        let one_camera: Vec<Scene> = self
            .scene
            .cameras
            .iter()
            .map(|cam| {
                let mut scene = self.scene.clone();
                scene.cameras = vec![*cam];
                scene
            })
            .collect();
        let read_var = if model.read_noise {
            model.read_noise_e * model.read_noise_e
        } else {
            0.0
        };
        let shot = if model.shot_noise { 1.0 } else { 0.0 };
        // Per frame, each camera's ratio: `[frames][cameras]`.
        let per_frame: Vec<Vec<f64>> = self
            .trajectory
            .par_iter()
            .map(|f| {
                let b = renderer(&without_cameras).render(&f.pose, f.time_s);
                one_camera
                    .iter()
                    .map(|scene| {
                        let a = renderer(scene).render(&f.pose, f.time_s);
                        let mut best = (0.0f64, 0.0f64);
                        for i in 0..a.re.len() {
                            let change = (a.re[i] - b.re[i]).hypot(a.im[i] - b.im[i]);
                            if change > best.0 {
                                // Each tap carries the offset; a phase output is the
                                // difference of two taps.
                                let offset = a.return_e[i] / (2.0 * model.modulation_contrast)
                                    + a.background_e[i];
                                let var = 2.0 * (shot * offset + read_var);
                                best = (change, change / var.max(1e-12).sqrt());
                            }
                        }
                        best.1
                    })
                    .collect()
            })
            .collect();
        self.scene
            .cameras
            .iter()
            .enumerate()
            .map(|(k, cam)| {
                let mut snr: Vec<f64> = per_frame.iter().map(|f| f[k]).collect();
                let over = |t: f64| snr.iter().filter(|r| **r >= t).count();
                let (frames_over_3, frames_over_6) = (over(3.0), over(6.0));
                snr.sort_by(f64::total_cmp);
                CameraVisibility {
                    camera: k,
                    lens_mm: cam.lens_diameter_m * 1e3,
                    fov_deg: cam.fov_deg,
                    retro_gain: cam.retro_gain,
                    peak_snr: snr.last().copied().unwrap_or(0.0),
                    median_snr: snr.get(snr.len() / 2).copied().unwrap_or(0.0),
                    frames_over_3,
                    frames_over_6,
                }
            })
            .collect()
    }

    /// Builds the scene and the trajectory of `config`.
    pub fn new(config: SimulationConfig) -> Self {
        let scene = Scene::build(&config.scene, config.seed);
        let sweep = config.sweep.clone().unwrap_or_else(|| {
            if config.scene.preset.is_tv() {
                SweepConfig::tv()
            } else {
                SweepConfig::phone()
            }
        });
        let trajectory = trajectory::sweep(&sweep, config.frames, config.seed);
        let tracked = trajectory::tracked_poses(&trajectory, &config.tracking, config.seed);
        Self {
            config,
            scene,
            trajectory,
            tracked,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &SimulationConfig {
        &self.config
    }

    /// The scene.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The exact trajectory.
    pub fn trajectory(&self) -> &[TrajectoryFrame] {
        &self.trajectory
    }

    /// The poses the manifest carries (tracked, noisy).
    pub fn tracked_poses(&self) -> &[Pose] {
        &self.tracked
    }

    /// The sensor as the manifest describes it (HDR widens the ADC range).
    pub fn written_sensor(&self) -> SensorSpec {
        let mut spec = self.config.sensor.clone();
        spec.adc_bits = self
            .config
            .sensor_model
            .output_adc_bits(&self.config.sensor);
        spec
    }

    fn renderer(&self) -> Renderer<'_> {
        Renderer {
            phenomena: self.config.phenomena,
            ..Renderer::new(&self.scene, &self.config.sensor, &self.config.sensor_model)
        }
    }

    /// The light reaching the sensor from `pose` at `time_s`.
    pub fn render_signal(&self, pose: &Pose, time_s: f64) -> SignalImage {
        self.renderer().render(pose, time_s)
    }

    /// The noise-free phase outputs from any pose and time.
    pub fn render_noise_free(&self, pose: &Pose, time_s: f64) -> PhaseFrame {
        let signal = self.render_signal(pose, time_s);
        self.noise_free_of(&signal)
    }

    fn noise_free_of(&self, signal: &SignalImage) -> PhaseFrame {
        let full = f32::from(self.written_sensor().full_scale_counts());
        self.config
            .sensor_model
            .expose_expected(signal, &self.config.sensor)
            .phase_frame(full)
    }

    fn noisy_of(&self, signal: &SignalImage, k: usize) -> TapFrame {
        let mut rng = SeededRng::new(self.config.seed, &[k as u64, 0xF4A3E]);
        self.config
            .sensor_model
            .expose(signal, &self.config.sensor, &mut rng)
    }

    /// Frame `k` as the sensor records it, with noise.
    pub fn noisy_frame(&self, k: usize) -> TapFrame {
        let f = &self.trajectory[k];
        self.noisy_of(&self.render_signal(&f.pose, f.time_s), k)
    }

    /// The truth of this scan.
    pub fn truth(&self, noise_free: Option<String>) -> Truth {
        let c = &self.config;
        Truth {
            format: TRUTH_FORMAT.into(),
            screen: self.scene.truth_screen(),
            cameras: self.scene.truth_cameras(),
            conditions: serde_json::json!({
                "preset": c.scene.preset.name(),
                "wall": c.scene.wall.name(),
                "ambient_lux": c.scene.ambient_lux,
                "protector": c.scene.protector.map(|p| p.name()).unwrap_or_else(|| "none".into()),
                "content": c.scene.content.name(),
                "seed": c.seed,
                "frames": c.frames,
                "encoding": c.encoding.name(),
                "poses_written": c.write_poses,
                "hdr": c.sensor_model.hdr.is_some(),
                "wall_distance_m": self.scene.wall_distance_m,
            }),
            noise_free,
            true_poses: self
                .trajectory
                .iter()
                .enumerate()
                .map(|(k, f)| TruthPose {
                    index: k as u64,
                    pose: f.pose,
                })
                .collect(),
            translucent_regions: self.scene.truth_regions(),
        }
    }

    /// Writes the bundle at `out` (directory or `.tar`), the truth at `truth_path` (default
    /// [`default_truth_path`]) and, if configured, the noise-free outputs beside the truth.
    /// `progress` is called once per frame written, from any thread.
    pub fn write(
        &self,
        out: &Path,
        truth_path: Option<&Path>,
        progress: &(dyn Fn() + Sync),
    ) -> Result<SimulationReport> {
        let start = Instant::now();
        let truth_path = truth_path
            .map(Path::to_path_buf)
            .unwrap_or_else(|| default_truth_path(out));
        let spec = self.written_sensor();
        let writer = BundleWriter::create(
            out,
            spec.clone(),
            self.config.encoding,
            self.config.scan_id.clone(),
        )?;
        let noise_free_name = format!("{}.noise_free", bundle_stem(out));
        let truth_dir = truth_path.parent().unwrap_or(Path::new("")).to_path_buf();
        let noise_free_dir = truth_dir.join(&noise_free_name);
        if self.config.write_noise_free {
            std::fs::create_dir_all(&noise_free_dir)
                .map_err(|e| BundleError::io(noise_free_dir.display().to_string(), e))?;
        }
        let results: Vec<Result<(crate::bundle::FrameEntry, u64, usize)>> =
            (0..self.trajectory.len())
                .into_par_iter()
                .map(|k| {
                    let f = &self.trajectory[k];
                    let signal = self.render_signal(&f.pose, f.time_s);
                    let taps = self.noisy_of(&signal, k);
                    let saturated = taps.saturated_count();
                    let pose = self.config.write_poses.then(|| self.tracked[k]);
                    let bytes = crate::bundle::encoding::encode(
                        self.config.encoding,
                        &FrameData::Taps(taps),
                        &spec,
                    )?;
                    let entry = writer.write_encoded(k as u64, f.time_s, pose, &bytes)?;
                    if self.config.write_noise_free {
                        let clean = self.noise_free_of(&signal);
                        let mut data = Vec::with_capacity(clean.len() * 3);
                        for i in 0..clean.len() {
                            data.extend_from_slice(&[clean.p1[i], clean.p2[i], clean.amplitude[i]]);
                        }
                        let npy_bytes =
                            npy::write_f32(&[spec.height as usize, spec.width as usize, 3], &data);
                        let path = noise_free_dir.join(format!("{k:06}.npy"));
                        std::fs::write(&path, npy_bytes)
                            .map_err(|e| BundleError::io(path.display().to_string(), e))?;
                    }
                    progress();
                    Ok((entry, bytes.len() as u64, saturated))
                })
                .collect();
        let mut entries = Vec::with_capacity(results.len());
        let mut bundle_bytes = 0;
        let mut saturated = 0;
        for r in results {
            let (entry, bytes, sat) = r?;
            entries.push(entry);
            bundle_bytes += bytes;
            saturated += sat;
        }
        writer.finish(entries)?;
        let noise_free = self
            .config
            .write_noise_free
            .then(|| format!("{noise_free_name}/"));
        self.truth(noise_free).write(&truth_path)?;
        let pixels = (self.trajectory.len() * spec.pixel_count()).max(1);
        Ok(SimulationReport {
            frames: self.trajectory.len(),
            seconds: start.elapsed().as_secs_f64(),
            bundle_bytes,
            saturated_share: saturated as f64 / pixels as f64,
            bundle: out.to_path_buf(),
            truth: truth_path,
        })
    }
}
