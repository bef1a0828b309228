//! Depth maps back-projected to 3-D points, written as PLY or KITTI velodyne `.bin`.
//!
//! Pixel convention: pixel (row r, column c) of a map has its centre at image coordinates
//! (u, v) = (c, r) — fd-geom's `Centered` convention, so projecting an exported point with
//! `Calibration::image_from_velo` and rounding u and v to the nearest integer gives back (c, r).
//! (monodepth2's ground-truth export instead takes `round(u) − 1`, the MATLAB devkit's
//! one-based habit; that offset belongs to the GT generator, not to this exporter.)
//!
//! Depth convention: a pixel's depth `w` is the third homogeneous coordinate of
//! `P_rect_0X · [X_rect; 1]`, i.e. the z of the point in camera X's rectified frame (what
//! monodepth2's `generate_depth_map` stores). Back-projection inverts that projection exactly:
//! `X_rect = K⁻¹ · (w·(u, v, 1)ᵀ − P_rect[:, 3])` with `K` the left 3×3 of `P_rect_0X`; for the
//! usual `P_rect` this is the pinhole back-projection shifted by the baseline `b_x = −P[0,3]/f_x`.

use crate::atomic::write_atomic;
use crate::calib::{rigid_from, Calibration, Camera};
use crate::image_io::{rgb_size, RgbImage};
use crate::velodyne::write_bin;
use crate::KittiError;
use fd_geom::{DepthMap, GeomError, PointCloud};
use nalgebra::{Matrix3, Matrix3x4, Matrix4, Vector3, Vector4};
use std::path::Path;

/// `camX_from_rect`: rectified camera 0 → the rectified frame of `cam`, a pure translation
/// `t = K⁻¹·P_rect[:, 3]` where `K` is the left 3×3 of `P_rect_0X`, so that
/// `P_rect_0X = K·[I | t]`. For the usual `P_rect` (only `P[0,3]` non-zero) this is
/// `t = (−b_x, 0, 0)` with `b_x = −P[0,3]/f_x`, as KITTI's readme describes the baseline.
pub fn camera_from_rect(calib: &Calibration, cam: Camera) -> Result<Matrix4<f64>, KittiError> {
    let c = calib.camera(cam)?;
    let (k_inv, p4) = split_projection(&c.p_rect).ok_or_else(|| {
        KittiError::malformed(
            &calib.cam_to_cam_path,
            format!(
                "P_rect_{:02} has a singular left 3x3 (intrinsics)",
                cam.index()
            ),
        )
    })?;
    Ok(rigid_from(&Matrix3::identity(), &(k_inv * p4)))
}

/// `(K⁻¹, P[:, 3])` of a 3×4 projection, `None` when `K` is singular.
fn split_projection(p: &Matrix3x4<f64>) -> Option<(Matrix3<f64>, Vector3<f64>)> {
    let k: Matrix3<f64> = p.fixed_view::<3, 3>(0, 0).into_owned();
    let k_inv = k.try_inverse()?;
    Some((k_inv, Vector3::new(p[(0, 3)], p[(1, 3)], p[(2, 3)])))
}

/// The frame exported points are expressed in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum PointFrame {
    /// Rectified camera 0 (after `R_rect_00`): x right, y down, z forward, metres; what
    /// `P_rect_0X` projects from.
    #[default]
    Rect,
    /// The rectified frame of the depth map's own camera (rect shifted by its baseline).
    Camera,
    /// Velodyne: x forward, y left, z up, metres (through the inverse of `R_rect_00 · [R|T]`).
    Velodyne,
}

/// Back-projected points, with the pixel each came from and optional colours.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ColoredCloud {
    /// Point coordinates in `frame`, metres.
    pub points_m: Vec<[f32; 3]>,
    /// The source pixel `(row, col)` of each point.
    pub pixels: Vec<[u32; 2]>,
    /// Per-point RGB, when an image was given.
    pub colors: Option<Vec<[u8; 3]>>,
    /// The frame of `points_m`.
    pub frame: PointFrame,
}

impl ColoredCloud {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.points_m.len()
    }

    /// True when there are no points.
    pub fn is_empty(&self) -> bool {
        self.points_m.is_empty()
    }
}

/// Back-projects every valid pixel (depth > 0 and finite) of `depth` through the 3×4 projection
/// `p_rect` (whatever resolution it is for; it must match the map) into the frame `p_rect`
/// projects from, in row-major pixel order. With `image`, which must have the map's size, each
/// point gets its pixel's colour.
pub fn backproject_with_projection(
    depth: &DepthMap,
    p_rect: &Matrix3x4<f64>,
    image: Option<&RgbImage>,
) -> Result<ColoredCloud, GeomError> {
    let (k_inv, p4) = split_projection(p_rect).ok_or_else(|| {
        GeomError::InvalidParameter("projection matrix has a singular left 3x3".into())
    })?;
    if let Some(img) = image {
        if rgb_size(img) != depth.size() {
            return Err(GeomError::SizeMismatch {
                what: "colour image vs depth map".into(),
                expected: depth.size().to_string(),
                found: rgb_size(img).to_string(),
            });
        }
    }
    let mut out = ColoredCloud {
        colors: image.map(|_| Vec::new()),
        ..ColoredCloud::default()
    };
    let w = depth.width();
    for (i, &d) in depth.as_slice().iter().enumerate() {
        if !(d > 0.0 && d.is_finite()) {
            continue;
        }
        let (r, c) = (i / w, i % w);
        let d = f64::from(d);
        let x = k_inv * (Vector3::new(c as f64 * d, r as f64 * d, d) - p4);
        out.points_m.push([x.x as f32, x.y as f32, x.z as f32]);
        out.pixels.push([r as u32, c as u32]);
        if let (Some(colors), Some(img)) = (out.colors.as_mut(), image) {
            colors.push(img.get_pixel(c as u32, r as u32).0);
        }
    }
    Ok(out)
}

/// Back-projects a metric depth map of camera `cam` at its native size (`S_rect_0X`) and
/// expresses the points in `frame`; optional per-point colours from `image` (same size).
pub fn backproject(
    depth_m: &DepthMap,
    calib: &Calibration,
    cam: Camera,
    frame: PointFrame,
    image: Option<&RgbImage>,
) -> Result<ColoredCloud, KittiError> {
    let c = calib.camera(cam)?;
    if depth_m.size() != c.size {
        return Err(KittiError::malformed(
            &calib.cam_to_cam_path,
            format!(
                "depth map is {}x{} but S_rect_{:02} says {}x{}; resize it to the native size first",
                depth_m.width(),
                depth_m.height(),
                cam.index(),
                c.size.width,
                c.size.height
            ),
        ));
    }
    let mut cloud = backproject_with_projection(depth_m, &c.p_rect, image)
        .map_err(|e| KittiError::malformed(&calib.cam_to_cam_path, e.to_string()))?;
    let transform = match frame {
        PointFrame::Rect => None,
        PointFrame::Camera => Some(camera_from_rect(calib, cam)?),
        PointFrame::Velodyne => Some(velo_from_rect(calib)?),
    };
    if let Some(m) = transform {
        for p in &mut cloud.points_m {
            let v = m * Vector4::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]), 1.0);
            *p = [v.x as f32, v.y as f32, v.z as f32];
        }
    }
    cloud.frame = frame;
    Ok(cloud)
}

/// `velo_from_rect`: the inverse of `R_rect_00 · [R|T]` (a general inverse, since the rounded
/// `R_rect_00` of a file is not exactly orthonormal).
pub fn velo_from_rect(calib: &Calibration) -> Result<Matrix4<f64>, KittiError> {
    (calib.rect_from_cam0() * calib.cam0_from_velo)
        .try_inverse()
        .ok_or_else(|| {
            KittiError::malformed(
                &calib.cam_to_cam_path,
                "R_rect_00 · [R|T] (velodyne → rectified camera) is singular",
            )
        })
}

/// PLY encodings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum PlyFormat {
    /// `binary_little_endian 1.0`.
    #[default]
    BinaryLittleEndian,
    /// `ascii 1.0`.
    Ascii,
}

/// The PLY header for `n` vertices, with `red green blue` properties when `with_color`.
pub fn ply_header(n: usize, with_color: bool, format: PlyFormat, frame: PointFrame) -> String {
    let fmt = match format {
        PlyFormat::BinaryLittleEndian => "binary_little_endian",
        PlyFormat::Ascii => "ascii",
    };
    let mut h = format!(
        "ply\nformat {fmt} 1.0\ncomment fusiondepth point cloud, frame {frame:?}, metres\n\
         element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
    );
    if with_color {
        h.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    h.push_str("end_header\n");
    h
}

/// Writes a cloud as PLY (`x y z [red green blue]`), atomically.
pub fn write_ply(path: &Path, cloud: &ColoredCloud, format: PlyFormat) -> Result<(), KittiError> {
    let colors = cloud.colors.as_deref();
    if colors.is_some_and(|c| c.len() != cloud.points_m.len()) {
        return Err(KittiError::malformed(
            path,
            "cloud has a different number of colours than points",
        ));
    }
    let header = ply_header(cloud.len(), colors.is_some(), format, cloud.frame);
    write_atomic(path, |w| {
        w.write_all(header.as_bytes())?;
        for (i, p) in cloud.points_m.iter().enumerate() {
            let rgb = colors.map(|c| c[i]);
            match format {
                PlyFormat::BinaryLittleEndian => {
                    for v in p {
                        w.write_all(&v.to_le_bytes())?;
                    }
                    if let Some(rgb) = rgb {
                        w.write_all(&rgb)?;
                    }
                }
                PlyFormat::Ascii => match rgb {
                    Some([r, g, b]) => writeln!(w, "{} {} {} {r} {g} {b}", p[0], p[1], p[2])?,
                    None => writeln!(w, "{} {} {}", p[0], p[1], p[2])?,
                },
            }
        }
        Ok(())
    })
}

/// The fourth value of the points of an exported KITTI `.bin`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum Reflectance {
    /// Always 0.
    #[default]
    Zero,
    /// The pixel's grey value (BT.601 luma of its RGB) in [0, 1]; needs colours.
    Grey,
}

/// Writes a cloud as a KITTI `.bin` (x, y, z, reflectance as little-endian f32), atomically.
/// The cloud should be in the velodyne frame for other tools to read it as a scan.
pub fn write_kitti_bin(
    path: &Path,
    cloud: &ColoredCloud,
    reflectance: Reflectance,
) -> Result<(), KittiError> {
    if cloud.frame != PointFrame::Velodyne {
        tracing::warn!(
            "{}: writing a KITTI .bin in the {:?} frame, not the velodyne frame",
            path.display(),
            cloud.frame
        );
    }
    let grey: Option<&[[u8; 3]]> = match reflectance {
        Reflectance::Zero => None,
        Reflectance::Grey => Some(cloud.colors.as_deref().ok_or_else(|| {
            KittiError::malformed(path, "grey reflectance needs a cloud with colours")
        })?),
    };
    if grey.is_some_and(|c| c.len() != cloud.points_m.len()) {
        return Err(KittiError::malformed(
            path,
            "cloud has a different number of colours than points",
        ));
    }
    let points = cloud
        .points_m
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let refl = grey.map_or(0.0, |c| {
                let [r, g, b] = c[i].map(f32::from);
                (0.299 * r + 0.587 * g + 0.114 * b) / 255.0
            });
            [p[0], p[1], p[2], refl]
        })
        .collect();
    write_bin(path, &PointCloud::new(points))
}
