//! Decode an image file (JPEG or PNG) to 8-bit RGB at a given working size, for predictors that
//! look at pixels and for the colours of the fused cloud.
//!
//! A file can decode without error and still hold no picture: the `image` crate's JPEG decoder
//! is lenient, so a JPEG whose entropy-coded scan bytes were zeroed decodes to one grey 8×8
//! block pattern repeated over the whole frame, and a blank or lost frame decodes to a single
//! colour. Both are refused here, with the reason, so that callers can exclude the view. A JPEG
//! whose scan is cut short decodes too, the missing rows filled with one flat colour; that is
//! not detected here (the decoder reports no error), but scene import already refuses a JPEG
//! without its end-of-image marker (`jpeg::read_jpeg_headers`).

use crate::error::{IoError, Result};
use geoff3d_core::predictor::RgbImage;
use std::path::Path;

/// Side of the square tile a zeroed or corrupt JPEG scan repeats: every baseline MCU size (8
/// or 16 pixels high, 8, 16 or 32 wide) divides it.
const MCU_TILE: u32 = 32;

/// Largest per-channel difference still counted as the same value. A decoder's IDCT and its
/// fixed-point YCbCr→RGB conversion round, so one flat input can come out one level apart.
const SAME_LEVEL: i16 = 1;

/// Whether every pixel equals, within [`SAME_LEVEL`], the pixel at the same place in the
/// top-left `tile × tile` block (`tile = 1`: the whole image is one colour).
fn repeats_tile(img: &image::RgbImage, tile: u32) -> bool {
    let same = |a: &image::Rgb<u8>, b: &image::Rgb<u8>| {
        (0..3).all(|c| (i16::from(a[c]) - i16::from(b[c])).abs() <= SAME_LEVEL)
    };
    img.enumerate_pixels()
        .all(|(x, y, p)| same(p, img.get_pixel(x % tile, y % tile)))
}

/// Refuses a decoded image that holds no picture: one colour, or one MCU tile repeated over
/// a frame at least two tiles across each way (what a zeroed scan decodes to).
fn check_has_picture(img: &image::RgbImage, path: &Path) -> Result<()> {
    if repeats_tile(img, 1) {
        return Err(IoError::format(
            path,
            "every pixel is the same colour (corrupt or blank image?)",
        ));
    }
    let (w, h) = img.dimensions();
    if w >= 2 * MCU_TILE && h >= 2 * MCU_TILE && repeats_tile(img, MCU_TILE) {
        return Err(IoError::format(
            path,
            format!(
                "the picture is one {MCU_TILE}×{MCU_TILE} block repeated (zeroed or corrupt scan data?)"
            ),
        ));
    }
    Ok(())
}

/// Decodes `path` to 8-bit RGB at its own size. The JPEG decoder checks some of its
/// invariants with debug assertions, which corrupt scan data can trip: a panic there is a
/// corrupt file like any other (the panic hook still prints it).
fn decode(path: &Path) -> Result<image::RgbImage> {
    let decode = || {
        image::ImageReader::open(path)
            .map_err(|e| IoError::io(path, e))?
            .with_guessed_format()
            .map_err(|e| IoError::io(path, e))?
            .decode()
            .map_err(|e| IoError::format(path, format!("cannot decode image: {e}")))
    };
    let img = std::panic::catch_unwind(decode).unwrap_or_else(|_| {
        Err(IoError::format(
            path,
            "cannot decode image: corrupt data (the decoder panicked)",
        ))
    })?;
    Ok(img.to_rgb8())
}

/// Decode `path` and resize it to `width × height` (triangle filter; the same input always
/// gives the same pixels). Refuses files that decode to no picture (see the module notes).
pub fn read_rgb_at(path: &Path, width: u32, height: u32) -> Result<RgbImage> {
    let img = decode(path)?;
    check_has_picture(&img, path)?;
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

    /// A real Mirafiori JPEG, and where its entropy-coded scan starts and ends: after the
    /// last SOS header (the EXIF thumbnail has its own, earlier) up to the final EOI.
    fn mirafiori_jpeg() -> (Vec<u8>, std::ops::Range<usize>) {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../../shared/data/mirafiori/images/DJI_0010.JPG");
        let bytes = std::fs::read(path).unwrap();
        let sos = bytes.windows(2).rposition(|w| w == [0xFF, 0xDA]).unwrap();
        let header_len = u16::from_be_bytes([bytes[sos + 2], bytes[sos + 3]]) as usize;
        let eoi = bytes.windows(2).rposition(|w| w == [0xFF, 0xD9]).unwrap();
        (bytes, sos + 2 + header_len..eoi)
    }

    fn decode_bytes(bytes: &[u8], name: &str) -> (std::path::PathBuf, Result<RgbImage>) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        let result = read_rgb_at(&path, 160, 130);
        (path, result)
    }

    #[test]
    fn a_real_drone_image_has_a_picture() {
        let (bytes, _) = mirafiori_jpeg();
        assert!(decode_bytes(&bytes, "good.jpg").1.is_ok());
    }

    #[test]
    fn zeroed_scan_data_is_refused() {
        let (mut bytes, scan) = mirafiori_jpeg();
        bytes[scan].fill(0);
        let (path, result) = decode_bytes(&bytes, "zeroed.jpg");
        let err = result.unwrap_err().to_string();
        assert!(
            err.contains("zeroed.jpg") && err.contains("zeroed or corrupt scan data"),
            "{err} ({})",
            path.display()
        );
    }

    #[test]
    fn blank_images_are_refused_within_one_level() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("blank.png");
        // A flat frame with the one-level wiggle a decoder's rounding leaves.
        image::RgbImage::from_fn(80, 60, |x, y| {
            image::Rgb([90 + ((x + y) % 2) as u8, 90, 91])
        })
        .save(&p)
        .unwrap();
        let err = read_rgb_at(&p, 8, 6).unwrap_err().to_string();
        assert!(
            err.contains("blank.png") && err.contains("every pixel is the same colour"),
            "{err}"
        );
        // Two levels apart is a picture (a very flat one).
        image::RgbImage::from_fn(80, 60, |x, _| image::Rgb([90 + (x % 3) as u8, 90, 90]))
            .save(&p)
            .unwrap();
        assert!(read_rgb_at(&p, 8, 6).is_ok());
    }

    #[test]
    fn a_repeated_tile_is_refused_only_when_it_repeats() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("tiles.png");
        let tile = |x: u32, y: u32| image::Rgb([(x % 32 * 7) as u8, (y % 32 * 5) as u8, 9]);
        image::RgbImage::from_fn(96, 64, tile).save(&p).unwrap();
        assert!(read_rgb_at(&p, 8, 6)
            .unwrap_err()
            .to_string()
            .contains("one 32×32 block repeated"));
        // A single tile (smaller than two tiles across) is a small picture, not a repetition.
        image::RgbImage::from_fn(40, 40, tile).save(&p).unwrap();
        assert!(read_rgb_at(&p, 8, 6).is_ok());
    }

    /// Found by `geoff3d bench fuzz` (target `rgb`): the real headers followed by a scan of
    /// just `FF B9` trip a debug assertion of the JPEG decoder (it drops more bits than it
    /// holds). The panic is contained and the file refused.
    #[test]
    fn a_decoder_panic_is_a_refused_file() {
        let (bytes, scan) = mirafiori_jpeg();
        let mut cut = bytes[..scan.start].to_vec();
        cut.extend_from_slice(&[0xFF, 0xB9]);
        let (_, result) = decode_bytes(&cut, "ffb9.jpg");
        let err = result.unwrap_err().to_string();
        assert!(err.contains("ffb9.jpg"), "{err}");
    }

    /// Documents the decoder's leniency: a scan cut in half (and closed with an EOI, so the
    /// header check of scene import passes too) decodes without error, its lower part one flat
    /// colour. Refusing it would need the decoder's strict mode, which the `image` crate does
    /// not expose.
    #[test]
    fn a_truncated_scan_decodes_with_the_lost_rows_flat() {
        let (bytes, scan) = mirafiori_jpeg();
        let mut cut = bytes[..scan.start + scan.len() / 2].to_vec();
        cut.extend_from_slice(&[0xFF, 0xD9]);
        let (_, result) = decode_bytes(&cut, "cut.jpg");
        let img = result.unwrap();
        let bottom_row = &img.data[img.data.len() - 3 * img.width as usize..];
        assert!(bottom_row.chunks(3).all(|p| p == &bottom_row[..3]));
    }
}
