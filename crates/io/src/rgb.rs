//! Decode an image file (JPEG or PNG) to 8-bit RGB at a given working size, for predictors that
//! look at pixels and for the colours of the fused cloud.

use crate::error::{IoError, Result};
use geoff3d_core::predictor::RgbImage;
use std::path::Path;

/// Decode `path` and resize it to `width × height` (triangle filter; the same input always
/// gives the same pixels).
pub fn read_rgb_at(path: &Path, width: u32, height: u32) -> Result<RgbImage> {
    let img = image::ImageReader::open(path)
        .map_err(|e| IoError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| IoError::io(path, e))?
        .decode()
        .map_err(|e| IoError::format(path, format!("cannot decode image: {e}")))?
        .to_rgb8();
    let img = if img.dimensions() == (width, height) {
        img
    } else {
        image::imageops::resize(&img, width, height, image::imageops::FilterType::Triangle)
    };
    Ok(RgbImage {
        width,
        height,
        data: img.into_raw(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decodes_and_resizes_or_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.png");
        image::RgbImage::from_fn(8, 6, |x, _| image::Rgb([x as u8 * 30, 0, 255]))
            .save(&p)
            .unwrap();
        let same = read_rgb_at(&p, 8, 6).unwrap();
        assert_eq!(same.data.len(), 8 * 6 * 3);
        assert_eq!(&same.data[3..6], &[30, 0, 255]);
        assert_eq!(read_rgb_at(&p, 4, 3).unwrap().data.len(), 36);
        let bad = dir.path().join("b.png");
        std::fs::write(&bad, b"nope").unwrap();
        assert!(read_rgb_at(&bad, 4, 3)
            .unwrap_err()
            .to_string()
            .contains("b.png"));
    }
}
