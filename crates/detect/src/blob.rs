//! Connected components of a pixel mask (4-connectivity, as LAPD's filter uses), with the
//! figures both stages and the baseline test: area, bounding box, centroid, peak.

use nirf_tof::frame::components4;

/// One connected component.
#[derive(Debug, Clone, PartialEq)]
pub struct Blob {
    /// Pixel indices (`v * width + u`), in the order the fill found them.
    pub pixels: Vec<usize>,
    /// Bounding box: `[u_min, v_min, u_max, v_max]`, inclusive.
    pub bbox: [usize; 4],
    /// Weighted centroid `(u, v)`, pixels (weights from the score image).
    pub centroid: [f64; 2],
    /// The largest score in the blob.
    pub peak: f32,
    /// Pixel index of the peak.
    pub peak_pixel: usize,
}

impl Blob {
    /// Number of pixels.
    pub fn area(&self) -> usize {
        self.pixels.len()
    }

    /// Bounding-box width, pixels.
    pub fn width(&self) -> usize {
        self.bbox[2] - self.bbox[0] + 1
    }

    /// Bounding-box height, pixels.
    pub fn height(&self) -> usize {
        self.bbox[3] - self.bbox[1] + 1
    }
}

/// The 4-connected components of `mask` (`width * height`, row-major), each with its centroid
/// weighted by `score` (clamped at zero; unweighted where all weights vanish).
pub fn connected_components(mask: &[bool], score: &[f32], width: usize) -> Vec<Blob> {
    components4(mask, width)
        .into_iter()
        .map(|pixels| describe(pixels, score, width))
        .collect()
}

fn describe(pixels: Vec<usize>, score: &[f32], width: usize) -> Blob {
    let mut bbox = [usize::MAX, usize::MAX, 0, 0];
    let (mut sw, mut su, mut sv) = (0.0f64, 0.0f64, 0.0f64);
    let (mut peak, mut peak_pixel) = (f32::NEG_INFINITY, pixels[0]);
    for &i in &pixels {
        let (u, v) = (i % width, i / width);
        bbox = [
            bbox[0].min(u),
            bbox[1].min(v),
            bbox[2].max(u),
            bbox[3].max(v),
        ];
        let s = score.get(i).copied().unwrap_or(0.0);
        let w = f64::from(s.max(0.0));
        sw += w;
        su += w * u as f64;
        sv += w * v as f64;
        if s > peak {
            (peak, peak_pixel) = (s, i);
        }
    }
    let centroid = if sw > 0.0 {
        [su / sw, sv / sw]
    } else {
        let k = pixels.len() as f64;
        [
            pixels.iter().map(|i| (i % width) as f64).sum::<f64>() / k,
            pixels.iter().map(|i| (i / width) as f64).sum::<f64>() / k,
        ]
    };
    Blob {
        pixels,
        bbox,
        centroid,
        peak,
        peak_pixel,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mask(rows: &[&str]) -> (Vec<bool>, usize) {
        let w = rows[0].len();
        (
            rows.iter()
                .flat_map(|r| r.chars().map(|c| c == '#'))
                .collect(),
            w,
        )
    }

    #[test]
    fn diagonal_neighbours_are_separate_components_under_4_connectivity() {
        let (m, w) = mask(&["#....", ".#...", "..###", "....#"]);
        let blobs = connected_components(&m, &vec![1.0; m.len()], w);
        let mut areas: Vec<usize> = blobs.iter().map(Blob::area).collect();
        areas.sort_unstable();
        assert_eq!(areas, vec![1, 1, 4]);
        let big = blobs.iter().find(|b| b.area() == 4).expect("the L");
        assert_eq!(big.bbox, [2, 2, 4, 3]);
        assert_eq!((big.width(), big.height()), (3, 2));
    }

    #[test]
    fn the_centroid_is_weighted_by_the_score_and_the_peak_is_found() {
        let (m, w) = mask(&["###"]);
        let blobs = connected_components(&m, &[1.0, 1.0, 2.0], w);
        assert_eq!(blobs.len(), 1);
        let b = &blobs[0];
        // (0*1 + 1*1 + 2*2) / 4 = 1.25.
        assert!((b.centroid[0] - 1.25).abs() < 1e-12 && b.centroid[1].abs() < 1e-12);
        assert_eq!((b.peak, b.peak_pixel), (2.0, 2));
    }
}
