//! The model, loaded once, and one frame through it.
//!
//! Output convention (the evaluation's, `fd_metrics::eigen_metrics_from_disparity`): the scale-0
//! disparity at network resolution is converted to the scaled disparity (`disp_to_depth` with
//! 0.1 / 100), resized to the native image size with `cv2.resize`-exact bilinear sampling, and
//! inverted; network depth units × metres-per-unit = metres of camera z. Depth is a property of
//! the pixel's ray, not of the image size, so the native map needs no intrinsics rescaling; the
//! metric scale, however, is what the network learnt for KITTI's normalised intrinsics
//! (fx ≈ 0.58·W): for a camera whose fx/W differs much, use [`DepthScale::LidarMedian`] (or GDC),
//! which rescales every frame to its own LiDAR.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use fd_gdc::{GdcCalib, GdcParams, GdcStatus};
use fd_geom::{BeamSelection, DepthMap, ImageSize, PdrWindow, ProjectionOptions};
use fd_kitti::RgbImage;
use fd_metrics::depth_from_disparity;
use fd_nn::checkpoint::Stage;
use fd_nn::{CheckpointMeta, Fusion, FusionModel, Intrinsics, LidarInput, ModelInput, ModelOutput};
use tch::{Device, Kind, Tensor};

use crate::preprocess::GDC_LIDAR_PROJECTION;
use crate::{
    CameraCalib, FrameInput, InferError, PreparedFrame, PreprocessConfig, Preprocessor,
    ResizeFilter, SparseFrameInput, StageTimings,
};

/// Which LiDAR points feed the network.
#[derive(Debug, Clone, PartialEq, Default)]
pub enum BeamMode {
    /// The scan as given (a sensor that is already sparse).
    #[default]
    AsIs,
    /// Sub-sampled with the checkpoint's training selection (e.g. 64 → 4 beams, as in training).
    /// A checkpoint trained on the full projected scan ([`fd_nn::LidarInput::FullScan`], e.g. a
    /// depth-completion model) is fed the scan as given instead: its beams do not apply.
    Checkpoint,
    /// Sub-sampled with this selection.
    Select(BeamSelection),
}

/// How network depth becomes metres.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DepthScale {
    /// × the checkpoint's metres-per-unit (26 after the official stage 1; 1 for refined depth).
    #[default]
    Checkpoint,
    /// × median(LiDAR) / median(prediction) over the LiDAR pixels (1 mm … 80 m) inside the Garg
    /// crop: the rule the reference applies before GDC (`fd_metrics::lidar_median_ratio`).
    LidarMedian,
}

/// Intrinsics the RefineNet's x, y, z maps are back-projected with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RefineIntrinsics {
    /// KITTI's normalised K (0.58, 1.92, 0.5, 0.5), what the RefineNet was trained with.
    #[default]
    KittiNormalised,
    /// The frame's own calibration, normalised by its image size.
    Camera,
}

/// Inference settings; everything else comes from the checkpoint.
#[derive(Debug, Clone)]
pub struct PredictorOptions {
    /// Where the network runs.
    pub device: Device,
    /// LiDAR sub-sampling.
    pub beams: BeamMode,
    /// Override of the checkpoint's RGB resize filter (`None`: the one it was trained with).
    pub resize: Option<ResizeFilter>,
    /// Override of the checkpoint's PDR window.
    pub pdr_window: Option<PdrWindow>,
    /// Metric scale.
    pub scale: DepthScale,
    /// GDC post-processing with these parameters.
    pub gdc: Option<GdcParams>,
    /// Run that GDC on libtorch tensors on this device ([`fd_gdc_torch::correct_on_device`]) instead
    /// of the Rust solver on the CPU (`None`).
    pub gdc_device: Option<Device>,
    /// Depth kind / pixel convention of the native LiDAR map GDC and LiDAR scaling use.
    pub gdc_lidar: ProjectionOptions,
    /// Use the RefineNet of a stage-2 checkpoint (the refined depth).
    pub refine: bool,
    /// Intrinsics of the RefineNet input maps.
    pub refine_intrinsics: RefineIntrinsics,
    /// Check each image against the calibration's image size (principal point is always checked).
    pub check_image_size: bool,
}

impl Default for PredictorOptions {
    fn default() -> Self {
        Self {
            device: Device::Cpu,
            beams: BeamMode::default(),
            resize: None,
            pdr_window: None,
            scale: DepthScale::default(),
            gdc: None,
            gdc_device: None,
            gdc_lidar: GDC_LIDAR_PROJECTION,
            refine: true,
            refine_intrinsics: RefineIntrinsics::default(),
            check_image_size: true,
        }
    }
}

/// What GDC did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GdcSummary {
    /// Whether the solve ran.
    pub status: GdcStatus,
    /// Anchor (LiDAR) pixels.
    pub anchors: usize,
    /// Corrected pixels.
    pub free: usize,
    /// CG iterations.
    pub iterations: usize,
}

/// One frame's result.
#[derive(Debug, Clone)]
pub struct Prediction {
    /// The frame's name.
    pub name: String,
    /// Metric depth (camera z, metres) at the native image size; GDC-corrected when enabled.
    pub depth_m: DepthMap,
    /// The depth before GDC, when GDC ran.
    pub network_depth_m: Option<DepthMap>,
    /// The scaled disparity at network resolution (1 / network depth units).
    pub disparity_net: DepthMap,
    /// Metres per network depth unit applied to this frame.
    pub metres_per_unit: f64,
    /// Whether the refined (stage-2) depth was used.
    pub refined: bool,
    /// The sparse LiDAR at native size that GDC / LiDAR scaling used (metres).
    pub lidar_native_m: DepthMap,
    /// Points of the (sub-sampled) scan fed to the network.
    pub lidar_points: usize,
    /// GDC result, when enabled.
    pub gdc: Option<GdcSummary>,
    /// The native image.
    pub image: RgbImage,
    /// The calibration.
    pub calib: Arc<CameraCalib>,
    /// Per-stage timings.
    pub timings: StageTimings,
}

/// A loaded model with the preprocessing its checkpoint fixes.
#[derive(Debug)]
pub struct Predictor {
    model: FusionModel,
    meta: CheckpointMeta,
    dir: PathBuf,
    opts: PredictorOptions,
    pre: Preprocessor,
    use_refine: bool,
}

fn to_depth_map(t: &Tensor) -> Result<DepthMap, InferError> {
    let s = t.size();
    let size = ImageSize::new(s[s.len() - 1] as usize, s[s.len() - 2] as usize);
    let data: Vec<f32> =
        Vec::try_from(t.to_device(Device::Cpu).to_kind(Kind::Float).flatten(0, -1))?;
    DepthMap::from_vec(size, data).map_err(|e| InferError::Config(e.to_string()))
}

/// `input` with its calibration's image size dropped unless `check` (the principal point is
/// still checked).
pub(crate) fn size_policy(input: FrameInput, check: bool) -> FrameInput {
    if check || input.calib.image_size.is_none() {
        return input;
    }
    let mut calib = (*input.calib).clone();
    calib.image_size = None;
    FrameInput {
        calib: Arc::new(calib),
        ..input
    }
}

impl Predictor {
    /// Loads the checkpoint in `dir` (ours: `checkpoint.json` + `weights.safetensors`; or an
    /// official `encoder.pth`/`depth.pth`/… folder) and fixes the preprocessing from its metadata.
    pub fn load(dir: &Path, opts: PredictorOptions) -> Result<Self, InferError> {
        let (model, meta) =
            FusionModel::load_any(dir, opts.device).map_err(|source| InferError::Checkpoint {
                dir: dir.to_owned(),
                cause: Box::new(source),
            })?;
        Self::from_model(model, meta, dir, opts)
    }

    /// Wraps already loaded networks and their metadata (`dir` only appears in messages).
    pub fn from_model(
        model: FusionModel,
        meta: CheckpointMeta,
        dir: &Path,
        opts: PredictorOptions,
    ) -> Result<Self, InferError> {
        let unsupported = |reason: String| InferError::Unsupported {
            dir: dir.to_owned(),
            reason,
        };
        if meta.architecture != model.nets.arch {
            return Err(unsupported(
                "the metadata's architecture differs from the loaded networks".into(),
            ));
        }
        let [h, w] = meta.input_hw;
        let net_size = ImageSize::new(w, h);
        let has_refine = model.nets.refine.is_some();
        let use_refine = opts.refine && has_refine;
        if use_refine && meta.architecture.fusion != Fusion::Feature {
            return Err(unsupported(format!(
                "its RefineNet needs the feature-fusion depth network, but the fusion is {:?}",
                meta.architecture.fusion
            )));
        }
        if meta.stage == Stage::Stage2 && !has_refine {
            tracing::warn!(
                "{}: stage-2 checkpoint without a RefineNet; using the stage-1 depth",
                dir.display()
            );
        }
        // Checkpoints written without an explicit window record the 192×640 default even when
        // trained at another size, where the data pipeline used the generalised window.
        let pdr_window = opts.pdr_window.unwrap_or_else(|| {
            let recorded = meta.preprocessing.pdr_window;
            if recorded == PdrWindow::OFFICIAL_192X640 && meta.input_hw != [192, 640] {
                PdrWindow::official_for(net_size)
            } else {
                recorded
            }
        });
        let beams = match &opts.beams {
            BeamMode::AsIs => None,
            BeamMode::Checkpoint => match meta.preprocessing.lidar_input {
                LidarInput::SampledScan => Some(meta.preprocessing.beams.clone()),
                LidarInput::FullScan => None,
            },
            BeamMode::Select(s) => Some(s.clone()),
        };
        let pre = Preprocessor::new(PreprocessConfig {
            input_hw: meta.input_hw,
            resize: opts.resize.unwrap_or(meta.preprocessing.resize),
            beams,
            lidar_alignment: meta.preprocessing.lidar_alignment,
            pdr_mode: meta.preprocessing.pdr_mode,
            pdr_window,
            native_lidar: opts.gdc_lidar,
        })?;
        if let Some(p) = &opts.gdc {
            p.validate()
                .map_err(|e| InferError::Config(format!("GDC parameters: {e}")))?;
        }
        Ok(Self {
            model,
            meta,
            dir: dir.to_owned(),
            opts,
            pre,
            use_refine,
        })
    }

    /// The checkpoint's metadata.
    pub fn meta(&self) -> &CheckpointMeta {
        &self.meta
    }

    /// The checkpoint folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The options in force.
    pub fn options(&self) -> &PredictorOptions {
        &self.opts
    }

    /// The preprocessing (shareable with loader threads).
    pub fn preprocessor(&self) -> &Preprocessor {
        &self.pre
    }

    /// Whether the refined depth is produced.
    pub fn uses_refine(&self) -> bool {
        self.use_refine
    }

    /// The networks.
    pub fn model(&self) -> &FusionModel {
        &self.model
    }

    /// Preprocesses a frame (CPU only; see [`Preprocessor::prepare`]).
    pub fn prepare(&self, input: FrameInput) -> Result<PreparedFrame, InferError> {
        self.pre
            .prepare(size_policy(input, self.opts.check_image_size))
    }

    /// Preprocesses a depth-completion frame (see [`Preprocessor::prepare_sparse`]; the
    /// predictor must not sub-sample beams: [`BeamMode::AsIs`], or [`BeamMode::Checkpoint`] with a
    /// full-scan checkpoint).
    pub fn prepare_sparse(&self, input: SparseFrameInput) -> Result<PreparedFrame, InferError> {
        self.pre.prepare_sparse(input)
    }

    /// A whole depth-completion frame: preprocessing, network, upsampling, GDC.
    pub fn predict_sparse(&self, input: SparseFrameInput) -> Result<Prediction, InferError> {
        let p = self.prepare_sparse(input)?;
        self.predict_prepared(p)
    }

    /// The scaled disparity at network resolution and the metres per unit it is in.
    pub fn network_disparity(&self, p: &PreparedFrame) -> Result<(DepthMap, f64), InferError> {
        let [h, w] = self.meta.input_hw.map(|d| d as i64);
        let dev = self.opts.device;
        let color = Tensor::from_slice(&p.color_chw)
            .view([1, 3, h, w])
            .to_device(dev);
        let pdr = Tensor::from_slice(&p.pdr).view([1, 2, h, w]).to_device(dev);
        let lidar = Tensor::from_slice(&p.lidar_div100)
            .view([1, 1, h, w])
            .to_device(dev);
        let intrinsics = match self.opts.refine_intrinsics {
            RefineIntrinsics::KittiNormalised => Intrinsics::KITTI,
            RefineIntrinsics::Camera => Intrinsics::from_pixels(
                p.calib.intrinsics_px(),
                p.native_size.width,
                p.native_size.height,
            ),
        };
        let (output, mpu) = if self.use_refine {
            // The refined depth is trained to be metric (GDC distillation, no ×26).
            (ModelOutput::Refined, 1.0)
        } else {
            (ModelOutput::Stage1, self.meta.preprocessing.metres_per_unit)
        };
        let scaled = self
            .model
            .nets
            .predict(
                &ModelInput {
                    color: &color,
                    pdr: &pdr,
                    lidar_div100: &lidar,
                    intrinsics,
                },
                output,
            )
            .map_err(|e| InferError::network(&p.name, e))?;
        Ok((to_depth_map(&scaled)?, mpu))
    }

    /// Upsampling, metric scaling and GDC for a frame whose disparity is known.
    pub fn finish(
        &self,
        p: PreparedFrame,
        disparity_net: DepthMap,
        metres_per_unit: f64,
        mut timings: StageTimings,
    ) -> Result<Prediction, InferError> {
        let t = Instant::now();
        let depth_units =
            depth_from_disparity(&disparity_net, p.native_size, 1.0).map_err(|e| {
                InferError::Frame {
                    frame: p.name.clone(),
                    reason: e.to_string(),
                }
            })?;
        let scale = match self.opts.scale {
            DepthScale::Checkpoint => metres_per_unit,
            DepthScale::LidarMedian => {
                // The teacher's rule (fd-metrics' one LiDAR-median rule, Garg crop).
                let crop = fd_metrics::Crop::garg(p.lidar_native_m.size());
                match fd_metrics::lidar_median_ratio(
                    &depth_units,
                    &p.lidar_native_m,
                    &crop,
                    (1e-3, 80.0),
                ) {
                    Ok(ratio) if ratio.is_finite() && ratio > 0.0 => f64::from(ratio),
                    _ => {
                        return Err(InferError::EmptyScan {
                            scan: p.name.clone(),
                            reason: "no LiDAR pixel between 1 mm and 80 m inside the Garg crop \
                                     to scale the depth with"
                                .into(),
                        })
                    }
                }
            }
        };
        let depth_m = depth_units.scaled(scale as f32);
        timings.upsample = t.elapsed();

        let (depth_m, network_depth_m, gdc) = match &self.opts.gdc {
            None => (depth_m, None, None),
            Some(params) => {
                let t = Instant::now();
                let gdc_err = |cause| InferError::Gdc {
                    frame: p.name.clone(),
                    cause,
                };
                let calib = GdcCalib::from_matrix(&p.calib.p_rect).map_err(gdc_err)?;
                let out = match self.opts.gdc_device {
                    None => fd_gdc::correct(&depth_m, &p.lidar_native_m, &calib, params)
                        .map_err(gdc_err)?,
                    Some(device) => {
                        let search = fd_gdc_torch::KnnSearch::for_device(device);
                        fd_gdc_torch::correct_on_device(
                            device,
                            &depth_m,
                            &p.lidar_native_m,
                            &calib,
                            params,
                            None,
                            &search,
                        )
                        .map_err(|e| match e {
                            fd_gdc_torch::DeviceGdcError::Gdc(cause) => gdc_err(cause),
                            other => InferError::Frame {
                                frame: p.name.clone(),
                                reason: other.to_string(),
                            },
                        })?
                        .0
                    }
                };
                timings.gdc = t.elapsed();
                let summary = GdcSummary {
                    status: out.status,
                    anchors: out.masks.anchor_count(),
                    free: out.masks.free_count(),
                    iterations: out.cg.iterations,
                };
                (out.depth_m, Some(depth_m), Some(summary))
            }
        };
        Ok(Prediction {
            name: p.name,
            depth_m,
            network_depth_m,
            disparity_net,
            metres_per_unit: scale,
            refined: self.use_refine,
            lidar_native_m: p.lidar_native_m,
            lidar_points: p.lidar_points,
            gdc,
            image: p.image,
            calib: p.calib,
            timings,
        })
    }

    /// Network, upsampling and GDC for a prepared frame.
    pub fn predict_prepared(&self, p: PreparedFrame) -> Result<Prediction, InferError> {
        let mut timings = p.timings;
        let t = Instant::now();
        let (disp, mpu) = self.network_disparity(&p)?;
        timings.network = t.elapsed();
        self.finish(p, disp, mpu, timings)
    }

    /// The whole frame: preprocessing, network, upsampling, GDC.
    pub fn predict(&self, input: FrameInput) -> Result<Prediction, InferError> {
        let p = self.prepare(input)?;
        self.predict_prepared(p)
    }
}
