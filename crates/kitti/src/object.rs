//! The KITTI object-detection layout (`data_object_*`), as 3-D detectors and the Pseudo-LiDAR /
//! PatchNet pipelines read it:
//!
//! ```text
//! <root>/training/{image_2,image_3}/%06d.png
//! <root>/training/velodyne/%06d.bin
//! <root>/training/calib/%06d.txt      (P0..P3, R0_rect, Tr_velo_to_cam, Tr_imu_to_velo)
//! <root>/testing/…                    (same, no labels)
//! ```
//!
//! One calibration file per frame holds everything KITTI raw spreads over two files: `P2` is
//! raw's `P_rect_02`, `R0_rect` is `R_rect_00`, `Tr_velo_to_cam` is `[R | T]` (3×4). The file has
//! no image size (object images vary between 1224×370 and 1242×376), so the size comes from the
//! image. [`ObjectCalib::to_calibration`] gives a raw [`Calibration`] with that size, so every
//! raw-calibration consumer (projection, `pointcloud_io`) works on object frames unchanged, and
//! [`ObjectCalib::image_from_velo`] is composed in the same (numpy) order as the raw one.

use crate::calib::{rigid_from, CalibFile, Calibration, Camera, RectifiedCamera};
use crate::image_io::{read_image_size, read_rgb, RgbImage};
use crate::velodyne::{read_bin, VeloScan};
use crate::KittiError;
use fd_geom::ImageSize;
use nalgebra::{Matrix3, Matrix3x4, Matrix4, Vector3};
use std::path::{Path, PathBuf};

/// `training` or `testing`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum ObjectSplit {
    /// `training/` (7481 frames, with labels).
    Training,
    /// `testing/` (7518 frames).
    Testing,
}

impl ObjectSplit {
    /// The folder name.
    pub fn folder(self) -> &'static str {
        match self {
            ObjectSplit::Training => "training",
            ObjectSplit::Testing => "testing",
        }
    }
}

/// The single-file calibration of one object frame (`calib/%06d.txt`).
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectCalib {
    /// `P0` … `P3`: rectified camera 0 → homogeneous pixels of camera X.
    pub p: [Matrix3x4<f64>; 4],
    /// `R0_rect`: camera 0 → rectified camera 0.
    pub r0_rect: Matrix3<f64>,
    /// `Tr_velo_to_cam` as a 4×4: velodyne → (unrectified) camera 0.
    pub cam0_from_velo: Matrix4<f64>,
    /// `Tr_imu_to_velo` as a 4×4, when present.
    pub velo_from_imu: Option<Matrix4<f64>>,
    /// The file it was read from.
    pub path: PathBuf,
}

fn rigid34(file: &CalibFile, key: &str) -> Result<Matrix4<f64>, KittiError> {
    let v = file.numbers(key, 12)?;
    let m = Matrix3x4::from_row_slice(&v);
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let t = Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    Ok(rigid_from(&r, &t))
}

impl ObjectCalib {
    /// Reads an object calibration file.
    pub fn read(path: &Path) -> Result<Self, KittiError> {
        Self::from_parsed(&CalibFile::read(path)?)
    }

    /// Parses object calibration text; `path` is only used in messages.
    pub fn parse(path: &Path, text: &str) -> Result<Self, KittiError> {
        Self::from_parsed(&CalibFile::parse(path, text)?)
    }

    /// Builds it from a parsed file (`P0`..`P3`, `R0_rect`, `Tr_velo_to_cam` required;
    /// `Tr_imu_to_velo` optional).
    pub fn from_parsed(file: &CalibFile) -> Result<Self, KittiError> {
        let mut p = [Matrix3x4::zeros(); 4];
        for (i, m) in p.iter_mut().enumerate() {
            *m = Matrix3x4::from_row_slice(&file.numbers(&format!("P{i}"), 12)?);
        }
        let r0_rect = Matrix3::from_row_slice(&file.numbers("R0_rect", 9)?);
        let cam0_from_velo = rigid34(file, "Tr_velo_to_cam")?;
        let velo_from_imu = if file.contains("Tr_imu_to_velo") {
            Some(rigid34(file, "Tr_imu_to_velo")?)
        } else {
            None
        };
        Ok(Self {
            p,
            r0_rect,
            cam0_from_velo,
            velo_from_imu,
            path: file.path().to_path_buf(),
        })
    }

    /// `P_rect` of `cam` (`P0` … `P3`).
    pub fn p_rect(&self, cam: Camera) -> &Matrix3x4<f64> {
        &self.p[cam.index()]
    }

    /// `R0_rect` as a homogeneous 4×4.
    pub fn rect_from_cam0(&self) -> Matrix4<f64> {
        rigid_from(&self.r0_rect, &Vector3::zeros())
    }

    /// `R0_rect · Tr_velo_to_cam`: velodyne → rectified camera 0.
    pub fn rect_from_velo(&self) -> Matrix4<f64> {
        self.rect_from_cam0() * self.cam0_from_velo
    }

    /// `P_X · R0_rect · Tr_velo_to_cam`, composed exactly as
    /// [`Calibration::image_from_velo`] composes the raw matrices.
    pub fn image_from_velo(&self, cam: Camera) -> Matrix3x4<f64> {
        fd_geom::projection::compose_image_from_velo(
            self.p_rect(cam),
            &self.rect_from_cam0(),
            &self.cam0_from_velo,
        )
    }

    /// The raw-format calibration of this frame, every camera given `image_size` (the size of
    /// the frame's image; the file itself has none).
    pub fn to_calibration(&self, image_size: ImageSize) -> Calibration {
        Calibration {
            r_rect_00: self.r0_rect,
            cameras: std::array::from_fn(|i| {
                Some(RectifiedCamera {
                    p_rect: self.p[i],
                    size: image_size,
                })
            }),
            cam0_from_velo: self.cam0_from_velo,
            velo_from_imu: self.velo_from_imu,
            cam_to_cam_path: self.path.clone(),
        }
    }
}

/// A KITTI object-detection folder (one split of it).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KittiObject {
    root: PathBuf,
    split: ObjectSplit,
}

impl KittiObject {
    /// The `split` half of the dataset at `root` (the folder holding `training/` and `testing/`).
    pub fn new(root: impl Into<PathBuf>, split: ObjectSplit) -> Self {
        Self {
            root: root.into(),
            split,
        }
    }

    /// The dataset root.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The split.
    pub fn split(&self) -> ObjectSplit {
        self.split
    }

    /// `<root>/<split>`.
    pub fn split_dir(&self) -> PathBuf {
        self.root.join(self.split.folder())
    }

    /// `image_2/%06d.png` (camera 2) or `image_3/%06d.png` (camera 3).
    pub fn image_path(&self, id: u32, cam: Camera) -> PathBuf {
        self.split_dir()
            .join(format!("image_{}", cam.index()))
            .join(format!("{id:06}.png"))
    }

    /// `velodyne/%06d.bin`.
    pub fn velodyne_path(&self, id: u32) -> PathBuf {
        self.split_dir()
            .join("velodyne")
            .join(format!("{id:06}.bin"))
    }

    /// `calib/%06d.txt`.
    pub fn calib_path(&self, id: u32) -> PathBuf {
        self.split_dir().join("calib").join(format!("{id:06}.txt"))
    }

    /// Frame ids with an image of `cam`, sorted (names that are not six digits are skipped).
    pub fn frames(&self, cam: Camera) -> Result<Vec<u32>, KittiError> {
        let dir = self.split_dir().join(format!("image_{}", cam.index()));
        let entries = std::fs::read_dir(&dir).map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => KittiError::Missing {
                path: dir.clone(),
                what: "KITTI object image folder".into(),
            },
            _ => KittiError::io(&dir, e),
        })?;
        let mut ids = Vec::new();
        for entry in entries {
            let entry = entry.map_err(|e| KittiError::io(&dir, e))?;
            let name = entry.file_name();
            let Some(name) = name.to_str() else { continue };
            let Some(stem) = name.strip_suffix(".png") else {
                continue;
            };
            if stem.len() == 6 && stem.bytes().all(|b| b.is_ascii_digit()) {
                if let Ok(id) = stem.parse() {
                    ids.push(id);
                }
            }
        }
        ids.sort_unstable();
        Ok(ids)
    }

    /// Reads frame `id`'s calibration.
    pub fn read_calib(&self, id: u32) -> Result<ObjectCalib, KittiError> {
        ObjectCalib::read(&self.calib_path(id))
    }

    /// Reads frame `id`'s image of `cam`.
    pub fn read_image(&self, id: u32, cam: Camera) -> Result<RgbImage, KittiError> {
        read_rgb(&self.image_path(id, cam))
    }

    /// The size of frame `id`'s image (header only).
    pub fn image_size(&self, id: u32, cam: Camera) -> Result<ImageSize, KittiError> {
        read_image_size(&self.image_path(id, cam))
    }

    /// Reads frame `id`'s velodyne scan.
    pub fn read_velodyne(&self, id: u32) -> Result<VeloScan, KittiError> {
        read_bin(&self.velodyne_path(id))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // KITTI object training/calib/000000.txt.
    const CALIB: &str = "P0: 7.070493e+02 0.000000e+00 6.040814e+02 0.000000e+00 0.000000e+00 7.070493e+02 1.805066e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00\n\
P1: 7.070493e+02 0.000000e+00 6.040814e+02 -3.797842e+02 0.000000e+00 7.070493e+02 1.805066e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00\n\
P2: 7.070493e+02 0.000000e+00 6.040814e+02 4.575831e+01 0.000000e+00 7.070493e+02 1.805066e+02 -3.454157e-01 0.000000e+00 0.000000e+00 1.000000e+00 4.981016e-03\n\
P3: 7.070493e+02 0.000000e+00 6.040814e+02 -3.341081e+02 0.000000e+00 7.070493e+02 1.805066e+02 2.330660e+00 0.000000e+00 0.000000e+00 1.000000e+00 3.201153e-03\n\
R0_rect: 9.999128e-01 1.009263e-02 -8.511932e-03 -1.012729e-02 9.999406e-01 -4.037671e-03 8.470675e-03 4.123522e-03 9.999556e-01\n\
Tr_velo_to_cam: 6.927964e-03 -9.999722e-01 -2.757829e-03 -2.457729e-02 -1.162982e-03 2.749836e-03 -9.999955e-01 -6.127237e-02 9.999753e-01 6.931141e-03 -1.143899e-03 -3.321029e-01\n\
Tr_imu_to_velo: 9.999976e-01 7.553071e-04 -2.035826e-03 -8.086759e-01 -7.854027e-04 9.998898e-01 -1.482298e-02 3.195559e-01 2.024406e-03 1.482454e-02 9.998881e-01 -7.997231e-01\n";

    #[test]
    fn object_calib_gives_the_raw_matrices() {
        let c = ObjectCalib::parse(Path::new("000000.txt"), CALIB).unwrap();
        let size = ImageSize::new(1242, 375);
        let raw = c.to_calibration(size);
        for cam in Camera::ALL {
            assert_eq!(raw.image_from_velo(cam).unwrap(), c.image_from_velo(cam));
            assert_eq!(raw.camera(cam).unwrap().size, size);
        }
        assert_eq!(c.p_rect(Camera::Left)[(0, 3)], 4.575831e+01);
        // A point 10 m ahead of the velodyne lands near the principal point of camera 2, at a
        // depth close to 10 m minus the velodyne→camera offset.
        let x = c.image_from_velo(Camera::Left) * nalgebra::Vector4::new(10.0, 0.0, 0.0, 1.0);
        let (u, v) = (x[0] / x[2], x[1] / x[2]);
        assert!(
            (u - 604.0).abs() < 15.0 && (v - 180.0).abs() < 15.0,
            "{u} {v}"
        );
        assert!((x[2] - 9.67).abs() < 0.05, "{}", x[2]);
        let r = c.rect_from_velo() * nalgebra::Vector4::new(10.0, 0.0, 0.0, 1.0);
        assert!((r[2] - x[2]).abs() < 0.01);
        assert!(c.velo_from_imu.is_some());
    }

    #[test]
    fn bad_object_calib_names_the_file_and_key() {
        let e = ObjectCalib::parse(Path::new("000007.txt"), &CALIB.replace("R0_rect", "R9"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("000007.txt") && e.contains("R0_rect"), "{e}");
        let short = CALIB.replace(" -3.321029e-01", "");
        let e = ObjectCalib::parse(Path::new("000007.txt"), &short)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("Tr_velo_to_cam") && e.contains("11 values"),
            "{e}"
        );
    }

    #[test]
    fn layout_paths_and_frame_listing() {
        let dir = tempfile::tempdir().unwrap();
        let obj = KittiObject::new(dir.path(), ObjectSplit::Training);
        assert!(obj.frames(Camera::Left).is_err());
        let img_dir = dir.path().join("training/image_2");
        std::fs::create_dir_all(&img_dir).unwrap();
        for name in [
            "000003.png",
            "000001.png",
            "x.png",
            "0000001.png",
            "000002.jpg",
        ] {
            std::fs::write(img_dir.join(name), b"").unwrap();
        }
        assert_eq!(obj.frames(Camera::Left).unwrap(), vec![1, 3]);
        assert_eq!(
            obj.velodyne_path(42),
            dir.path().join("training/velodyne/000042.bin")
        );
        assert_eq!(
            obj.calib_path(42),
            dir.path().join("training/calib/000042.txt")
        );
        assert_eq!(
            obj.image_path(42, Camera::Right),
            dir.path().join("training/image_3/000042.png")
        );
    }
}
