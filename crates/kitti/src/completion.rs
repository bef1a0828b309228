//! The KITTI depth-completion layout, as downloaded, and the benchmark's 1216×352 bottom crop.
//!
//! ```text
//! <completion root>/
//!   data_depth_velodyne/{train,val}/<date>_drive_NNNN_sync/proj_depth/velodyne_raw/image_0{2,3}/%010d.png
//!   data_depth_annotated/{train,val}/<date>_drive_NNNN_sync/proj_depth/groundtruth/image_0{2,3}/%010d.png
//!   depth_selection/val_selection_cropped/
//!       image/<drive>_image_<frame:010>_image_0X.png
//!       velodyne_raw/<drive>_velodyne_raw_<frame:010>_image_0X.png
//!       groundtruth_depth/<drive>_groundtruth_depth_<frame:010>_image_0X.png
//!       intrinsics/<drive>_image_<frame:010>_image_0X.txt        (9 numbers: row-major 3×3 K)
//!   depth_selection/test_depth_completion_anonymous/
//!       {image,velodyne_raw}/%010d.png, intrinsics/%010d.txt
//! <raw root>/<date>/<drive>/image_0X/data/%010d.png              (RGB of train/val frames)
//! <raw root>/<date>/calib_cam_to_cam.txt …                      (K of train/val frames)
//! ```
//!
//! Depth PNGs are 16-bit grey, `depth_m = value / 256`, 0 = no value (see [`crate::depth_io`]).
//!
//! # The bottom crop
//!
//! The benchmark's frames are 1216×352 cut from the native image (e.g. 1242×375): the bottom
//! 352 rows and the centred 1216 columns,
//! `top = H − 352`, `left = round_half_even((W − 1216) / 2)` — Python's `int(round((W − w)/2.))`,
//! the rule the reference code's `bottom_crop` uses. For the KITTI widths that is 13 (1242),
//! 4 (1224), 11 (1238), 5 (1226) and 12 (1241). Cropping moves the pixel grid, not the camera:
//! `u_crop = u − left`, `v_crop = v − top`, so `K_crop = T · K` with
//! `T = [[1, 0, −left], [0, 1, −top], [0, 0, 1]]`, i.e. `cx −= left`, `cy −= top`
//! ([`CropWindow::crop_k`]; [`CropWindow::crop_projection`] does the same for a 3×4 `P_rect`).

use crate::atomic::write_atomic;
use crate::calib::Camera;
use crate::depth_io::{read_depth_png, write_depth_png};
use crate::image_io::{self, RgbImage};
use crate::raw::{DriveId, FrameRef, ImageExt, ImagePolicy, KittiRaw};
use crate::KittiError;
use fd_geom::{DepthMap, ImageSize};
use nalgebra::{Matrix3, Matrix3x4};
use std::path::{Path, PathBuf};

/// The benchmark's frame size, 1216×352 (width × height).
pub const KITTI_CROP: ImageSize = ImageSize::new(1216, 352);

/// `data_depth_velodyne`: the sparse (projected raw scan) inputs of train/val.
pub const VELODYNE_DIR: &str = "data_depth_velodyne";
/// `data_depth_annotated`: the ground truth of train/val.
pub const ANNOTATED_DIR: &str = "data_depth_annotated";
/// `depth_selection/val_selection_cropped`: the 1 000 cropped validation frames.
pub const VAL_SELECTION_DIR: &str = "depth_selection/val_selection_cropped";
/// `depth_selection/test_depth_completion_anonymous`: the 1 000 test inputs.
pub const TEST_DIR: &str = "depth_selection/test_depth_completion_anonymous";

/// The four frame sets of the completion benchmark.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum CompletionSet {
    /// `data_depth_{velodyne,annotated}/train`, native size.
    Train,
    /// `data_depth_{velodyne,annotated}/val`, native size.
    Val,
    /// `depth_selection/val_selection_cropped`, already cropped, with ground truth.
    ValSelection,
    /// `depth_selection/test_depth_completion_anonymous`, already cropped, no ground truth.
    Test,
}

impl CompletionSet {
    /// All sets.
    pub const ALL: [CompletionSet; 4] = [Self::Train, Self::Val, Self::ValSelection, Self::Test];

    /// `train`, `val`, `val_selection` or `test`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Train => "train",
            Self::Val => "val",
            Self::ValSelection => "val_selection",
            Self::Test => "test",
        }
    }

    /// Parses [`CompletionSet::name`] (also `val_selection_cropped`, `select`).
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "train" => Some(Self::Train),
            "val" => Some(Self::Val),
            "val_selection" | "val_selection_cropped" | "select" => Some(Self::ValSelection),
            "test" => Some(Self::Test),
            _ => None,
        }
    }

    /// True for the sets stored already cropped (val selection, test).
    pub fn is_cropped(self) -> bool {
        matches!(self, Self::ValSelection | Self::Test)
    }
}

impl std::fmt::Display for CompletionSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One frame of the completion layout.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum CompletionFrame {
    /// A frame of the train drives (camera 2 or 3).
    Train(FrameRef),
    /// A frame of the val drives.
    Val(FrameRef),
    /// A frame of the val selection (the drive/frame/camera its file names carry).
    ValSelection(FrameRef),
    /// A test input, by its anonymous index (`%010d.png`).
    Test(u32),
}

impl CompletionFrame {
    /// The set the frame belongs to.
    pub fn set(&self) -> CompletionSet {
        match self {
            Self::Train(_) => CompletionSet::Train,
            Self::Val(_) => CompletionSet::Val,
            Self::ValSelection(_) => CompletionSet::ValSelection,
            Self::Test(_) => CompletionSet::Test,
        }
    }

    /// The raw drive frame, for every set but the anonymous test set.
    pub fn frame_ref(&self) -> Option<&FrameRef> {
        match self {
            Self::Train(f) | Self::Val(f) | Self::ValSelection(f) => Some(f),
            Self::Test(_) => None,
        }
    }
}

impl std::fmt::Display for CompletionFrame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Test(i) => write!(f, "test {i:010}"),
            other => match other.frame_ref() {
                Some(r) => write!(f, "{} {}", other.set(), r),
                None => write!(f, "{}", other.set()),
            },
        }
    }
}

/// The three file kinds of the val selection's names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SelectionKind {
    /// `image/…_image_…png` (and `intrinsics/…_image_…txt`).
    Image,
    /// `velodyne_raw/…_velodyne_raw_…png`.
    VelodyneRaw,
    /// `groundtruth_depth/…_groundtruth_depth_…png`.
    GroundtruthDepth,
}

impl SelectionKind {
    /// The folder and name infix, e.g. `velodyne_raw`.
    pub fn tag(self) -> &'static str {
        match self {
            Self::Image => "image",
            Self::VelodyneRaw => "velodyne_raw",
            Self::GroundtruthDepth => "groundtruth_depth",
        }
    }
}

/// The val selection's file stem of a frame, e.g.
/// `2011_09_26_drive_0002_sync_velodyne_raw_0000000005_image_02` (no extension).
pub fn selection_stem(frame: &FrameRef, kind: SelectionKind) -> String {
    format!(
        "{}_{}_{:010}_{}",
        frame.drive.name(),
        kind.tag(),
        frame.frame,
        frame.camera.folder()
    )
}

/// Parses a val-selection file stem (without extension) of `kind` back into its frame.
/// The date is the part of the drive name before `_drive_`.
pub fn parse_selection_stem(stem: &str, kind: SelectionKind) -> Option<FrameRef> {
    let (rest, camera) = if let Some(r) = stem.strip_suffix("_image_02") {
        (r, Camera::Left)
    } else if let Some(r) = stem.strip_suffix("_image_03") {
        (r, Camera::Right)
    } else {
        return None;
    };
    let (rest, digits) = rest.rsplit_once('_')?;
    if digits.len() != 10 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let frame: u32 = digits.parse().ok()?;
    let drive_name = rest.strip_suffix(&format!("_{}", kind.tag()))?;
    let (date, _) = drive_name.split_once("_drive_")?;
    let drive = DriveId::parse(&format!("{date}/{drive_name}")).ok()?;
    Some(FrameRef::new(drive, frame, camera))
}

fn drive_from_folder(name: &str) -> Option<DriveId> {
    let (date, _) = name.split_once("_drive_")?;
    DriveId::parse(&format!("{date}/{name}")).ok()
}

/// Where a crop sits in the native image: rows `top..top+size.height`, columns
/// `left..left+size.width` of an image of `native` size.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CropWindow {
    /// The size of the uncropped image.
    pub native: ImageSize,
    /// First kept row.
    pub top: usize,
    /// First kept column.
    pub left: usize,
    /// The cropped size.
    pub size: ImageSize,
}

/// `round_half_even(diff / 2)` for an integer `diff`.
fn half_round_even(diff: usize) -> usize {
    let q = diff / 2;
    if diff % 2 == 1 && q % 2 == 1 {
        q + 1
    } else {
        q
    }
}

impl CropWindow {
    /// The benchmark's rule (see the module docs): the bottom `crop.height` rows and the centred
    /// `crop.width` columns. `None` when the crop is empty or larger than the image.
    pub fn bottom_centre(native: ImageSize, crop: ImageSize) -> Option<Self> {
        if crop.width == 0
            || crop.height == 0
            || crop.width > native.width
            || crop.height > native.height
        {
            return None;
        }
        Some(Self {
            native,
            top: native.height - crop.height,
            left: half_round_even(native.width - crop.width),
            size: crop,
        })
    }

    /// [`CropWindow::bottom_centre`] with [`KITTI_CROP`].
    pub fn kitti(native: ImageSize) -> Option<Self> {
        Self::bottom_centre(native, KITTI_CROP)
    }

    /// `T` of the module docs: native pixels → cropped pixels (homogeneous).
    pub fn pixel_shift(&self) -> Matrix3<f64> {
        Matrix3::new(
            1.0,
            0.0,
            -(self.left as f64),
            0.0,
            1.0,
            -(self.top as f64),
            0.0,
            0.0,
            1.0,
        )
    }

    /// The intrinsics of the cropped image: `T · K` (`cx −= left`, `cy −= top` for a pinhole K).
    pub fn crop_k(&self, k: &Matrix3<f64>) -> Matrix3<f64> {
        self.pixel_shift() * k
    }

    /// A 3×4 projection (e.g. `P_rect_0X` or `image_from_velo`) for the cropped image: `T · P`.
    pub fn crop_projection(&self, p: &Matrix3x4<f64>) -> Matrix3x4<f64> {
        self.pixel_shift() * p
    }

    /// The window of a depth map of `native` size; `None` when the map has another size.
    pub fn crop_depth(&self, depth: &DepthMap) -> Option<DepthMap> {
        if depth.size() != self.native {
            return None;
        }
        let w = self.native.width;
        let mut out = Vec::with_capacity(self.size.width * self.size.height);
        for r in self.top..self.top + self.size.height {
            let start = r * w + self.left;
            out.extend_from_slice(&depth.as_slice()[start..start + self.size.width]);
        }
        DepthMap::from_vec(self.size, out).ok()
    }

    /// The window of an RGB image of `native` size; `None` when the image has another size.
    pub fn crop_rgb(&self, img: &RgbImage) -> Option<RgbImage> {
        if image_io::rgb_size(img) != self.native {
            return None;
        }
        Some(
            image::imageops::crop_imm(
                img,
                self.left as u32,
                self.top as u32,
                self.size.width as u32,
                self.size.height as u32,
            )
            .to_image(),
        )
    }
}

/// Parses an intrinsics file: 9 numbers (row-major 3×3 K) separated by any white space over any
/// number of lines. Errors name the file and line: a token that is not a finite number, a
/// count other than 9, a non-positive focal length or a last row other than `0 0 1`.
pub fn parse_intrinsics(path: &Path, text: &str) -> Result<Matrix3<f64>, KittiError> {
    let mut values = Vec::with_capacity(9);
    let mut last_line = 1;
    let parse_err = |line: usize, message: String| KittiError::Parse {
        path: path.to_path_buf(),
        line,
        message,
    };
    for (i, line) in text.lines().enumerate() {
        for token in line.split_whitespace() {
            last_line = i + 1;
            let v: f64 = token
                .parse()
                .map_err(|_| parse_err(i + 1, format!("`{token}` is not a number")))?;
            if !v.is_finite() {
                return Err(parse_err(i + 1, format!("`{token}` is not finite")));
            }
            if values.len() == 9 {
                return Err(parse_err(
                    i + 1,
                    "more than 9 numbers; an intrinsics file holds the row-major 3×3 K".into(),
                ));
            }
            values.push(v);
        }
    }
    if values.len() != 9 {
        return Err(parse_err(
            last_line,
            format!(
                "found {} numbers, expected 9 (the row-major 3×3 K)",
                values.len()
            ),
        ));
    }
    let k = Matrix3::from_row_slice(&values);
    if k[(2, 0)] != 0.0 || k[(2, 1)] != 0.0 || k[(2, 2)] != 1.0 {
        return Err(parse_err(
            last_line,
            format!(
                "last row of K is `{} {} {}`, expected `0 0 1`",
                k[(2, 0)],
                k[(2, 1)],
                k[(2, 2)]
            ),
        ));
    }
    if !(k[(0, 0)] > 0.0 && k[(1, 1)] > 0.0) {
        return Err(parse_err(
            1,
            format!(
                "focal lengths fx = {}, fy = {} must be positive",
                k[(0, 0)],
                k[(1, 1)]
            ),
        ));
    }
    Ok(k)
}

/// Reads an intrinsics `.txt` (see [`parse_intrinsics`]).
pub fn read_intrinsics(path: &Path) -> Result<Matrix3<f64>, KittiError> {
    let text = std::fs::read_to_string(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => KittiError::Missing {
            path: path.to_path_buf(),
            what: "intrinsics file (3×3 K)".into(),
        },
        std::io::ErrorKind::InvalidData => {
            KittiError::malformed(path, "intrinsics file is not UTF-8 text")
        }
        _ => KittiError::io(path, e),
    })?;
    parse_intrinsics(path, &text)
}

/// Writes K as one line of 9 numbers (row-major, shortest exact `{:e}` form), atomically.
pub fn write_intrinsics(path: &Path, k: &Matrix3<f64>) -> Result<(), KittiError> {
    let line = (0..3)
        .flat_map(|r| (0..3).map(move |c| (r, c)))
        .map(|(r, c)| format!("{:e}", k[(r, c)]))
        .collect::<Vec<_>>()
        .join(" ");
    write_atomic(path, |w| writeln!(w, "{line}"))
}

/// The pinhole K of a 3×4 `P_rect` (its left 3×3 block).
pub fn k_of_projection(p: &Matrix3x4<f64>) -> Matrix3<f64> {
    p.fixed_view::<3, 3>(0, 0).into_owned()
}

/// One frame read from the layout.
#[derive(Debug, Clone)]
pub struct CompletionSample {
    /// Which frame.
    pub frame: CompletionFrame,
    /// The RGB image.
    pub image: RgbImage,
    /// The sparse LiDAR input, metres (0 = no value).
    pub sparse_m: DepthMap,
    /// The ground truth, metres (0 = no value); `None` for the test set.
    pub gt_m: Option<DepthMap>,
    /// The pinhole K of `image` (adjusted for the crop when one was applied).
    pub k: Matrix3<f64>,
    /// The crop applied while reading (train/val read with a crop size); `None` otherwise.
    pub crop: Option<CropWindow>,
}

impl CompletionSample {
    /// The size shared by the image and depth maps.
    pub fn size(&self) -> ImageSize {
        self.sparse_m.size()
    }
}

/// A KITTI depth-completion dataset: the completion root plus (for train/val RGB and
/// calibration) a KITTI raw root.
#[derive(Debug, Clone)]
pub struct CompletionDataset {
    root: PathBuf,
    raw: Option<KittiRaw>,
}

fn read_dir_missing(dir: &Path, what: &str) -> Result<std::fs::ReadDir, KittiError> {
    std::fs::read_dir(dir).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => KittiError::Missing {
            path: dir.to_path_buf(),
            what: what.to_string(),
        },
        _ => KittiError::io(dir, e),
    })
}

/// The UTF-8 names of the entries of `dir`, sorted.
fn sorted_names(dir: &Path, what: &str) -> Result<Vec<(String, PathBuf)>, KittiError> {
    let mut out = Vec::new();
    for entry in read_dir_missing(dir, what)? {
        let entry = entry.map_err(|e| KittiError::io(dir, e))?;
        if let Some(name) = entry.file_name().to_str() {
            out.push((name.to_string(), entry.path()));
        }
    }
    out.sort();
    Ok(out)
}

/// Frame indices of the `%010d.png` files in `dir`, sorted.
fn numbered_pngs(dir: &Path, what: &str) -> Result<Vec<u32>, KittiError> {
    let mut frames = Vec::new();
    for (name, _) in sorted_names(dir, what)? {
        let Some(stem) = name.strip_suffix(".png") else {
            continue;
        };
        if stem.len() == 10 && stem.bytes().all(|b| b.is_ascii_digit()) {
            if let Ok(f) = stem.parse() {
                frames.push(f);
            }
        }
    }
    frames.sort_unstable();
    Ok(frames)
}

fn check_exists(path: PathBuf, what: impl FnOnce() -> String) -> Result<PathBuf, KittiError> {
    if path.is_file() {
        Ok(path)
    } else {
        Err(KittiError::Missing { path, what: what() })
    }
}

impl CompletionDataset {
    /// The layout at `completion_root`, with RGB and calibration of train/val frames from the
    /// KITTI raw root `raw_root` (PNG images preferred, JPEG accepted).
    pub fn new(completion_root: impl Into<PathBuf>, raw_root: impl Into<PathBuf>) -> Self {
        let raw = KittiRaw::new(raw_root).with_image_policy(ImagePolicy {
            prefer: ImageExt::Png,
            fallback: true,
        });
        Self {
            root: completion_root.into(),
            raw: Some(raw),
        }
    }

    /// The layout without a raw root: enough for the val selection and the test set, which carry
    /// their own images and intrinsics. Train/val images and K are then an error.
    pub fn selection_only(completion_root: impl Into<PathBuf>) -> Self {
        Self {
            root: completion_root.into(),
            raw: None,
        }
    }

    /// The completion root.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The raw dataset of train/val RGB and calibration, when given.
    pub fn raw(&self) -> Option<&KittiRaw> {
        self.raw.as_ref()
    }

    fn raw_for(&self, frame: &CompletionFrame) -> Result<&KittiRaw, KittiError> {
        self.raw.as_ref().ok_or_else(|| KittiError::Missing {
            path: self.root.clone(),
            what: format!("KITTI raw root for the RGB and calibration of {frame}"),
        })
    }

    /// `<root>/data_depth_velodyne/<set>` for train/val.
    pub fn drives_dir(&self, set: CompletionSet) -> PathBuf {
        self.root.join(VELODYNE_DIR).join(set.name())
    }

    /// `<root>/<VAL_SELECTION_DIR or TEST_DIR>/<sub>` for the cropped sets (`sub` = `image`,
    /// `velodyne_raw`, `groundtruth_depth` or `intrinsics`); the set root for train/val.
    pub fn cropped_dir(&self, set: CompletionSet, sub: &str) -> PathBuf {
        match set {
            CompletionSet::ValSelection => self.root.join(VAL_SELECTION_DIR).join(sub),
            CompletionSet::Test => self.root.join(TEST_DIR).join(sub),
            other => self.drives_dir(other),
        }
    }

    /// The frames of a set, sorted. Train/val: every `%010d.png` of each drive's
    /// `proj_depth/velodyne_raw/image_0{2,3}` (a drive may lack one camera folder); val
    /// selection: every parseable name in `velodyne_raw/`; test: every `%010d.png` in
    /// `velodyne_raw/`. A missing set folder is a [`KittiError::Missing`] naming it.
    pub fn frames(&self, set: CompletionSet) -> Result<Vec<CompletionFrame>, KittiError> {
        let mut out = Vec::new();
        match set {
            CompletionSet::Train | CompletionSet::Val => {
                let dir = self.drives_dir(set);
                let what = format!("{VELODYNE_DIR}/{} folder", set.name());
                for (name, path) in sorted_names(&dir, &what)? {
                    if !path.is_dir() {
                        continue;
                    }
                    let Some(drive) = drive_from_folder(&name) else {
                        tracing::debug!("{}: not a drive folder, skipped", path.display());
                        continue;
                    };
                    for camera in [Camera::Left, Camera::Right] {
                        let cam_dir = path.join("proj_depth/velodyne_raw").join(camera.folder());
                        if !cam_dir.is_dir() {
                            continue;
                        }
                        for f in numbered_pngs(&cam_dir, "velodyne_raw folder")? {
                            let r = FrameRef::new(drive.clone(), f, camera);
                            out.push(match set {
                                CompletionSet::Train => CompletionFrame::Train(r),
                                _ => CompletionFrame::Val(r),
                            });
                        }
                    }
                }
            }
            CompletionSet::ValSelection => {
                let dir = self.cropped_dir(set, SelectionKind::VelodyneRaw.tag());
                for (name, path) in sorted_names(&dir, "val selection velodyne_raw folder")? {
                    let Some(stem) = name.strip_suffix(".png") else {
                        continue;
                    };
                    match parse_selection_stem(stem, SelectionKind::VelodyneRaw) {
                        Some(r) => out.push(CompletionFrame::ValSelection(r)),
                        None => tracing::warn!(
                            "{}: not named `<drive>_velodyne_raw_<frame>_image_0X.png`, skipped",
                            path.display()
                        ),
                    }
                }
            }
            CompletionSet::Test => {
                let dir = self.cropped_dir(set, SelectionKind::VelodyneRaw.tag());
                out.extend(
                    numbered_pngs(&dir, "test velodyne_raw folder")?
                        .into_iter()
                        .map(CompletionFrame::Test),
                );
            }
        }
        out.sort();
        Ok(out)
    }

    /// The sparse input (velodyne_raw PNG) of a frame, whether or not it exists.
    pub fn sparse_path(&self, frame: &CompletionFrame) -> PathBuf {
        match frame {
            CompletionFrame::Train(r) | CompletionFrame::Val(r) => self
                .drives_dir(frame.set())
                .join(r.drive.name())
                .join("proj_depth/velodyne_raw")
                .join(r.camera.folder())
                .join(format!("{:010}.png", r.frame)),
            CompletionFrame::ValSelection(r) => self.cropped_dir(frame.set(), "velodyne_raw").join(
                format!("{}.png", selection_stem(r, SelectionKind::VelodyneRaw)),
            ),
            CompletionFrame::Test(i) => self
                .cropped_dir(frame.set(), "velodyne_raw")
                .join(format!("{i:010}.png")),
        }
    }

    /// The ground-truth PNG of a frame (whether or not it exists); `None` for the test set.
    pub fn gt_path(&self, frame: &CompletionFrame) -> Option<PathBuf> {
        match frame {
            CompletionFrame::Train(r) | CompletionFrame::Val(r) => Some(
                self.root
                    .join(ANNOTATED_DIR)
                    .join(frame.set().name())
                    .join(r.drive.name())
                    .join("proj_depth/groundtruth")
                    .join(r.camera.folder())
                    .join(format!("{:010}.png", r.frame)),
            ),
            CompletionFrame::ValSelection(r) => Some(
                self.cropped_dir(frame.set(), "groundtruth_depth")
                    .join(format!(
                        "{}.png",
                        selection_stem(r, SelectionKind::GroundtruthDepth)
                    )),
            ),
            CompletionFrame::Test(_) => None,
        }
    }

    /// The intrinsics `.txt` of a cropped-set frame (whether or not it exists); `None` for
    /// train/val, whose K comes from the raw calibration.
    pub fn intrinsics_path(&self, frame: &CompletionFrame) -> Option<PathBuf> {
        match frame {
            CompletionFrame::ValSelection(r) => Some(
                self.cropped_dir(frame.set(), "intrinsics")
                    .join(format!("{}.txt", selection_stem(r, SelectionKind::Image))),
            ),
            CompletionFrame::Test(i) => Some(
                self.cropped_dir(frame.set(), "intrinsics")
                    .join(format!("{i:010}.txt")),
            ),
            _ => None,
        }
    }

    /// The RGB image of a frame: the raw root's `image_0X/data/%010d.png` (or `.jpg`) for
    /// train/val, the set's `image/` file otherwise. A missing file is an error naming it.
    pub fn image_path(&self, frame: &CompletionFrame) -> Result<PathBuf, KittiError> {
        match frame {
            CompletionFrame::Train(r) | CompletionFrame::Val(r) => {
                self.raw_for(frame)?.image_path(r)
            }
            CompletionFrame::ValSelection(r) => check_exists(
                self.cropped_dir(frame.set(), "image")
                    .join(format!("{}.png", selection_stem(r, SelectionKind::Image))),
                || format!("RGB image of {frame}"),
            ),
            CompletionFrame::Test(i) => check_exists(
                self.cropped_dir(frame.set(), "image")
                    .join(format!("{i:010}.png")),
                || format!("RGB image of {frame}"),
            ),
        }
    }

    /// Reads the sparse input in metres (0 = no value).
    pub fn read_sparse(&self, frame: &CompletionFrame) -> Result<DepthMap, KittiError> {
        let path = check_exists(self.sparse_path(frame), || {
            format!("velodyne_raw sparse depth of {frame}")
        })?;
        read_depth_png(&path)
    }

    /// Reads the ground truth in metres (0 = no value); the test set has none (an error).
    pub fn read_gt(&self, frame: &CompletionFrame) -> Result<DepthMap, KittiError> {
        let Some(path) = self.gt_path(frame) else {
            return Err(KittiError::Missing {
                path: self.cropped_dir(CompletionSet::Test, "groundtruth_depth"),
                what: format!("ground truth of {frame}: the test set has none"),
            });
        };
        let path = check_exists(path, || format!("ground-truth depth of {frame}"))?;
        read_depth_png(&path)
    }

    /// Reads the RGB image.
    pub fn read_image(&self, frame: &CompletionFrame) -> Result<RgbImage, KittiError> {
        image_io::read_rgb(&self.image_path(frame)?)
    }

    /// The pinhole K of the frame's image as stored: the intrinsics file for the cropped sets,
    /// the left 3×3 block of `P_rect_0X` of the raw date folder for train/val (native size).
    pub fn intrinsics(&self, frame: &CompletionFrame) -> Result<Matrix3<f64>, KittiError> {
        match frame {
            CompletionFrame::Train(r) | CompletionFrame::Val(r) => {
                let calib = self.raw_for(frame)?.calibration(r.drive.date())?;
                Ok(k_of_projection(&calib.camera(r.camera)?.p_rect))
            }
            CompletionFrame::ValSelection(r) => read_intrinsics(
                &self
                    .cropped_dir(frame.set(), "intrinsics")
                    .join(format!("{}.txt", selection_stem(r, SelectionKind::Image))),
            ),
            CompletionFrame::Test(i) => read_intrinsics(
                &self
                    .cropped_dir(frame.set(), "intrinsics")
                    .join(format!("{i:010}.txt")),
            ),
        }
    }

    /// Reads a frame's image, sparse input, ground truth (not for test) and K, checking that all
    /// maps have one size. With `crop = Some(size)`: train/val frames are cut with
    /// [`CropWindow::bottom_centre`] and K adjusted; cropped-set frames must already be that size.
    /// Mis-sized files are errors naming the file.
    pub fn read_sample(
        &self,
        frame: &CompletionFrame,
        crop: Option<ImageSize>,
    ) -> Result<CompletionSample, KittiError> {
        let sparse_path = self.sparse_path(frame);
        let sparse = self.read_sparse(frame)?;
        let size = sparse.size();
        let gt = match frame {
            CompletionFrame::Test(_) => None,
            _ => {
                let gt = self.read_gt(frame)?;
                let gt_path = self.gt_path(frame).unwrap_or_default();
                image_io::expect_size_of(
                    "depth map",
                    &gt_path,
                    gt.size(),
                    size,
                    &format!("the sparse input {}", sparse_path.display()),
                )?;
                Some(gt)
            }
        };
        let image_path = self.image_path(frame)?;
        let image = image_io::read_rgb(&image_path)?;
        image_io::expect_size(
            &image_path,
            image_io::rgb_size(&image),
            size,
            &format!("the sparse depth {}", sparse_path.display()),
        )?;
        let k = self.intrinsics(frame)?;
        let mut sample = CompletionSample {
            frame: frame.clone(),
            image,
            sparse_m: sparse,
            gt_m: gt,
            k,
            crop: None,
        };
        let Some(crop_size) = crop else {
            return Ok(sample);
        };
        if frame.set().is_cropped() {
            if size != crop_size {
                return Err(KittiError::malformed(
                    &sparse_path,
                    format!(
                        "{} frame is {size}, expected the crop size {crop_size}",
                        frame.set()
                    ),
                ));
            }
            return Ok(sample);
        }
        let window = CropWindow::bottom_centre(size, crop_size).ok_or_else(|| {
            KittiError::malformed(
                &sparse_path,
                format!("depth map is {size}, smaller than the {crop_size} crop"),
            )
        })?;
        // Sizes were checked equal above, so the crops cannot fail.
        let mismatch = || KittiError::malformed(&sparse_path, "crop size mismatch");
        sample.sparse_m = window.crop_depth(&sample.sparse_m).ok_or_else(mismatch)?;
        sample.gt_m = match sample.gt_m {
            Some(g) => Some(window.crop_depth(&g).ok_or_else(mismatch)?),
            None => None,
        };
        sample.image = window.crop_rgb(&sample.image).ok_or_else(mismatch)?;
        sample.k = window.crop_k(&sample.k);
        sample.crop = Some(window);
        Ok(sample)
    }
}

/// The file name of a frame's prediction in a submission folder, named like its input:
/// `%010d.png` for test frames, the velodyne_raw name for val-selection frames (which sorts
/// like the ground-truth names, as the devkit matches files by sorted name), and the same
/// selection-style name for train/val frames.
pub fn submission_file_name(frame: &CompletionFrame) -> String {
    format!("{}.png", submission_stem(frame))
}

/// A frame's submission file name without `.png` (`%010d` for test frames, the `velodyne_raw`
/// stem otherwise): unique within a set, so streams name completion frames by it.
pub fn submission_stem(frame: &CompletionFrame) -> String {
    match frame {
        CompletionFrame::Test(i) => format!("{i:010}"),
        CompletionFrame::Train(r) | CompletionFrame::Val(r) | CompletionFrame::ValSelection(r) => {
            selection_stem(r, SelectionKind::VelodyneRaw)
        }
    }
}

/// Writes benchmark predictions: uint16 PNGs, `round(depth_m · 256)`, 0 = no value (the devkit
/// fills those by background interpolation), one per frame, each written atomically.
#[derive(Debug, Clone)]
pub struct SubmissionWriter {
    dir: PathBuf,
    size: Option<ImageSize>,
}

impl SubmissionWriter {
    /// Predictions go to `dir` and must be [`KITTI_CROP`] (1216×352).
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self {
            dir: dir.into(),
            size: Some(KITTI_CROP),
        }
    }

    /// The same writer expecting another size (`None`: any size), e.g. a synthetic crop.
    pub fn with_size(mut self, size: Option<ImageSize>) -> Self {
        self.size = size;
        self
    }

    /// The submission folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Where a frame's prediction goes.
    pub fn path_for(&self, frame: &CompletionFrame) -> PathBuf {
        self.dir.join(submission_file_name(frame))
    }

    /// Writes one prediction (metres) and returns its path. A map of the wrong size is an
    /// error naming the target file; deeper than 255.996 m clamps, NaN/negative become 0.
    pub fn write(
        &self,
        frame: &CompletionFrame,
        depth_m: &DepthMap,
    ) -> Result<PathBuf, KittiError> {
        let path = self.path_for(frame);
        if let Some(size) = self.size {
            if depth_m.size() != size {
                return Err(KittiError::malformed(
                    &path,
                    format!(
                        "prediction for {frame} is {}, the submission expects {size}",
                        depth_m.size()
                    ),
                ));
            }
        }
        write_depth_png(&path, depth_m)?;
        Ok(path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kitti_crop_offsets_for_every_raw_width() {
        for (w, h, left, top) in [
            (1242, 375, 13, 23),
            (1224, 370, 4, 18),
            (1238, 374, 11, 22),
            (1226, 370, 5, 18),
            (1241, 376, 12, 24),
        ] {
            let c = CropWindow::kitti(ImageSize::new(w, h)).unwrap();
            assert_eq!((c.left, c.top), (left, top), "{w}x{h}");
        }
        assert!(CropWindow::kitti(ImageSize::new(1216, 351)).is_none());
        assert_eq!(half_round_even(27), 14);
        assert_eq!(half_round_even(25), 12);
    }

    #[test]
    fn selection_names_round_trip() {
        let r = FrameRef::new(DriveId::new("2011_09_26", 2), 5, Camera::Left);
        let s = selection_stem(&r, SelectionKind::VelodyneRaw);
        assert_eq!(
            s,
            "2011_09_26_drive_0002_sync_velodyne_raw_0000000005_image_02"
        );
        assert_eq!(
            parse_selection_stem(&s, SelectionKind::VelodyneRaw),
            Some(r)
        );
        assert_eq!(parse_selection_stem(&s, SelectionKind::Image), None);
    }
}
