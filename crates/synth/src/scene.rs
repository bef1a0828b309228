//! The static street scene, the drive through it, and the ray casting of cameras and LiDAR.
//!
//! **Scene frame**: x right, y down, z forward (metres), the camera-2 height is `y = 0` and the
//! ground is the plane `y = GROUND_Y_M`. The road's centre line is `x = road(z)`, a smooth curve
//! of small slope; the car drives along it in the right-hand lane with yaw only, so camera 2
//! stays exactly `GROUND_Y_M` above the ground. Everything static; every albedo is a function of
//! the surface point alone (sky: of the direction alone), so a point looks the same in every
//! frame.

use crate::camera::{kitti_calibration, PinholeCamera, Rig};
use crate::geometry::{BoxHit, Bvh, Ray, YawBox};
use crate::noise::{detail, fbm2, fbm3, interval, stripes, unit3, value2};
use crate::{SynthConfig, SynthError};
use fd_geom::{DepthMap, ImageSize, PointCloud, VeloPoint};
use fd_kitti::{Calibration, Camera};
use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use std::f64::consts::PI;

/// Height of camera 2 above the ground, metres (the ground is `y = GROUND_Y_M`).
pub const GROUND_Y_M: f64 = 1.65;
/// Lateral position of the ego car (camera 2) right of the road centre line, metres.
pub const EGO_LATERAL_M: f64 = 1.65;
/// Half width of the two driving lanes, metres.
const LANE_EDGE_M: f64 = 3.3;
/// Outer edge of the parking strips.
const KERB_M: f64 = 5.5;
/// Outer edge of the sidewalk.
const SIDEWALK_END_M: f64 = 9.5;
/// Lateral centre of parked cars.
const PARKED_LATERAL_M: f64 = 4.4;
/// Lateral position of poles.
const POLE_LATERAL_M: f64 = 6.3;
/// Smallest camera-ray hit parameter (camera-z metres).
const T_MIN: f64 = 1e-3;

/// The road centre line `x = a1 sin(2πz/l1 + p1) + a2 sin(2πz/l2 + p2)`.
#[derive(Debug, Clone, Copy)]
struct Road {
    a1: f64,
    l1: f64,
    p1: f64,
    a2: f64,
    l2: f64,
    p2: f64,
}

impl Road {
    fn centre_x(&self, z: f64) -> f64 {
        self.a1 * (2.0 * PI * z / self.l1 + self.p1).sin()
            + self.a2 * (2.0 * PI * z / self.l2 + self.p2).sin()
    }

    fn slope(&self, z: f64) -> f64 {
        self.a1 * 2.0 * PI / self.l1 * (2.0 * PI * z / self.l1 + self.p1).cos()
            + self.a2 * 2.0 * PI / self.l2 * (2.0 * PI * z / self.l2 + self.p2).cos()
    }

    /// Heading (yaw about +y, radians) of the road at `z`: forward is `(sin ψ, 0, cos ψ)`.
    fn heading(&self, z: f64) -> f64 {
        self.slope(z).atan()
    }

    /// The ground point `lateral` metres right of the centre line at `z`, and the heading there.
    fn offset(&self, z: f64, lateral: f64) -> (f64, f64, f64) {
        let psi = self.heading(z);
        (
            self.centre_x(z) + lateral * psi.cos(),
            z - lateral * psi.sin(),
            psi,
        )
    }

    /// Signed lateral distance (right positive) of a ground point from the centre line; an
    /// approximation for curved roads, but a fixed function of the point.
    fn lateral(&self, x: f64, z: f64) -> f64 {
        (x - self.centre_x(z)) * self.heading(z).cos()
    }
}

/// What a box is made of.
#[derive(Debug, Clone, Copy)]
enum Material {
    Building {
        base: [f32; 3],
        mortar: [f32; 3],
        floor_m: f64,
        window_pitch_m: f64,
        window_w_m: f64,
        window_h_m: f64,
        height_m: f64,
        offset_m: f64,
        id: u32,
    },
    CarBody {
        paint: [f32; 3],
        length_m: f64,
        id: u32,
    },
    CarCabin {
        paint: [f32; 3],
        id: u32,
    },
    Pole {
        id: u32,
    },
}

/// The far ring of hills around the whole drive.
#[derive(Debug, Clone, Copy)]
struct Backdrop {
    centre_x: f64,
    centre_z: f64,
    radius: f64,
}

impl Backdrop {
    /// Height of the hill line above the ground at azimuth `theta`.
    fn skyline_m(&self, theta: f64, seed: u32) -> f64 {
        let arc = theta * self.radius;
        12.0 + 45.0 * f64::from(fbm2(arc, 0.5, 90.0, 4, seed, 0.0))
    }

    /// The ray parameter where the ray leaves the cylinder (it starts inside), and the azimuth.
    fn intersect(&self, ray: &Ray) -> Option<(f64, f64)> {
        let ox = ray.origin.x - self.centre_x;
        let oz = ray.origin.z - self.centre_z;
        let (dx, dz) = (ray.dir.x, ray.dir.z);
        let a = dx * dx + dz * dz;
        if a == 0.0 {
            return None;
        }
        let b = 2.0 * (ox * dx + oz * dz);
        let c = ox * ox + oz * oz - self.radius * self.radius;
        let disc = b * b - 4.0 * a * c;
        if disc < 0.0 {
            return None;
        }
        let t = (-b + disc.sqrt()) / (2.0 * a);
        (t > 0.0).then(|| (t, (ox + t * dx).atan2(oz + t * dz)))
    }
}

/// What a ray hit.
#[derive(Debug, Clone, Copy)]
enum Surface {
    Box(usize, BoxHit),
    Ground,
    Backdrop { theta: f64 },
}

#[derive(Debug, Clone, Copy)]
struct Hit {
    t: f64,
    surface: Surface,
}

/// A rendered camera view.
#[derive(Debug, Clone)]
pub struct RenderedView {
    /// Row-major RGB8, `3 · W · H` bytes.
    pub rgb: Vec<u8>,
    /// Camera-z depth of the pixel-centre ray, metres; 0 for sky.
    pub depth_m: DepthMap,
}

impl RenderedView {
    /// The image size.
    pub fn size(&self) -> ImageSize {
        self.depth_m.size()
    }
}

/// The synthetic world, its sensor rig and the drive through it.
#[derive(Debug, Clone)]
pub struct Scene {
    cfg: SynthConfig,
    rig: Rig,
    road: Road,
    boxes: Vec<YawBox>,
    materials: Vec<Material>,
    bvh: Bvh,
    backdrop: Backdrop,
    scene_from_cam2: Vec<Matrix4<f64>>,
    texture_seed: u32,
    /// Heading of the scene's z axis in the OXTS east-north-up frame (radians from east).
    pub(crate) enu_heading_rad: f64,
}

/// Yaw rotation about +y (scene → scene), i.e. `Ry(psi)`.
fn yaw_matrix(psi: f64) -> Matrix3<f64> {
    let (s, c) = psi.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

fn affine_apply(m: &Matrix4<f64>, p: &Vector3<f64>) -> Vector3<f64> {
    (m * Vector4::new(p.x, p.y, p.z, 1.0)).xyz()
}

fn rotate(m: &Matrix4<f64>, d: &Vector3<f64>) -> Vector3<f64> {
    m.fixed_view::<3, 3>(0, 0) * d
}

fn mix3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

fn scale3(a: [f32; 3], k: f32) -> [f32; 3] {
    [a[0] * k, a[1] * k, a[2] * k]
}

fn luminance(a: [f32; 3]) -> f32 {
    0.2126 * a[0] + 0.7152 * a[1] + 0.0722 * a[2]
}

const BUILDING_COLOURS: [[f32; 3]; 7] = [
    [0.52, 0.26, 0.19],
    [0.62, 0.55, 0.44],
    [0.48, 0.48, 0.50],
    [0.68, 0.63, 0.53],
    [0.36, 0.27, 0.23],
    [0.60, 0.40, 0.28],
    [0.55, 0.58, 0.52],
];

const CAR_COLOURS: [[f32; 3]; 8] = [
    [0.60, 0.05, 0.04],
    [0.05, 0.12, 0.45],
    [0.75, 0.75, 0.74],
    [0.06, 0.06, 0.07],
    [0.40, 0.41, 0.43],
    [0.85, 0.83, 0.78],
    [0.12, 0.30, 0.12],
    [0.70, 0.50, 0.10],
];

impl Scene {
    /// Builds the scene, the drive and the 2011_09_26 rig (intrinsics scaled to the configured
    /// size) for `cfg`, which is validated first.
    pub fn new(cfg: &SynthConfig) -> Result<Self, SynthError> {
        cfg.validate()?;
        Self::with_calibration(cfg, kitti_calibration(cfg.size()))
    }

    /// As [`Scene::new`] but with a given rig calibration (all four `P_rect_0X` must be present).
    pub fn with_calibration(cfg: &SynthConfig, calib: Calibration) -> Result<Self, SynthError> {
        cfg.validate()?;
        let rig = Rig::new(calib)?;
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        rng.set_stream(0);
        let road = Road {
            a1: rng.gen_range(3.0..5.0),
            l1: rng.gen_range(220.0..320.0),
            p1: rng.gen_range(0.0..2.0 * PI),
            a2: rng.gen_range(0.6..1.2),
            l2: rng.gen_range(80.0..120.0),
            p2: rng.gen_range(0.0..2.0 * PI),
        };
        let texture_seed: u32 = rng.gen();
        let enu_heading_rad = rng.gen_range(0.0..2.0 * PI);

        // The drive: arc-length steps of a smoothly varying speed along the lane.
        let speed_phase = rng.gen_range(0.0..2.0 * PI);
        let mut scene_from_cam2 = Vec::with_capacity(cfg.frames);
        let mut z = 0.0;
        for k in 0..cfg.frames {
            let (x, zz, psi) = road.offset(z, EGO_LATERAL_M);
            let mut m = Matrix4::identity();
            m.fixed_view_mut::<3, 3>(0, 0).copy_from(&yaw_matrix(psi));
            m[(0, 3)] = x;
            m[(1, 3)] = 0.0;
            m[(2, 3)] = zz;
            scene_from_cam2.push(m);
            let v = cfg.speed_m_per_frame
                * (1.0 + 0.08 * (2.0 * PI * k as f64 / 70.0 + speed_phase).sin());
            z += v * road.heading(z).cos();
        }
        let z_min = -60.0;
        let z_max = z + 170.0;

        let mut boxes = Vec::new();
        let mut materials = Vec::new();
        let mut next_id = 0u32;
        let mut id = || {
            next_id += 1;
            next_id
        };
        for side in [-1.0f64, 1.0] {
            // Buildings: a row of blocks with occasional gaps.
            let mut s = z_min + rng.gen_range(0.0..5.0);
            while s < z_max {
                let len = rng.gen_range(8.0..24.0);
                let setback = rng.gen_range(SIDEWALK_END_M..SIDEWALK_END_M + 2.5);
                let depth = rng.gen_range(8.0..14.0);
                let height = rng.gen_range(6.0..22.0);
                let (x, zc, psi) = road.offset(s + len / 2.0, side * (setback + depth / 2.0));
                let bottom = GROUND_Y_M + 0.1;
                let top = GROUND_Y_M - height;
                boxes.push(YawBox::new(
                    Vector3::new(x, (top + bottom) / 2.0, zc),
                    Vector3::new(depth / 2.0, (bottom - top) / 2.0, len / 2.0),
                    psi,
                ));
                let base = BUILDING_COLOURS[rng.gen_range(0..BUILDING_COLOURS.len())];
                let tint: f32 = rng.gen_range(0.85..1.1);
                materials.push(Material::Building {
                    base: scale3(base, tint),
                    mortar: scale3([0.78, 0.76, 0.72], rng.gen_range(0.8..1.0)),
                    floor_m: rng.gen_range(2.9..3.5),
                    window_pitch_m: rng.gen_range(2.3..3.2),
                    window_w_m: rng.gen_range(1.0..1.5),
                    window_h_m: rng.gen_range(1.2..1.7),
                    height_m: height,
                    offset_m: rng.gen_range(0.0..10.0),
                    id: id(),
                });
                let gap = if rng.gen_bool(0.3) {
                    rng.gen_range(3.0..12.0)
                } else {
                    rng.gen_range(0.0..0.6)
                };
                s += len + gap;
            }
            // Parked cars along the kerb.
            let mut s = z_min + rng.gen_range(0.0..5.0);
            while s < z_max {
                if rng.gen_bool(0.2) {
                    s += rng.gen_range(6.0..18.0);
                    continue;
                }
                let len = rng.gen_range(3.9..4.8);
                let paint = CAR_COLOURS[rng.gen_range(0..CAR_COLOURS.len())];
                Self::push_car(
                    &mut boxes,
                    &mut materials,
                    &road,
                    s + len / 2.0,
                    side * PARKED_LATERAL_M,
                    len,
                    paint,
                    &mut rng,
                    id(),
                );
                s += len + rng.gen_range(0.8..4.0);
            }
            // Poles on the sidewalk.
            let mut s = z_min + rng.gen_range(0.0..10.0);
            while s < z_max {
                let (x, zc, psi) = road.offset(s, side * POLE_LATERAL_M);
                let height = rng.gen_range(5.5..8.0);
                boxes.push(YawBox::new(
                    Vector3::new(x, GROUND_Y_M - height / 2.0 + 0.05, zc),
                    Vector3::new(0.08, height / 2.0 + 0.05, 0.08),
                    psi,
                ));
                materials.push(Material::Pole { id: id() });
                s += rng.gen_range(14.0..30.0);
            }
        }
        // A few stopped cars in the oncoming lane.
        let mut s = rng.gen_range(10.0..30.0);
        while s < z_max {
            let len = rng.gen_range(3.9..4.8);
            let paint = CAR_COLOURS[rng.gen_range(0..CAR_COLOURS.len())];
            Self::push_car(
                &mut boxes,
                &mut materials,
                &road,
                s,
                -EGO_LATERAL_M,
                len,
                paint,
                &mut rng,
                id(),
            );
            s += rng.gen_range(25.0..70.0);
        }
        let bvh = Bvh::build(&boxes);
        let backdrop = Backdrop {
            centre_x: 0.0,
            centre_z: (z_min + z_max) / 2.0,
            radius: (z_max - z_min) / 2.0 + 160.0,
        };
        tracing::debug!(
            boxes = boxes.len(),
            length_m = z,
            "synthetic scene built for seed {}",
            cfg.seed
        );
        Ok(Self {
            cfg: cfg.clone(),
            rig,
            road,
            boxes,
            materials,
            bvh,
            backdrop,
            scene_from_cam2,
            texture_seed,
            enu_heading_rad,
        })
    }

    #[allow(clippy::too_many_arguments)]
    fn push_car(
        boxes: &mut Vec<YawBox>,
        materials: &mut Vec<Material>,
        road: &Road,
        s: f64,
        lateral: f64,
        len: f64,
        paint: [f32; 3],
        rng: &mut ChaCha8Rng,
        id: u32,
    ) {
        let width = rng.gen_range(1.7..1.9);
        let body_h = rng.gen_range(0.75..0.9);
        let cabin_h = rng.gen_range(0.45..0.65);
        let cabin_len = len * rng.gen_range(0.45..0.6);
        let (x, zc, psi) = road.offset(s, lateral);
        let body = YawBox::new(
            Vector3::new(x, GROUND_Y_M - body_h / 2.0 + 0.025, zc),
            Vector3::new(width / 2.0, body_h / 2.0 + 0.025, len / 2.0),
            psi,
        );
        let shift = body.rotate_to_scene(&Vector3::new(0.0, 0.0, -0.08 * len));
        let cabin = YawBox::new(
            Vector3::new(
                x + shift.x,
                GROUND_Y_M - body_h - cabin_h / 2.0 + 0.01,
                zc + shift.z,
            ),
            Vector3::new(width / 2.0 - 0.08, cabin_h / 2.0 + 0.01, cabin_len / 2.0),
            psi,
        );
        boxes.push(body);
        materials.push(Material::CarBody {
            paint,
            length_m: len,
            id,
        });
        boxes.push(cabin);
        materials.push(Material::CarCabin { paint, id });
    }

    /// The configuration the scene was built from.
    pub fn config(&self) -> &SynthConfig {
        &self.cfg
    }

    /// The rig calibration (what the drive's calibration files hold).
    pub fn calibration(&self) -> &Calibration {
        &self.rig.calib
    }

    /// The pinhole model of `cam`.
    pub fn camera(&self, cam: Camera) -> PinholeCamera {
        *self.rig.camera(cam)
    }

    /// Number of frames of the drive.
    pub fn frames(&self) -> usize {
        self.scene_from_cam2.len()
    }

    /// Number of boxes (buildings, car bodies and cabins, poles) in the scene.
    pub fn box_count(&self) -> usize {
        self.boxes.len()
    }

    fn check_frame(&self, frame: usize) -> Result<(), SynthError> {
        if frame < self.frames() {
            Ok(())
        } else {
            Err(SynthError::FrameOutOfRange {
                frame,
                frames: self.frames(),
            })
        }
    }

    /// Camera `cam` → scene frame at `frame` (rigid).
    pub fn scene_from_camera(&self, frame: usize, cam: Camera) -> Result<Matrix4<f64>, SynthError> {
        self.check_frame(frame)?;
        Ok(self.scene_from_cam2[frame] * self.rig.cam2_from_cam(cam))
    }

    /// Camera 2 at `frame` → camera 2 at frame 0: the pose `gt/poses_02.txt` holds.
    pub fn first_cam2_from_cam2(&self, frame: usize) -> Result<Matrix4<f64>, SynthError> {
        self.check_frame(frame)?;
        let first = self.scene_from_cam2[0];
        let inv = rigid_inverse(&first);
        Ok(inv * self.scene_from_cam2[frame])
    }

    /// Velodyne → scene frame at `frame` (affine: the calibration's rounded rotations).
    pub fn scene_from_velo(&self, frame: usize) -> Result<Matrix4<f64>, SynthError> {
        self.check_frame(frame)?;
        Ok(self.scene_from_cam2[frame] * self.rig.cam2_from_velo())
    }

    /// IMU → scene frame at `frame`.
    pub(crate) fn scene_from_imu(&self, frame: usize) -> Matrix4<f64> {
        self.scene_from_cam2[frame] * self.rig.cam2_from_imu()
    }

    /// The closest surface along the ray with `t_min < t < t_max`.
    fn trace(&self, ray: &Ray, t_min: f64, t_max: f64) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        let mut limit = t_max;
        if let Some((i, h)) = self.bvh.closest(&self.boxes, ray, t_min, limit) {
            limit = h.t;
            best = Some(Hit {
                t: h.t,
                surface: Surface::Box(i, h),
            });
        }
        if ray.dir.y > 0.0 {
            let t = (GROUND_Y_M - ray.origin.y) / ray.dir.y;
            if t > t_min && t < limit {
                limit = t;
                best = Some(Hit {
                    t,
                    surface: Surface::Ground,
                });
            }
        }
        if let Some((t, theta)) = self.backdrop.intersect(ray) {
            let y = ray.origin.y + t * ray.dir.y;
            let top = GROUND_Y_M - self.backdrop.skyline_m(theta, self.texture_seed);
            if t > t_min && t < limit && y >= top {
                best = Some(Hit {
                    t,
                    surface: Surface::Backdrop { theta },
                });
            }
        }
        best
    }

    /// Albedo (linear RGB) and scene-frame normal at a hit. `footprint_m` is the width of the
    /// patch of surface the sample stands for (0 for a point sample, as the LiDAR takes): texture
    /// detail finer than it is averaged out, so the same surface point is never drawn from a
    /// pattern the pixel grid cannot resolve.
    fn normal(&self, hit: &Hit) -> Vector3<f64> {
        match hit.surface {
            Surface::Ground => Vector3::new(0.0, -1.0, 0.0),
            Surface::Backdrop { .. } => Vector3::new(0.0, 0.0, 1.0),
            Surface::Box(i, h) => {
                self.boxes[i].rotate_to_scene(&(Vector3::ith(h.axis, 1.0) * h.sign))
            }
        }
    }

    fn surface_albedo(&self, ray: &Ray, hit: &Hit, footprint_m: f64) -> ([f32; 3], Vector3<f64>) {
        let p = ray.origin + ray.dir * hit.t;
        let seed = self.texture_seed;
        let fp = footprint_m;
        match hit.surface {
            Surface::Ground => (
                self.ground_albedo(p.x, p.z, fp),
                Vector3::new(0.0, -1.0, 0.0),
            ),
            Surface::Backdrop { theta } => {
                let arc = theta * self.backdrop.radius;
                let h = GROUND_Y_M - p.y;
                let n = fbm2(arc, h, 25.0, 4, seed ^ 0xbac0, fp);
                let hills = mix3([0.20, 0.27, 0.16], [0.34, 0.33, 0.26], n);
                let haze = [0.55, 0.62, 0.70];
                let normal = Vector3::new(
                    self.backdrop.centre_x - p.x,
                    0.0,
                    self.backdrop.centre_z - p.z,
                )
                .normalize();
                (
                    mix3(hills, haze, 0.45 + 0.2 * (h / 60.0).min(1.0) as f32),
                    normal,
                )
            }
            Surface::Box(i, h) => {
                let b = &self.boxes[i];
                let normal = b.rotate_to_scene(&(Vector3::ith(h.axis, 1.0) * h.sign));
                let height = GROUND_Y_M - p.y;
                // Face coordinates: `a` runs along the face, horizontally.
                let a = if h.axis == 0 { h.local.z } else { h.local.x };
                (self.box_albedo(i, &h, a, height, &p, fp), normal)
            }
        }
    }

    fn ground_albedo(&self, x: f64, z: f64, fp: f64) -> [f32; 3] {
        let seed = self.texture_seed;
        let d = self.road.lateral(x, z);
        let ad = d.abs();
        let grain = fbm2(x, z, 2.5, 3, seed ^ 0x11, fp) - 0.5;
        let fine = detail(0.3, fp) * (value2(x / 0.3, z / 0.3, seed ^ 0x12) - 0.5);
        if ad <= KERB_M {
            // Worn asphalt: mottling, darker repair patches with soft edges, aggregate.
            let patch = ((fbm2(x, z, 6.0, 2, seed ^ 0x14, fp) - 0.55) * 8.0).clamp(0.0, 1.0);
            let parking = if ad > LANE_EDGE_M { 0.03 } else { 0.0 };
            let asphalt = 0.21 + 0.28 * grain + 0.09 * fine - 0.06 * patch + parking;
            // Dashed centre line (3 m of every 9 m) and solid lane edges, box-filtered.
            let centre = interval(d, -0.07, 0.07, fp) * stripes(z, 9.0, 0.0, 3.0, fp);
            let edges = interval(d, LANE_EDGE_M - 0.08, LANE_EDGE_M + 0.08, fp)
                + interval(d, -LANE_EDGE_M - 0.08, -LANE_EDGE_M + 0.08, fp);
            let paint = (centre + edges).min(1.0);
            let v = asphalt + (0.72 + 0.1 * grain - asphalt) * paint;
            [v, v, v * 1.02]
        } else if ad <= KERB_M + 0.25 {
            let v = 0.55 + 0.08 * grain;
            [v, v, v * 0.97]
        } else if ad <= SIDEWALK_END_M {
            let tile_m = 0.8;
            let (tu, tv) = (z / tile_m, (ad - KERB_M) / tile_m);
            let k = 0.85
                + 0.3
                    * (0.5
                        + detail(tile_m, fp)
                            * (unit3(
                                tu.floor() as i64,
                                tv.floor() as i64,
                                d.signum() as i64,
                                seed,
                            ) - 0.5));
            let v = (0.47 + 0.08 * grain) * k;
            let gu = stripes(z, tile_m, 0.0, 0.056, fp);
            let gv = stripes(ad - KERB_M, tile_m, 0.0, 0.056, fp);
            let grout = gu + gv - gu * gv;
            mix3([v, v * 0.98, v * 0.94], [0.36, 0.35, 0.34], grout)
        } else {
            let n = fbm2(x, z, 4.0, 4, seed ^ 0x13, fp);
            scale3(
                mix3([0.16, 0.27, 0.09], [0.32, 0.26, 0.17], n),
                0.85 + 0.3 * (fine + 0.5),
            )
        }
    }

    fn box_albedo(
        &self,
        i: usize,
        h: &BoxHit,
        a: f64,
        height: f64,
        p: &Vector3<f64>,
        fp: f64,
    ) -> [f32; 3] {
        let seed = self.texture_seed;
        let pt = [p.x, p.y, p.z];
        match self.materials[i] {
            Material::Building {
                base,
                mortar,
                floor_m,
                window_pitch_m,
                window_w_m,
                window_h_m,
                height_m,
                offset_m,
                id,
            } => {
                if h.axis == 1 {
                    return [0.22, 0.21, 0.21];
                }
                let a = a + offset_m;
                // Brick-like courses in running bond, mortar joints box-filtered.
                let course_m = 0.3;
                let brick_m = 0.65;
                let joint_m = 0.05;
                let course = (height / course_m).floor();
                let shift = if (course as i64) % 2 == 0 {
                    0.0
                } else {
                    brick_m / 2.0
                };
                let brick = ((a + shift) / brick_m).floor();
                let tone = 1.0
                    + 0.28
                        * detail(course_m, fp)
                        * (unit3(brick as i64, course as i64, i64::from(id), seed ^ 0x23) - 0.5);
                let grime = 0.7 + 0.6 * fbm3(pt, 3.0, 3, seed ^ 0x24, fp);
                let jh = stripes(height, course_m, 0.0, joint_m, fp);
                let jv = stripes(a + shift, brick_m, 0.0, joint_m, fp);
                let joints = jh + jv - jh * jv;
                let wall = mix3(scale3(base, tone * grime), mix3(base, mortar, 0.45), joints);
                // Windows from the first floor up, whole windows only below the roof line.
                let floor = (height / floor_m).floor();
                let sill = 0.9;
                let has_window =
                    floor >= 1.0 && floor * floor_m + sill + window_h_m < height_m - 0.3;
                if !has_window {
                    return wall;
                }
                let frame_m = 0.09;
                let col_start = window_pitch_m / 2.0 - window_w_m / 2.0;
                let outer = stripes(a, window_pitch_m, col_start, window_w_m, fp)
                    * stripes(height, floor_m, sill, window_h_m, fp);
                let inner = stripes(
                    a,
                    window_pitch_m,
                    col_start + frame_m,
                    window_w_m - 2.0 * frame_m,
                    fp,
                ) * stripes(
                    height,
                    floor_m,
                    sill + frame_m,
                    window_h_m - 2.0 * frame_m,
                    fp,
                );
                let col = (a / window_pitch_m).floor();
                let k = 1.0
                    + 0.6
                        * detail(window_w_m, fp)
                        * (unit3(col as i64, floor as i64, i64::from(id), seed ^ 0x21) - 0.5);
                let refl = fbm2(a, height, 2.0, 3, seed ^ 0x22, fp);
                let glass = scale3([0.07, 0.09, 0.12], k * (0.8 + 0.5 * refl));
                let frame = [0.80, 0.79, 0.76];
                let mut c = scale3(wall, 1.0 - outer);
                for ch in 0..3 {
                    c[ch] += frame[ch] * (outer - inner) + glass[ch] * inner;
                }
                c
            }
            Material::CarBody {
                paint,
                length_m,
                id,
            } => {
                let n = 0.75 + 0.5 * fbm3(pt, 1.0, 3, seed ^ id, fp);
                if h.axis == 1 {
                    return scale3(paint, n);
                }
                // Tyres and shadow along the bottom, door seams, lights.
                let dark = interval(height, -1.0, 0.32, fp);
                let mut c = scale3(paint, n);
                if h.axis == 0 {
                    let seam = interval(
                        h.local.z.abs(),
                        0.2 * length_m - 0.03,
                        0.2 * length_m + 0.03,
                        fp,
                    );
                    c = mix3(c, scale3(paint, 0.7), seam);
                } else {
                    let lamp =
                        interval(height, 0.45, 0.6, fp) * interval(h.local.x.abs(), 0.45, 10.0, fp);
                    let colour = if h.sign > 0.0 {
                        [0.9, 0.9, 0.8]
                    } else {
                        [0.7, 0.05, 0.05]
                    };
                    c = mix3(c, colour, lamp);
                }
                mix3(c, [0.04, 0.04, 0.045], dark)
            }
            Material::CarCabin { paint, id } => {
                if h.axis == 1 {
                    return scale3(paint, 0.95);
                }
                // Pillars at the face borders, glass inside.
                let half = self.boxes[i].half;
                let (along, half_along) = if h.axis == 0 {
                    (h.local.z, half.z)
                } else {
                    (h.local.x, half.x)
                };
                let glass_part = interval(along, -half_along + 0.12, half_along - 0.12, fp);
                let refl = fbm3(pt, 1.5, 3, seed ^ id ^ 0x31, fp);
                let glass = scale3([0.08, 0.09, 0.11], 0.7 + 0.8 * refl);
                mix3(paint, glass, glass_part)
            }
            Material::Pole { id } => {
                let band = 0.78 + 0.22 * stripes(height, 1.0, 0.0, 0.5, fp);
                let n = 0.9
                    + 0.2
                        * detail(0.3, fp)
                        * (value2(height / 0.3, f64::from(id), seed ^ 0x41) - 0.5)
                    + 0.1;
                scale3([0.45, 0.46, 0.48], band * n)
            }
        }
    }
}

/// Inverse of a rigid homogeneous transform.
pub(crate) fn rigid_inverse(m: &Matrix4<f64>) -> Matrix4<f64> {
    let r = m.fixed_view::<3, 3>(0, 0).transpose();
    let t = -(r * m.fixed_view::<3, 1>(0, 3));
    let mut out = Matrix4::identity();
    out.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    out.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
    out
}

/// Direction of the sun (towards it) in the scene frame.
fn sun_dir() -> Vector3<f64> {
    Vector3::new(0.45, -0.8, 0.4).normalize()
}

/// Sky colour seen along a scene-frame direction (a function of the direction only).
fn sky_colour(dir: &Vector3<f64>, seed: u32) -> [f32; 3] {
    let d = dir.normalize();
    let up = (-d.y).max(0.0);
    let t = (up / 0.6).min(1.0) as f32;
    let base = mix3([0.78, 0.84, 0.92], [0.36, 0.52, 0.82], t);
    if up < 1e-3 {
        return base;
    }
    // Clouds painted on a plane at infinity: coordinates depend on the direction alone.
    let (cu, cv) = (d.x / up, d.z / up);
    let c = fbm2(cu, cv, 1.0 / 3.0, 4, seed ^ 0x51, 0.0);
    let cover = ((c - 0.5) * 3.0).clamp(0.0, 1.0);
    mix3(base, [0.95, 0.95, 0.96], cover * 0.85)
}

/// Linear radiance → 8-bit (gamma 2.2).
fn encode_u8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0).powf(1.0 / 2.2) * 255.0 + 0.5) as u8
}

/// Beam elevations of the simulated HDL-64E, degrees, top laser first: 32 lasers from +2° down
/// in 1/3° steps, then 32 from −8.83° to −24.8°.
pub fn hdl64_elevations_deg() -> Vec<f64> {
    let upper = (0..32).map(|k| 2.0 - f64::from(k) / 3.0);
    let lower_start = 2.0 - 32.0 / 3.0 - 0.5;
    let lower_step = (lower_start - -24.8) / 31.0;
    let lower = (0..32).map(move |j| lower_start - f64::from(j) * lower_step);
    upper.chain(lower).collect()
}

impl Scene {
    /// Radiance (linear RGB) seen along a ray, and the hit parameter (None for sky).
    /// `sample_angle_rad` is the angular spacing of the samples on the optical axis (1/f for one
    /// sample per pixel); the surface footprint follows from it, the distance and the incidence.
    fn shade(&self, ray: &Ray, sample_angle_rad: f64) -> ([f32; 3], Option<f64>) {
        match self.trace(ray, T_MIN, f64::INFINITY) {
            None => (sky_colour(&ray.dir, self.texture_seed), None),
            Some(hit) => {
                let normal = self.normal(&hit);
                let dir_len = ray.dir.norm();
                let cos_incidence = (normal.dot(&ray.dir).abs() / dir_len).max(0.01);
                // Width of the sample across the ray (camera rays have z = 1, so the angle
                // shrinks by cos²) over the square root of the incidence: between the narrow and
                // the stretched axis of the footprint.
                let footprint = hit.t * sample_angle_rad / dir_len / cos_incidence.sqrt();
                let (albedo, n) = self.surface_albedo(ray, &hit, footprint);
                let lambert = n.dot(&sun_dir()).max(0.0) as f32;
                (scale3(albedo, 0.45 + 0.6 * lambert), Some(hit.t))
            }
        }
    }

    /// Renders colour and camera-z depth for a camera at `scene_from_cam` (rigid). Pixel (r, c)
    /// is the ray through (u, v) = (c, r); with `supersample > 1` the colour is the mean of an
    /// n×n grid over the pixel square, the depth stays that of the centre ray.
    pub fn render(&self, scene_from_cam: &Matrix4<f64>, camera: &PinholeCamera) -> RenderedView {
        let size = camera.size;
        let (w, h) = (size.width, size.height);
        let n = self.cfg.supersample.max(1);
        let sample_angle = 2.0 / ((camera.fx + camera.fy) * n as f64);
        let origin = affine_apply(scene_from_cam, &Vector3::zeros());
        let mut rgb = vec![0u8; 3 * w * h];
        let mut depth = vec![0f32; w * h];
        rgb.par_chunks_mut(3 * w)
            .zip(depth.par_chunks_mut(w))
            .enumerate()
            .for_each(|(r, (rgb_row, depth_row))| {
                for c in 0..w {
                    let centre = Ray {
                        origin,
                        dir: rotate(scene_from_cam, &camera.ray_dir(c as f64, r as f64)),
                    };
                    let (mut colour, t) = self.shade(&centre, sample_angle);
                    if n > 1 {
                        let mut sum = [0f32; 3];
                        for i in 0..n {
                            for j in 0..n {
                                let du = (j as f64 + 0.5) / n as f64 - 0.5;
                                let dv = (i as f64 + 0.5) / n as f64 - 0.5;
                                let sample = if du == 0.0 && dv == 0.0 {
                                    colour
                                } else {
                                    let ray = Ray {
                                        origin,
                                        dir: rotate(
                                            scene_from_cam,
                                            &camera.ray_dir(c as f64 + du, r as f64 + dv),
                                        ),
                                    };
                                    self.shade(&ray, sample_angle).0
                                };
                                for k in 0..3 {
                                    sum[k] += sample[k];
                                }
                            }
                        }
                        colour = scale3(sum, 1.0 / (n * n) as f32);
                    }
                    for k in 0..3 {
                        rgb_row[3 * c + k] = encode_u8(colour[k]);
                    }
                    depth_row[c] = t.map_or(0.0, |t| t as f32);
                }
            });
        RenderedView {
            rgb,
            depth_m: DepthMap::from_vec(size, depth).unwrap_or_else(|_| DepthMap::zeros(size)),
        }
    }

    /// Camera-z depth only (metres, 0 for sky) of the pixel-centre rays, as [`Scene::render`].
    pub fn render_depth(&self, scene_from_cam: &Matrix4<f64>, camera: &PinholeCamera) -> DepthMap {
        let size = camera.size;
        let w = size.width;
        let origin = affine_apply(scene_from_cam, &Vector3::zeros());
        let mut depth = vec![0f32; size.area()];
        depth.par_chunks_mut(w).enumerate().for_each(|(r, row)| {
            for (c, out) in row.iter_mut().enumerate() {
                let ray = Ray {
                    origin,
                    dir: rotate(scene_from_cam, &camera.ray_dir(c as f64, r as f64)),
                };
                *out = self
                    .trace(&ray, T_MIN, f64::INFINITY)
                    .map_or(0.0, |h| h.t as f32);
            }
        });
        DepthMap::from_vec(size, depth).unwrap_or_else(|_| DepthMap::zeros(size))
    }

    /// Renders camera `cam` at `frame`.
    pub fn render_frame(&self, frame: usize, cam: Camera) -> Result<RenderedView, SynthError> {
        let pose = self.scene_from_camera(frame, cam)?;
        Ok(self.render(&pose, &self.camera(cam)))
    }

    /// The simulated HDL-64E scan of `frame` in the velodyne frame (x forward, y left, z up),
    /// laser-major (top laser first), azimuth from behind-left round through the front, with
    /// Gaussian range noise; misses and returns beyond the range limit are left out. The
    /// reflectance is the albedo's luminance. The scan is instantaneous (no motion skew).
    pub fn lidar_scan(&self, frame: usize) -> Result<PointCloud, SynthError> {
        let scene_from_velo = self.scene_from_velo(frame)?;
        let origin = affine_apply(&scene_from_velo, &Vector3::zeros());
        let elevations = hdl64_elevations_deg();
        let n_az = (360.0 / self.cfg.lidar_azimuth_step_deg).round() as usize;
        let step = 2.0 * PI / n_az as f64;
        let mut rng = ChaCha8Rng::seed_from_u64(self.cfg.seed);
        rng.set_stream(1 + frame as u64);
        let az_offset: f64 = rng.gen_range(0.0..1.0);
        let sigma = self.cfg.lidar_range_noise_m;
        let noise: Vec<f64> = match Normal::new(0.0, sigma) {
            Ok(normal) if sigma > 0.0 => (0..elevations.len() * n_az)
                .map(|_| normal.sample(&mut rng))
                .collect(),
            _ => vec![0.0; elevations.len() * n_az],
        };
        let max_range = self.cfg.lidar_max_range_m;
        let rings: Vec<Vec<VeloPoint>> = elevations
            .par_iter()
            .enumerate()
            .map(|(l, &elev_deg)| {
                let (se, ce) = elev_deg.to_radians().sin_cos();
                let mut ring = Vec::with_capacity(n_az);
                for j in 0..n_az {
                    let az = PI - (j as f64 + az_offset) * step;
                    let (sa, ca) = az.sin_cos();
                    let d_velo = Vector3::new(ce * ca, ce * sa, se);
                    let ray = Ray {
                        origin,
                        dir: rotate(&scene_from_velo, &d_velo),
                    };
                    let Some(hit) = self.trace(&ray, 0.5, max_range) else {
                        continue;
                    };
                    let range = hit.t + noise[l * n_az + j];
                    if range <= 0.5 || range > max_range {
                        continue;
                    }
                    let albedo = self.surface_albedo(&ray, &hit, 0.0).0;
                    let reflectance = luminance(albedo).clamp(0.0, 1.0);
                    let p = d_velo * range;
                    ring.push([p.x as f32, p.y as f32, p.z as f32, reflectance]);
                }
                ring
            })
            .collect();
        Ok(PointCloud::new(rings.into_iter().flatten().collect()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_scene() -> Scene {
        Scene::new(&SynthConfig {
            frames: 8,
            width: 160,
            height: 48,
            ..SynthConfig::default()
        })
        .unwrap()
    }

    #[test]
    fn ground_rows_have_the_pinhole_depth_of_their_pixel_centre() {
        // Camera 2 is level at 1.65 m, so the ground seen in row r is at z = 1.65·fy/(r − cy),
        // with row r's centre at v = r exactly.
        let scene = small_scene();
        let cam = scene.camera(Camera::Left);
        let pose = scene.scene_from_camera(0, Camera::Left).unwrap();
        let depth = scene.render_depth(&pose, &cam);
        let c = cam.cx.round() as usize;
        let mut checked = 0;
        for r in (cam.cy.ceil() as usize + 3)..cam.size.height {
            let expected = GROUND_Y_M * cam.fy / (r as f64 - cam.cy);
            if expected > 15.0 {
                // Far enough for the curving road to bring other lanes into the line of sight.
                continue;
            }
            let got = f64::from(depth.get(r, c));
            assert!(
                (got - expected).abs() <= 1e-6 * expected,
                "row {r}: {got} vs {expected}"
            );
            checked += 1;
        }
        assert!(checked > 10);
        // Colour rendering reports the same depth.
        let view = scene.render(&pose, &cam);
        assert_eq!(view.depth_m, depth);
        assert!(
            view.depth_m.count_valid() < view.depth_m.size().area(),
            "some sky"
        );
    }

    #[test]
    fn scans_cover_all_around_within_range() {
        let scene = small_scene();
        let scan = scene.lidar_scan(2).unwrap();
        let n_rays = 64 * (360.0f64 / scene.config().lidar_azimuth_step_deg).round() as usize;
        assert!(
            scan.len() > n_rays / 2 && scan.len() <= n_rays,
            "{}",
            scan.len()
        );
        let mut quadrants = [0usize; 4];
        for p in &scan.points {
            let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            assert!(r <= 120.0 && r > 0.5, "{r}");
            let q = (f64::from(p[1]).atan2(f64::from(p[0])) + PI) / (PI / 2.0);
            quadrants[(q as usize).min(3)] += 1;
            assert!((0.0..=1.0).contains(&p[3]));
        }
        assert!(
            quadrants.iter().all(|&q| q > scan.len() / 8),
            "{quadrants:?}"
        );
        assert!(matches!(
            scene.lidar_scan(8),
            Err(SynthError::FrameOutOfRange {
                frame: 8,
                frames: 8
            })
        ));
    }

    #[test]
    fn hdl64_beams_span_plus_2_to_minus_24_8_degrees() {
        let e = hdl64_elevations_deg();
        assert_eq!(e.len(), 64);
        assert!((e[0] - 2.0).abs() < 1e-12 && (e[63] + 24.8).abs() < 1e-9);
        assert!(e.windows(2).all(|w| w[0] > w[1]));
    }
}
