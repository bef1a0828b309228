//! Parity with the official evaluation loops on the fixtures of
//! `shared/fixtures/reference/README.md` §8 (tolerances from §9: metrics 1e‑5 relative, δ counts
//! and pixel counts exact).

use std::collections::HashMap;
use std::path::Path;

use fd_geom::{DepthMap, ImageSize};
use fd_metrics::{
    completion_metrics, eigen_metrics, eigen_metrics_from_disparity, resize_bilinear_cv2,
    CompletionConfig, Crop, EigenConfig, MetricSet, Scaling,
};
use fd_testutil::{assert_close_rel, fixture_dir, read_safetensors, Array};
use serde_json::Value;

const EIGEN_SIZE: ImageSize = ImageSize::new(1242, 375);
const COMPLETION_SIZE: ImageSize = ImageSize::new(1216, 352);
const METRIC_REL_TOL: f64 = 1e-5;

struct Fixtures {
    tensors: HashMap<String, Array>,
    results: Value,
}

fn load() -> Option<Fixtures> {
    let dir = fixture_dir("reference")?;
    let tensors = read_safetensors(&dir.join("pre_and_eval_fixtures.safetensors"));
    let results = read_json(&dir.join("pre_and_eval_results.json"));
    Some(Fixtures { tensors, results })
}

fn read_json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

impl Fixtures {
    fn get(&self, key: &str) -> &Array {
        self.tensors
            .get(key)
            .unwrap_or_else(|| panic!("fixture tensor {key} missing"))
    }

    /// Dense map from COO `prefix.idx` and `values`, `fill` elsewhere.
    fn dense(&self, idx_key: &str, values: &[f32], size: ImageSize, fill: f32) -> DepthMap {
        let idx = self.get(idx_key).i64();
        assert_eq!(idx.len(), values.len(), "{idx_key}: COO length mismatch");
        let mut data = vec![fill; size.area()];
        for (&i, &v) in idx.iter().zip(values) {
            data[i as usize] = v;
        }
        DepthMap::from_vec(size, data).unwrap()
    }

    fn eigen_gt(&self) -> DepthMap {
        let val = self.get("eigen.gt.val_f32").f32();
        self.dense("eigen.gt.idx", &val, EIGEN_SIZE, 0.0)
    }

    fn pred_disp_192(&self) -> DepthMap {
        let a = self.get("eigen.pred_disp_192x640_f16exact");
        assert_eq!(a.shape, vec![192, 640]);
        DepthMap::from_vec(ImageSize::new(640, 192), a.f32()).unwrap()
    }

    fn pred_disp_direct(&self) -> DepthMap {
        // Any positive value off the GT pixels: only masked pixels are read.
        let val = self.get("eigen.pred_disp_375x1242_at_gt").f32();
        self.dense("eigen.gt.idx", &val, EIGEN_SIZE, 1.0)
    }

    fn case(&self, section: &str, case: &str) -> (usize, Vec<f64>, Option<f64>) {
        let c = &self.results[section][case];
        let n = c["n"].as_u64().expect("n") as usize;
        let metrics = c["metrics"]
            .as_array()
            .expect("metrics")
            .iter()
            .map(|v| v.as_f64().expect("metric"))
            .collect();
        let ratio = c["ratio"]
            .as_array()
            .expect("ratio")
            .first()
            .map(|v| v.as_f64().unwrap());
        (n, metrics, ratio)
    }
}

fn check_metrics<M: MetricSet>(
    what: &str,
    eval: &fd_metrics::ImageEval<M>,
    expected: &(usize, Vec<f64>, Option<f64>),
    exact_fractions: &[&str],
) {
    let (n, metrics, ratio) = expected;
    assert_eq!(eval.n, *n, "{what}: pixel count");
    match ratio {
        // The ratio is a quotient of two f32 medians: exact when the medians are.
        Some(r) => assert_eq!(eval.ratio as f64, *r, "{what}: ratio"),
        None => assert_eq!(eval.ratio, 1.0, "{what}: ratio without scaling"),
    }
    for ((name, got), want) in M::NAMES.iter().zip(eval.metrics.values()).zip(metrics) {
        if exact_fractions.contains(name) {
            // δ's are count / n: the counts must agree exactly.
            let got_count = (got * *n as f64).round();
            let want_count = (want * *n as f64).round();
            assert_eq!(got_count, want_count, "{what}: {name} count");
            assert_eq!(got, *want, "{what}: {name}");
        } else {
            assert_close_rel(got, *want, METRIC_REL_TOL, &format!("{what}: {name}"));
        }
        eprintln!(
            "{what}: {name} ours {got:.9e} official {want:.9e} rel {:.2e}",
            (got - want).abs() / want.abs().max(1e-30)
        );
    }
}

const DELTAS: &[&str] = &["a1", "a2", "a3"];

#[test]
fn garg_crop_matches_the_official_indices() {
    let Some(fx) = load() else { return };
    let want: Vec<usize> = fx.results["eigen"]["garg_crop_rows_cols"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    assert_eq!(Crop::garg(EIGEN_SIZE).as_array().to_vec(), want);
    assert_eq!(Crop::garg(EIGEN_SIZE).as_array(), [153, 371, 44, 1197]);
}

#[test]
fn cv2_resize_matches_the_official_375x1242_disparity() {
    let Some(fx) = load() else { return };
    let resized = resize_bilinear_cv2(&fx.pred_disp_192(), EIGEN_SIZE).unwrap();
    let overrides: Vec<usize> = fx.results["eigen_direct_pred_disp_overrides"]
        .as_array()
        .unwrap()
        .iter()
        .map(|rc| {
            let r = rc[0].as_u64().unwrap() as usize;
            let c = rc[1].as_u64().unwrap() as usize;
            r * EIGEN_SIZE.width + c
        })
        .collect();
    let idx = fx.get("eigen.gt.idx").i64();
    let want = fx.get("eigen.pred_disp_375x1242_at_gt").f32();
    let (mut differing, mut worst_rel) = (0usize, 0.0f64);
    for (&i, &w) in idx.iter().zip(&want) {
        let i = i as usize;
        if overrides.contains(&i) {
            continue;
        }
        let got = resized.as_slice()[i];
        if got != w {
            differing += 1;
            worst_rel = worst_rel.max(((got - w) as f64 / w as f64).abs());
        }
    }
    eprintln!(
        "cv2 resize: {differing} of {} GT pixels differ, worst rel {worst_rel:e}",
        idx.len()
    );
    assert!(
        worst_rel <= 1e-6,
        "cv2 resize off by {worst_rel:e} relative"
    );
}

#[test]
fn eigen_cv2_path_matches_official() {
    let Some(fx) = load() else { return };
    let gt = fx.eigen_gt();
    let disp = fx.pred_disp_192();
    for (case, scaling) in [
        ("median_scaling_on", Scaling::MedianGt),
        ("median_scaling_off", Scaling::None),
    ] {
        let cfg = EigenConfig {
            scaling,
            ..Default::default()
        };
        let eval = eigen_metrics_from_disparity(&disp, &gt, None, &cfg).unwrap();
        check_metrics(
            &format!("eigen cv2 {case}"),
            &eval,
            &fx.case("eigen", case),
            DELTAS,
        );
    }
}

#[test]
fn eigen_direct_path_with_overrides_matches_official() {
    let Some(fx) = load() else { return };
    let gt = fx.eigen_gt();
    let direct = fx.pred_disp_direct();
    let depth = fd_metrics::depth_from_disparity(&direct, direct.size(), 1.0).unwrap();
    for (case, scaling) in [
        (
            "direct_375x1242_with_overrides_median_scaling_on",
            Scaling::MedianGt,
        ),
        (
            "direct_375x1242_with_overrides_median_scaling_off",
            Scaling::None,
        ),
    ] {
        let cfg = EigenConfig {
            scaling,
            ..Default::default()
        };
        let eval = eigen_metrics(&depth, &gt, None, &cfg).unwrap();
        check_metrics(
            &format!("eigen {case}"),
            &eval,
            &fx.case("eigen", case),
            DELTAS,
        );
    }
}

#[test]
fn eigen_injected_boundaries_are_masked_in_f32() {
    let Some(fx) = load() else { return };
    let gt = fx.eigen_gt();
    let crop = Crop::garg(EIGEN_SIZE);
    let injected = fx.results["eigen_injected"].as_array().unwrap();
    for item in injected {
        let (r, c) = (
            item[0].as_u64().unwrap() as usize,
            item[1].as_u64().unwrap() as usize,
        );
        let v = item[2].as_f64().unwrap() as f32;
        assert_eq!(gt.get(r, c), v, "injected value at ({r}, {c})");
        assert!(crop.contains(r, c));
    }
    // Which injected values the official mask keeps: strictly inside (f32(0.001), f32(80)).
    let kept: Vec<f32> = injected
        .iter()
        .map(|i| i[2].as_f64().unwrap() as f32)
        .filter(|&v| v > 1e-3f32 && v < 80.0f32)
        .collect();
    assert_eq!(kept, vec![79.99f32, 79.9999f32]);
    // In f64 the two f32(0.001) values would pass `> 1e-3`: the f32 comparison matters, and the
    // official pixel count (n = 17 356, checked by the metric tests) only comes out with it.
    let f64_extra = injected
        .iter()
        .filter(|i| {
            let v = i[2].as_f64().unwrap() as f32;
            (v as f64) > 1e-3 && v <= 1e-3f32
        })
        .count();
    assert_eq!(f64_extra, 2);
    let eval =
        eigen_metrics_from_disparity(&fx.pred_disp_192(), &gt, None, &EigenConfig::default())
            .unwrap();
    assert_eq!(
        eval.n as u64,
        fx.results["eigen"]["mask_count"].as_u64().unwrap()
    );
}

#[test]
fn completion_matches_official() {
    let Some(fx) = load() else { return };
    let gt_val = fx.get("completion.gt.val_f32").f32();
    let gt = fx.dense("completion.gt.idx", &gt_val, COMPLETION_SIZE, 0.0);
    let pred_val = fx.get("completion.pred_depth_at_gt").f32();
    let pred = fx.dense("completion.gt.idx", &pred_val, COMPLETION_SIZE, 1.0);
    for (case, median_scaling) in [("median_scaling_on", true), ("median_scaling_off", false)] {
        let cfg = CompletionConfig {
            median_scaling,
            ..Default::default()
        };
        let eval = completion_metrics(&pred, &gt, &cfg).unwrap();
        check_metrics(
            &format!("completion {case}"),
            &eval,
            &fx.case("completion", case),
            &[],
        );
    }
    assert_eq!(
        completion_metrics(&pred, &gt, &CompletionConfig::default())
            .unwrap()
            .n as u64,
        fx.results["completion"]["mask_count"].as_u64().unwrap()
    );
    // The injected f32(0.1) pixels are excluded by `gt > 0.1` in f32 (they pass in f64), 85 m is in.
    for item in fx.results["completion_injected"].as_array().unwrap() {
        let (r, c) = (
            item[0].as_u64().unwrap() as usize,
            item[1].as_u64().unwrap() as usize,
        );
        let v = item[2].as_f64().unwrap() as f32;
        assert_eq!(gt.get(r, c), v);
        assert_eq!(v > 0.1f32, v == 85.0, "injected {v}");
    }
}
