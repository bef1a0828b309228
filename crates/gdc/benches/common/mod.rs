//! Benchmark inputs: the fixture frames where present, else a re-creation of the synthetic
//! KITTI-like scene of `shared/fixtures/gdc/README.md` §1 (same calibration, scene boxes,
//! prediction recipe and 4-beam LiDAR recipe; our own RNG, and edge-clamped box blur).

// Each bench uses part of this module.
#![allow(dead_code)]

use fd_gdc::{correct, GdcCalib, GdcOutput, GdcParams, GdcSolver};
use fd_geom::{DepthMap, ImageSize};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One GDC input frame.
pub struct BenchFrame {
    /// "HxW".
    pub label: String,
    /// Where it came from ("fixture" or "synthetic").
    pub source: &'static str,
    /// Predicted depth (m).
    pub pred: DepthMap,
    /// LiDAR depth (m), 0 = no return.
    pub lidar: DepthMap,
    /// Calibration.
    pub calib: GdcCalib,
    /// The 60 other beams of the same scan (m, 0 = none), never given to GDC: ground truth
    /// to score a correction on (synthetic frames only; empty for fixture frames).
    pub held_out: Option<DepthMap>,
}

/// The grid rows of FusionDepth's 4 beams.
const GIVEN_ROWS: [usize; 4] = [2, 7, 12, 16];

/// GDC of `f` with `params` under the fast and the reference solver.
pub fn with_both_solvers(f: &BenchFrame, params: &GdcParams) -> (GdcOutput, GdcOutput) {
    let run = |solver| {
        let p = GdcParams {
            solver,
            ..params.clone()
        };
        correct(&f.pred, &f.lidar, &f.calib, &p).expect("gdc")
    };
    (run(GdcSolver::Fast), run(GdcSolver::Reference))
}

/// KITTI 2011_09_26 `P_rect_02` at 1242×375.
pub const P_RECT_02: [[f64; 4]; 3] = [
    [721.5377, 0.0, 609.5593, 44.85728],
    [0.0, 721.5377, 172.854, 0.2163791],
    [0.0, 0.0, 1.0, 0.002745884],
];
const R_RECT_00: [[f64; 3]; 3] = [
    [0.9999239, 0.00983776, -0.007445048],
    [-0.009869795, 0.9999421, -0.004278459],
    [0.007402527, 0.004351614, 0.9999631],
];
const R_VELO: [[f64; 3]; 3] = [
    [0.007533745, -0.9999714, -0.0006166020],
    [0.01480249, 0.0007280733, -0.9998902],
    [0.9998621, 0.007523790, 0.01480755],
];
const T_VELO: [f64; 3] = [-0.004069766, -0.07631618, -0.2717806];

/// Scene boxes [xmin, xmax, ymin, ymax, zmin, zmax] in the rectified camera frame.
const BOXES: [[f64; 6]; 9] = [
    [-3.6, -1.8, 0.15, 1.65, 11.0, 15.2],
    [1.3, 3.1, 0.20, 1.65, 19.0, 23.3],
    [-6.8, -5.0, 0.15, 1.65, 28.0, 32.2],
    [3.6, 6.1, -1.35, 1.65, 36.0, 44.0],
    [4.6, 5.1, -0.10, 1.65, 8.0, 8.5],
    [-8.0, -7.8, -4.0, 1.65, 17.0, 17.2],
    [-40.0, -9.0, -12.0, 1.65, 4.0, 58.0],
    [8.5, 40.0, -9.0, 1.65, 10.0, 46.0],
    [-40.0, 40.0, -14.0, 1.65, 72.0, 74.0],
];
const GROUND_Y: f64 = 1.65;

/// A frame at `height × width`: the fixture if `fixtures` has it, else synthesized. The P
/// matrices follow the README: the 352×1216 crop and the 192×640 resize of `P_RECT_02`.
pub fn frame(height: usize, width: usize) -> BenchFrame {
    let label = format!("{height}x{width}");
    let p = derived_p(height, width);
    let calib = GdcCalib::from_p_rect(&p).expect("calibration");
    let size = ImageSize::new(width, height);
    if let Some(dir) = fd_testutil::shared_dir().map(|s| s.join("fixtures/gdc")) {
        let pred_path = dir.join(format!("pred_depth_{label}.npy"));
        let lidar_path = dir.join(format!("lidar4_depth_{label}.npy"));
        if pred_path.is_file() && lidar_path.is_file() {
            let pred = fd_testutil::read_npy(&pred_path).f32();
            let lidar = fd_testutil::read_npy(&lidar_path)
                .f32()
                .into_iter()
                .map(|v| v.max(0.0))
                .collect();
            return BenchFrame {
                label,
                source: "fixture",
                pred: DepthMap::from_vec(size, pred).expect("pred"),
                lidar: DepthMap::from_vec(size, lidar).expect("lidar"),
                calib,
                held_out: None,
            };
        }
    }
    let (pred, lidar, held_out) = synthesize(size, &p, &calib, &BOXES, 0);
    BenchFrame {
        label,
        source: "synthetic",
        pred,
        lidar,
        calib,
        held_out: Some(held_out),
    }
}

fn derived_p(height: usize, width: usize) -> [[f64; 4]; 3] {
    let [r0, r1, r2] = P_RECT_02;
    let row = |r: [f64; 4], f: &dyn Fn(usize, f64) -> f64| -> [f64; 4] {
        [0, 1, 2, 3].map(|c| f(c, r[c]))
    };
    match (height, width) {
        (375, 1242) => P_RECT_02,
        // Bottom-centre crop: top 23, left 13 (P' = C·P).
        (352, 1216) => [
            row(r0, &|c, v| v - 13.0 * r2[c]),
            row(r1, &|c, v| v - 23.0 * r2[c]),
            r2,
        ],
        _ => {
            let (su, sv) = (width as f64 / 1242.0, height as f64 / 375.0);
            [row(r0, &|_, v| v * su), row(r1, &|_, v| v * sv), r2]
        }
    }
}

fn mat_vec(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|r| m[r][0] * v[0] + m[r][1] * v[1] + m[r][2] * v[2])
}

/// The scene of frame `index` of a drive: the car moves `DRIVE_STEP_M` forward per frame past
/// static boxes; the other cars (the first three boxes) drive ahead at 70 % of its speed.
fn drive_scene(index: usize) -> Vec<[f64; 6]> {
    BOXES
        .iter()
        .enumerate()
        .map(|(b, bx)| {
            let shift = DRIVE_STEP_M * index as f64 * if b < 3 { 0.3 } else { 1.0 };
            let mut moved = *bx;
            moved[4] -= shift;
            moved[5] -= shift;
            moved
        })
        .collect()
}

/// Metres the camera moves between two frames of [`drive_frame`].
const DRIVE_STEP_M: f64 = 1.1;

/// Frame `index` of a synthetic drive at 375×1242 (KITTI size): the scene of [`frame`] moved
/// as [`drive_scene`] says, with its own noise. Fills GDC's band as a street does: ~70 000 free
/// pixels and ~800 anchors with FusionDepth's settings.
pub fn drive_frame(index: usize) -> BenchFrame {
    let (height, width) = (375, 1242);
    let p = derived_p(height, width);
    let calib = GdcCalib::from_p_rect(&p).expect("calibration");
    let size = ImageSize::new(width, height);
    let (pred, lidar, held_out) = synthesize(size, &p, &calib, &drive_scene(index), index as u64);
    BenchFrame {
        label: format!("{height}x{width} drive frame {index}"),
        source: "synthetic",
        pred,
        lidar,
        calib,
        held_out: Some(held_out),
    }
}

/// Nearest hit distance along `o + t·d`, t > 0, against the boxes and the ground plane.
fn cast(boxes: &[[f64; 6]], o: [f64; 3], d: [f64; 3]) -> Option<f64> {
    let mut best = f64::INFINITY;
    for b in boxes {
        let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
        let mut hit = true;
        for axis in 0..3 {
            let (lo, hi) = (b[2 * axis], b[2 * axis + 1]);
            if d[axis].abs() < 1e-15 {
                if o[axis] < lo || o[axis] > hi {
                    hit = false;
                    break;
                }
            } else {
                let (a, c) = ((lo - o[axis]) / d[axis], (hi - o[axis]) / d[axis]);
                t0 = t0.max(a.min(c));
                t1 = t1.min(a.max(c));
            }
        }
        if hit && t0 <= t1 && t0 > 0.0 {
            best = best.min(t0);
        }
    }
    if d[1] > 0.0 {
        let t = (GROUND_Y - o[1]) / d[1];
        if t > 0.0 {
            best = best.min(t);
        }
    }
    best.is_finite().then_some(best)
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.gen_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.gen();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

fn box_blur(src: &[f64], w: usize, h: usize, radius: usize) -> Vec<f64> {
    let clamp = |i: isize, n: usize| i.clamp(0, n as isize - 1) as usize;
    let r = radius as isize;
    let norm = (2 * radius + 1) as f64;
    let mut tmp = vec![0.0; src.len()];
    for y in 0..h {
        for x in 0..w {
            let s: f64 = (-r..=r)
                .map(|o| src[y * w + clamp(x as isize + o, w)])
                .sum();
            tmp[y * w + x] = s / norm;
        }
    }
    let mut out = vec![0.0; src.len()];
    for y in 0..h {
        for x in 0..w {
            let s: f64 = (-r..=r)
                .map(|o| tmp[clamp(y as isize + o, h) * w + x])
                .sum();
            out[y * w + x] = s / norm;
        }
    }
    out
}

fn synthesize(
    size: ImageSize,
    p: &[[f64; 4]; 3],
    calib: &GdcCalib,
    boxes: &[[f64; 6]],
    seed_offset: u64,
) -> (DepthMap, DepthMap, DepthMap) {
    let (w, h) = (size.width, size.height);
    let [lidar, held_out] = simulate_lidar(size, p, boxes, seed_offset);

    let mut inv = vec![0.0f64; w * h];
    for r in 0..h {
        for c in 0..w {
            let d = [
                (c as f64 - calib.c_u) / calib.f_u,
                (r as f64 - calib.c_v) / calib.f_v,
                1.0,
            ];
            let z = cast(boxes, [calib.b_x, calib.b_y, 0.0], d)
                .unwrap_or(100.0)
                .min(100.0);
            inv[r * w + c] = 1.0 / z;
        }
    }
    let radius = ((3.0 * w as f64 / 1242.0).round() as usize).max(1);
    let inv = box_blur(&box_blur(&inv, w, h, radius), w, h, radius);
    let mut rng = ChaCha8Rng::seed_from_u64(7 + h as u64 + 1000 * seed_offset);
    let tau = 2.0 * std::f64::consts::PI;
    let mut pred: Vec<f64> = (0..w * h)
        .map(|i| {
            let (u, v) = ((i % w) as f64, (i / w) as f64);
            let s = 1.06
                * (1.0 + 0.05 * (tau * (1.5 * u / w as f64 + 0.2)).sin())
                * (1.0 + 0.04 * (v / h as f64 - 0.5))
                * (1.0 + 0.03 * (tau * (0.7 * u / w as f64 + 1.3 * v / h as f64)).cos());
            (s * (1.0 + 0.01 * normal(&mut rng)) / inv[i]).clamp(0.1, 100.0)
        })
        .collect();
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        }
    };
    let lidar_px: Vec<usize> = (0..w * h).filter(|&i| lidar[i] > 0.0).collect();
    let ratio = median(lidar_px.iter().map(|&i| f64::from(lidar[i])).collect())
        / median(lidar_px.iter().map(|&i| pred[i]).collect());
    for v in &mut pred {
        *v *= ratio;
    }
    (
        DepthMap::from_vec(size, pred.into_iter().map(|v| v as f32).collect()).expect("pred"),
        DepthMap::from_vec(size, lidar).expect("lidar"),
        DepthMap::from_vec(size, held_out).expect("held-out LiDAR"),
    )
}

/// The 64-laser scan reduced to FusionDepth's grid rows 2/7/12/16 and projected, nearest wins;
/// and the other rows projected the same way (where no given beam landed): the held-out truth.
fn simulate_lidar(
    size: ImageSize,
    p: &[[f64; 4]; 3],
    boxes: &[[f64; 6]],
    seed_offset: u64,
) -> [Vec<f32>; 2] {
    let rect_from_velo = {
        let mut m = [[0.0; 3]; 3];
        for (r, row) in m.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = (0..3).map(|k| R_RECT_00[r][k] * R_VELO[k][c]).sum();
            }
        }
        m
    };
    let origin_rect = mat_vec(&R_RECT_00, T_VELO);
    let mut rng = ChaCha8Rng::seed_from_u64(20240601 + seed_offset);
    let mut scan = Vec::new();
    let elevations: Vec<f64> = (0..32)
        .map(|k| 2.0 - k as f64 / 3.0)
        .chain((0..32).map(|j| -8.833 - 0.5 * j as f64))
        .collect();
    for &e in &elevations {
        let steps = (100.0f64 / 0.18).round() as usize;
        for s in 0..=steps {
            let a = (50.0 - 0.18 * s as f64).to_radians();
            let e = e.to_radians();
            let d_velo = [e.cos() * a.cos(), e.cos() * a.sin(), e.sin()];
            let d_rect = mat_vec(&rect_from_velo, d_velo);
            if let Some(t) = cast(boxes, origin_rect, d_rect) {
                let range = t + 0.02 * normal(&mut rng);
                if t <= 120.0 {
                    scan.push(d_velo.map(|c| c * range));
                }
            }
        }
    }
    // Angular grid, last writer wins.
    let (rows, cols) = (64usize, 1024usize);
    let mut grid: Vec<Option<[f64; 3]>> = vec![None; rows * cols];
    for q in &scan {
        if !(q[0] >= 0.0
            && q[0] < 120.0
            && q[1] >= -50.0
            && q[1] < 50.0
            && q[2] >= -2.5
            && q[2] < 1.5)
        {
            continue;
        }
        let d = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt().max(1e-6);
        let r = (q[0] * q[0] + q[1] * q[1]).sqrt().max(1e-6);
        let row = ((2.0 - (q[2] / d).asin().to_degrees()) / 0.4).trunc();
        let col = ((45.0 - (q[1] / r).asin().to_degrees()) / (90.0 / cols as f64)).trunc();
        let row = row.clamp(0.0, (rows - 1) as f64) as usize;
        let col = col.clamp(0.0, (cols - 1) as f64) as usize;
        grid[row * cols + col] = Some(*q);
    }
    let (w, h) = (size.width, size.height);
    let project = |rows: &mut dyn Iterator<Item = usize>| {
        let mut map = vec![0.0f32; w * h];
        for row in rows {
            for q in grid[row * cols..(row + 1) * cols].iter().flatten() {
                let cam = mat_vec(&R_VELO, *q);
                let cam = [cam[0] + T_VELO[0], cam[1] + T_VELO[1], cam[2] + T_VELO[2]];
                let rect = mat_vec(&R_RECT_00, cam);
                let proj = [0, 1, 2]
                    .map(|i| p[i][0] * rect[0] + p[i][1] * rect[1] + p[i][2] * rect[2] + p[i][3]);
                let (u, v) = (proj[0] / proj[2], proj[1] / proj[2]);
                if !(q[0] > 2.0 && u >= 0.0 && u < (w - 1) as f64 && v >= 0.0 && v < (h - 1) as f64)
                {
                    continue;
                }
                let (uc, vr) = (u.round_ties_even() as usize, v.round_ties_even() as usize);
                let slot = &mut map[vr * w + uc];
                let z = rect[2] as f32;
                if *slot == 0.0 || z < *slot {
                    *slot = z;
                }
            }
        }
        map
    };
    let given = project(&mut GIVEN_ROWS.into_iter());
    let mut held_out = project(&mut (0..rows).filter(|r| !GIVEN_ROWS.contains(r)));
    for (h, &g) in held_out.iter_mut().zip(&given) {
        if g > 0.0 {
            *h = 0.0;
        }
    }
    [given, held_out]
}

/// AbsRel and RMSE (m) of `depth_m` against the held-out points within (1e-3, 80) m, over the
/// pixels GDC may change (`band`), and the number of points.
pub fn held_out_scores(depth_m: &DepthMap, truth: &DepthMap, band: &[bool]) -> (f64, f64, usize) {
    let (mut abs_rel, mut sq, mut n) = (0.0, 0.0, 0usize);
    for ((&d, &t), &in_band) in depth_m.as_slice().iter().zip(truth.as_slice()).zip(band) {
        if in_band && t > 1e-3 && t < 80.0 {
            let (d, t) = (f64::from(d), f64::from(t));
            abs_rel += (d - t).abs() / t;
            sq += (d - t).powi(2);
            n += 1;
        }
    }
    (abs_rel / n as f64, (sq / n as f64).sqrt(), n)
}

/// The median (the upper one of an even count).
pub fn median<T: PartialOrd + Copy>(mut v: Vec<T>) -> T {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
    v[v.len() / 2]
}

/// Max and mean |a − b| (m) over the pixels `a` corrected.
pub fn corrected_difference(a: &GdcOutput, b: &GdcOutput) -> (f64, f64) {
    let diffs: Vec<f64> = a
        .masks
        .free_pixels()
        .iter()
        .map(|&px| {
            let px = px as usize;
            f64::from((a.depth_m.as_slice()[px] - b.depth_m.as_slice()[px]).abs())
        })
        .collect();
    let max = diffs.iter().fold(0.0f64, |m, &d| m.max(d));
    (max, diffs.iter().sum::<f64>() / diffs.len().max(1) as f64)
}

// Not every file that includes this module prints the load (the tests do not).
#[allow(unused_imports)]
pub use fd_testutil::bench::load_average;
