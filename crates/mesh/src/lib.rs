//! Meshes of NIRF's results as binary glTF 2.0 (GLB), for operator dashboards and any glTF
//! viewer: the reflection grid over the screen with a score per cell, and the iso-surface of
//! the field's density grid.
//!
//! # Layout
//! - [`glb`]: [`TriangleMesh`] and its GLB encoding.
//! - [`grid`]: the reflection grid as a mesh of cells.
//! - [`iso`]: iso-surfaces of a scalar grid by marching tetrahedra.

pub mod glb;
pub mod grid;
pub mod iso;

pub use glb::{MeshError, TriangleMesh};
pub use grid::{GridMeshSpec, reflection_grid_mesh};
pub use iso::{ScalarGrid, iso_surface};
