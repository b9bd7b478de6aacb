//! The view direction as the field sees it: its slopes against the screen's normal, and
//! their sine encoding for the reflectance MLPs.

/// The slopes of a unit local-frame direction `d` (pointing from the sensor into the scene)
/// against the screen's normal: those of `-d`, `(-d_x / |d_z|, -d_y / |d_z|)`, with `|d_z|`
/// held at 0.05 at least, as the specular lobes of the screen are shaped in them.
pub fn slopes(d: [f32; 3]) -> [f32; 2] {
    let cz = d[2].abs().max(0.05);
    [-d[0] / cz, -d[1] / cz]
}

/// Length of the direction encoding with `octaves` octaves: the direction itself, then `sin`
/// and `cos` of each slope at each octave.
pub fn encoding_len(octaves: usize) -> usize {
    3 + 4 * octaves
}

/// Appends the direction encoding of `d` with `octaves` octaves to `out`
/// ([`encoding_len`] values).
pub fn encode(d: [f32; 3], octaves: usize, out: &mut Vec<f32>) {
    out.extend_from_slice(&d);
    let [ax, ay] = slopes(d);
    for k in 0..octaves {
        let f = std::f32::consts::PI * (1u32 << k) as f32;
        out.extend_from_slice(&[
            (f * ax).sin(),
            (f * ax).cos(),
            (f * ay).sin(),
            (f * ay).cos(),
        ]);
    }
}
