//! Fixture loading for the parity test (shared/fixtures/reference README §2.2 weights, §4.1 inputs).
#![allow(dead_code)]

pub mod synth;

use std::collections::HashMap;
use std::path::Path;

use fd_nn::checkpoint::{read_safetensors, StateDict};
use fd_nn::raw::RawTensor;
use fd_nn::{Architecture, FusionModel};
use fd_testutil::Array;
use fd_train::{PerFrame, TrainBatch};
use tch::{Device, Kind, Tensor};

/// README §2.2: the 7 official state_dicts rebuilt from the f16 bundle, loaded into all nets.
pub fn official_model(dir: &Path) -> FusionModel {
    let path = dir.join("weights_r18_96x320_f16.safetensors");
    let (tensors, _) = read_safetensors(&path).expect("weights bundle");
    let stored: HashMap<String, RawTensor> = tensors.into_iter().collect();
    let with_prefix = |p: &str| -> Vec<(String, RawTensor)> {
        stored
            .iter()
            .filter_map(|(k, t)| k.strip_prefix(p).map(|s| (s.to_owned(), t.clone())))
            .collect()
    };
    let image_encoder = with_prefix("encoder.");
    let mut model = FusionModel::new(Architecture::default(), Device::Cpu);
    let mut load = |stem: &str, t: Vec<(String, RawTensor)>| {
        let sd = StateDict::from_raw(&path, t).expect("state dict");
        model
            .load_stem(stem, &sd)
            .unwrap_or_else(|e| panic!("{stem}: {e}"));
    };
    load("encoder", image_encoder.clone());
    for stem in ["beam_encoder", "pose_encoder", "beam_encoder_pose"] {
        let mut t: Vec<_> = image_encoder
            .iter()
            .filter(|(k, _)| k != "encoder.conv1.weight")
            .cloned()
            .collect();
        t.push((
            "encoder.conv1.weight".to_owned(),
            stored[&format!("{stem}.encoder.conv1.weight")].clone(),
        ));
        load(stem, t);
    }
    load("depth", with_prefix("depth."));
    load("pose", with_prefix("pose."));
    let mut refine = with_prefix("refine2d_decoder.");
    for n in 0..3 {
        for p in ["weight", "bias"] {
            let shared = stored[&format!("depth.decoder.{n}.conv.conv.{p}")].clone();
            refine.push((format!("decoder.{n}.1.conv.conv.{p}"), shared));
        }
    }
    load("refine2d_decoder", refine);
    model
}

pub fn tensor(a: &Array, kind: Kind) -> Tensor {
    let shape: Vec<i64> = a.shape.iter().map(|&d| d as i64).collect();
    Tensor::from_slice(&a.data)
        .to_kind(kind)
        .view(shape.as_slice())
}

/// README §4.1: the official input dict as a [`TrainBatch`] of `kind` (no jitter, no flip);
/// `Kind::Double` gives the float64 evaluation the parity tolerances are measured against.
pub fn fixture_batch(dir: &Path, kind: Kind) -> TrainBatch {
    let st = fd_testutil::read_safetensors(&dir.join("net_inputs.safetensors"));
    let color = |key: &str| tensor(&st[key], Kind::Uint8).to_kind(kind) / 255.0;
    let pdr = |f: &str| tensor(&st[&format!("pdr.{f}")], kind);
    let idx = st["sparse_m.f0.idx"].i64();
    let dense = fd_testutil::coo_dense(&idx, &st["sparse_m.f0.val"].data, 2 * 96 * 320);
    let lidar_m = Tensor::from_slice(&dense)
        .to_kind(kind)
        .view([2, 1, 96, 320]);
    let per_batch = |key: String| tensor(&st[&key], kind).unsqueeze(0).repeat([2, 1, 1]);
    let frames = PerFrame {
        prev: color("color_u8.fm1.s0"),
        cur: color("color_u8.f0.s0"),
        next: color("color_u8.fp1.s0"),
    };
    TrainBatch {
        color_aug: frames.map(|t| t.copy()),
        color: frames,
        color_pyramid: std::array::from_fn(|s| color(&format!("color_u8.f0.s{s}"))),
        pdr: PerFrame {
            prev: pdr("fm1"),
            cur: pdr("f0"),
            next: pdr("fp1"),
        },
        lidar_div100: lidar_m / 100.0,
        k: std::array::from_fn(|s| per_batch(format!("K.s{s}"))),
        inv_k: std::array::from_fn(|s| per_batch(format!("inv_K.s{s}"))),
    }
}

pub fn values(t: &Tensor) -> Vec<f64> {
    Vec::try_from(
        t.to_device(Device::Cpu)
            .to_kind(Kind::Double)
            .flatten(0, -1),
    )
    .expect("values")
}
