//! The KITTI raw-data layout:
//!
//! ```text
//! <root>/<date>/calib_{cam_to_cam,velo_to_cam,imu_to_velo}.txt
//! <root>/<date>/<date>_drive_<NNNN>_sync/
//!     image_00 … image_03/{data/%010d.png|jpg, timestamps.txt}
//!     velodyne_points/{data/%010d.bin, timestamps.txt, timestamps_start.txt, timestamps_end.txt}
//!     oxts/{data/%010d.txt, dataformat.txt, timestamps.txt}
//! ```
//!
//! A drive is named by its folder relative to the root, `2011_09_26/2011_09_26_drive_0001_sync`,
//! exactly as monodepth2's split files name it.

use crate::calib::{Calibration, Camera};
use crate::image_io::{self, RgbImage};
use crate::oxts::{self, OxtsPacket};
use crate::timestamps::{self, Timestamps};
use crate::velodyne::{self, VeloScan};
use crate::KittiError;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// One drive folder, `<date>/<drive name>` relative to the KITTI raw root.
#[derive(
    Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
pub struct DriveId {
    folder: String,
}

impl DriveId {
    /// Parses `<date>/<drive>` (a trailing `/` is ignored). Both parts must be non-empty plain
    /// folder names (no `..`, no further `/` or `\`); the error says what is wrong.
    pub fn parse(folder: &str) -> Result<Self, KittiError> {
        let folder = folder.trim().trim_end_matches('/');
        let bad = || {
            KittiError::invalid_text(
                "drive folder",
                format!("`{folder}` is not a drive folder `<date>/<date>_drive_<NNNN>_sync`"),
            )
        };
        let Some((date, name)) = folder.split_once('/') else {
            return Err(bad());
        };
        let plain = |s: &str| !s.is_empty() && s != "." && s != ".." && !s.contains(['/', '\\']);
        if !plain(date) || !plain(name) {
            return Err(bad());
        }
        Ok(Self {
            folder: folder.to_string(),
        })
    }

    /// The standard name of drive `number` of `date`: `<date>/<date>_drive_<NNNN>_sync`.
    pub fn new(date: &str, number: u32) -> Self {
        Self {
            folder: format!("{date}/{date}_drive_{number:04}_sync"),
        }
    }

    /// The folder relative to the root, e.g. `2011_09_26/2011_09_26_drive_0001_sync`.
    pub fn folder(&self) -> &str {
        &self.folder
    }

    /// The date folder, e.g. `2011_09_26`.
    pub fn date(&self) -> &str {
        self.folder.split_once('/').map_or("", |(d, _)| d)
    }

    /// The drive folder name, e.g. `2011_09_26_drive_0001_sync`.
    pub fn name(&self) -> &str {
        self.folder.split_once('/').map_or("", |(_, n)| n)
    }

    /// The drive number parsed from a standard name (`…_drive_0001_sync` → 1), if it has one.
    pub fn number(&self) -> Option<u32> {
        let rest = self.name().split("_drive_").nth(1)?;
        rest.trim_end_matches("_sync").parse().ok()
    }
}

impl std::fmt::Display for DriveId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.folder)
    }
}

/// One camera frame of a drive: what a split-file line names.
#[derive(Debug, Clone, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct FrameRef {
    /// The drive.
    pub drive: DriveId,
    /// The frame index (file name `%010d`).
    pub frame: u32,
    /// The camera (`l` = [`Camera::Left`], `r` = [`Camera::Right`] in split files).
    pub camera: Camera,
}

impl FrameRef {
    /// A frame reference.
    pub fn new(drive: DriveId, frame: u32, camera: Camera) -> Self {
        Self {
            drive,
            frame,
            camera,
        }
    }

    /// The same camera `offset` frames later (earlier when negative); `None` below frame 0 or
    /// past `u32::MAX`.
    pub fn neighbour(&self, offset: i64) -> Option<FrameRef> {
        let f = i64::from(self.frame).checked_add(offset)?;
        let frame = u32::try_from(f).ok()?;
        Some(Self {
            frame,
            ..self.clone()
        })
    }

    /// The same frame seen by the other camera of the stereo pair (0↔1, 2↔3).
    pub fn stereo_pair(&self) -> FrameRef {
        let camera = match self.camera {
            Camera::Gray0 => Camera::Gray1,
            Camera::Gray1 => Camera::Gray0,
            Camera::Left => Camera::Right,
            Camera::Right => Camera::Left,
        };
        Self {
            camera,
            ..self.clone()
        }
    }
}

impl PartialOrd for FrameRef {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for FrameRef {
    /// By drive, then frame, then camera index.
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        (&self.drive, self.frame, self.camera.index()).cmp(&(
            &other.drive,
            other.frame,
            other.camera.index(),
        ))
    }
}

impl std::fmt::Display for FrameRef {
    /// The split-file form for colour cameras (`<folder> <frame> <l|r>`), camera index otherwise.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let side = match self.camera {
            Camera::Left => "l".to_string(),
            Camera::Right => "r".to_string(),
            other => other.index().to_string(),
        };
        write!(f, "{} {} {side}", self.drive, self.frame)
    }
}

/// Image file extensions of the raw layout.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
pub enum ImageExt {
    /// `.jpg`: what monodepth2 and FusionDepth read by default (after their PNG→JPEG step).
    #[default]
    Jpg,
    /// `.png`: KITTI's original files (monodepth2 `--png`).
    Png,
}

impl ImageExt {
    /// The extension without a dot.
    pub fn as_str(self) -> &'static str {
        match self {
            ImageExt::Jpg => "jpg",
            ImageExt::Png => "png",
        }
    }

    /// The other extension.
    pub fn other(self) -> Self {
        match self {
            ImageExt::Jpg => ImageExt::Png,
            ImageExt::Png => ImageExt::Jpg,
        }
    }
}

/// Which image files [`KittiRaw::image_path`] accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ImagePolicy {
    /// The extension tried first.
    pub prefer: ImageExt,
    /// Whether the other extension is tried when the preferred file is absent.
    pub fallback: bool,
}

impl Default for ImagePolicy {
    /// `.jpg` first (the official default), then `.png`.
    fn default() -> Self {
        Self {
            prefer: ImageExt::Jpg,
            fallback: true,
        }
    }
}

/// A sensor folder of a drive, for its `timestamps.txt`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Sensor {
    /// `image_0X/`.
    Image(Camera),
    /// `velodyne_points/` (`timestamps.txt`: the middle of each sweep).
    Velodyne,
    /// `velodyne_points/timestamps_start.txt`.
    VelodyneStart,
    /// `velodyne_points/timestamps_end.txt`.
    VelodyneEnd,
    /// `oxts/`.
    Oxts,
}

/// Which files a frame needs (see [`KittiRaw::check_frame`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct FrameNeeds {
    /// The frame's image (always checked when true).
    pub image: bool,
    /// The frame's velodyne scan.
    pub velodyne: bool,
    /// The images of frames −1 and +1 (and their scans when `velodyne`), as stage-1 training
    /// loads them.
    pub neighbours: bool,
    /// The image of the other stereo camera at the same frame.
    pub stereo: bool,
}

impl FrameNeeds {
    /// Evaluation: the frame's image and scan.
    pub const EVAL: FrameNeeds = FrameNeeds {
        image: true,
        velodyne: true,
        neighbours: false,
        stereo: false,
    };
    /// Monocular training with LiDAR (FusionDepth stage 1): image and scan of frames −1, 0, +1.
    pub const TRAIN: FrameNeeds = FrameNeeds {
        image: true,
        velodyne: true,
        neighbours: true,
        stereo: false,
    };
    /// Only the frame's image.
    pub const IMAGE: FrameNeeds = FrameNeeds {
        image: true,
        velodyne: false,
        neighbours: false,
        stereo: false,
    };
}

/// A KITTI raw dataset rooted at a folder (monodepth2's `kitti_data/`). Calibrations are read
/// once per date and shared between clones.
#[derive(Debug, Clone)]
pub struct KittiRaw {
    root: PathBuf,
    images: ImagePolicy,
    calib_cache: Arc<Mutex<HashMap<String, Arc<Calibration>>>>,
}

/// Frame indices of the `%010d.<ext>` files in `dir`, sorted and unique.
fn list_frames(dir: &Path, exts: &[&str], what: &str) -> Result<Vec<u32>, KittiError> {
    let entries = std::fs::read_dir(dir).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => KittiError::Missing {
            path: dir.to_path_buf(),
            what: format!("{what} folder"),
        },
        _ => KittiError::io(dir, e),
    })?;
    let mut frames = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| KittiError::io(dir, e))?;
        let name = entry.file_name();
        let Some(name) = name.to_str() else { continue };
        let Some((stem, ext)) = name.rsplit_once('.') else {
            continue;
        };
        if !exts.iter().any(|e| e.eq_ignore_ascii_case(ext)) {
            continue;
        }
        if stem.is_empty() || !stem.bytes().all(|b| b.is_ascii_digit()) {
            continue;
        }
        if let Ok(f) = stem.parse::<u32>() {
            frames.push(f);
        }
    }
    frames.sort_unstable();
    frames.dedup();
    Ok(frames)
}

/// "image of frame 12" or "image of frame 12 (neighbour of frame 13)".
fn describe(what: &str, frame: u32, of: Option<(&str, u32)>) -> String {
    match of {
        Some((rel, f)) => format!("{what} of frame {frame} ({rel} of frame {f})"),
        None => format!("{what} of frame {frame}"),
    }
}

impl KittiRaw {
    /// A dataset at `root` reading images with the default [`ImagePolicy`] (`.jpg`, then `.png`).
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self {
            root: root.into(),
            images: ImagePolicy::default(),
            calib_cache: Arc::default(),
        }
    }

    /// The same dataset with another image policy.
    pub fn with_image_policy(mut self, images: ImagePolicy) -> Self {
        self.images = images;
        self
    }

    /// The root folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The image policy.
    pub fn image_policy(&self) -> ImagePolicy {
        self.images
    }

    /// `<root>/<date>`, where the calibration files are.
    pub fn date_dir(&self, date: &str) -> PathBuf {
        self.root.join(date)
    }

    /// `<root>/<date>/<drive>`.
    pub fn drive_dir(&self, drive: &DriveId) -> PathBuf {
        self.root.join(drive.date()).join(drive.name())
    }

    /// `<drive>/image_0X/data`.
    pub fn image_dir(&self, drive: &DriveId, camera: Camera) -> PathBuf {
        self.drive_dir(drive).join(camera.folder()).join("data")
    }

    /// The image path with a given extension (whether or not it exists).
    pub fn image_path_with_ext(&self, frame: &FrameRef, ext: ImageExt) -> PathBuf {
        self.image_dir(&frame.drive, frame.camera).join(format!(
            "{:010}.{}",
            frame.frame,
            ext.as_str()
        ))
    }

    /// The existing image file of a frame, trying the preferred extension and then (if the
    /// policy allows) the other one. When neither exists: [`KittiError::Missing`] naming the
    /// preferred path.
    pub fn image_path(&self, frame: &FrameRef) -> Result<PathBuf, KittiError> {
        self.image_path_for(frame, None)
    }

    fn image_path_for(
        &self,
        frame: &FrameRef,
        of: Option<(&str, u32)>,
    ) -> Result<PathBuf, KittiError> {
        let preferred = self.image_path_with_ext(frame, self.images.prefer);
        if preferred.is_file() {
            return Ok(preferred);
        }
        let mut what = describe(&format!("{} image", frame.camera.folder()), frame.frame, of);
        if self.images.fallback {
            let other = self.image_path_with_ext(frame, self.images.prefer.other());
            if other.is_file() {
                return Ok(other);
            }
            what.push_str(&format!(
                " (no .{} file either)",
                self.images.prefer.other().as_str()
            ));
        }
        Err(KittiError::Missing {
            path: preferred,
            what,
        })
    }

    /// `<drive>/velodyne_points/data`.
    pub fn velodyne_dir(&self, drive: &DriveId) -> PathBuf {
        self.drive_dir(drive).join("velodyne_points").join("data")
    }

    /// `<drive>/velodyne_points/data/%010d.bin`.
    pub fn velodyne_path(&self, drive: &DriveId, frame: u32) -> PathBuf {
        self.velodyne_dir(drive).join(format!("{frame:010}.bin"))
    }

    /// `<drive>/oxts/data`.
    pub fn oxts_dir(&self, drive: &DriveId) -> PathBuf {
        self.drive_dir(drive).join("oxts").join("data")
    }

    /// `<drive>/oxts/data/%010d.txt`.
    pub fn oxts_path(&self, drive: &DriveId, frame: u32) -> PathBuf {
        self.oxts_dir(drive).join(format!("{frame:010}.txt"))
    }

    /// The timestamps file of a sensor folder.
    pub fn timestamps_path(&self, drive: &DriveId, sensor: Sensor) -> PathBuf {
        let d = self.drive_dir(drive);
        match sensor {
            Sensor::Image(cam) => d.join(cam.folder()).join("timestamps.txt"),
            Sensor::Velodyne => d.join("velodyne_points").join("timestamps.txt"),
            Sensor::VelodyneStart => d.join("velodyne_points").join("timestamps_start.txt"),
            Sensor::VelodyneEnd => d.join("velodyne_points").join("timestamps_end.txt"),
            Sensor::Oxts => d.join("oxts").join("timestamps.txt"),
        }
    }

    /// The calibration of a date folder, read on first use and cached.
    pub fn calibration(&self, date: &str) -> Result<Arc<Calibration>, KittiError> {
        // A poisoned lock only means another thread panicked mid-insert of an Arc; the map
        // itself is still consistent.
        if let Some(c) = self
            .calib_cache
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(date)
        {
            return Ok(Arc::clone(c));
        }
        let calib = Arc::new(Calibration::load_dir(&self.date_dir(date))?);
        self.calib_cache
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .insert(date.to_string(), Arc::clone(&calib));
        Ok(calib)
    }

    /// All drives under the root: `<date>/<name>` folders whose name ends in `_sync`, sorted.
    pub fn drives(&self) -> Result<Vec<DriveId>, KittiError> {
        let read = |dir: &Path| {
            std::fs::read_dir(dir).map_err(|e| match e.kind() {
                std::io::ErrorKind::NotFound => KittiError::Missing {
                    path: dir.to_path_buf(),
                    what: "KITTI raw root folder".into(),
                },
                _ => KittiError::io(dir, e),
            })
        };
        let mut out = Vec::new();
        for date in read(&self.root)? {
            let date = date.map_err(|e| KittiError::io(&self.root, e))?;
            if !date.path().is_dir() {
                continue;
            }
            let Some(date_name) = date.file_name().to_str().map(str::to_string) else {
                continue;
            };
            for drive in read(&date.path())? {
                let drive = drive.map_err(|e| KittiError::io(date.path(), e))?;
                let Some(name) = drive.file_name().to_str().map(str::to_string) else {
                    continue;
                };
                if name.ends_with("_sync") && drive.path().is_dir() {
                    if let Ok(id) = DriveId::parse(&format!("{date_name}/{name}")) {
                        out.push(id);
                    }
                }
            }
        }
        out.sort();
        Ok(out)
    }

    /// The frame indices with an image (`.png` or `.jpg`) for `camera`, sorted.
    pub fn frames_in_drive(&self, drive: &DriveId, camera: Camera) -> Result<Vec<u32>, KittiError> {
        let exts: &[&str] = if self.images.fallback {
            &["png", "jpg"]
        } else {
            match self.images.prefer {
                ImageExt::Png => &["png"],
                ImageExt::Jpg => &["jpg"],
            }
        };
        list_frames(
            &self.image_dir(drive, camera),
            exts,
            &format!("{} image", camera.folder()),
        )
    }

    /// The frame indices with a velodyne scan, sorted.
    pub fn velodyne_frames(&self, drive: &DriveId) -> Result<Vec<u32>, KittiError> {
        list_frames(&self.velodyne_dir(drive), &["bin"], "velodyne scan")
    }

    /// The frame indices with an OXTS packet, sorted.
    pub fn oxts_frames(&self, drive: &DriveId) -> Result<Vec<u32>, KittiError> {
        list_frames(&self.oxts_dir(drive), &["txt"], "OXTS")
    }

    /// Reads a frame's RGB image.
    pub fn read_image(&self, frame: &FrameRef) -> Result<RgbImage, KittiError> {
        image_io::read_rgb(&self.image_path(frame)?)
    }

    /// Reads a frame's RGB image and checks its size against `S_rect_0X` of the calibration.
    pub fn read_image_checked(&self, frame: &FrameRef) -> Result<RgbImage, KittiError> {
        let path = self.image_path(frame)?;
        let img = image_io::read_rgb(&path)?;
        let calib = self.calibration(frame.drive.date())?;
        let expected = calib.camera(frame.camera)?.size;
        image_io::expect_size(
            &path,
            image_io::rgb_size(&img),
            expected,
            &format!("calibration S_rect_{:02}", frame.camera.index()),
        )?;
        Ok(img)
    }

    /// Reads a frame's velodyne scan.
    pub fn read_velodyne(&self, drive: &DriveId, frame: u32) -> Result<VeloScan, KittiError> {
        let path = self.velodyne_path(drive, frame);
        if !path.is_file() {
            return Err(KittiError::Missing {
                path,
                what: describe("velodyne scan", frame, None),
            });
        }
        velodyne::read_bin(&path)
    }

    /// Reads a frame's OXTS packet.
    pub fn read_oxts(&self, drive: &DriveId, frame: u32) -> Result<OxtsPacket, KittiError> {
        oxts::read_oxts(&self.oxts_path(drive, frame))
    }

    /// Reads every OXTS packet of a drive, in frame order, with the frame indices. Frames must
    /// be contiguous (a gap is reported as the missing packet).
    pub fn read_oxts_drive(&self, drive: &DriveId) -> Result<Vec<(u32, OxtsPacket)>, KittiError> {
        let frames = self.oxts_frames(drive)?;
        if let Some(w) = frames.windows(2).find(|w| w[1] != w[0] + 1) {
            return Err(KittiError::Missing {
                path: self.oxts_path(drive, w[0] + 1),
                what: describe("OXTS packet", w[0] + 1, None),
            });
        }
        frames
            .into_iter()
            .map(|f| Ok((f, self.read_oxts(drive, f)?)))
            .collect()
    }

    /// Reads a sensor's `timestamps.txt`.
    pub fn read_timestamps(
        &self,
        drive: &DriveId,
        sensor: Sensor,
    ) -> Result<Timestamps, KittiError> {
        timestamps::read_timestamps(&self.timestamps_path(drive, sensor))
    }

    /// Checks that the files `needs` asks for exist (without reading them); the first missing
    /// one is a [`KittiError::Missing`] naming its exact path and role, e.g.
    /// `…/image_02/data/0000000012.jpg: missing image_02 image of frame 12 (neighbour of frame 13)`.
    /// Frame 0 has no −1 neighbour, which is an error when `neighbours` is asked for.
    pub fn check_frame(&self, frame: &FrameRef, needs: FrameNeeds) -> Result<(), KittiError> {
        if needs.image {
            self.image_path_for(frame, None)?;
        }
        if needs.velodyne {
            self.check_velodyne(&frame.drive, frame.frame, None)?;
        }
        if needs.stereo {
            self.image_path_for(&frame.stereo_pair(), Some(("stereo pair", frame.frame)))?;
        }
        if needs.neighbours {
            for offset in [-1i64, 1] {
                let Some(n) = frame.neighbour(offset) else {
                    return Err(KittiError::Missing {
                        path: self.image_dir(&frame.drive, frame.camera),
                        what: format!(
                            "frame {offset:+} of frame {}: training needs frames −1 and +1",
                            frame.frame
                        ),
                    });
                };
                let of = Some(("neighbour", frame.frame));
                if needs.image {
                    self.image_path_for(&n, of)?;
                }
                if needs.velodyne {
                    self.check_velodyne(&n.drive, n.frame, of)?;
                }
            }
        }
        Ok(())
    }

    fn check_velodyne(
        &self,
        drive: &DriveId,
        frame: u32,
        of: Option<(&str, u32)>,
    ) -> Result<(), KittiError> {
        let path = self.velodyne_path(drive, frame);
        if path.is_file() {
            Ok(())
        } else {
            Err(KittiError::Missing {
                path,
                what: describe("velodyne scan", frame, of),
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drive_ids() {
        let d = DriveId::parse("2011_09_26/2011_09_26_drive_0022_sync/").unwrap();
        assert_eq!(d.date(), "2011_09_26");
        assert_eq!(d.name(), "2011_09_26_drive_0022_sync");
        assert_eq!(d.number(), Some(22));
        assert_eq!(DriveId::new("2011_09_26", 22), d);
        for bad in ["2011_09_26", "/x", "a/", "../x", "a/b/c", "a/.."] {
            assert!(DriveId::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn neighbours_and_display() {
        let f = FrameRef::new(DriveId::new("2011_09_26", 1), 0, Camera::Right);
        assert!(f.neighbour(-1).is_none());
        assert_eq!(f.neighbour(1).unwrap().frame, 1);
        assert_eq!(f.to_string(), "2011_09_26/2011_09_26_drive_0001_sync 0 r");
        assert_eq!(f.stereo_pair().camera, Camera::Left);
    }

    #[test]
    fn paths() {
        let raw = KittiRaw::new("/data/kitti");
        let f = FrameRef::new(DriveId::new("2011_09_26", 1), 12, Camera::Left);
        assert_eq!(
            raw.image_path_with_ext(&f, ImageExt::Png),
            Path::new(
                "/data/kitti/2011_09_26/2011_09_26_drive_0001_sync/image_02/data/0000000012.png"
            )
        );
        assert_eq!(
            raw.velodyne_path(&f.drive, 12),
            Path::new("/data/kitti/2011_09_26/2011_09_26_drive_0001_sync/velodyne_points/data/0000000012.bin")
        );
        assert_eq!(
            raw.timestamps_path(&f.drive, Sensor::Oxts),
            Path::new("/data/kitti/2011_09_26/2011_09_26_drive_0001_sync/oxts/timestamps.txt")
        );
    }
}
