//! TIFF image file directories: entries, their sizes and their bytes, for classic TIFF (32-bit
//! offsets) and BigTIFF (64-bit offsets). Little-endian throughout.

pub const SHORT: u16 = 3;
pub const LONG: u16 = 4;
pub const ASCII: u16 = 2;
pub const DOUBLE: u16 = 12;
pub const LONG8: u16 = 16;

/// One directory entry: tag, field type, value count and the values' little-endian bytes.
#[derive(Clone, Debug)]
pub struct Entry {
    pub tag: u16,
    pub field_type: u16,
    pub count: u64,
    pub data: Vec<u8>,
}

impl Entry {
    pub fn shorts(tag: u16, values: &[u16]) -> Self {
        Self::new(
            tag,
            SHORT,
            values.len(),
            values.iter().flat_map(|v| v.to_le_bytes()),
        )
    }

    pub fn longs(tag: u16, values: &[u32]) -> Self {
        Self::new(
            tag,
            LONG,
            values.len(),
            values.iter().flat_map(|v| v.to_le_bytes()),
        )
    }

    pub fn doubles(tag: u16, values: &[f64]) -> Self {
        Self::new(
            tag,
            DOUBLE,
            values.len(),
            values.iter().flat_map(|v| v.to_le_bytes()),
        )
    }

    /// A NUL-terminated ASCII value.
    pub fn ascii(tag: u16, text: &str) -> Self {
        let bytes: Vec<u8> = text.bytes().chain([0]).collect();
        Self::new(tag, ASCII, bytes.len(), bytes)
    }

    /// File offsets: LONG in classic TIFF, LONG8 in BigTIFF.
    pub fn offsets(tag: u16, values: &[u64], big: bool) -> Self {
        if big {
            Self::new(
                tag,
                LONG8,
                values.len(),
                values.iter().flat_map(|v| v.to_le_bytes()),
            )
        } else {
            // The caller chose classic TIFF because every offset fits in 32 bits.
            Self::new(
                tag,
                LONG,
                values.len(),
                values.iter().flat_map(|&v| (v as u32).to_le_bytes()),
            )
        }
    }

    fn new(tag: u16, field_type: u16, count: usize, data: impl IntoIterator<Item = u8>) -> Self {
        Self {
            tag,
            field_type,
            count: count as u64,
            data: data.into_iter().collect(),
        }
    }

    /// Whether the value lives outside the entry (it does not fit in the value field).
    fn out_of_line(&self, big: bool) -> bool {
        self.data.len() > value_field(big)
    }
}

fn value_field(big: bool) -> usize {
    if big {
        8
    } else {
        4
    }
}

fn entry_bytes(big: bool) -> u64 {
    if big {
        20
    } else {
        12
    }
}

/// Bytes of a directory with its out-of-line values (each padded to an even length, as TIFF
/// wants word-aligned values).
pub fn directory_size(entries: &[Entry], big: bool) -> u64 {
    let (count, next) = if big { (8, 8) } else { (2, 4) };
    let values: u64 = entries
        .iter()
        .filter(|e| e.out_of_line(big))
        .map(|e| e.data.len().next_multiple_of(2) as u64)
        .sum();
    count + entries.len() as u64 * entry_bytes(big) + next + values
}

/// Serialise a directory that starts at file offset `at`; `next` is the next directory's
/// offset (0 for the last). Entries must be sorted by tag.
pub fn write_directory(entries: &[Entry], big: bool, at: u64, next: u64) -> Vec<u8> {
    debug_assert!(entries.windows(2).all(|w| w[0].tag < w[1].tag));
    let mut out = Vec::with_capacity(directory_size(entries, big) as usize);
    let push_offset = |out: &mut Vec<u8>, v: u64| {
        if big {
            out.extend(v.to_le_bytes());
        } else {
            out.extend((v as u32).to_le_bytes());
        }
    };
    if big {
        out.extend((entries.len() as u64).to_le_bytes());
    } else {
        out.extend((entries.len() as u16).to_le_bytes());
    }
    let header =
        out.len() as u64 + entries.len() as u64 * entry_bytes(big) + value_field(big) as u64;
    let mut value_at = at + header;
    let mut values = Vec::new();
    for e in entries {
        out.extend(e.tag.to_le_bytes());
        out.extend(e.field_type.to_le_bytes());
        push_offset(&mut out, e.count);
        if e.out_of_line(big) {
            push_offset(&mut out, value_at);
            values.extend(&e.data);
            if !e.data.len().is_multiple_of(2) {
                values.push(0);
            }
            value_at = at + header + values.len() as u64;
        } else {
            let mut field = e.data.clone();
            field.resize(value_field(big), 0);
            out.extend(field);
        }
    }
    push_offset(&mut out, next);
    out.extend(values);
    debug_assert_eq!(out.len() as u64, directory_size(entries, big));
    out
}

/// The file header: byte order, magic (42 classic, 43 BigTIFF) and the first directory's offset.
pub fn header(big: bool, first_ifd: u64) -> Vec<u8> {
    let mut out = b"II".to_vec();
    if big {
        out.extend(43u16.to_le_bytes());
        out.extend(8u16.to_le_bytes());
        out.extend(0u16.to_le_bytes());
        out.extend(first_ifd.to_le_bytes());
    } else {
        out.extend(42u16.to_le_bytes());
        out.extend((first_ifd as u32).to_le_bytes());
    }
    out
}

pub fn header_size(big: bool) -> u64 {
    if big {
        16
    } else {
        8
    }
}
