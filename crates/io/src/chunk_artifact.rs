//! Chunk artifacts (`OUT/chunks/chunk_<id>.safetensors`): what a predictor returned for one
//! chunk, de-normalised to metres, plus the chunk's metadata. One safetensors file per chunk
//! (readable from Python with `safetensors.numpy.load_file`), written atomically.
//!
//! Tensors, per view `i` in the chunk's input order:
//! - `depth.i` `[H, W]` f32: z-depth in metres (0 = invalid);
//! - `confidence.i` `[H, W]` f32: the predictor's confidence (only its per-view order matters);
//! - `rays.i` `[H, W, 2]` f32, optional: camera-frame `(x/z, y/z)` per pixel, present when the
//!   predicted point map is not the pinhole unprojection of the depth (networks with
//!   per-pixel rays);
//! - `c2w` `[V, 4, 4]` f64 and `intrinsics` `[V, 4]` f64 (`fx fy cx cy` at the working size).
//!
//! The `__metadata__` map holds one key, `geoff3d`, with [`ArtifactMeta`] as JSON.

use crate::atomic::write_atomic_with;
use crate::error::{IoError, Result};
use geoff3d_core::depth_map::PixelRays;
use geoff3d_core::predictor::{Map2, OutputFrame};
use geoff3d_core::{Pinhole, Se3, Vec3};
use safetensors::tensor::{Dtype, Metadata, TensorInfo, TensorView};
use serde::{Deserialize, Serialize};
use std::borrow::Cow;
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Version of the artifact layout; readers refuse others.
pub const ARTIFACT_VERSION: u32 = 1;

/// One view of a chunk as stored.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ArtifactViewMeta {
    pub name: String,
    pub scene_index: usize,
    pub is_core: bool,
    pub width: u32,
    pub height: u32,
}

/// Everything about a chunk that is not a tensor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ArtifactMeta {
    pub version: u32,
    pub chunk_id: usize,
    pub key: String,
    pub predictor: String,
    /// Frame of the predictor's output (after de-normalisation).
    pub frame: OutputFrame,
    /// Normalisation of SPEC-SLRF §5 used for the call.
    pub norm_centre: [f64; 3],
    pub norm_scale: f64,
    /// Fingerprint of the run settings that shaped this prediction (checked on resume).
    pub run_fingerprint: String,
    pub views: Vec<ArtifactViewMeta>,
    /// The leaf alignment and anything else the pipeline records per chunk (opaque here).
    pub extra: serde_json::Value,
}

/// One view's prediction.
#[derive(Clone, Debug, PartialEq)]
pub struct ArtifactView {
    pub c2w: Se3,
    pub intrinsics: Pinhole,
    pub depth: Map2,
    pub confidence: Map2,
    pub rays: Option<Vec<[f32; 2]>>,
}

impl ArtifactView {
    /// The rays to unproject this view's depth with.
    pub fn pixel_rays(&self) -> PixelRays<'_> {
        match &self.rays {
            Some(r) => PixelRays::PerPixel(r),
            None => PixelRays::Pinhole(&self.intrinsics),
        }
    }

    pub fn centre(&self) -> Vec3 {
        self.c2w.t
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct ChunkArtifact {
    pub meta: ArtifactMeta,
    pub views: Vec<ArtifactView>,
}

/// File name of chunk `id`'s artifact.
pub fn artifact_path(chunks_dir: &Path, id: usize) -> PathBuf {
    chunks_dir.join(format!("chunk_{id:05}.safetensors"))
}

/// The little-endian bytes of f32 values: the values' own memory on a little-endian machine
/// (a chunk's maps are tens of megabytes, which a copy would double), converted elsewhere.
fn f32_bytes(xs: &[f32]) -> Cow<'_, [u8]> {
    #[cfg(target_endian = "little")]
    {
        // SAFETY: f32 has no padding and every byte of it is initialised; u8 needs no
        // alignment; the slice borrows `xs` for its lifetime.
        Cow::Borrowed(unsafe {
            std::slice::from_raw_parts(xs.as_ptr().cast::<u8>(), std::mem::size_of_val(xs))
        })
    }
    #[cfg(not(target_endian = "little"))]
    {
        Cow::Owned(xs.iter().flat_map(|x| x.to_le_bytes()).collect())
    }
}

fn f64_bytes(xs: &[f64]) -> Cow<'static, [u8]> {
    Cow::Owned(xs.iter().flat_map(|x| x.to_le_bytes()).collect())
}

/// Bytes of an artifact handed to the kernel at a time.
const WRITE_BUFFER: usize = 8 << 20;

/// A tensor to serialise: name, shape, dtype and its bytes (borrowed where they can be).
type EncodedTensor<'a> = (String, Vec<usize>, Dtype, Cow<'a, [u8]>);

/// The safetensors header of `tensors`, sorting them into the file's order as the crate does
/// (dtype alignment descending, then name): the 8-byte length, the JSON (through the crate's
/// own `Metadata`), spaces to a multiple of 8. The tensors' bytes follow in that order.
fn safetensors_header(
    tensors: &mut [EncodedTensor<'_>],
    metadata: HashMap<String, String>,
) -> std::result::Result<Vec<u8>, String> {
    tensors.sort_by(|a, b| b.2.cmp(&a.2).then(a.0.cmp(&b.0)));
    let mut offset = 0;
    let mut infos = Vec::with_capacity(tensors.len());
    for (name, shape, dtype, bytes) in tensors.iter() {
        let expected = shape.iter().product::<usize>() * dtype.bitsize() / 8;
        if bytes.len() != expected {
            return Err(format!(
                "tensor {name}: {} bytes for shape {shape:?}",
                bytes.len()
            ));
        }
        infos.push((
            name.clone(),
            TensorInfo {
                dtype: *dtype,
                shape: shape.clone(),
                data_offsets: (offset, offset + bytes.len()),
            },
        ));
        offset += bytes.len();
    }
    let metadata = Metadata::new(Some(metadata), infos).map_err(|e| e.to_string())?;
    let mut json = serde_json::to_string(&metadata)
        .map_err(|e| e.to_string())?
        .into_bytes();
    json.resize(json.len().next_multiple_of(8), b' ');
    let mut header = (json.len() as u64).to_le_bytes().to_vec();
    header.extend(json);
    Ok(header)
}

impl ChunkArtifact {
    /// Serialise to bytes (deterministic: tensors sorted by name, one metadata key), the bytes
    /// [`Self::write`] puts in the file.
    pub fn encode(&self) -> std::result::Result<Vec<u8>, String> {
        let (tensors, metadata) = self.tensors()?;
        let views: Vec<(String, TensorView<'_>)> = tensors
            .iter()
            .map(|(name, shape, dtype, bytes)| {
                TensorView::new(*dtype, shape.clone(), bytes)
                    .map(|t| (name.clone(), t))
                    .map_err(|e| e.to_string())
            })
            .collect::<std::result::Result<_, _>>()?;
        safetensors::serialize(views, Some(metadata)).map_err(|e| e.to_string())
    }

    /// The tensors of the file (the maps' bytes borrowed) and its metadata entry.
    fn tensors(
        &self,
    ) -> std::result::Result<(Vec<EncodedTensor<'_>>, HashMap<String, String>), String> {
        if self.meta.views.len() != self.views.len() {
            return Err(format!(
                "{} view records for {} predictions",
                self.meta.views.len(),
                self.views.len()
            ));
        }
        let mut tensors: Vec<EncodedTensor<'_>> = Vec::new();
        let mut c2w = Vec::with_capacity(16 * self.views.len());
        let mut k = Vec::with_capacity(4 * self.views.len());
        for (i, (m, v)) in self.meta.views.iter().zip(&self.views).enumerate() {
            let (w, h) = (m.width as usize, m.height as usize);
            for (what, map) in [("depth", &v.depth), ("confidence", &v.confidence)] {
                if (map.width as usize, map.height as usize) != (w, h) {
                    return Err(format!(
                        "view {}: {what} is {}×{}, expected {w}×{h}",
                        m.name, map.width, map.height
                    ));
                }
                tensors.push((
                    format!("{what}.{i}"),
                    vec![h, w],
                    Dtype::F32,
                    f32_bytes(&map.data),
                ));
            }
            if let Some(rays) = &v.rays {
                if rays.len() != w * h {
                    return Err(format!("view {}: {} rays for {w}×{h}", m.name, rays.len()));
                }
                tensors.push((
                    format!("rays.{i}"),
                    vec![h, w, 2],
                    Dtype::F32,
                    f32_bytes(rays.as_flattened()),
                ));
            }
            for row in v.c2w.to_rows() {
                c2w.extend(row);
            }
            let p = &v.intrinsics;
            k.extend([p.fx, p.fy, p.cx, p.cy]);
        }
        let n = self.views.len();
        tensors.push(("c2w".into(), vec![n, 4, 4], Dtype::F64, f64_bytes(&c2w)));
        tensors.push(("intrinsics".into(), vec![n, 4], Dtype::F64, f64_bytes(&k)));
        let meta = serde_json::to_string(&self.meta).map_err(|e| e.to_string())?;
        Ok((tensors, HashMap::from([("geoff3d".to_string(), meta)])))
    }

    /// Write atomically (temporary file + rename), the maps streamed through one buffer of
    /// [`WRITE_BUFFER`] bytes: the whole file (46 MB for 30 views at 518×392) was first encoded
    /// into a fresh buffer, mapped and zeroed by the kernel again for every chunk.
    pub fn write(&self, path: &Path) -> Result<()> {
        let bad = |m: String| IoError::format(path, m);
        let (mut tensors, metadata) = self.tensors().map_err(bad)?;
        let header = safetensors_header(&mut tensors, metadata).map_err(bad)?;
        write_atomic_with(path, |w| {
            // Large writes, as the whole encoded file was: a file written in pieces of a
            // tensor each (0.8 MB) made the fusion that maps it back 3 s slower at 2,000 views.
            let mut w = std::io::BufWriter::with_capacity(WRITE_BUFFER, w);
            w.write_all(&header)?;
            for (_, _, _, bytes) in &tensors {
                w.write_all(bytes)?;
            }
            w.flush()
        })
    }

    pub fn decode(bytes: &[u8], path: &Path) -> Result<ChunkArtifact> {
        let (meta, views) = decode_views(bytes, path, None)?;
        Ok(ChunkArtifact { meta, views })
    }

    pub fn read(path: &Path) -> Result<ChunkArtifact> {
        let (meta, views) = read_mapped(path, None)?;
        Ok(ChunkArtifact { meta, views })
    }

    /// The metadata and the views at `positions` (in that order) alone: the other views'
    /// maps are not decoded (a merge step needs a few shared views of a chunk, fusion its
    /// core views).
    pub fn read_views(
        path: &Path,
        positions: &[usize],
    ) -> Result<(ArtifactMeta, Vec<ArtifactView>)> {
        read_mapped(path, Some(positions))
    }

    /// The metadata alone, from the safetensors header (the tensors are not read): enough to
    /// tell which run and chunk a file belongs to.
    pub fn read_meta(path: &Path) -> Result<ArtifactMeta> {
        let bad = |m: String| IoError::format(path, format!("chunk artifact: {m}"));
        let (header, _, _) = read_header(path)?;
        parse_meta(header["__metadata__"]["geoff3d"].as_str(), &bad)
    }

    /// The views' cameras alone (camera-to-world pose, intrinsics): the header and the two
    /// small tensors are read, the maps are not (alignment and export need only the cameras).
    pub fn read_cameras(path: &Path) -> Result<Vec<(Se3, Pinhole)>> {
        let bad = |m: String| IoError::format(path, format!("chunk artifact: {m}"));
        let (header, data_start, mut file) = read_header(path)?;
        let meta = parse_meta(header["__metadata__"]["geoff3d"].as_str(), &bad)?;
        let n = meta.views.len();
        let mut f64_tensor = |name: &str, shape: &[u64]| -> Result<Vec<f64>> {
            use std::io::{Read, Seek, SeekFrom};
            let t = &header[name];
            let dims: Option<Vec<u64>> = t["shape"]
                .as_array()
                .map(|s| s.iter().filter_map(|d| d.as_u64()).collect());
            let offsets: Option<Vec<u64>> = t["data_offsets"]
                .as_array()
                .map(|s| s.iter().filter_map(|d| d.as_u64()).collect());
            let len = 8 * shape.iter().product::<u64>();
            match (t["dtype"].as_str(), dims, offsets.as_deref()) {
                (Some("F64"), Some(d), Some(&[start, end]))
                    if d == shape && end.checked_sub(start) == Some(len) =>
                {
                    let mut bytes = vec![0u8; len as usize];
                    file.seek(SeekFrom::Start(data_start + start))
                        .and_then(|_| file.read_exact(&mut bytes))
                        .map_err(|e| IoError::io(path, e))?;
                    Ok(f64_values(&bytes))
                }
                _ => Err(bad(format!(
                    "tensor {name} is missing or not F64 {shape:?}"
                ))),
            }
        };
        let c2w = f64_tensor("c2w", &[n as u64, 4, 4])?;
        let k = f64_tensor("intrinsics", &[n as u64, 4])?;
        Ok(meta
            .views
            .iter()
            .enumerate()
            .map(|(i, m)| (pose_at(&c2w, i), pinhole_at(&k, i, m)))
            .collect())
    }
}

/// [`decode_views`] of a mapped file.
fn read_mapped(
    path: &Path,
    positions: Option<&[usize]>,
) -> Result<(ArtifactMeta, Vec<ArtifactView>)> {
    let file = std::fs::File::open(path).map_err(|e| IoError::io(path, e))?;
    // Mapped rather than read: decoding copies the maps out once, where a read copied the
    // whole file into fresh (kernel-zeroed) memory first; a run reads every artifact several
    // times, and often only a few of its views.
    // SAFETY: read-only map of a file this crate writes atomically (a new file renamed into
    // place: an artifact is never rewritten or truncated in place); the map is dropped before
    // this returns.
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| IoError::io(path, e))?;
    decode_views(&map, path, positions)
}

/// An artifact's metadata and its views at `positions` (every view for `None`), checked
/// against the metadata's shapes.
fn decode_views(
    bytes: &[u8],
    path: &Path,
    positions: Option<&[usize]>,
) -> Result<(ArtifactMeta, Vec<ArtifactView>)> {
    let bad = |m: String| IoError::format(path, format!("chunk artifact: {m}"));
    let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| bad(e.to_string()))?;
    let (_, header) =
        safetensors::SafeTensors::read_metadata(bytes).map_err(|e| bad(e.to_string()))?;
    let meta = parse_meta(
        header
            .metadata()
            .as_ref()
            .and_then(|m| m.get("geoff3d"))
            .map(String::as_str),
        &bad,
    )?;
    let tensor = |name: &str, dtype: Dtype, shape: &[usize]| -> Result<&[u8]> {
        let t = st
            .tensor(name)
            .map_err(|_| bad(format!("tensor {name} is missing")))?;
        if t.dtype() != dtype || t.shape() != shape {
            return Err(bad(format!(
                "tensor {name} is {:?} {:?}, expected {dtype:?} {shape:?}",
                t.dtype(),
                t.shape()
            )));
        }
        Ok(t.data())
    };
    // Straight from the file's bytes (one pass, no intermediate copy).
    let as_f32 = |b: &[u8]| -> Vec<f32> {
        b.chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    };
    let n = meta.views.len();
    let c2w = f64_values(tensor("c2w", Dtype::F64, &[n, 4, 4])?);
    let k = f64_values(tensor("intrinsics", Dtype::F64, &[n, 4])?);
    let all: Vec<usize>;
    let positions = match positions {
        Some(p) => p,
        None => {
            all = (0..n).collect();
            &all
        }
    };
    let mut views = Vec::with_capacity(positions.len());
    for &i in positions {
        let m = meta
            .views
            .get(i)
            .ok_or_else(|| bad(format!("no view {i} (the chunk has {n})")))?;
        let (w, h) = (m.width as usize, m.height as usize);
        let map = |what: &str| -> Result<Map2> {
            Ok(Map2 {
                width: m.width,
                height: m.height,
                data: as_f32(tensor(&format!("{what}.{i}"), Dtype::F32, &[h, w])?),
            })
        };
        let rays_name = format!("rays.{i}");
        let rays = if st.tensor(&rays_name).is_ok() {
            let flat = as_f32(tensor(&rays_name, Dtype::F32, &[h, w, 2])?);
            Some(flat.chunks_exact(2).map(|r| [r[0], r[1]]).collect())
        } else {
            None
        };
        views.push(ArtifactView {
            c2w: pose_at(&c2w, i),
            intrinsics: pinhole_at(&k, i, m),
            depth: map("depth")?,
            confidence: map("confidence")?,
            rays,
        });
    }
    Ok((meta, views))
}

/// A safetensors file's JSON header, where its tensor data starts, and the open file.
fn read_header(path: &Path) -> Result<(serde_json::Value, u64, std::fs::File)> {
    use std::io::Read;
    let bad = |m: String| IoError::format(path, format!("chunk artifact: {m}"));
    let mut file = std::fs::File::open(path).map_err(|e| IoError::io(path, e))?;
    let mut len = [0u8; 8];
    file.read_exact(&mut len)
        .map_err(|e| IoError::io(path, e))?;
    let len = u64::from_le_bytes(len);
    // safetensors caps its header at 100 MB.
    if len > 100_000_000 {
        return Err(bad(format!("header of {len} bytes")));
    }
    let mut header = vec![0u8; len as usize];
    file.read_exact(&mut header)
        .map_err(|e| IoError::io(path, e))?;
    let header: serde_json::Value =
        serde_json::from_slice(&header).map_err(|e| bad(format!("header: {e}")))?;
    Ok((header, 8 + len, file))
}

/// Little-endian f64 values of a tensor's bytes.
fn f64_values(b: &[u8]) -> Vec<f64> {
    b.chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect()
}

/// The `i`-th view's intrinsics of a `[V, 4]` intrinsics tensor (`fx fy cx cy`).
fn pinhole_at(k: &[f64], i: usize, m: &ArtifactViewMeta) -> Pinhole {
    let kk = &k[4 * i..4 * i + 4];
    Pinhole::new(kk[0], kk[1], kk[2], kk[3], m.width, m.height)
}

/// The `i`-th camera-to-world pose of a `[V, 4, 4]` c2w tensor.
fn pose_at(c2w: &[f64], i: usize) -> Se3 {
    let mut rows = [[0.0; 4]; 4];
    for (r, row) in rows.iter_mut().enumerate() {
        row.copy_from_slice(&c2w[16 * i + 4 * r..16 * i + 4 * r + 4]);
    }
    Se3::from_rows(&rows)
}

/// The geoff3d metadata of an artifact's header, of this build's layout version.
fn parse_meta(text: Option<&str>, bad: &dyn Fn(String) -> IoError) -> Result<ArtifactMeta> {
    let text = text.ok_or_else(|| bad("no geoff3d metadata".into()))?;
    let meta: ArtifactMeta =
        serde_json::from_str(text).map_err(|e| bad(format!("metadata: {e}")))?;
    if meta.version != ARTIFACT_VERSION {
        return Err(bad(format!(
            "layout version {} (this build reads {ARTIFACT_VERSION})",
            meta.version
        )));
    }
    Ok(meta)
}

impl ChunkArtifact {
    /// A small two-view artifact with every field set (one core view, one with per-pixel
    /// rays): the round-trip tests' sample and the fuzzer's seed.
    pub fn example() -> ChunkArtifact {
        let view = |name: &str, idx: usize, core: bool, rays: bool| {
            let (w, h) = (4u32, 3u32);
            let depth = Map2 {
                width: w,
                height: h,
                data: (0..12).map(|x| x as f32 * 0.5).collect(),
            };
            let confidence = Map2 {
                width: w,
                height: h,
                data: (0..12).map(|x| 1.0 / (1.0 + x as f32)).collect(),
            };
            (
                ArtifactViewMeta {
                    name: name.into(),
                    scene_index: idx,
                    is_core: core,
                    width: w,
                    height: h,
                },
                ArtifactView {
                    c2w: Se3::new(
                        geoff3d_core::rotation::rot_z(0.7),
                        Vec3::new(1.0, -2.0, 90.5),
                    ),
                    intrinsics: Pinhole::new(3.1, 3.2, 2.0, 1.5, w, h),
                    depth,
                    confidence,
                    rays: rays.then(|| (0..12).map(|x| [x as f32, -(x as f32)]).collect()),
                },
            )
        };
        let (m0, v0) = view("a.png", 3, true, false);
        let (m1, v1) = view("b.png", 9, false, true);
        ChunkArtifact {
            meta: ArtifactMeta {
                version: ARTIFACT_VERSION,
                chunk_id: 7,
                key: "010".into(),
                predictor: "simulated:anchored".into(),
                frame: OutputFrame::World,
                norm_centre: [1.0, 2.0, 3.0],
                norm_scale: 12.5,
                run_fingerprint: "abc".into(),
                views: vec![m0, m1],
                extra: serde_json::json!({"leaf": {"s": 1.0}}),
            },
            views: vec![v0, v1],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_is_exact_and_deterministic() {
        let dir = tempfile::tempdir().unwrap();
        let p = artifact_path(dir.path(), 7);
        let a = ChunkArtifact::example();
        a.write(&p).unwrap();
        let b = ChunkArtifact::read(&p).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.encode().unwrap(), b.encode().unwrap());
        // The streamed file is the safetensors crate's own serialisation, byte for byte.
        assert_eq!(std::fs::read(&p).unwrap(), a.encode().unwrap());
        // The header alone gives the same metadata; a file that is not an artifact does not.
        assert_eq!(ChunkArtifact::read_meta(&p).unwrap(), a.meta);
        // So do the cameras alone.
        let cameras: Vec<(Se3, Pinhole)> = a.views.iter().map(|v| (v.c2w, v.intrinsics)).collect();
        assert_eq!(ChunkArtifact::read_cameras(&p).unwrap(), cameras);
        std::fs::write(&p, b"not an artifact at all").unwrap();
        assert!(ChunkArtifact::read_meta(&p).is_err());
        assert!(ChunkArtifact::read_cameras(&p).is_err());
    }

    #[test]
    fn chosen_views_alone_are_the_same_views() {
        let dir = tempfile::tempdir().unwrap();
        let p = artifact_path(dir.path(), 7);
        let a = ChunkArtifact::example();
        a.write(&p).unwrap();
        let (meta, views) = ChunkArtifact::read_views(&p, &[1, 0, 1]).unwrap();
        assert_eq!(meta, a.meta);
        assert_eq!(
            views,
            vec![a.views[1].clone(), a.views[0].clone(), a.views[1].clone()]
        );
        assert!(ChunkArtifact::read_views(&p, &[]).unwrap().1.is_empty());
        let e = ChunkArtifact::read_views(&p, &[2]).unwrap_err().to_string();
        assert!(e.contains("no view 2") && e.contains("chunk_00007"), "{e}");
    }

    #[test]
    fn truncated_or_foreign_files_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.safetensors");
        let bytes = ChunkArtifact::example().encode().unwrap();
        std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
        let e = ChunkArtifact::read(&p).unwrap_err().to_string();
        assert!(
            e.contains("x.safetensors") && e.contains("chunk artifact"),
            "{e}"
        );
        std::fs::write(&p, b"not a tensor file").unwrap();
        assert!(ChunkArtifact::read(&p).is_err());
    }
}
