//! `nirf mesh`: the iso-surface of a trained field's density as binary glTF.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use nirf_field::density::density_grid;
use nirf_mesh::{ScalarGrid, iso_surface};

/// Arguments of `nirf mesh`.
#[derive(Debug, Args)]
pub struct MeshArgs {
    /// A checkpoint directory written by `nirf train`.
    model: PathBuf,
    /// Where to write the GLB.
    #[arg(long)]
    out: PathBuf,
    /// Opacity (1/m) of the surface; default halfway between the median and the 99.5th
    /// percentile of the grid's opacities (empty space and the screen's sheet).
    #[arg(long)]
    level: Option<f32>,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// Writes the mesh.
pub fn run(args: MeshArgs) -> anyhow::Result<()> {
    let device = nirf_field::device::inference_device("flex").context("the CPU device")?;
    let (field, meta) = nirf_field::checkpoint::load(&args.model, &device)
        .with_context(|| format!("loading {}", args.model.display()))?;
    let density = density_grid(&field, &meta.layout).context("reading the density grid")?;
    let level = match args.level {
        Some(l) => {
            anyhow::ensure!(
                l.is_finite() && l > 0.0,
                "--level {l}: expected a positive opacity in 1/m"
            );
            l
        }
        None => 0.5 * (density.quantile(0.5) + density.quantile(0.995)),
    };
    let grid = ScalarGrid {
        dims: density.dims,
        origin: density.origin.map(|v| v as f32),
        spacing: density.spacing.map(|v| v as f32),
        values: density.sigma.clone(),
    };
    let mesh = iso_surface(&grid, level).context("extracting the iso-surface")?;
    let glb = mesh
        .to_glb("field density")
        .context("encoding the mesh as glTF")?;
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    std::fs::write(&args.out, &glb).with_context(|| format!("writing {}", args.out.display()))?;
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "out": args.out.display().to_string(),
                "level": level,
                "vertices": mesh.positions.len(),
                "triangles": mesh.triangle_count(),
                "bytes": glb.len(),
                "grid": density.dims,
            })
        );
    } else {
        println!(
            "{}: {} triangles at opacity {level:.1}/m over a {}x{}x{} grid (slab-local metres), {} bytes",
            args.out.display(),
            mesh.triangle_count(),
            density.dims[0],
            density.dims[1],
            density.dims[2],
            glb.len()
        );
    }
    Ok(())
}
