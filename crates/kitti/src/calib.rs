//! KITTI raw calibration: `calib_cam_to_cam.txt`, `calib_velo_to_cam.txt`, `calib_imu_to_velo.txt`.
//!
//! The files are `key: v1 v2 ...` lines. Lines whose values are not all numbers (such as
//! `calib_time: 09-Jan-2012 13:57:47`) are kept as text and only rejected if a caller asks for
//! them as numbers, as monodepth2's reader does.

use crate::atomic::write_atomic;
use crate::KittiError;
use fd_geom::ImageSize;
use nalgebra::{Matrix3, Matrix3x4, Matrix4, Vector3};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// File name of the camera-to-camera calibration in a KITTI raw date folder.
pub const CAM_TO_CAM: &str = "calib_cam_to_cam.txt";
/// File name of the velodyne-to-camera calibration in a KITTI raw date folder.
pub const VELO_TO_CAM: &str = "calib_velo_to_cam.txt";
/// File name of the IMU-to-velodyne calibration in a KITTI raw date folder.
pub const IMU_TO_VELO: &str = "calib_imu_to_velo.txt";

/// A KITTI camera: 0/1 are the grey pair, 2/3 the colour pair (`image_02` is the left colour
/// camera FusionDepth uses for side `l`, `image_03` the right one for side `r`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum Camera {
    /// Left greyscale camera (`image_00`).
    Gray0,
    /// Right greyscale camera (`image_01`).
    Gray1,
    /// Left colour camera (`image_02`), split side `l`.
    Left,
    /// Right colour camera (`image_03`), split side `r`.
    Right,
}

impl Camera {
    /// KITTI's camera index 0..3.
    pub fn index(self) -> usize {
        match self {
            Camera::Gray0 => 0,
            Camera::Gray1 => 1,
            Camera::Left => 2,
            Camera::Right => 3,
        }
    }

    /// The colour camera of a split-file side letter (`l` or `r`).
    pub fn from_side(side: char) -> Option<Self> {
        match side {
            'l' => Some(Camera::Left),
            'r' => Some(Camera::Right),
            _ => None,
        }
    }

    /// The image folder name, e.g. `image_02`.
    pub fn folder(self) -> String {
        format!("image_{:02}", self.index())
    }

    /// All four cameras in index order.
    pub const ALL: [Camera; 4] = [Camera::Gray0, Camera::Gray1, Camera::Left, Camera::Right];
}

/// A parsed `key: values` calibration file.
#[derive(Debug, Clone)]
pub struct CalibFile {
    path: PathBuf,
    /// Key → (1-based line number, value text); a repeated key keeps its last line.
    entries: BTreeMap<String, (usize, String)>,
}

impl CalibFile {
    /// Reads and parses a calibration file.
    pub fn read(path: &Path) -> Result<Self, KittiError> {
        let text = std::fs::read_to_string(path).map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => KittiError::Missing {
                path: path.to_path_buf(),
                what: "calibration file".into(),
            },
            _ => KittiError::io(path, e),
        })?;
        Self::parse(path, &text)
    }

    /// Parses calibration text; `path` is only used in error messages.
    pub fn parse(path: &Path, text: &str) -> Result<Self, KittiError> {
        let mut entries = BTreeMap::new();
        for (i, raw) in text.lines().enumerate() {
            let line = raw.trim();
            if line.is_empty() {
                continue;
            }
            let Some((key, value)) = line.split_once(':') else {
                return Err(KittiError::Parse {
                    path: path.to_path_buf(),
                    line: i + 1,
                    message: format!("expected `key: values`, found `{line}`"),
                });
            };
            entries.insert(key.trim().to_string(), (i + 1, value.trim().to_string()));
        }
        Ok(Self {
            path: path.to_path_buf(),
            entries,
        })
    }

    /// The file this was read from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// True when `key` is present.
    pub fn contains(&self, key: &str) -> bool {
        self.entries.contains_key(key)
    }

    /// The raw text of `key`.
    pub fn text(&self, key: &str) -> Result<&str, KittiError> {
        self.entry(key).map(|(_, text)| text)
    }

    /// `key`'s 1-based line number and value text.
    fn entry(&self, key: &str) -> Result<(usize, &str), KittiError> {
        self.entries
            .get(key)
            .map(|(line, text)| (*line, text.as_str()))
            .ok_or_else(|| KittiError::MissingKey {
                path: self.path.clone(),
                key: key.to_string(),
            })
    }

    /// The values of `key` as numbers; exactly `expected` of them must be present.
    pub fn numbers(&self, key: &str, expected: usize) -> Result<Vec<f64>, KittiError> {
        let (line, text) = self.entry(key)?;
        let mut out = Vec::with_capacity(expected);
        for tok in text.split_whitespace() {
            let v: f64 = tok.parse().map_err(|_| KittiError::Parse {
                path: self.path.clone(),
                line,
                message: format!("key `{key}`: `{tok}` is not a number"),
            })?;
            if !v.is_finite() {
                return Err(KittiError::Parse {
                    path: self.path.clone(),
                    line,
                    message: format!("key `{key}`: value `{tok}` is not finite"),
                });
            }
            out.push(v);
        }
        if out.len() != expected {
            return Err(KittiError::CalibShape {
                path: self.path.clone(),
                line,
                key: key.to_string(),
                found: out.len(),
                expected,
            });
        }
        Ok(out)
    }

    fn mat3(&self, key: &str) -> Result<Matrix3<f64>, KittiError> {
        Ok(Matrix3::from_row_slice(&self.numbers(key, 9)?))
    }

    fn mat34(&self, key: &str) -> Result<Matrix3x4<f64>, KittiError> {
        Ok(Matrix3x4::from_row_slice(&self.numbers(key, 12)?))
    }

    fn rigid(&self) -> Result<Matrix4<f64>, KittiError> {
        let r = self.mat3("R")?;
        let t = Vector3::from_row_slice(&self.numbers("T", 3)?);
        Ok(rigid_from(&r, &t))
    }

    fn size(&self, key: &str) -> Result<ImageSize, KittiError> {
        let v = self.numbers(key, 2)?;
        let bad = |x: f64| x < 1.0 || x.fract() != 0.0 || x > 1e6;
        if bad(v[0]) || bad(v[1]) {
            return Err(KittiError::Parse {
                path: self.path.clone(),
                line: self.entry(key)?.0,
                message: format!("key `{key}`: `{} {}` is not an image size", v[0], v[1]),
            });
        }
        Ok(ImageSize::new(v[0] as usize, v[1] as usize))
    }
}

/// A homogeneous 4×4 rigid transform from a rotation and a translation.
pub fn rigid_from(r: &Matrix3<f64>, t: &Vector3<f64>) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(r);
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(t);
    m
}

/// The rectified model of one camera: what `P_rect_0X` projects and at which image size.
#[derive(Debug, Clone, PartialEq)]
pub struct RectifiedCamera {
    /// `P_rect_0X`: rectified camera-0 coordinates → homogeneous pixels of camera X.
    pub p_rect: Matrix3x4<f64>,
    /// `S_rect_0X`: the rectified image size.
    pub size: ImageSize,
}

impl RectifiedCamera {
    /// Focal lengths and principal point (fx, fy, cx, cy) in pixels.
    pub fn intrinsics_px(&self) -> [f64; 4] {
        let p = &self.p_rect;
        [p[(0, 0)], p[(1, 1)], p[(0, 2)], p[(1, 2)]]
    }
}

/// The calibration of one KITTI raw date folder.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// `R_rect_00`: camera 0 → rectified camera 0.
    pub r_rect_00: Matrix3<f64>,
    /// The rectified cameras present in `calib_cam_to_cam.txt`, by KITTI index.
    pub cameras: [Option<RectifiedCamera>; 4],
    /// `[R | T]` of `calib_velo_to_cam.txt`: velodyne → unrectified camera 0.
    pub cam0_from_velo: Matrix4<f64>,
    /// `[R | T]` of `calib_imu_to_velo.txt` (IMU/GPS → velodyne), when that file exists.
    pub velo_from_imu: Option<Matrix4<f64>>,
    /// Where `calib_cam_to_cam.txt` was read from (for error messages).
    pub cam_to_cam_path: PathBuf,
}

impl Calibration {
    /// Reads the calibration files of a KITTI raw date folder (e.g. `kitti_data/2011_09_26`).
    /// `calib_imu_to_velo.txt` is optional; the other two are required.
    pub fn load_dir(date_dir: &Path) -> Result<Self, KittiError> {
        let imu = date_dir.join(IMU_TO_VELO);
        let imu = imu.exists().then_some(imu);
        Self::load_files(
            &date_dir.join(CAM_TO_CAM),
            &date_dir.join(VELO_TO_CAM),
            imu.as_deref(),
        )
    }

    /// Reads calibration from explicit file paths.
    pub fn load_files(
        cam_to_cam: &Path,
        velo_to_cam: &Path,
        imu_to_velo: Option<&Path>,
    ) -> Result<Self, KittiError> {
        let c2c = CalibFile::read(cam_to_cam)?;
        let v2c = CalibFile::read(velo_to_cam)?;
        let imu = imu_to_velo.map(CalibFile::read).transpose()?;
        Self::from_parsed(&c2c, &v2c, imu.as_ref())
    }

    /// Builds the calibration from parsed files.
    pub fn from_parsed(
        cam_to_cam: &CalibFile,
        velo_to_cam: &CalibFile,
        imu_to_velo: Option<&CalibFile>,
    ) -> Result<Self, KittiError> {
        let r_rect_00 = cam_to_cam.mat3("R_rect_00")?;
        let mut cameras: [Option<RectifiedCamera>; 4] = Default::default();
        for cam in Camera::ALL {
            let i = cam.index();
            let pk = format!("P_rect_{i:02}");
            let sk = format!("S_rect_{i:02}");
            if !cam_to_cam.contains(&pk) {
                continue;
            }
            if !cam_to_cam.contains(&sk) {
                // Trimmed files (such as the reference fixture) carry P_rect_00 without
                // S_rect_00; a camera nobody asks for must not make the whole file unreadable.
                tracing::debug!(
                    "{}: `{pk}` without `{sk}`; camera {i} left out",
                    cam_to_cam.path().display()
                );
                continue;
            }
            cameras[i] = Some(RectifiedCamera {
                p_rect: cam_to_cam.mat34(&pk)?,
                size: cam_to_cam.size(&sk)?,
            });
        }
        if cameras.iter().all(Option::is_none) {
            return Err(KittiError::MissingKey {
                path: cam_to_cam.path().to_path_buf(),
                key: "P_rect_02".into(),
            });
        }
        Ok(Self {
            r_rect_00,
            cameras,
            cam0_from_velo: velo_to_cam.rigid()?,
            velo_from_imu: imu_to_velo.map(CalibFile::rigid).transpose()?,
            cam_to_cam_path: cam_to_cam.path().to_path_buf(),
        })
    }

    /// The rectified model of `cam`; an error naming the file and the key when it is absent.
    pub fn camera(&self, cam: Camera) -> Result<&RectifiedCamera, KittiError> {
        self.cameras[cam.index()]
            .as_ref()
            .ok_or_else(|| KittiError::MissingKey {
                path: self.cam_to_cam_path.clone(),
                key: format!("P_rect_{0:02}` / `S_rect_{0:02}", cam.index()),
            })
    }

    /// `R_rect_00` as a homogeneous 4×4.
    pub fn rect_from_cam0(&self) -> Matrix4<f64> {
        rigid_from(&self.r_rect_00, &Vector3::zeros())
    }

    /// `P_rect_0X · R_rect_00 · [R|T]`: velodyne points → homogeneous pixels of `cam`, exactly
    /// the matrix monodepth2's `generate_depth_map` builds, composed in numpy's (fused
    /// multiply-add) order so projected depths match the official ones bit for bit.
    pub fn image_from_velo(&self, cam: Camera) -> Result<Matrix3x4<f64>, KittiError> {
        let c = self.camera(cam)?;
        Ok(fd_geom::projection::compose_image_from_velo(
            &c.p_rect,
            &self.rect_from_cam0(),
            &self.cam0_from_velo,
        ))
    }

    /// Writes `calib_cam_to_cam.txt`, `calib_velo_to_cam.txt` (and `calib_imu_to_velo.txt` when
    /// known) into `date_dir` in KITTI's `key: %e` style, atomically.
    pub fn write_dir(&self, date_dir: &Path) -> Result<(), KittiError> {
        let fmt = |v: &[f64]| {
            v.iter()
                .map(|x| format!("{x:.6e}"))
                .collect::<Vec<_>>()
                .join(" ")
        };
        let rows3 = |m: &Matrix3<f64>| {
            let mut v = Vec::with_capacity(9);
            for r in 0..3 {
                for c in 0..3 {
                    v.push(m[(r, c)]);
                }
            }
            v
        };
        let rows34 = |m: &Matrix3x4<f64>| {
            let mut v = Vec::with_capacity(12);
            for r in 0..3 {
                for c in 0..4 {
                    v.push(m[(r, c)]);
                }
            }
            v
        };
        let stamp = "01-Jan-2026 00:00:00";
        write_atomic(&date_dir.join(CAM_TO_CAM), |w| {
            writeln!(w, "calib_time: {stamp}")?;
            writeln!(w, "corner_dist: {}", fmt(&[9.95e-2]))?;
            writeln!(w, "R_rect_00: {}", fmt(&rows3(&self.r_rect_00)))?;
            for cam in Camera::ALL {
                let Some(c) = &self.cameras[cam.index()] else {
                    continue;
                };
                let i = cam.index();
                let size = [c.size.width as f64, c.size.height as f64];
                let k = c.p_rect.fixed_view::<3, 3>(0, 0).into_owned();
                writeln!(w, "S_{i:02}: {}", fmt(&size))?;
                writeln!(w, "K_{i:02}: {}", fmt(&rows3(&k)))?;
                writeln!(w, "D_{i:02}: {}", fmt(&[0.0; 5]))?;
                writeln!(w, "R_{i:02}: {}", fmt(&rows3(&Matrix3::identity())))?;
                let tx = -c.p_rect[(0, 3)] / c.p_rect[(0, 0)];
                writeln!(w, "T_{i:02}: {}", fmt(&[tx, 0.0, 0.0]))?;
                writeln!(w, "S_rect_{i:02}: {}", fmt(&size))?;
                if i != 0 {
                    writeln!(w, "R_rect_{i:02}: {}", fmt(&rows3(&Matrix3::identity())))?;
                }
                writeln!(w, "P_rect_{i:02}: {}", fmt(&rows34(&c.p_rect)))?;
            }
            Ok(())
        })?;
        let rigid_lines = |w: &mut dyn Write, m: &Matrix4<f64>| -> std::io::Result<()> {
            let r = m.fixed_view::<3, 3>(0, 0).into_owned();
            let t = [m[(0, 3)], m[(1, 3)], m[(2, 3)]];
            writeln!(w, "calib_time: {stamp}")?;
            writeln!(w, "R: {}", fmt(&rows3(&r)))?;
            writeln!(w, "T: {}", fmt(&t))
        };
        write_atomic(&date_dir.join(VELO_TO_CAM), |w| {
            rigid_lines(w, &self.cam0_from_velo)?;
            writeln!(w, "delta_f: {}", fmt(&[0.0, 0.0]))?;
            writeln!(w, "delta_c: {}", fmt(&[0.0, 0.0]))
        })?;
        if let Some(m) = &self.velo_from_imu {
            write_atomic(&date_dir.join(IMU_TO_VELO), |w| rigid_lines(w, m))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const C2C: &str = "calib_time: 09-Jan-2012 13:57:47\n\
        R_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01\n\
        S_rect_02: 1.242000e+03 3.750000e+02\n\
        P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03\n";
    const V2C: &str = "calib_time: 15-Mar-2012 11:37:16\n\
        R: 7.533745e-03 -9.999714e-01 -6.166020e-04 1.480249e-02 7.280733e-04 -9.998902e-01 9.998621e-01 7.523790e-03 1.480755e-02\n\
        T: -4.069766e-03 -7.631618e-02 -2.717806e-01\n";

    fn parse(text: &str) -> CalibFile {
        CalibFile::parse(Path::new("x.txt"), text).unwrap()
    }

    #[test]
    fn parses_and_composes() {
        let c = Calibration::from_parsed(&parse(C2C), &parse(V2C), None).unwrap();
        let cam = c.camera(Camera::Left).unwrap();
        assert_eq!(cam.size, ImageSize::new(1242, 375));
        assert!(c.camera(Camera::Right).is_err());
        let p = c.image_from_velo(Camera::Left).unwrap();
        // A point 10 m ahead of the velodyne projects near the principal point.
        let x = p * nalgebra::Vector4::new(10.0, 0.0, 0.0, 1.0);
        let (u, v) = (x[0] / x[2], x[1] / x[2]);
        assert!(
            (u - 609.0).abs() < 10.0 && (v - 172.0).abs() < 20.0,
            "{u} {v}"
        );
    }

    #[test]
    fn bad_inputs_name_file_and_key() {
        let missing = C2C.replace("R_rect_00", "R_rect_99");
        let e = Calibration::from_parsed(&parse(&missing), &parse(V2C), None).unwrap_err();
        assert!(e.to_string().contains("R_rect_00"), "{e}");
        let short = V2C.replace(" -2.717806e-01", "");
        let e = Calibration::from_parsed(&parse(C2C), &parse(&short), None).unwrap_err();
        // Line numbers count from 1: `T` is the third line of V2C.
        assert!(
            e.to_string()
                .starts_with("x.txt:3: key `T` has 2 values, expected 3"),
            "{e}"
        );
        let nan = V2C.replace("-2.717806e-01", "abc");
        let e = Calibration::from_parsed(&parse(C2C), &parse(&nan), None).unwrap_err();
        assert!(e.to_string().starts_with("x.txt:3: key `T`"), "{e}");
        assert!(e.to_string().contains("not a number"), "{e}");
        let crlf = V2C.replace('\n', "\r\n").replace("-7.631618e-02", "inf");
        let e = Calibration::from_parsed(&parse(C2C), &parse(&crlf), None).unwrap_err();
        assert!(e.to_string().starts_with("x.txt:3: key `T`"), "{e}");
        let e = CalibFile::parse(Path::new("y.txt"), "garbage line\n").unwrap_err();
        assert!(e.to_string().starts_with("y.txt:1:"), "{e}");
        let e = CalibFile::read(Path::new("/nonexistent/calib_cam_to_cam.txt")).unwrap_err();
        assert!(e.to_string().contains("missing calibration file"), "{e}");
    }

    #[test]
    fn write_read_round_trip() {
        let c = Calibration::from_parsed(&parse(C2C), &parse(V2C), None).unwrap();
        let dir = tempfile::tempdir().unwrap();
        c.write_dir(dir.path()).unwrap();
        let back = Calibration::load_dir(dir.path()).unwrap();
        assert!(
            (back.image_from_velo(Camera::Left).unwrap()
                - c.image_from_velo(Camera::Left).unwrap())
            .abs()
            .max()
                < 1e-6
        );
    }
}
