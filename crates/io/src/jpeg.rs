//! JPEG container parsing without decoding the pixels: the frame size from the SOF header
//! (the real pixel size, whatever the EXIF tags say), the EXIF (APP1 `Exif`) and XMP
//! (APP1 `http://ns.adobe.com/xap/1.0/`) payloads, and a truncation check (end-of-image
//! marker present). Reading headers only keeps the scan of a large survey fast.

use crate::error::{IoError, Result};
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

/// What the JPEG headers hold.
#[derive(Clone, Debug, Default)]
pub struct JpegHeaders {
    pub width: u32,
    pub height: u32,
    /// TIFF-structured EXIF bytes (after the `Exif\0\0` header).
    pub exif: Option<Vec<u8>>,
    /// XMP packet text.
    pub xmp: Option<String>,
}

const XMP_ID: &[u8] = b"http://ns.adobe.com/xap/1.0/\0";
const EXIF_ID: &[u8] = b"Exif\0\0";
/// How far from the end of the file the end-of-image marker is looked for (some cameras append
/// data after it).
const EOI_SEARCH: u64 = 1 << 16;

/// Read the headers of the JPEG at `path`. Fails (with the reason) on a file that is not a
/// JPEG, has no frame header, or is truncated.
pub fn read_jpeg_headers(path: &Path) -> Result<JpegHeaders> {
    let mut f = std::fs::File::open(path).map_err(|e| IoError::io(path, e))?;
    let len = f.metadata().map_err(|e| IoError::io(path, e))?.len();
    let mut r = std::io::BufReader::with_capacity(1 << 16, &mut f);
    let bad = |m: &str| IoError::format(path, m.to_string());
    let mut soi = [0u8; 2];
    if r.read_exact(&mut soi).is_err() || soi != [0xFF, 0xD8] {
        return Err(bad("not a JPEG file (no start-of-image marker)"));
    }
    let mut out = JpegHeaders::default();
    // Offset of the next unread byte: the end-of-image search starts after the headers, so
    // the EOI of an embedded EXIF thumbnail cannot pass for the image's own.
    let mut pos: u64 = 2;
    loop {
        // Markers start with 0xFF, possibly padded with more 0xFF bytes.
        let mut b = [0u8; 1];
        r.read_exact(&mut b)
            .map_err(|_| bad("truncated JPEG header"))?;
        pos += 1;
        if b[0] != 0xFF {
            return Err(bad("corrupt JPEG header (expected a marker)"));
        }
        let mut marker = 0xFFu8;
        while marker == 0xFF {
            r.read_exact(&mut b)
                .map_err(|_| bad("truncated JPEG header"))?;
            pos += 1;
            marker = b[0];
        }
        if marker == 0xD8 || (0xD0..=0xD7).contains(&marker) || marker == 0x01 {
            continue; // stand-alone markers
        }
        if marker == 0xD9 {
            return Err(bad("JPEG ends before any image data"));
        }
        let mut lb = [0u8; 2];
        r.read_exact(&mut lb)
            .map_err(|_| bad("truncated JPEG header"))?;
        let seg_len = u16::from_be_bytes(lb) as usize;
        pos += seg_len as u64;
        if seg_len < 2 {
            return Err(bad("corrupt JPEG segment length"));
        }
        if marker == 0xDA {
            break; // start of scan: the headers are done
        }
        let mut payload = vec![0u8; seg_len - 2];
        r.read_exact(&mut payload)
            .map_err(|_| bad("truncated JPEG header segment"))?;
        match marker {
            0xE1 if payload.starts_with(EXIF_ID) && out.exif.is_none() => {
                out.exif = Some(payload[EXIF_ID.len()..].to_vec());
            }
            0xE1 if payload.starts_with(XMP_ID) && out.xmp.is_none() => {
                out.xmp = Some(String::from_utf8_lossy(&payload[XMP_ID.len()..]).into_owned());
            }
            // SOF0..SOF15 except DHT (C4), JPG (C8) and DAC (CC).
            0xC0..=0xCF if marker != 0xC4 && marker != 0xC8 && marker != 0xCC => {
                if payload.len() < 5 {
                    return Err(bad("corrupt JPEG frame header"));
                }
                out.height = u16::from_be_bytes([payload[1], payload[2]]) as u32;
                out.width = u16::from_be_bytes([payload[3], payload[4]]) as u32;
            }
            _ => {}
        }
    }
    drop(r);
    if out.width == 0 || out.height == 0 {
        return Err(bad("JPEG has no frame size before the image data"));
    }
    // Truncation check: the end-of-image marker must be near the end of the file.
    let tail_len = len.saturating_sub(pos).min(EOI_SEARCH);
    f.seek(SeekFrom::Start(len - tail_len))
        .map_err(|e| IoError::io(path, e))?;
    let mut tail = vec![0u8; tail_len as usize];
    f.read_exact(&mut tail).map_err(|e| IoError::io(path, e))?;
    if !tail.windows(2).any(|w| w == [0xFF, 0xD9]) {
        return Err(bad("truncated JPEG (no end-of-image marker)"));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny_jpeg() -> Vec<u8> {
        let img =
            image::RgbImage::from_fn(40, 30, |x, y| image::Rgb([x as u8 * 6, y as u8 * 8, 100]));
        let mut buf = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, 90)
            .encode_image(&img)
            .unwrap();
        buf
    }

    #[test]
    fn reads_size_and_detects_truncation() {
        let dir = tempfile::tempdir().unwrap();
        let good = dir.path().join("a.jpg");
        let bytes = tiny_jpeg();
        std::fs::write(&good, &bytes).unwrap();
        let h = read_jpeg_headers(&good).unwrap();
        assert_eq!((h.width, h.height), (40, 30));
        let cut = dir.path().join("cut.jpg");
        std::fs::write(&cut, &bytes[..bytes.len() - 40]).unwrap();
        assert!(read_jpeg_headers(&cut)
            .unwrap_err()
            .to_string()
            .contains("truncated"));
        let png = dir.path().join("fake.jpg");
        std::fs::write(&png, b"\x89PNG\r\n\x1a\nrest").unwrap();
        assert!(read_jpeg_headers(&png)
            .unwrap_err()
            .to_string()
            .contains("not a JPEG"));
        let empty = dir.path().join("empty.jpg");
        std::fs::write(&empty, b"").unwrap();
        assert!(read_jpeg_headers(&empty).is_err());
    }
}
