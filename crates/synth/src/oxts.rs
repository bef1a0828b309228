//! OXTS (GPS/IMU) packets and `timestamps.txt` for a synthetic drive.
//!
//! The IMU pose of each frame is the camera-2 pose composed with the rig calibration
//! (`cam2 ← velo ← imu`), placed in an east-north-up frame and written in KITTI's form: latitude
//! and longitude through the Mercator projection with scale `cos(lat0)` (what pykitti and
//! monodepth2 invert), altitude, and roll/pitch/yaw with `R = Rz(yaw)·Ry(pitch)·Rx(roll)`.
//! Velocities, accelerations and rates come from central differences at 10 Hz.

use crate::scene::Scene;
use nalgebra::{Matrix3, Matrix4, Vector3};

/// Earth radius of KITTI's Mercator conversion, metres.
pub const EARTH_RADIUS_M: f64 = 6_378_137.0;
/// Latitude of the first frame (Karlsruhe), degrees.
pub const ORIGIN_LAT_DEG: f64 = 49.011_212_804_408;
/// Longitude of the first frame, degrees.
pub const ORIGIN_LON_DEG: f64 = 8.422_885_041_796_9;
/// Altitude of the first frame, metres.
pub const ORIGIN_ALT_M: f64 = 112.83;
/// Frame period, seconds.
pub const FRAME_PERIOD_S: f64 = 0.1;
const GRAVITY_MPS2: f64 = 9.81;

/// The 30 values of one OXTS line, in KITTI's order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OxtsRecord {
    /// Latitude, longitude (degrees), altitude (m).
    pub lat_lon_alt: [f64; 3],
    /// Roll, pitch, yaw (radians).
    pub roll_pitch_yaw: [f64; 3],
    /// vn, ve, vf, vl, vu (m/s).
    pub velocity: [f64; 5],
    /// ax, ay, az, af, al, au (m/s², including gravity as an accelerometer reads it).
    pub acceleration: [f64; 6],
    /// wx, wy, wz, wf, wl, wu (rad/s).
    pub angular_rate: [f64; 6],
    /// pos_accuracy (m), vel_accuracy (m/s).
    pub accuracy: [f64; 2],
    /// navstat, numsats, posmode, velmode, orimode.
    pub status: [i32; 5],
}

impl OxtsRecord {
    /// The line as written to `oxts/data/%010d.txt` (no newline).
    pub fn to_line(&self) -> String {
        let floats = self
            .lat_lon_alt
            .iter()
            .chain(&self.roll_pitch_yaw)
            .chain(&self.velocity)
            .chain(&self.acceleration)
            .chain(&self.angular_rate)
            .chain(&self.accuracy)
            .map(|v| format!("{v}"));
        let ints = self.status.iter().map(|v| v.to_string());
        floats.chain(ints).collect::<Vec<_>>().join(" ")
    }
}

/// Mercator (x, y) of KITTI's conversion for a latitude/longitude and the scale `cos(lat0)`.
pub fn mercator_m(lat_deg: f64, lon_deg: f64, scale: f64) -> (f64, f64) {
    let x = scale * EARTH_RADIUS_M * lon_deg.to_radians();
    let y = scale * EARTH_RADIUS_M * ((90.0 + lat_deg) * PI_360).tan().ln();
    (x, y)
}

const PI_360: f64 = std::f64::consts::PI / 360.0;

fn inverse_mercator_deg(x: f64, y: f64, scale: f64) -> (f64, f64) {
    let lon = (x / (scale * EARTH_RADIUS_M)).to_degrees();
    let lat = (y / (scale * EARTH_RADIUS_M)).exp().atan() / PI_360 - 90.0;
    (lat, lon)
}

/// scene → east-north-up rotation for a scene whose +z points at `heading` (radians from east).
pub(crate) fn enu_from_scene(heading: f64) -> Matrix3<f64> {
    let (s, c) = heading.sin_cos();
    // Columns: scene x (right), y (down), z (forward) in ENU.
    Matrix3::new(s, 0.0, c, -c, 0.0, s, 0.0, -1.0, 0.0)
}

fn euler_zyx(r: &Matrix3<f64>) -> [f64; 3] {
    let pitch = (-r[(2, 0)]).clamp(-1.0, 1.0).asin();
    let roll = r[(2, 1)].atan2(r[(2, 2)]);
    let yaw = r[(1, 0)].atan2(r[(0, 0)]);
    [roll, pitch, yaw]
}

/// The OXTS record of every frame of the scene's drive.
pub fn oxts_records(scene: &Scene) -> Vec<OxtsRecord> {
    let n = scene.frames();
    let enu = enu_from_scene(scene.enu_heading_rad);
    let first = scene
        .scene_from_imu(0)
        .fixed_view::<3, 1>(0, 3)
        .into_owned();
    let poses: Vec<(Vector3<f64>, Matrix3<f64>)> = (0..n)
        .map(|k| {
            let m: Matrix4<f64> = scene.scene_from_imu(k);
            let p = enu * (m.fixed_view::<3, 1>(0, 3) - first);
            let r = enu * m.fixed_view::<3, 3>(0, 0);
            (p, r)
        })
        .collect();
    let yaws: Vec<f64> = poses.iter().map(|(_, r)| euler_zyx(r)[2]).collect();
    let scale = ORIGIN_LAT_DEG.to_radians().cos();
    let (mx0, my0) = mercator_m(ORIGIN_LAT_DEG, ORIGIN_LON_DEG, scale);
    // Central differences (one-sided at the ends).
    let diff = |k: usize, f: &dyn Fn(usize) -> Vector3<f64>| -> Vector3<f64> {
        let (a, b) = (k.saturating_sub(1), (k + 1).min(n - 1));
        (f(b) - f(a)) / ((b - a) as f64 * FRAME_PERIOD_S)
    };
    let pos = |k: usize| poses[k].0;
    let vel = |k: usize| diff(k, &pos);
    (0..n)
        .map(|k| {
            let (p, r) = &poses[k];
            let (lat, lon) = inverse_mercator_deg(mx0 + p.x, my0 + p.y, scale);
            let rpy = euler_zyx(r);
            let v = vel(k);
            let a = diff(k, &vel) + Vector3::new(0.0, 0.0, GRAVITY_MPS2);
            let yaw_only = Matrix3::new(
                rpy[2].cos(),
                -rpy[2].sin(),
                0.0,
                rpy[2].sin(),
                rpy[2].cos(),
                0.0,
                0.0,
                0.0,
                1.0,
            );
            let v_flu = yaw_only.transpose() * v;
            let a_body = r.transpose() * a;
            let a_flu = yaw_only.transpose() * a;
            let (ka, kb) = (k.saturating_sub(1), (k + 1).min(n - 1));
            let mut dyaw = yaws[kb] - yaws[ka];
            dyaw = (dyaw + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI)
                - std::f64::consts::PI;
            let wz = dyaw / ((kb - ka).max(1) as f64 * FRAME_PERIOD_S);
            OxtsRecord {
                lat_lon_alt: [lat, lon, ORIGIN_ALT_M + p.z],
                roll_pitch_yaw: rpy,
                velocity: [v.y, v.x, v_flu.x, v_flu.y, v_flu.z],
                acceleration: [a_body.x, a_body.y, a_body.z, a_flu.x, a_flu.y, a_flu.z],
                angular_rate: [0.0, 0.0, wz, 0.0, 0.0, wz],
                accuracy: [0.05, 0.02],
                status: [4, 10, 5, 5, 6],
            }
        })
        .collect()
}

/// The field list KITTI ships as `oxts/dataformat.txt`.
pub const DATAFORMAT: &str = "lat:   latitude of the oxts-unit (deg)
lon:   longitude of the oxts-unit (deg)
alt:   altitude of the oxts-unit (m)
roll:  roll angle (rad),    0 = level, positive = left side up,      range: -pi   .. +pi
pitch: pitch angle (rad),   0 = level, positive = front down,        range: -pi/2 .. +pi/2
yaw:   heading (rad),       0 = east,  positive = counter clockwise, range: -pi   .. +pi
vn:    velocity towards north (m/s)
ve:    velocity towards east (m/s)
vf:    forward velocity, i.e. parallel to earth-surface (m/s)
vl:    leftward velocity, i.e. parallel to earth-surface (m/s)
vu:    upward velocity, i.e. perpendicular to earth-surface (m/s)
ax:    acceleration in x, i.e. in direction of vehicle front (m/s^2)
ay:    acceleration in y, i.e. in direction of vehicle left (m/s^2)
az:    acceleration in z, i.e. in direction of vehicle top (m/s^2)
af:    forward acceleration (m/s^2)
al:    leftward acceleration (m/s^2)
au:    upward acceleration (m/s^2)
wx:    angular rate around x (rad/s)
wy:    angular rate around y (rad/s)
wz:    angular rate around z (rad/s)
wf:    angular rate around forward axis (rad/s)
wl:    angular rate around leftward axis (rad/s)
wu:    angular rate around upward axis (rad/s)
pos_accuracy:  position accuracy (north/east in m)
vel_accuracy:  velocity accuracy (north/east in m/s)
navstat:       navigation status
numsats:       number of satellites tracked by primary GPS receiver
posmode:       position mode of primary GPS receiver
velmode:       velocity mode of primary GPS receiver
orimode:       orientation mode of primary GPS receiver
";

/// KITTI time stamp text `YYYY-MM-DD HH:MM:SS.nnnnnnnnn` for `date` (`YYYY_MM_DD`, validated by
/// the config) at `nanos` after 13:02:25 that day.
pub fn timestamp_line(date: &str, nanos: u64) -> String {
    let start_s = 13 * 3600 + 2 * 60 + 25;
    let total_s = start_s + nanos / 1_000_000_000;
    let frac = nanos % 1_000_000_000;
    format!(
        "{} {:02}:{:02}:{:02}.{frac:09}",
        date.replace('_', "-"),
        total_s / 3600,
        total_s / 60 % 60,
        total_s % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mercator_round_trip() {
        let scale = ORIGIN_LAT_DEG.to_radians().cos();
        let (x, y) = mercator_m(49.02, 8.43, scale);
        let (lat, lon) = inverse_mercator_deg(x, y, scale);
        assert!((lat - 49.02).abs() < 1e-11 && (lon - 8.43).abs() < 1e-11);
    }

    #[test]
    fn enu_frame_is_a_rotation_with_forward_at_heading() {
        let r = enu_from_scene(0.3);
        assert!((r.determinant() - 1.0).abs() < 1e-12);
        let fwd = r * Vector3::new(0.0, 0.0, 1.0);
        assert!((fwd - Vector3::new(0.3f64.cos(), 0.3f64.sin(), 0.0)).norm() < 1e-12);
        assert!((r * Vector3::new(0.0, -1.0, 0.0) - Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn timestamps_roll_over_minutes() {
        assert_eq!(
            timestamp_line("2011_09_26", 0),
            "2011-09-26 13:02:25.000000000"
        );
        assert_eq!(
            timestamp_line("2011_09_26", 35_100_000_000),
            "2011-09-26 13:03:00.100000000"
        );
    }
}
