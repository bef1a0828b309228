//! One camera's calibration as inference needs it, from any of the three sources users have:
//! a KITTI raw date folder, a KITTI object calibration file, or plain pinhole intrinsics with a
//! 4×4 velodyne→camera extrinsic.
//!
//! Frames: **velodyne** (x forward, y left, z up), **rect** (the frame `p_rect` projects from:
//! KITTI's rectified camera 0; for plain intrinsics the camera itself), **image** (pixel
//! column `u`, row `v`; pixel (r, c) is centred on (u, v) = (c, r)).

use std::path::Path;

use fd_geom::ImageSize;
use fd_kitti::calib::Calibration;
use fd_kitti::object::ObjectCalib;
use fd_kitti::Camera;
use nalgebra::{Matrix3, Matrix3x4, Matrix4, Vector3};

use crate::InferError;

/// A camera with its LiDAR extrinsics.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraCalib {
    /// The camera's 3×4 projection from the rect frame (KITTI `P_rect_0X` / `P2`; `[K | 0]` for
    /// plain intrinsics), in pixels of the native image.
    pub p_rect: Matrix3x4<f64>,
    /// Velodyne → rect frame (`R_rect_00 · [R|T]`, or the given extrinsic).
    pub rect_from_velo: Matrix4<f64>,
    /// `p_rect · rect_from_velo`, composed in numpy's order for KITTI sources so projected depths
    /// are bit-identical to the training pipeline's.
    pub image_from_velo: Matrix3x4<f64>,
    /// The image size the calibration was made for (`S_rect_0X`), when the source has one.
    pub image_size: Option<ImageSize>,
    /// Where it came from, for messages (file and key).
    pub source: String,
}

fn check_finite(m: &[f64], source: &str, what: &str) -> Result<(), InferError> {
    if m.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(InferError::BadCalibration {
            calib: source.to_owned(),
            reason: format!("{what} holds a non-finite value"),
        })
    }
}

impl CameraCalib {
    /// Camera `cam` of a KITTI raw calibration (image size from `S_rect_0X`).
    pub fn from_kitti_raw(calib: &Calibration, cam: Camera) -> Result<Self, InferError> {
        let c = calib.camera(cam)?;
        Ok(Self {
            p_rect: c.p_rect,
            rect_from_velo: calib.rect_from_cam0() * calib.cam0_from_velo,
            image_from_velo: calib.image_from_velo(cam)?,
            image_size: Some(c.size),
            source: format!(
                "{} (S_rect_{:02})",
                calib.cam_to_cam_path.display(),
                cam.index()
            ),
        })
    }

    /// Reads a KITTI raw date folder (`calib_cam_to_cam.txt`, `calib_velo_to_cam.txt`).
    pub fn load_kitti_raw_dir(date_dir: &Path, cam: Camera) -> Result<Self, InferError> {
        Self::from_kitti_raw(&Calibration::load_dir(date_dir)?, cam)
    }

    /// Camera `cam` of a KITTI object calibration (no image size: the file has none).
    pub fn from_kitti_object(calib: &ObjectCalib, cam: Camera) -> Self {
        Self {
            p_rect: *calib.p_rect(cam),
            rect_from_velo: calib.rect_from_velo(),
            image_from_velo: calib.image_from_velo(cam),
            image_size: None,
            source: format!("{} (P{})", calib.path.display(), cam.index()),
        }
    }

    /// Reads a KITTI object calibration file (`calib/%06d.txt`).
    pub fn load_kitti_object_file(path: &Path, cam: Camera) -> Result<Self, InferError> {
        Ok(Self::from_kitti_object(&ObjectCalib::read(path)?, cam))
    }

    /// A pinhole camera `fx, fy, cx, cy` (pixels of the native image) with the 4×4
    /// `cam_from_velo` (velodyne → camera: x right, y down, z forward). `image_size`, when
    /// known, is checked against every image. `name` appears in messages.
    pub fn from_intrinsics(
        [fx, fy, cx, cy]: [f64; 4],
        cam_from_velo: Matrix4<f64>,
        image_size: Option<ImageSize>,
        name: &str,
    ) -> Result<Self, InferError> {
        check_finite(&[fx, fy, cx, cy], name, "the intrinsics")?;
        check_finite(cam_from_velo.as_slice(), name, "the extrinsic")?;
        if fx <= 0.0 || fy <= 0.0 {
            return Err(InferError::BadCalibration {
                calib: name.to_owned(),
                reason: format!("focal lengths must be positive (fx = {fx}, fy = {fy})"),
            });
        }
        let last = [
            cam_from_velo[(3, 0)],
            cam_from_velo[(3, 1)],
            cam_from_velo[(3, 2)],
            cam_from_velo[(3, 3)],
        ];
        let rot: Matrix3<f64> = cam_from_velo.fixed_view::<3, 3>(0, 0).into_owned();
        if last != [0.0, 0.0, 0.0, 1.0] || rot.determinant().abs() < 1e-6 {
            return Err(InferError::BadCalibration {
                calib: name.to_owned(),
                reason: "the extrinsic must be a 4x4 rigid transform with last row 0 0 0 1".into(),
            });
        }
        let k = Matrix3::new(fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0);
        let mut p_rect = Matrix3x4::zeros();
        p_rect.fixed_view_mut::<3, 3>(0, 0).copy_from(&k);
        Ok(Self {
            p_rect,
            rect_from_velo: cam_from_velo,
            image_from_velo: fd_geom::projection::compose_image_from_velo(
                &p_rect,
                &Matrix4::identity(),
                &cam_from_velo,
            ),
            image_size,
            source: name.to_owned(),
        })
    }

    /// A camera known only by its 3×3 pixel intrinsics `k` for an image of `image_size`, as a
    /// KITTI depth-completion frame is (its LiDAR comes already projected): `p_rect = [K | 0]`
    /// and an identity extrinsic, so the "velodyne" frame of point clouds is the camera frame.
    /// `name` (the intrinsics file) appears in messages.
    pub fn from_k(k: &Matrix3<f64>, image_size: ImageSize, name: &str) -> Result<Self, InferError> {
        check_finite(k.as_slice(), name, "the intrinsics")?;
        if !(k[(0, 0)] > 0.0 && k[(1, 1)] > 0.0) {
            return Err(InferError::BadCalibration {
                calib: name.to_owned(),
                reason: format!(
                    "focal lengths must be positive (fx = {}, fy = {})",
                    k[(0, 0)],
                    k[(1, 1)]
                ),
            });
        }
        if k[(1, 0)] != 0.0 || k[(2, 0)] != 0.0 || k[(2, 1)] != 0.0 || k[(2, 2)] != 1.0 {
            return Err(InferError::BadCalibration {
                calib: name.to_owned(),
                reason: "K must be upper triangular with last row 0 0 1".into(),
            });
        }
        let mut p_rect = Matrix3x4::zeros();
        p_rect.fixed_view_mut::<3, 3>(0, 0).copy_from(k);
        Ok(Self {
            p_rect,
            rect_from_velo: Matrix4::identity(),
            image_from_velo: p_rect,
            image_size: Some(image_size),
            source: name.to_owned(),
        })
    }

    /// `(fx, fy, cx, cy)` of `p_rect` in pixels.
    pub fn intrinsics_px(&self) -> [f64; 4] {
        let p = &self.p_rect;
        [p[(0, 0)], p[(1, 1)], p[(0, 2)], p[(1, 2)]]
    }

    /// Velodyne ← rect frame (general inverse: a rounded `R_rect_00` is not exactly orthonormal).
    pub fn velo_from_rect(&self) -> Result<Matrix4<f64>, InferError> {
        self.rect_from_velo
            .try_inverse()
            .ok_or_else(|| InferError::BadCalibration {
                calib: self.source.clone(),
                reason: "the velodyne → camera transform is singular".into(),
            })
    }

    /// The camera's own rectified frame ← rect: the translation `K⁻¹ · p_rect[:, 3]`.
    pub fn camera_from_rect(&self) -> Result<Matrix4<f64>, InferError> {
        let k: Matrix3<f64> = self.p_rect.fixed_view::<3, 3>(0, 0).into_owned();
        let k_inv = k.try_inverse().ok_or_else(|| InferError::BadCalibration {
            calib: self.source.clone(),
            reason: "the left 3x3 of the projection (intrinsics) is singular".into(),
        })?;
        let t = k_inv
            * Vector3::new(
                self.p_rect[(0, 3)],
                self.p_rect[(1, 3)],
                self.p_rect[(2, 3)],
            );
        Ok(fd_kitti::calib::rigid_from(&Matrix3::identity(), &t))
    }

    /// Checks that an image of `size` (named `image` in messages) fits this calibration: the
    /// size equals `image_size` when that is known, and the principal point lies inside.
    pub fn check_image(&self, size: ImageSize, image: &str) -> Result<(), InferError> {
        if let Some(expected) = self.image_size {
            if expected != size {
                return Err(InferError::ImageSizeMismatch {
                    image: image.to_owned(),
                    found: size,
                    expected,
                    calib: self.source.clone(),
                });
            }
        }
        let [_, _, cx, cy] = self.intrinsics_px();
        let inside =
            (0.0..size.width as f64).contains(&cx) && (0.0..size.height as f64).contains(&cy);
        if !inside {
            return Err(InferError::PrincipalPointOutside {
                image: image.to_owned(),
                cx,
                cy,
                size,
                calib: self.source.clone(),
            });
        }
        Ok(())
    }
}
