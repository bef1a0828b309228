//! OXTS (GPS/IMU) packets of a synthetic drive.
//!
//! The IMU pose of each frame is the camera-2 pose composed with the rig calibration
//! (`cam2 ← velo ← imu`). Frame 0 is placed at the start of KITTI's 2011_09_26_drive_0001 in
//! Karlsruhe, with the scene's vertical as "up" and a seeded heading, and
//! `fd_kitti::oxts::packets_from_poses` turns the trajectory into packets, so the devkit's
//! `oxts → pose` conversion (`fd_kitti::oxts::{poses_from_packets, camera_poses}`) gives back
//! the ground-truth camera poses.

use crate::scene::Scene;
use fd_kitti::oxts::{packets_from_poses, rigid_inverse, rpy_from_rotation, GeoOrigin, OxtsPacket};
use nalgebra::{Matrix3, Matrix4};

/// Frame period, seconds (10 Hz).
pub const FRAME_PERIOD_S: f64 = 0.1;

/// scene → east-north-up rotation for a scene whose +z points at `heading` (radians from east).
pub(crate) fn enu_from_scene(heading: f64) -> Matrix3<f64> {
    let (s, c) = heading.sin_cos();
    // Columns: scene x (right), y (down), z (forward) in ENU.
    Matrix3::new(s, 0.0, c, -c, 0.0, s, 0.0, -1.0, 0.0)
}

/// Where frame 0's IMU sits on the earth: Karlsruhe, level in the scene, heading from the seed.
pub fn geo_origin(scene: &Scene) -> GeoOrigin {
    let imu0 = scene.scene_from_imu(0);
    let r = enu_from_scene(scene.enu_heading_rad) * imu0.fixed_view::<3, 3>(0, 0);
    let (roll, pitch, yaw) = rpy_from_rotation(&r);
    GeoOrigin {
        roll,
        pitch,
        yaw,
        ..GeoOrigin::KARLSRUHE
    }
}

/// The OXTS packet of every frame of the scene's drive.
pub fn oxts_packets(scene: &Scene) -> Vec<OxtsPacket> {
    let first = scene.scene_from_imu(0);
    // The calibration's rounded rotations make this affine, not exactly rigid.
    let imu0_from_scene = first.try_inverse().unwrap_or_else(|| rigid_inverse(&first));
    let poses: Vec<Matrix4<f64>> = (0..scene.frames())
        .map(|k| imu0_from_scene * scene.scene_from_imu(k))
        .collect();
    packets_from_poses(&poses, &geo_origin(scene), FRAME_PERIOD_S)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn enu_frame_is_a_rotation_with_forward_at_heading() {
        let r = enu_from_scene(0.3);
        assert!((r.determinant() - 1.0).abs() < 1e-12);
        let fwd = r * Vector3::new(0.0, 0.0, 1.0);
        assert!((fwd - Vector3::new(0.3f64.cos(), 0.3f64.sin(), 0.0)).norm() < 1e-12);
        assert!((r * Vector3::new(0.0, -1.0, 0.0) - Vector3::z()).norm() < 1e-12);
    }
}
