//! Rays in the slab's local frame, and the small pose corrections that move them.

/// Rays in the slab's local frame, with where they cross the slab.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RayBatch {
    /// Origins, `[rays * 3]`.
    pub origins: Vec<f32>,
    /// Unit directions, `[rays * 3]`.
    pub dirs: Vec<f32>,
    /// Entry distance into the slab, metres, `[rays]`.
    pub t_near: Vec<f32>,
    /// Exit distance, metres, `[rays]`.
    pub t_far: Vec<f32>,
    /// The frame (time code) of each ray, `[rays]`.
    pub frame: Vec<i64>,
}

impl RayBatch {
    /// Number of rays.
    pub fn len(&self) -> usize {
        self.t_near.len()
    }

    /// Whether there are no rays.
    pub fn is_empty(&self) -> bool {
        self.t_near.is_empty()
    }

    /// Appends one ray.
    pub fn push(&mut self, origin: [f32; 3], dir: [f32; 3], t_near: f32, t_far: f32, frame: i64) {
        self.origins.extend_from_slice(&origin);
        self.dirs.extend_from_slice(&dir);
        self.t_near.push(t_near);
        self.t_far.push(t_far);
        self.frame.push(frame);
    }

    /// Appends every ray of `other`.
    pub fn extend(&mut self, other: &RayBatch) {
        self.origins.extend_from_slice(&other.origins);
        self.dirs.extend_from_slice(&other.dirs);
        self.t_near.extend_from_slice(&other.t_near);
        self.t_far.extend_from_slice(&other.t_far);
        self.frame.extend_from_slice(&other.frame);
    }

    /// The rays at `indices`.
    pub fn select(&self, indices: &[usize]) -> RayBatch {
        let mut out = RayBatch::default();
        for &i in indices {
            out.push(
                [
                    self.origins[3 * i],
                    self.origins[3 * i + 1],
                    self.origins[3 * i + 2],
                ],
                [self.dirs[3 * i], self.dirs[3 * i + 1], self.dirs[3 * i + 2]],
                self.t_near[i],
                self.t_far[i],
                self.frame[i],
            );
        }
        out
    }
}

/// A pose correction applied to one ray, as the renderers take it (first order): rotation
/// vector (radians) then translation (metres), slab-local frame.
pub type RayOffset = [f32; 6];

/// A pose correction in `f64` (rotation vector, then translation) as a ray's offset.
pub fn ray_offset(o: &[f64; 6]) -> RayOffset {
    o.map(|v| v as f32)
}

/// Direction `d` turned by the small rotation vector `w`, to first order: `d + w x d`.
pub fn turned(w: [f32; 3], d: [f32; 3]) -> [f32; 3] {
    [
        d[0] + w[1] * d[2] - w[2] * d[1],
        d[1] + w[2] * d[0] - w[0] * d[2],
        d[2] + w[0] * d[1] - w[1] * d[0],
    ]
}
