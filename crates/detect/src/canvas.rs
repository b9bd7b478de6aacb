//! A small raster canvas for the PNG report and the evaluation's charts: lines, filled
//! boxes and text in a 5 x 7 pixel font (upper case, digits and common punctuation; lower
//! case is drawn as upper case, anything else as a blank).

use nirf_tof::preview::RgbImage;

/// The glyphs: seven rows of five bits each (bit 4 is the left column).
const GLYPHS: [(char, [u8; 7]); 47] = [
    ('A', [14, 17, 17, 31, 17, 17, 17]),
    ('B', [30, 17, 17, 30, 17, 17, 30]),
    ('C', [14, 17, 16, 16, 16, 17, 14]),
    ('D', [28, 18, 17, 17, 17, 18, 28]),
    ('E', [31, 16, 16, 30, 16, 16, 31]),
    ('F', [31, 16, 16, 30, 16, 16, 16]),
    ('G', [14, 17, 16, 23, 17, 17, 15]),
    ('H', [17, 17, 17, 31, 17, 17, 17]),
    ('I', [14, 4, 4, 4, 4, 4, 14]),
    ('J', [7, 2, 2, 2, 2, 18, 12]),
    ('K', [17, 18, 20, 24, 20, 18, 17]),
    ('L', [16, 16, 16, 16, 16, 16, 31]),
    ('M', [17, 27, 21, 21, 17, 17, 17]),
    ('N', [17, 17, 25, 21, 19, 17, 17]),
    ('O', [14, 17, 17, 17, 17, 17, 14]),
    ('P', [30, 17, 17, 30, 16, 16, 16]),
    ('Q', [14, 17, 17, 17, 21, 18, 13]),
    ('R', [30, 17, 17, 30, 20, 18, 17]),
    ('S', [15, 16, 16, 14, 1, 1, 30]),
    ('T', [31, 4, 4, 4, 4, 4, 4]),
    ('U', [17, 17, 17, 17, 17, 17, 14]),
    ('V', [17, 17, 17, 17, 17, 10, 4]),
    ('W', [17, 17, 17, 21, 21, 21, 10]),
    ('X', [17, 17, 10, 4, 10, 17, 17]),
    ('Y', [17, 17, 17, 10, 4, 4, 4]),
    ('Z', [31, 1, 2, 4, 8, 16, 31]),
    ('0', [14, 17, 19, 21, 25, 17, 14]),
    ('1', [4, 12, 4, 4, 4, 4, 14]),
    ('2', [14, 17, 1, 2, 4, 8, 31]),
    ('3', [31, 2, 4, 2, 1, 17, 14]),
    ('4', [2, 6, 10, 18, 31, 2, 2]),
    ('5', [31, 16, 30, 1, 1, 17, 14]),
    ('6', [6, 8, 16, 30, 17, 17, 14]),
    ('7', [31, 1, 2, 4, 8, 8, 8]),
    ('8', [14, 17, 17, 14, 17, 17, 14]),
    ('9', [14, 17, 17, 15, 1, 2, 12]),
    ('%', [24, 25, 2, 4, 8, 19, 3]),
    ('-', [0, 0, 0, 31, 0, 0, 0]),
    ('+', [0, 4, 4, 31, 4, 4, 0]),
    ('.', [0, 0, 0, 0, 0, 12, 12]),
    (',', [0, 0, 0, 0, 12, 4, 8]),
    (':', [0, 12, 12, 0, 12, 12, 0]),
    ('/', [0, 1, 2, 4, 8, 16, 0]),
    ('(', [2, 4, 8, 8, 8, 4, 2]),
    (')', [8, 4, 2, 2, 2, 4, 8]),
    ('=', [0, 0, 31, 0, 31, 0, 0]),
    ('_', [0, 0, 0, 0, 0, 0, 31]),
];

/// Horizontal advance of one glyph, in font pixels (five wide and a gap).
pub(crate) const GLYPH_ADVANCE: i64 = 6;
/// Height of one glyph, in font pixels.
pub(crate) const GLYPH_HEIGHT: i64 = 7;

/// A canvas over an [`RgbImage`].
pub(crate) struct Canvas(pub(crate) RgbImage);

impl Canvas {
    /// A `width` x `height` canvas of the background colour.
    pub(crate) fn blank(width: u32, height: u32) -> Self {
        Self::filled(width, height, [16, 16, 16])
    }

    /// A `width` x `height` canvas of colour `c`.
    pub(crate) fn filled(width: u32, height: u32, c: [u8; 3]) -> Self {
        let mut data = Vec::with_capacity((width * height * 3) as usize);
        for _ in 0..width * height {
            data.extend_from_slice(&c);
        }
        Self(RgbImage {
            width,
            height,
            data,
        })
    }

    /// Sets one pixel; outside the canvas does nothing.
    pub(crate) fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && x < i64::from(self.0.width) && y < i64::from(self.0.height) {
            let i = ((y as u32 * self.0.width + x as u32) * 3) as usize;
            self.0.data[i..i + 3].copy_from_slice(&c);
        }
    }

    /// A one-pixel line from `a` to `b`.
    pub(crate) fn line(&mut self, a: [f64; 2], b: [f64; 2], c: [u8; 3]) {
        let steps = ((b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil() as i64).clamp(1, 4000);
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            self.put(
                (a[0] + (b[0] - a[0]) * t).round() as i64,
                (a[1] + (b[1] - a[1]) * t).round() as i64,
                c,
            );
        }
    }

    /// A closed outline through `points`.
    pub(crate) fn polygon(&mut self, points: &[[f64; 2]], c: [u8; 3]) {
        for k in 0..points.len() {
            self.line(points[k], points[(k + 1) % points.len()], c);
        }
    }

    /// A filled box with its top-left corner at `(x0, y0)`.
    pub(crate) fn fill(&mut self, x0: i64, y0: i64, w: i64, h: i64, c: [u8; 3]) {
        for y in y0..y0 + h {
            for x in x0..x0 + w {
                self.put(x, y, c);
            }
        }
    }

    /// `text` with its top-left corner at `(x, y)`, `scale` canvas pixels per font pixel.
    pub(crate) fn text(&mut self, x: i64, y: i64, text: &str, scale: i64, c: [u8; 3]) {
        let mut cx = x;
        for ch in text.chars() {
            let ch = ch.to_ascii_uppercase();
            if let Some((_, rows)) = GLYPHS.iter().find(|g| g.0 == ch) {
                for (r, bits) in rows.iter().enumerate() {
                    for col in 0..5 {
                        if bits & (16 >> col) != 0 {
                            self.fill(cx + col * scale, y + r as i64 * scale, scale, scale, c);
                        }
                    }
                }
            }
            cx += GLYPH_ADVANCE * scale;
        }
    }

    /// The width `text` takes at `scale`, canvas pixels.
    pub(crate) fn text_width(text: &str, scale: i64) -> i64 {
        (text.chars().count() as i64 * GLYPH_ADVANCE - 1).max(0) * scale
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lit(canvas: &Canvas) -> usize {
        canvas.0.data.chunks(3).filter(|p| p[0] == 255).count()
    }

    #[test]
    fn glyphs_draw_their_dots_and_unknown_characters_nothing() {
        let mut canvas = Canvas::blank(40, 10);
        // `1` has 10 dots, `-` has 5, and lower case draws as upper case.
        canvas.text(0, 0, "1", 1, [255, 0, 0]);
        assert_eq!(lit(&canvas), 10);
        canvas.text(10, 0, "-", 1, [255, 0, 0]);
        assert_eq!(lit(&canvas), 15);
        let (mut upper, mut lower) = (Canvas::blank(10, 10), Canvas::blank(10, 10));
        upper.text(0, 0, "A", 1, [255, 0, 0]);
        lower.text(0, 0, "a", 1, [255, 0, 0]);
        assert_eq!(upper.0.data, lower.0.data);
        let mut other = Canvas::blank(10, 10);
        other.text(0, 0, "\u{e9}", 2, [255, 0, 0]);
        assert_eq!(lit(&other), 0);
        assert_eq!(Canvas::text_width("ab", 2), 22);
    }

    #[test]
    fn every_glyph_is_distinct_and_fits_five_columns() {
        for (k, (ch, rows)) in GLYPHS.iter().enumerate() {
            assert!(rows.iter().all(|r| *r < 32), "{ch}");
            assert!(
                GLYPHS[k + 1..].iter().all(|(o, r)| o != ch && r != rows),
                "{ch}"
            );
        }
    }
}
