//! The training set and its samples: frames of a split (or a completion layout) read, resized,
//! flipped, jittered and turned into CHW planes with their LiDAR map, PDRs and intrinsics.

use std::path::Path;

use image::RgbImage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use fd_geom::{
    lidar_map, lidar_map_from_sparse, BeamSampler, ImageSize, LidarMapOptions, PdrBuilder,
    PdrWindow, SparseDepth,
};
use fd_kitti::completion::{k_of_projection, CompletionDataset, CompletionFrame, CropWindow};
use fd_kitti::split::read_split;
use fd_kitti::{FrameRef, KittiRaw};
use fd_nn::{LidarInput, PerScale};

use crate::data::augment::jitter;
use crate::data::{DataConfig, PerFrame};
use crate::TrainError;

/// One sample as CHW f32 planes (what [`crate::data::loader::collate`] stacks).
#[derive(Debug, Clone)]
pub struct TrainSample {
    /// Index in the split.
    pub index: usize,
    /// Un-augmented scale-0 RGB of each frame, 3×H×W.
    pub color: PerFrame<Vec<f32>>,
    /// Frame-0 pyramid, 3×(H/2^s)×(W/2^s).
    pub color_pyramid: PerScale<Vec<f32>>,
    /// Network inputs (jittered or equal to `color`).
    pub color_aug: PerFrame<Vec<f32>>,
    /// PDRs, 2×H×W.
    pub pdr: PerFrame<Vec<f32>>,
    /// Frame-0 LiDAR in metres/100, H×W.
    pub lidar_div100: Vec<f32>,
    /// Normalised intrinsics (fx/W, fy/H, cx/W, cy/H) of this sample, mirrored when flipped.
    pub k_normalised: [f64; 4],
    /// Whether the sample was flipped.
    pub flipped: bool,
    /// Whether the network inputs were jittered.
    pub jittered: bool,
}

/// Where a sample's LiDAR input and geometry come from.
#[derive(Debug)]
enum Source {
    /// KITTI raw: each frame's velodyne scan, sub-sampled with [`DataConfig::beams`].
    Raw {
        /// The beam sampler.
        sampler: BeamSampler,
    },
    /// KITTI depth completion: the `velodyne_raw` map of each frame (the full scan), all frames
    /// bottom-cropped to `crop`.
    Completion {
        /// The layout (with its KITTI raw root for RGB and calibration).
        ds: CompletionDataset,
        /// The crop (1216×352 for the benchmark).
        crop: ImageSize,
    },
}

/// The training set: a split over a KITTI raw folder, or the train drives of a KITTI
/// depth-completion layout.
#[derive(Debug)]
pub struct TrainDataset {
    raw: KittiRaw,
    frames: Vec<FrameRef>,
    cfg: DataConfig,
    source: Source,
}

/// `(fx/W, fy/H, cx/W, cy/H)` of a pixel K for an image of `size`.
pub fn normalise_k(k: &nalgebra::Matrix3<f64>, size: ImageSize) -> [f64; 4] {
    let (w, h) = (size.width as f64, size.height as f64);
    [k[(0, 0)] / w, k[(1, 1)] / h, k[(0, 2)] / w, k[(1, 2)] / h]
}

/// Normalised intrinsics of the mirrored image: the principal point is mirrored too (in the
/// normalised convention, where the default 0.5 maps to itself exactly).
fn flip_k([fx, fy, cx, cy]: [f64; 4]) -> [f64; 4] {
    [fx, fy, 1.0 - cx, cy]
}

fn chw_from_rgb(img: &RgbImage) -> Vec<f32> {
    let (w, h) = img.dimensions();
    let n = (w * h) as usize;
    let mut out = vec![0f32; 3 * n];
    for (i, p) in img.pixels().enumerate() {
        for c in 0..3 {
            out[c * n + i] = f32::from(p[c]) / 255.0;
        }
    }
    out
}

impl TrainDataset {
    /// A dataset over `raw` with the frames of the split file `split`.
    pub fn from_split_file(
        raw: KittiRaw,
        split: &Path,
        cfg: DataConfig,
    ) -> Result<Self, TrainError> {
        let split = read_split(split)?;
        let frames = split.frames().cloned().collect();
        Self::new(raw, frames, cfg)
    }

    /// A dataset over explicit frames.
    pub fn new(raw: KittiRaw, frames: Vec<FrameRef>, cfg: DataConfig) -> Result<Self, TrainError> {
        cfg.validate()?;
        if frames.is_empty() {
            return Err(TrainError::Config(
                "the training split has no frames".into(),
            ));
        }
        let sampler = BeamSampler::new(cfg.beams.clone())?;
        Ok(Self {
            raw,
            frames,
            cfg,
            source: Source::Raw { sampler },
        })
    }

    /// A dataset over the `train` drives of a KITTI depth-completion layout (`ds` must have its
    /// KITTI raw root): every frame whose previous and next frames also have a `velodyne_raw`
    /// map and an RGB image, optionally only the frames listed in `only` (a split file's
    /// frames). Images, maps and intrinsics are cut to the bottom-centre `crop` (the
    /// benchmark's [`fd_kitti::completion::KITTI_CROP`]); the LiDAR input is the full map.
    pub fn completion(
        ds: CompletionDataset,
        crop: ImageSize,
        only: Option<&[FrameRef]>,
        cfg: DataConfig,
    ) -> Result<Self, TrainError> {
        cfg.validate()?;
        let raw = ds.raw().cloned().ok_or_else(|| {
            TrainError::Config(format!(
                "completion training needs the KITTI raw root for the RGB of {}",
                ds.root().display()
            ))
        })?;
        let listed = ds.frames(fd_kitti::completion::CompletionSet::Train)?;
        let total = listed.len();
        // Listed frames have their velodyne_raw map; each also needs its RGB (checked once).
        let available: std::collections::HashSet<FrameRef> = listed
            .into_iter()
            .filter(|cf| ds.image_path(cf).is_ok())
            .filter_map(|cf| cf.frame_ref().cloned())
            .collect();
        let keep: Option<std::collections::HashSet<&FrameRef>> = only.map(|o| o.iter().collect());
        let mut frames: Vec<FrameRef> = available
            .iter()
            .filter(|f| keep.as_ref().is_none_or(|k| k.contains(f)))
            .filter(|f| {
                [f.neighbour(-1), f.neighbour(1)]
                    .iter()
                    .all(|n| n.as_ref().is_some_and(|n| available.contains(n)))
            })
            .cloned()
            .collect();
        frames.sort();
        tracing::info!(
            "completion training set: {} of {total} frames have both neighbours with inputs",
            frames.len()
        );
        if frames.is_empty() {
            return Err(TrainError::Config(format!(
                "no frame of {} (train drives) has its previous and next frame with a velodyne_raw \
                 map and an RGB image",
                ds.root().display()
            )));
        }
        Ok(Self {
            raw,
            frames,
            cfg,
            source: Source::Completion { ds, crop },
        })
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// True when empty (never, by construction).
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// The data settings.
    pub fn config(&self) -> &DataConfig {
        &self.cfg
    }

    /// The frames.
    pub fn frames(&self) -> &[FrameRef] {
        &self.frames
    }

    /// The raw dataset.
    pub fn raw(&self) -> &KittiRaw {
        &self.raw
    }

    fn sample_err(&self, index: usize, reason: impl std::fmt::Display) -> TrainError {
        let f = &self.frames[index];
        TrainError::Sample {
            index,
            frame: format!("{} {} {:?}", f.drive.folder(), f.frame, f.camera),
            reason: reason.to_string(),
        }
    }

    /// Builds sample `index` with augmentation drawn from (seed, epoch, index).
    pub fn sample(&self, index: usize, seed: u64, epoch: u64) -> Result<TrainSample, TrainError> {
        let cur = self
            .frames
            .get(index)
            .ok_or_else(|| TrainError::Config(format!("sample {index} is out of range")))?;
        let mut rng = ChaCha8Rng::seed_from_u64(
            seed ^ epoch.wrapping_mul(0x9E37_79B9_7F4A_7C15)
                ^ (index as u64).wrapping_mul(0xD1B5_4A32_D192_ED03),
        );
        let jittered = rng.gen::<f64>() < self.cfg.jitter.prob;
        let flipped = rng.gen::<f64>() < self.cfg.flip_prob;
        let neighbour = |o: i64| {
            cur.neighbour(o)
                .ok_or_else(|| self.sample_err(index, format!("frame {o:+} does not exist")))
        };
        let refs = PerFrame {
            prev: neighbour(-1)?,
            cur: cur.clone(),
            next: neighbour(1)?,
        };
        let [h, w] = self.cfg.input_hw;
        let filter = self.cfg.resize.filter();
        let calib = self.raw.calibration(cur.drive.date())?;
        let image_from_velo = calib.image_from_velo(cur.camera)?;
        let mut k_normalised = self.cfg.intrinsics;
        let window = self
            .cfg
            .pdr_window
            .unwrap_or_else(|| PdrWindow::official_for(self.cfg.net_size()));
        let mut pdr_builder = PdrBuilder::new(self.cfg.pdr_mode, window)?;
        let map_opts = LidarMapOptions {
            net_size: self.cfg.net_size(),
            alignment: self.cfg.lidar_alignment,
            ..LidarMapOptions::default()
        };
        let mut color = Vec::with_capacity(3);
        let mut pyramid0: Option<PerScale<Vec<f32>>> = None;
        let mut pdrs = Vec::with_capacity(3);
        let mut lidar0 = Vec::new();
        for (slot, f) in refs.as_array().into_iter().enumerate() {
            let native = self.raw.read_image(f)?;
            let mut native_size = ImageSize::new(native.width() as usize, native.height() as usize);
            // Completion: the sparse map of the frame, and everything cut to the crop.
            let (native, completion_map) = match &self.source {
                Source::Raw { .. } => (native, None),
                Source::Completion { ds, crop } => {
                    let cf = CompletionFrame::Train(f.clone());
                    let window =
                        CropWindow::bottom_centre(native_size, *crop).ok_or_else(|| {
                            self.sample_err(
                                index,
                                format!("{native_size} image is smaller than the {crop} crop"),
                            )
                        })?;
                    let sparse = ds.read_sparse(&cf)?;
                    if sparse.size() != native_size {
                        return Err(self.sample_err(
                            index,
                            format!(
                                "{}: velodyne_raw map is {}, the image is {native_size}",
                                ds.sparse_path(&cf).display(),
                                sparse.size()
                            ),
                        ));
                    }
                    let cropped = window
                        .crop_depth(&sparse)
                        .ok_or_else(|| self.sample_err(index, "sparse map crop failed"))?;
                    let img = window
                        .crop_rgb(&native)
                        .ok_or_else(|| self.sample_err(index, "image crop failed"))?;
                    if slot == 1 {
                        let k = window.crop_k(&k_of_projection(&calib.camera(f.camera)?.p_rect));
                        k_normalised = normalise_k(&k, *crop);
                    }
                    native_size = *crop;
                    (img, Some(SparseDepth::from_depth_map(&cropped)))
                }
            };
            let native = if flipped {
                image::imageops::flip_horizontal(&native)
            } else {
                native
            };
            let s0 = image::imageops::resize(&native, w as u32, h as u32, filter);
            if slot == 1 {
                let mut levels = vec![chw_from_rgb(&s0)];
                let mut prev = s0.clone();
                for s in 1..4 {
                    let next =
                        image::imageops::resize(&prev, (w >> s) as u32, (h >> s) as u32, filter);
                    levels.push(chw_from_rgb(&next));
                    prev = next;
                }
                let mut it = levels.into_iter();
                pyramid0 = Some(std::array::from_fn(|_| it.next().unwrap_or_default()));
            }
            color.push(chw_from_rgb(&s0));
            let map = match (&self.source, completion_map) {
                (Source::Raw { sampler }, _) => {
                    let scan = self.raw.read_velodyne(&f.drive, f.frame)?;
                    let cloud = match self.cfg.lidar_input {
                        LidarInput::SampledScan => sampler.sample(&scan.cloud),
                        LidarInput::FullScan => scan.cloud,
                    };
                    lidar_map(&cloud, &image_from_velo, native_size, &map_opts, flipped)?
                }
                (Source::Completion { .. }, Some(native_map)) => lidar_map_from_sparse(
                    &native_map,
                    map_opts.net_size,
                    map_opts.alignment,
                    flipped,
                )?,
                (Source::Completion { .. }, None) => {
                    return Err(self.sample_err(index, "no sparse map"))
                }
            };
            let div100 = map.to_depth_map_div100();
            let pdr = pdr_builder.build(&div100);
            let mut planes = pdr.depth_div100.into_vec();
            planes.extend_from_slice(pdr.confidence.as_slice());
            pdrs.push(planes);
            if slot == 1 {
                lidar0 = div100.into_vec();
            }
        }
        let mut color_it = color.into_iter();
        let color = PerFrame {
            prev: color_it.next().unwrap_or_default(),
            cur: color_it.next().unwrap_or_default(),
            next: color_it.next().unwrap_or_default(),
        };
        let color_aug = if jittered {
            color.map(|c| jitter(c.clone(), h * w, &self.cfg.jitter, &mut rng))
        } else {
            color.clone()
        };
        let mut pdr_it = pdrs.into_iter();
        let pdr = PerFrame {
            prev: pdr_it.next().unwrap_or_default(),
            cur: pdr_it.next().unwrap_or_default(),
            next: pdr_it.next().unwrap_or_default(),
        };
        Ok(TrainSample {
            index,
            color,
            color_pyramid: pyramid0.ok_or_else(|| self.sample_err(index, "no frame-0 pyramid"))?,
            color_aug,
            pdr,
            lidar_div100: lidar0,
            k_normalised: if flipped {
                flip_k(k_normalised)
            } else {
                k_normalised
            },
            flipped,
            jittered,
        })
    }
}
