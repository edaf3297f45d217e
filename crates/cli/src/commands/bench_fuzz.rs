//! `geoff3d bench fuzz`: every file parser of geoff3d under a seeded mutation fuzzer for a
//! fixed budget (time or iterations per target). Seeds are real inputs (the Mirafiori DJI
//! JPEGs, the `.pth` fixtures) and files made by the project's own writers; each mutated input
//! goes through the public entry point inside `catch_unwind`. A parser may accept or refuse an
//! input; it must never panic. The table says how often each happened.

use super::fuzz_mutate::{input_for, InputKind};
use anyhow::{bail, Context, Result};
use clap::Args;
use geoff3d_core::predictor::Map2;
use geoff3d_core::rotation::c2w_from_yaw_pitch_roll_deg;
use geoff3d_core::{Geodetic, Pinhole, Se3, Vec3};
use geoff3d_io::chunk_artifact::ChunkArtifact;
use geoff3d_io::ply::{encode_ply, CoordPrecision, PointCloud};
use std::cell::OnceCell;
use std::fmt::Display;
use std::ops::Range;
use std::panic::{catch_unwind, AssertUnwindSafe, PanicHookInfo};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Instant;

#[derive(Args, Debug)]
pub struct FuzzArgs {
    /// Time budget per target in seconds (10 when neither this nor --iterations is given).
    #[arg(long, conflicts_with = "iterations")]
    seconds: Option<f64>,
    /// Inputs per target (the unmutated seeds first) instead of a time budget.
    #[arg(long)]
    iterations: Option<u64>,
    /// Seed of every mutation: the same seed gives the same inputs.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Targets to fuzz, comma-separated (default: all; an unknown name lists them).
    #[arg(long, value_delimiter = ',')]
    targets: Vec<String>,
    /// Folder to write each input that made a parser panic into (also those whose panic the
    /// parser caught itself).
    #[arg(long)]
    save_dir: Option<PathBuf>,
    /// Real drone JPEGs whose metadata seeds the JPEG, EXIF and XMP targets.
    #[arg(long, default_value = "../shared/data/mirafiori/images")]
    images: PathBuf,
    /// Folder of PyTorch `.pth` checkpoints that seed the `pth` target.
    #[arg(long, default_value = "crates/model/tests/fixtures")]
    pth_fixtures: PathBuf,
    /// Instead of fuzzing, run this one file (e.g. a saved input) through the targets and say
    /// what each did; fails if one panics.
    #[arg(long)]
    replay: Option<PathBuf>,
}

/// Seconds per target when no budget is given.
const DEFAULT_SECONDS: f64 = 10.0;

/// Real images whose headers seed the JPEG targets (more add little: the survey's images
/// share one camera and one layout).
const JPEG_SEED_IMAGES: usize = 3;

/// Bytes of entropy-coded scan kept after the real headers: enough for the truncation check
/// to see a scan, small enough to keep an iteration cheap.
const SCAN_BYTES_KEPT: usize = 2048;

/// Working size the `rgb` target decodes to (any small size: the decoder runs at full size).
const RGB_WORKING_SIZE: (u32, u32) = (32, 24);

/// What a parser did with one input: accepted it, or refused it with this message.
type Verdict = std::result::Result<(), String>;

fn verdict<T, E: Display>(r: std::result::Result<T, E>) -> Verdict {
    r.map(drop).map_err(|e| e.to_string())
}

/// How the input reaches the parser.
enum Entry {
    Bytes(fn(&[u8], &Path) -> Verdict),
    /// Text parsers get the input as (lossy) UTF-8.
    Text(fn(&str, &Path) -> Verdict),
    /// Readers that take a path get the input written to a scratch file.
    File(fn(&Path) -> Verdict),
}

struct Target {
    name: &'static str,
    entry_point: &'static str,
    /// Extension of the scratch file and of saved inputs (readers dispatch on it).
    ext: &'static str,
    kind: InputKind,
    entry: Entry,
    seeds: fn(&SeedSources) -> Result<Vec<Vec<u8>>>,
}

const TARGETS: &[Target] = &[
    Target {
        name: "jpeg_headers",
        entry_point: "geoff3d_io::jpeg::read_jpeg_headers",
        ext: "jpg",
        kind: InputKind::WithText,
        entry: Entry::File(|p| verdict(geoff3d_io::jpeg::read_jpeg_headers(p))),
        seeds: jpeg_header_seeds,
    },
    Target {
        name: "jpeg_meta",
        entry_point: "geoff3d_io::image_meta::read_jpeg_meta",
        ext: "jpg",
        kind: InputKind::WithText,
        entry: Entry::File(|p| verdict(geoff3d_io::image_meta::read_jpeg_meta(p))),
        seeds: jpeg_header_seeds,
    },
    Target {
        name: "rgb",
        entry_point: "geoff3d_io::rgb::read_rgb_at",
        ext: "jpg",
        kind: InputKind::Binary,
        entry: Entry::File(|p| {
            let (w, h) = RGB_WORKING_SIZE;
            verdict(geoff3d_io::rgb::read_rgb_at(p, w, h))
        }),
        seeds: rgb_seeds,
    },
    Target {
        name: "xmp",
        entry_point: "geoff3d_io::xmp::parse_xmp",
        ext: "xml",
        kind: InputKind::WithText,
        entry: Entry::Text(xmp_verdict),
        seeds: xmp_seeds,
    },
    Target {
        name: "ply",
        entry_point: "geoff3d_io::ply::parse_ply",
        ext: "ply",
        kind: InputKind::WithText,
        entry: Entry::Bytes(|b, p| verdict(geoff3d_io::ply::parse_ply(b, p))),
        seeds: ply_seeds,
    },
    Target {
        name: "las",
        entry_point: "geoff3d_io::las::read_las",
        ext: "las",
        kind: InputKind::Binary,
        entry: Entry::File(|p| verdict(geoff3d_io::las::read_las(p))),
        seeds: |_| las_seeds("las"),
    },
    Target {
        name: "laz",
        entry_point: "geoff3d_io::las::read_las",
        ext: "laz",
        kind: InputKind::Binary,
        entry: Entry::File(|p| verdict(geoff3d_io::las::read_las(p))),
        seeds: |_| las_seeds("laz"),
    },
    Target {
        name: "cams",
        entry_point: "geoff3d_io::cams::parse_cam",
        ext: "txt",
        kind: InputKind::WithText,
        entry: Entry::Text(|t, p| verdict(geoff3d_io::cams::parse_cam(t, p))),
        seeds: |_| Ok(cam_seeds()),
    },
    Target {
        name: "priors_csv",
        entry_point: "geoff3d_io::priors_csv::parse_priors_csv",
        ext: "csv",
        kind: InputKind::WithText,
        entry: Entry::Text(|t, p| verdict(geoff3d_io::priors_csv::parse_priors_csv(t, p))),
        seeds: |_| Ok(priors_seeds()),
    },
    Target {
        name: "npy",
        entry_point: "geoff3d_io::npy::parse_npy",
        ext: "npy",
        kind: InputKind::WithText,
        entry: Entry::Bytes(|b, p| verdict(geoff3d_io::npy::parse_npy(b, p))),
        seeds: |_| Ok(npy_seeds()),
    },
    Target {
        name: "chunk_artifact",
        entry_point: "geoff3d_io::chunk_artifact::ChunkArtifact::decode",
        ext: "safetensors",
        kind: InputKind::WithText,
        entry: Entry::Bytes(|b, p| verdict(ChunkArtifact::decode(b, p))),
        seeds: |_| Ok(vec![chunk_artifact_seed()?]),
    },
    Target {
        name: "safetensors",
        entry_point: "geoff3d_model::params::WeightFile::open + load",
        ext: "safetensors",
        kind: InputKind::WithText,
        entry: Entry::File(open_and_load_weights),
        seeds: |_| Ok(vec![chunk_artifact_seed()?, safetensors_seed()]),
    },
    Target {
        name: "pth",
        entry_point: "geoff3d_model::params::WeightFile::open + load",
        ext: "pth",
        kind: InputKind::Binary,
        entry: Entry::File(open_and_load_weights),
        seeds: pth_seeds,
    },
];

/// `parse_xmp` never fails (a broken packet yields what was read before the break): an input
/// counts as accepted when it gave at least one DJI or senseFly property.
fn xmp_verdict(text: &str, _: &Path) -> Verdict {
    let props = geoff3d_io::xmp::parse_xmp(text);
    if props.dji.is_empty() && props.sensefly.is_empty() {
        Err("no DJI or senseFly property".into())
    } else {
        Ok(())
    }
}

/// Opens a checkpoint and loads every tensor (loading reads the data the header points to).
fn open_and_load_weights(path: &Path) -> Verdict {
    let file = geoff3d_model::params::WeightFile::open(path).map_err(|e| e.to_string())?;
    let cpu = geoff3d_model::device::device_from_name("cpu").map_err(|e| e.to_string())?;
    for entry in file.entries() {
        file.load(&entry.name, &cpu).map_err(|e| e.to_string())?;
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Seeds
// ---------------------------------------------------------------------------------------

/// Where the seeds that are not made here come from; the real JPEGs are read once.
struct SeedSources {
    images: PathBuf,
    pth_fixtures: PathBuf,
    jpegs: OnceCell<Vec<RealJpeg>>,
}

/// The parts of a real drone JPEG the seeds are cut from.
struct RealJpeg {
    /// Everything before the entropy-coded scan: SOI, APP1 EXIF and XMP, tables, frame and
    /// scan headers.
    headers: Vec<u8>,
    scan: Vec<u8>,
    /// The APP1 segments (marker included).
    app1: Vec<Vec<u8>>,
    /// The EXIF thumbnail: a small, complete JPEG from the same camera.
    thumbnail: Vec<u8>,
    xmp: String,
}

impl SeedSources {
    fn jpegs(&self) -> Result<&[RealJpeg]> {
        if self.jpegs.get().is_none() {
            let read = read_real_jpegs(&self.images)?;
            let _ = self.jpegs.set(read);
        }
        Ok(self.jpegs.get().expect("set above"))
    }
}

/// Byte ranges of the header segments of a JPEG (marker and length included, SOS last) and
/// where its entropy-coded scan starts; `None` when the segments do not chain up to a SOS.
fn jpeg_segments(bytes: &[u8]) -> Option<(Vec<Range<usize>>, usize)> {
    if !bytes.starts_with(&[0xFF, 0xD8]) {
        return None;
    }
    let mut segments = Vec::new();
    let mut at = 2;
    loop {
        let marker = *bytes.get(at + 1).filter(|_| bytes[at] == 0xFF)?;
        let len = u16::from_be_bytes([*bytes.get(at + 2)?, *bytes.get(at + 3)?]) as usize;
        let segment = at..at + 2 + len;
        if segment.end > bytes.len() {
            return None;
        }
        at = segment.end;
        segments.push(segment);
        if marker == 0xDA {
            return Some((segments, at));
        }
    }
}

/// The thumbnail JPEG inside an APP1 EXIF segment: from its SOI to the first EOI after its
/// scan starts (an EOI cannot occur inside entropy-coded data).
fn exif_thumbnail(app1: &[u8]) -> Option<Vec<u8>> {
    let start = app1.windows(3).position(|w| w == [0xFF, 0xD8, 0xFF])?;
    let jpeg = &app1[start..];
    let (_, scan) = jpeg_segments(jpeg)?;
    let eoi = jpeg[scan..].windows(2).position(|w| w == [0xFF, 0xD9])?;
    Some(jpeg[..scan + eoi + 2].to_vec())
}

fn read_real_jpeg(path: &Path) -> Result<RealJpeg> {
    let bytes = std::fs::read(path).with_context(|| format!("reading seed {}", path.display()))?;
    let headers = geoff3d_io::jpeg::read_jpeg_headers(path)?;
    let (segments, scan) =
        jpeg_segments(&bytes).with_context(|| format!("{}: no scan header", path.display()))?;
    let app1: Vec<Vec<u8>> = segments
        .iter()
        .filter(|s| bytes[s.start + 1] == 0xE1)
        .map(|s| bytes[s.clone()].to_vec())
        .collect();
    let thumbnail = app1
        .iter()
        .find_map(|s| exif_thumbnail(s))
        .with_context(|| format!("{}: no EXIF thumbnail", path.display()))?;
    Ok(RealJpeg {
        headers: bytes[..scan].to_vec(),
        scan: bytes[scan..].to_vec(),
        app1,
        thumbnail,
        xmp: headers
            .xmp
            .with_context(|| format!("{}: no XMP packet", path.display()))?,
    })
}

fn read_real_jpegs(dir: &Path) -> Result<Vec<RealJpeg>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| {
            format!(
                "reading the seed images in {} (run from the repository root, or give --images)",
                dir.display()
            )
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("jpg")))
        .collect();
    paths.sort();
    if paths.is_empty() {
        bail!("no JPEG seed images in {}", dir.display());
    }
    paths
        .iter()
        .take(JPEG_SEED_IMAGES)
        .map(|p| read_real_jpeg(p))
        .collect()
}

/// The real headers with the scan cut short.
fn cut_scan(jpeg: &RealJpeg) -> Vec<u8> {
    let kept = SCAN_BYTES_KEPT.min(jpeg.scan.len().saturating_sub(2));
    let mut out = jpeg.headers.clone();
    out.extend_from_slice(&jpeg.scan[..kept]);
    out.extend_from_slice(&[0xFF, 0xD9]);
    out
}

/// The thumbnail with the real APP1 EXIF and XMP segments spliced in after its SOI: a small,
/// complete, decodable JPEG that carries the survey's real metadata.
fn thumbnail_with_metadata(jpeg: &RealJpeg) -> Vec<u8> {
    let mut out = vec![0xFF, 0xD8];
    for segment in &jpeg.app1 {
        out.extend_from_slice(segment);
    }
    out.extend_from_slice(&jpeg.thumbnail[2..]);
    out
}

fn jpeg_header_seeds(src: &SeedSources) -> Result<Vec<Vec<u8>>> {
    let jpegs = src.jpegs()?;
    Ok(jpegs
        .iter()
        .flat_map(|j| [cut_scan(j), thumbnail_with_metadata(j)])
        .collect())
}

fn rgb_seeds(src: &SeedSources) -> Result<Vec<Vec<u8>>> {
    Ok(src.jpegs()?.iter().map(thumbnail_with_metadata).collect())
}

/// The real DJI packets and a senseFly-style one (properties as child elements).
fn xmp_seeds(src: &SeedSources) -> Result<Vec<Vec<u8>>> {
    let mut seeds: Vec<Vec<u8>> = src
        .jpegs()?
        .iter()
        .map(|j| j.xmp.clone().into_bytes())
        .collect();
    seeds.push(
        br#"<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#">
<rdf:Description xmlns:senseFly="http://www.sensefly.com/sensefly/1.0/">
<senseFly:Heading>271.5</senseFly:Heading><senseFly:PitchAngle>-2.0</senseFly:PitchAngle>
<senseFly:RollAngle>1.25 &amp; more</senseFly:RollAngle><senseFly:GPSXYAccuracy>0.02</senseFly:GPSXYAccuracy>
</rdf:Description></rdf:RDF></x:xmpmeta>"#
            .to_vec(),
    );
    Ok(seeds)
}

/// A small cloud with every attribute the PLY and LAS writers store.
fn sample_cloud() -> PointCloud {
    let points: Vec<[f64; 3]> = (0..12)
        .map(|i| {
            let f = i as f64;
            [f * 1.5 - 4.0, 20.0 - f * 0.75, 100.0 + (f * 0.7).sin()]
        })
        .collect();
    let n = points.len();
    PointCloud {
        colors: Some(
            (0..n)
                .map(|i| [i as u8 * 20, 255 - i as u8 * 9, 128])
                .collect(),
        ),
        confidence: Some((0..n).map(|i| 1.0 / (1.0 + i as f32)).collect()),
        normals: Some((0..n).map(|i| [0.0, (i as f32).sin(), 1.0]).collect()),
        points,
    }
}

/// Binary little-endian PLY from the project's writer (float and double coordinates), an
/// ASCII PLY with elements before and after the vertices, and a big-endian one whose vertex
/// records hold a list (variable record size).
fn ply_seeds(_: &SeedSources) -> Result<Vec<Vec<u8>>> {
    let cloud = sample_cloud();
    let plain = PointCloud::from_points(cloud.points.clone());
    let mut seeds = vec![
        encode_ply(&cloud, CoordPrecision::Float).map_err(anyhow::Error::msg)?,
        encode_ply(&plain, CoordPrecision::Double).map_err(anyhow::Error::msg)?,
    ];
    let mut ascii = String::from(
        "ply\nformat ascii 1.0\ncomment made by geoff3d bench fuzz\nelement camera 1\n\
         property float focal\nelement vertex 3\nproperty float x\nproperty float y\n\
         property double z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n\
         property float confidence\nelement face 1\nproperty list uchar int vertex_indices\n\
         end_header\n",
    );
    ascii.push_str(
        "1000.5\n0 0 0 255 0 0 0.5\n1.5 -2 3e2 0 255 0 1\n-0 4 5 0 0 255 0.25\n3 0 1 2\n",
    );
    seeds.push(ascii.into_bytes());
    let mut big = b"ply\nformat binary_big_endian 1.0\nelement info 1\n\
        property list uchar int ids\nelement vertex 2\nproperty double x\nproperty double y\n\
        property double z\nproperty list uchar float extra\nend_header\n"
        .to_vec();
    big.extend_from_slice(&[2, 0, 0, 0, 7, 0, 0, 0, 9]);
    for v in 0..2u8 {
        for c in [1.0f64, -2.0, 3.5] {
            big.extend_from_slice(&(c * f64::from(v + 1)).to_be_bytes());
        }
        big.push(v);
        for _ in 0..v {
            big.extend_from_slice(&0.5f32.to_be_bytes());
        }
    }
    seeds.push(big);
    Ok(seeds)
}

/// LAS or LAZ files from the project's writers: with colours, without, and georeferenced
/// (UTM with a WKT VLR).
fn las_seeds(ext: &str) -> Result<Vec<Vec<u8>>> {
    let dir = tempfile::tempdir()?;
    let cloud = sample_cloud();
    let plain = PointCloud::from_points(cloud.points.clone());
    let colored = dir.path().join(format!("colored.{ext}"));
    let bare = dir.path().join(format!("plain.{ext}"));
    let utm = dir.path().join(format!("utm.{ext}"));
    geoff3d_io::las::write_las(&colored, &cloud)?;
    geoff3d_io::las::write_las(&bare, &plain)?;
    geoff3d_io::las::write_las_utm(&utm, &cloud, Geodetic::new(45.0316, 7.6205, 349.6))?;
    [colored, bare, utm]
        .iter()
        .map(|p| Ok(std::fs::read(p)?))
        .collect()
}

/// Camera files from the project's writer, and an MVSNet file with commas and a depth range.
fn cam_seeds() -> Vec<Vec<u8>> {
    let nadir = Se3::new(
        c2w_from_yaw_pitch_roll_deg(106.8, -90.0, 0.0),
        Vec3::new(12.5, -40.25, 101.0),
    );
    let oblique = Se3::new(
        c2w_from_yaw_pitch_roll_deg(-33.0, -45.0, 1.5),
        Vec3::new(0.0, 3.0, 50.0),
    );
    let k = Pinhole::new(1913.33, 1913.33, 800.0, 650.0, 1600, 1300);
    vec![
        geoff3d_io::cams::format_cam(&nadir, &k).into_bytes(),
        geoff3d_io::cams::format_cam(&oblique, &k.resized(518, 421)).into_bytes(),
        b"extrinsic\n1,0,0,0\n0,1,0,0\n0,0,1,5\n0,0,0,1\n\nintrinsic\n100 0 50\n0 100 40\n0 0 1\n\n425 2.5\n"
            .to_vec(),
    ]
}

/// Priors tables with geographic and with local positions, empty cells and extra columns.
fn priors_seeds() -> Vec<Vec<u8>> {
    vec![
        b"name,lat,lon,alt,rel_alt,yaw,pitch,roll,fx,fy,cx,cy,width,height\n\
          DJI_0010.JPG,45.03159567,7.62046586,349.583,44.497,106.8,-90.0,0.0,1913.33,1913.33,800,650,1600,1300\n\
          DJI_0020.JPG,45.03161,7.62052,349.61,44.5,106.9,-89.9,0.0,,,,,1600,1300\n\
          DJI_0030.JPG,45.0316,7.6206,349.6,,,,,,,,,,\n"
            .to_vec(),
        "\u{feff}Name, x, y, z, yaw, pitch, roll, note\n\
          a.png, 0.0, 0.0, 100.0, 0, -90, 0, first\n\
          b.png, 12.5, -3.25, 100.5, 90, -80, 1.5, \"quoted, with comma\"\n"
            .as_bytes()
            .to_vec(),
    ]
}

/// `.npy` bytes with a format 2.0 header (4-byte length) and `body`.
fn npy_v2(header: &str, body: &[u8]) -> Vec<u8> {
    let mut out = b"\x93NUMPY\x02\x00".to_vec();
    out.extend_from_slice(&(header.len() as u32).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(body);
    out
}

/// The project's writer (little-endian f32), and format 2.0 files in Fortran order (f64) and
/// with a leading unit axis (u8).
fn npy_seeds() -> Vec<Vec<u8>> {
    let map = Map2 {
        width: 4,
        height: 3,
        data: (0..12).map(|i| i as f32 * 0.25 - 1.0).collect(),
    };
    let f64_body: Vec<u8> = (0..6)
        .flat_map(|i| (f64::from(i) * 1.5).to_le_bytes())
        .collect();
    vec![
        geoff3d_io::npy::encode_npy(&map),
        npy_v2(
            "{'descr': '<f8', 'fortran_order': True, 'shape': (2, 3), }\n",
            &f64_body,
        ),
        npy_v2(
            "{'descr': '|u1', 'fortran_order': False, 'shape': (1, 2, 5), }\n",
            &[0, 1, 2, 3, 4, 250, 251, 252, 253, 254],
        ),
    ]
}

/// A two-view chunk artifact (one view with per-pixel rays), written by the safetensors crate.
fn chunk_artifact_seed() -> Result<Vec<u8>> {
    ChunkArtifact::example()
        .encode()
        .map_err(anyhow::Error::msg)
}

/// A safetensors file laid out by hand with one tensor of each dtype a checkpoint may hold
/// (the chunk artifact seed has only f32 and f64).
fn safetensors_seed() -> Vec<u8> {
    let tensors: [(&str, &str, &[usize], usize); 5] = [
        ("blocks.0.weight", "F16", &[2, 3], 2),
        ("blocks.0.bias", "BF16", &[3], 2),
        ("head.scale", "F64", &[1], 8),
        ("steps", "I64", &[], 8),
        ("mask", "U8", &[2, 2], 1),
    ];
    let mut header = String::from("{\"__metadata__\":{\"format\":\"pt\"}");
    let mut offset = 0usize;
    for (name, dtype, shape, size) in tensors {
        let bytes = shape.iter().product::<usize>() * size;
        let dims: Vec<String> = shape.iter().map(usize::to_string).collect();
        header.push_str(&format!(
            ",\"{name}\":{{\"dtype\":\"{dtype}\",\"shape\":[{}],\"data_offsets\":[{offset},{}]}}",
            dims.join(","),
            offset + bytes
        ));
        offset += bytes;
    }
    header.push('}');
    let mut out = (header.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(header.as_bytes());
    out.extend((0..offset).map(|i| (i * 37 % 251) as u8));
    out
}

fn pth_seeds(src: &SeedSources) -> Result<Vec<Vec<u8>>> {
    let dir = &src.pth_fixtures;
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| {
            format!(
                "reading the .pth fixtures in {} (run from the repository root, or give --pth-fixtures)",
                dir.display()
            )
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "pth"))
        .collect();
    paths.sort();
    if paths.is_empty() {
        bail!("no .pth fixtures in {}", dir.display());
    }
    paths.iter().map(|p| Ok(std::fs::read(p)?)).collect()
}

// ---------------------------------------------------------------------------------------
// Running
// ---------------------------------------------------------------------------------------

/// The message and place of the last panic, recorded by the quiet hook while fuzzing (a
/// mutex, not a thread local: parsers that use rayon panic on a worker thread).
static LAST_PANIC: Mutex<Option<String>> = Mutex::new(None);

/// Panics seen by the quiet hook, including those a parser catches itself (the model crate
/// contains the panics of candle's PyTorch reader): the table reports them as contained.
static PANICS_SEEN: AtomicU64 = AtomicU64::new(0);

type PanicHook = Box<dyn Fn(&PanicHookInfo<'_>) + Sync + Send + 'static>;

/// While alive, panics are recorded in [`LAST_PANIC`] instead of printed (thousands of
/// expected-looking backtraces would bury the report); the previous hook comes back on drop.
struct QuietPanics(Option<PanicHook>);

impl QuietPanics {
    fn install() -> Self {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(|info| {
            let payload = info
                .payload()
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| info.payload().downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "(non-text panic payload)".into());
            let place = info
                .location()
                .map(|l| format!(" at {}:{}", l.file(), l.line()))
                .unwrap_or_default();
            *LAST_PANIC.lock().unwrap_or_else(|e| e.into_inner()) = Some(payload + &place);
            PANICS_SEEN.fetch_add(1, Ordering::SeqCst);
        }));
        QuietPanics(Some(previous))
    }
}

impl Drop for QuietPanics {
    fn drop(&mut self) {
        if let Some(previous) = self.0.take() {
            std::panic::set_hook(previous);
        }
    }
}

enum Budget {
    Seconds(f64),
    Iterations(u64),
}

impl Budget {
    fn allows(&self, iteration: u64, started: Instant) -> bool {
        match *self {
            Budget::Seconds(s) => iteration == 0 || started.elapsed().as_secs_f64() < s,
            Budget::Iterations(n) => iteration < n,
        }
    }
}

struct PanicRecord {
    iteration: u64,
    message: String,
    saved: Option<PathBuf>,
}

/// What one target did over its budget.
struct Tally {
    seeds: usize,
    iterations: u64,
    accepted: u64,
    rejected: u64,
    panics: Vec<PanicRecord>,
    /// Panics that the entry point caught itself and turned into an error.
    contained: u64,
    seconds: f64,
    slowest_seconds: f64,
}

enum Outcome {
    Accepted,
    Rejected(String),
    Panicked(String),
}

/// Runs one input through the target's entry point, catching any panic; also returns how many
/// panics the entry point caught itself.
fn run_input(target: &Target, input: &[u8], scratch: &Path) -> Result<(Outcome, u64)> {
    let label = Path::new("fuzz-input").with_extension(target.ext);
    if matches!(target.entry, Entry::File(_)) {
        std::fs::write(scratch, input).with_context(|| format!("writing {}", scratch.display()))?;
    }
    let seen_before = PANICS_SEEN.load(Ordering::SeqCst);
    let result = catch_unwind(AssertUnwindSafe(|| match target.entry {
        Entry::Bytes(parse) => parse(input, &label),
        Entry::Text(parse) => parse(&String::from_utf8_lossy(input), &label),
        Entry::File(read) => read(scratch),
    }));
    let seen = PANICS_SEEN.load(Ordering::SeqCst) - seen_before;
    Ok(match result {
        Ok(Ok(())) => (Outcome::Accepted, seen),
        Ok(Err(message)) => (Outcome::Rejected(message), seen),
        Err(_) => {
            let message = LAST_PANIC
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .take()
                .unwrap_or_else(|| "(no message)".into());
            (Outcome::Panicked(message), seen.saturating_sub(1))
        }
    })
}

/// Writes an input that made a parser panic (`kind`: "panic", or "contained" for a panic the
/// entry point caught), named so that the run that found it is known.
fn save_input(
    dir: &Path,
    target: &Target,
    seed: u64,
    iteration: u64,
    kind: &str,
    input: &[u8],
) -> Result<PathBuf> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let path = dir.join(format!(
        "{}-seed{seed}-iter{iteration}-{kind}.{}",
        target.name, target.ext
    ));
    std::fs::write(&path, input).with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

fn fuzz_target(
    target: &Target,
    seeds: &[Vec<u8>],
    budget: &Budget,
    args: &FuzzArgs,
    scratch_dir: &Path,
) -> Result<Tally> {
    let scratch = scratch_dir.join(format!("input.{}", target.ext));
    let mut tally = Tally {
        seeds: seeds.len(),
        iterations: 0,
        accepted: 0,
        rejected: 0,
        panics: Vec::new(),
        contained: 0,
        seconds: 0.0,
        slowest_seconds: 0.0,
    };
    let started = Instant::now();
    while budget.allows(tally.iterations, started) {
        let iteration = tally.iterations;
        let input = input_for(seeds, target.kind, args.seed, target.name, iteration);
        let t = Instant::now();
        let (outcome, contained) = run_input(target, &input, &scratch)?;
        tally.contained += contained;
        tally.slowest_seconds = tally.slowest_seconds.max(t.elapsed().as_secs_f64());
        let save = |kind: &str| match &args.save_dir {
            Some(dir) => save_input(dir, target, args.seed, iteration, kind, &input).map(Some),
            None => Ok(None),
        };
        if contained > 0 {
            save("contained")?;
        }
        match outcome {
            Outcome::Accepted => tally.accepted += 1,
            Outcome::Rejected(_) => tally.rejected += 1,
            Outcome::Panicked(message) => {
                let saved = save("panic")?;
                eprintln!(
                    "fuzz {}: PANIC at iteration {iteration}: {message}",
                    target.name
                );
                tally.panics.push(PanicRecord {
                    iteration,
                    message,
                    saved,
                });
            }
        }
        tally.iterations += 1;
    }
    tally.seconds = started.elapsed().as_secs_f64();
    Ok(tally)
}

fn selected_targets(names: &[String]) -> Result<Vec<&'static Target>> {
    if names.is_empty() {
        return Ok(TARGETS.iter().collect());
    }
    names
        .iter()
        .map(|name| {
            TARGETS.iter().find(|t| t.name == name).with_context(|| {
                let all: Vec<&str> = TARGETS.iter().map(|t| t.name).collect();
                format!(
                    "unknown fuzz target {name:?}; the targets are {}",
                    all.join(", ")
                )
            })
        })
        .collect()
}

fn print_table(rows: &[(&Target, Tally)]) {
    println!(
        "| target | entry point | seed inputs | iterations | accepted (Ok) | rejected (Err) | panics | contained panics | iterations/s | slowest input |"
    );
    println!("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    for (target, t) in rows {
        println!(
            "| {} | `{}` | {} | {} | {} | {} | {} | {} | {:.0} | {:.1} ms |",
            target.name,
            target.entry_point,
            t.seeds,
            t.iterations,
            t.accepted,
            t.rejected,
            t.panics.len(),
            t.contained,
            t.iterations as f64 / t.seconds.max(1e-9),
            t.slowest_seconds * 1e3
        );
    }
}

/// Every panic with how to get its input again.
fn report_panics(rows: &[(&Target, Tally)], seed: u64) {
    for (target, t) in rows {
        for p in &t.panics {
            let again = match &p.saved {
                Some(saved) => format!(
                    "saved to {0}; replay: geoff3d bench fuzz --targets {1} --replay {0}",
                    saved.display(),
                    target.name
                ),
                None => format!(
                    "rebuild it: geoff3d bench fuzz --targets {} --seed {seed} --iterations {} --save-dir DIR",
                    target.name,
                    p.iteration + 1
                ),
            };
            eprintln!(
                "panic: {} iteration {}: {}\n  input {again}",
                target.name, p.iteration, p.message
            );
        }
    }
}

/// Runs one file through each target and prints what happened.
fn replay(file: &Path, targets: &[&Target]) -> Result<()> {
    let input = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
    let scratch_dir = tempfile::tempdir()?;
    let _quiet = QuietPanics::install();
    let mut panics = 0;
    for target in targets {
        let scratch = scratch_dir.path().join(format!("input.{}", target.ext));
        let (outcome, contained) = run_input(target, &input, &scratch)?;
        let what = match outcome {
            Outcome::Accepted => "accepted".to_string(),
            Outcome::Rejected(message) => format!("rejected: {message}"),
            Outcome::Panicked(message) => {
                panics += 1;
                format!("PANIC: {message}")
            }
        };
        let last_contained = LAST_PANIC
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .take()
            .filter(|_| contained > 0)
            .map(|m| format!("; the last: {m}"))
            .unwrap_or_default();
        println!(
            "{}: {what} ({contained} contained panics{last_contained})",
            target.name
        );
    }
    if panics > 0 {
        bail!("{panics} targets panicked on {}", file.display());
    }
    Ok(())
}

pub fn fuzz(args: FuzzArgs) -> Result<()> {
    let budget = match (args.seconds, args.iterations) {
        (_, Some(n)) => Budget::Iterations(n),
        (s, None) => Budget::Seconds(s.unwrap_or(DEFAULT_SECONDS)),
    };
    let targets = selected_targets(&args.targets)?;
    if let Some(file) = &args.replay {
        return replay(file, &targets);
    }
    let sources = SeedSources {
        images: args.images.clone(),
        pth_fixtures: args.pth_fixtures.clone(),
        jpegs: OnceCell::new(),
    };
    let scratch_dir = tempfile::tempdir()?;
    let mut rows = Vec::with_capacity(targets.len());
    for target in targets {
        let seeds = (target.seeds)(&sources)
            .with_context(|| format!("making the seeds of fuzz target {}", target.name))?;
        eprintln!("fuzz {}: {} seed inputs …", target.name, seeds.len());
        let tally = {
            let _quiet = QuietPanics::install();
            fuzz_target(target, &seeds, &budget, &args, scratch_dir.path())?
        };
        eprintln!(
            "fuzz {}: {} inputs in {:.1} s: {} accepted, {} rejected, {} panics ({} contained)",
            target.name,
            tally.iterations,
            tally.seconds,
            tally.accepted,
            tally.rejected,
            tally.panics.len(),
            tally.contained
        );
        rows.push((target, tally));
    }
    print_table(&rows);
    let panics: usize = rows.iter().map(|(_, t)| t.panics.len()).sum();
    if panics > 0 {
        report_panics(&rows, args.seed);
        bail!("{panics} inputs made a parser panic");
    }
    Ok(())
}
