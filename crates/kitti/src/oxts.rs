//! KITTI OXTS (GPS/IMU) packets, `oxts/data/%010d.txt`, and the poses the KITTI raw devkit derives
//! from them (`convertOxtsToPose.m`).
//!
//! Frames: the IMU frame is x forward, y left, z up (metres). The devkit's "world" is a local
//! Mercator frame: x east, y north, z up, with the Mercator scale `cos(lat₀)` taken from the
//! **first** packet of the sequence and the earth radius 6 378 137 m. Poses are returned relative to
//! the first frame: `imu0_from_imu[i]` maps points in the IMU frame of frame `i` into that of frame 0
//! (so `imu0_from_imu[0]` is the identity), exactly the devkit's `inv(T₀)·Tᵢ`.

use crate::atomic::write_atomic;
use crate::calib::{Calibration, Camera, IMU_TO_VELO};
use crate::pointcloud_io::camera_from_rect;
use crate::KittiError;
use nalgebra::{Matrix3, Matrix4, Vector3};
use std::path::Path;

/// The earth radius the KITTI devkit uses for its Mercator projection, in metres.
pub const EARTH_RADIUS_M: f64 = 6_378_137.0;

/// One OXTS packet: the 30 values of a `%010d.txt` line, in file order, named as in the
/// devkit's `dataformat.txt`.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct OxtsPacket {
    /// Latitude, degrees.
    pub lat: f64,
    /// Longitude, degrees.
    pub lon: f64,
    /// Altitude, metres.
    pub alt: f64,
    /// Roll, rad (0 = level, positive = left side up).
    pub roll: f64,
    /// Pitch, rad (0 = level, positive = front down).
    pub pitch: f64,
    /// Heading, rad (0 = east, positive = counter-clockwise).
    pub yaw: f64,
    /// Velocity towards north, m/s.
    pub vn: f64,
    /// Velocity towards east, m/s.
    pub ve: f64,
    /// Forward velocity (parallel to earth surface), m/s.
    pub vf: f64,
    /// Leftward velocity (parallel to earth surface), m/s.
    pub vl: f64,
    /// Upward velocity (perpendicular to earth surface), m/s.
    pub vu: f64,
    /// Acceleration in x (IMU frame), m/s².
    pub ax: f64,
    /// Acceleration in y (IMU frame), m/s².
    pub ay: f64,
    /// Acceleration in z (IMU frame), m/s².
    pub az: f64,
    /// Forward acceleration, m/s².
    pub af: f64,
    /// Leftward acceleration, m/s².
    pub al: f64,
    /// Upward acceleration, m/s².
    pub au: f64,
    /// Angular rate around x (IMU frame), rad/s.
    pub wx: f64,
    /// Angular rate around y (IMU frame), rad/s.
    pub wy: f64,
    /// Angular rate around z (IMU frame), rad/s.
    pub wz: f64,
    /// Angular rate around the forward axis, rad/s.
    pub wf: f64,
    /// Angular rate around the leftward axis, rad/s.
    pub wl: f64,
    /// Angular rate around the upward axis, rad/s.
    pub wu: f64,
    /// Position accuracy (north/east), metres.
    pub pos_accuracy: f64,
    /// Velocity accuracy (north/east), m/s.
    pub vel_accuracy: f64,
    /// Navigation status.
    pub navstat: i32,
    /// Number of satellites tracked by the primary GPS receiver.
    pub numsats: i32,
    /// Position mode of the primary GPS receiver.
    pub posmode: i32,
    /// Velocity mode of the primary GPS receiver.
    pub velmode: i32,
    /// Orientation mode of the primary GPS receiver.
    pub orimode: i32,
}

/// Number of values on an OXTS line.
pub const OXTS_FIELDS: usize = 30;

/// The field names of an OXTS line, in file order.
pub const OXTS_FIELD_NAMES: [&str; OXTS_FIELDS] = [
    "lat",
    "lon",
    "alt",
    "roll",
    "pitch",
    "yaw",
    "vn",
    "ve",
    "vf",
    "vl",
    "vu",
    "ax",
    "ay",
    "az",
    "af",
    "al",
    "au",
    "wx",
    "wy",
    "wz",
    "wf",
    "wl",
    "wu",
    "pos_accuracy",
    "vel_accuracy",
    "navstat",
    "numsats",
    "posmode",
    "velmode",
    "orimode",
];

/// Index of the first integer (status) field.
const FIRST_STATUS: usize = 25;

impl OxtsPacket {
    /// The 25 real-valued fields, in file order (everything before `navstat`).
    pub fn real_values(&self) -> [f64; FIRST_STATUS] {
        [
            self.lat,
            self.lon,
            self.alt,
            self.roll,
            self.pitch,
            self.yaw,
            self.vn,
            self.ve,
            self.vf,
            self.vl,
            self.vu,
            self.ax,
            self.ay,
            self.az,
            self.af,
            self.al,
            self.au,
            self.wx,
            self.wy,
            self.wz,
            self.wf,
            self.wl,
            self.wu,
            self.pos_accuracy,
            self.vel_accuracy,
        ]
    }

    /// The 5 status fields `navstat numsats posmode velmode orimode`.
    pub fn status_values(&self) -> [i32; 5] {
        [
            self.navstat,
            self.numsats,
            self.posmode,
            self.velmode,
            self.orimode,
        ]
    }

    fn from_values(v: &[f64; FIRST_STATUS], s: &[i32; 5]) -> Self {
        Self {
            lat: v[0],
            lon: v[1],
            alt: v[2],
            roll: v[3],
            pitch: v[4],
            yaw: v[5],
            vn: v[6],
            ve: v[7],
            vf: v[8],
            vl: v[9],
            vu: v[10],
            ax: v[11],
            ay: v[12],
            az: v[13],
            af: v[14],
            al: v[15],
            au: v[16],
            wx: v[17],
            wy: v[18],
            wz: v[19],
            wf: v[20],
            wl: v[21],
            wu: v[22],
            pos_accuracy: v[23],
            vel_accuracy: v[24],
            navstat: s[0],
            numsats: s[1],
            posmode: s[2],
            velmode: s[3],
            orimode: s[4],
        }
    }

    /// The packet as one OXTS line (no newline). Reals use Rust's shortest round-trip form, so
    /// [`parse_oxts`] gives back bit-identical values.
    pub fn to_line(&self) -> String {
        let mut parts: Vec<String> = self.real_values().iter().map(|v| format!("{v}")).collect();
        parts.extend(self.status_values().iter().map(|v| v.to_string()));
        parts.join(" ")
    }

    /// The devkit's rotation `Rz(yaw)·Ry(pitch)·Rx(roll)`: IMU frame → Mercator world axes.
    pub fn rotation(&self) -> Matrix3<f64> {
        rotation_from_rpy(self.roll, self.pitch, self.yaw)
    }
}

/// `Rz(yaw)·Ry(pitch)·Rx(roll)`, the devkit's attitude convention.
pub fn rotation_from_rpy(roll: f64, pitch: f64, yaw: f64) -> Matrix3<f64> {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    let rx = Matrix3::new(1.0, 0.0, 0.0, 0.0, cr, -sr, 0.0, sr, cr);
    let ry = Matrix3::new(cp, 0.0, sp, 0.0, 1.0, 0.0, -sp, 0.0, cp);
    let rz = Matrix3::new(cy, -sy, 0.0, sy, cy, 0.0, 0.0, 0.0, 1.0);
    rz * ry * rx
}

/// `(roll, pitch, yaw)` with `rotation_from_rpy(roll, pitch, yaw) == r` for a rotation matrix `r`;
/// pitch is in [−π/2, π/2] (a vehicle never reaches the gimbal lock at ±π/2).
pub fn rpy_from_rotation(r: &Matrix3<f64>) -> (f64, f64, f64) {
    let pitch = (-r[(2, 0)]).atan2((r[(0, 0)].powi(2) + r[(1, 0)].powi(2)).sqrt());
    let yaw = r[(1, 0)].atan2(r[(0, 0)]);
    let roll = r[(2, 1)].atan2(r[(2, 2)]);
    (roll, pitch, yaw)
}

/// The devkit's Mercator scale `cos(lat₀)` for the first latitude of a sequence (degrees).
pub fn mercator_scale(lat0_deg: f64) -> f64 {
    (lat0_deg.to_radians()).cos()
}

/// The absolute devkit pose of one packet: IMU frame → Mercator world (x east, y north, z up),
/// with `scale` from [`mercator_scale`] of the sequence's first latitude.
pub fn world_from_imu(packet: &OxtsPacket, scale: f64) -> Matrix4<f64> {
    let tx = scale * packet.lon.to_radians() * EARTH_RADIUS_M;
    let ty = scale * EARTH_RADIUS_M * ((90.0 + packet.lat).to_radians() / 2.0).tan().ln();
    let t = Vector3::new(tx, ty, packet.alt);
    crate::calib::rigid_from(&packet.rotation(), &t)
}

/// Poses of a sequence relative to its first frame, as the devkit computes them:
/// `imu0_from_imu[i] = inv(world_from_imu(p₀)) · world_from_imu(pᵢ)`. Empty input gives an empty list.
pub fn poses_from_packets(packets: &[OxtsPacket]) -> Vec<Matrix4<f64>> {
    let Some(first) = packets.first() else {
        return Vec::new();
    };
    let scale = mercator_scale(first.lat);
    let w0 = world_from_imu(first, scale);
    let imu0_from_world = rigid_inverse(&w0);
    packets
        .iter()
        .map(|p| imu0_from_world * world_from_imu(p, scale))
        .collect()
}

/// Where and how the first frame of a synthetic sequence sits on the earth: the pose fields of
/// its first OXTS packet.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GeoOrigin {
    /// Latitude of frame 0, degrees.
    pub lat: f64,
    /// Longitude of frame 0, degrees.
    pub lon: f64,
    /// Altitude of frame 0, metres.
    pub alt: f64,
    /// Roll of frame 0, rad.
    pub roll: f64,
    /// Pitch of frame 0, rad.
    pub pitch: f64,
    /// Heading of frame 0, rad.
    pub yaw: f64,
}

impl GeoOrigin {
    /// The start of KITTI drive 2011_09_26_drive_0001 (Karlsruhe), heading as recorded.
    pub const KARLSRUHE: GeoOrigin = GeoOrigin {
        lat: 49.015_003_823_272,
        lon: 8.434_297_100_233_5,
        alt: 116.430_328_369_14,
        roll: 0.035_752,
        pitch: 0.009_03,
        yaw: -2.608_706_980_384_7,
    };

    fn packet(&self) -> OxtsPacket {
        OxtsPacket {
            lat: self.lat,
            lon: self.lon,
            alt: self.alt,
            roll: self.roll,
            pitch: self.pitch,
            yaw: self.yaw,
            ..OxtsPacket::default()
        }
    }
}

/// The packet whose pose fields put the IMU at `imu0_from_imu` relative to frame 0 located at
/// `origin` (the inverse of [`poses_from_packets`] for one frame). Only lat/lon/alt/roll/pitch/yaw
/// are set; the other fields are 0 (see [`packets_from_poses`] for rates).
pub fn packet_from_pose(imu0_from_imu: &Matrix4<f64>, origin: &GeoOrigin) -> OxtsPacket {
    let scale = mercator_scale(origin.lat);
    let world = world_from_imu(&origin.packet(), scale) * imu0_from_imu;
    let r = world.fixed_view::<3, 3>(0, 0).into_owned();
    let (roll, pitch, yaw) = rpy_from_rotation(&r);
    let (tx, ty, tz) = (world[(0, 3)], world[(1, 3)], world[(2, 3)]);
    let lon = (tx / (scale * EARTH_RADIUS_M)).to_degrees();
    let lat = 2.0 * (ty / (scale * EARTH_RADIUS_M)).exp().atan().to_degrees() - 90.0;
    OxtsPacket {
        lat,
        lon,
        alt: tz,
        roll,
        pitch,
        yaw,
        ..OxtsPacket::default()
    }
}

/// Packets for a whole trajectory sampled every `dt_s` seconds: the pose fields from
/// [`packet_from_pose`], plus velocities, accelerations (including gravity, 9.81 m/s², as an
/// accelerometer measures it) and angular rates from central finite differences (one-sided at the
/// ends), and a plausible good-fix status (`navstat 4, numsats 10, posmode 4, velmode 4, orimode 0`,
/// as in the recorded drives). The "f/l/u" components use the IMU axes.
pub fn packets_from_poses(
    imu0_from_imu: &[Matrix4<f64>],
    origin: &GeoOrigin,
    dt_s: f64,
) -> Vec<OxtsPacket> {
    const GRAVITY_MPS2: f64 = 9.81;
    let n = imu0_from_imu.len();
    let scale = mercator_scale(origin.lat);
    let w0 = world_from_imu(&origin.packet(), scale);
    let world: Vec<Matrix4<f64>> = imu0_from_imu.iter().map(|p| w0 * p).collect();
    let pos = |i: usize| Vector3::new(world[i][(0, 3)], world[i][(1, 3)], world[i][(2, 3)]);
    let rot = |i: usize| world[i].fixed_view::<3, 3>(0, 0).into_owned();
    let span = |i: usize| -> (usize, usize) {
        if n < 2 {
            (i, i)
        } else if i == 0 {
            (0, 1)
        } else if i + 1 == n {
            (n - 2, n - 1)
        } else {
            (i - 1, i + 1)
        }
    };
    let velocity = |i: usize| -> Vector3<f64> {
        let (a, b) = span(i);
        if a == b || dt_s <= 0.0 {
            return Vector3::zeros();
        }
        (pos(b) - pos(a)) / ((b - a) as f64 * dt_s)
    };
    let mut out = Vec::with_capacity(n);
    for (i, imu0_from_imu_i) in imu0_from_imu.iter().enumerate() {
        let mut p = packet_from_pose(imu0_from_imu_i, origin);
        let r = rot(i);
        let v_world = velocity(i);
        let v_body = r.transpose() * v_world;
        let (a, b) = span(i);
        let (acc_world, omega_body) = if a == b || dt_s <= 0.0 {
            (Vector3::zeros(), Vector3::zeros())
        } else {
            let h = (b - a) as f64 * dt_s;
            let acc = (velocity(b) - velocity(a)) / h;
            // Body angular rate from the relative rotation R_aᵀ·R_b ≈ exp([ω]× h).
            let rel = rot(a).transpose() * rot(b);
            let axis_angle = nalgebra::Rotation3::from_matrix_unchecked(rel).scaled_axis();
            (acc, axis_angle / h)
        };
        let specific_force = r.transpose() * (acc_world + Vector3::new(0.0, 0.0, GRAVITY_MPS2));
        p.vn = v_world.y;
        p.ve = v_world.x;
        p.vf = v_body.x;
        p.vl = v_body.y;
        p.vu = v_body.z;
        p.ax = specific_force.x;
        p.ay = specific_force.y;
        p.az = specific_force.z;
        p.af = specific_force.x;
        p.al = specific_force.y;
        p.au = specific_force.z;
        p.wx = omega_body.x;
        p.wy = omega_body.y;
        p.wz = omega_body.z;
        p.wf = omega_body.x;
        p.wl = omega_body.y;
        p.wu = omega_body.z;
        p.pos_accuracy = 0.05;
        p.vel_accuracy = 0.05;
        p.navstat = 4;
        p.numsats = 10;
        p.posmode = 4;
        p.velmode = 4;
        p.orimode = 0;
        out.push(p);
    }
    out
}

/// Inverse of a rigid 4×4 `[R t; 0 1]` (`[Rᵀ −Rᵀt; 0 1]`), exact for orthonormal `R`.
pub fn rigid_inverse(m: &Matrix4<f64>) -> Matrix4<f64> {
    let r = m.fixed_view::<3, 3>(0, 0).transpose();
    let t = Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    crate::calib::rigid_from(&r, &(-(r * t)))
}

/// Camera poses from IMU poses: `camX0_from_camX[i] = camX_from_imu · imu0_from_imu[i] · imu_from_camX`,
/// where camX is the **rectified** frame of `cam` (rectified camera 0 shifted by its `P_rect`
/// baseline). Needs `calib_imu_to_velo.txt`; its absence is a [`KittiError::Missing`].
pub fn camera_poses(
    calib: &Calibration,
    imu0_from_imu: &[Matrix4<f64>],
    cam: Camera,
) -> Result<Vec<Matrix4<f64>>, KittiError> {
    let velo_from_imu = calib.velo_from_imu.ok_or_else(|| KittiError::Missing {
        path: calib.cam_to_cam_path.with_file_name(IMU_TO_VELO),
        what: "IMU-to-velodyne calibration (needed for camera poses)".into(),
    })?;
    let cam_from_imu = camera_from_rect(calib, cam)?
        * calib.rect_from_cam0()
        * calib.cam0_from_velo
        * velo_from_imu;
    // A general inverse: the rotations of calibration files are rounded, not orthonormal.
    let imu_from_cam = cam_from_imu.try_inverse().ok_or_else(|| {
        KittiError::malformed(
            &calib.cam_to_cam_path,
            "camera-from-IMU transform of the calibration is singular",
        )
    })?;
    Ok(imu0_from_imu
        .iter()
        .map(|p| cam_from_imu * p * imu_from_cam)
        .collect())
}

/// Reads one OXTS packet file.
pub fn read_oxts(path: &Path) -> Result<OxtsPacket, KittiError> {
    let text = std::fs::read_to_string(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => KittiError::Missing {
            path: path.to_path_buf(),
            what: "OXTS packet".into(),
        },
        std::io::ErrorKind::InvalidData => {
            KittiError::malformed(path, "OXTS packet is not UTF-8 text")
        }
        _ => KittiError::io(path, e),
    })?;
    parse_oxts(path, &text)
}

/// Parses the text of an OXTS packet file: exactly one non-blank line of 30 numbers (the status
/// fields must be integers; every value must be finite). `path` is only used in error messages.
pub fn parse_oxts(path: &Path, text: &str) -> Result<OxtsPacket, KittiError> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let Some((line_idx, line)) = lines.next() else {
        return Err(KittiError::malformed(path, "empty OXTS packet"));
    };
    if let Some((extra, _)) = lines.next() {
        return Err(KittiError::Parse {
            path: path.to_path_buf(),
            line: extra + 1,
            message: "an OXTS packet file holds one line; found another".into(),
        });
    }
    let err = |message: String| KittiError::Parse {
        path: path.to_path_buf(),
        line: line_idx + 1,
        message,
    };
    let tokens: Vec<&str> = line.split_whitespace().collect();
    if tokens.len() != OXTS_FIELDS {
        return Err(err(format!(
            "expected {OXTS_FIELDS} values, found {}",
            tokens.len()
        )));
    }
    let mut reals = [0.0; FIRST_STATUS];
    let mut status = [0i32; 5];
    for (i, tok) in tokens.iter().enumerate() {
        let name = OXTS_FIELD_NAMES[i];
        let v: f64 = tok
            .parse()
            .map_err(|_| err(format!("field {} `{name}`: `{tok}` is not a number", i + 1)))?;
        if !v.is_finite() {
            return Err(err(format!(
                "field {} `{name}`: `{tok}` is not finite",
                i + 1
            )));
        }
        if i < FIRST_STATUS {
            reals[i] = v;
        } else {
            if v.fract() != 0.0 || v.abs() > f64::from(i32::MAX) {
                return Err(err(format!(
                    "field {} `{name}`: `{tok}` is not an integer status",
                    i + 1
                )));
            }
            status[i - FIRST_STATUS] = v as i32;
        }
    }
    Ok(OxtsPacket::from_values(&reals, &status))
}

/// Writes one OXTS packet file (one line, newline-terminated) atomically. Non-finite values are
/// refused, since the reader would reject them.
pub fn write_oxts(path: &Path, packet: &OxtsPacket) -> Result<(), KittiError> {
    if let Some(i) = packet.real_values().iter().position(|v| !v.is_finite()) {
        return Err(KittiError::malformed(
            path,
            format!(
                "refusing to write OXTS field `{}`: value is not finite",
                OXTS_FIELD_NAMES[i]
            ),
        ));
    }
    let line = packet.to_line();
    write_atomic(path, |w| writeln!(w, "{line}"))
}

/// The devkit's `oxts/dataformat.txt`, describing the 30 fields.
pub const DATAFORMAT_TXT: &str = "lat:   latitude of the oxts-unit (deg)
lon:   longitude of the oxts-unit (deg)
alt:   altitude of the oxts-unit (m)
roll:  roll angle (rad),  0 = level, positive = left side up (-pi..pi)
pitch: pitch angle (rad), 0 = level, positive = front down (-pi/2..pi/2)
yaw:   heading (rad),     0 = east,  positive = counter clockwise (-pi..pi)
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
pos_accuracy:  velocity accuracy (north/east in m)
vel_accuracy:  velocity accuracy (north/east in m/s)
navstat:       navigation status (see navstat_to_string)
numsats:       number of satellites tracked by primary GPS receiver
posmode:       position mode of primary GPS receiver (see gps_mode_to_string)
velmode:       velocity mode of primary GPS receiver (see gps_mode_to_string)
orimode:       orientation mode of primary GPS receiver (see gps_mode_to_string)
";

/// Writes `dataformat.txt` (the field description) into an `oxts/` folder, atomically.
pub fn write_dataformat(oxts_dir: &Path) -> Result<(), KittiError> {
    write_atomic(&oxts_dir.join("dataformat.txt"), |w| {
        w.write_all(DATAFORMAT_TXT.as_bytes())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A line recorded by KITTI (2011_09_26_drive_0001, frame 0).
    const KITTI_LINE: &str = "49.015003823272 8.4342971002335 116.43032836914 0.035752 0.00903 -2.6087069803847 -4.2326931651188 10.541349856426 11.355830159092 0.29385769335894 0.13752645483851 0.40264321225926 0.10052914916872 9.8153998303771 0.77484130859375 0.030232048034668 9.8222637176514 -0.0080137995615196 0.019617090117973 0.010839999467134 -0.0048839999361876 0.02031099796295 0.010709999367766 0.23380866053435 0.05 4 10 4 4 0";

    fn trajectory(n: usize) -> Vec<Matrix4<f64>> {
        // A curving, gently undulating drive at ~10 m/s, 10 Hz, with small roll and pitch.
        (0..n)
            .map(|i| {
                let t = i as f64 * 0.1;
                let yaw = 0.3 * (0.2 * t).sin();
                let pitch = 0.02 * (0.7 * t).sin();
                let roll = 0.015 * (0.5 * t).cos() - 0.015;
                let pos = Vector3::new(10.0 * t, 8.0 * (0.1 * t).sin() * t, 0.5 * (0.3 * t).sin());
                crate::calib::rigid_from(&rotation_from_rpy(roll, pitch, yaw), &pos)
            })
            .collect()
    }

    #[test]
    fn parses_a_recorded_line() {
        let p = parse_oxts(Path::new("0000000000.txt"), &format!("{KITTI_LINE}\n")).unwrap();
        assert_eq!(p.lat, 49.015003823272);
        assert_eq!(p.yaw, -2.6087069803847);
        assert_eq!(p.vel_accuracy, 0.05);
        assert_eq!(p.status_values(), [4, 10, 4, 4, 0]);
        let back = parse_oxts(Path::new("x"), &p.to_line()).unwrap();
        assert_eq!(back, p);
    }

    #[test]
    fn rpy_round_trip() {
        for &(r, p, y) in &[(0.1, -0.2, 3.0), (-0.03, 0.01, -2.6), (0.0, 1.2, 0.5)] {
            let (r2, p2, y2) = rpy_from_rotation(&rotation_from_rpy(r, p, y));
            assert!((r - r2).abs() < 1e-12 && (p - p2).abs() < 1e-12 && (y - y2).abs() < 1e-12);
        }
    }

    #[test]
    fn poses_packets_poses_round_trip() {
        let poses = trajectory(120);
        let packets = packets_from_poses(&poses, &GeoOrigin::KARLSRUHE, 0.1);
        // Through the text format too.
        let dir = tempfile::tempdir().unwrap();
        let read: Vec<OxtsPacket> = packets
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let path = dir.path().join(format!("{i:010}.txt"));
                write_oxts(&path, p).unwrap();
                read_oxts(&path).unwrap()
            })
            .collect();
        assert_eq!(read, packets);
        let back = poses_from_packets(&read);
        assert_eq!(back.len(), poses.len());
        for (a, b) in poses.iter().zip(&back) {
            let dt = (a.fixed_view::<3, 1>(0, 3) - b.fixed_view::<3, 1>(0, 3)).norm();
            let dr = (a.fixed_view::<3, 3>(0, 0) - b.fixed_view::<3, 3>(0, 0))
                .abs()
                .max();
            assert!(dt < 1e-6, "translation error {dt} m");
            assert!(dr < 1e-9, "rotation error {dr}");
        }
        // Forward speed of ~10 m/s, gravity on the up axis.
        let mid = &packets[60];
        assert!((mid.vf - 10.0).abs() < 3.0, "{}", mid.vf);
        assert!((mid.az - 9.81).abs() < 0.5, "{}", mid.az);
    }

    #[test]
    fn first_pose_is_identity_and_devkit_scale() {
        let p0 = parse_oxts(Path::new("a"), KITTI_LINE).unwrap();
        let mut p1 = p0;
        p1.lat += 1e-4; // ~11.1 m north
        let poses = poses_from_packets(&[p0, p1]);
        assert!((poses[0] - Matrix4::identity()).abs().max() < 1e-9);
        // Mercator northing: dy = s·R·(ln tan(π/4+φ1/2) − ln tan(π/4+φ0/2)) with s = cos φ0, ≈ R·dφ.
        let t_world = rotation_from_rpy(p0.roll, p0.pitch, p0.yaw)
            * Vector3::new(poses[1][(0, 3)], poses[1][(1, 3)], poses[1][(2, 3)]);
        let expect = EARTH_RADIUS_M * 1e-4_f64.to_radians();
        assert!(
            (t_world.y - expect).abs() < 1e-3,
            "{} vs {expect}",
            t_world.y
        );
        assert!(t_world.x.abs() < 1e-6 && t_world.z.abs() < 1e-6);
    }

    #[test]
    fn bad_packets_name_the_file() {
        let p = Path::new("oxts/data/0000000003.txt");
        let short = KITTI_LINE.rsplit_once(' ').unwrap().0;
        let e = parse_oxts(p, short).unwrap_err().to_string();
        assert!(
            e.contains("0000000003.txt:1:") && e.contains("found 29"),
            "{e}"
        );
        let e = parse_oxts(p, &KITTI_LINE.replace("116.43032836914", "abc"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("`alt`") && e.contains("abc"), "{e}");
        let e = parse_oxts(p, &KITTI_LINE.replace(" 4 10 ", " 4.5 10 ")).unwrap_err();
        assert!(e.to_string().contains("navstat"), "{e}");
        let e = parse_oxts(p, "").unwrap_err();
        assert!(e.to_string().contains("empty"), "{e}");
        let e = parse_oxts(p, &format!("{KITTI_LINE}\n{KITTI_LINE}\n")).unwrap_err();
        assert!(e.to_string().contains(":2:"), "{e}");
        let bad = OxtsPacket {
            vn: f64::NAN,
            ..OxtsPacket::default()
        };
        let dir = tempfile::tempdir().unwrap();
        assert!(write_oxts(&dir.path().join("x.txt"), &bad).is_err());
    }
}
