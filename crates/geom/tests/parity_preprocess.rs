//! Parity of the LiDAR pre-processing against the official FusionDepth / monodepth2 outputs in
//! `shared/fixtures/reference` (README §4.3, §7; tolerances §9: pre-processing arrays exact).

use fd_geom::{
    compose_image_from_velo, lidar_map, max_pool_2x2, pad, pad_and_pool, project_velodyne,
    BeamRows, BeamSampler, BeamSelection, DepthKind, DepthMap, ImageSize, LidarMapOptions,
    PdrBuilder, PdrMode, PdrWindow, PixelConvention, ProjectionOptions, SparseDepth, NET_SIZE,
};
use fd_kitti::{velodyne, Calibration, Camera};
use fd_testutil::{fixture_dir, read_safetensors, Array};
use nalgebra::Matrix3x4;
use std::collections::HashMap;
use std::path::PathBuf;

const NATIVE: ImageSize = ImageSize::new(1242, 375);

struct Fixture {
    dir: PathBuf,
    arrays: HashMap<String, Array>,
    results: serde_json::Value,
    calib: Calibration,
}

impl Fixture {
    fn load() -> Option<Self> {
        let dir = fixture_dir("reference")?;
        let arrays = read_safetensors(&dir.join("pre_and_eval_fixtures.safetensors"));
        let text = std::fs::read_to_string(dir.join("pre_and_eval_results.json")).unwrap();
        let results = serde_json::from_str(&text).unwrap();
        let calib = Calibration::load_files(
            &dir.join("calib_cam_to_cam.txt"),
            &dir.join("calib_velo_to_cam.txt"),
            None,
        )
        .unwrap();
        Some(Self {
            dir,
            arrays,
            results,
            calib,
        })
    }

    /// `image_from_velo` composed in numpy's order (bit-identical to the official matrix).
    fn image_from_velo(&self, cam: Camera) -> Matrix3x4<f64> {
        compose_image_from_velo(
            &self.calib.camera(cam).unwrap().p_rect,
            &self.calib.rect_from_cam0(),
            &self.calib.cam0_from_velo,
        )
    }

    fn scan(&self, name: &str) -> fd_geom::PointCloud {
        velodyne::read_bin(&self.dir.join(name)).unwrap().cloud
    }

    fn get(&self, key: &str) -> &Array {
        self.arrays
            .get(key)
            .unwrap_or_else(|| panic!("fixture key {key} missing"))
    }

    fn count(&self, path: &[&str]) -> usize {
        let mut v = &self.results;
        for p in path {
            v = &v[*p];
        }
        v.as_u64()
            .unwrap_or_else(|| panic!("JSON {path:?} is not a count")) as usize
    }
}

fn opts(depth: DepthKind) -> ProjectionOptions {
    ProjectionOptions {
        depth,
        pixel: PixelConvention::KittiDevkit,
    }
}

/// Compares a sparse map with a COO fixture: same pixel set, values within `rel_tol`.
fn assert_sparse_eq(ours: &SparseDepth, idx: &Array, val: &Array, rel_tol: f64, what: &str) {
    let want_idx: Vec<usize> = idx.i64().into_iter().map(|i| i as usize).collect();
    let got_idx = ours.flat_indices();
    assert_eq!(got_idx.len(), want_idx.len(), "{what}: pixel count");
    assert!(
        want_idx.windows(2).all(|w| w[0] < w[1]),
        "{what}: fixture COO not row-major"
    );
    if let Some(k) = (0..got_idx.len()).find(|&k| got_idx[k] != want_idx[k]) {
        panic!(
            "{what}: pixel set differs first at entry {k}: ours {} vs official {}",
            got_idx[k], want_idx[k]
        );
    }
    let (mut worst, mut at, mut inexact) = (0.0f64, 0, 0usize);
    for (k, (p, &want)) in ours.pixels.iter().zip(&val.data).enumerate() {
        if p.depth != want {
            inexact += 1;
        }
        let rel = (p.depth - want).abs() / want.abs();
        if rel > worst {
            (worst, at) = (rel, k);
        }
    }
    eprintln!(
        "{what}: {inexact} of {} values not bit-exact, worst rel {worst:e}",
        val.len()
    );
    assert!(
        worst <= rel_tol,
        "{what}: worst relative difference {worst:e} > {rel_tol:e} at entry {at} (ours {}, official {})",
        ours.pixels[at].depth,
        val.data[at]
    );
}

#[test]
fn sparsify_matches_official_4beam_bin() {
    let Some(fx) = Fixture::load() else { return };
    let dense = fx.scan("velo64_0000000000.bin");
    assert_eq!(dense.len(), fx.count(&["sparsify", "n_in"]));
    let in_box = dense
        .points
        .iter()
        .filter(|p| fd_geom::SparsifyBox::OFFICIAL.contains(p))
        .count();
    assert_eq!(in_box, fx.count(&["sparsify", "n_after_box_filter"]));

    let sampler = BeamSampler::new(BeamSelection::Rows(BeamRows::FUSIONDEPTH)).unwrap();
    let ours = sampler.sample_with_cells(&dense);
    let want = fx.scan("velo4beam_0000000000.bin");
    assert_eq!(ours.cloud.len(), fx.count(&["sparsify", "n_out"]));
    assert_eq!(ours.cloud.len(), want.len());
    for (k, (a, b)) in ours.cloud.points.iter().zip(&want.points).enumerate() {
        let bits = |p: &[f32; 4]| p.map(f32::to_bits);
        assert_eq!(bits(a), bits(b), "point {k}: ours {a:?} vs official {b:?}");
    }

    let cells = fx.get("sparsify.grid_row_col");
    assert_eq!(cells.shape, vec![ours.cells.len(), 2]);
    for (k, (c, want)) in ours.cells.iter().zip(cells.i64().chunks(2)).enumerate() {
        assert_eq!(
            [c.row as i64, c.col as i64],
            [want[0], want[1]],
            "cell of point {k}"
        );
    }
    for row in BeamRows::FUSIONDEPTH.rows() {
        let n = ours.cells.iter().filter(|c| c.row == *row).count();
        let key = row.to_string();
        assert_eq!(
            n,
            fx.count(&["sparsify", "per_selected_row", &key]),
            "row {row}"
        );
    }
}

#[test]
fn projection_matches_generate_depth_map() {
    let Some(fx) = Fixture::load() else { return };
    let scan = fx.scan("velo64_0000000000.bin");
    let cam2 = fx.image_from_velo(Camera::Left);
    assert_eq!(fx.calib.camera(Camera::Left).unwrap().size, NATIVE);
    let tol = 0.0;
    let z = project_velodyne(&scan, &cam2, NATIVE, &opts(DepthKind::CameraZ));
    assert_eq!(z.len(), fx.count(&["generate_depth_map", "nnz_cam2"]));
    let idx = fx.get("md2_depth.cam2.idx");
    assert_sparse_eq(
        &z,
        idx,
        fx.get("md2_depth.cam2.vel_depth_false.val_f64"),
        tol,
        "cam2 z",
    );
    let x = project_velodyne(&scan, &cam2, NATIVE, &opts(DepthKind::VeloX));
    assert_sparse_eq(
        &x,
        idx,
        fx.get("md2_depth.cam2.vel_depth_true.val_f64"),
        0.0,
        "cam2 x",
    );
    let max = |s: &SparseDepth| s.pixels.iter().map(|p| p.depth).fold(0.0, f64::max);
    let json_max = |k: &str| fx.results["generate_depth_map"][k].as_f64().unwrap();
    assert_eq!(max(&x), json_max("max_vel_depth_true"));
    assert!((max(&z) - json_max("max_vel_depth_false")).abs() <= tol * max(&z));

    // Camera 3 uses S_rect_02's size, as monodepth2 does; 26 of its pixels get two points.
    let cam3 = fx.image_from_velo(Camera::Right);
    let z3 = project_velodyne(&scan, &cam3, NATIVE, &opts(DepthKind::CameraZ));
    assert_eq!(z3.len(), fx.count(&["generate_depth_map", "nnz_cam3"]));
    let (idx3, val3) = (
        fx.get("md2_depth.cam3.vel_depth_false.idx"),
        fx.get("md2_depth.cam3.vel_depth_false.val_f64"),
    );
    assert_sparse_eq(&z3, idx3, val3, tol, "cam3 z");

    // fd-kitti's `image_from_velo` composes in the same (numpy) order: bit-exact too.
    for (cam, idx, val) in [
        (
            Camera::Left,
            idx,
            fx.get("md2_depth.cam2.vel_depth_false.val_f64"),
        ),
        (Camera::Right, idx3, val3),
    ] {
        let m = fx.calib.image_from_velo(cam).unwrap();
        let s = project_velodyne(&scan, &m, NATIVE, &opts(DepthKind::CameraZ));
        assert_sparse_eq(&s, idx, val, 0.0, &format!("{cam:?} z via fd-kitti matrix"));
    }
}

#[test]
fn padded_and_pooled_4beam_maps_match() {
    let Some(fx) = Fixture::load() else { return };
    let four = fx.scan("velo4beam_0000000000.bin");
    let cam2 = fx.image_from_velo(Camera::Left);
    let native = project_velodyne(&four, &cam2, NATIVE, &opts(DepthKind::CameraZ));
    assert_eq!(
        native.len(),
        fx.count(&["gen2channel", "nnz_4beam_native_375x1242"])
    );
    let padded = pad(&native, ImageSize::new(1280, 384)).unwrap();
    let tol = 0.0;
    assert_sparse_eq(
        &padded,
        fx.get("fd_4beam.padded_384x1280.idx"),
        fx.get("fd_4beam.padded_384x1280.val_f64"),
        tol,
        "padded",
    );
    let pooled = max_pool_2x2(&padded);
    let want_idx = fx.get("fd_4beam.pooled_192x640.idx");
    let want_val = fx.get("fd_4beam.pooled_192x640.val_f64");
    assert_sparse_eq(&pooled, want_idx, want_val, tol, "pooled");
    assert_eq!(pooled, pad_and_pool(&native, NET_SIZE).unwrap());
    let via_api = lidar_map(&four, &cam2, NATIVE, &LidarMapOptions::default(), false).unwrap();
    assert_eq!(via_api, pooled);
    // The flipped sample's map is the mirrored pooled map.
    let flipped = lidar_map(&four, &cam2, NATIVE, &LidarMapOptions::default(), true).unwrap();
    assert_eq!(flipped.to_depth_map(), pooled.to_depth_map().flipped_lr());
}

/// A dense 192×640 plane from a COO of f32 values.
fn dense(idx: &Array, val: &Array, size: ImageSize) -> Vec<f32> {
    let mut out = vec![0.0f32; size.area()];
    for (&i, &v) in idx.i64().iter().zip(&val.data) {
        out[i as usize] = v as f32;
    }
    out
}

fn assert_pdr_exact(ours: &fd_geom::Pdr, fx: &Fixture, prefix: &str) {
    let size = ours.size();
    let idx = fx.get(&format!("{prefix}.idx"));
    for (ch, got) in [
        ("depth_div100", &ours.depth_div100),
        ("confidence", &ours.confidence),
    ] {
        let want = dense(idx, fx.get(&format!("{prefix}.{ch}")), size);
        let bad: Vec<usize> = (0..want.len())
            .filter(|&i| got.as_slice()[i].to_bits() != want[i].to_bits())
            .collect();
        assert!(
            bad.is_empty(),
            "{prefix}.{ch}: {} pixels differ, first at flat index {} (ours {}, official {})",
            bad.len(),
            bad[0],
            got.as_slice()[bad[0]],
            want[bad[0]]
        );
    }
}

#[test]
fn pdr_matches_official_flip_false_and_true() {
    let Some(fx) = Fixture::load() else { return };
    let four = fx.scan("velo4beam_0000000000.bin");
    let cam2 = fx.image_from_velo(Camera::Left);
    let mut builder = PdrBuilder::new(PdrMode::Stencil, PdrWindow::default()).unwrap();
    for flip in [false, true] {
        let map = lidar_map(&four, &cam2, NATIVE, &LidarMapOptions::default(), flip).unwrap();
        let pdr = builder.build(&map.to_depth_map_div100());
        let prefix = format!("pdr_192x640.flip_{}", if flip { "True" } else { "False" });
        assert_eq!(
            pdr.confidence.count_valid(),
            fx.count(&[
                "gen2channel",
                &format!("nnz_pdr_flip_{}", if flip { "True" } else { "False" })
            ])
        );
        assert_pdr_exact(&pdr, &fx, &prefix);
    }
}

#[test]
fn pdr_window_test_matches() {
    let Some(fx) = Fixture::load() else { return };
    let input = dense(
        fx.get("pdr_window_test.input_div100.idx"),
        fx.get("pdr_window_test.input_div100.val"),
        NET_SIZE,
    );
    let map = DepthMap::from_vec(NET_SIZE, input).unwrap();
    let pdr = PdrBuilder::new(PdrMode::Stencil, PdrWindow::official_for(NET_SIZE))
        .unwrap()
        .build(&map);
    assert_pdr_exact(&pdr, &fx, "pdr_window_test.out");
}

/// The 96×320 network-input PDRs (README §4.3): the full window on `sparse_m / 100`.
#[test]
fn full_window_pdr_matches_96x320_inputs() {
    let Some(dir) = fixture_dir("reference") else {
        return;
    };
    let net = read_safetensors(&dir.join("net_inputs.safetensors"));
    let size = ImageSize::new(320, 96);
    let mut builder = PdrBuilder::new(PdrMode::Stencil, PdrWindow::FULL).unwrap();
    for frame in ["fm1", "f0", "fp1"] {
        let idx = &net[&format!("sparse_m.{frame}.idx")];
        let val = &net[&format!("sparse_m.{frame}.val")];
        let want = &net[&format!("pdr.{frame}")];
        assert_eq!(want.shape, vec![2, 2, 96, 320]);
        for b in 0..2 {
            let mut map_m = vec![0.0f32; size.area()];
            for (&i, &v) in idx.i64().iter().zip(&val.data) {
                let i = i as usize;
                if i / size.area() == b {
                    map_m[i % size.area()] = v as f32;
                }
            }
            let div100: Vec<f32> = map_m.iter().map(|&d| d / 100.0).collect();
            let pdr = builder.build(&DepthMap::from_vec(size, div100).unwrap());
            let plane = |ch: usize| {
                let start = (b * 2 + ch) * size.area();
                want.f32()[start..start + size.area()].to_vec()
            };
            for (ch, got) in [(0, &pdr.depth_div100), (1, &pdr.confidence)] {
                let w = plane(ch);
                let n_bad = (0..w.len())
                    .filter(|&i| got.as_slice()[i].to_bits() != w[i].to_bits())
                    .count();
                assert_eq!(n_bad, 0, "pdr.{frame} item {b} channel {ch}");
            }
        }
    }
}
