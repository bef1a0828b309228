//! Depth maps back-projected to point clouds, written as PLY or KITTI `.bin`.
//!
//! Pixel convention: pixel (row r, column c) of a map has its centre at image coordinates
//! (u, v) = (c, r), the same as fd-geom's projection and `Calibration::image_from_velo` followed by
//! rounding to the nearest pixel.

use crate::calib::{rigid_from, Calibration, Camera};
use crate::KittiError;
use nalgebra::{Matrix3, Matrix4, Vector3};

/// `camX_from_rect`: rectified camera 0 → the rectified frame of `cam`, a pure translation
/// `t = K⁻¹·P_rect[:, 3]` where `K` is the left 3×3 of `P_rect_0X`, so that
/// `P_rect_0X = K·[I | t]`. For the usual `P_rect` (only `P[0,3]` non-zero) this is
/// `t = (−b_x, 0, 0)` with `b_x = −P[0,3]/f_x`, as KITTI's readme describes the baseline.
pub fn camera_from_rect(calib: &Calibration, cam: Camera) -> Result<Matrix4<f64>, KittiError> {
    let c = calib.camera(cam)?;
    let k: Matrix3<f64> = c.p_rect.fixed_view::<3, 3>(0, 0).into_owned();
    let k_inv = k.try_inverse().ok_or_else(|| {
        KittiError::malformed(
            &calib.cam_to_cam_path,
            format!(
                "P_rect_{:02} has a singular left 3x3 (intrinsics)",
                cam.index()
            ),
        )
    })?;
    let t = k_inv * Vector3::new(c.p_rect[(0, 3)], c.p_rect[(1, 3)], c.p_rect[(2, 3)]);
    Ok(rigid_from(&Matrix3::identity(), &t))
}
