//! The training set and its samples: frames of a split (or a completion layout) read, resized,
//! flipped, jittered and turned into CHW planes with their LiDAR map, PDRs and intrinsics.
//!
//! The per-frame part that does not depend on the augmentation (decode, crop, resize to the
//! network size, beam sampling, projection and pooling of the LiDAR map) is done once per frame
//! and kept in the [`FrameCache`]; the flip, the pyramid, the float planes, the jitter and the
//! PDRs are made per sample. The resized frame is flipped after the resize (the official code
//! flips before it): with the centred pixel grid and a symmetric kernel the two agree up to
//! rounding, inside the resize bound of [`crate::resize`].

use std::path::Path;
use std::sync::Arc;

use image::RgbImage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use fd_geom::{
    lidar_map, lidar_map_from_sparse, BeamSampler, ImageSize, LidarMapOptions, Pdr, PdrBuilder,
    PdrWindow, SparseDepth,
};
use fd_kitti::completion::{k_of_projection, CompletionDataset, CompletionFrame, CropWindow};
use fd_kitti::split::read_split;
use fd_kitti::{FrameRef, KittiRaw};

use crate::augment::jitter_in_place;
use crate::cache::{CachedFrame, FrameCache};
use crate::resize::{PixelRect, RgbResizer};
use crate::{CacheStats, DataConfig, DataError, LidarInput, PerFrame, PerScale};

/// One sample as CHW f32 planes, owned (what [`TrainDataset::sample`] returns).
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
    /// PDRs, 2×H×W (depth in metres/100, then confidence).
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

impl TrainSample {
    /// A sample of zeros with the arrays of `layout` (to build into with
    /// [`TrainDataset::sample_into`] and [`Self::buffers`]).
    pub fn zeroed(index: usize, layout: SampleLayout) -> Self {
        let planes = |len: usize| PerFrame::from_array([0; 3].map(|_| vec![0f32; len]));
        Self {
            index,
            color: planes(layout.color()),
            color_pyramid: std::array::from_fn(|s| vec![0f32; layout.pyramid(s)]),
            color_aug: planes(layout.color()),
            pdr: planes(layout.pdr()),
            lidar_div100: vec![0f32; layout.lidar()],
            k_normalised: [0.0; 4],
            flipped: false,
            jittered: false,
        }
    }

    /// The arrays as [`SampleBuffers`].
    pub fn buffers(&mut self) -> SampleBuffers<'_> {
        let [c0, c1, c2] = self.color.as_mut_array();
        let [a0, a1, a2] = self.color_aug.as_mut_array();
        let [p0, p1, p2] = self.pdr.as_mut_array();
        let [l0, l1, l2, l3] = &mut self.color_pyramid;
        SampleBuffers {
            color: PerFrame::from_array([c0, c1, c2].map(Vec::as_mut_slice)),
            color_pyramid: [l0, l1, l2, l3].map(Vec::as_mut_slice),
            color_aug: PerFrame::from_array([a0, a1, a2].map(Vec::as_mut_slice)),
            pdr: PerFrame::from_array([p0, p1, p2].map(Vec::as_mut_slice)),
            lidar_div100: &mut self.lidar_div100,
        }
    }
}

/// What a sample is besides its arrays.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleInfo {
    /// Normalised intrinsics (fx/W, fy/H, cx/W, cy/H) of this sample, mirrored when flipped.
    pub k_normalised: [f64; 4],
    /// Whether the sample was flipped.
    pub flipped: bool,
    /// Whether the network inputs were jittered.
    pub jittered: bool,
}

/// The lengths (f32 values) of one sample's arrays at the network size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SampleLayout {
    /// `[H, W]` at scale 0.
    pub input_hw: [usize; 2],
}

impl SampleLayout {
    /// One RGB frame at scale 0: 3·H·W.
    pub fn color(&self) -> usize {
        3 * self.input_hw[0] * self.input_hw[1]
    }

    /// Pyramid level `s`: 3·(H/2^s)·(W/2^s).
    pub fn pyramid(&self, s: usize) -> usize {
        3 * (self.input_hw[0] >> s) * (self.input_hw[1] >> s)
    }

    /// One PDR: 2·H·W.
    pub fn pdr(&self) -> usize {
        2 * self.input_hw[0] * self.input_hw[1]
    }

    /// The LiDAR map: H·W.
    pub fn lidar(&self) -> usize {
        self.input_hw[0] * self.input_hw[1]
    }
}

/// Where one sample's arrays are written: caller-owned CHW slices, e.g. one sample's rows of a
/// batch's tensors. Lengths follow [`SampleLayout`].
#[derive(Debug)]
pub struct SampleBuffers<'a> {
    /// Un-augmented scale-0 RGB of each frame.
    pub color: PerFrame<&'a mut [f32]>,
    /// Frame-0 pyramid.
    pub color_pyramid: PerScale<&'a mut [f32]>,
    /// Network inputs.
    pub color_aug: PerFrame<&'a mut [f32]>,
    /// PDRs.
    pub pdr: PerFrame<&'a mut [f32]>,
    /// Frame-0 LiDAR in metres/100.
    pub lidar_div100: &'a mut [f32],
}

impl SampleBuffers<'_> {
    fn check(&self, layout: SampleLayout) -> Result<(), DataError> {
        let mut checks: Vec<(&'static str, usize, usize)> =
            vec![("lidar_div100", self.lidar_div100.len(), layout.lidar())];
        for f in 0..3 {
            checks.push(("color", self.color.as_array()[f].len(), layout.color()));
            checks.push((
                "color_aug",
                self.color_aug.as_array()[f].len(),
                layout.color(),
            ));
            checks.push(("pdr", self.pdr.as_array()[f].len(), layout.pdr()));
        }
        for (s, level) in self.color_pyramid.iter().enumerate() {
            checks.push(("color_pyramid", level.len(), layout.pyramid(s)));
        }
        match checks
            .into_iter()
            .find(|&(_, got, expected)| got != expected)
        {
            Some((field, got, expected)) => Err(DataError::BufferSize {
                field,
                got,
                expected,
            }),
            None => Ok(()),
        }
    }
}

/// Per-worker scratch space: the resizer's buffers, the flipped frame, the pyramid levels and
/// the PDR under construction. One per thread; reusing it saves the allocations of a sample.
#[derive(Debug)]
pub struct SampleScratch {
    resizer: RgbResizer,
    pdr_builder: PdrBuilder,
    pdr: Pdr,
    /// The frame at the network size, flipped when the sample is.
    rgb: RgbImage,
    /// Frame 0 at scales 1, 2, 3.
    levels: [Vec<u8>; 3],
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
    cache: Arc<FrameCache>,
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

/// Interleaved u8 RGB → CHW f32 in \[0, 1\].
fn planar_from_rgb(rgb: &[u8], out: &mut [f32]) {
    let n = rgb.len() / 3;
    let (r, rest) = out.split_at_mut(n);
    let (g, b) = rest.split_at_mut(n);
    for (i, px) in rgb.chunks_exact(3).enumerate() {
        r[i] = f32::from(px[0]) / 255.0;
        g[i] = f32::from(px[1]) / 255.0;
        b[i] = f32::from(px[2]) / 255.0;
    }
}

impl TrainDataset {
    /// A dataset over `raw` with the frames of the split file `split`.
    pub fn from_split_file(
        raw: KittiRaw,
        split: &Path,
        cfg: DataConfig,
    ) -> Result<Self, DataError> {
        let split = read_split(split)?;
        let frames = split.frames().cloned().collect();
        Self::new(raw, frames, cfg)
    }

    /// A dataset over explicit frames.
    pub fn new(raw: KittiRaw, frames: Vec<FrameRef>, cfg: DataConfig) -> Result<Self, DataError> {
        cfg.validate()?;
        if frames.is_empty() {
            return Err(DataError::NoFrames {
                why: "the split lists none".into(),
            });
        }
        let sampler = BeamSampler::new(cfg.beams.clone())?;
        Ok(Self {
            raw,
            frames,
            cache: Arc::new(FrameCache::new(cfg.cache_mib, 3 * cfg.net_size().area())),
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
    ) -> Result<Self, DataError> {
        cfg.validate()?;
        let raw = ds.raw().cloned().ok_or_else(|| DataError::NoFrames {
            why: format!(
                "completion training needs the KITTI raw root for the RGB of {}",
                ds.root().display()
            ),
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
            return Err(DataError::NoFrames {
                why: format!(
                    "no frame of {} (train drives) has its previous and next frame with a \
                     velodyne_raw map and an RGB image",
                    ds.root().display()
                ),
            });
        }
        Ok(Self {
            raw,
            frames,
            cache: Arc::new(FrameCache::new(cfg.cache_mib, 3 * cfg.net_size().area())),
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

    /// The array lengths of one sample.
    pub fn layout(&self) -> SampleLayout {
        SampleLayout {
            input_hw: self.cfg.input_hw,
        }
    }

    /// The frame cache's counters.
    pub fn cache_stats(&self) -> CacheStats {
        self.cache.stats()
    }

    /// Tells the frame cache the order in which the samples of an epoch will be built (sample
    /// indices), so that it keeps the frames needed soonest; without it the cache drops the
    /// oldest frame. Building samples in another order stays correct, only slower.
    pub fn plan_epoch(&self, order: &[usize]) {
        self.cache.plan(self.frames.len(), order, |i| {
            let cur = &self.frames[i];
            [cur.neighbour(-1), Some(cur.clone()), cur.neighbour(1)]
                .into_iter()
                .flatten()
                .collect()
        });
    }

    /// Scratch space for [`Self::sample_into`] (one per thread).
    pub fn scratch(&self) -> Result<SampleScratch, DataError> {
        let window = self
            .cfg
            .pdr_window
            .unwrap_or_else(|| PdrWindow::official_for(self.cfg.net_size()));
        Ok(SampleScratch {
            resizer: RgbResizer::new(),
            pdr_builder: PdrBuilder::new(self.cfg.pdr_mode, window)?,
            pdr: Pdr::zeros(self.cfg.net_size()),
            rgb: RgbImage::new(self.cfg.input_hw[1] as u32, self.cfg.input_hw[0] as u32),
            levels: Default::default(),
        })
    }

    fn sample_err(&self, index: usize, reason: impl std::fmt::Display) -> DataError {
        let f = &self.frames[index];
        DataError::Sample {
            index,
            frame: format!("{} {} {:?}", f.drive.folder(), f.frame, f.camera),
            reason: reason.to_string(),
        }
    }

    /// Builds sample `index` with augmentation drawn from (seed, epoch, index).
    pub fn sample(&self, index: usize, seed: u64, epoch: u64) -> Result<TrainSample, DataError> {
        let mut sample = TrainSample::zeroed(index, self.layout());
        let info = self.sample_into(index, seed, epoch, &mut self.scratch()?, sample.buffers())?;
        sample.k_normalised = info.k_normalised;
        sample.flipped = info.flipped;
        sample.jittered = info.jittered;
        Ok(sample)
    }

    /// Builds sample `index` (augmentation from (seed, epoch, index)) into `out`, whose lengths
    /// must follow [`Self::layout`].
    pub fn sample_into(
        &self,
        index: usize,
        seed: u64,
        epoch: u64,
        scratch: &mut SampleScratch,
        mut out: SampleBuffers<'_>,
    ) -> Result<SampleInfo, DataError> {
        out.check(self.layout())?;
        let cur = self.frames.get(index).ok_or(DataError::OutOfRange {
            index,
            len: self.frames.len(),
        })?;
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
        let net = self.cfg.net_size();
        let mut k_normalised = self.cfg.intrinsics;
        let color = out.color.as_mut_array();
        let pdrs = out.pdr.as_mut_array();
        for (slot, (f, (color, pdr))) in refs
            .as_array()
            .into_iter()
            .zip(color.into_iter().zip(pdrs))
            .enumerate()
        {
            let frame = self
                .cache
                .get_or_load(f, index, || self.load_frame(index, f, &mut scratch.resizer))?;
            scratch.rgb.copy_from_slice(&frame.rgb);
            if flipped {
                image::imageops::flip_horizontal_in_place(&mut scratch.rgb);
            }
            planar_from_rgb(&scratch.rgb, color);
            let div100 = if flipped {
                frame.lidar.flipped_lr().to_depth_map_div100()
            } else {
                frame.lidar.to_depth_map_div100()
            };
            scratch.pdr_builder.build_into(&div100, &mut scratch.pdr);
            let hw = net.area();
            pdr[..hw].copy_from_slice(scratch.pdr.depth_div100.as_slice());
            pdr[hw..].copy_from_slice(scratch.pdr.confidence.as_slice());
            if slot == 1 {
                out.lidar_div100.copy_from_slice(div100.as_slice());
                if let Some(k) = frame.k_normalised {
                    k_normalised = k;
                }
                self.pyramid(scratch, &mut out.color_pyramid, color);
            }
        }
        let n = net.area();
        for (aug, color) in out
            .color_aug
            .as_mut_array()
            .into_iter()
            .zip(out.color.as_array())
        {
            aug.copy_from_slice(color);
            if jittered {
                jitter_in_place(aug, n, &self.cfg.jitter, &mut rng);
            }
        }
        Ok(SampleInfo {
            k_normalised: if flipped {
                flip_k(k_normalised)
            } else {
                k_normalised
            },
            flipped,
            jittered,
        })
    }

    /// The frame-0 pyramid from its (flipped) scale-0 RGB in `scratch.rgb`: each level resized
    /// from the one above, in 8 bits, as PIL resizes images.
    fn pyramid(
        &self,
        scratch: &mut SampleScratch,
        levels_out: &mut PerScale<&mut [f32]>,
        scale0: &[f32],
    ) {
        let [h, w] = self.cfg.input_hw;
        levels_out[0].copy_from_slice(scale0);
        let SampleScratch {
            resizer,
            rgb,
            levels,
            ..
        } = scratch;
        for s in 1..4 {
            let (above, rest) = levels.split_at_mut(s - 1);
            let src: &[u8] = if s == 1 { rgb } else { &above[s - 2] };
            let dst = &mut rest[0];
            let size = ImageSize::new(w >> s, h >> s);
            dst.resize(3 * size.area(), 0);
            resizer.resize(
                src,
                ImageSize::new(w >> (s - 1), h >> (s - 1)),
                None,
                dst,
                size,
                self.cfg.resize,
            );
            planar_from_rgb(dst, levels_out[s]);
        }
    }

    /// What a sample needs of frame `f` that the augmentation does not change: its RGB resized
    /// to the network size (after the completion crop) and its LiDAR map, both un-flipped.
    fn load_frame(
        &self,
        index: usize,
        f: &FrameRef,
        resizer: &mut RgbResizer,
    ) -> Result<CachedFrame, DataError> {
        let net = self.cfg.net_size();
        let native = self.raw.read_image(f)?;
        let native_size = ImageSize::new(native.width() as usize, native.height() as usize);
        let map_opts = LidarMapOptions {
            net_size: net,
            alignment: self.cfg.lidar_alignment,
            ..LidarMapOptions::default()
        };
        let mut rgb = vec![0u8; 3 * net.area()];
        match &self.source {
            Source::Raw { sampler } => {
                resizer.resize(
                    native.as_raw(),
                    native_size,
                    None,
                    &mut rgb,
                    net,
                    self.cfg.resize,
                );
                let calib = self.raw.calibration(f.drive.date())?;
                let image_from_velo = calib.image_from_velo(f.camera)?;
                let scan = self.raw.read_velodyne(&f.drive, f.frame)?;
                let cloud = match self.cfg.lidar_input {
                    LidarInput::SampledScan => sampler.sample(&scan.cloud),
                    LidarInput::FullScan => scan.cloud,
                };
                let lidar = lidar_map(&cloud, &image_from_velo, native_size, &map_opts, false)?;
                Ok(CachedFrame {
                    rgb,
                    lidar,
                    k_normalised: None,
                })
            }
            Source::Completion { ds, crop } => {
                let cf = CompletionFrame::Train(f.clone());
                let window = CropWindow::bottom_centre(native_size, *crop).ok_or_else(|| {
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
                resizer.resize(
                    native.as_raw(),
                    native_size,
                    Some(PixelRect {
                        left: window.left,
                        top: window.top,
                        size: window.size,
                    }),
                    &mut rgb,
                    net,
                    self.cfg.resize,
                );
                let calib = self.raw.calibration(f.drive.date())?;
                let k = window.crop_k(&k_of_projection(&calib.camera(f.camera)?.p_rect));
                let lidar = lidar_map_from_sparse(
                    &SparseDepth::from_depth_map(&cropped),
                    net,
                    map_opts.alignment,
                    false,
                )?;
                Ok(CachedFrame {
                    rgb,
                    lidar,
                    k_normalised: Some(normalise_k(&k, *crop)),
                })
            }
        }
    }
}
