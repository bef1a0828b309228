//! Weights in and out: official FusionDepth/monodepth2 `.pth` folders (read directly, no Python),
//! torchvision ImageNet ResNets, safetensors state_dicts, and our own checkpoints
//! (`weights.safetensors` + `checkpoint.json`).
//!
//! Every load diffs keys and shapes first. Missing keys are errors; so are extra keys, except
//! `*.num_batches_tracked` (tch's BatchNorm has no such buffer), `encoder.fc.*` / `fc.*` (the
//! classifier the encoders never use) and the non-tensor `height` / `width` / `use_stereo`
//! entries monodepth2 adds to `encoder.pth`. Floating tensors of any precision (e.g. f16) are
//! converted to the parameter's f32.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tch::{nn, Device, Kind, Tensor};

pub use fd_data::{LidarInput, ResizeFilter};
use fd_geom::{BeamSelection, LidarAlignment, PdrMode, PdrWindow};

use crate::nets::{Architecture, Fusion, FusionNets};
use crate::pth::{read_pth, PthEntry, Value};
use crate::raw::{DType, RawTensor};
use crate::resnet::Backbone;
use crate::NnError;

/// A state_dict read from a file: tensors in file order plus the names of non-tensor entries.
#[derive(Debug)]
pub struct StateDict {
    /// The file it came from (for error messages).
    pub file: PathBuf,
    /// `(key, tensor)` on the CPU, in the file's dtype.
    pub tensors: Vec<(String, Tensor)>,
    /// Keys of non-tensor entries with their values as text (e.g. `height` → `192`).
    pub others: Vec<(String, String)>,
}

impl StateDict {
    /// The tensor named `key`.
    pub fn get(&self, key: &str) -> Option<&Tensor> {
        self.tensors.iter().find(|(k, _)| k == key).map(|(_, t)| t)
    }

    /// A non-tensor entry parsed as an integer.
    pub fn other_int(&self, key: &str) -> Option<i64> {
        self.others
            .iter()
            .find(|(k, _)| k == key)
            .and_then(|(_, v)| v.parse().ok())
    }

    /// A state_dict from raw tensors (e.g. rebuilt from a bundle).
    pub fn from_raw(file: &Path, tensors: Vec<(String, RawTensor)>) -> Result<Self, NnError> {
        let tensors = tensors
            .into_iter()
            .map(|(k, t)| Ok((k, t.to_tch()?)))
            .collect::<Result<Vec<_>, NnError>>()?;
        Ok(Self {
            file: file.to_owned(),
            tensors,
            others: Vec::new(),
        })
    }
}

fn value_text(v: &Value) -> String {
    match v {
        Value::Int(i) => i.to_string(),
        Value::Bool(b) => if *b { "True" } else { "False" }.into(),
        Value::Float(f) => f.to_string(),
        Value::Str(s) => s.clone(),
        Value::None => "None".into(),
        other => format!("{other:?}"),
    }
}

/// Reads a `.pth` (zip or legacy) or `.safetensors` state_dict.
pub fn read_state_dict(path: &Path) -> Result<StateDict, NnError> {
    if path.extension().is_some_and(|e| e == "safetensors") {
        let (tensors, _) = read_safetensors(path)?;
        return StateDict::from_raw(path, tensors);
    }
    let pth = read_pth(path).map_err(|source| NnError::Pth {
        path: path.to_owned(),
        source,
    })?;
    let mut tensors = Vec::new();
    let mut others = Vec::new();
    for (k, e) in pth.entries {
        match e {
            PthEntry::Tensor(t) => tensors.push((k, t.to_tch()?)),
            PthEntry::Other(v) => others.push((k, value_text(&v))),
        }
    }
    Ok(StateDict {
        file: path.to_owned(),
        tensors,
        others,
    })
}

/// Tensors of a safetensors file in file order, and its string metadata.
pub type SafetensorsContents = (Vec<(String, RawTensor)>, HashMap<String, String>);

/// All tensors of a safetensors file (file order) and its string metadata.
pub fn read_safetensors(path: &Path) -> Result<SafetensorsContents, NnError> {
    let bytes = std::fs::read(path).map_err(|source| NnError::Io {
        path: path.to_owned(),
        source,
    })?;
    let bad = |reason: String| NnError::Safetensors {
        path: path.to_owned(),
        reason,
    };
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
    let (_, meta) =
        safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
    let mut out = Vec::new();
    // `names()` is unordered; order by data offset, i.e. file order.
    let mut views: Vec<_> = st.tensors();
    views.sort_by_key(|(_, v)| v.data().as_ptr() as usize);
    for (name, view) in views {
        let dtype = DType::from_safetensors(view.dtype()).ok_or_else(|| {
            bad(format!(
                "tensor `{name}` has unsupported dtype {:?}",
                view.dtype()
            ))
        })?;
        out.push((
            name,
            RawTensor {
                dtype,
                shape: view.shape().to_vec(),
                data: view.data().to_vec(),
            },
        ));
    }
    Ok((out, meta.metadata().clone().unwrap_or_default()))
}

/// Extra entries a state_dict may have that no tch variable matches.
fn allowlisted_extra(key: &str) -> bool {
    key.ends_with("num_batches_tracked") || key.starts_with("encoder.fc.") || key.starts_with("fc.")
}

/// Non-tensor entries monodepth2 writes into `encoder.pth`.
const ALLOWED_NON_TENSORS: [&str; 3] = ["height", "width", "use_stereo"];

/// Copies `sd` into the variables of `vs` named `{stem}.{key}` (or `{key}` for an empty stem),
/// after checking that the key sets and shapes agree. `allow_missing` lists keys (without
/// the stem) the file may lack. Returns the number of variables set.
pub fn load_state_dict(
    vs: &nn::VarStore,
    stem: &str,
    sd: &StateDict,
    allow_missing: &[&str],
) -> Result<usize, NnError> {
    let prefix = if stem.is_empty() {
        String::new()
    } else {
        format!("{stem}.")
    };
    let ours: BTreeMap<String, Tensor> = vs
        .variables()
        .into_iter()
        .filter_map(|(k, v)| k.strip_prefix(&prefix).map(|s| (s.to_owned(), v)))
        .collect();
    let theirs: BTreeMap<&str, &Tensor> = sd.tensors.iter().map(|(k, t)| (k.as_str(), t)).collect();
    let missing: Vec<String> = ours
        .keys()
        .filter(|k| !theirs.contains_key(k.as_str()) && !allow_missing.contains(&k.as_str()))
        .cloned()
        .collect();
    if !missing.is_empty() {
        return Err(NnError::MissingKeys {
            file: sd.file.clone(),
            stem: stem.to_owned(),
            keys: missing,
        });
    }
    let mut unexpected: Vec<String> = theirs
        .keys()
        .filter(|k| !ours.contains_key(**k) && !allowlisted_extra(k))
        .map(|k| (*k).to_owned())
        .collect();
    unexpected.extend(
        sd.others
            .iter()
            .filter(|(k, _)| !ALLOWED_NON_TENSORS.contains(&k.as_str()))
            .map(|(k, _)| k.clone()),
    );
    if !unexpected.is_empty() {
        return Err(NnError::UnexpectedKeys {
            file: sd.file.clone(),
            stem: stem.to_owned(),
            keys: unexpected,
        });
    }
    let mut n = 0;
    for (k, var) in &ours {
        let Some(src) = theirs.get(k.as_str()) else {
            continue;
        };
        if src.size() != var.size() {
            return Err(NnError::ShapeMismatch {
                file: sd.file.clone(),
                key: format!("{prefix}{k}"),
                found: src.size(),
                expected: var.size(),
            });
        }
        if !src.is_floating_point() {
            return Err(NnError::NotFloat {
                file: sd.file.clone(),
                key: format!("{prefix}{k}"),
                dtype: kind_dtype(src.kind()),
            });
        }
        let mut var = var.shallow_clone();
        tch::no_grad(|| var.f_copy_(&src.to_kind(var.kind()).to_device(var.device())))?;
        n += 1;
    }
    Ok(n)
}

fn kind_dtype(k: Kind) -> DType {
    match k {
        Kind::Int8 => DType::I8,
        Kind::Int16 => DType::I16,
        Kind::Int => DType::I32,
        Kind::Int64 => DType::I64,
        Kind::Bool => DType::Bool,
        _ => DType::U8,
    }
}

/// The official checkpoint stems, in the order the trainer saves them.
pub const OFFICIAL_STEMS: [&str; 7] = [
    "encoder",
    "beam_encoder",
    "depth",
    "pose_encoder",
    "beam_encoder_pose",
    "pose",
    "refine2d_decoder",
];

/// The stems `arch` builds.
pub fn stems_of(arch: &Architecture) -> Vec<&'static str> {
    let mut s = vec!["encoder"];
    if arch.fusion == Fusion::Feature {
        s.push("beam_encoder");
    }
    s.push("depth");
    if arch.pose {
        s.push("pose_encoder");
        if arch.pose_pdr {
            s.push("beam_encoder_pose");
        }
        s.push("pose");
    }
    if arch.refine {
        s.push("refine2d_decoder");
    }
    s
}

/// An official weights folder (`encoder.pth`, `depth.pth`, … as monodepth2/FusionDepth save
/// them), read and inspected.
#[derive(Debug)]
pub struct OfficialFolder {
    /// The folder.
    pub dir: PathBuf,
    /// The architecture the files describe.
    pub arch: Architecture,
    /// `[height, width]` from `encoder.pth`'s non-tensor entries, when present.
    pub input_hw: Option<[usize; 2]>,
    /// The state_dict of each stem present.
    pub state_dicts: Vec<(&'static str, StateDict)>,
}

fn stem_file(dir: &Path, stem: &str) -> Option<PathBuf> {
    ["pth", "safetensors"]
        .iter()
        .map(|ext| dir.join(format!("{stem}.{ext}")))
        .find(|p| p.is_file())
}

impl OfficialFolder {
    /// Reads every `<stem>.pth` (or `<stem>.safetensors`) in `dir` and infers the architecture:
    /// backbone from `encoder`'s blocks, fusion from conv1's input channels / the presence of
    /// `beam_encoder` / the scale-0 head's input channels, and which optional nets exist.
    pub fn read(dir: &Path) -> Result<Self, NnError> {
        let mut state_dicts = Vec::new();
        for stem in OFFICIAL_STEMS {
            if let Some(path) = stem_file(dir, stem) {
                state_dicts.push((stem, read_state_dict(&path)?));
            }
        }
        let get = |stem: &str| {
            state_dicts
                .iter()
                .find(|(s, _)| *s == stem)
                .map(|(_, sd)| sd)
        };
        let missing = |file: &str, why: &str| NnError::MissingFile {
            dir: dir.to_owned(),
            file: file.into(),
            why: why.into(),
        };
        let encoder = get("encoder").ok_or_else(|| missing("encoder.pth", "the image encoder"))?;
        let depth = get("depth").ok_or_else(|| missing("depth.pth", "the depth decoder"))?;
        let backbone = if encoder.get("encoder.layer1.0.conv3.weight").is_some() {
            Backbone::ResNet50
        } else {
            Backbone::ResNet18
        };
        let conv1_in = encoder
            .get("encoder.conv1.weight")
            .map(|t| t.size()[1])
            .ok_or_else(|| NnError::MissingKeys {
                file: encoder.file.clone(),
                stem: "encoder".into(),
                keys: vec!["encoder.conv1.weight".into()],
            })?;
        let head_in = depth.get("decoder.10.conv.weight").map(|t| t.size()[1]);
        let fusion = match conv1_in {
            4 => Fusion::InputSparse,
            5 => Fusion::InputPdr,
            _ if get("beam_encoder").is_some() => Fusion::Feature,
            _ if head_in == Some(18) => Fusion::Output,
            _ => Fusion::ImageOnly,
        };
        let pose = get("pose").is_some() && get("pose_encoder").is_some();
        let arch = Architecture {
            backbone,
            fusion,
            pose,
            pose_pdr: pose && get("beam_encoder_pose").is_some(),
            refine: get("refine2d_decoder").is_some(),
        };
        let input_hw = match (encoder.other_int("height"), encoder.other_int("width")) {
            (Some(h), Some(w)) if h > 0 && w > 0 => Some([h as usize, w as usize]),
            _ => None,
        };
        let wanted = stems_of(&arch);
        state_dicts.retain(|(s, _)| wanted.contains(s));
        Ok(Self {
            dir: dir.to_owned(),
            arch,
            input_hw,
            state_dicts,
        })
    }
}

/// Networks together with the VarStore that owns their weights.
#[derive(Debug)]
pub struct FusionModel {
    /// All variables, named `<stem>.<PyTorch key>`.
    pub vs: nn::VarStore,
    /// The networks.
    pub nets: FusionNets,
}

impl FusionModel {
    /// Freshly initialised networks for `arch` on `device`.
    pub fn new(arch: Architecture, device: Device) -> Self {
        let vs = nn::VarStore::new(device);
        let nets = FusionNets::new(&vs.root(), arch);
        Self { vs, nets }
    }

    /// Loads one stem's state_dict (strict, see the module docs).
    pub fn load_stem(&mut self, stem: &str, sd: &StateDict) -> Result<usize, NnError> {
        load_state_dict(&self.vs, stem, sd, &[])
    }

    /// Builds and loads the networks of an official weights folder.
    pub fn from_official_dir(
        dir: &Path,
        device: Device,
    ) -> Result<(Self, OfficialFolder), NnError> {
        let folder = OfficialFolder::read(dir)?;
        let mut model = Self::new(folder.arch, device);
        for (stem, sd) in &folder.state_dicts {
            model.load_stem(stem, sd)?;
        }
        Ok((model, folder))
    }

    /// Initialises every encoder from a torchvision ImageNet ResNet file (`resnet18-*.pth`,
    /// `resnet50-*.pth`, or safetensors with the same keys), as the reference does with
    /// `--weights_init pretrained`: 3-channel conv1 copied, 6-channel conv1 = ImageNet conv1
    /// tiled ×2 along the input axis and halved, 2/4/5-channel conv1 left fresh.
    pub fn load_imagenet(&mut self, path: &Path) -> Result<(), NnError> {
        let sd = read_state_dict(path)?;
        let mut encoders: Vec<(&str, i64)> =
            vec![("encoder", self.nets.depth.encoder.in_channels())];
        if let Some(e) = &self.nets.depth.pdr_encoder {
            encoders.push(("beam_encoder", e.in_channels()));
        }
        if let Some(p) = &self.nets.pose {
            encoders.push(("pose_encoder", p.rgb_encoder.in_channels()));
            if let Some(e) = &p.pdr_encoder {
                encoders.push(("beam_encoder_pose", e.in_channels()));
            }
        }
        for (stem, in_ch) in encoders {
            let mut tensors = Vec::new();
            for (k, t) in &sd.tensors {
                if k.starts_with("fc.") {
                    continue;
                }
                let t = if k == "conv1.weight" {
                    match in_ch {
                        3 => t.shallow_clone(),
                        6 => Tensor::cat(&[t, t], 1).to_kind(Kind::Float) / 2.0,
                        _ => continue,
                    }
                } else {
                    t.shallow_clone()
                };
                tensors.push((format!("encoder.{k}"), t));
            }
            let mapped = StateDict {
                file: sd.file.clone(),
                tensors,
                others: Vec::new(),
            };
            let fresh: &[&str] = if in_ch == 3 || in_ch == 6 {
                &[]
            } else {
                &["encoder.conv1.weight"]
            };
            load_state_dict(&self.vs, stem, &mapped, fresh)?;
        }
        Ok(())
    }

    /// Loads one of our checkpoints (reads `checkpoint.json` first, builds the networks it
    /// names, then loads `weights.safetensors` strictly).
    pub fn from_checkpoint(dir: &Path, device: Device) -> Result<(Self, CheckpointMeta), NnError> {
        let meta = CheckpointMeta::read(&dir.join(META_FILE))?;
        let model = Self::new(meta.architecture, device);
        let weights = dir.join(WEIGHTS_FILE);
        let (raw, _) = read_safetensors(&weights)?;
        let sd = StateDict::from_raw(&weights, raw)?;
        load_state_dict(&model.vs, "", &sd, &[])?;
        Ok((model, meta))
    }

    /// Loads either of our checkpoint folders (`checkpoint.json` present) or an official
    /// weights folder (`encoder.pth` …). For the latter the metadata is synthesised: the
    /// detected architecture, `height`/`width` from `encoder.pth` (192×640 when absent), the
    /// official preprocessing, stage 2 when a refine decoder is present. This is what `infer`
    /// needs to run without flags.
    ///
    /// A training run's folder (or its `checkpoints/` folder) stands for its newest checkpoint,
    /// the one its `LATEST` file names (see [`resolve_checkpoint_dir`]).
    pub fn load_any(dir: &Path, device: Device) -> Result<(Self, CheckpointMeta), NnError> {
        let resolved = resolve_checkpoint_dir(dir);
        let dir = resolved.as_path();
        if dir.join(META_FILE).is_file() {
            return Self::from_checkpoint(dir, device);
        }
        let (model, folder) = Self::from_official_dir(dir, device)?;
        let stage = if folder.arch.refine {
            Stage::Stage2
        } else {
            Stage::Stage1
        };
        let mut meta =
            CheckpointMeta::new(folder.arch, folder.input_hw.unwrap_or([192, 640]), stage);
        meta.provenance = Some(Provenance {
            kind: "official".into(),
            sources: vec![dir.display().to_string()],
            note: None,
        });
        Ok((model, meta))
    }

    /// Writes `weights.safetensors` (all variables, f32, keys `<stem>.<PyTorch key>`) and then
    /// `checkpoint.json` into `dir` (created if needed), each through a temp file and a rename.
    pub fn save_checkpoint(&self, dir: &Path, meta: &CheckpointMeta) -> Result<(), NnError> {
        if meta.architecture != self.nets.arch {
            return Err(NnError::Meta {
                path: dir.join(META_FILE),
                reason: "metadata architecture differs from the networks being saved".into(),
            });
        }
        std::fs::create_dir_all(dir).map_err(|source| NnError::Io {
            path: dir.to_owned(),
            source,
        })?;
        let vars: Vec<(String, Tensor)> = self
            .vs
            .variables()
            .into_iter()
            .collect::<BTreeMap<_, _>>()
            .into_iter()
            .collect();
        let header = HashMap::from([
            ("format".to_owned(), "fusiondepth".to_owned()),
            (
                "format_version".to_owned(),
                CHECKPOINT_FORMAT_VERSION.to_string(),
            ),
        ]);
        write_safetensors(&dir.join(WEIGHTS_FILE), &vars, header)?;
        let json = serde_json::to_vec_pretty(meta).map_err(|e| NnError::Meta {
            path: dir.join(META_FILE),
            reason: e.to_string(),
        })?;
        write_atomic(&dir.join(META_FILE), &json)
    }
}

/// Writes `tensors` (any device; floating ones as f32, others in their own dtype when it is an
/// integer type safetensors has) to a safetensors file through a temp file and a rename; e.g. to
/// convert a `.pth` state_dict read with [`read_state_dict`].
pub fn write_safetensors(
    path: &Path,
    tensors: &[(String, Tensor)],
    metadata: HashMap<String, String>,
) -> Result<(), NnError> {
    let bad = |reason: String| NnError::Safetensors {
        path: path.to_owned(),
        reason,
    };
    let mut buffers: Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)> =
        Vec::with_capacity(tensors.len());
    for (k, v) in tensors {
        let (kind, dtype) = match v.kind() {
            Kind::Int64 => (Kind::Int64, safetensors::Dtype::I64),
            Kind::Int => (Kind::Int, safetensors::Dtype::I32),
            Kind::Uint8 => (Kind::Uint8, safetensors::Dtype::U8),
            Kind::Bool => (Kind::Bool, safetensors::Dtype::BOOL),
            _ => (Kind::Float, safetensors::Dtype::F32),
        };
        let t = v.detach().to_device(Device::Cpu).to_kind(kind).contiguous();
        let numel = t.numel();
        let mut bytes = vec![0u8; numel * kind.elt_size_in_bytes()];
        t.f_copy_data_u8(&mut bytes, numel)?;
        let shape = t.size().iter().map(|&d| d as usize).collect();
        buffers.push((k.clone(), dtype, shape, bytes));
    }
    let views = buffers
        .iter()
        .map(|(k, dtype, shape, bytes)| {
            safetensors::tensor::TensorView::new(*dtype, shape.clone(), bytes)
                .map(|v| (k.clone(), v))
                .map_err(|e| bad(e.to_string()))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let bytes =
        safetensors::tensor::serialize(views, &Some(metadata)).map_err(|e| bad(e.to_string()))?;
    write_atomic(path, &bytes)
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), NnError> {
    let io = |source| NnError::Io {
        path: path.to_owned(),
        source,
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp{}", std::process::id()));
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io(e)
    })
}

/// Weights file of our checkpoints.
pub const WEIGHTS_FILE: &str = "weights.safetensors";
/// Metadata file of our checkpoints.
pub const META_FILE: &str = "checkpoint.json";
/// The metadata layout this build writes and reads.
pub const CHECKPOINT_FORMAT_VERSION: u32 = 1;

/// Training stage that produced a checkpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Self-supervised depth + pose with LiDAR fusion (`trainer.py`).
    Stage1,
    /// RefineNet trained on top of frozen stage-1 encoders (`refiner.py`).
    Stage2,
}

/// Preprocessing settings the network was trained with; `infer` must reproduce them. The types
/// are fd-geom's, so the metadata names exactly what the preprocessing code runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Preprocessing {
    /// PDR neighbourhood (official: the 9-pixel stencil).
    pub pdr_mode: PdrMode,
    /// Pixels allowed as PDR centres (official: rows 76–189, cols 2–637 at 192×640).
    pub pdr_window: PdrWindow,
    /// Which LiDAR points are kept when simulating sparse LiDAR (official: grid rows 2, 7, 12, 16).
    pub beams: BeamSelection,
    /// LiDAR-to-image placement (official: pad then max-pool, not aligned with the RGB).
    pub lidar_alignment: LidarAlignment,
    /// Metres per network depth unit: 26 after the official scale-invariant LiDAR term (whose
    /// ×26 makes the network predict depth/26), 1 after the metric variant. Older files lack the
    /// key and were all trained with the official term.
    #[serde(default = "official_metres_per_unit")]
    pub metres_per_unit: f64,
    /// What the LiDAR input was made from (older files: a sub-sampled scan).
    #[serde(default)]
    pub lidar_input: LidarInput,
    /// Filter the RGB was resized to the network size with (older files: Lanczos3, the
    /// training default then).
    #[serde(default)]
    pub resize: ResizeFilter,
}

/// The official LiDAR term's scale (reference §7.4).
pub const OFFICIAL_METRES_PER_UNIT: f64 = 26.0;

fn official_metres_per_unit() -> f64 {
    OFFICIAL_METRES_PER_UNIT
}

impl Default for Preprocessing {
    fn default() -> Self {
        Self {
            pdr_mode: PdrMode::default(),
            pdr_window: PdrWindow::default(),
            beams: BeamSelection::default(),
            lidar_alignment: LidarAlignment::default(),
            metres_per_unit: OFFICIAL_METRES_PER_UNIT,
            lidar_input: LidarInput::SampledScan,
            resize: ResizeFilter::Lanczos3,
        }
    }
}

/// The file a training run's `checkpoints/` folder names its newest checkpoint in.
pub const LATEST_FILE: &str = "LATEST";

/// The checkpoint folder `path` stands for: `path` itself when it holds `checkpoint.json` (or
/// is anything else), else the checkpoint named by `path/LATEST` or `path/checkpoints/LATEST`
/// (a run folder), when that names a checkpoint folder.
pub fn resolve_checkpoint_dir(path: &Path) -> PathBuf {
    if path.join(META_FILE).is_file() {
        return path.to_path_buf();
    }
    for dir in [path.to_path_buf(), path.join("checkpoints")] {
        if let Ok(name) = std::fs::read_to_string(dir.join(LATEST_FILE)) {
            let candidate = dir.join(name.trim());
            if !name.trim().is_empty() && candidate.join(META_FILE).is_file() {
                return candidate;
            }
        }
    }
    path.to_path_buf()
}

/// Where a checkpoint's weights came from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// E.g. `"official"`, `"imagenet"`, `"trained"`.
    pub kind: String,
    /// Source files or folders.
    pub sources: Vec<String>,
    /// Free text (command line, commit, …).
    pub note: Option<String>,
}

/// `checkpoint.json`, next to `weights.safetensors`. Read before any tensor: `infer` rebuilds
/// the networks and the preprocessing from it, so no flags need repeating.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointMeta {
    /// [`CHECKPOINT_FORMAT_VERSION`] at write time.
    pub format_version: u32,
    /// The crate version that wrote it.
    pub fusiondepth_version: String,
    /// Which networks and how they are wired.
    pub architecture: Architecture,
    /// Network input `[height, width]`.
    pub input_hw: [usize; 2],
    /// Input preprocessing.
    pub preprocessing: Preprocessing,
    /// Training stage.
    pub stage: Stage,
    /// Optimiser steps done.
    pub step: u64,
    /// Epochs done.
    pub epoch: u64,
    /// Origin of the weights.
    pub provenance: Option<Provenance>,
}

impl CheckpointMeta {
    /// Metadata for `architecture` at `input_hw`, step/epoch 0, reference preprocessing.
    pub fn new(architecture: Architecture, input_hw: [usize; 2], stage: Stage) -> Self {
        Self {
            format_version: CHECKPOINT_FORMAT_VERSION,
            fusiondepth_version: env!("CARGO_PKG_VERSION").to_owned(),
            architecture,
            input_hw,
            preprocessing: Preprocessing::default(),
            stage,
            step: 0,
            epoch: 0,
            provenance: None,
        }
    }

    /// Reads and validates a `checkpoint.json`.
    pub fn read(path: &Path) -> Result<Self, NnError> {
        let bytes = std::fs::read(path).map_err(|source| NnError::Io {
            path: path.to_owned(),
            source,
        })?;
        let meta: CheckpointMeta = serde_json::from_slice(&bytes).map_err(|e| NnError::Meta {
            path: path.to_owned(),
            reason: e.to_string(),
        })?;
        if meta.format_version != CHECKPOINT_FORMAT_VERSION {
            return Err(NnError::Meta {
                path: path.to_owned(),
                reason: format!(
                    "format_version {} is not supported (this build reads {CHECKPOINT_FORMAT_VERSION})",
                    meta.format_version
                ),
            });
        }
        if meta.input_hw.iter().any(|&d| d == 0 || d % 32 != 0) {
            return Err(NnError::Meta {
                path: path.to_owned(),
                reason: format!(
                    "input_hw {:?} must be positive multiples of 32",
                    meta.input_hw
                ),
            });
        }
        Ok(meta)
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn preprocessing_keys_added_later_default_to_what_older_files_meant() {
        let mut meta = CheckpointMeta::new(Architecture::default(), [64, 192], Stage::Stage1);
        meta.preprocessing.resize = ResizeFilter::Triangle;
        meta.preprocessing.lidar_input = LidarInput::FullScan;
        let json = serde_json::to_value(&meta).unwrap();
        assert_eq!(json["preprocessing"]["resize"], "triangle");
        assert_eq!(json["preprocessing"]["lidar_input"], "full_scan");
        let back: CheckpointMeta = serde_json::from_value(json.clone()).unwrap();
        assert_eq!(back.preprocessing, meta.preprocessing);
        // A file written before the keys existed.
        let mut old = json;
        let p = old["preprocessing"].as_object_mut().unwrap();
        for key in ["resize", "lidar_input", "metres_per_unit"] {
            p.remove(key);
        }
        let old: CheckpointMeta = serde_json::from_value(old).unwrap();
        assert_eq!(old.preprocessing.resize, ResizeFilter::Lanczos3);
        assert_eq!(old.preprocessing.lidar_input, LidarInput::SampledScan);
        assert_eq!(old.preprocessing.metres_per_unit, OFFICIAL_METRES_PER_UNIT);
    }

    #[test]
    fn run_folders_resolve_to_their_latest_checkpoint() {
        let tmp = tempfile::tempdir().unwrap();
        let run = tmp.path().join("run");
        let ckpts = run.join("checkpoints");
        let step = ckpts.join("step_00000002");
        std::fs::create_dir_all(&step).unwrap();
        // Nothing names a checkpoint yet: every path stands for itself.
        assert_eq!(resolve_checkpoint_dir(&run), run);
        std::fs::write(step.join(META_FILE), "{}").unwrap();
        std::fs::write(ckpts.join(LATEST_FILE), "step_00000002\n").unwrap();
        assert_eq!(resolve_checkpoint_dir(&run), step);
        assert_eq!(resolve_checkpoint_dir(&ckpts), step);
        assert_eq!(resolve_checkpoint_dir(&step), step);
        // A stale LATEST (its checkpoint pruned) is not followed.
        std::fs::write(ckpts.join(LATEST_FILE), "step_00000009").unwrap();
        assert_eq!(resolve_checkpoint_dir(&run), run);
    }

    use super::*;

    #[test]
    fn key_diff_reports_missing_unexpected_and_shape_errors() {
        let vs = nn::VarStore::new(Device::Cpu);
        let _ = crate::pose::PoseDecoder::new(&(vs.root() / "pose"), 512);
        let full: Vec<(String, Tensor)> = vs
            .variables()
            .into_iter()
            .filter_map(|(k, v)| {
                k.strip_prefix("pose.")
                    .map(|s| (s.to_owned(), v.ones_like()))
            })
            .collect();
        let sd = |tensors: Vec<(String, Tensor)>, others: Vec<(String, String)>| StateDict {
            file: PathBuf::from("pose.pth"),
            tensors,
            others,
        };
        let take = |skip: &str| {
            full.iter()
                .filter(|(k, _)| k != skip)
                .map(|(k, t)| (k.clone(), t.shallow_clone()))
                .collect::<Vec<_>>()
        };
        assert_eq!(
            load_state_dict(&vs, "pose", &sd(take(""), vec![]), &[]).unwrap(),
            8
        );
        assert_eq!(
            vs.variables()["pose.net.3.bias"]
                .sum(Kind::Float)
                .double_value(&[]),
            12.0
        );
        match load_state_dict(&vs, "pose", &sd(take("net.1.bias"), vec![]), &[]) {
            Err(NnError::MissingKeys { keys, .. }) => assert_eq!(keys, vec!["net.1.bias"]),
            other => panic!("{other:?}"),
        }
        let mut extra = take("");
        extra.push((
            "net.4.weight".into(),
            Tensor::zeros([1], (Kind::Float, Device::Cpu)),
        ));
        extra.push((
            "net.0.num_batches_tracked".into(),
            Tensor::zeros([], (Kind::Int64, Device::Cpu)),
        ));
        match load_state_dict(
            &vs,
            "pose",
            &sd(extra, vec![("height".into(), "96".into())]),
            &[],
        ) {
            Err(NnError::UnexpectedKeys { keys, .. }) => assert_eq!(keys, vec!["net.4.weight"]),
            other => panic!("{other:?}"),
        }
        let mut wrong = take("net.3.bias");
        wrong.push((
            "net.3.bias".into(),
            Tensor::zeros([6], (Kind::Float, Device::Cpu)),
        ));
        assert!(matches!(
            load_state_dict(&vs, "pose", &sd(wrong, vec![]), &[]),
            Err(NnError::ShapeMismatch { .. })
        ));
        let odd = take("");
        assert!(matches!(
            load_state_dict(
                &vs,
                "pose",
                &sd(odd, vec![("epoch".into(), "3".into())]),
                &[]
            ),
            Err(NnError::UnexpectedKeys { .. })
        ));
    }

    #[test]
    fn checkpoint_round_trip_preserves_weights_and_metadata() {
        let dir = tempfile::tempdir().unwrap();
        let arch = Architecture {
            fusion: Fusion::Output,
            pose: false,
            pose_pdr: false,
            refine: false,
            ..Architecture::default()
        };
        let model = FusionModel::new(arch, Device::Cpu);
        let mut meta = CheckpointMeta::new(arch, [96, 320], Stage::Stage1);
        meta.step = 1234;
        model.save_checkpoint(dir.path(), &meta).unwrap();
        let (loaded, meta2) = FusionModel::from_checkpoint(dir.path(), Device::Cpu).unwrap();
        assert_eq!(meta2, meta);
        let a = model.vs.variables();
        let b = loaded.vs.variables();
        assert_eq!(a.len(), b.len());
        for (k, v) in &a {
            assert!(v.equal(&b[k]), "{k} differs after the round trip");
        }
        // Unknown versions and bad sizes are refused with the file named.
        let path = dir.path().join(META_FILE);
        let mut j: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        j["format_version"] = 99.into();
        std::fs::write(&path, serde_json::to_vec(&j).unwrap()).unwrap();
        let err = CheckpointMeta::read(&path).unwrap_err().to_string();
        assert!(
            err.contains("checkpoint.json") && err.contains("99"),
            "{err}"
        );
    }

    #[test]
    fn imagenet_init_copies_tiles_and_skips_conv1_as_the_reference() {
        // A torchvision-layout ResNet-18 state_dict (keys without any prefix, plus fc.*).
        let src_vs = nn::VarStore::new(Device::Cpu);
        let _ = crate::resnet::ResnetEncoder::new(&(src_vs.root() / "x"), Backbone::ResNet18, 3);
        let mut tv: Vec<(String, Tensor)> = src_vs
            .variables()
            .into_iter()
            .map(|(k, v)| (k["x.encoder.".len()..].to_owned(), v))
            .collect();
        tv.push((
            "fc.weight".into(),
            Tensor::zeros([1000, 512], (Kind::Float, Device::Cpu)),
        ));
        tv.push((
            "fc.bias".into(),
            Tensor::zeros([1000], (Kind::Float, Device::Cpu)),
        ));
        tv.push((
            "bn1.num_batches_tracked".into(),
            Tensor::zeros([], (Kind::Int64, Device::Cpu)),
        ));
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("resnet18.safetensors");
        write_safetensors(&file, &tv, HashMap::new()).unwrap();

        let mut model = FusionModel::new(Architecture::default(), Device::Cpu);
        let fresh_pdr_conv1 = model.vs.variables()["beam_encoder.encoder.conv1.weight"].copy();
        model.load_imagenet(&file).unwrap();
        let v = model.vs.variables();
        let w = &src_vs.variables()["x.encoder.conv1.weight"];
        assert!(v["encoder.encoder.conv1.weight"].equal(w));
        assert!(v["pose_encoder.encoder.conv1.weight"].equal(&(Tensor::cat(&[w, w], 1) / 2.0)));
        assert!(v["beam_encoder.encoder.conv1.weight"].equal(&fresh_pdr_conv1));
        let l = &src_vs.variables()["x.encoder.layer3.1.bn2.running_var"];
        for stem in [
            "encoder",
            "beam_encoder",
            "pose_encoder",
            "beam_encoder_pose",
        ] {
            assert!(
                v[&format!("{stem}.encoder.layer3.1.bn2.running_var")].equal(l),
                "{stem}"
            );
        }
        // A ResNet-50 file for a ResNet-18 model is refused with the file named.
        let mut wrong = FusionModel::new(
            Architecture {
                backbone: Backbone::ResNet50,
                ..Architecture::default()
            },
            Device::Cpu,
        );
        let err = wrong.load_imagenet(&file).unwrap_err().to_string();
        assert!(err.contains("resnet18.safetensors"), "{err}");
    }

    #[test]
    fn metadata_json_shape_is_stable() {
        let meta = CheckpointMeta::new(Architecture::default(), [192, 640], Stage::Stage2);
        let j = serde_json::to_value(&meta).unwrap();
        assert_eq!(j["architecture"]["backbone"], "resnet18");
        assert_eq!(j["architecture"]["fusion"], "feature");
        assert_eq!(
            j["preprocessing"]["beams"],
            serde_json::json!({"Rows": [2, 7, 12, 16]})
        );
        assert_eq!(j["stage"], "stage2");
        let back: CheckpointMeta = serde_json::from_value(j).unwrap();
        assert_eq!(back, meta);
    }
}
