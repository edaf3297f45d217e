//! Where parameters come from: a checkpoint file (memory-mapped safetensors, each tensor's pages
//! released once copied, or PyTorch `.pth`),
//! an in-memory map, a shape recorder (the full-size manifests without allocating) or
//! deterministic synthetic values (benchmarks). Modules ask for tensors by their official
//! state-dict name and shape, in `state_dict()` order.

use crate::error::{Ctx, ModelError, Result};
use crate::precision::Precision;
use candle_core::{DType, Device, Tensor, Var};
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};

/// Supplies one named parameter of a given shape.
pub trait ParamSource {
    fn get(&mut self, name: &str, shape: &[usize]) -> Result<Tensor>;
}

/// A [`ParamSource`] scoped to a name prefix (`encoder.blocks.3.` …).
pub struct Params<'a> {
    src: &'a mut dyn ParamSource,
    prefix: String,
    precision: Precision,
}

impl<'a> Params<'a> {
    /// Parameters for an f32 network.
    pub fn new(src: &'a mut dyn ParamSource) -> Self {
        Self::with_precision(src, Precision::F32)
    }

    /// Parameters for a network whose matrix products run in `precision`.
    pub fn with_precision(src: &'a mut dyn ParamSource, precision: Precision) -> Self {
        Self {
            src,
            prefix: String::new(),
            precision,
        }
    }

    /// The format of the network's matrix products.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// A sub-scope: `pp("blocks").pp(3)` asks for `blocks.3.*`.
    pub fn pp(&mut self, name: impl std::fmt::Display) -> Params<'_> {
        Params {
            src: &mut *self.src,
            prefix: format!("{}{}.", self.prefix, name),
            precision: self.precision,
        }
    }

    /// Like [`Params::pp`], consuming `self` so scopes can be chained into a binding.
    pub fn into_pp(self, name: impl std::fmt::Display) -> Params<'a> {
        Params {
            src: self.src,
            prefix: format!("{}{}.", self.prefix, name),
            precision: self.precision,
        }
    }

    pub fn get(&mut self, name: &str, shape: &[usize]) -> Result<Tensor> {
        let full = format!("{}{}", self.prefix, name);
        self.src.get(&full, shape)
    }
}

/// Buffers that are stored in the state dict but are not parameters (never trained).
pub fn is_buffer(name: &str) -> bool {
    name == "image_mean" || name == "image_std"
}

/// The network's parameters as trainable variables (buffers stay constants), in request
/// (`state_dict()`) order. Built once from an initial source through [`Initialising`]; as a
/// [`ParamSource`] it hands out the variables' current values, so a network built from it at
/// each step computes with the latest weights and back-propagates into the variables.
#[derive(Default)]
pub struct TrainableParams {
    vars: Vec<(String, Var)>,
    index: HashMap<String, usize>,
    buffers: HashMap<String, Tensor>,
}

impl TrainableParams {
    /// Starts creating the variables from `init` (a checkpoint, synthetic values, …): build the
    /// network once on the returned source, then call [`Initialising::finish`].
    pub fn initialise(init: &mut dyn ParamSource) -> Initialising<'_> {
        Initialising {
            init,
            params: TrainableParams::default(),
        }
    }

    /// The variables with their names, in `state_dict()` order.
    pub fn vars(&self) -> &[(String, Var)] {
        &self.vars
    }

    /// The variable named `name`.
    pub fn var(&self, name: &str) -> Option<&Var> {
        self.index.get(name).map(|&i| &self.vars[i].1)
    }

    /// Number of trainable values.
    pub fn value_count(&self) -> usize {
        self.vars.iter().map(|(_, v)| v.elem_count()).sum()
    }

    /// Every parameter and buffer by name (for saving a checkpoint).
    pub fn named_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out: Vec<(String, Tensor)> = self
            .vars
            .iter()
            .map(|(n, v)| (n.clone(), v.as_tensor().clone()))
            .collect();
        let mut buffers: Vec<_> = self.buffers.iter().collect();
        buffers.sort_by(|a, b| a.0.cmp(b.0));
        out.extend(buffers.into_iter().map(|(n, t)| (n.clone(), t.clone())));
        out
    }
}

impl ParamSource for TrainableParams {
    fn get(&mut self, name: &str, shape: &[usize]) -> Result<Tensor> {
        let t = match (self.index.get(name), self.buffers.get(name)) {
            (Some(&i), _) => self.vars[i].1.as_tensor().clone(),
            (None, Some(b)) => b.clone(),
            (None, None) => {
                return Err(ModelError::Input {
                    name: name.to_string(),
                    reason: "not a parameter of the trainable network".into(),
                })
            }
        };
        if t.dims() != shape {
            return Err(ModelError::Input {
                name: name.to_string(),
                reason: format!("shape {:?}, the network asks for {shape:?}", t.dims()),
            });
        }
        Ok(t)
    }
}

/// A [`ParamSource`] that turns each parameter of an initial source into a variable.
pub struct Initialising<'a> {
    init: &'a mut dyn ParamSource,
    params: TrainableParams,
}

impl Initialising<'_> {
    /// The variables created so far.
    pub fn finish(self) -> TrainableParams {
        self.params
    }
}

impl ParamSource for Initialising<'_> {
    fn get(&mut self, name: &str, shape: &[usize]) -> Result<Tensor> {
        if let Some(existing) = self.params.var(name) {
            return Ok(existing.as_tensor().clone());
        }
        let t = self
            .init
            .get(name, shape)?
            .to_dtype(DType::F32)
            .and_then(|t| t.contiguous())
            .ctx(name)?;
        if is_buffer(name) {
            self.params.buffers.insert(name.to_string(), t.clone());
            return Ok(t);
        }
        let var = Var::from_tensor(&t).ctx(name)?;
        let out = var.as_tensor().clone();
        self.params
            .index
            .insert(name.to_string(), self.params.vars.len());
        self.params.vars.push((name.to_string(), var));
        Ok(out)
    }
}

/// A zero-stride placeholder of any shape: it costs one float whatever its size.
fn placeholder(shape: &[usize], device: &Device) -> Result<Tensor> {
    Tensor::zeros((), DType::F32, device)
        .and_then(|t| t.broadcast_as(shape))
        .ctx("parameter placeholder")
}

/// Records every requested name and shape, in request order, and returns placeholders.
pub struct ShapeRecorder {
    pub entries: Vec<(String, Vec<usize>)>,
}

impl ShapeRecorder {
    pub fn new() -> Self {
        Self {
            entries: Vec::new(),
        }
    }
}

impl Default for ShapeRecorder {
    fn default() -> Self {
        Self::new()
    }
}

impl ParamSource for ShapeRecorder {
    fn get(&mut self, name: &str, shape: &[usize]) -> Result<Tensor> {
        self.entries.push((name.to_string(), shape.to_vec()));
        placeholder(shape, &Device::Cpu)
    }
}

/// Deterministic pseudo-random parameters (a hash of the name and index), scaled like a
/// trained network: weights ~ ±1/√fan_in, norms ≈ 1, LayerScale 0.1, position embeddings O(1).
/// Used for timing the full-size networks without a checkpoint.
pub struct SyntheticParams {
    pub device: Device,
}

fn splitmix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

impl ParamSource for SyntheticParams {
    fn get(&mut self, name: &str, shape: &[usize]) -> Result<Tensor> {
        let n: usize = shape.iter().product();
        let seed = geoff3d_core::hash::fnv1a64(name.bytes());
        let leaf = name.rsplit('.').next().unwrap_or(name);
        let (offset, amplitude) = if name == "image_mean" {
            return Tensor::from_vec(vec![0.485f32, 0.456, 0.406], shape, &self.device).ctx(name);
        } else if name == "image_std" {
            return Tensor::from_vec(vec![0.229f32, 0.224, 0.225], shape, &self.device).ctx(name);
        } else if leaf == "gamma" {
            (0.1, 0.05)
        } else if shape.len() == 1 && leaf == "weight" {
            (1.0, 0.1)
        } else if leaf == "bias" {
            (0.0, 0.02)
        } else if shape.len() >= 2 && leaf == "weight" {
            let fan_in: usize = shape[1..].iter().product();
            (0.0, 1.0 / (fan_in as f32).sqrt())
        } else {
            (0.0, 0.5)
        };
        let data: Vec<f32> = (0..n as u64)
            .map(|i| {
                let u = (splitmix(seed ^ i.wrapping_mul(0x2545_F491_4F6C_DD1D)) >> 40) as f32
                    / (1u64 << 24) as f32;
                offset + amplitude * (2.0 * u - 1.0) * 1.732
            })
            .collect();
        Tensor::from_vec(data, shape, &self.device).ctx(name)
    }
}

/// Name, shape and stored dtype of one tensor of a checkpoint.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TensorEntry {
    pub name: String,
    pub shape: Vec<usize>,
    pub dtype: DType,
}

enum Backing {
    Safetensors(crate::mapped_safetensors::MappedSafetensors),
    Pth(candle_core::pickle::PthTensors),
    Memory(HashMap<String, Tensor>),
}

/// The key under which training checkpoints (GeoFF3D's among them) keep the state dict.
const PTH_STATE_DICT_KEY: &str = "model";

/// Runs a call into candle's PyTorch reader with a panic turned into an error. Its unpickler
/// takes the fields of a tensor record out of tuples without checking their length
/// (`Vec::remove`) and multiplies sizes unchecked, so some corrupt checkpoints make it panic
/// rather than fail; for geoff3d those are unreadable files like any other. (The panic hook
/// still prints the panic; the error that follows says what it meant.)
fn without_panics<T>(read: impl FnOnce() -> candle_core::Result<T>) -> candle_core::Result<T> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(read)).unwrap_or_else(|_| {
        Err(candle_core::Error::Msg(
            "malformed pickle data (the reader panicked)".into(),
        ))
    })
}

/// Refuses tensor records whose data cannot be in the file: candle allocates what the shape
/// says before reading, and `torch.save` stores tensor data uncompressed, so no tensor holds
/// more bytes than the file.
fn check_pth_sizes(
    pth: &candle_core::pickle::PthTensors,
    file_len: u64,
) -> std::result::Result<(), String> {
    for ti in pth.tensor_infos().values() {
        let dims = ti.layout.shape().dims();
        let end = dims
            .iter()
            .try_fold(ti.dtype.size_in_bytes(), |n, &d| n.checked_mul(d))
            .and_then(|n| n.checked_add(ti.layout.start_offset()));
        if end.is_none_or(|end| end as u64 > file_len) {
            return Err(format!(
                "tensor {}: shape {dims:?} of {:?} at offset {} needs more bytes than the file's {file_len}",
                ti.name,
                ti.dtype,
                ti.layout.start_offset()
            ));
        }
    }
    Ok(())
}

/// Open a zip-format PyTorch checkpoint: `{"model": state_dict, ...}` (the state dict under
/// `model`, other entries such as the epoch or optimiser beside it) or a bare state dict.
/// Errors are plain reasons; the caller adds the path.
fn open_pth(path: &Path) -> std::result::Result<candle_core::pickle::PthTensors, String> {
    use candle_core::pickle::PthTensors;
    let unreadable = |e: candle_core::Error| {
        format!(
            "not a readable zip-format PyTorch checkpoint (truncated or corrupt file, or the \
             legacy pre-1.6 torch.save format): {e}"
        )
    };
    let read = |key| without_panics(|| PthTensors::new(path, key));
    let pth = match read(Some(PTH_STATE_DICT_KEY)) {
        Ok(p) if !p.tensor_infos().is_empty() => p,
        // The top-level dict has a `model` entry that holds no tensors: look at the top level.
        Ok(_) => read(None).map_err(unreadable)?,
        // candle's pickle reader fails with exactly this message when the top-level dict has
        // no such key, i.e. for a bare state dict; any other failure is a broken file.
        Err(e)
            if e.to_string()
                .contains(&format!("key {PTH_STATE_DICT_KEY} not found")) =>
        {
            read(None).map_err(unreadable)?
        }
        Err(e) => return Err(unreadable(e)),
    };
    if pth.tensor_infos().is_empty() {
        return Err(format!(
            "no tensors found: the checkpoint is neither a state dict nor a dict with the state \
             dict under '{PTH_STATE_DICT_KEY}'"
        ));
    }
    let file_len = std::fs::metadata(path).map_err(|e| e.to_string())?.len();
    check_pth_sizes(&pth, file_len)?;
    Ok(pth)
}

/// A checkpoint: memory-mapped safetensors, a PyTorch `.pth` (state dict under `model` or
/// bare), or tensors already in memory.
pub struct WeightFile {
    path: PathBuf,
    backing: Backing,
    entries: Vec<TensorEntry>,
}

impl WeightFile {
    pub fn open(path: &Path) -> Result<Self> {
        let bad = |reason: String| ModelError::WeightFile {
            path: path.to_path_buf(),
            reason,
        };
        if !path.is_file() {
            return Err(bad("no such file".into()));
        }
        let is_pth = matches!(
            path.extension().and_then(|e| e.to_str()),
            Some("pth" | "pt" | "bin" | "ckpt")
        );
        let (backing, mut entries) = if is_pth {
            let pth = open_pth(path).map_err(bad)?;
            let entries = pth
                .tensor_infos()
                .values()
                .map(|ti| TensorEntry {
                    name: ti.name.clone(),
                    shape: ti.layout.shape().dims().to_vec(),
                    dtype: ti.dtype,
                })
                .collect();
            (Backing::Pth(pth), entries)
        } else {
            // SAFETY: the file is mapped read-only; it must not be truncated while in use, the
            // usual condition of every memory-mapped checkpoint reader.
            let st =
                unsafe { crate::mapped_safetensors::MappedSafetensors::open(path) }.map_err(bad)?;
            let mut entries = Vec::new();
            for (name, shape, dtype) in st.entries() {
                let dtype =
                    DType::try_from(dtype).map_err(|e| bad(format!("tensor {name}: {e}")))?;
                entries.push(TensorEntry {
                    name: name.to_string(),
                    shape: shape.to_vec(),
                    dtype,
                });
            }
            (Backing::Safetensors(st), entries)
        };
        entries.sort_by(|a, b| a.name.cmp(&b.name));
        Ok(Self {
            path: path.to_path_buf(),
            backing,
            entries,
        })
    }

    /// Tensors already in memory (tests, converted checkpoints).
    pub fn from_tensors(origin: &Path, tensors: HashMap<String, Tensor>) -> Self {
        let mut entries: Vec<TensorEntry> = tensors
            .iter()
            .map(|(k, t)| TensorEntry {
                name: k.clone(),
                shape: t.dims().to_vec(),
                dtype: t.dtype(),
            })
            .collect();
        entries.sort_by(|a, b| a.name.cmp(&b.name));
        Self {
            path: origin.to_path_buf(),
            backing: Backing::Memory(tensors),
            entries,
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Every tensor of the file, sorted by name.
    pub fn entries(&self) -> &[TensorEntry] {
        &self.entries
    }

    /// The entry named `name`, if the file has it.
    pub fn entry(&self, name: &str) -> Option<&TensorEntry> {
        self.entries
            .binary_search_by(|e| e.name.as_str().cmp(name))
            .ok()
            .map(|i| &self.entries[i])
    }

    /// Load one tensor, converted to f32 on `device`.
    pub fn load(&self, name: &str, device: &Device) -> Result<Tensor> {
        let bad = |reason: String| ModelError::WeightFile {
            path: self.path.clone(),
            reason: format!("tensor {name}: {reason}"),
        };
        let t = match &self.backing {
            Backing::Safetensors(st) => st.load(name, DType::F32).map_err(bad)?,
            Backing::Pth(p) => without_panics(|| p.get(name))
                .map_err(|e| bad(e.to_string()))?
                .ok_or_else(|| bad("not in file".into()))?,
            Backing::Memory(m) => m
                .get(name)
                .cloned()
                .ok_or_else(|| bad("not in file".into()))?,
        };
        t.to_dtype(DType::F32)
            .and_then(|t| t.to_device(device))
            .map_err(|e| bad(e.to_string()))
    }
}

/// What a model build took from a checkpoint.
#[derive(Clone, Debug, Default)]
pub struct LoadReport {
    /// Parameters the model needs that the file lacks.
    pub missing: Vec<String>,
    /// Tensors whose stored shape differs: `name: file [..] vs model [..]`.
    pub mismatched: Vec<String>,
    /// Tensors of the file the model did not use (e.g. prior branches that are off).
    pub unexpected: Vec<String>,
    /// Number of values the model loaded.
    pub loaded_values: usize,
}

/// A [`ParamSource`] over a [`WeightFile`] that collects missing and mis-shaped names instead of
/// stopping at the first, so the user sees all of them.
pub struct CheckpointSource<'a> {
    file: &'a WeightFile,
    device: Device,
    used: BTreeSet<String>,
    report: LoadReport,
}

impl<'a> CheckpointSource<'a> {
    pub fn new(file: &'a WeightFile, device: &Device) -> Self {
        Self {
            file,
            device: device.clone(),
            used: BTreeSet::new(),
            report: LoadReport::default(),
        }
    }

    /// The report, with the unused file tensors filled in.
    pub fn finish(mut self) -> LoadReport {
        self.report.unexpected = self
            .file
            .entries()
            .iter()
            .filter(|e| !self.used.contains(&e.name))
            .map(|e| e.name.clone())
            .collect();
        self.report
    }
}

impl ParamSource for CheckpointSource<'_> {
    fn get(&mut self, name: &str, shape: &[usize]) -> Result<Tensor> {
        self.used.insert(name.to_string());
        match self.file.entry(name) {
            None => {
                self.report.missing.push(name.to_string());
                placeholder(shape, &self.device)
            }
            Some(e) if e.shape != shape => {
                self.report
                    .mismatched
                    .push(format!("{name}: file {:?} vs model {:?}", e.shape, shape));
                placeholder(shape, &self.device)
            }
            Some(_) => {
                self.report.loaded_values += shape.iter().product::<usize>();
                self.file.load(name, &self.device)
            }
        }
    }
}

/// Parse a `keys_full`-style manifest (`name<TAB>[d0, d1, …]` per line, extra columns ignored).
pub fn parse_manifest(text: &str) -> Vec<(String, Vec<usize>)> {
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .filter_map(|l| {
            let mut cols = l.split('\t');
            let name = cols.next()?.to_string();
            let shape = cols
                .next()?
                .trim()
                .trim_start_matches('[')
                .trim_end_matches(']');
            let dims = shape
                .split(',')
                .filter(|s| !s.trim().is_empty())
                .map(|s| s.trim().parse().ok())
                .collect::<Option<Vec<usize>>>()?;
            Some((name, dims))
        })
        .collect()
}

/// Count of tensors and values per top-level module, for `weights inspect`.
pub fn summarise_by_module(entries: &[TensorEntry]) -> BTreeMap<String, (usize, usize)> {
    let mut out: BTreeMap<String, (usize, usize)> = BTreeMap::new();
    for e in entries {
        let top = e.name.split('.').next().unwrap_or(&e.name).to_string();
        let slot = out.entry(top).or_default();
        slot.0 += 1;
        slot.1 += e.shape.iter().product::<usize>();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn crc32(data: &[u8]) -> u32 {
        let mut crc = !0u32;
        for &b in data {
            crc ^= u32::from(b);
            for _ in 0..8 {
                crc = if crc & 1 == 1 {
                    (crc >> 1) ^ 0xEDB8_8320
                } else {
                    crc >> 1
                };
            }
        }
        !crc
    }

    /// A zip archive holding one uncompressed file, laid out as `torch.save` writes them.
    fn stored_zip(name: &str, data: &[u8]) -> Vec<u8> {
        let (crc, len, name_len) = (crc32(data), data.len() as u32, name.len() as u16);
        // Version 2.0, no flags, stored, DOS time 00:00 of 1980-01-01.
        let common = |out: &mut Vec<u8>| {
            for v in [20u16, 0, 0, 0, 0x21] {
                out.extend_from_slice(&v.to_le_bytes());
            }
            for v in [crc, len, len] {
                out.extend_from_slice(&v.to_le_bytes());
            }
            out.extend_from_slice(&name_len.to_le_bytes());
        };
        let mut zip = 0x0403_4b50u32.to_le_bytes().to_vec();
        common(&mut zip);
        zip.extend_from_slice(&0u16.to_le_bytes()); // extra field
        zip.extend_from_slice(name.as_bytes());
        zip.extend_from_slice(data);
        let directory_at = zip.len() as u32;
        zip.extend_from_slice(&0x0201_4b50u32.to_le_bytes());
        zip.extend_from_slice(&20u16.to_le_bytes()); // made by
        common(&mut zip);
        zip.extend_from_slice(&[0; 12]); // extra, comment, disk, attributes
        zip.extend_from_slice(&0u32.to_le_bytes()); // local header offset
        zip.extend_from_slice(name.as_bytes());
        let directory_len = zip.len() as u32 - directory_at;
        zip.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
        zip.extend_from_slice(&[0, 0, 0, 0, 1, 0, 1, 0]); // disks, one entry
        zip.extend_from_slice(&directory_len.to_le_bytes());
        zip.extend_from_slice(&directory_at.to_le_bytes());
        zip.extend_from_slice(&0u16.to_le_bytes()); // comment
        zip
    }

    /// candle's unpickler takes the storage, offset, size and stride of a tensor record out
    /// of its argument tuple with `Vec::remove`, unchecked: a record with one argument made
    /// it panic. The panic is contained and the checkpoint refused with the path.
    #[test]
    fn a_short_tensor_record_is_a_refused_checkpoint() {
        // {"w": torch._utils._rebuild_tensor_v2(0)} in pickle protocol 2.
        let mut pickle = b"\x80\x02}X\x01\x00\x00\x00w".to_vec();
        pickle.extend_from_slice(b"ctorch._utils\n_rebuild_tensor_v2\n(K\x00tRs.");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("short.pth");
        std::fs::write(&path, stored_zip("archive/data.pkl", &pickle)).unwrap();
        let err = WeightFile::open(&path).err().expect("refused").to_string();
        assert!(
            err.contains("short.pth") && err.contains("the reader panicked"),
            "{err}"
        );
    }
}
