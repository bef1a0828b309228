//! Train-mode stage-1 loss parity with the official trainer (shared/fixtures/reference README §6):
//! per-scale photometric, smoothness, LiDAR and total losses, the scale-0 warped images, the
//! disparities, the poses, the argmin map and the listed gradients, with the tie-break noise set
//! to zero.
//!
//! The float tolerances are not constants: the same forward and backward run once more in float64
//! on the machine running the test, and each quantity may differ from the reference by
//! `fd_testutil::spread::MARGIN` times the float32-vs-float64 spread of this machine's kernels
//! (its default ones and the `fd_testutil::spread::KERNEL_VARIANTS`, run in child processes).
//! The reference was made on an Intel CPU with AVX-512; its pose-encoder first-layer gradient
//! is 1.3e-2 (L2, relative) from float64, which any fixed tolerance tight enough to catch a
//! wrong formula would reject, and which oneDNN's SSE4.1 kernels reproduce on an AVX2 CPU.

mod common;

use std::path::Path;

use common::*;
use fd_nn::FusionModel;
use fd_testutil::spread::{self, Distance, Precision, Values};
use fd_train::{stage1_forward, GridConvention, LossConfig, Stage1Output};
use tch::Kind;

fn scalar(json: &serde_json::Value, key: &str) -> f64 {
    json["train"][key]
        .as_f64()
        .unwrap_or_else(|| panic!("net_scalars.json train.{key}"))
}

/// The stage-1 forward and backward on the fixture batch, with weights and inputs of `kind`.
fn forward_backward(dir: &Path, kind: Kind) -> (FusionModel, Stage1Output) {
    let mut model = official_model(dir);
    if kind == Kind::Double {
        model.vs.double();
    }
    let batch = fixture_batch(dir, kind);
    let cfg = LossConfig {
        automask_noise: 0.0,
        ..LossConfig::default()
    };
    let out =
        stage1_forward(&model.nets, &batch, &cfg, GridConvention::Official, true).expect("forward");
    out.terms.total.backward();
    (model, out)
}

/// The parameters whose gradients the fixture lists.
const GRADIENTS: [&str; 8] = [
    "depth.decoder.10.conv.weight",
    "depth.decoder.10.conv.bias",
    "encoder.encoder.conv1.weight",
    "pose.net.3.weight",
    "pose.net.3.bias",
    "beam_encoder.encoder.conv1.weight",
    "pose_encoder.encoder.conv1.weight",
    "beam_encoder_pose.encoder.conv1.weight",
];

/// Every compared quantity under its fixture name: the floats, and the SI counts, identity
/// shares and scale-0 argmin map checked exactly or by count.
fn compared_values(model: &FusionModel, out: &Stage1Output) -> Values {
    let mut v = Values::new();
    let t = &out.terms;
    for s in 0..4 {
        v.insert(format!("photometric_min.s{s}"), values(&t.photometric[s]));
        v.insert(format!("smooth_raw.s{s}"), values(&t.smooth[s]));
        v.insert(format!("loss_scale.s{s}"), values(&t.scale_loss[s]));
        v.insert(format!("si_term.s{s}"), values(&t.lidar_si[s]));
        v.insert(
            format!("si_valid_count.s{s}"),
            vec![t.lidar_valid[s] as f64],
        );
        v.insert(
            format!("automask_identity_selected_frac.s{s}"),
            vec![t.automask_identity_frac[s]],
        );
        v.insert(
            format!("train.disp.s{s}"),
            values(&out.disp[s].narrow(0, 0, 1)),
        );
    }
    v.insert("total_loss".into(), values(&t.total));
    v.insert(
        "train.min_index.s0".into(),
        values(&out.min_index0.narrow(0, 0, 1).to_kind(Kind::Int64)),
    );
    for (i, tag) in ["m1", "p1"].iter().enumerate() {
        v.insert(
            format!("train.warped_color.{tag}.s0"),
            values(&out.warped[0][i].narrow(0, 0, 1)),
        );
    }
    for (tag, pose) in [("m1", &out.poses.prev), ("p1", &out.poses.next)] {
        v.insert(
            format!("train.pose.axisangle.{tag}"),
            values(&pose.axisangle),
        );
        v.insert(
            format!("train.pose.translation.{tag}"),
            values(&pose.translation),
        );
        v.insert(
            format!("train.pose.cam_T_cam.{tag}"),
            values(&pose.src_from_cur),
        );
    }
    let vars = model.vs.variables();
    for key in GRADIENTS {
        let grad = vars[key].grad();
        v.insert(
            format!("grad.{key}.shape"),
            grad.size().iter().map(|&d| d as f64).collect(),
        );
        v.insert(format!("grad.{key}"), values(&grad));
    }
    v
}

#[test]
fn stage1_losses_warps_and_gradients_match_the_official_trainer() {
    let Some(dir) = fd_testutil::fixture_dir("reference") else {
        return;
    };
    let Some(runs) = spread::f32_runs(
        "stage1_losses_warps_and_gradients_match_the_official_trainer",
        true,
        |precision| {
            let kind = match precision {
                Precision::F32 => Kind::Float,
                Precision::F64 => Kind::Double,
            };
            let (model, out) = forward_backward(&dir, kind);
            compared_values(&model, &out)
        },
    ) else {
        return;
    };
    let json: serde_json::Value = serde_json::from_slice(
        &std::fs::read(dir.join("net_scalars.json")).expect("net_scalars.json"),
    )
    .expect("json");
    let want = fd_testutil::read_safetensors(&dir.join("net_train_outputs.safetensors"));

    for s in 0..4 {
        for key in ["photometric_min", "smooth_raw", "loss_scale", "si_term"] {
            let key = format!("{key}.s{s}");
            runs.check(&key, Distance::MaxRel, &[scalar(&json, &key)]);
        }
        // A count of threshold tests on depths far from the thresholds: the same on any CPU
        // (and in float64), so exact.
        let key = format!("si_valid_count.s{s}");
        let (n, n64) = runs.pair(&key);
        assert_eq!(
            (n, n64),
            (&[scalar(&json, &key)][..], &[scalar(&json, &key)][..]),
            "{key}"
        );
        // The share of identity-mask winners moves only where two photometric candidates are
        // within rounding of each other: at most 0.1 % of the pixels.
        let key = format!("automask_identity_selected_frac.s{s}");
        let frac = runs.pair(&key).0[0];
        let want_frac = scalar(&json, &key);
        assert!(
            (frac - want_frac).abs() < 1e-3,
            "{key}: {frac} vs {want_frac}"
        );
    }
    runs.check(
        "total_loss",
        Distance::MaxRel,
        &[scalar(&json, "total_loss")],
    );

    let mut elementwise: Vec<String> = Vec::new();
    for tag in ["m1", "p1"] {
        elementwise.push(format!("train.warped_color.{tag}.s0"));
        for what in ["axisangle", "translation", "cam_T_cam"] {
            elementwise.push(format!("train.pose.{what}.{tag}"));
        }
    }
    elementwise.extend((0..4).map(|s| format!("train.disp.s{s}")));
    for key in &elementwise {
        runs.check(key, Distance::MaxRel, &want[key].data);
    }

    // The argmin can flip only where two candidates are within rounding of each other.
    let idx = runs.pair("train.min_index.s0").0;
    let want_idx = &want["train.min_index.s0"].data;
    let mismatched = idx.iter().zip(want_idx).filter(|(a, b)| a != b).count();
    eprintln!(
        "parity train.min_index.s0: {mismatched} of {} pixels differ",
        idx.len()
    );
    assert!(
        mismatched * 1000 <= idx.len(),
        "{mismatched} argmin mismatches"
    );

    // Gradients are sums over every pixel of the batch with heavy cancellation (two nearly
    // identical frames): compared as a whole (L2), since single elements can be rounding noise.
    for key in GRADIENTS {
        let wkey = format!("grad.{key}");
        let w = &want[&wkey];
        assert_eq!(runs.shape(&wkey), w.shape, "{wkey}: shape");
        runs.check(&wkey, Distance::L2Rel, &w.data);
    }
}
