//! The Python package against the Rust API, bit for bit: `parity_driver.py` runs every
//! `fusiondepth` function on the shared fixtures' inputs and writes the results; this test
//! recomputes each one with the library crates and compares the bits.
//!
//! It needs a Python with `fusiondepth` installed: `$FUSIONDEPTH_PYTHON`, else the project venv
//! `.venv-py` that `scripts/test.sh` creates (it runs this step before `cargo test`). Without one
//! the test is skipped with a message, and fails under `CI`.

use fd_gdc::{GdcCalib, GdcParams};
use fd_geom::lidar_map::{lidar_map, LidarAlignment, LidarMapOptions};
use fd_geom::pdr::{PdrBuilder, PdrMode, PdrWindow};
use fd_geom::projection::{project_velodyne, DepthKind, PixelConvention, ProjectionOptions};
use fd_geom::sparsify::{BeamRows, BeamSampler, BeamSelection};
use fd_geom::{DepthMap, ImageSize, PointCloud};
use fd_kitti::{Calibration, Camera};
use fd_metrics::{CompletionConfig, CropRule, EigenConfig, MetricSet, Scaling};
use fd_testutil::{fixture_dir, read_npy, workspace_root};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The Python interpreter that has `fusiondepth`, or `None` (after saying why) to skip.
fn python() -> Option<PathBuf> {
    let candidate = std::env::var_os("FUSIONDEPTH_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace_root().join(".venv-py/bin/python"));
    let works = Command::new(&candidate)
        .args(["-c", "import fusiondepth"])
        .status()
        .is_ok_and(|s| s.success());
    if works {
        return Some(candidate);
    }
    let msg = format!(
        "no Python with fusiondepth at {} (run scripts/test.sh, or set FUSIONDEPTH_PYTHON)",
        candidate.display()
    );
    if std::env::var_os("CI").is_some() {
        panic!("{msg}; CI must run the Python parity test");
    }
    eprintln!("SKIPPED: {msg}");
    None
}

struct Outputs {
    dir: PathBuf,
}

impl Outputs {
    fn f32(&self, name: &str) -> (Vec<usize>, Vec<f32>) {
        let a = read_npy(&self.dir.join(format!("{name}.npy")));
        (a.shape.clone(), a.f32())
    }

    fn json(&self, name: &str) -> Value {
        let text = std::fs::read_to_string(self.dir.join(name)).expect("driver output");
        serde_json::from_str(&text).expect("driver JSON")
    }

    fn map(&self, name: &str, expected: &DepthMap) {
        let (shape, values) = self.f32(name);
        assert_eq!(
            shape,
            vec![expected.height(), expected.width()],
            "{name}: shape"
        );
        assert_bits(name, &values, expected.as_slice());
    }

    fn cloud(&self, name: &str, expected: &PointCloud) {
        let (shape, values) = self.f32(name);
        assert_eq!(shape, vec![expected.len(), 4], "{name}: shape");
        let flat: Vec<f32> = expected.points.iter().flatten().copied().collect();
        assert_bits(name, &values, &flat);
    }
}

fn assert_bits(what: &str, python: &[f32], rust: &[f32]) {
    assert_eq!(python.len(), rust.len(), "{what}: length");
    let differ = python
        .iter()
        .zip(rust)
        .position(|(a, b)| a.to_bits() != b.to_bits());
    if let Some(i) = differ {
        panic!(
            "{what}: element {i} differs: Python {} vs Rust {}",
            python[i], rust[i]
        );
    }
}

fn matrix_json(v: &Value) -> Vec<Vec<f64>> {
    serde_json::from_value(v.clone()).expect("matrix")
}

fn load_map(path: &Path) -> DepthMap {
    let a = read_npy(path);
    DepthMap::from_vec(ImageSize::new(a.shape[1], a.shape[0]), a.f32()).expect("map")
}

#[test]
fn every_python_function_matches_the_rust_api() {
    let (Some(reference), Some(gdc_dir)) = (fixture_dir("reference"), fixture_dir("gdc")) else {
        return;
    };
    let Some(python) = python() else { return };
    let tmp = tempfile::tempdir().expect("temp dir");
    let driver = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/parity_driver.py");
    let status = Command::new(&python)
        .arg(&driver)
        .arg(tmp.path())
        .arg(&reference)
        .arg(&gdc_dir)
        .status()
        .expect("run the parity driver");
    assert!(status.success(), "parity_driver.py failed: {status}");
    let out = Outputs {
        dir: tmp.path().to_path_buf(),
    };

    // KITTI readers.
    let calib = Calibration::load_dir(&reference).unwrap();
    let c = out.json("calib.json");
    let exact = |key: &str, m: &dyn Fn(usize, usize) -> f64, rows: usize, cols: usize| {
        let py = matrix_json(&c[key]);
        for (r, row) in py.iter().enumerate().take(rows) {
            for (k, &v) in row.iter().enumerate().take(cols) {
                assert_eq!(v.to_bits(), m(r, k).to_bits(), "{key}[{r}][{k}]");
            }
        }
    };
    let cam2 = calib.camera(Camera::Left).unwrap();
    let cam3 = calib.camera(Camera::Right).unwrap();
    exact("P_rect_02", &|r, k| cam2.p_rect[(r, k)], 3, 4);
    exact("P_rect_03", &|r, k| cam3.p_rect[(r, k)], 3, 4);
    exact("R_rect_00", &|r, k| calib.r_rect_00[(r, k)], 3, 3);
    exact("cam0_from_velo", &|r, k| calib.cam0_from_velo[(r, k)], 4, 4);
    let ifv2 = calib.image_from_velo(Camera::Left).unwrap();
    let ifv3 = calib.image_from_velo(Camera::Right).unwrap();
    exact("image_from_velo_2", &|r, k| ifv2[(r, k)], 3, 4);
    exact("image_from_velo_3", &|r, k| ifv3[(r, k)], 3, 4);
    assert_eq!(c["image_size_2"], serde_json::json!([375, 1242]));

    let scan = fd_kitti::velodyne::read_bin(&reference.join("velo64_0000000000.bin"))
        .unwrap()
        .cloud;
    out.cloud("velo64", &scan);

    // Beam sampling.
    let sample = |sel: BeamSelection| BeamSampler::new(sel).unwrap().sample(&scan);
    let sparse = sample(BeamSelection::Rows(BeamRows::FUSIONDEPTH));
    out.cloud("sparsify_default", &sparse);
    out.cloud(
        "sparsify_paper",
        &sample(BeamSelection::Rows(BeamRows::PAPER)),
    );
    out.cloud(
        "sparsify_rows_16_3",
        &sample(BeamSelection::Rows(BeamRows::new(vec![16, 3]).unwrap())),
    );
    out.cloud(
        "sparsify_random_200_seed7",
        &sample(BeamSelection::Random {
            points: 200,
            seed: 7,
        }),
    );
    let rust_bin = tmp.path().join("rust_sparse.bin");
    fd_kitti::velodyne::write_bin(&rust_bin, &sparse).unwrap();
    assert_eq!(
        std::fs::read(tmp.path().join("sparse.bin")).unwrap(),
        std::fs::read(&rust_bin).unwrap(),
        "write_velodyne bytes"
    );

    // Projection.
    let native = ImageSize::new(1242, 375);
    for (depth_name, depth) in [
        ("camera_z", DepthKind::CameraZ),
        ("velo_x", DepthKind::VeloX),
    ] {
        for (pixel_name, pixel) in [
            ("devkit", PixelConvention::KittiDevkit),
            ("centered", PixelConvention::Centered),
        ] {
            let opts = ProjectionOptions { depth, pixel };
            let m = project_velodyne(&scan, &ifv2, native, &opts).to_depth_map();
            out.map(&format!("project_2_{depth_name}_{pixel_name}"), &m);
        }
    }
    let default = ProjectionOptions::default();
    let flipped = project_velodyne(&scan, &ifv3, native, &default).flipped_lr();
    out.map("project_3_flip", &flipped.to_depth_map());
    let small = project_velodyne(&scan, &ifv2, ImageSize::new(600, 200), &default);
    out.map("project_matrix_200x600", &small.to_depth_map());

    // Network-resolution maps and the PDR.
    let map_opts = LidarMapOptions::default();
    let pad = lidar_map(&sparse, &ifv2, native, &map_opts, false).unwrap();
    out.map("lidar_map_pad", &pad.to_depth_map());
    let velo_x = LidarMapOptions {
        projection: ProjectionOptions {
            depth: DepthKind::VeloX,
            ..default
        },
        ..map_opts
    };
    let pad_flip = lidar_map(&sparse, &ifv2, native, &velo_x, true).unwrap();
    out.map("lidar_map_pad_flip_velo_x", &pad_flip.to_depth_map());
    let aligned = LidarMapOptions {
        net_size: ImageSize::new(320, 96),
        alignment: LidarAlignment::Aligned,
        ..map_opts
    };
    let small_map = lidar_map(&sparse, &ifv2, native, &aligned, false).unwrap();
    out.map("lidar_map_aligned_96x320", &small_map.to_depth_map());
    for (name, mode, window) in [
        (
            "pdr_stencil",
            PdrMode::Stencil,
            PdrWindow::official_for(pad.size),
        ),
        (
            "pdr_disc_2.5_full",
            PdrMode::Disc { radius: 2.5 },
            PdrWindow::FULL,
        ),
    ] {
        // What `fusiondepth pdr` builds: the map in metres/100 straight from the projection.
        let pdr = PdrBuilder::new(mode, window)
            .unwrap()
            .build(&pad.to_depth_map_div100());
        let (shape, values) = out.f32(name);
        assert_eq!(shape, vec![2, pad.size.height, pad.size.width], "{name}");
        let mut rust = pdr.depth_div100.into_vec();
        rust.extend(pdr.confidence.into_vec());
        assert_bits(name, &values, &rust);
    }

    // GDC.
    let meta: Value =
        serde_json::from_str(&std::fs::read_to_string(gdc_dir.join("meta.json")).unwrap()).unwrap();
    let iterations = out.json("gdc_iterations.json");
    let mut batch_inputs = Vec::new();
    for res in ["192x640", "352x1216"] {
        let pred = load_map(&gdc_dir.join(format!("pred_depth_{res}.npy")));
        let lidar = load_map(&gdc_dir.join(format!("lidar4_depth_{res}.npy")));
        let p = matrix_json(&meta[res]["P"]);
        let p = [
            [p[0][0], p[0][1], p[0][2], p[0][3]],
            [p[1][0], p[1][1], p[1][2], p[1][3]],
            [p[2][0], p[2][1], p[2][2], p[2][3]],
        ];
        let calib = GdcCalib::from_p_rect(&p).unwrap();
        for (preset, params) in [
            ("beams", GdcParams::fusiondepth_beams()),
            ("random", GdcParams::fusiondepth_random()),
            ("completion", GdcParams::completion()),
        ] {
            let o = fd_gdc::correct(&pred, &lidar, &calib, &params).unwrap();
            out.map(&format!("gdc_{preset}_{res}"), &o.depth_m);
            assert_eq!(
                iterations[format!("{preset}_{res}")].as_u64(),
                Some(o.cg.iterations as u64)
            );
            if preset == "beams" {
                // The drop-in with FusionDepth's settings is the beam preset.
                out.map(&format!("plpp_fusiondepth_{res}"), &o.depth_m);
            }
        }
        let k6 = GdcParams {
            k: 6,
            recon_tol: 1e-3,
            ..GdcParams::fusiondepth_beams()
        };
        let o = fd_gdc::correct(&pred, &lidar, &calib, &k6).unwrap();
        out.map(&format!("gdc_k6_tol1e-3_{res}"), &o.depth_m);

        // PL++ batch mode with the official voxel mask: the Python side drew it from
        // np.random.seed(0) and marks the dropped pixels −1 where we write 0.
        let mask: Vec<bool> =
            read_npy(&gdc_dir.join(format!("subsample_mask_plpp_batch_{res}.npy")))
                .data
                .iter()
                .map(|&v| v != 0.0)
                .collect();
        let plpp = GdcParams::plpp_batch();
        let o = fd_gdc::correct_subsampled(&pred, &lidar, &calib, &plpp, &mask).unwrap();
        let mut want = o.depth_m.clone();
        for ((v, &keep), &l) in want
            .as_mut_slice()
            .iter_mut()
            .zip(&mask)
            .zip(lidar.as_slice())
        {
            if !keep && l <= 0.0 {
                *v = -1.0;
            }
        }
        out.map(&format!("plpp_batch_{res}"), &want);
        batch_inputs.push((pred, lidar, calib));
    }
    let frames: Vec<fd_gdc::GdcFrame<'_>> = batch_inputs
        .iter()
        .map(|(pred, lidar, calib)| fd_gdc::GdcFrame {
            pred_depth_m: pred,
            lidar_m: lidar,
            calib,
        })
        .collect();
    for (i, o) in fd_gdc::correct_batch(&frames, &GdcParams::fusiondepth_random())
        .into_iter()
        .enumerate()
    {
        out.map(&format!("gdc_batch_random_{i}"), &o.unwrap().depth_m);
    }

    // Metrics.
    let gt = load_map(&gdc_dir.join("true_depth_352x1216.npy"));
    let pred = load_map(&gdc_dir.join("pred_depth_352x1216.npy"));
    let lidar = load_map(&gdc_dir.join("lidar4_depth_352x1216.npy"));
    let lidar = DepthMap::from_vec(
        lidar.size(),
        lidar.as_slice().iter().map(|&v| v.max(0.0)).collect(),
    )
    .unwrap();
    let metrics = out.json("metrics.json");
    let check = |key: &str, names: &[&str], values: Vec<f64>, ratio: f32, n: usize| {
        let got = &metrics[key];
        for (name, want) in names.iter().zip(values) {
            let py = got[*name]
                .as_f64()
                .unwrap_or_else(|| panic!("{key}.{name}"));
            assert_eq!(py.to_bits(), want.to_bits(), "{key}.{name}: {py} vs {want}");
        }
        assert_eq!(got["ratio"].as_f64(), Some(f64::from(ratio)), "{key}.ratio");
        assert_eq!(got["n_pixels"].as_u64(), Some(n as u64), "{key}.n_pixels");
    };
    for (scaling_name, scaling) in [
        ("median", Scaling::MedianGt),
        ("none", Scaling::None),
        ("lidar", Scaling::MedianLidar),
    ] {
        for (crop_name, crop) in [
            ("garg", CropRule::Garg),
            ("eigen", CropRule::Eigen),
            ("none", CropRule::None),
        ] {
            let cfg = EigenConfig {
                crop,
                scaling,
                ..EigenConfig::default()
            };
            let e = fd_metrics::eigen_metrics(&pred, &gt, Some(&lidar), &cfg).unwrap();
            check(
                &format!("eigen_{scaling_name}_{crop_name}"),
                fd_metrics::EigenMetrics::NAMES,
                e.metrics.values(),
                e.ratio,
                e.n,
            );
        }
    }
    let ranged = EigenConfig {
        min_depth: 5.0,
        max_depth: 50.0,
        ..EigenConfig::default()
    };
    let e = fd_metrics::eigen_metrics(&pred, &gt, None, &ranged).unwrap();
    check(
        "eigen_median_garg_range_5_50",
        fd_metrics::EigenMetrics::NAMES,
        e.metrics.values(),
        e.ratio,
        e.n,
    );
    for (name, median_scaling) in [("completion_median", true), ("completion_none", false)] {
        let cfg = CompletionConfig {
            median_scaling,
            ..CompletionConfig::default()
        };
        let e = fd_metrics::completion_metrics(&pred, &gt, &cfg).unwrap();
        check(
            name,
            fd_metrics::CompletionMetrics::NAMES,
            e.metrics.values(),
            e.ratio,
            e.n,
        );
    }

    // Depth PNGs: the same file bytes as the Rust writer, and the Rust reader's values.
    let rust_png = tmp.path().join("rust_pred.png");
    fd_kitti::depth_io::write_depth_png(&rust_png, &pred).unwrap();
    let py_png = tmp.path().join("pred_352x1216.png");
    assert_eq!(
        std::fs::read(&py_png).unwrap(),
        std::fs::read(&rust_png).unwrap(),
        "write_depth_png bytes"
    );
    out.map(
        "pred_352x1216_png_read",
        &fd_kitti::depth_io::read_depth_png(&py_png).unwrap(),
    );
}
