//! A small RGB canvas for the pictures geoff3d writes (plan plots, cloud previews): lines,
//! boxes, dots and digits, saved as PNG. Deliberately tiny: no fonts, no system dependencies.

use crate::error::{IoError, Result};
use std::path::Path;

/// An RGB image being drawn on.
#[derive(Clone, Debug)]
pub struct Canvas {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<[u8; 3]>,
}

/// 3×5 digit glyphs, one row per u8 (3 low bits, MSB = left column).
const DIGITS: [[u8; 5]; 10] = [
    [0b111, 0b101, 0b101, 0b101, 0b111],
    [0b010, 0b110, 0b010, 0b010, 0b111],
    [0b111, 0b001, 0b111, 0b100, 0b111],
    [0b111, 0b001, 0b111, 0b001, 0b111],
    [0b101, 0b101, 0b111, 0b001, 0b001],
    [0b111, 0b100, 0b111, 0b001, 0b111],
    [0b111, 0b100, 0b111, 0b101, 0b111],
    [0b111, 0b001, 0b010, 0b010, 0b010],
    [0b111, 0b101, 0b111, 0b101, 0b111],
    [0b111, 0b101, 0b111, 0b001, 0b111],
];

impl Canvas {
    pub fn new(width: u32, height: u32, background: [u8; 3]) -> Self {
        Self {
            width,
            height,
            pixels: vec![background; width as usize * height as usize],
        }
    }

    pub fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as u32) < self.width && (y as u32) < self.height {
            self.pixels[y as usize * self.width as usize + x as usize] = c;
        }
    }

    /// Blend `c` over the pixel with opacity `alpha` ∈ [0, 1].
    pub fn blend(&mut self, x: i64, y: i64, c: [u8; 3], alpha: f32) {
        if x >= 0 && y >= 0 && (x as u32) < self.width && (y as u32) < self.height {
            let p = &mut self.pixels[y as usize * self.width as usize + x as usize];
            for k in 0..3 {
                p[k] = (p[k] as f32 * (1.0 - alpha) + c[k] as f32 * alpha).round() as u8;
            }
        }
    }

    /// Line from (x0, y0) to (x1, y1) (pixel coordinates), `alpha`-blended.
    pub fn line(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: [u8; 3], alpha: f32) {
        let steps = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).clamp(1, 1 << 16);
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            self.blend(
                (x0 + (x1 - x0) * t).round() as i64,
                (y0 + (y1 - y0) * t).round() as i64,
                c,
                alpha,
            );
        }
    }

    /// Closed polygon outline.
    pub fn polygon(&mut self, pts: &[(f64, f64)], c: [u8; 3], alpha: f32) {
        for i in 0..pts.len() {
            let (a, b) = (pts[i], pts[(i + 1) % pts.len()]);
            self.line(a.0, a.1, b.0, b.1, c, alpha);
        }
    }

    /// Filled disc of radius `r` pixels.
    pub fn disc(&mut self, x: f64, y: f64, r: f64, c: [u8; 3]) {
        let ri = r.ceil() as i64;
        for dy in -ri..=ri {
            for dx in -ri..=ri {
                if (dx * dx + dy * dy) as f64 <= r * r {
                    self.put(x.round() as i64 + dx, y.round() as i64 + dy, c);
                }
            }
        }
    }

    /// Filled axis-aligned rectangle.
    pub fn fill_rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: [u8; 3]) {
        for y in y0.min(y1)..=y0.max(y1) {
            for x in x0.min(x1)..=x0.max(x1) {
                self.put(x, y, c);
            }
        }
    }

    /// A non-negative integer centred on (x, y), `scale` pixels per glyph cell, on a white box.
    pub fn number(&mut self, x: f64, y: f64, value: usize, scale: i64, c: [u8; 3]) {
        let text = value.to_string();
        let w = (text.len() as i64 * 4 - 1) * scale;
        let h = 5 * scale;
        let x0 = x.round() as i64 - w / 2;
        let y0 = y.round() as i64 - h / 2;
        self.fill_rect(
            x0 - scale,
            y0 - scale,
            x0 + w + scale - 1,
            y0 + h + scale - 1,
            [255, 255, 255],
        );
        for (i, ch) in text.bytes().enumerate() {
            let glyph = DIGITS[(ch - b'0') as usize];
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..3 {
                    if bits & (0b100 >> col) != 0 {
                        let gx = x0 + (i as i64 * 4 + col) * scale;
                        let gy = y0 + row as i64 * scale;
                        self.fill_rect(gx, gy, gx + scale - 1, gy + scale - 1, c);
                    }
                }
            }
        }
    }

    /// Save as PNG.
    pub fn save_png(&self, path: &Path) -> Result<()> {
        std::fs::write(path, self.png_bytes()).map_err(|e| IoError::io(path, e))
    }

    /// The picture as PNG bytes (e.g. to embed in a page).
    pub fn png_bytes(&self) -> Vec<u8> {
        let flat: Vec<u8> = self.pixels.iter().flatten().copied().collect();
        let img =
            image::RgbImage::from_raw(self.width, self.height, flat).expect("buffer matches size");
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageFormat::Png)
            .expect("PNG encoding into memory cannot fail");
        out.into_inner()
    }
}

/// A distinct colour for category `i` (golden-angle hue steps, fixed saturation/value).
pub fn category_colour(i: usize) -> [u8; 3] {
    let h = (i as f64 * 0.618_033_988_75).fract() * 6.0;
    let (s, v) = (0.75, 0.85);
    let f = h.fract();
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    let (r, g, b) = match h as u32 {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    };
    [(r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8]
}

/// A perceptually ordered colour ramp for t ∈ [0, 1] (blue → green → yellow → red), for
/// height maps.
pub fn ramp_colour(t: f64) -> [u8; 3] {
    let stops = [
        [48.0, 18.0, 59.0],
        [40.0, 120.0, 230.0],
        [40.0, 200.0, 120.0],
        [240.0, 220.0, 40.0],
        [200.0, 30.0, 20.0],
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    } * (stops.len() - 1) as f64;
    let i = (t.floor() as usize).min(stops.len() - 2);
    let f = t - i as f64;
    std::array::from_fn(|k| (stops[i][k] + (stops[i + 1][k] - stops[i][k]) * f).round() as u8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_and_saves() {
        let mut c = Canvas::new(40, 20, [255, 255, 255]);
        c.line(0.0, 0.0, 39.0, 19.0, [0, 0, 0], 1.0);
        c.number(20.0, 10.0, 42, 1, [255, 0, 0]);
        c.disc(5.0, 15.0, 2.0, [0, 0, 255]);
        assert_eq!(c.pixels[0], [0, 0, 0]);
        assert!(c.pixels.contains(&[255, 0, 0]));
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.png");
        c.save_png(&p).unwrap();
        assert_eq!(image::image_dimensions(&p).unwrap(), (40, 20));
        assert_ne!(category_colour(0), category_colour(1));
        assert_eq!(ramp_colour(0.0), [48, 18, 59]);
    }
}
