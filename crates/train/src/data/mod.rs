//! The stage-1 training data: triplets (frames −1, 0, +1 of one camera) from KITTI raw and a
//! split file, resized to the training resolution with the frame-0 pyramid, colour-jittered
//! network inputs, a consistent horizontal flip, normalised intrinsics per scale, and the
//! N-beam LiDAR map and PDRs built on the fly from the raw velodyne scans (reference §2).
//!
//! The same samples can come from the KITTI depth-completion layout instead
//! ([`TrainDataset::completion`]): the frames of its `train` drives, RGB from KITTI raw, all three
//! frames cut to the benchmark's 1216×352 bottom crop (intrinsics moved with it), and the LiDAR
//! input is the full projected scan of `data_depth_velodyne` (no beam sampling), brought to the
//! network size with the same alignment rules.
//!
//! Every sample draws its augmentation from a ChaCha8 stream seeded by (seed, epoch, index), so
//! a batch is the same whatever thread built it.

use std::path::Path;
use std::sync::mpsc::{sync_channel, Receiver};
use std::sync::Arc;
use std::thread::JoinHandle;

use image::RgbImage;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use fd_geom::{
    lidar_map, lidar_map_from_sparse, BeamSampler, BeamSelection, ImageSize, LidarAlignment,
    LidarMapOptions, PdrBuilder, PdrMode, PdrWindow, SparseDepth,
};
use fd_kitti::completion::{k_of_projection, CompletionDataset, CompletionFrame, CropWindow};
use fd_kitti::split::read_split;
use fd_kitti::{FrameRef, KittiRaw};
use fd_nn::{Intrinsics, LidarInput, PerScale};

use crate::TrainError;

pub mod batch;

pub use batch::{PerFrame, TrainBatch};
pub use fd_nn::ResizeFilter;

/// torchvision `ColorJitter` ranges.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JitterConfig {
    /// Probability that a sample is jittered at all (0.5).
    pub prob: f64,
    /// Brightness factor range (0.8, 1.2).
    pub brightness: [f64; 2],
    /// Contrast factor range.
    pub contrast: [f64; 2],
    /// Saturation factor range.
    pub saturation: [f64; 2],
    /// Hue shift range, in turns (±0.1).
    pub hue: [f64; 2],
}

impl Default for JitterConfig {
    fn default() -> Self {
        Self {
            prob: 0.5,
            brightness: [0.8, 1.2],
            contrast: [0.8, 1.2],
            saturation: [0.8, 1.2],
            hue: [-0.1, 0.1],
        }
    }
}

/// Data settings; `Default` is the official 640×192 run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DataConfig {
    /// Network input `[height, width]` (multiples of 32).
    pub input_hw: [usize; 2],
    /// Probability of a horizontal flip per sample (0.5).
    pub flip_prob: f64,
    /// Colour jitter of the network inputs.
    pub jitter: JitterConfig,
    /// Pyramid filter.
    pub resize: ResizeFilter,
    /// Simulated LiDAR: which points of the raw scan are kept (official: 4 beams).
    pub beams: BeamSelection,
    /// `full_scan`: the whole scan is the LiDAR input and `beams` is ignored (64-beam input;
    /// completion runs always are).
    pub lidar_input: LidarInput,
    /// LiDAR-to-image placement (official: pad then max-pool).
    pub lidar_alignment: LidarAlignment,
    /// PDR neighbourhood.
    pub pdr_mode: PdrMode,
    /// PDR centre window; `None` = [`PdrWindow::official_for`] the input size.
    pub pdr_window: Option<PdrWindow>,
    /// Normalised intrinsics (fx/W, fy/H, cx/W, cy/H); KITTI's fixed values by default.
    pub intrinsics: [f64; 4],
    /// Worker threads building samples (0 = rayon's default).
    pub workers: usize,
    /// Batches prepared ahead of the trainer.
    pub prefetch: usize,
}

impl Default for DataConfig {
    fn default() -> Self {
        Self {
            input_hw: [192, 640],
            flip_prob: 0.5,
            jitter: JitterConfig::default(),
            resize: ResizeFilter::default(),
            beams: BeamSelection::default(),
            lidar_input: LidarInput::SampledScan,
            lidar_alignment: LidarAlignment::Pad,
            pdr_mode: PdrMode::Stencil,
            pdr_window: None,
            intrinsics: Intrinsics::KITTI.normalised,
            workers: 0,
            prefetch: 2,
        }
    }
}

impl DataConfig {
    fn net_size(&self) -> ImageSize {
        ImageSize::new(self.input_hw[1], self.input_hw[0])
    }

    /// Checks sizes and probabilities.
    pub fn validate(&self) -> Result<(), TrainError> {
        let [h, w] = self.input_hw;
        if h == 0 || w == 0 || h % 32 != 0 || w % 32 != 0 {
            return Err(TrainError::Config(format!(
                "input size {h}×{w} must be positive multiples of 32"
            )));
        }
        for (name, p) in [
            ("flip_prob", self.flip_prob),
            ("jitter.prob", self.jitter.prob),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(TrainError::Config(format!("{name} = {p} is not in [0, 1]")));
            }
        }
        Ok(())
    }
}

/// One sample as CHW f32 planes (what [`collate`] stacks).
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

fn rgb_to_hsv(r: f32, g: f32, b: f32) -> (f32, f32, f32) {
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let d = max - min;
    let h = if d == 0.0 {
        0.0
    } else if max == r {
        ((g - b) / d).rem_euclid(6.0) / 6.0
    } else if max == g {
        ((b - r) / d + 2.0) / 6.0
    } else {
        ((r - g) / d + 4.0) / 6.0
    };
    let s = if max == 0.0 { 0.0 } else { d / max };
    (h, s, max)
}

fn hsv_to_rgb(h: f32, s: f32, v: f32) -> (f32, f32, f32) {
    let h6 = h.rem_euclid(1.0) * 6.0;
    let i = h6.floor();
    let f = h6 - i;
    let p = v * (1.0 - s);
    let q = v * (1.0 - s * f);
    let t = v * (1.0 - s * (1.0 - f));
    match i as i32 % 6 {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    }
}

fn gray(r: f32, g: f32, b: f32) -> f32 {
    0.299 * r + 0.587 * g + 0.114 * b
}

/// torchvision `ColorJitter` on a CHW [0,1] image: the four operations with fresh factors in a
/// random order (the official run draws them independently per frame).
pub fn jitter(mut chw: Vec<f32>, n: usize, cfg: &JitterConfig, rng: &mut impl Rng) -> Vec<f32> {
    let draw = |rng: &mut dyn rand::RngCore, [a, b]: [f64; 2]| -> f32 {
        if b > a {
            rng.gen_range(a..b) as f32
        } else {
            a as f32
        }
    };
    let mut order = [0usize, 1, 2, 3];
    order.shuffle(rng);
    let factors = [
        draw(rng, cfg.brightness),
        draw(rng, cfg.contrast),
        draw(rng, cfg.saturation),
        draw(rng, cfg.hue),
    ];
    for op in order {
        let f = factors[op];
        let (r, rest) = chw.split_at_mut(n);
        let (g, b) = rest.split_at_mut(n);
        match op {
            0 => {
                for v in r.iter_mut().chain(g.iter_mut()).chain(b.iter_mut()) {
                    *v = (*v * f).clamp(0.0, 1.0);
                }
            }
            1 => {
                let mean = (0..n).map(|i| gray(r[i], g[i], b[i])).sum::<f32>() / n as f32;
                for v in r.iter_mut().chain(g.iter_mut()).chain(b.iter_mut()) {
                    *v = (*v * f + mean * (1.0 - f)).clamp(0.0, 1.0);
                }
            }
            2 => {
                for i in 0..n {
                    let y = gray(r[i], g[i], b[i]);
                    r[i] = (r[i] * f + y * (1.0 - f)).clamp(0.0, 1.0);
                    g[i] = (g[i] * f + y * (1.0 - f)).clamp(0.0, 1.0);
                    b[i] = (b[i] * f + y * (1.0 - f)).clamp(0.0, 1.0);
                }
            }
            _ => {
                for i in 0..n {
                    let (h, s, v) = rgb_to_hsv(r[i], g[i], b[i]);
                    let (nr, ng, nb) = hsv_to_rgb(h + f, s, v);
                    r[i] = nr;
                    g[i] = ng;
                    b[i] = nb;
                }
            }
        }
    }
    chw
}

/// Stacks samples into a CPU [`TrainBatch`].
pub fn collate(samples: &[TrainSample], cfg: &DataConfig) -> Result<TrainBatch, TrainError> {
    let b = samples.len() as i64;
    if b == 0 {
        return Err(TrainError::Config("empty batch".into()));
    }
    let [h, w] = cfg.input_hw.map(|d| d as i64);
    let stack = |get: &dyn Fn(&TrainSample) -> &[f32], shape: [i64; 3]| -> Tensor {
        let mut flat = Vec::with_capacity(samples.len() * (shape.iter().product::<i64>() as usize));
        for s in samples {
            flat.extend_from_slice(get(s));
        }
        Tensor::from_slice(&flat).view([b, shape[0], shape[1], shape[2]])
    };
    let frames = |get: &dyn Fn(&TrainSample) -> &PerFrame<Vec<f32>>, c: i64| PerFrame {
        prev: stack(&|s| &get(s).prev, [c, h, w]),
        cur: stack(&|s| &get(s).cur, [c, h, w]),
        next: stack(&|s| &get(s).next, [c, h, w]),
    };
    // Per-sample intrinsics: completion frames of different dates differ, and a flipped
    // sample's principal point is mirrored.
    let kmat = |s: usize, inverse: bool| {
        let mut flat = Vec::with_capacity(samples.len() * 16);
        for sample in samples {
            let (k, inv) =
                Intrinsics::from_normalised(sample.k_normalised).pixel_matrices(cfg.input_hw, s);
            flat.extend_from_slice(if inverse { &inv } else { &k });
        }
        Tensor::from_slice(&flat).view([b, 4, 4])
    };
    Ok(TrainBatch {
        color: frames(&|s| &s.color, 3),
        color_pyramid: std::array::from_fn(|sc| {
            stack(&|s| &s.color_pyramid[sc], [3, h >> sc, w >> sc])
        }),
        color_aug: frames(&|s| &s.color_aug, 3),
        pdr: frames(&|s| &s.pdr, 2),
        lidar_div100: stack(&|s| &s.lidar_div100, [1, h, w]).to_kind(Kind::Float),
        k: std::array::from_fn(|s| kmat(s, false)),
        inv_k: std::array::from_fn(|s| kmat(s, true)),
    })
}

/// The sample order of one epoch: a seeded shuffle, then whole batches only (drop_last).
pub fn epoch_batches(n: usize, batch_size: usize, seed: u64, epoch: u64) -> Vec<Vec<usize>> {
    let mut idx: Vec<usize> = (0..n).collect();
    let mut rng =
        ChaCha8Rng::seed_from_u64(seed.wrapping_add(epoch.wrapping_mul(0x2545_F491_4F6C_DD1D)));
    idx.shuffle(&mut rng);
    idx.chunks_exact(batch_size.max(1))
        .map(|c| c.to_vec())
        .collect()
}

/// A background thread that builds the batches of one epoch in order, each batch's samples in
/// parallel (rayon), keeping up to `prefetch` batches ready. `T` is what one batch becomes:
/// a [`TrainBatch`] for stage 1, the batch and its teachers for stage 2.
#[derive(Debug)]
pub struct Loader<T = TrainBatch> {
    rx: Receiver<Result<T, TrainError>>,
    handle: Option<JoinHandle<()>>,
}

impl Loader<TrainBatch> {
    /// Starts loading `batches` (from [`epoch_batches`]) of `dataset` for `epoch`.
    pub fn start(
        dataset: Arc<TrainDataset>,
        batches: Vec<Vec<usize>>,
        seed: u64,
        epoch: u64,
    ) -> Result<Self, TrainError> {
        Self::start_with(
            dataset,
            batches,
            "fd-train",
            move |ds, i| ds.sample(i, seed, epoch),
            |cfg, samples| collate(&samples, cfg),
        )
    }
}

impl<T: Send + 'static> Loader<T> {
    /// Starts loading `batches` of `dataset`: `item` builds one sample's part (in parallel),
    /// `assemble` turns a batch's parts into a `T`. Threads are named `<name>-loader` and
    /// `<name>-data-N`. Loading stops after the first failed batch, which is delivered.
    pub fn start_with<S: Send>(
        dataset: Arc<TrainDataset>,
        batches: Vec<Vec<usize>>,
        name: &str,
        item: impl Fn(&TrainDataset, usize) -> Result<S, TrainError> + Send + Sync + 'static,
        assemble: impl Fn(&DataConfig, Vec<S>) -> Result<T, TrainError> + Send + 'static,
    ) -> Result<Self, TrainError> {
        let cfg = dataset.config().clone();
        let (tx, rx) = sync_channel(cfg.prefetch.max(1));
        let data_name = format!("{name}-data");
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(cfg.workers)
            .thread_name(move |i| format!("{data_name}-{i}"))
            .build()
            .map_err(|e| TrainError::Loader(e.to_string()))?;
        let handle = std::thread::Builder::new()
            .name(format!("{name}-loader"))
            .spawn(move || {
                for idx in batches {
                    let parts: Result<Vec<S>, TrainError> =
                        pool.install(|| idx.par_iter().map(|&i| item(&dataset, i)).collect());
                    let batch = parts.and_then(|p| assemble(&cfg, p));
                    let failed = batch.is_err();
                    if tx.send(batch).is_err() || failed {
                        return;
                    }
                }
            })
            .map_err(|e| TrainError::Loader(e.to_string()))?;
        Ok(Self {
            rx,
            handle: Some(handle),
        })
    }
}

impl<T> Iterator for Loader<T> {
    type Item = Result<T, TrainError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.rx.recv().ok()
    }
}

impl<T> Drop for Loader<T> {
    fn drop(&mut self) {
        // Dropping the receiver first makes a blocked `send` fail, so the thread ends.
        let (_tx, rx) = sync_channel(1);
        drop(std::mem::replace(&mut self.rx, rx));
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jitter_keeps_range_and_changes_pixels() {
        let n = 64;
        let img: Vec<f32> = (0..3 * n).map(|i| (i % 17) as f32 / 17.0).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let out = jitter(img.clone(), n, &JitterConfig::default(), &mut rng);
        assert!(out.iter().all(|v| (0.0..=1.0).contains(v)));
        assert!(out.iter().zip(&img).any(|(a, b)| (a - b).abs() > 1e-3));
        // Identity ranges leave the image unchanged (up to the HSV round trip).
        let none = JitterConfig {
            prob: 1.0,
            brightness: [1.0, 1.0],
            contrast: [1.0, 1.0],
            saturation: [1.0, 1.0],
            hue: [0.0, 0.0],
        };
        let same = jitter(img.clone(), n, &none, &mut rng);
        assert!(same.iter().zip(&img).all(|(a, b)| (a - b).abs() < 1e-5));
    }

    #[test]
    fn epochs_are_shuffled_deterministically_and_drop_the_last_partial_batch() {
        let a = epoch_batches(10, 3, 7, 0);
        assert_eq!(a.len(), 3);
        assert_eq!(a, epoch_batches(10, 3, 7, 0));
        assert_ne!(a, epoch_batches(10, 3, 7, 1));
    }
}
