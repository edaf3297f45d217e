//! Reduced-resolution levels (overviews) of a raster: each halves the previous one, rounding
//! up, as GDAL's do. A float cell is the mean of the valid cells under it (nodata where there
//! are none); an RGBA pixel is the alpha-weighted mean colour with the mean alpha, so
//! transparent pixels do not darken the edges.

use super::{Pixels as LevelPixels, Raster as Level};

pub fn halve(level: &Level) -> Level {
    let (w, h) = (level.width.div_ceil(2), level.height.div_ceil(2));
    let blocks = |x: usize, y: usize| {
        let (xs, ys) = (
            2 * x..(2 * x + 2).min(level.width),
            2 * y..(2 * y + 2).min(level.height),
        );
        ys.flat_map(move |yy| xs.clone().map(move |xx| yy * level.width + xx))
    };
    let pixels = match &level.pixels {
        LevelPixels::Float32 { values, nodata } => {
            let mut out = Vec::with_capacity(w * h);
            for y in 0..h {
                for x in 0..w {
                    let (mut sum, mut n) = (0f64, 0u32);
                    for i in blocks(x, y) {
                        if values[i] != *nodata && values[i].is_finite() {
                            sum += values[i] as f64;
                            n += 1;
                        }
                    }
                    out.push(if n == 0 {
                        *nodata
                    } else {
                        (sum / n as f64) as f32
                    });
                }
            }
            LevelPixels::Float32 {
                values: out,
                nodata: *nodata,
            }
        }
        LevelPixels::Rgba8 { pixels } => {
            let mut out = Vec::with_capacity(w * h);
            for y in 0..h {
                for x in 0..w {
                    let (mut rgb, mut alpha, mut n) = ([0u64; 3], 0u64, 0u64);
                    for i in blocks(x, y) {
                        let p = pixels[i];
                        for c in 0..3 {
                            rgb[c] += p[c] as u64 * p[3] as u64;
                        }
                        alpha += p[3] as u64;
                        n += 1;
                    }
                    out.push(if alpha == 0 {
                        [0; 4]
                    } else {
                        let mean = |s: u64| ((s + alpha / 2) / alpha) as u8;
                        [
                            mean(rgb[0]),
                            mean(rgb[1]),
                            mean(rgb[2]),
                            ((alpha + n / 2) / n) as u8,
                        ]
                    });
                }
            }
            LevelPixels::Rgba8 { pixels: out }
        }
    };
    Level {
        width: w,
        height: h,
        pixels,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn float_overview_averages_valid_cells_only() {
        let nodata = -9999.0;
        let level = Level {
            width: 3,
            height: 2,
            pixels: LevelPixels::Float32 {
                values: vec![1.0, 3.0, nodata, nodata, nodata, nodata],
                nodata,
            },
        };
        let half = halve(&level);
        assert_eq!((half.width, half.height), (2, 1));
        let LevelPixels::Float32 { values, .. } = half.pixels else {
            panic!("float level")
        };
        assert_eq!(values, vec![2.0, nodata]);
    }

    #[test]
    fn rgba_overview_ignores_transparent_colour() {
        let level = Level {
            width: 2,
            height: 2,
            pixels: LevelPixels::Rgba8 {
                pixels: vec![
                    [200, 100, 50, 255],
                    [0, 0, 0, 0],
                    [0, 0, 0, 0],
                    [100, 100, 150, 255],
                ],
            },
        };
        let LevelPixels::Rgba8 { pixels } = halve(&level).pixels else {
            panic!("rgba level")
        };
        assert_eq!(pixels, vec![[150, 100, 100, 128]]);
    }
}
