//! Shared helpers for the parity tests against `shared/fixtures/reference/` (its README is the
//! spec: §2.2 for rebuilding the official state_dicts, §4.1 for the inputs, §9 for tolerances).
#![allow(dead_code)]

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use fd_nn::checkpoint::{read_safetensors, StateDict};
use fd_nn::raw::RawTensor;
use fd_nn::{Architecture, FusionModel, PerScale};
use fd_testutil::spread::{Distance, F32Runs, Precision, Spread, Values};
use fd_testutil::Array;
use tch::{Device, Kind, Tensor};

pub const WEIGHTS: &str = "weights_r18_96x320_f16.safetensors";

/// The reference fixture folder, or `None` (test skipped) when `shared/` is absent.
pub fn fixture() -> Option<PathBuf> {
    fd_testutil::fixture_dir("reference")
}

pub fn device() -> Device {
    fd_nn::device::device_from_env().expect("FUSIONDEPTH_DEVICE")
}

/// README §2.2: the 7 official state_dicts rebuilt from the f16 bundle (tensors stay f16, so
/// loading exercises the widening), including the `num_batches_tracked` buffers, and
/// `height`/`width`/`use_stereo` on `encoder`.
pub fn rebuild_official(dir: &Path) -> Vec<(&'static str, StateDict)> {
    let path = dir.join(WEIGHTS);
    let (tensors, meta) = read_safetensors(&path).expect("weights bundle");
    let stored: HashMap<String, RawTensor> = tensors.into_iter().collect();
    let with_prefix = |p: &str| -> Vec<(String, RawTensor)> {
        let mut v: Vec<_> = stored
            .iter()
            .filter_map(|(k, t)| k.strip_prefix(p).map(|s| (s.to_owned(), t.clone())))
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    };
    let image_encoder = with_prefix("encoder.");
    let mut out = Vec::new();
    let mut enc = StateDict::from_raw(&path, image_encoder.clone()).unwrap();
    for k in ["height", "width", "use_stereo"] {
        let v = meta
            .get(&format!("encoder.{k}"))
            .expect("bundle metadata")
            .clone();
        enc.others.push((k.to_owned(), v));
    }
    out.push(("encoder", enc));
    for stem in ["beam_encoder", "pose_encoder", "beam_encoder_pose"] {
        let conv1 = stored[&format!("{stem}.encoder.conv1.weight")].clone();
        let mut t: Vec<_> = image_encoder
            .iter()
            .filter(|(k, _)| k != "encoder.conv1.weight")
            .cloned()
            .collect();
        t.push(("encoder.conv1.weight".to_owned(), conv1));
        out.push((stem, StateDict::from_raw(&path, t).unwrap()));
    }
    out.push((
        "depth",
        StateDict::from_raw(&path, with_prefix("depth.")).unwrap(),
    ));
    out.push((
        "pose",
        StateDict::from_raw(&path, with_prefix("pose.")).unwrap(),
    ));
    let mut refine = with_prefix("refine2d_decoder.");
    for n in 0..3 {
        for p in ["weight", "bias"] {
            let shared = stored[&format!("depth.decoder.{n}.conv.conv.{p}")].clone();
            refine.push((format!("decoder.{n}.1.conv.conv.{p}"), shared));
        }
    }
    out.push((
        "refine2d_decoder",
        StateDict::from_raw(&path, refine).unwrap(),
    ));
    out
}

/// All 7 networks (ResNet-18, feature fusion) loaded from the rebuilt state_dicts.
pub fn official_model(dir: &Path) -> FusionModel {
    let mut model = FusionModel::new(Architecture::default(), device());
    for (stem, sd) in rebuild_official(dir) {
        model
            .load_stem(stem, &sd)
            .unwrap_or_else(|e| panic!("{stem}: {e}"));
    }
    model
}

/// README §4.1 inputs.
pub struct Inputs {
    /// u8/255 RGB of frames −1, 0, +1, `[2,3,96,320]`.
    pub color: [Tensor; 3],
    /// PDRs of frames −1, 0, +1, `[2,2,96,320]`.
    pub pdr: [Tensor; 3],
    /// Frame-0 sparse map in metres/100, `[2,1,96,320]`.
    pub lidar_div100: Tensor,
    pub k: PerScale<Tensor>,
    pub inv_k: PerScale<Tensor>,
}

pub fn tensor(a: &Array, kind: Kind) -> Tensor {
    let shape: Vec<i64> = a.shape.iter().map(|&d| d as i64).collect();
    Tensor::from_slice(&a.data)
        .to_kind(kind)
        .view(shape.as_slice())
        .to_device(device())
}

/// README §4.1 inputs as tensors of `kind` (`Kind::Double` for the float64 evaluation).
pub fn inputs(dir: &Path, kind: Kind) -> Inputs {
    let st = fd_testutil::read_safetensors(&dir.join("net_inputs.safetensors"));
    let color =
        |f: &str| tensor(&st[&format!("color_u8.{f}.s0")], Kind::Uint8).to_kind(kind) / 255.0;
    let pdr = |f: &str| tensor(&st[&format!("pdr.{f}")], kind);
    let idx = st["sparse_m.f0.idx"].i64();
    let val = &st["sparse_m.f0.val"].data;
    let dense = fd_testutil::coo_dense(&idx, val, 2 * 96 * 320);
    let lidar_m = Tensor::from_slice(&dense)
        .to_kind(kind)
        .view([2, 1, 96, 320])
        .to_device(device());
    Inputs {
        color: [color("fm1"), color("f0"), color("fp1")],
        pdr: [pdr("fm1"), pdr("f0"), pdr("fp1")],
        lidar_div100: lidar_m / 100.0,
        k: std::array::from_fn(|s| tensor(&st[&format!("K.s{s}")], kind)),
        inv_k: std::array::from_fn(|s| tensor(&st[&format!("inv_K.s{s}")], kind)),
    }
}

pub fn eval_outputs(dir: &Path) -> HashMap<String, Array> {
    fd_testutil::read_safetensors(&dir.join("net_eval_outputs.safetensors"))
}

pub fn values(t: &Tensor) -> Vec<f64> {
    Vec::try_from(
        t.to_device(Device::Cpu)
            .to_kind(Kind::Double)
            .flatten(0, -1),
    )
    .expect("values")
}

/// The tensor kind of a parity run's precision.
pub fn kind_of(precision: Precision) -> Kind {
    match precision {
        Precision::F32 => Kind::Float,
        Precision::F64 => Kind::Double,
    }
}

/// [`official_model`] in `precision` (widening to float64 is exact: the weights are f16).
pub fn official_model_in(dir: &Path, precision: Precision) -> FusionModel {
    let mut model = official_model(dir);
    if precision == Precision::F64 {
        model.vs.double();
    }
    model
}

/// Records `t` under `name`, and its shape under `name.shape`, for [`check_array`].
pub fn put(v: &mut Values, name: &str, t: &Tensor) {
    v.insert(
        format!("{name}.shape"),
        t.size().iter().map(|&d| d as f64).collect(),
    );
    v.insert(name.to_owned(), values(t));
}

/// Checks the shape recorded by [`put`], then the values against `want` ([`F32Runs::check`]).
pub fn check_array(runs: &F32Runs, name: &str, distance: Distance, want: &Array) -> Spread {
    assert_eq!(runs.shape(name), want.shape, "{name}: shape");
    runs.check(name, distance, &want.data)
}

/// Kernel variants sample other CPU kernels; on a GPU they would only repeat the default run.
pub fn with_kernel_variants() -> bool {
    device() == Device::Cpu
}

/// `t[..., ::k, ::k]` of batch item 0.
pub fn item0_stride(t: &Tensor, k: i64) -> Tensor {
    let s = t.size();
    t.narrow(0, 0, 1).slice(2, 0, s[2], k).slice(3, 0, s[3], k)
}

/// The torch Python of the project venv, when installed (tests that generate `.pth` files
/// with it skip otherwise).
pub fn torch_python() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("FUSIONDEPTH_TORCH_PYTHON") {
        return Some(PathBuf::from(p));
    }
    let p = fd_testutil::workspace_root().join(".venv-torch/bin/python");
    if p.is_file() {
        Some(p)
    } else {
        eprintln!(
            "SKIPPED: no torch Python at {} (run scripts/setup-torch.sh)",
            p.display()
        );
        None
    }
}
