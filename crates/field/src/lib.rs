//! The Neural Infrared Reflectance Field (paper, section 4): a field over the slab around a
//! screen, trained on ToF phase outputs through the phase rendering equation, from which the
//! phase outputs of any pose and time can be rendered and along whose rays opacity,
//! transmittance and reflectance can be read.
//!
//! It knows nothing of services: it reads bundles through `nirf-tof` and computes with burn
//! (the `flex` CPU backend; `cuda` and `wgpu` behind this crate's features).
//!
//! Layout:
//! - [`slab`]: the box around the screen that the field covers, and pixel rays;
//! - [`depth_mask`]: the screen's mask from depth, where the wall is as dark as the panel;
//! - [`screen_prompt`]: an operator's point or corners marking the screen, placed in the world;
//! - [`model`]: the field (voxel features, reflectance MLPs, per-frame time codes);
//! - [`pose_smooth`]: tracked positions smoothed over the scan;
//! - [`outline_align`]: poses turned so that the screen's projection meets its outline;
//! - [`outline_depth`]: the screen plane's distance from its outline seen from many sides;
//! - [`pose_init`]: poses from the screen's plane and outline, for bundles without any;
//! - [`background_tilt`]: the tilt of those poses and of tracked ones, and the range of the
//!   former, from the wall behind the screen;
//! - [`pose_refine`]: per-frame se(3) pose corrections trained with the field;
//! - [`pose_register`]: frames registered against a frozen field by Gauss-Newton;
//! - [`render`]: rays through the field composited into phase outputs;
//! - [`host_render`]: a field read to the fused host renderer (`nirf-raymarch`), for renders
//!   that need no gradient;
//! - [`training`]: the loss and the optimiser loop;
//! - [`lobe_fill`]: the shared lobe's cells that training rays barely reach, filled from
//!   their neighbours;
//! - [`fit`]: a bundle to a trained field in one call (what the CLI and the worker share);
//! - [`query`]: the field along any ray, for the detector;
//! - [`scan`]: a bundle made ready for training, and the field's layout over its slab;
//! - [`quality`]: frames scored against the noise-free truth (held-out and training, per frame);
//! - [`checkpoint`]: trained fields saved and loaded, with a format version;
//! - [`density`]: the opacity grid, for meshes and volume views;
//! - [`device`]: compute devices by name;
//! - [`error`]: the errors, [`FieldError`].

pub mod background_tilt;
pub mod checkpoint;
pub mod density;
pub mod depth_mask;
pub mod device;
pub mod error;
pub mod fit;
pub mod host_render;
pub mod lobe_fill;
pub mod model;
pub mod outline_align;
pub mod outline_depth;
pub mod pose_init;
pub mod pose_refine;
pub mod pose_register;
pub mod pose_smooth;
pub mod quality;
pub mod query;
pub mod render;
pub mod scan;
pub mod screen_prompt;
pub mod slab;
pub mod training;

pub use error::{FieldError, Result};
pub use model::{FieldConfig, NirfField};
pub use slab::ScreenSlab;

#[cfg(test)]
mod density_tests {
    use crate::density::density_grid;
    use crate::model::{FieldConfig, SurfacePrior};
    use crate::render::{GridPlacement, Sampling};
    use crate::scan::FieldLayout;

    #[test]
    fn density_grid_holds_the_surface_sheet_where_the_field_starts_it() {
        let field = FieldConfig {
            grid: [6, 5, 8],
            features: 4,
            hidden: 8,
            time_code: 2,
            dir_octaves: 1,
            frames: 3,
            empty_raw_opacity: -6.0,
            surface: Some(SurfacePrior {
                z_index: 5.0,
                raw_opacity: 2.0,
            }),
            lobe: None,
        };
        let layout = FieldLayout {
            grid: GridPlacement {
                min: [-0.03, -0.025, -0.01],
                cell: [0.01, 0.01, 0.0025],
            },
            sampling: Sampling {
                samples: 16,
                sigma_scale: 100.0,
                modulation_hz: 20e6,
            },
            field: field.clone(),
        };
        let device = crate::device::inference_device("flex").expect("flex");
        let f = field.init(&device, 3);
        let d = density_grid(&f, &layout).expect("density");
        assert_eq!(d.sigma.len(), 6 * 5 * 8);
        assert!((d.origin[2] - (-0.01 + 0.00125)).abs() < 1e-12);
        for (x, y) in [(0, 0), (3, 2), (5, 4)] {
            let column: Vec<f32> = (0..8).map(|z| d.at(x, y, z)).collect();
            let peak = column
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .map(|p| p.0);
            assert_eq!(peak, Some(5), "{column:?}");
            // softplus(2) * 100 = 212.7 at the sheet, softplus(-6) * 100 = 0.25 elsewhere.
            assert!((column[5] - 212.7).abs() < 15.0, "{}", column[5]);
            assert!(column[0] < 1.0, "{}", column[0]);
        }
        assert!(d.quantile(0.5) < 1.0 && d.quantile(1.0) > 150.0);
    }
}
