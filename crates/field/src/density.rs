//! The field's opacity sampled at its grid's cell centres, for meshes (the iso-surface of the
//! density) and for anything else that wants the field as a volume.

use burn::tensor::activation;

use crate::error::{FieldError, Result};
use crate::model::NirfField;
use crate::scan::FieldLayout;

/// Opacity on a regular grid in the slab's local frame: `sigma` has `dims[0] * dims[1] *
/// dims[2]` values in 1/m, x fastest; value `(x, y, z)` is at `origin + spacing * (x, y, z)`.
#[derive(Debug, Clone, PartialEq)]
pub struct DensityGrid {
    /// Cells along local x, y, z.
    pub dims: [usize; 3],
    /// Centre of cell (0, 0, 0), metres, slab-local.
    pub origin: [f64; 3],
    /// Cell size, metres.
    pub spacing: [f64; 3],
    /// Opacity, 1/m.
    pub sigma: Vec<f32>,
}

impl DensityGrid {
    /// The value at cell `(x, y, z)`.
    pub fn at(&self, x: usize, y: usize, z: usize) -> f32 {
        self.sigma[x + self.dims[0] * (y + self.dims[1] * z)]
    }

    /// The `q`-quantile (0 to 1) of the opacities.
    pub fn quantile(&self, q: f64) -> f32 {
        let mut v = self.sigma.clone();
        v.sort_by(f32::total_cmp);
        let i = ((v.len().saturating_sub(1)) as f64 * q.clamp(0.0, 1.0)).round() as usize;
        v.get(i).copied().unwrap_or(0.0)
    }
}

/// The field's opacity at every cell centre: `softplus(raw) * sigma_scale`, exactly what the
/// renderer interpolates between.
pub fn density_grid(field: &NirfField, layout: &FieldLayout) -> Result<DensityGrid> {
    let grid = field.grid.val();
    let [cells, _] = grid.dims();
    if cells != layout.field.cells() {
        return Err(FieldError::Data(format!(
            "the field has {cells} cells, its layout {}",
            layout.field.cells()
        )));
    }
    let sigma = activation::softplus(grid.slice([0..cells, 0..1]), 1.0)
        .mul_scalar(layout.sampling.sigma_scale)
        .reshape([cells])
        .into_data()
        .try_to_vec::<f32>()
        .map_err(|e| FieldError::Data(format!("reading the density grid: {e:?}")))?;
    let g = &layout.grid;
    Ok(DensityGrid {
        dims: layout.field.grid,
        origin: std::array::from_fn(|a| g.min[a] + 0.5 * g.cell[a]),
        spacing: g.cell,
        sigma,
    })
}
