//! The KITTI 2011_09_26 sensor rig and pinhole cameras derived from `P_rect_0X`.
//!
//! Frames: **rect0** is camera 0 after `R_rect_00` (what `P_rect_0X` projects from); the frame of
//! rectified camera X ("camX") has the same axes, shifted: `X_camX = X_rect0 + t_X` with
//! `t_X = K⁻¹ · P_rect_0X[:, 3]`. Its depth is `z_camX = w`, the third homogeneous coordinate
//! `P_rect_0X` gives, so a renderer that casts `X_camX = z · K⁻¹ (u, v, 1)` and a projection that
//! applies `P_rect_0X · R_rect_00 · [R|T]` to velodyne points agree exactly.

use crate::SynthError;
use fd_geom::ImageSize;
use fd_kitti::calib::{rigid_from, RectifiedCamera};
use fd_kitti::{Calibration, Camera};
use nalgebra::{Matrix3, Matrix3x4, Matrix4, Vector3};
use std::path::PathBuf;

/// KITTI raw's native image size for 2011_09_26.
pub const NATIVE_SIZE: ImageSize = ImageSize::new(1242, 375);

/// `P_rect_00` … `P_rect_03` of 2011_09_26 (row-major 3×4, at 1242×375).
const P_RECT: [[f64; 12]; 4] = [
    [
        7.215377e+02,
        0.0,
        6.095593e+02,
        0.0,
        0.0,
        7.215377e+02,
        1.728540e+02,
        0.0,
        0.0,
        0.0,
        1.0,
        0.0,
    ],
    [
        7.215377e+02,
        0.0,
        6.095593e+02,
        -3.875744e+02,
        0.0,
        7.215377e+02,
        1.728540e+02,
        0.0,
        0.0,
        0.0,
        1.0,
        0.0,
    ],
    [
        7.215377e+02,
        0.0,
        6.095593e+02,
        4.485728e+01,
        0.0,
        7.215377e+02,
        1.728540e+02,
        2.163791e-01,
        0.0,
        0.0,
        1.0,
        2.745884e-03,
    ],
    [
        7.215377e+02,
        0.0,
        6.095593e+02,
        -3.395242e+02,
        0.0,
        7.215377e+02,
        1.728540e+02,
        2.199936e+00,
        0.0,
        0.0,
        1.0,
        2.729905e-03,
    ],
];

/// `R_rect_00` of 2011_09_26 (row-major).
const R_RECT_00: [f64; 9] = [
    9.999239e-01,
    9.837760e-03,
    -7.445048e-03,
    -9.869795e-03,
    9.999421e-01,
    -4.278459e-03,
    7.402527e-03,
    4.351614e-03,
    9.999631e-01,
];

/// `calib_velo_to_cam.txt` of 2011_09_26: velodyne → camera 0.
const VELO_TO_CAM_R: [f64; 9] = [
    7.533745e-03,
    -9.999714e-01,
    -6.166020e-04,
    1.480249e-02,
    7.280733e-04,
    -9.998902e-01,
    9.998621e-01,
    7.523790e-03,
    1.480755e-02,
];
const VELO_TO_CAM_T: [f64; 3] = [-4.069766e-03, -7.631618e-02, -2.717806e-01];

/// `calib_imu_to_velo.txt` of 2011_09_26: IMU/GPS → velodyne.
const IMU_TO_VELO_R: [f64; 9] = [
    9.999976e-01,
    7.553071e-04,
    -2.035826e-03,
    -7.854027e-04,
    9.998898e-01,
    -1.482298e-02,
    2.024406e-03,
    1.482454e-02,
    9.998881e-01,
];
const IMU_TO_VELO_T: [f64; 3] = [-8.086759e-01, 3.195559e-01, -7.997231e-01];

/// Rounds to the 7 significant digits KITTI's `%e` files keep, so what is rendered is exactly
/// what a reader of the written files gets back.
pub(crate) fn kitti_round(x: f64) -> f64 {
    format!("{x:.6e}").parse().unwrap_or(x)
}

/// The 2011_09_26 calibration with the camera matrices rescaled to `size`:
/// `P' = diag(W/1242, H/375, 1) · P_rect_0X` (so the native size gives the real values), every
/// entry rounded as the calibration files store it.
pub fn kitti_calibration(size: ImageSize) -> Calibration {
    let sx = size.width as f64 / NATIVE_SIZE.width as f64;
    let sy = size.height as f64 / NATIVE_SIZE.height as f64;
    let mut cameras: [Option<RectifiedCamera>; 4] = Default::default();
    for (i, p) in P_RECT.iter().enumerate() {
        let mut m = Matrix3x4::from_row_slice(p);
        for c in 0..4 {
            m[(0, c)] = kitti_round(m[(0, c)] * sx);
            m[(1, c)] = kitti_round(m[(1, c)] * sy);
        }
        cameras[i] = Some(RectifiedCamera { p_rect: m, size });
    }
    Calibration {
        r_rect_00: Matrix3::from_row_slice(&R_RECT_00),
        cameras,
        cam0_from_velo: rigid_from(
            &Matrix3::from_row_slice(&VELO_TO_CAM_R),
            &Vector3::from_row_slice(&VELO_TO_CAM_T),
        ),
        velo_from_imu: Some(rigid_from(
            &Matrix3::from_row_slice(&IMU_TO_VELO_R),
            &Vector3::from_row_slice(&IMU_TO_VELO_T),
        )),
        cam_to_cam_path: PathBuf::from("<fd-synth built-in 2011_09_26 calibration>"),
    }
}

/// A rectified pinhole camera: intrinsics, image size and where its optical centre sits
/// relative to rect0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PinholeCamera {
    /// Focal length along u, pixels.
    pub fx: f64,
    /// Focal length along v, pixels.
    pub fy: f64,
    /// Principal point u (pixel (r, c) has its centre at u = c).
    pub cx: f64,
    /// Principal point v (centre of row r is v = r).
    pub cy: f64,
    /// Image size.
    pub size: ImageSize,
    /// `t` with `X_cam = X_rect0 + t` (metres): `K⁻¹ · P_rect[:, 3]`.
    pub cam_from_rect0_m: Vector3<f64>,
}

impl PinholeCamera {
    /// Decomposes `P_rect = K [I | t]`; fails unless `P` has that form (no skew, last row
    /// `0 0 1 *`), which every rectified KITTI camera does.
    pub fn from_rectified(cam: &RectifiedCamera) -> Result<Self, SynthError> {
        let p = &cam.p_rect;
        if p[(0, 1)] != 0.0
            || p[(1, 0)] != 0.0
            || p[(2, 0)] != 0.0
            || p[(2, 1)] != 0.0
            || p[(2, 2)] != 1.0
            || p[(0, 0)] <= 0.0
            || p[(1, 1)] <= 0.0
        {
            return Err(SynthError::Config(format!(
                "P_rect is not of the form K [I | t] with a skew-free K: {p}"
            )));
        }
        let (fx, fy, cx, cy) = (p[(0, 0)], p[(1, 1)], p[(0, 2)], p[(1, 2)]);
        let tz = p[(2, 3)];
        let ty = (p[(1, 3)] - cy * tz) / fy;
        let tx = (p[(0, 3)] - cx * tz) / fx;
        Ok(Self {
            fx,
            fy,
            cx,
            cy,
            size: cam.size,
            cam_from_rect0_m: Vector3::new(tx, ty, tz),
        })
    }

    /// The camera-frame ray through pixel coordinates (u, v), scaled to z = 1.
    #[inline]
    pub fn ray_dir(&self, u: f64, v: f64) -> Vector3<f64> {
        Vector3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }

    /// Pixel coordinates (u, v) of a camera-frame point in front of the camera.
    pub fn project(&self, p: &Vector3<f64>) -> Option<(f64, f64)> {
        (p.z > 0.0).then(|| (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }
}

/// Homogeneous translation.
pub(crate) fn translation(t: &Vector3<f64>) -> Matrix4<f64> {
    rigid_from(&Matrix3::identity(), t)
}

/// Derived rig transforms (all homogeneous 4×4).
#[derive(Debug, Clone)]
pub(crate) struct Rig {
    pub calib: Calibration,
    pub cams: [PinholeCamera; 4],
}

impl Rig {
    pub fn new(calib: Calibration) -> Result<Self, SynthError> {
        let mut cams = Vec::with_capacity(4);
        for cam in Camera::ALL {
            cams.push(PinholeCamera::from_rectified(calib.camera(cam)?)?);
        }
        let cams: [PinholeCamera; 4] = [cams[0], cams[1], cams[2], cams[3]];
        Ok(Self { calib, cams })
    }

    pub fn camera(&self, cam: Camera) -> &PinholeCamera {
        &self.cams[cam.index()]
    }

    /// camX → cam2 (a pure translation `t_2 − t_X`).
    pub fn cam2_from_cam(&self, cam: Camera) -> Matrix4<f64> {
        translation(&(self.cams[2].cam_from_rect0_m - self.camera(cam).cam_from_rect0_m))
    }

    /// velodyne → cam2: `T(t_2) · R_rect_00 · [R|T]` (affine; the file's R is rounded, so not
    /// exactly orthonormal, and the renderer uses it as is).
    pub fn cam2_from_velo(&self) -> Matrix4<f64> {
        translation(&self.cams[2].cam_from_rect0_m)
            * self.calib.rect_from_cam0()
            * self.calib.cam0_from_velo
    }

    /// IMU → cam2.
    pub fn cam2_from_imu(&self) -> Matrix4<f64> {
        let velo_from_imu = self.calib.velo_from_imu.unwrap_or_else(Matrix4::identity);
        self.cam2_from_velo() * velo_from_imu
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector4;

    #[test]
    fn camera_frame_reproduces_p_rect() {
        for size in [NATIVE_SIZE, ImageSize::new(320, 96)] {
            let calib = kitti_calibration(size);
            for cam in Camera::ALL {
                let rc = calib.camera(cam).unwrap();
                let pc = PinholeCamera::from_rectified(rc).unwrap();
                let x_rect = Vector3::new(3.0, -1.2, 17.0);
                let h = rc.p_rect * Vector4::new(x_rect.x, x_rect.y, x_rect.z, 1.0);
                let x_cam = x_rect + pc.cam_from_rect0_m;
                let (u, v) = pc.project(&x_cam).unwrap();
                assert!((u - h.x / h.z).abs() < 1e-9 && (v - h.y / h.z).abs() < 1e-9);
                assert!((x_cam.z - h.z).abs() < 1e-12);
            }
        }
        let c2 = PinholeCamera::from_rectified(
            kitti_calibration(NATIVE_SIZE).camera(Camera::Left).unwrap(),
        )
        .unwrap();
        assert_eq!(c2.fx, 721.5377);
        assert_eq!(c2.cx, 609.5593);
        assert_eq!(c2.cy, 172.854);
    }

    #[test]
    fn rounding_is_idempotent() {
        let calib = kitti_calibration(ImageSize::new(333, 101));
        for cam in Camera::ALL {
            let p = calib.camera(cam).unwrap().p_rect;
            assert!(p.iter().all(|&x| kitti_round(x) == x));
        }
    }
}
