//! End-to-end checks of a small generated drive, read back only through the written files.

use fd_geom::projection::{project_velodyne, DepthKind, PixelConvention, ProjectionOptions};
use fd_kitti::split::{read_split, validate};
use fd_kitti::{Calibration, Camera, FrameNeeds, ImageExt, ImagePolicy, KittiRaw};
use fd_synth::{generate_drive, SynthConfig, SynthDrive};
use nalgebra::{Matrix4, Vector3, Vector4};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

const SIGMA_M: f64 = 0.015;

fn test_config() -> SynthConfig {
    SynthConfig {
        frames: 12,
        seed: 7,
        width: 320,
        height: 96,
        lidar_range_noise_m: SIGMA_M,
        ..SynthConfig::default()
    }
}

/// One drive shared by the tests of this binary, regenerated on every run.
fn drive() -> &'static SynthDrive {
    static DRIVE: OnceLock<SynthDrive> = OnceLock::new();
    DRIVE.get_or_init(|| {
        let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("fd-synth-drive-test");
        let _ = std::fs::remove_dir_all(&out);
        generate_drive(&test_config(), &out, &|_, _| {}).expect("generate the test drive")
    })
}

struct Depth {
    w: usize,
    h: usize,
    data: Vec<f64>,
}

impl Depth {
    fn read(path: &Path) -> Self {
        let a = fd_testutil::read_npy(path);
        assert_eq!(a.shape.len(), 2, "{}", path.display());
        Self {
            h: a.shape[0],
            w: a.shape[1],
            data: a.data,
        }
    }
    fn at(&self, r: usize, c: usize) -> f64 {
        self.data[r * self.w + c]
    }
    /// True when the 4×4 block around the cell [r, r+1] × [c, c+1] is one plane: all surface, and
    /// inverse depth (affine in (u, v) on a plane) has vanishing second differences. This leaves
    /// out depth edges and creases, where neither interpolation nor a pixel value is meaningful.
    fn planar_cell(&self, r: usize, c: usize) -> bool {
        if r < 1 || c < 1 || r + 2 >= self.h || c + 2 >= self.w {
            return false;
        }
        let inv = |rr: usize, cc: usize| 1.0 / self.at(rr, cc);
        for rr in r - 1..=r + 2 {
            for cc in c - 1..=c + 2 {
                if self.at(rr, cc) <= 0.0 {
                    return false;
                }
            }
        }
        let tol = |x: f64| 1e-4 * x;
        for rr in r - 1..=r + 2 {
            for cc in c..=c + 1 {
                let (a, b, d) = (inv(rr, cc - 1), inv(rr, cc), inv(rr, cc + 1));
                if (a - 2.0 * b + d).abs() > tol(b) {
                    return false;
                }
            }
        }
        for cc in c - 1..=c + 2 {
            for rr in r..=r + 1 {
                let (a, b, d) = (inv(rr - 1, cc), inv(rr, cc), inv(rr + 1, cc));
                if (a - 2.0 * b + d).abs() > tol(b) {
                    return false;
                }
            }
        }
        let mixed = inv(r, c) - inv(r, c + 1) - inv(r + 1, c) + inv(r + 1, c + 1);
        mixed.abs() <= tol(inv(r, c))
    }
    /// Depth at sub-pixel (u, v) from bilinear interpolation of inverse depth (exact on planes).
    fn interp(&self, u: f64, v: f64) -> f64 {
        let (c, r) = (u.floor() as usize, v.floor() as usize);
        let (fu, fv) = (u - c as f64, v - r as f64);
        let inv = |r, c| 1.0 / self.at(r, c);
        let top = inv(r, c) * (1.0 - fu) + inv(r, c + 1) * fu;
        let bottom = inv(r + 1, c) * (1.0 - fu) + inv(r + 1, c + 1) * fu;
        1.0 / (top * (1.0 - fv) + bottom * fv)
    }
}

/// A LiDAR point projected with the monodepth2 matrix: exact (u, v) and depth w.
struct Projected {
    u: f64,
    v: f64,
    depth: f64,
}

fn project_all(p: &nalgebra::Matrix3x4<f64>, cloud: &fd_geom::PointCloud) -> Vec<Projected> {
    cloud
        .points
        .iter()
        .filter(|q| q[0] >= 0.0)
        .filter_map(|q| {
            let x = p * Vector4::new(f64::from(q[0]), f64::from(q[1]), f64::from(q[2]), 1.0);
            (x.z > 0.5).then(|| Projected {
                u: x.x / x.z,
                v: x.y / x.z,
                depth: x.z,
            })
        })
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// (a) LiDAR through the written calibration agrees with the written dense GT.
#[test]
fn lidar_projected_through_written_calibration_matches_gt_depth() {
    let d = drive();
    let calib = Calibration::load_dir(&d.date_dir).unwrap();
    let p = calib.image_from_velo(Camera::Left).unwrap();
    for frame in [0, 6, d.frames - 1] {
        let scan = fd_kitti::velodyne::read_bin(&d.velodyne_path(frame)).unwrap();
        let gt = Depth::read(&d.gt_depth_path(Camera::Left, frame));
        assert_eq!((gt.w, gt.h), (d.size.width, d.size.height));
        let pts = project_all(&p, &scan.cloud);

        // Sub-pixel check: inverse-depth interpolation of the GT at the exact projection.
        let mut sub_err = Vec::new();
        let mut in_view = 0usize;
        for q in &pts {
            let (col, row) = (q.u.round(), q.v.round());
            if col < 0.0 || row < 0.0 || col >= gt.w as f64 || row >= gt.h as f64 {
                continue;
            }
            in_view += 1;
            if q.u < 0.0 || q.v < 0.0 || q.u >= (gt.w - 1) as f64 || q.v >= (gt.h - 1) as f64 {
                continue;
            }
            let (c0, r0) = (q.u.floor() as usize, q.v.floor() as usize);
            if !gt.planar_cell(r0, c0) {
                continue;
            }
            sub_err.push(q.depth - gt.interp(q.u, q.v));
        }
        assert!(
            in_view > 2000,
            "frame {frame}: only {in_view} points in view"
        );
        assert!(
            sub_err.len() > in_view / 3,
            "frame {frame}: only {} of {in_view} points on planar surfaces",
            sub_err.len()
        );
        let abs: Vec<f64> = sub_err.iter().map(|e| e.abs()).collect();
        let med = median(abs.clone());
        let within = abs.iter().filter(|&&e| e <= 3.0 * SIGMA_M).count() as f64 / abs.len() as f64;
        eprintln!(
            "frame {frame}: {} points on planes, sub-pixel median |err| {med:.4} m, {:.1}% within 3σ",
            abs.len(),
            100.0 * within
        );
        assert!(med <= 2.0 * SIGMA_M, "frame {frame}: median {med}");
        assert!(within >= 0.95, "frame {frame}: {within}");

        // The shared projection (nearest point per pixel) with pixel centres at (u, v) = (c, r):
        // within noise plus half a pixel of the GT's slope; the devkit's round − 1 is not.
        let agree = |pixel: PixelConvention| {
            let opts = ProjectionOptions {
                depth: DepthKind::CameraZ,
                pixel,
            };
            let sparse = project_velodyne(&scan.cloud, &p, d.size, &opts);
            let (mut ok, mut n) = (0usize, 0usize);
            for px in &sparse.pixels {
                let (r, c) = (px.row, px.col);
                if r < 1 || c < 1 || !gt.planar_cell(r, c) {
                    continue;
                }
                let slope = ((gt.at(r, c + 1) - gt.at(r, c - 1)).abs()
                    + (gt.at(r + 1, c) - gt.at(r - 1, c)).abs())
                    / 4.0;
                n += 1;
                if (px.depth - gt.at(r, c)).abs() <= 3.0 * SIGMA_M + 1.1 * slope {
                    ok += 1;
                }
            }
            (ok as f64 / n as f64, n)
        };
        let (centred_share, n_centred) = agree(PixelConvention::Centered);
        let (devkit_share, _) = agree(PixelConvention::KittiDevkit);
        eprintln!(
            "frame {frame}: fd_geom Centered {:.1}% of {n_centred} pixels agree, KittiDevkit {:.1}%",
            100.0 * centred_share,
            100.0 * devkit_share
        );
        assert!(n_centred > 1000, "frame {frame}: {n_centred}");
        assert!(centred_share >= 0.95, "frame {frame}: {centred_share}");
        assert!(devkit_share < 0.8, "frame {frame}: devkit {devkit_share}");
    }
}

fn read_rgb(path: &Path) -> (usize, usize, Vec<f32>) {
    let img = image::open(path).unwrap().to_rgb8();
    let (w, h) = img.dimensions();
    let data = img.as_raw().iter().map(|&b| f32::from(b) / 255.0).collect();
    (w as usize, h as usize, data)
}

fn read_poses(path: &Path) -> Vec<Matrix4<f64>> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|t| t.parse().unwrap()).collect();
            assert_eq!(v.len(), 12, "{l}");
            let mut m = Matrix4::identity();
            for r in 0..3 {
                for c in 0..4 {
                    m[(r, c)] = v[4 * r + c];
                }
            }
            m
        })
        .collect()
}

/// (b) Warping frame t+1 into t with GT depth, GT poses and written intrinsics, on the pixels
/// whose surface point is in view and unoccluded in both frames.
#[test]
fn gt_depth_and_poses_warp_the_next_frame_onto_this_one() {
    let d = drive();
    let calib = Calibration::load_dir(&d.date_dir).unwrap();
    let [fx, fy, cx, cy] = calib.camera(Camera::Left).unwrap().intrinsics_px();
    let poses = read_poses(&d.poses_path());
    assert_eq!(poses.len(), d.frames);
    for t in [2, 8] {
        let (w, h, img_t) = read_rgb(&d.image_path(Camera::Left, t));
        let (_, _, img_n) = read_rgb(&d.image_path(Camera::Left, t + 1));
        let depth = Depth::read(&d.gt_depth_path(Camera::Left, t));
        let depth_next = Depth::read(&d.gt_depth_path(Camera::Left, t + 1));
        let next_from_this = poses[t + 1].try_inverse().unwrap() * poses[t];
        let px = |img: &[f32], r: usize, c: usize, k: usize| img[3 * (r * w + c) + k];
        let (mut warp_err, mut id_err, mut n) = (0.0f64, 0.0f64, 0usize);
        for r in 0..h {
            for c in 0..w {
                let z = depth.at(r, c);
                if z <= 0.0 {
                    continue;
                }
                let x = Vector3::new((c as f64 - cx) / fx * z, (r as f64 - cy) / fy * z, z);
                let y = (next_from_this * Vector4::new(x.x, x.y, x.z, 1.0)).xyz();
                if y.z <= 0.0 {
                    continue;
                }
                let (u, v) = (fx * y.x / y.z + cx, fy * y.y / y.z + cy);
                if u < 0.0 || v < 0.0 || u >= (w - 1) as f64 || v >= (h - 1) as f64 {
                    continue;
                }
                // Stays in view: not hidden in frame t+1 behind something nearer.
                let seen = depth_next.at(v.round() as usize, u.round() as usize);
                if seen <= 0.0 || (y.z - seen).abs() > 0.03 * seen {
                    continue;
                }
                let (c0, r0) = (u.floor() as usize, v.floor() as usize);
                let (fu, fv) = ((u - c0 as f64) as f32, (v - r0 as f64) as f32);
                for k in 0..3 {
                    let s = px(&img_n, r0, c0, k) * (1.0 - fu) * (1.0 - fv)
                        + px(&img_n, r0, c0 + 1, k) * fu * (1.0 - fv)
                        + px(&img_n, r0 + 1, c0, k) * (1.0 - fu) * fv
                        + px(&img_n, r0 + 1, c0 + 1, k) * fu * fv;
                    warp_err += f64::from((px(&img_t, r, c, k) - s).abs());
                    id_err += f64::from((px(&img_t, r, c, k) - px(&img_n, r, c, k)).abs());
                }
                n += 3;
            }
        }
        assert!(n > w * h, "frame {t}: only {n} samples");
        let (warp_err, id_err) = (warp_err / n as f64, id_err / n as f64);
        eprintln!("frame {t}: photometric L1 warped {warp_err:.4}, identity {id_err:.4}");
        assert!(warp_err < 0.3 * id_err, "frame {t}: {warp_err} vs {id_err}");
    }
}

fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

/// (c) Same seed → identical bytes; another seed → different data.
#[test]
fn generation_is_deterministic_in_the_seed() {
    let tiny = SynthConfig {
        frames: 8,
        width: 96,
        height: 32,
        lidar_azimuth_step_deg: 1.0,
        ..test_config()
    };
    let root = tempfile::tempdir().unwrap();
    let run = |name: &str, seed: u64| {
        let out = root.path().join(name);
        generate_drive(
            &SynthConfig {
                seed,
                ..tiny.clone()
            },
            &out,
            &|_, _| {},
        )
        .unwrap();
        out
    };
    let (a, b, c) = (run("a", 11), run("b", 11), run("c", 12));
    let fa = files_under(&a);
    let rel = |root: &Path, f: &[PathBuf]| -> Vec<PathBuf> {
        f.iter()
            .map(|p| p.strip_prefix(root).unwrap().to_path_buf())
            .collect()
    };
    assert_eq!(rel(&a, &fa), rel(&b, &files_under(&b)));
    assert_eq!(rel(&a, &fa), rel(&c, &files_under(&c)));
    let mut differing = Vec::new();
    for f in rel(&a, &fa) {
        let (x, y, z) = (
            std::fs::read(a.join(&f)).unwrap(),
            std::fs::read(b.join(&f)).unwrap(),
            std::fs::read(c.join(&f)).unwrap(),
        );
        assert!(
            x == y,
            "{} differs between two runs with the same seed",
            f.display()
        );
        if x != z {
            differing.push(f);
        }
    }
    for must_differ in [
        "2011_09_26/2011_09_26_drive_0001_sync/image_02/data/0000000003.png",
        "2011_09_26/2011_09_26_drive_0001_sync/velodyne_points/data/0000000003.bin",
        "2011_09_26/2011_09_26_drive_0001_sync/gt/depth_02/0000000003.npy",
        "2011_09_26/2011_09_26_drive_0001_sync/gt/poses_02.txt",
    ] {
        assert!(
            differing.iter().any(|f| f == Path::new(must_differ)),
            "{must_differ} is the same for seeds 11 and 12"
        );
    }
}

/// A second run into the same folder replaces the earlier drive; a foreign folder is refused.
#[test]
fn regeneration_replaces_only_synthetic_drives() {
    let root = tempfile::tempdir().unwrap();
    let small = |frames| SynthConfig {
        frames,
        width: 64,
        height: 24,
        lidar_azimuth_step_deg: 2.0,
        ..test_config()
    };
    let first = generate_drive(&small(12), root.path(), &|_, _| {}).unwrap();
    let second = generate_drive(&small(9), root.path(), &|_, _| {}).unwrap();
    assert_eq!(first.drive_dir, second.drive_dir);
    let pngs = std::fs::read_dir(second.drive_dir.join("image_02/data"))
        .unwrap()
        .count();
    assert_eq!(pngs, 9);
    std::fs::remove_file(second.drive_dir.join(fd_synth::CONFIG_FILE)).unwrap();
    let e = generate_drive(&small(9), root.path(), &|_, _| {}).unwrap_err();
    assert!(e.to_string().contains("refusing to overwrite"), "{e}");
}

fn line_count(path: &Path) -> usize {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .filter(|l| !l.trim().is_empty())
        .count()
}

/// (d) The KITTI layout, split files, OXTS and time stamps.
#[test]
fn layout_is_what_a_kitti_reader_expects() {
    let d = drive();
    for name in [
        "calib_cam_to_cam.txt",
        "calib_velo_to_cam.txt",
        "calib_imu_to_velo.txt",
    ] {
        assert!(d.date_dir.join(name).is_file(), "{name}");
    }
    for frame in 0..d.frames {
        for p in [
            d.image_path(Camera::Left, frame),
            d.image_path(Camera::Right, frame),
            d.velodyne_path(frame),
            d.oxts_path(frame),
            d.gt_depth_path(Camera::Left, frame),
            d.gt_depth_path(Camera::Right, frame),
        ] {
            assert!(p.is_file(), "missing {}", p.display());
        }
        let img = image::open(d.image_path(Camera::Right, frame)).unwrap();
        assert_eq!(
            (img.width() as usize, img.height() as usize),
            (d.size.width, d.size.height)
        );
        let oxts = std::fs::read_to_string(d.oxts_path(frame)).unwrap();
        let values: Vec<f64> = oxts
            .split_whitespace()
            .map(|t| t.parse().unwrap())
            .collect();
        assert_eq!(values.len(), 30, "frame {frame}");
    }
    for ts in [
        "image_02/timestamps.txt",
        "image_03/timestamps.txt",
        "oxts/timestamps.txt",
        "velodyne_points/timestamps.txt",
        "velodyne_points/timestamps_start.txt",
        "velodyne_points/timestamps_end.txt",
    ] {
        let path = d.drive_dir.join(ts);
        assert_eq!(line_count(&path), d.frames, "{ts}");
        let text = std::fs::read_to_string(&path).unwrap();
        let first = text.lines().next().unwrap();
        // `YYYY-MM-DD HH:MM:SS.nnnnnnnnn`
        assert_eq!(first.len(), 29, "{first}");
        assert!(first.starts_with("2011-09-26 "), "{first}");
    }
    assert_eq!(line_count(&d.poses_path()), d.frames);

    // Split files: `<date>/<drive> <frame> <l|r>` naming existing frames with both neighbours.
    let mut frames_of = Vec::new();
    for split in ["train", "val", "test"] {
        let text = std::fs::read_to_string(d.split_dir.join(format!("{split}_files.txt"))).unwrap();
        let mut frames = std::collections::BTreeSet::new();
        for line in text.lines() {
            let parts: Vec<&str> = line.split(' ').collect();
            assert_eq!(parts.len(), 3, "{line}");
            let folder = d.root.join(parts[0]);
            assert_eq!(folder, d.drive_dir, "{line}");
            let frame: usize = parts[1].parse().unwrap();
            let cam = Camera::from_side(parts[2].chars().next().unwrap()).unwrap();
            assert!(frame >= 1 && frame + 1 < d.frames, "{line}");
            for f in [frame - 1, frame, frame + 1] {
                assert!(d.image_path(cam, f).is_file(), "{line}");
            }
            if split == "test" {
                assert_eq!(cam, Camera::Left, "{line}");
            }
            frames.insert(frame);
        }
        assert!(!frames.is_empty(), "{split} is empty");
        frames_of.push(frames);
    }
    let (train, val, test) = (&frames_of[0], &frames_of[1], &frames_of[2]);
    // And fd-kitti's reader finds everything training (frames −1, 0, +1 with scans) and
    // evaluation need, with images of the calibration's size.
    let raw = KittiRaw::new(&d.root).with_image_policy(ImagePolicy {
        prefer: ImageExt::Png,
        fallback: false,
    });
    for (split, needs) in [
        ("train", FrameNeeds::TRAIN),
        ("val", FrameNeeds::TRAIN),
        ("test", FrameNeeds::EVAL),
    ] {
        let s = read_split(&d.split_dir.join(format!("{split}_files.txt"))).unwrap();
        validate(&s, &raw, needs).unwrap();
        let first = s.frames().next().unwrap();
        raw.read_image_checked(first).unwrap();
    }
    let drives = raw.drives().unwrap();
    assert_eq!(drives.len(), 1);
    assert_eq!(
        raw.frames_in_drive(&drives[0], Camera::Right)
            .unwrap()
            .len(),
        d.frames
    );
    assert_eq!(raw.velodyne_frames(&drives[0]).unwrap().len(), d.frames);
    assert_eq!(raw.oxts_frames(&drives[0]).unwrap().len(), d.frames);
    assert!(val.is_disjoint(test));
    for &t in train {
        for f in [t - 1, t, t + 1] {
            assert!(
                !val.contains(&f) && !test.contains(&f),
                "train frame {t} touches {f}"
            );
        }
    }
}

/// The OXTS packets, turned into poses the way the KITTI devkit does, give the GT camera motion.
#[test]
fn oxts_poses_reproduce_gt_camera_poses() {
    let d = drive();
    let calib = Calibration::load_dir(&d.date_dir).unwrap();
    let packets: Vec<_> = (0..d.frames)
        .map(|f| fd_kitti::oxts::read_oxts(&d.oxts_path(f)).unwrap())
        .collect();
    let imu0_from_imu = fd_kitti::oxts::poses_from_packets(&packets);
    let from_oxts = fd_kitti::oxts::camera_poses(&calib, &imu0_from_imu, Camera::Left).unwrap();
    let gt = read_poses(&d.poses_path());
    for (frame, (a, b)) in from_oxts.iter().zip(&gt).enumerate() {
        let dt = (a.fixed_view::<3, 1>(0, 3) - b.fixed_view::<3, 1>(0, 3)).norm();
        let dr = (a.fixed_view::<3, 3>(0, 0) - b.fixed_view::<3, 3>(0, 0))
            .abs()
            .max();
        assert!(dt < 1e-4 && dr < 1e-5, "frame {frame}: {dt} m, {dr}");
    }
    // About a metre per frame, forward along camera z, ground level unchanged.
    let last = gt[d.frames - 1].fixed_view::<3, 1>(0, 3).into_owned();
    let step = last.norm() / (d.frames - 1) as f64;
    assert!((0.85..1.15).contains(&step), "{step} m/frame");
    assert!(last.z > 0.9 * last.norm() && last.y.abs() < 1e-9, "{last}");
    // The packets' velocities say the same (10 Hz).
    let speed = (packets[5].vn.powi(2) + packets[5].ve.powi(2)).sqrt();
    assert!((speed * 0.1 - step).abs() < 0.15, "{speed} m/s");
}
