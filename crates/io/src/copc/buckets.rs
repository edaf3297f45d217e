//! Points in projected coordinates, kept in buckets of ground squares, so that a task that
//! needs the points of some area (a COPC part, [`super::parts`]) reads only the buckets that
//! reach it. Coordinates are kept as they are (f64): the part stores them as the whole file
//! would, so they must be the very values the one-process writer sees.
//!
//! Layout: magic, the bucket edge (m), whether colours are kept, the point count, the bucket
//! table (bucket column and row, first point, count), then the points bucket by bucket, rows
//! of buckets south to north, west to east in a row, each point with its place in the
//! caller's list.

use super::bytes::ByteReader;
use crate::error::{IoError, Result};
use rayon::prelude::*;
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 8] = b"G3DBUCKT";
/// Magic, edge, colours flag, point count, bucket count.
const HEADER_LEN: usize = 8 + 8 + 1 + 8 + 8;
const BUCKET_LEN: usize = 8 + 8 + 8 + 8;
const POINT_LEN: usize = 4 + 24 + 3;
/// Points encoded per write.
const RECORDS_PER_BATCH: usize = 1 << 18;

/// A point read back: its place in the list it was written from, its coordinates, its colour
/// (zero when none were kept).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BucketPoint {
    pub local: u32,
    pub xyz: [f64; 3],
    pub rgb: [u8; 3],
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Bucket {
    column: i64,
    row: i64,
    first: u64,
    count: u64,
}

/// One point's record (`record`: [`POINT_LEN`] bytes), as [`write_bucketed`] encodes it.
fn decode_point(record: &[u8]) -> BucketPoint {
    let le = |at: usize, n: usize| &record[at..at + n];
    let f64_at = |at| f64::from_le_bytes(le(at, 8).try_into().expect("8 bytes"));
    BucketPoint {
        local: u32::from_le_bytes(le(0, 4).try_into().expect("4 bytes")),
        xyz: [f64_at(4), f64_at(12), f64_at(20)],
        rgb: le(28, 3).try_into().expect("3 bytes"),
    }
}

fn bucket_of(p: &[f64; 3], edge: f64) -> (i64, i64) {
    ((p[1] / edge).floor() as i64, (p[0] / edge).floor() as i64)
}

/// Writes `points` (finite; with `colors` when given) bucketed by squares of `edge` metres
/// at `path` (atomic). Returns the bytes written.
pub fn write_bucketed(
    path: &Path,
    points: &[[f64; 3]],
    colors: Option<&[[u8; 3]]>,
    edge: f64,
) -> Result<u64> {
    if !(edge.is_finite() && edge > 0.0) || points.len() > u32::MAX as usize {
        return Err(IoError::format(
            path,
            format!(
                "cannot bucket {} points by squares of {edge} m",
                points.len()
            ),
        ));
    }
    if colors.is_some_and(|c| c.len() != points.len()) {
        return Err(IoError::format(
            path,
            "colours for another number of points",
        ));
    }
    // The keys computed once: the sort compares them many times.
    let mut order: Vec<((i64, i64), u32)> = (0..points.len() as u32)
        .into_par_iter()
        .map(|i| (bucket_of(&points[i as usize], edge), i))
        .collect();
    order.par_sort_unstable();
    let mut buckets: Vec<Bucket> = Vec::new();
    for (at, &((row, column), _)) in order.iter().enumerate() {
        match buckets.last_mut() {
            Some(b) if (b.row, b.column) == (row, column) => b.count += 1,
            _ => buckets.push(Bucket {
                column,
                row,
                first: at as u64,
                count: 1,
            }),
        }
    }
    let mut bytes = 0;
    crate::atomic::write_atomic_seekable(path, |w| {
        let mut head = Vec::with_capacity(HEADER_LEN + buckets.len() * BUCKET_LEN);
        head.extend(MAGIC);
        head.extend(edge.to_le_bytes());
        head.push(u8::from(colors.is_some()));
        head.extend((points.len() as u64).to_le_bytes());
        head.extend((buckets.len() as u64).to_le_bytes());
        for b in &buckets {
            for v in [b.column, b.row] {
                head.extend(v.to_le_bytes());
            }
            head.extend(b.first.to_le_bytes());
            head.extend(b.count.to_le_bytes());
        }
        w.write_all(&head)?;
        // Records encoded in parallel, a batch at a time (what is held at once).
        for batch in order.chunks(RECORDS_PER_BATCH) {
            let mut buf = vec![0u8; batch.len() * POINT_LEN];
            buf.par_chunks_mut(POINT_LEN)
                .zip(batch.par_iter())
                .for_each(|(record, &(_, i))| {
                    let p = &points[i as usize];
                    record[..4].copy_from_slice(&i.to_le_bytes());
                    for k in 0..3 {
                        record[4 + 8 * k..12 + 8 * k].copy_from_slice(&p[k].to_le_bytes());
                    }
                    record[28..].copy_from_slice(&colors.map_or([0; 3], |c| c[i as usize]));
                });
            w.write_all(&buf)?;
        }
        bytes = w.stream_position()?;
        Ok(())
    })?;
    Ok(bytes)
}

/// A bucketed points file, its table read.
#[derive(Clone, Debug, PartialEq)]
pub struct BucketFile {
    path: PathBuf,
    pub edge: f64,
    pub has_color: bool,
    pub points: u64,
    buckets: Vec<Bucket>,
    data_at: u64,
}

impl BucketFile {
    /// Reads the table of the file at `path`, refusing one whose table does not match its
    /// length.
    pub fn open(path: &Path) -> Result<BucketFile> {
        let io = |e| IoError::io(path, e);
        let mut f = std::fs::File::open(path).map_err(io)?;
        let len = f.metadata().map_err(io)?.len();
        let mut head = [0u8; HEADER_LEN];
        f.read_exact(&mut head)
            .map_err(|_| IoError::format(path, "not a bucketed points file: too short"))?;
        let mut r = ByteReader::new(path, &head);
        if &r.take::<8>()? != MAGIC {
            return Err(IoError::format(path, "not a bucketed points file"));
        }
        let edge = r.f64()?;
        let has_color = r.u8()? != 0;
        let points = r.u64()?;
        let n = r.u64()?;
        let data_at = n
            .checked_mul(BUCKET_LEN as u64)
            .and_then(|t| t.checked_add(HEADER_LEN as u64))
            .filter(|&d| {
                points
                    .checked_mul(POINT_LEN as u64)
                    .and_then(|p| p.checked_add(d))
                    == Some(len)
            })
            .ok_or_else(|| {
                IoError::format(
                    path,
                    "bucketed points: the counts do not match the file's length",
                )
            })?;
        let mut table = vec![0u8; n as usize * BUCKET_LEN];
        f.read_exact(&mut table).map_err(io)?;
        let mut r = ByteReader::new(path, &table);
        let mut buckets = Vec::with_capacity(n as usize);
        let mut next = 0;
        for _ in 0..n {
            let b = Bucket {
                column: r.i64()?,
                row: r.i64()?,
                first: r.u64()?,
                count: r.u64()?,
            };
            if b.first != next {
                return Err(IoError::format(path, "bucketed points: the table has gaps"));
            }
            next = b.first + b.count;
            buckets.push(b);
        }
        if next != points {
            return Err(IoError::format(
                path,
                "bucketed points: the table does not cover the points",
            ));
        }
        Ok(BucketFile {
            path: path.to_path_buf(),
            edge,
            has_color,
            points,
            buckets,
            data_at,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Each bucket's centre (x, y) and point count.
    pub fn bucket_counts(&self) -> impl Iterator<Item = ([f64; 2], u64)> + '_ {
        self.buckets.iter().map(|b| {
            let c = |i: i64| (i as f64 + 0.5) * self.edge;
            ([c(b.column), c(b.row)], b.count)
        })
    }

    /// Calls `f` with the coordinates of every point, in file order, reading a block of
    /// records at a time (what a pass over the whole cloud holds).
    pub fn for_each_point(&self, mut f: impl FnMut(&[f64; 3])) -> Result<()> {
        let io = |e| IoError::io(&self.path, e);
        let mut file = std::fs::File::open(&self.path).map_err(io)?;
        file.seek(SeekFrom::Start(self.data_at)).map_err(io)?;
        let mut reader = std::io::BufReader::new(file);
        let mut block = vec![0u8; RECORDS_PER_BATCH * POINT_LEN];
        let mut left = self.points as usize;
        while left > 0 {
            let n = left.min(RECORDS_PER_BATCH);
            let bytes = &mut block[..n * POINT_LEN];
            reader.read_exact(bytes).map_err(io)?;
            for r in bytes.chunks_exact(POINT_LEN) {
                f(&decode_point(r).xyz);
            }
            left -= n;
        }
        Ok(())
    }

    /// The points of every bucket that reaches one of `boxes` (x range, y range), bucket by
    /// bucket in file order.
    pub fn points_in(&self, boxes: &[[[f64; 2]; 2]]) -> Result<Vec<BucketPoint>> {
        let reaches = |b: &Bucket| {
            let (x0, y0) = (b.column as f64 * self.edge, b.row as f64 * self.edge);
            let (x1, y1) = (x0 + self.edge, y0 + self.edge);
            boxes
                .iter()
                .any(|[x, y]| x0 <= x[1] && x[0] <= x1 && y0 <= y[1] && y[0] <= y1)
        };
        // Runs of consecutive buckets to read, each one seek.
        let mut runs: Vec<(u64, u64)> = Vec::new();
        for b in self.buckets.iter().filter(|b| reaches(b)) {
            match runs.last_mut() {
                Some((first, count)) if *first + *count == b.first => *count += b.count,
                _ => runs.push((b.first, b.count)),
            }
        }
        let io = |e| IoError::io(&self.path, e);
        let mut f = std::fs::File::open(&self.path).map_err(io)?;
        let total: u64 = runs.iter().map(|r| r.1).sum();
        let mut out = Vec::with_capacity(total as usize);
        let mut buf = Vec::new();
        for (first, count) in runs {
            f.seek(SeekFrom::Start(self.data_at + first * POINT_LEN as u64))
                .map_err(io)?;
            buf.resize(count as usize * POINT_LEN, 0);
            f.read_exact(&mut buf).map_err(io)?;
            out.extend(buf.chunks_exact(POINT_LEN).map(decode_point));
        }
        Ok(out)
    }
}
