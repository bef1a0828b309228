//! GDC on libtorch tensors (CPU libtorch here; `FUSIONDEPTH_DEVICE=cuda` runs the same checks on
//! a GPU) against the CPU solver and the official Pseudo-LiDAR++ outputs of the GDC fixtures.

#[path = "../../gdc/benches/common/mod.rs"]
mod common;

use fd_gdc::{build_graph, correct, correct_subsampled, GdcCalib, GdcOutput, GdcParams, GdcStatus};
use fd_gdc_torch::{correct_on_device, neighbors_on_device, DeviceGdcError, KnnSearch};
use fd_geom::{DepthMap, ImageSize};
use fd_testutil::{fixture_dir, read_npy};
use std::path::Path;
use tch::Device;

fn device() -> Device {
    match std::env::var("FUSIONDEPTH_DEVICE") {
        Ok(spec) => fd_nn::parse_device(&spec).expect("FUSIONDEPTH_DEVICE"),
        Err(_) => Device::Cpu,
    }
}

struct Frame {
    res: &'static str,
    pred: DepthMap,
    lidar: DepthMap,
    calib: GdcCalib,
    dir: std::path::PathBuf,
}

impl Frame {
    fn npy(&self, stem: &str) -> Vec<f64> {
        read_npy(&self.dir.join(format!("{stem}_{}.npy", self.res))).data
    }
}

fn frame(dir: &Path, res: &'static str) -> Frame {
    let pred = read_npy(&dir.join(format!("pred_depth_{res}.npy")));
    let size = ImageSize::new(pred.shape[1], pred.shape[0]);
    // −1 marks "no return" in the fixtures, ≤ 0 in our maps.
    let lidar: Vec<f32> = read_npy(&dir.join(format!("lidar4_depth_{res}.npy")))
        .f32()
        .into_iter()
        .map(|v| v.max(0.0))
        .collect();
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("meta.json")).expect("meta.json"))
            .expect("meta.json parses");
    let p: [[f64; 4]; 3] = serde_json::from_value(meta[res]["P"].clone()).expect("P");
    Frame {
        dir: dir.to_path_buf(),
        res,
        pred: DepthMap::from_vec(size, pred.f32()).expect("pred"),
        lidar: DepthMap::from_vec(size, lidar).expect("lidar"),
        calib: GdcCalib::from_p_rect(&p).expect("calibration"),
    }
}

/// Max and mean |a − b| over the corrected (free) pixels of `a`; `b` may mark "no value" −1.
fn corrected_diff(a: &GdcOutput, b: &[f64]) -> (f64, f64) {
    let free = a.masks.free_pixels();
    let d: Vec<f64> = free
        .iter()
        .map(|&px| {
            let px = px as usize;
            (f64::from(a.depth_m.as_slice()[px]) - b[px].max(0.0)).abs()
        })
        .collect();
    let max = d.iter().fold(0.0f64, |m, &v| m.max(v));
    (max, d.iter().sum::<f64>() / d.len().max(1) as f64)
}

fn as_f64(o: &GdcOutput) -> Vec<f64> {
    o.depth_m.as_slice().iter().map(|&v| f64::from(v)).collect()
}

/// The neighbour sets equal the CPU search's for the default windows and for windows so small
/// that most queries must take the full search.
#[test]
fn neighbour_sets_equal_the_cpu_search() {
    let Some(dir) = fixture_dir("gdc") else {
        return;
    };
    let f = frame(&dir, "192x640");
    let params = GdcParams::fusiondepth_beams();
    let cpu = build_graph(&f.pred, &f.lidar, &f.calib, &params, None).expect("cpu graph");
    // One 3×7 window: too small for most balls, and one smaller than k + 1 pixels (skipped).
    let tiny = KnnSearch {
        windows: vec![[1, 3], [0, 2]],
        ..KnnSearch::default()
    };
    for (name, search) in [("default", KnnSearch::default()), ("tiny", tiny)] {
        let (graph, stats) = neighbors_on_device(
            device(),
            &f.pred,
            &f.lidar,
            &f.calib,
            &params,
            None,
            &search,
        )
        .expect("device graph");
        eprintln!(
            "{name} windows: {} of {} queries took the full search",
            stats.full_search_queries,
            graph.n_points()
        );
        assert_eq!(graph.point_pixels, cpu.point_pixels);
        let k = cpu.k;
        let dist2 = |i: usize, j: u32| {
            let lift = |p: usize| {
                let px = cpu.point_pixels[p] as usize;
                f.calib.lift(px / 640, px % 640, cpu.depths_m[p])
            };
            let (a, b) = (lift(i), lift(j as usize));
            (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
        };
        for i in 0..cpu.n_points() {
            let ours = &graph.neighbors[i * k..(i + 1) * k];
            assert!(
                ours.windows(2).all(|w| dist2(i, w[0]) <= dist2(i, w[1])),
                "{name}: row {i} not nearest first"
            );
            let (mut a, mut b) = (ours.to_vec(), cpu.neighbors[i * k..(i + 1) * k].to_vec());
            a.sort_unstable();
            b.sort_unstable();
            assert_eq!(a, b, "{name}: neighbour set of point {i}");
        }
        if name == "tiny" {
            assert!(
                stats.full_search_queries > graph.n_points() / 2,
                "tiny windows should send most queries to the full search"
            );
        }
    }
}

/// Both parameter sets at both fixture resolutions: within the fixture tolerances of the CPU
/// solver and of Pseudo-LiDAR++ (max 0.15 m; mean 2 mm at equal iteration counts, since one CG
/// iteration moves the corrected pixels by 2.5–4 mm on average).
#[test]
fn corrections_match_the_cpu_solver_and_the_official_outputs() {
    let Some(dir) = fixture_dir("gdc") else {
        return;
    };
    for res in ["192x640", "352x1216"] {
        let f = frame(&dir, res);
        let mask: Vec<bool> = f
            .npy("subsample_mask_plpp_batch")
            .into_iter()
            .map(|v| v != 0.0)
            .collect();
        for (name, params, subsample) in [
            ("fusiondepth", GdcParams::fusiondepth_beams(), None),
            ("plpp_batch", GdcParams::plpp_batch(), Some(&mask[..])),
        ] {
            let cpu = |params: &GdcParams| {
                match subsample {
                    None => correct(&f.pred, &f.lidar, &f.calib, params),
                    Some(m) => correct_subsampled(&f.pred, &f.lidar, &f.calib, params, m),
                }
                .expect("cpu gdc")
            };
            let on_device = |params: &GdcParams| {
                correct_on_device(
                    device(),
                    &f.pred,
                    &f.lidar,
                    &f.calib,
                    params,
                    subsample,
                    &KnnSearch::default(),
                )
                .expect("device gdc")
            };
            let reference = cpu(&params);
            let (out, stats) = on_device(&params);
            assert_eq!(out.status, GdcStatus::Corrected);
            assert_eq!(out.masks.free, reference.masks.free);
            let official = f.npy(&format!("gdc_out_{name}"));
            let (max_cpu, mean_cpu) = corrected_diff(&out, &as_f64(&reference));
            let (max_off, mean_off) = corrected_diff(&out, &official);
            eprintln!(
                "{} {name}: device {} iterations, CPU {}; {} full-search queries, in-degree ≤ {}; \
                 vs CPU max {max_cpu:.2e} mean {mean_cpu:.2e} m; vs official max {max_off:.2e} \
                 mean {mean_off:.2e} m; timings {:?}",
                f.res,
                out.cg.iterations,
                reference.cg.iterations,
                stats.full_search_queries,
                stats.max_in_degree,
                out.timings
            );
            assert!(out.cg.converged);
            assert!(out.cg.iterations.abs_diff(reference.cg.iterations) <= 1);
            assert!(max_cpu <= 0.15 && max_off <= 0.15, "{} {name}", f.res);
            assert!(mean_off <= 5e-3, "{} {name}", f.res);
            if out.cg.iterations == reference.cg.iterations {
                assert!(mean_cpu <= 2e-3, "{} {name}: mean {mean_cpu}", f.res);
            } else {
                let fixed = GdcParams {
                    recon_tol: 0.0,
                    max_iters: Some(reference.cg.iterations),
                    ..params.clone()
                };
                let (max, mean) = corrected_diff(&on_device(&fixed).0, &as_f64(&cpu(&fixed)));
                assert!(
                    max <= 0.15 && mean <= 2e-3,
                    "{} {name}: {max} {mean}",
                    f.res
                );
            }
        }
    }
}

#[test]
fn runs_repeat_and_nothing_to_solve_and_bad_input_are_reported() {
    let Some(dir) = fixture_dir("gdc") else {
        return;
    };
    let f = frame(&dir, "192x640");
    let params = GdcParams::fusiondepth_beams();
    let run = |lidar: &DepthMap, mask: Option<&[bool]>| {
        correct_on_device(
            device(),
            &f.pred,
            lidar,
            &f.calib,
            &params,
            mask,
            &KnnSearch::default(),
        )
    };
    // No atomics anywhere: two runs give the same bits (on a GPU too, under gpu-check.sh).
    let (first, _) = run(&f.lidar, None).expect("device gdc");
    let (second, _) = run(&f.lidar, None).expect("device gdc");
    let bits =
        |o: &GdcOutput| -> Vec<u32> { o.depth_m.as_slice().iter().map(|v| v.to_bits()).collect() };
    assert!(bits(&first) == bits(&second), "two runs differ");

    let (out, _) = run(&DepthMap::zeros(f.pred.size()), None).expect("no anchors is not an error");
    assert_eq!(out.status, GdcStatus::NoAnchors);
    assert_eq!(out.depth_m.as_slice(), f.pred.as_slice());

    let err = run(&DepthMap::zeros(ImageSize::new(10, 10)), None).unwrap_err();
    assert!(matches!(err, DeviceGdcError::Gdc(_)), "{err}");
    assert!(err.to_string().contains("LiDAR"), "{err}");

    let mask = vec![true; f.pred.size().area()];
    let err = run(&f.lidar, Some(&mask)).unwrap_err();
    assert!(err.to_string().contains("subsample"), "{err}");
}

/// Issue 11's accuracy rule for a new solver: on 8 frames of a synthetic drive at 375×1242 with
/// 60 of 64 beams held out, AbsRel and RMSE against the held-out points within 0.5 % of the
/// reference solver's.
#[test]
fn held_out_accuracy_equals_the_reference_solver() {
    let params = GdcParams::fusiondepth_beams();
    let reference_params = GdcParams {
        solver: fd_gdc::GdcSolver::Reference,
        ..params.clone()
    };
    let (mut ours, mut theirs) = ([0.0f64; 2], [0.0f64; 2]);
    for index in 0..8 {
        let f = common::drive_frame(index);
        let truth = f.held_out.as_ref().expect("held-out beams");
        let reference = correct(&f.pred, &f.lidar, &f.calib, &reference_params).expect("cpu");
        let (out, _) = correct_on_device(
            device(),
            &f.pred,
            &f.lidar,
            &f.calib,
            &params,
            None,
            &KnnSearch::default(),
        )
        .expect("device gdc");
        let band = &reference.masks.free;
        let (a, b) = (
            common::held_out_scores(&out.depth_m, truth, band),
            common::held_out_scores(&reference.depth_m, truth, band),
        );
        eprintln!(
            "[{}] AbsRel / RMSE device {:.5} / {:.4} m ({} iters), reference {:.5} / {:.4} m ({} iters)",
            f.label, a.0, a.1, out.cg.iterations, b.0, b.1, reference.cg.iterations
        );
        ours = [ours[0] + a.0, ours[1] + a.1];
        theirs = [theirs[0] + b.0, theirs[1] + b.1];
    }
    for m in 0..2 {
        let rel = (ours[m] - theirs[m]).abs() / theirs[m];
        assert!(
            rel <= 5e-3,
            "metric {m}: device {} vs reference {}",
            ours[m] / 8.0,
            theirs[m] / 8.0
        );
    }
}
