//! Train-mode stage-1 loss parity with the official trainer (shared/fixtures/reference README §6,
//! tolerances §9): per-scale photometric, smoothness, LiDAR and total losses, the scale-0 warped
//! images, the argmin map and the listed gradients, with the tie-break noise set to zero.

mod common;

use common::*;
use fd_train::{stage1_forward, GridConvention, LossConfig};
use tch::Kind;

const LOSS_REL: f64 = 1e-5;
const WARP_ABS: f64 = 1e-4;
const GRAD_REL_TO_MAX: f64 = 1e-3;

fn scalar(json: &serde_json::Value, key: &str) -> f64 {
    json["train"][key]
        .as_f64()
        .unwrap_or_else(|| panic!("net_scalars.json train.{key}"))
}

fn check_rel(name: &str, ours: f64, want: f64) {
    let rel = (ours - want).abs() / want.abs();
    eprintln!("parity {name}: ours {ours:.9} ref {want:.9} rel {rel:.2e}");
    assert!(rel <= LOSS_REL, "{name}: {ours} vs {want} (rel {rel:e})");
}

#[test]
fn stage1_losses_warps_and_gradients_match_the_official_trainer() {
    let Some(dir) = fd_testutil::fixture_dir("reference") else {
        return;
    };
    let model = official_model(&dir);
    let batch = fixture_batch(&dir);
    let json: serde_json::Value = serde_json::from_slice(
        &std::fs::read(dir.join("net_scalars.json")).expect("net_scalars.json"),
    )
    .expect("json");
    let want = fd_testutil::read_safetensors(&dir.join("net_train_outputs.safetensors"));
    let cfg = LossConfig {
        automask_noise: 0.0,
        ..LossConfig::default()
    };
    let out =
        stage1_forward(&model.nets, &batch, &cfg, GridConvention::Official, true).expect("forward");
    let t = &out.terms;
    for s in 0..4 {
        let v = |x: &tch::Tensor| x.double_value(&[]);
        check_rel(
            &format!("photometric s{s}"),
            v(&t.photometric[s]),
            scalar(&json, &format!("photometric_min.s{s}")),
        );
        check_rel(
            &format!("smooth s{s}"),
            v(&t.smooth[s]),
            scalar(&json, &format!("smooth_raw.s{s}")),
        );
        check_rel(
            &format!("loss s{s}"),
            v(&t.scale_loss[s]),
            scalar(&json, &format!("loss_scale.s{s}")),
        );
        check_rel(
            &format!("si s{s}"),
            v(&t.lidar_si[s]),
            scalar(&json, &format!("si_term.s{s}")),
        );
        assert_eq!(
            t.lidar_valid[s] as f64,
            scalar(&json, &format!("si_valid_count.s{s}")),
            "SI mask count s{s}"
        );
        let frac = scalar(&json, &format!("automask_identity_selected_frac.s{s}"));
        assert!(
            (t.automask_identity_frac[s] - frac).abs() < 1e-3,
            "automask s{s}: {} vs {frac}",
            t.automask_identity_frac[s]
        );
    }
    check_rel(
        "total",
        t.total.double_value(&[]),
        scalar(&json, "total_loss"),
    );

    for (i, tag) in ["m1", "p1"].iter().enumerate() {
        let key = format!("train.warped_color.{tag}.s0");
        let d = max_diff(&key, &out.warped[0][i].narrow(0, 0, 1), &want[&key]);
        assert!(d <= WARP_ABS, "{key}: {d:e}");
    }
    for s in 0..4 {
        let key = format!("train.disp.s{s}");
        let d = max_diff(&key, &out.disp[s].narrow(0, 0, 1), &want[&key]);
        assert!(d <= 1e-5, "{key}: {d:e}");
    }
    for (tag, pose) in [("m1", &out.poses.prev), ("p1", &out.poses.next)] {
        for (what, t) in [
            ("axisangle", &pose.axisangle),
            ("translation", &pose.translation),
            ("cam_T_cam", &pose.src_from_cur),
        ] {
            let key = format!("train.pose.{what}.{tag}");
            let w = &want[&key];
            let d = max_diff(&key, t, w);
            assert!(d <= 1e-4 * max_abs(&w.data), "{key}: {d:e}");
        }
    }
    // The argmin can flip only where two candidates are within rounding of each other.
    let idx = values(&out.min_index0.narrow(0, 0, 1).to_kind(Kind::Int64));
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

    t.total.backward();
    let vars = model.vs.variables();
    for key in [
        "depth.decoder.10.conv.weight",
        "depth.decoder.10.conv.bias",
        "encoder.encoder.conv1.weight",
        "pose.net.3.weight",
        "pose.net.3.bias",
        "beam_encoder.encoder.conv1.weight",
        "pose_encoder.encoder.conv1.weight",
        "beam_encoder_pose.encoder.conv1.weight",
    ] {
        let wkey = format!("grad.{key}");
        let w = &want[&wkey];
        let d = max_diff(&wkey, &vars[key].grad(), w);
        let tol = GRAD_REL_TO_MAX * max_abs(&w.data);
        assert!(d <= tol, "{wkey}: {d:e} > {tol:e}");
    }
}
