//! Parity with the Pseudo-LiDAR++ `GDC()` outputs in `shared/fixtures/gdc/` (README there: the
//! inputs, the parameter sets, and the suggested tolerances used below).

use fd_gdc::{
    build_graph, correct, correct_subsampled, GdcCalib, GdcOutput, GdcParams, GdcSolver, GdcStatus,
};
use fd_geom::{DepthMap, ImageSize};
use fd_testutil::{fixture_dir, read_npy};
use std::path::{Path, PathBuf};

/// One fixture resolution: inputs and calibration.
struct Frame {
    dir: PathBuf,
    res: &'static str,
    pred: DepthMap,
    lidar: DepthMap,
    calib: GdcCalib,
}

impl Frame {
    fn load(dir: &Path, res: &'static str) -> Self {
        let pred = read_npy(&dir.join(format!("pred_depth_{res}.npy")));
        let lidar = read_npy(&dir.join(format!("lidar4_depth_{res}.npy")));
        let size = ImageSize::new(pred.shape[1], pred.shape[0]);
        // The fixtures mark "no return" with −1; our maps use ≤ 0 (0 by convention).
        let lidar: Vec<f32> = lidar.f32().into_iter().map(|v| v.max(0.0)).collect();
        let meta: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join("meta.json")).expect("meta.json"),
        )
        .expect("meta.json parses");
        let p: Vec<Vec<f64>> = serde_json::from_value(meta[res]["P"].clone()).expect("P");
        let p = [
            [p[0][0], p[0][1], p[0][2], p[0][3]],
            [p[1][0], p[1][1], p[1][2], p[1][3]],
            [p[2][0], p[2][1], p[2][2], p[2][3]],
        ];
        let calib = GdcCalib::from_p_rect(&p).expect("calibration");
        for key in ["f_u", "f_v", "c_u", "c_v", "b_x", "b_y"] {
            let ours = match key {
                "f_u" => calib.f_u,
                "f_v" => calib.f_v,
                "c_u" => calib.c_u,
                "c_v" => calib.c_v,
                "b_x" => calib.b_x,
                _ => calib.b_y,
            };
            let theirs = meta[res][key].as_f64().expect("calib value");
            assert!(
                (ours - theirs).abs() <= 1e-12 * theirs.abs().max(1.0),
                "{res} {key}"
            );
        }
        Self {
            dir: dir.to_path_buf(),
            res,
            pred: DepthMap::from_vec(size, pred.f32()).expect("pred"),
            lidar: DepthMap::from_vec(size, lidar).expect("lidar"),
            calib,
        }
    }

    fn npy(&self, stem: &str) -> Vec<f64> {
        read_npy(&self.dir.join(format!("{stem}_{}.npy", self.res))).data
    }

    fn bool_npy(&self, stem: &str) -> Vec<bool> {
        self.npy(stem).into_iter().map(|v| v != 0.0).collect()
    }
}

fn frames() -> Option<Vec<Frame>> {
    let dir = fixture_dir("gdc")?;
    Some(vec![
        Frame::load(&dir, "192x640"),
        Frame::load(&dir, "352x1216"),
    ])
}

/// Max and mean |ours − reference| over all pixels, and over pixels where either differs.
struct Diff {
    max: f64,
    mean_all: f64,
    changed: usize,
}

fn diff(ours: &DepthMap, reference: &[f64], no_value_is_minus_one: bool) -> Diff {
    let mut max = 0.0f64;
    let mut sum = 0.0;
    let mut changed = 0;
    for (&a, &b) in ours.as_slice().iter().zip(reference) {
        let b = if no_value_is_minus_one && b == -1.0 {
            0.0
        } else {
            b
        };
        let d = (f64::from(a) - b).abs();
        assert!(d.is_finite(), "non-finite output");
        max = max.max(d);
        sum += d;
        changed += usize::from(d > 0.0);
    }
    Diff {
        max,
        mean_all: sum / reference.len() as f64,
        changed,
    }
}

fn report(what: &str, out: &GdcOutput, d: &Diff) {
    eprintln!(
        "{what}: {} iterations (rel. residual {:.3e}), max |diff| {:.4e} m, mean {:.3e} m, {} px differ; \
         timings {:?}",
        out.cg.iterations,
        out.cg.relative_residual(),
        d.max,
        d.mean_all,
        d.changed,
        out.timings
    );
}

#[test]
fn masks_match_exactly() {
    let Some(frames) = frames() else { return };
    let params = GdcParams::fusiondepth_beams();
    for f in &frames {
        let g = build_graph(&f.pred, &f.lidar, &f.calib, &params, None).expect("graph");
        assert_eq!(
            g.masks.free,
            f.bool_npy("pred_mask_fusiondepth"),
            "{} free",
            f.res
        );
        assert_eq!(
            g.masks.anchor,
            f.bool_npy("gt_mask_fusiondepth"),
            "{} anchors",
            f.res
        );
    }
    // Counts quoted in the fixture README: 18 236 / 800 and 68 837 / 810.
    let g = build_graph(
        &frames[0].pred,
        &frames[0].lidar,
        &frames[0].calib,
        &params,
        None,
    )
    .unwrap();
    assert_eq!(
        (g.masks.free_count(), g.masks.anchor_count()),
        (18_236, 800)
    );
}

#[test]
fn neighbour_sets_and_weights_match() {
    let Some(frames) = frames() else { return };
    let f = &frames[0];
    let g = build_graph(
        &f.pred,
        &f.lidar,
        &f.calib,
        &GdcParams::fusiondepth_beams(),
        None,
    )
    .unwrap();
    let knn = f.npy("knn_neighbors_fusiondepth");
    let lle = f.npy("lle_weights_fusiondepth");
    let k = g.k;
    assert_eq!(knn.len(), g.n_points() * k);
    assert_eq!(g.degenerate_rows, 0);
    let weights = &g.weights;
    let mut worst_w = 0.0f64;
    for i in 0..g.n_points() {
        let ours = &g.neighbors[i * k..(i + 1) * k];
        let theirs: Vec<u32> = knn[i * k..(i + 1) * k].iter().map(|&v| v as u32).collect();
        let mut a = ours.to_vec();
        let mut b = theirs.clone();
        a.sort_unstable();
        b.sort_unstable();
        assert_eq!(a, b, "neighbour set of point {i}");
        // Weights compared per neighbour, so the order among equal distances cannot matter.
        for (slot, &j) in theirs.iter().enumerate() {
            let pos = ours.iter().position(|&o| o == j).expect("same set");
            worst_w = worst_w.max((weights[i * k + pos] - lle[i * k + slot]).abs());
        }
    }
    eprintln!("max |weight diff| {worst_w:e}");
    assert!(worst_w <= 1e-9, "max |weight diff| {worst_w:e}");
}

#[test]
fn thirty_iterations_match_tightly() {
    let Some(frames) = frames() else { return };
    let f = &frames[0];
    let params = reference(GdcParams {
        max_iters: Some(30),
        ..GdcParams::fusiondepth_beams()
    });
    let out = correct(&f.pred, &f.lidar, &f.calib, &params).unwrap();
    let d = diff(
        &out.depth_m,
        &f.npy("gdc_out_fusiondepth_fixed30iters"),
        false,
    );
    report("fixed 30", &out, &d);
    assert_eq!(out.cg.iterations, 30);
    assert!(d.max <= 1e-4, "max |diff| {} m", d.max);
}

/// `params` with the reference solver, which these parity tests were written against.
fn reference(params: GdcParams) -> GdcParams {
    GdcParams {
        solver: GdcSolver::Reference,
        ..params
    }
}

/// Max and mean |ours − official| over the pixels GDC corrected (the free pixels).
fn corrected_diff(out: &GdcOutput, official: &[f64]) -> (f64, f64) {
    let free = out.masks.free_pixels();
    let diffs: Vec<f64> = free
        .iter()
        .map(|&px| (f64::from(out.depth_m.as_slice()[px as usize]) - official[px as usize]).abs())
        .collect();
    let max = diffs.iter().fold(0.0f64, |m, &d| m.max(d));
    (max, diffs.iter().sum::<f64>() / diffs.len().max(1) as f64)
}

/// Issue 11's meaning of "the same result" (max |Δ| ≤ 0.15 m and mean |Δ| ≤ 2 mm over the
/// corrected pixels against the official outputs, both parameter sets, both resolutions), for
/// every solver; the fast solver must moreover give the reference solver's bits.
///
/// Where our CG stops one iteration from the official run (FusionDepth settings: 71 against 70
/// at 192x640, 121 against 122 at 352x1216; the README's counts), one iteration moves the
/// corrected pixels by 2.5–4 mm on average, so the 2 mm bound is checked at the official
/// iteration count and the stopped output is held to max 0.15 m and mean 5 mm. The ±1 is the
/// official code's own: unmodified Pseudo-LiDAR++ (SciPy 1.11.4, numpy 1.26, one BLAS thread)
/// run on the machine these tests were written on also stops at 71 and 121 and is 3.97 mm and
/// 2.55 mm (mean over corrected pixels) from these fixtures, made on another machine, while
/// ours is 0.23 mm and 0.003 mm from that run.
#[test]
fn every_solver_gives_the_official_result() {
    let Some(frames) = frames() else { return };
    for (f, fusiondepth_iters) in frames.iter().zip(OFFICIAL_ITERS) {
        let mask = f.bool_npy("subsample_mask_plpp_batch");
        let runs = [
            ("fusiondepth", GdcParams::fusiondepth_beams(), None),
            ("plpp_batch", GdcParams::plpp_batch(), Some(&mask[..])),
        ];
        for (name, params, subsample) in runs {
            let official = f.npy(&format!("gdc_out_{name}"));
            let run = |params: &GdcParams| {
                match subsample {
                    None => correct(&f.pred, &f.lidar, &f.calib, params),
                    Some(m) => correct_subsampled(&f.pred, &f.lidar, &f.calib, params, m),
                }
                .expect("gdc")
            };
            let outputs = GdcSolver::ALL.map(|solver| {
                let out = run(&GdcParams {
                    solver,
                    ..params.clone()
                });
                let (max, mean) = corrected_diff(&out, &official);
                eprintln!(
                    "{} {name} {} solver: {} iterations, over {} corrected pixels max |Δ| {max:.3e} m, \
                     mean |Δ| {mean:.3e} m",
                    f.res,
                    solver.name(),
                    out.cg.iterations,
                    out.masks.free_count()
                );
                (solver, out, max, mean)
            });
            let bits = |o: &GdcOutput| -> Vec<u32> {
                o.depth_m.as_slice().iter().map(|v| v.to_bits()).collect()
            };
            assert!(
                bits(&outputs[0].1) == bits(&outputs[1].1),
                "{} {name}: the fast and reference solvers differ",
                f.res
            );
            let official_iters = if name == "fusiondepth" {
                fusiondepth_iters
            } else {
                outputs[0].1.cg.iterations
            };
            for (solver, out, max, mean) in &outputs {
                let solver = solver.name();
                assert!(*max <= 0.15, "{} {name} {solver}: max |Δ| {max}", f.res);
                if out.cg.iterations == official_iters {
                    assert!(*mean <= 2e-3, "{} {name} {solver}: mean |Δ| {mean}", f.res);
                    continue;
                }
                assert_eq!(
                    out.cg.iterations.abs_diff(official_iters),
                    1,
                    "{} {name}",
                    f.res
                );
                assert!(*mean <= 5e-3, "{} {name} {solver}: mean |Δ| {mean}", f.res);
                let at_official = run(&GdcParams {
                    max_iters: Some(official_iters),
                    recon_tol: 0.0,
                    solver: GdcSolver::from_name(solver).expect("a solver name"),
                    ..params.clone()
                });
                let (max, mean) = corrected_diff(&at_official, &official);
                eprintln!(
                    "{} {name} {solver} solver at the official {official_iters} iterations: max \
                     |Δ| {max:.3e} m, mean |Δ| {mean:.3e} m",
                    f.res
                );
                assert!(max <= 0.15 && mean <= 2e-3, "{} {name} {solver}", f.res);
            }
        }
    }
}

/// Iterations quoted in the fixture README for the official runs, and for `plpp_batch`.
const OFFICIAL_ITERS: [usize; 2] = [70, 122];
const PLPP_ITERS: [usize; 2] = [65, 96];

#[test]
fn official_stopping_rule_matches_within_blas_noise() {
    let Some(frames) = frames() else { return };
    let params = reference(GdcParams::fusiondepth_beams());
    for (f, iters) in frames.iter().zip(OFFICIAL_ITERS) {
        let out = correct(&f.pred, &f.lidar, &f.calib, &params).unwrap();
        assert_eq!(out.status, GdcStatus::Corrected);
        assert!(out.cg.converged);
        let d = diff(&out.depth_m, &f.npy("gdc_out_fusiondepth"), false);
        report(f.res, &out, &d);
        assert!(
            out.cg.iterations.abs_diff(iters) <= 3,
            "{}: {} iterations",
            f.res,
            out.cg.iterations
        );
        assert!(d.max <= 0.15, "{}: max |diff| {}", f.res, d.max);
        assert!(d.mean_all <= 0.01, "{}: mean |diff| {}", f.res, d.mean_all);
    }
}

#[test]
fn plpp_batch_with_the_given_subsample_mask() {
    let Some(frames) = frames() else { return };
    let params = reference(GdcParams::plpp_batch());
    for (f, iters) in frames.iter().zip(PLPP_ITERS) {
        let mask = f.bool_npy("subsample_mask_plpp_batch");
        assert!(correct(&f.pred, &f.lidar, &f.calib, &params).is_err());
        let out = correct_subsampled(&f.pred, &f.lidar, &f.calib, &params, &mask).unwrap();
        let d = diff(&out.depth_m, &f.npy("gdc_out_plpp_batch"), true);
        report(&format!("plpp {}", f.res), &out, &d);
        assert!(
            out.cg.iterations.abs_diff(iters) <= 3,
            "{}: {} iterations",
            f.res,
            out.cg.iterations
        );
        assert!(d.max <= 0.15, "{}: max |diff| {}", f.res, d.max);
        assert!(d.mean_all <= 0.01, "{}: mean |diff| {}", f.res, d.mean_all);
    }
}

fn tight(frame_index: usize) {
    let Some(frames) = frames() else { return };
    let f = &frames[frame_index];
    let params = GdcParams {
        recon_tol: 1e-12,
        ..GdcParams::fusiondepth_beams()
    };
    let out = correct(&f.pred, &f.lidar, &f.calib, &params).unwrap();
    let d = diff(&out.depth_m, &f.npy("gdc_out_fusiondepth_tight"), false);
    report(&format!("tight {}", f.res), &out, &d);
    assert!(out.cg.converged);
    assert!(d.max <= 0.5, "max |diff| {}", d.max);
    assert!(d.mean_all <= 0.01, "mean |diff| {}", d.mean_all);
}

#[test]
fn tight_tolerance_192x640() {
    tight(0);
}

#[test]
#[ignore = "28 000 CG iterations at 352x1216: ~30 s in release, minutes in debug; run with --ignored"]
fn tight_tolerance_352x1216() {
    tight(1);
}

/// Band MAE vs `true_depth` before and after GDC (fixture `tol_sweep.jsonl`, recon_tol 5e-4:
/// 1.2198 → 0.8611 m at 192x640 over considered pixels without LiDAR; `timings.jsonl`: 1.2327 →
/// 0.8671 m over the corrected pixels), and the correction pulls free pixels next to an anchor
/// towards that anchor's LiDAR depth.
#[test]
fn gdc_moves_depth_towards_the_lidar() {
    let Some(frames) = frames() else { return };
    let f = &frames[0];
    let truth = f.npy("true_depth");
    let out = correct(&f.pred, &f.lidar, &f.calib, &GdcParams::fusiondepth_beams()).unwrap();
    let (pred, lidar, corrected) = (
        f.pred.as_slice(),
        f.lidar.as_slice(),
        out.depth_m.as_slice(),
    );

    let mae = |pixels: &dyn Fn(usize) -> bool, map: &[f32]| {
        let (mut sum, mut n) = (0.0, 0usize);
        for (i, &t) in truth.iter().enumerate() {
            if pixels(i) {
                sum += (f64::from(map[i]) - t).abs();
                n += 1;
            }
        }
        sum / n as f64
    };
    let band_without_lidar = |i: usize| out.masks.free[i] && lidar[i] <= 0.0;
    let corrected_px = |i: usize| out.masks.free[i];
    let (band_before, band_after) = (
        mae(&band_without_lidar, pred),
        mae(&band_without_lidar, corrected),
    );
    let (px_before, px_after) = (mae(&corrected_px, pred), mae(&corrected_px, corrected));
    eprintln!("band MAE {band_before:.4} -> {band_after:.4}; corrected px {px_before:.4} -> {px_after:.4}");
    // Same inputs, same pixel sets: the "before" figures must match the fixture exactly.
    assert!(
        (band_before - 1.2198140621185303).abs() < 1e-4,
        "{band_before}"
    );
    assert!((px_before - 1.2327032089233398).abs() < 1e-4, "{px_before}");
    // After: within CG-rounding noise of the reference's 0.8611 / 0.8671.
    assert!(
        (band_after - 0.8610944747924805).abs() < 0.01,
        "{band_after}"
    );
    assert!((px_after - 0.8671319484710693).abs() < 0.01, "{px_after}");

    // Free 4-neighbours of anchors: |depth − that anchor's LiDAR| shrinks.
    let (w, h) = (f.pred.width(), f.pred.height());
    let (mut before, mut after, mut pairs) = (0.0f64, 0.0f64, 0usize);
    for (a, _) in out.masks.anchor.iter().enumerate().filter(|(_, &m)| m) {
        let (r, c) = (a / w, a % w);
        let around = [
            (r.wrapping_sub(1), c),
            (r + 1, c),
            (r, c.wrapping_sub(1)),
            (r, c + 1),
        ];
        for (nr, nc) in around {
            if nr < h && nc < w && out.masks.free[nr * w + nc] {
                let q = nr * w + nc;
                before += f64::from((pred[q] - lidar[a]).abs());
                after += f64::from((corrected[q] - lidar[a]).abs());
                pairs += 1;
            }
        }
    }
    eprintln!(
        "{pairs} anchor-neighbour pairs: mean gap {:.4} -> {:.4}",
        before / pairs as f64,
        after / pairs as f64
    );
    assert!(pairs > 500);
    assert!(
        after < 0.8 * before,
        "anchor-neighbour gap {before} -> {after}"
    );
}
