//! NumPy `.npy` arrays (format 1.0–3.0): read 2-D (or H×W×1) float/integer arrays as f32,
//! write little-endian f32 2-D arrays. Enough for depth maps; anything else is refused with
//! the reason.

use crate::error::{IoError, Result};
use geoff3d_core::predictor::Map2;
use std::path::Path;

/// Parse `.npy` bytes into a map. `path` names the file in errors.
pub fn parse_npy(bytes: &[u8], path: &Path) -> Result<Map2> {
    let bad = |m: String| IoError::format(path, m);
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(bad("not a .npy file (missing \\x93NUMPY magic)".into()));
    }
    let major = bytes[6];
    let (hlen, hstart) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        _ => return Err(bad(format!("unsupported .npy version {major}"))),
    };
    let header = bytes
        .get(hstart..hstart + hlen)
        .ok_or_else(|| bad("truncated header".into()))?;
    let header = std::str::from_utf8(header).map_err(|_| bad("header is not text".into()))?;
    let field = |key: &str| -> Option<&str> {
        let at = header.find(&format!("'{key}'"))?;
        let rest = header[at + key.len() + 2..]
            .trim_start()
            .strip_prefix(':')?
            .trim_start();
        Some(rest)
    };
    let descr = field("descr").ok_or_else(|| bad("header has no descr".into()))?;
    let descr = descr.trim_start_matches(['\'', '"']);
    let descr = &descr[..descr.find(['\'', '"']).unwrap_or(descr.len())];
    let fortran = field("fortran_order")
        .map(|r| r.starts_with("True"))
        .unwrap_or(false);
    let shape_txt = field("shape").ok_or_else(|| bad("header has no shape".into()))?;
    let (inside, _) = shape_txt
        .strip_prefix('(')
        .and_then(|t| t.split_once(')'))
        .ok_or_else(|| bad("malformed shape (expected a tuple such as (480, 640))".into()))?;
    let dims: Vec<usize> = inside
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| bad(format!("malformed shape ({inside})")))?;
    let (h, w) = match dims.as_slice() {
        [h, w] | [h, w, 1] => (*h, *w),
        [1, h, w] => (*h, *w),
        other => {
            return Err(bad(format!(
                "expected a 2-D array (H, W), found shape {other:?}"
            )))
        }
    };
    let (size, decode): (usize, fn(&[u8]) -> f32) = match descr {
        "<f4" | "|f4" => (4, |b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        ">f4" => (4, |b| f32::from_be_bytes([b[0], b[1], b[2], b[3]])),
        "<f8" => (8, |b| f64::from_le_bytes(b[..8].try_into().unwrap()) as f32),
        ">f8" => (8, |b| f64::from_be_bytes(b[..8].try_into().unwrap()) as f32),
        "<f2" => (2, |b| f16_to_f32(u16::from_le_bytes([b[0], b[1]]))),
        "<u2" => (2, |b| u16::from_le_bytes([b[0], b[1]]) as f32),
        "|u1" => (1, |b| b[0] as f32),
        other => {
            return Err(bad(format!(
                "unsupported dtype {other:?} (expected float32/float64/float16)"
            )))
        }
    };
    let data_start = hstart + hlen;
    let n = h
        .checked_mul(w)
        .ok_or_else(|| bad("shape overflows".into()))?;
    let need = n
        .checked_mul(size)
        .ok_or_else(|| bad("shape overflows".into()))?;
    let data_end = data_start
        .checked_add(need)
        .ok_or_else(|| bad("shape overflows".into()))?;
    let body = bytes.get(data_start..data_end).ok_or_else(|| {
        bad(format!(
            "truncated: shape ({h}, {w}) needs {need} bytes of data, file has {}",
            bytes.len().saturating_sub(data_start)
        ))
    })?;
    let mut data: Vec<f32> = body.chunks_exact(size).map(decode).collect();
    if fortran {
        let mut c = vec![0.0; n];
        for col in 0..w {
            for row in 0..h {
                c[row * w + col] = data[col * h + row];
            }
        }
        data = c;
    }
    if h > u32::MAX as usize || w > u32::MAX as usize {
        return Err(bad("array too large".into()));
    }
    Ok(Map2 {
        width: w as u32,
        height: h as u32,
        data,
    })
}

fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h >> 15) & 1) as u32;
    let exp = ((h >> 10) & 0x1f) as u32;
    let frac = (h & 0x3ff) as u32;
    let bits = match (exp, frac) {
        (0, 0) => sign << 31,
        (0, f) => {
            // Subnormal: normalise.
            let mut e = 127 - 15 + 1;
            let mut f = f;
            while f & 0x400 == 0 {
                f <<= 1;
                e -= 1;
            }
            (sign << 31) | ((e as u32) << 23) | ((f & 0x3ff) << 13)
        }
        (0x1f, f) => (sign << 31) | (0xff << 23) | (f << 13),
        (e, f) => (sign << 31) | ((e + 127 - 15) << 23) | (f << 13),
    };
    f32::from_bits(bits)
}

/// Read a `.npy` depth map.
pub fn read_npy(path: &Path) -> Result<Map2> {
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    parse_npy(&bytes, path)
}

/// Bytes of a little-endian f32 `.npy` array of shape (height, width).
pub fn encode_npy(map: &Map2) -> Vec<u8> {
    let mut header = format!(
        "{{'descr': '<f4', 'fortran_order': False, 'shape': ({}, {}), }}",
        map.height, map.width
    );
    // Pad so that magic + version + length + header (ending in \n) is a multiple of 64.
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + map.data.len() * 4);
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in &map.data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// Write a little-endian f32 `.npy` array.
pub fn write_npy(path: &Path, map: &Map2) -> Result<()> {
    std::fs::write(path, encode_npy(map)).map_err(|e| IoError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_header_alignment() {
        let m = Map2 {
            width: 3,
            height: 2,
            data: vec![0.0, 1.5, -2.0, 3.25, f32::MAX, 0.0],
        };
        let bytes = encode_npy(&m);
        let hlen = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert_eq!((10 + hlen) % 64, 0);
        assert_eq!(parse_npy(&bytes, Path::new("d.npy")).unwrap(), m);
    }

    #[test]
    fn refuses_truncated_and_wrong_shapes() {
        let m = Map2 {
            width: 4,
            height: 4,
            data: vec![1.0; 16],
        };
        let bytes = encode_npy(&m);
        let err = parse_npy(&bytes[..bytes.len() - 3], Path::new("t.npy"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("t.npy") && err.contains("truncated"), "{err}");
        assert!(parse_npy(b"not numpy at all", Path::new("x.npy")).is_err());
        let mut h = String::from("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 2, 3), }");
        h.push('\n');
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&(h.len() as u16).to_le_bytes());
        b.extend_from_slice(h.as_bytes());
        b.extend_from_slice(&[0u8; 48]);
        assert!(parse_npy(&b, Path::new("s.npy"))
            .unwrap_err()
            .to_string()
            .contains("2-D"));
    }

    fn with_header(header: &str) -> Vec<u8> {
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&(header.len() as u16).to_le_bytes());
        b.extend_from_slice(header.as_bytes());
        b.extend_from_slice(&[0u8; 16]);
        b
    }

    /// A shape that does not open with `(` was sliced from byte 1 (a panic when that is not
    /// a character boundary or lies past the `)`), and a data size just under the address
    /// space overflowed when the header length was added.
    #[test]
    fn malformed_shapes_and_huge_sizes_are_errors() {
        for header in [
            "{'descr': '<f4', 'fortran_order': False, 'shape': ), }",
            "{'descr': '<f4', 'fortran_order': False, 'shape': \u{e9}2, 2), }",
            "{'descr': '<f4', 'fortran_order': False, 'shape': 2, 2), }",
        ] {
            let err = parse_npy(&with_header(header), Path::new("m.npy"))
                .unwrap_err()
                .to_string();
            assert!(
                err.contains("m.npy") && err.contains("malformed shape"),
                "{err}"
            );
        }
        let huge = format!(
            "{{'descr': '|u1', 'fortran_order': False, 'shape': ({}, 1), }}",
            usize::MAX - 5
        );
        let err = parse_npy(&with_header(&huge), Path::new("h.npy"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("h.npy") && err.contains("overflows"), "{err}");
    }

    #[test]
    fn half_precision_values() {
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x0001), 2f32.powi(-24));
    }
}
