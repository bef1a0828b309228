//! Eval-mode parity with the official PyTorch code (shared/fixtures/reference, README §5):
//! encoder features, fused and image-only disparities, poses, refine maps and outputs.
//!
//! Float tolerances are derived on the machine running the test: every output is computed once
//! more in float64 and, on the CPU, in float32 with other kernels (`fd_testutil::spread`), and
//! ours and the reference may differ by `fd_testutil::spread::MARGIN` times the largest
//! float32-vs-float64 spread. Counts, masks and the max-pooled PDR channels
//! are exact.

mod common;

use std::collections::BTreeSet;

use common::*;
use fd_nn::nets::{DepthInput, RefineInput};
use fd_nn::{Architecture, FusionModel};
use fd_testutil::spread::{self, Distance, Values};
use tch::{Device, Kind, Tensor};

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
    let want = eval_outputs(&dir);
    let strides = [4, 4, 2, 1, 1];
    let Some(runs) = spread::f32_runs(
        "encoder_features_and_fused_disparities_match",
        with_kernel_variants(),
        |precision| {
            let model = official_model_in(&dir, precision);
            let x = inputs(&dir, kind_of(precision));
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
            // The refiner's initial depth: the same decoder without PDR features.
            let img_only = tch::no_grad(|| model.nets.depth.decode_image_only(&fwd.image));
            let pdr = fwd.pdr.as_ref().expect("feature fusion has PDR features");
            let mut v = Values::new();
            for (tag, feats) in [("enc_img", &fwd.image), ("enc_pdr", pdr)] {
                for (i, stride) in strides.into_iter().enumerate() {
                    let key = format!("{tag}.f{i}.item0.stride{stride}");
                    put(&mut v, &key, &item0_stride(&feats.f[i], stride));
                    // Per (item, channel) sums of the full maps, both items.
                    let chsum = feats.f[i].to_kind(Kind::Double).sum_dim_intlist(
                        &[2i64, 3][..],
                        false,
                        Kind::Double,
                    );
                    put(&mut v, &format!("{tag}.f{i}.chsum_f64"), &chsum);
                }
            }
            for s in 0..4 {
                put(&mut v, &format!("disp_fused.s{s}"), &fwd.out.disp[s]);
                // Scale 0 is stored for both items, the others for item 0.
                let key = format!("disp_img_only.s{s}");
                let n = want[&key].shape[0] as i64;
                put(&mut v, &key, &img_only.disp[s].narrow(0, 0, n));
            }
            v
        },
    ) else {
        return;
    };
    for tag in ["enc_img", "enc_pdr"] {
        for (i, stride) in strides.into_iter().enumerate() {
            for key in [
                format!("{tag}.f{i}.item0.stride{stride}"),
                format!("{tag}.f{i}.chsum_f64"),
            ] {
                check_array(&runs, &key, Distance::MaxRel, &want[&key]);
            }
        }
    }
    for s in 0..4 {
        for key in [format!("disp_fused.s{s}"), format!("disp_img_only.s{s}")] {
            check_array(&runs, &key, Distance::MaxRel, &want[&key]);
        }
    }
}

/// The columns of flattened 4×4 transforms holding the translation (rows 0..3, column 3).
fn translation_column(v: &[f64]) -> Vec<f64> {
    (0..v.len())
        .filter(|i| i % 4 == 3 && (i / 4) % 4 != 3)
        .map(|i| v[i])
        .collect()
}

#[test]
fn poses_and_transforms_match() {
    let Some(dir) = fixture() else { return };
    let want = eval_outputs(&dir);
    let Some(runs) = spread::f32_runs(
        "poses_and_transforms_match",
        with_kernel_variants(),
        |precision| {
            let model = official_model_in(&dir, precision);
            let x = inputs(&dir, kind_of(precision));
            let pose = model.nets.pose.as_ref().expect("pose net");
            let [prev, cur, next] = &x.color;
            let [pp, pc, pn] = &x.pdr;
            let mut v = Values::new();
            // Encoder inputs: pairs in temporal order.
            for (tag, rgb, pdr) in [("m1", [prev, cur], [pp, pc]), ("p1", [cur, next], [pc, pn])] {
                let f_rgb = tch::no_grad(|| {
                    pose.rgb_encoder.forward_t(&Tensor::cat(&rgb, 1), false).f[4].narrow(0, 0, 1)
                });
                let f_pdr = tch::no_grad(|| {
                    pose.pdr_encoder
                        .as_ref()
                        .expect("PDR pose encoder")
                        .forward_t(&Tensor::cat(&pdr, 1), false)
                        .f[4]
                        .narrow(0, 0, 1)
                });
                put(&mut v, &format!("pose_encoder.f4.{tag}.item0"), &f_rgb);
                put(&mut v, &format!("beam_encoder_pose.f4.{tag}.item0"), &f_pdr);
            }
            let poses =
                tch::no_grad(|| pose.predict_t([prev, cur, next], Some([pp, pc, pn]), false));
            for (tag, p) in [("m1", &poses.prev), ("p1", &poses.next)] {
                put(&mut v, &format!("pose.axisangle.{tag}"), &p.axisangle);
                put(&mut v, &format!("pose.translation.{tag}"), &p.translation);
                let key = format!("pose.cam_T_cam.{tag}");
                put(&mut v, &key, &p.src_from_cur);
                let column = translation_column(&values(&p.src_from_cur));
                v.insert(format!("{key} translation column"), column);
            }
            v
        },
    ) else {
        return;
    };
    for tag in ["m1", "p1"] {
        for key in [
            format!("pose_encoder.f4.{tag}.item0"),
            format!("beam_encoder_pose.f4.{tag}.item0"),
            format!("pose.axisangle.{tag}"),
            format!("pose.translation.{tag}"),
            format!("pose.cam_T_cam.{tag}"),
        ] {
            check_array(&runs, &key, Distance::MaxRel, &want[&key]);
        }
        // Rotation entries are O(1), translations O(1e-3): the translation column on its own
        // scale too.
        let key = format!("pose.cam_T_cam.{tag}");
        runs.check(
            &format!("{key} translation column"),
            Distance::MaxRel,
            &translation_column(&want[&key].data),
        );
    }
}

#[test]
fn refine_maps_and_outputs_match() {
    let Some(dir) = fixture() else { return };
    let want = eval_outputs(&dir);
    let scalars: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("net_scalars.json")).unwrap()).unwrap();
    let want_count = scalars["refine_crop_count_pooled"].as_i64().unwrap();
    let Some(runs) = spread::f32_runs(
        "refine_maps_and_outputs_match",
        with_kernel_variants(),
        |precision| {
            let model = official_model_in(&dir, precision);
            let x = inputs(&dir, kind_of(precision));
            let fwd = tch::no_grad(|| {
                model.nets.refine_t(&RefineInput {
                    color: &x.color[1],
                    pdr: &x.pdr[1],
                    lidar_div100: &x.lidar_div100,
                    inv_k: &x.inv_k,
                    window: fd_nn::refine::RatioWindow::GARG_192X640,
                })
            })
            .unwrap();
            // A count of sparse pixels in the crop: exact in either precision.
            assert_eq!(fwd.maps.lidar_count, want_count, "{precision:?}");
            let mut v = Values::new();
            for s in 0..4 {
                v.insert(
                    format!("refine ratio s{s}"),
                    vec![f64::from(fwd.maps.lidar_ratio[s])],
                );
                let ch0to3 = fwd.maps.maps[s].narrow(0, 0, 1).narrow(1, 0, 4);
                put(&mut v, &format!("refine_in.s{s}.ch0to3.item0"), &ch0to3);
                // Channels 4..5 are the frame-0 PDR max-pooled s times (README §5), exactly.
                let pdr_s = fd_nn::layers::max_pool2x_times(&x.pdr[1], s);
                assert!(
                    fwd.maps.maps[s].narrow(1, 4, 2).equal(&pdr_s),
                    "refine map s{s} PDR channels ({precision:?})"
                );
                put(&mut v, &format!("refine_out.s{s}"), &fwd.out.disp[s]);
            }
            v
        },
    ) else {
        return;
    };
    for s in 0..4 {
        let want_ratio = scalars["refine_ratio_pooled_per_scale"][s]
            .as_f64()
            .unwrap();
        runs.check(
            &format!("refine ratio s{s}"),
            Distance::MaxRel,
            &[want_ratio],
        );
        for key in [
            format!("refine_in.s{s}.ch0to3.item0"),
            format!("refine_out.s{s}"),
        ] {
            check_array(&runs, &key, Distance::MaxRel, &want[&key]);
        }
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
