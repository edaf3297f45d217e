//! Little-endian reading of the COPC work files (parts, bucketed points), refusing a short
//! or inconsistent file instead of panicking on it.

use crate::error::{IoError, Result};
use std::path::Path;

/// Reads fixed-size little-endian values from a byte slice, naming `path` when it runs out.
pub struct ByteReader<'a> {
    path: &'a Path,
    bytes: &'a [u8],
    at: usize,
}

impl<'a> ByteReader<'a> {
    pub fn new(path: &'a Path, bytes: &'a [u8]) -> Self {
        ByteReader { path, bytes, at: 0 }
    }

    pub fn take<const N: usize>(&mut self) -> Result<[u8; N]> {
        let end = self.at.checked_add(N).filter(|&e| e <= self.bytes.len());
        let Some(end) = end else {
            return Err(IoError::format(self.path, "file cut short"));
        };
        let out = self.bytes[self.at..end].try_into().expect("N bytes");
        self.at = end;
        Ok(out)
    }

    pub fn u8(&mut self) -> Result<u8> {
        Ok(self.take::<1>()?[0])
    }

    pub fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(self.take()?))
    }

    pub fn u64(&mut self) -> Result<u64> {
        Ok(u64::from_le_bytes(self.take()?))
    }

    pub fn i32(&mut self) -> Result<i32> {
        Ok(i32::from_le_bytes(self.take()?))
    }

    pub fn i64(&mut self) -> Result<i64> {
        Ok(i64::from_le_bytes(self.take()?))
    }

    pub fn f64(&mut self) -> Result<f64> {
        Ok(f64::from_le_bytes(self.take()?))
    }

    /// A count of records of `record_len` bytes each, refused when the rest of the file
    /// cannot hold them (so a damaged count cannot make the reader allocate).
    pub fn count(&mut self, record_len: usize) -> Result<usize> {
        let n = self.u64()?;
        let left = (self.bytes.len() - self.at) as u64;
        if n.saturating_mul(record_len as u64) > left {
            return Err(IoError::format(
                self.path,
                format!("a count of {n} records does not fit the file"),
            ));
        }
        Ok(n as usize)
    }
}
