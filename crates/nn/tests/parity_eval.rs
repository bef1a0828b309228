//! Eval-mode parity with the official PyTorch code (shared/fixtures/reference, README §5, §9):
//! encoder features, fused and image-only disparities, poses, refine maps and outputs.

mod common;

use std::collections::BTreeSet;

use common::*;
use fd_nn::nets::{DepthInput, RefineInput};
use fd_nn::{Architecture, FusionModel};
use tch::{Device, Kind, Tensor};

/// README §9: encoder features within 1e-4·max|ref|, disparities and refine maps 1e-5 abs,
/// poses 1e-4 relative.
const FEATURE_REL: f64 = 1e-4;
const DISP_ABS: f64 = 1e-5;
const POSE_REL: f64 = 1e-4;

#[test]
fn variable_names_match_the_official_state_dicts() {
    let Some(dir) = fixture() else { return };
    let model = FusionModel::new(Architecture::default(), Device::Cpu);
    let ours: BTreeSet<String> = model.vs.variables().into_keys().collect();
    let mut official = BTreeSet::new();
    for (stem, sd) in rebuild_official(&dir) {
        for (k, _) in &sd.tensors {
            if !k.ends_with("num_batches_tracked") {
                official.insert(format!("{stem}.{k}"));
            }
        }
    }
    let missing: Vec<_> = official.difference(&ours).collect();
    let extra: Vec<_> = ours.difference(&official).collect();
    assert!(missing.is_empty(), "official keys we lack: {missing:?}");
    assert!(
        extra.is_empty(),
        "our variables the checkpoints lack: {extra:?}"
    );
    assert_eq!(ours.len(), official.len());
}

#[test]
fn encoder_features_and_fused_disparities_match() {
    let Some(dir) = fixture() else { return };
    let model = official_model(&dir);
    let x = inputs(&dir);
    let want = eval_outputs(&dir);
    let fwd = tch::no_grad(|| {
        model.nets.depth.forward_t(
            &DepthInput {
                color: &x.color[1],
                pdr: Some(&x.pdr[1]),
                lidar_div100: None,
            },
            false,
        )
    })
    .unwrap();
    let pdr = fwd.pdr.as_ref().expect("feature fusion has PDR features");
    let strides = [4, 4, 2, 1, 1];
    for (tag, feats) in [("enc_img", &fwd.image), ("enc_pdr", pdr)] {
        for (i, stride) in strides.into_iter().enumerate() {
            let key = format!("{tag}.f{i}.item0.stride{stride}");
            assert_rel_to_max(
                &key,
                &item0_stride(&feats.f[i], stride),
                &want[&key],
                FEATURE_REL,
            );
            // Per (item, channel) sums of the full maps, both items.
            let key = format!("{tag}.f{i}.chsum_f64");
            let chsum = feats.f[i].to_kind(Kind::Double).sum_dim_intlist(
                &[2i64, 3][..],
                false,
                Kind::Double,
            );
            let want_sum = &want[&key];
            let d = max_diff(&key, &chsum, want_sum);
            let scale = max_abs(&want_sum.data);
            assert!(d <= 1e-5 * scale, "{key}: {d:e} > 1e-5·{scale:e}");
        }
    }
    for s in 0..4 {
        let key = format!("disp_fused.s{s}");
        assert_abs(&key, &fwd.out.disp[s], &want[&key], DISP_ABS);
    }
    // The refiner's initial depth: the same decoder without PDR features.
    let img_only = tch::no_grad(|| model.nets.depth.decode_image_only(&fwd.image));
    assert_abs(
        "disp_img_only.s0",
        &img_only.disp[0],
        &want["disp_img_only.s0"],
        DISP_ABS,
    );
    for s in 1..4 {
        let key = format!("disp_img_only.s{s}");
        assert_abs(
            &key,
            &img_only.disp[s].narrow(0, 0, 1),
            &want[&key],
            DISP_ABS,
        );
    }
}

#[test]
fn poses_and_transforms_match() {
    let Some(dir) = fixture() else { return };
    let model = official_model(&dir);
    let x = inputs(&dir);
    let want = eval_outputs(&dir);
    let pose = model.nets.pose.as_ref().expect("pose net");
    let [prev, cur, next] = &x.color;
    let [pp, pc, pn] = &x.pdr;
    // Encoder inputs: pairs in temporal order.
    for (tag, rgb, pdr) in [
        (
            "m1",
            Tensor::cat(&[prev, cur], 1),
            Tensor::cat(&[pp, pc], 1),
        ),
        (
            "p1",
            Tensor::cat(&[cur, next], 1),
            Tensor::cat(&[pc, pn], 1),
        ),
    ] {
        let f_rgb = tch::no_grad(|| pose.rgb_encoder.forward_t(&rgb, false).f[4].narrow(0, 0, 1));
        let f_pdr = tch::no_grad(|| {
            pose.pdr_encoder.as_ref().unwrap().forward_t(&pdr, false).f[4].narrow(0, 0, 1)
        });
        let k = format!("pose_encoder.f4.{tag}.item0");
        assert_rel_to_max(&k, &f_rgb, &want[&k], FEATURE_REL);
        let k = format!("beam_encoder_pose.f4.{tag}.item0");
        assert_rel_to_max(&k, &f_pdr, &want[&k], FEATURE_REL);
    }
    let poses = tch::no_grad(|| pose.predict_t([prev, cur, next], Some([pp, pc, pn]), false));
    for (tag, p) in [("m1", &poses.prev), ("p1", &poses.next)] {
        for (name, t) in [("axisangle", &p.axisangle), ("translation", &p.translation)] {
            let k = format!("pose.{name}.{tag}");
            assert_rel_to_max(&k, t, &want[&k], POSE_REL);
        }
        let k = format!("pose.cam_T_cam.{tag}");
        // Rotation entries are O(1), translations O(1e-3): compare each block on its own scale.
        let m = &want[&k];
        let rot_ref: Vec<f64> = (0..m.data.len())
            .filter(|i| i % 4 != 3)
            .map(|i| m.data[i])
            .collect();
        let t_ref: Vec<f64> = (0..m.data.len())
            .filter(|i| i % 4 == 3 && (i / 4) % 4 != 3)
            .map(|i| m.data[i])
            .collect();
        let got = values(&p.src_from_cur);
        let rot: Vec<f64> = (0..got.len())
            .filter(|i| i % 4 != 3)
            .map(|i| got[i])
            .collect();
        let t: Vec<f64> = (0..got.len())
            .filter(|i| i % 4 == 3 && (i / 4) % 4 != 3)
            .map(|i| got[i])
            .collect();
        let d_all = max_diff(&k, &p.src_from_cur, m);
        let d_rot = rot
            .iter()
            .zip(&rot_ref)
            .fold(0.0f64, |a, (x, y)| a.max((x - y).abs()));
        let d_t = t
            .iter()
            .zip(&t_ref)
            .fold(0.0f64, |a, (x, y)| a.max((x - y).abs()));
        eprintln!(
            "parity {k}: rotation part {d_rot:.3e}, translation part {d_t:.3e} (max|t| {:.3e})",
            max_abs(&t_ref)
        );
        assert!(d_all <= POSE_REL * max_abs(&m.data));
        assert!(
            d_t <= POSE_REL * max_abs(&t_ref),
            "{k} translation: {d_t:e}"
        );
    }
}

#[test]
fn refine_maps_and_outputs_match() {
    let Some(dir) = fixture() else { return };
    let model = official_model(&dir);
    let x = inputs(&dir);
    let want = eval_outputs(&dir);
    let scalars: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("net_scalars.json")).unwrap()).unwrap();
    let fwd = tch::no_grad(|| {
        model.nets.refine_t(
            &RefineInput {
                color: &x.color[1],
                pdr: &x.pdr[1],
                lidar_div100: &x.lidar_div100,
                inv_k: &x.inv_k,
            },
            false,
        )
    })
    .unwrap();
    assert_eq!(
        fwd.maps.lidar_count,
        scalars["refine_crop_count_pooled"].as_i64().unwrap()
    );
    for s in 0..4 {
        let want_ratio = scalars["refine_ratio_pooled_per_scale"][s]
            .as_f64()
            .unwrap();
        let got = f64::from(fwd.maps.lidar_ratio[s]);
        eprintln!(
            "parity refine ratio s{s}: {got} vs {want_ratio} (diff {:.3e})",
            (got - want_ratio).abs()
        );
        assert!(
            (got - want_ratio).abs() <= 1e-5 * want_ratio,
            "ratio s{s}: {got} vs {want_ratio}"
        );
        let key = format!("refine_in.s{s}.ch0to3.item0");
        let ch0to3 = fwd.maps.maps[s].narrow(0, 0, 1).narrow(1, 0, 4);
        assert_abs(&key, &ch0to3, &want[&key], DISP_ABS);
        // Channels 4..5 are the frame-0 PDR max-pooled s times (README §5), exactly.
        let pdr_s = fd_nn::layers::max_pool2x_times(&x.pdr[1], s);
        assert!(
            fwd.maps.maps[s].narrow(1, 4, 2).equal(&pdr_s),
            "refine map s{s} PDR channels"
        );
        let key = format!("refine_out.s{s}");
        assert_abs(&key, &fwd.out.disp[s], &want[&key], DISP_ABS);
    }
}

#[test]
fn depth_net_rejects_bad_inputs_with_clear_errors() {
    let model = FusionModel::new(Architecture::default(), Device::Cpu);
    let color = Tensor::zeros([1, 3, 64, 96], (Kind::Float, Device::Cpu));
    let err = model
        .nets
        .depth
        .forward_t(
            &DepthInput {
                color: &color,
                pdr: None,
                lidar_div100: None,
            },
            false,
        )
        .unwrap_err()
        .to_string();
    assert!(err.contains("needs the PDR"), "{err}");
    let bad = Tensor::zeros([1, 3, 60, 96], (Kind::Float, Device::Cpu));
    let pdr = Tensor::zeros([1, 2, 60, 96], (Kind::Float, Device::Cpu));
    let err = model
        .nets
        .depth
        .forward_t(
            &DepthInput {
                color: &bad,
                pdr: Some(&pdr),
                lidar_div100: None,
            },
            false,
        )
        .unwrap_err()
        .to_string();
    assert!(err.contains("multiple of 32"), "{err}");
}
