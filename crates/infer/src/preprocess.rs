//! Turning one camera frame + LiDAR scan into network inputs, exactly as training and the
//! evaluation do (`fd_train::eval::load_eval_frame`): the RGB stretched to the network size
//! (Lanczos3 by default), the scan optionally sub-sampled to the checkpoint's beams, the LiDAR
//! map at network resolution with the checkpoint's alignment (camera-z depth, devkit pixels), the
//! PDR from it; plus the native-resolution sparse LiDAR (camera z, pixel-centred, so it is
//! geometrically consistent with the output depth) for GDC and LiDAR scaling.
//!
//! A depth-completion frame ([`SparseFrameInput`], [`Preprocessor::prepare_sparse`]) brings its
//! LiDAR already projected at the image's size (KITTI's `velodyne_raw` PNG) with a 3×3 K instead
//! of a scan and an extrinsic: the network map comes from it by the same pad-and-pool (or a
//! pixel-centre rescale for aligned checkpoints, nearest wins), and it is itself the native map
//! GDC and LiDAR scaling use.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use fd_geom::{
    lidar_map, lidar_map_from_sparse, project_velodyne, BeamSampler, BeamSelection, DepthKind,
    DepthMap, ImageSize, LidarAlignment, LidarMapOptions, PdrBuilder, PdrMode, PdrWindow,
    PixelConvention, PointCloud, ProjectionOptions, SparseDepth,
};
use fd_kitti::image_io::rgb_size;
use fd_kitti::RgbImage;
use nalgebra::Matrix3;

use crate::{CameraCalib, InferError, StageTimings};

pub use fd_nn::ResizeFilter;

/// Everything that fixes the network inputs of a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct PreprocessConfig {
    /// Network input `[height, width]`.
    pub input_hw: [usize; 2],
    /// RGB resampling filter.
    pub resize: ResizeFilter,
    /// Points kept from the scan (`None` = the scan as given, for sensors that are already sparse).
    pub beams: Option<BeamSelection>,
    /// LiDAR-to-network-image placement (pad mode falls back to aligned for images larger than
    /// twice the network size, see [`Preprocessor::alignment_for`]).
    pub lidar_alignment: LidarAlignment,
    /// PDR neighbourhood.
    pub pdr_mode: PdrMode,
    /// PDR centre window.
    pub pdr_window: PdrWindow,
    /// Depth and pixel convention of the native-resolution LiDAR map given to GDC.
    pub native_lidar: ProjectionOptions,
}

/// One frame as it comes in: native RGB, scan (velodyne frame), calibration.
#[derive(Debug, Clone)]
pub struct FrameInput {
    /// Name used in messages and output file names.
    pub name: String,
    /// The camera image at its native size.
    pub image: RgbImage,
    /// The LiDAR scan in the velodyne frame (any number of beams).
    pub cloud: PointCloud,
    /// The camera's calibration.
    pub calib: Arc<CameraCalib>,
    /// Where the image came from (messages), when it was read from a file.
    pub image_path: Option<PathBuf>,
    /// Where the scan came from (messages), when it was read from a file.
    pub scan_path: Option<PathBuf>,
    /// Time spent reading it (0 for in-memory frames).
    pub read_time: Duration,
}

impl FrameInput {
    /// An in-memory frame.
    pub fn new(
        name: impl Into<String>,
        image: RgbImage,
        cloud: PointCloud,
        calib: Arc<CameraCalib>,
    ) -> Self {
        Self {
            name: name.into(),
            image,
            cloud,
            calib,
            image_path: None,
            scan_path: None,
            read_time: Duration::ZERO,
        }
    }

    fn image_label(&self) -> String {
        input_label(&self.image_path, &self.name, "image")
    }

    fn scan_label(&self) -> String {
        input_label(&self.scan_path, &self.name, "LiDAR scan")
    }
}

/// An input's file, or `name (what)` for an in-memory one, for messages.
fn input_label(path: &Option<PathBuf>, name: &str, what: &str) -> String {
    path.as_ref()
        .map_or_else(|| format!("{name} ({what})"), |p| p.display().to_string())
}

/// One depth-completion frame as it comes in: native RGB, the LiDAR already projected into it
/// (metres, 0 = no value) and the camera's 3×3 K in pixels of that image.
#[derive(Debug, Clone)]
pub struct SparseFrameInput {
    /// Name used in messages and output file names.
    pub name: String,
    /// The camera image.
    pub image: RgbImage,
    /// The projected LiDAR at the image's size, metres (e.g. a `velodyne_raw` PNG).
    pub sparse_native_m: DepthMap,
    /// The pinhole K of `image` (pixels).
    pub k: Matrix3<f64>,
    /// Where the image came from (messages), when it was read from a file.
    pub image_path: Option<PathBuf>,
    /// Where the sparse map came from (messages), when it was read from a file.
    pub sparse_path: Option<PathBuf>,
    /// Where K came from (messages), when it was read from a file.
    pub intrinsics_path: Option<PathBuf>,
    /// Time spent reading it (0 for in-memory frames).
    pub read_time: Duration,
}

impl SparseFrameInput {
    /// An in-memory frame.
    pub fn new(
        name: impl Into<String>,
        image: RgbImage,
        sparse_native_m: DepthMap,
        k: Matrix3<f64>,
    ) -> Self {
        Self {
            name: name.into(),
            image,
            sparse_native_m,
            k,
            image_path: None,
            sparse_path: None,
            intrinsics_path: None,
            read_time: Duration::ZERO,
        }
    }

    fn image_label(&self) -> String {
        input_label(&self.image_path, &self.name, "image")
    }

    fn sparse_label(&self) -> String {
        input_label(&self.sparse_path, &self.name, "sparse depth")
    }

    fn intrinsics_label(&self) -> String {
        input_label(&self.intrinsics_path, &self.name, "intrinsics")
    }
}

/// A frame ready for the network (CPU planes; the tensors are made where the network runs).
#[derive(Debug, Clone)]
pub struct PreparedFrame {
    /// The frame's name.
    pub name: String,
    /// The native image (kept to colour point clouds).
    pub image: RgbImage,
    /// Its size.
    pub native_size: ImageSize,
    /// The calibration.
    pub calib: Arc<CameraCalib>,
    /// RGB at network size, CHW in [0, 1].
    pub color_chw: Vec<f32>,
    /// PDR (depth/100, confidence), 2×H×W.
    pub pdr: Vec<f32>,
    /// Sparse LiDAR at network size, metres/100, H×W.
    pub lidar_div100: Vec<f32>,
    /// Sparse LiDAR at native size, metres ([`PreprocessConfig::native_lidar`]).
    pub lidar_native_m: DepthMap,
    /// Points of the (sub-sampled) scan.
    pub lidar_points: usize,
    /// LiDAR pixels in the network-size map.
    pub lidar_pixels_net: usize,
    /// The LiDAR placement used (see [`Preprocessor::alignment_for`]).
    pub lidar_alignment: LidarAlignment,
    /// Timings so far (read, resize, sparsify, project, PDR).
    pub timings: StageTimings,
}

/// Builds [`PreparedFrame`]s; cheap to share between threads.
#[derive(Debug, Clone)]
pub struct Preprocessor {
    cfg: PreprocessConfig,
    sampler: Option<BeamSampler>,
}

impl Preprocessor {
    /// Checks `cfg` and builds the sampler.
    pub fn new(cfg: PreprocessConfig) -> Result<Self, InferError> {
        let [h, w] = cfg.input_hw;
        if h == 0 || w == 0 || h % 32 != 0 || w % 32 != 0 {
            return Err(InferError::Config(format!(
                "network input {h}x{w} (HxW) must be positive multiples of 32"
            )));
        }
        // Validates the PDR settings once, so per-frame builds cannot fail.
        PdrBuilder::new(cfg.pdr_mode, cfg.pdr_window)
            .map_err(|e| InferError::Config(e.to_string()))?;
        let sampler = cfg
            .beams
            .clone()
            .map(BeamSampler::new)
            .transpose()
            .map_err(|e| InferError::Config(e.to_string()))?;
        Ok(Self { cfg, sampler })
    }

    /// The settings.
    pub fn config(&self) -> &PreprocessConfig {
        &self.cfg
    }

    /// The network size (W×H).
    pub fn net_size(&self) -> ImageSize {
        ImageSize::new(self.cfg.input_hw[1], self.cfg.input_hw[0])
    }

    /// The RGB at network size as CHW floats in [0, 1] (`ToTensor` of the resized image).
    pub fn color_planes(&self, image: &RgbImage) -> Vec<f32> {
        let [h, w] = self.cfg.input_hw;
        let small = image::imageops::resize(image, w as u32, h as u32, self.cfg.resize.filter());
        let n = h * w;
        let mut chw = vec![0f32; 3 * n];
        for (i, p) in small.pixels().enumerate() {
            for c in 0..3 {
                chw[c * n + i] = f32::from(p[c]) / 255.0;
            }
        }
        chw
    }

    /// The LiDAR alignment used for an image of `native`: the configured one, except that the
    /// official pad-then-pool placement, which only exists for images up to twice the network
    /// size, falls back to [`LidarAlignment::Aligned`] for larger images.
    pub fn alignment_for(&self, native: ImageSize) -> LidarAlignment {
        let net = self.net_size();
        match self.cfg.lidar_alignment {
            LidarAlignment::Pad
                if native.width > 2 * net.width || native.height > 2 * net.height =>
            {
                tracing::debug!(
                    "{native} image exceeds twice the {net} network size: LiDAR map aligned instead of padded"
                );
                LidarAlignment::Aligned
            }
            a => a,
        }
    }

    /// Prepares `input`: checks it against its calibration, resizes, sub-samples, projects,
    /// builds the PDR.
    pub fn prepare(&self, input: FrameInput) -> Result<PreparedFrame, InferError> {
        let name = input.name.clone();
        let mut timings = StageTimings {
            read: input.read_time,
            ..StageTimings::default()
        };
        let native_size = rgb_size(&input.image);
        input.calib.check_image(native_size, &input.image_label())?;
        if input.cloud.is_empty() {
            return Err(InferError::EmptyScan {
                scan: input.scan_label(),
                reason: "the scan has no points".into(),
            });
        }

        let t = Instant::now();
        let color_chw = self.color_planes(&input.image);
        timings.resize = t.elapsed();

        let t = Instant::now();
        let sampled;
        let cloud = match &self.sampler {
            Some(s) => {
                sampled = s.sample(&input.cloud);
                &sampled
            }
            None => &input.cloud,
        };
        timings.sparsify = t.elapsed();
        if cloud.is_empty() {
            return Err(InferError::EmptyScan {
                scan: input.scan_label(),
                reason: format!(
                    "none of the {} points falls on the selected beams {:?}",
                    input.cloud.len(),
                    self.cfg.beams
                ),
            });
        }

        let t = Instant::now();
        let net_size = self.net_size();
        let alignment = self.alignment_for(native_size);
        let opts = LidarMapOptions {
            net_size,
            alignment,
            ..LidarMapOptions::default()
        };
        let map = lidar_map(
            cloud,
            &input.calib.image_from_velo,
            native_size,
            &opts,
            false,
        )
        .map_err(|e| InferError::geom(&name, e))?;
        if map.is_empty() {
            return Err(InferError::EmptyScan {
                scan: input.scan_label(),
                reason: format!(
                    "none of the {} points projects into the {native_size} image (wrong calibration or extrinsic?)",
                    cloud.len()
                ),
            });
        }
        let lidar_native_m = project_velodyne(
            cloud,
            &input.calib.image_from_velo,
            native_size,
            &self.cfg.native_lidar,
        )
        .to_depth_map();
        let div100 = map.to_depth_map_div100();
        timings.project = t.elapsed();

        let t = Instant::now();
        let pdr_planes = self.pdr_planes(&div100)?;
        timings.pdr = t.elapsed();

        Ok(PreparedFrame {
            name,
            native_size,
            image: input.image,
            calib: input.calib,
            color_chw,
            pdr: pdr_planes,
            lidar_div100: div100.into_vec(),
            lidar_native_m,
            lidar_points: cloud.len(),
            lidar_pixels_net: map.len(),
            lidar_alignment: alignment,
            timings,
        })
    }

    /// Prepares a depth-completion frame: checks the sparse map against the image (same size,
    /// only finite non-negative depths, at least one) and K against the image, resizes the RGB,
    /// brings the map to network size with [`lidar_map_from_sparse`] and the alignment of
    /// [`Preprocessor::alignment_for`], builds the PDR. The map is used as given: a preprocessor
    /// that sub-samples beams refuses it (beams cannot be picked from a projected map).
    pub fn prepare_sparse(&self, input: SparseFrameInput) -> Result<PreparedFrame, InferError> {
        let name = input.name.clone();
        let mut timings = StageTimings {
            read: input.read_time,
            ..StageTimings::default()
        };
        if let Some(beams) = &self.cfg.beams {
            return Err(InferError::Config(format!(
                "{name}: a projected sparse depth map cannot be sub-sampled to the beams {beams:?}; \
                 use the map as given (BeamMode::AsIs)"
            )));
        }
        let native_size = rgb_size(&input.image);
        let sparse_size = input.sparse_native_m.size();
        if sparse_size != native_size {
            return Err(InferError::SparseSizeMismatch {
                sparse: input.sparse_label(),
                sparse_size,
                image: input.image_label(),
                image_size: native_size,
            });
        }
        let calib = CameraCalib::from_k(&input.k, native_size, &input.intrinsics_label())?;
        calib.check_image(native_size, &input.image_label())?;

        let t = Instant::now();
        let values = input.sparse_native_m.as_slice();
        if let Some(i) = values.iter().position(|d| !(d.is_finite() && *d >= 0.0)) {
            let w = sparse_size.width;
            return Err(InferError::BadSparseMap {
                sparse: input.sparse_label(),
                reason: format!(
                    "pixel (row {}, column {}) holds {}, not a depth (finite, >= 0, 0 = none)",
                    i / w,
                    i % w,
                    values[i]
                ),
            });
        }
        let native = SparseDepth::from_depth_map(&input.sparse_native_m);
        if native.is_empty() {
            return Err(InferError::EmptyScan {
                scan: input.sparse_label(),
                reason: format!("the {sparse_size} sparse depth map has no pixel with a depth"),
            });
        }
        // Checking and reading the map count as projection: it replaces projecting a scan.
        let checked = t.elapsed();

        let t = Instant::now();
        let color_chw = self.color_planes(&input.image);
        timings.resize = t.elapsed();

        let t = Instant::now();
        let alignment = self.alignment_for(native_size);
        let map = lidar_map_from_sparse(&native, self.net_size(), alignment, false)
            .map_err(|e| InferError::geom(&name, e))?;
        let div100 = map.to_depth_map_div100();
        timings.project = checked + t.elapsed();

        let t = Instant::now();
        let pdr_planes = self.pdr_planes(&div100)?;
        timings.pdr = t.elapsed();

        Ok(PreparedFrame {
            name,
            native_size,
            image: input.image,
            calib: Arc::new(calib),
            color_chw,
            pdr: pdr_planes,
            lidar_div100: div100.into_vec(),
            lidar_native_m: input.sparse_native_m,
            lidar_points: native.len(),
            lidar_pixels_net: map.len(),
            lidar_alignment: alignment,
            timings,
        })
    }

    /// The PDR of a network-size map (metres/100) as two stacked planes.
    fn pdr_planes(&self, div100: &DepthMap) -> Result<Vec<f32>, InferError> {
        let mut builder = PdrBuilder::new(self.cfg.pdr_mode, self.cfg.pdr_window)
            .map_err(|e| InferError::Config(e.to_string()))?;
        let pdr = builder.build(div100);
        let mut planes = pdr.depth_div100.into_vec();
        planes.extend_from_slice(pdr.confidence.as_slice());
        Ok(planes)
    }
}

/// The native-LiDAR convention used for GDC by default: camera-z depth, pixel (r, c) centred
/// on (u, v) = (c, r), which is how GDC lifts pixels (the reference's GDC targets used
/// velodyne-x depth and devkit pixels instead, a ≈0.27 m / one-pixel offset).
pub const GDC_LIDAR_PROJECTION: ProjectionOptions = ProjectionOptions {
    depth: DepthKind::CameraZ,
    pixel: PixelConvention::Centered,
};
