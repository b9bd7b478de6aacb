//! The analytic renderer: the light that reaches every pixel for one sensor pose.
//!
//! Rays are intersected with planes (the panel and its frame, the wall, the surface behind a
//! glass wall) and with small discs (translucent windows, camera lenses); every return is a
//! closed-form lobe. A pixel's returns are added as phasors, so a pixel that sees two
//! surfaces at different depths (a window and the camera behind it, glass and the room
//! behind it) reads a mixed phase. Each phenomenon can be switched off ([`Phenomena`]), which
//! is how tests show what each one does.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::phasor;
use crate::pose::Pose;
use crate::scene::content::{MODULATED_SHARE, WHITE_LEAK_E};
use crate::scene::lobe::Lobe;
use crate::scene::protector::PROTECTOR_GAP_M;
use crate::scene::{HiddenCamera, Scene, TranslucentRegion};
use crate::seeded_rng::SeededRng;
use crate::sensor::{SensorModel, SensorSpec, SignalImage};

/// Which parts of the light model are on. All are on by default.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct Phenomena {
    /// The panel's specular highlight (the core blob of its lobe; the frame's gloss too).
    pub panel_specular: bool,
    /// The pixel-structure pattern around the highlight (the rest of the lobe).
    pub panel_pattern: bool,
    /// The dark panel's weak diffuse return (and its frame's).
    pub panel_diffuse: bool,
    /// The retro-reflection of a translucent window's surface (the first, small reflection
    /// of Observation 1).
    pub surface_retro: bool,
    /// The cat-eye retro-reflection of hidden cameras (the second, larger one).
    pub camera_retro: bool,
    /// A window's edge cutting off the lens behind it at oblique views.
    pub window_vignetting: bool,
    /// The background wall (and what lies behind glass).
    pub wall: bool,
    /// The protector's reflection and filtering.
    pub protector: bool,
    /// The display's in-band emission.
    pub content: bool,
    /// Ambient light's unmodulated electrons.
    pub ambient: bool,
}

impl Default for Phenomena {
    fn default() -> Self {
        Self {
            panel_specular: true,
            panel_pattern: true,
            panel_diffuse: true,
            surface_retro: true,
            camera_retro: true,
            window_vignetting: true,
            wall: true,
            protector: true,
            content: true,
            ambient: true,
        }
    }
}

/// Renders frames of a scene as a sensor sees them.
#[derive(Debug, Clone)]
pub struct Renderer<'a> {
    /// The scene.
    pub scene: &'a Scene,
    /// The sensor.
    pub spec: &'a SensorSpec,
    /// How the sensor turns light into taps.
    pub model: &'a SensorModel,
    /// What is switched on.
    pub phenomena: Phenomena,
}

/// Albedo and lobe of the dark frame around the active area.
const BEZEL_ALBEDO: f64 = 0.05;

/// The area of the intersection of two discs of radii `r1`, `r2` whose centres are `d` apart.
pub fn disc_overlap_area(r1: f64, r2: f64, d: f64) -> f64 {
    use std::f64::consts::PI;
    if d >= r1 + r2 {
        return 0.0;
    }
    if d <= (r1 - r2).abs() {
        let r = r1.min(r2);
        return PI * r * r;
    }
    let a1 = ((d * d + r1 * r1 - r2 * r2) / (2.0 * d * r1))
        .clamp(-1.0, 1.0)
        .acos();
    let a2 = ((d * d + r2 * r2 - r1 * r1) / (2.0 * d * r2))
        .clamp(-1.0, 1.0)
        .acos();
    let tri = 0.5
        * ((-d + r1 + r2) * (d + r1 - r2) * (d - r1 + r2) * (d + r1 + r2))
            .max(0.0)
            .sqrt();
    r1 * r1 * a1 + r2 * r2 * a2 - tri
}

/// The weight of a camera's retro-reflection at `alpha` from its axis, for a full field of
/// view `fov_deg`: 1 well inside the cone, fading to 0 at its edge.
pub fn fov_weight(alpha_rad: f64, fov_deg: f64) -> f64 {
    let half = (0.5 * fov_deg).to_radians();
    let inner = 0.7 * half;
    if alpha_rad <= inner {
        1.0
    } else if alpha_rad >= half {
        0.0
    } else {
        let t = (alpha_rad - inner) / (half - inner);
        let c = (0.5 * std::f64::consts::PI * t).cos();
        c * c
    }
}

impl<'a> Renderer<'a> {
    /// A renderer with every phenomenon on.
    pub fn new(scene: &'a Scene, spec: &'a SensorSpec, model: &'a SensorModel) -> Self {
        Self {
            scene,
            spec,
            model,
            phenomena: Phenomena::default(),
        }
    }

    fn panel_lobe(&self) -> Lobe {
        let lobe = &self.scene.panel.lobe;
        match (self.phenomena.panel_specular, self.phenomena.panel_pattern) {
            (true, true) => lobe.clone(),
            (true, false) => Lobe {
                blobs: lobe.blobs.iter().take(1).copied().collect(),
                lattices: vec![],
            },
            (false, true) => Lobe {
                blobs: lobe.blobs.iter().skip(1).copied().collect(),
                lattices: lobe.lattices.clone(),
            },
            (false, false) => Lobe::default(),
        }
    }

    fn protector_transmittance(&self, theta: f64) -> f64 {
        match (self.scene.protector, self.phenomena.protector) {
            (Some(p), true) => p.transmittance(theta),
            _ => 1.0,
        }
    }

    /// The light reaching every pixel from `pose` at time `time_s`, after the optics'
    /// point spread.
    pub fn render(&self, pose: &Pose, time_s: f64) -> SignalImage {
        let (w, h) = (self.spec.width as usize, self.spec.height as usize);
        let mut img = SignalImage::zeros(w, h);
        let iso = pose.isometry();
        let o = iso.translation.vector;
        let rot = iso.rotation;
        let k_ill = self.model.illumination_e_m2;
        let f_mod = self.spec.modulation_hz;
        let scene = self.scene;
        let panel = &scene.panel;
        let (hw, hh) = (0.5 * panel.width_m, 0.5 * panel.height_m);
        let (bw, bh) = (hw + panel.bezel_m, hh + panel.bezel_m);
        let panel_lobe = self.panel_lobe();
        let bezel_lobe = Lobe::simple(0.12, 0.3);
        let wall_lobe = scene.wall.lobe();
        let protector_lobe = scene
            .protector
            .filter(|_| self.phenomena.protector)
            .map(|p| p.lobe());
        let ambient = if self.phenomena.ambient {
            self.model.ambient_e_per_lux * scene.ambient_lux
        } else {
            0.0
        };
        let base_t2 = panel.base_transmittance * panel.base_transmittance;
        // The display's frame-varying spurious signal: one phase per frame.
        let content_phase = SeededRng::new(scene.texture_seed, &[time_s.to_bits(), 0xC0]).uniform()
            * std::f64::consts::TAU;
        let intr = self.spec.intrinsics;

        for v in 0..h {
            for u in 0..w {
                let idx = v * w + u;
                let rc = intr.ray_camera(u as f64, v as f64);
                let d = (rot * Vector3::new(rc[0], rc[1], rc[2])).normalize();
                if d.z <= 1e-6 {
                    continue; // looking away from the screen and the wall
                }
                let cos_t = d.z;
                let theta = cos_t.clamp(-1.0, 1.0).acos();
                let (ax, ay) = (-d.x / d.z, -d.y / d.z);
                let t = -o.z / d.z;
                let p = o + d * t;
                if t > 0.0 && p.x.abs() <= bw && p.y.abs() <= bh {
                    let inv_t2 = 1.0 / (t * t);
                    if p.x.abs() <= hw && p.y.abs() <= hh {
                        let film = self.protector_transmittance(theta);
                        let f2 = film * film;
                        if let Some(lobe) = &protector_lobe {
                            let a = k_ill * lobe.eval(ax, ay) * inv_t2;
                            img.add_return(idx, a, t - PROTECTOR_GAP_M / cos_t, f_mod);
                        }
                        let mut a = k_ill * panel_lobe.eval(ax, ay) * inv_t2;
                        if self.phenomena.panel_diffuse {
                            a += k_ill * panel.diffuse_albedo * cos_t * inv_t2;
                        }
                        img.add_return(idx, a * f2, t, f_mod);
                        let mut seen_albedo = panel.diffuse_albedo;
                        if self.phenomena.wall && base_t2 > 1e-3 {
                            // A translucent panel shows the wall behind it, attenuated twice.
                            let tw = (scene.wall_distance_m - o.z) / d.z;
                            let pw = o + d * tw;
                            let alb = scene.wall.albedo(pw.x, pw.y, scene.texture_seed);
                            img.add_return(
                                idx,
                                k_ill * alb * cos_t * base_t2 * f2 / (tw * tw),
                                tw,
                                f_mod,
                            );
                            seen_albedo += alb * base_t2;
                        }
                        img.background_e[idx] += ambient * seen_albedo;
                        if self.phenomena.content {
                            let uv = scene.screen_uv(&p);
                            let leak = WHITE_LEAK_E
                                * scene
                                    .content
                                    .emission(uv[0], uv[1], time_s, scene.texture_seed)
                                * film;
                            img.background_e[idx] += leak;
                            let m = MODULATED_SHARE * leak;
                            img.re[idx] += m * content_phase.cos();
                            img.im[idx] += m * content_phase.sin();
                            img.return_e[idx] += m;
                        }
                    } else {
                        let mut a = 0.0;
                        if self.phenomena.panel_diffuse {
                            a += k_ill * BEZEL_ALBEDO * cos_t * inv_t2;
                        }
                        if self.phenomena.panel_specular {
                            a += k_ill * bezel_lobe.eval(ax, ay) * inv_t2;
                        }
                        img.add_return(idx, a, t, f_mod);
                        img.background_e[idx] += ambient * BEZEL_ALBEDO;
                    }
                } else if self.phenomena.wall {
                    let tw = (scene.wall_distance_m - o.z) / d.z;
                    if tw <= 0.0 {
                        continue;
                    }
                    let pw = o + d * tw;
                    let alb = scene.wall.albedo(pw.x, pw.y, scene.texture_seed);
                    let a = k_ill * (alb * cos_t + wall_lobe.eval(ax, ay)) / (tw * tw);
                    img.add_return(idx, a, tw, f_mod);
                    let mut seen_albedo = alb;
                    let tr = scene.wall.transmittance();
                    if tr > 0.0 {
                        let tf = (scene.wall_distance_m + scene.behind_glass_m - o.z) / d.z;
                        let behind_albedo = 0.5;
                        img.add_return(
                            idx,
                            k_ill * behind_albedo * cos_t * tr * tr / (tf * tf),
                            tf,
                            f_mod,
                        );
                        seen_albedo += behind_albedo * tr;
                    }
                    img.background_e[idx] += ambient * seen_albedo;
                }
            }
        }

        for (k, region) in scene.regions.iter().enumerate() {
            if self.phenomena.surface_retro {
                self.render_window_surface(&mut img, pose, region);
            }
            if self.phenomena.camera_retro {
                for cam in scene.cameras.iter().filter(|c| c.region == k) {
                    self.render_camera(&mut img, pose, region, cam);
                }
            }
        }
        img.blur(self.model.psf_sigma_px);
        img
    }

    /// The small retro-reflection of a window's surface.
    fn render_window_surface(
        &self,
        img: &mut SignalImage,
        pose: &Pose,
        region: &TranslucentRegion,
    ) {
        let q = self.scene.screen_point(region.screen_uv);
        let v = pose.position() - q;
        let dist = v.norm();
        let cos_t = -v.z / dist;
        if cos_t <= 0.0 {
            return;
        }
        let film = self.protector_transmittance(cos_t.acos());
        let r = 0.5 * region.diameter_m;
        let area = std::f64::consts::PI * r * r;
        let intr = &self.spec.intrinsics;
        let power = self.model.illumination_e_m2
            * region.surface_retro_gain
            * area
            * intr.fx
            * intr.fy
            * cos_t
            * film
            * film
            / dist.powi(4);
        deposit_disc(img, pose, self.spec, &q, r * cos_t.sqrt(), power, dist);
    }

    /// The cat-eye return of a camera behind its window.
    fn render_camera(
        &self,
        img: &mut SignalImage,
        pose: &Pose,
        region: &TranslucentRegion,
        cam: &HiddenCamera,
    ) {
        let scene = self.scene;
        let c = scene.camera_position(cam);
        let o = pose.position();
        let v = o - c;
        let dist = v.norm();
        let dir = v / dist;
        let cos_t = -dir.z;
        if cos_t <= 0.0 {
            return;
        }
        let axis = Vector3::from(cam.axis);
        let alpha = dir.dot(&axis).clamp(-1.0, 1.0).acos();
        let weight = fov_weight(alpha, cam.fov_deg);
        if weight <= 0.0 {
            return;
        }
        let r_lens = 0.5 * cam.lens_diameter_m;
        let panel = &scene.panel;
        let t2 = if self.phenomena.window_vignetting {
            // Where the line of sight crosses the surface, relative to the window's centre.
            let s = cam.depth_m / (cam.depth_m - o.z);
            let cross = c + (o - c) * s;
            let q = scene.screen_point(region.screen_uv);
            let offset = (cross - q).xy().norm();
            let lens_area = std::f64::consts::PI * r_lens * r_lens;
            let frac = (disc_overlap_area(r_lens, 0.5 * region.diameter_m, offset) / lens_area)
                .clamp(0.0, 1.0);
            let tr = region.transmittance;
            let tb = panel.base_transmittance;
            frac * tr * tr + (1.0 - frac) * tb * tb
        } else {
            region.transmittance * region.transmittance
        };
        let film = self.protector_transmittance(cos_t.acos());
        let intr = &self.spec.intrinsics;
        let area = std::f64::consts::PI * r_lens * r_lens;
        let power = self.model.illumination_e_m2
            * cam.retro_gain
            * area
            * intr.fx
            * intr.fy
            * cos_t
            * t2
            * film
            * film
            * weight
            / dist.powi(4);
        deposit_disc(
            img,
            pose,
            self.spec,
            &c,
            r_lens * cos_t.sqrt(),
            power,
            dist + 0.5 * scene.internal_path_m,
        );
    }
}

/// Adds a return of total correlation amplitude `power_e` from a small disc of radius
/// `radius_m` centred at world point `centre`, at radial distance `distance_m`, spread over
/// the pixels its image covers (bilinearly when it is smaller than a pixel).
fn deposit_disc(
    img: &mut SignalImage,
    pose: &Pose,
    spec: &SensorSpec,
    centre: &Vector3<f64>,
    radius_m: f64,
    power_e: f64,
    distance_m: f64,
) {
    if power_e <= 0.0 {
        return;
    }
    let pc = pose.world_to_camera(centre);
    let Some((u, v)) = spec.intrinsics.project([pc.x, pc.y, pc.z]) else {
        return;
    };
    let (w, h) = (img.width as isize, img.height as isize);
    let r_px = radius_m * spec.intrinsics.fx / pc.z;
    let phi = phasor::phase_from_distance(distance_m, spec.modulation_hz);
    let (s, c) = phi.sin_cos();
    let mut put = |x: isize, y: isize, share: f64| {
        if x >= 0 && y >= 0 && x < w && y < h && share > 0.0 {
            let idx = (y * w + x) as usize;
            let a = power_e * share;
            img.re[idx] += a * c;
            img.im[idx] += a * s;
            img.return_e[idx] += a;
        }
    };
    if r_px < 0.75 {
        let (x0, y0) = (u.floor(), v.floor());
        let (fx, fy) = (u - x0, v - y0);
        let (x0, y0) = (x0 as isize, y0 as isize);
        put(x0, y0, (1.0 - fx) * (1.0 - fy));
        put(x0 + 1, y0, fx * (1.0 - fy));
        put(x0, y0 + 1, (1.0 - fx) * fy);
        put(x0 + 1, y0 + 1, fx * fy);
        return;
    }
    // Larger discs: coverage of each pixel by 4x4 samples (pixel (x, y) spans x +- 0.5).
    let n = 4;
    let (x_lo, x_hi) = ((u - r_px).floor() as isize, (u + r_px).ceil() as isize);
    let (y_lo, y_hi) = ((v - r_px).floor() as isize, (v + r_px).ceil() as isize);
    let mut cover = Vec::new();
    let mut total = 0.0;
    for y in y_lo..=y_hi {
        for x in x_lo..=x_hi {
            let mut inside = 0;
            for j in 0..n {
                for i in 0..n {
                    let sx = x as f64 - 0.5 + (i as f64 + 0.5) / n as f64;
                    let sy = y as f64 - 0.5 + (j as f64 + 0.5) / n as f64;
                    if (sx - u).hypot(sy - v) <= r_px {
                        inside += 1;
                    }
                }
            }
            if inside > 0 {
                cover.push((x, y, f64::from(inside)));
                total += f64::from(inside);
            }
        }
    }
    for (x, y, k) in cover {
        put(x, y, k / total);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn disc_overlap_matches_hand_computed_cases() {
        let pi = std::f64::consts::PI;
        assert!((disc_overlap_area(1.0, 1.0, 0.0) - pi).abs() < 1e-12);
        assert_eq!(disc_overlap_area(1.0, 1.0, 2.0), 0.0);
        assert!((disc_overlap_area(1.0, 3.0, 1.0) - pi).abs() < 1e-12);
        // Two unit discs one radius apart: 2 pi / 3 - sqrt(3) / 2.
        let lens = disc_overlap_area(1.0, 1.0, 1.0);
        assert!(
            (lens - (2.0 * pi / 3.0 - 3f64.sqrt() / 2.0)).abs() < 1e-12,
            "{lens}"
        );
    }

    #[test]
    fn fov_weight_is_one_inside_and_zero_outside_the_cone() {
        assert_eq!(fov_weight(0.0, 78.0), 1.0);
        assert_eq!(fov_weight(30f64.to_radians(), 60.0), 0.0);
        let edge = fov_weight(35f64.to_radians(), 78.0);
        assert!(edge > 0.0 && edge < 1.0, "{edge}");
    }
}
