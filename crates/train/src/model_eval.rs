//! A trained model over a KITTI raw split, the Eigen metrics under every protocol side by side
//! (per-image GT median scaling as in the paper's tables; metric, the network's own scale; scale
//! from the sparse LiDAR points only), optionally after GDC, with depth and error images of the
//! first frames: what `fusiondepth eval --model` and the demo run.

use std::path::Path;

use fd_geom::projection::{project_velodyne, DepthKind, ProjectionOptions};
use fd_geom::{BeamSampler, DepthMap};
use fd_kitti::colormap::{colorize_error, write_colormap_png, ColorizeOptions, ErrorMapOptions};
use fd_kitti::{FrameRef, KittiRaw};
use fd_metrics::{
    eigen_metrics, format_table, EigenConfig, EigenMetrics, MetricsAccumulator, Scaling, TableStyle,
};
use fd_nn::{CheckpointMeta, FusionModel};

use crate::data::DataConfig;
use crate::eval::{load_eval_frame, predict_disparity, read_gt, GtSource};
use crate::TrainError;

/// The data pipeline settings a checkpoint was trained with (no augmentation).
pub fn data_config_for(meta: &CheckpointMeta) -> DataConfig {
    crate::stage2::teacher::data_config_for(meta, &DataConfig::default())
}

/// Whether the model's depth comes from its RefineNet (a stage-2 checkpoint, depth in metres),
/// and metres per network depth unit.
pub fn depth_units(model: &FusionModel, meta: &CheckpointMeta) -> (bool, f32) {
    let refined = meta.stage == fd_nn::checkpoint::Stage::Stage2 && model.nets.refine.is_some();
    if refined {
        (true, 1.0)
    } else {
        (false, meta.preprocessing.metres_per_unit as f32)
    }
}

/// Per-estimator accumulators under the three protocols.
pub struct ProtocolRows {
    /// Row label ("network", "network + GDC").
    pub label: String,
    /// Median(GT) scaling.
    pub median_gt: MetricsAccumulator<EigenMetrics>,
    /// No GT scaling.
    pub metric: MetricsAccumulator<EigenMetrics>,
    /// Median(LiDAR) scaling.
    pub median_lidar: MetricsAccumulator<EigenMetrics>,
}

impl ProtocolRows {
    /// Empty accumulators.
    pub fn new(label: &str) -> Self {
        Self {
            label: label.into(),
            median_gt: MetricsAccumulator::new(),
            metric: MetricsAccumulator::new(),
            median_lidar: MetricsAccumulator::new(),
        }
    }

    /// The summaries as JSON.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "label": self.label,
            "median_gt": self.median_gt.summary(),
            "metric": self.metric.summary(),
            "median_lidar": self.median_lidar.summary(),
        })
    }

    /// Evaluates metric depth `pred_m` under all three protocols; returns the median-GT ratio.
    pub fn push(
        &mut self,
        id: &str,
        pred_m: &DepthMap,
        gt: &DepthMap,
        lidar_velo_x: &DepthMap,
    ) -> Result<f32, fd_metrics::MetricsError> {
        let cfg = |scaling| EigenConfig {
            scaling,
            ..EigenConfig::default()
        };
        let med = eigen_metrics(pred_m, gt, None, &cfg(Scaling::MedianGt))?;
        let ratio = med.ratio;
        self.median_gt.push(id, med);
        self.metric
            .push(id, eigen_metrics(pred_m, gt, None, &cfg(Scaling::None))?);
        self.median_lidar.push(
            id,
            eigen_metrics(pred_m, gt, Some(lidar_velo_x), &cfg(Scaling::MedianLidar))?,
        );
        Ok(ratio)
    }
}

/// The metrics table of `rows`: one block per protocol.
pub fn protocol_table(rows: &[ProtocolRows]) -> String {
    let mut out = String::new();
    type Pick = fn(&ProtocolRows) -> &MetricsAccumulator<EigenMetrics>;
    let blocks: [(&str, Pick); 3] = [
        (
            "Per-image median scaling to GT (the paper's mono protocol)",
            |r| &r.median_gt,
        ),
        ("Metric: the model's own scale, no GT scaling", |r| {
            &r.metric
        }),
        ("Scale from the sparse LiDAR points only", |r| {
            &r.median_lidar
        }),
    ];
    for (title, pick) in blocks {
        let table: Vec<(&str, EigenMetrics)> = rows
            .iter()
            .filter_map(|r| pick(r).summary().map(|s| (r.label.as_str(), s.mean)))
            .collect();
        if table.is_empty() {
            continue;
        }
        out.push_str(&format!("{title}:\n\n"));
        out.push_str(&format_table(&table, TableStyle::Markdown));
        out.push('\n');
    }
    out
}

/// One frame's sparse LiDAR at native resolution in camera z (GDC's input).
fn sparse_camera_z(
    raw: &KittiRaw,
    frame: &FrameRef,
    sampler: &BeamSampler,
    native: fd_geom::ImageSize,
) -> Result<DepthMap, TrainError> {
    let calib = raw.calibration(frame.drive.date())?;
    let m = calib.image_from_velo(frame.camera)?;
    let scan = raw.read_velodyne(&frame.drive, frame.frame)?;
    let opts = ProjectionOptions {
        depth: DepthKind::CameraZ,
        ..ProjectionOptions::default()
    };
    Ok(project_velodyne(&sampler.sample(&scan.cloud), &m, native, &opts).to_depth_map())
}

/// What [`evaluate_model`] computes and writes.
#[derive(Debug, Clone)]
pub struct ModelEvalOptions<'a> {
    /// Row label of the network.
    pub label: &'a str,
    /// GT of the evaluation (a dense synthetic GT also gets an image).
    pub gt_source: GtSource,
    /// Also evaluate after GDC.
    pub gdc: bool,
    /// Run that GDC on libtorch tensors on this device (`fd_gdc_torch`) instead of the Rust
    /// solver on the CPU (`None`).
    pub gdc_device: Option<tch::Device>,
    /// Folder for depth/error images of the first `num_images` frames.
    pub images: Option<&'a Path>,
    /// How many frames get images.
    pub num_images: usize,
}

/// Evaluates `model` on `frames` under the three protocols (and after GDC when asked), writing
/// depth and error images of the first frames; `progress` is called after each frame.
pub fn evaluate_model(
    model: &FusionModel,
    meta: &CheckpointMeta,
    device: tch::Device,
    raw: &KittiRaw,
    frames: &[FrameRef],
    opts: &ModelEvalOptions,
    progress: &mut dyn FnMut(),
) -> Result<Vec<ProtocolRows>, TrainError> {
    let data_cfg = data_config_for(meta);
    let (refined, units) = depth_units(model, meta);
    let sampler = BeamSampler::new(data_cfg.beams.clone())?;
    let gt_source = opts.gt_source;
    let gdc_params = opts
        .gdc
        .then(|| match (data_cfg.lidar_input, &data_cfg.beams) {
            (fd_nn::LidarInput::FullScan, _) => fd_gdc::GdcParams::completion(),
            (_, fd_geom::sparsify::BeamSelection::Random { .. }) => {
                fd_gdc::GdcParams::fusiondepth_random()
            }
            _ => fd_gdc::GdcParams::fusiondepth_beams(),
        });
    if let Some(dir) = opts.images {
        std::fs::create_dir_all(dir).map_err(|e| TrainError::io(dir, e))?;
    }
    let mut rows = vec![ProtocolRows::new(opts.label)];
    if gdc_params.is_some() {
        rows.push(ProtocolRows::new(&format!("{} + GDC", opts.label)));
    }
    for (i, f) in frames.iter().enumerate() {
        let id = f.to_string();
        let metrics_err = |cause| TrainError::Metrics {
            frame: id.clone(),
            cause,
        };
        let gdc_err = |cause| TrainError::Gdc {
            frame: id.clone(),
            cause,
        };
        let r = (|| -> Result<(), TrainError> {
            let frame = load_eval_frame(raw, f, &data_cfg, &sampler)?;
            let disp = if refined {
                crate::stage2::predict_refined_disparity(&model.nets, &frame, &data_cfg, device)?
            } else {
                predict_disparity(&model.nets, &frame, device)?
            };
            let gt = read_gt(raw, f, gt_source, frame.native_size)?;
            let pred = fd_metrics::depth_from_disparity(&disp, frame.native_size, units)
                .map_err(metrics_err)?;
            let ratio = rows[0]
                .push(&id, &pred, &gt, &frame.lidar_native_m)
                .map_err(metrics_err)?;
            let mut corrected = None;
            if let Some(params) = &gdc_params {
                let lidar = sparse_camera_z(raw, f, &sampler, frame.native_size)?;
                let calib = raw.calibration(f.drive.date())?;
                let cam = calib.camera(f.camera)?;
                let gdc_calib = fd_gdc::GdcCalib::from_matrix(&cam.p_rect).map_err(gdc_err)?;
                let out = match opts.gdc_device {
                    None => fd_gdc::correct(&pred, &lidar, &gdc_calib, params).map_err(gdc_err)?,
                    Some(device) => {
                        let search = fd_gdc_torch::KnnSearch::for_device(device);
                        fd_gdc_torch::correct_on_device(
                            device, &pred, &lidar, &gdc_calib, params, None, &search,
                        )
                        .map_err(|cause| TrainError::DeviceGdc {
                            frame: id.clone(),
                            cause,
                        })?
                        .0
                    }
                };
                rows[1]
                    .push(&id, &out.depth_m, &gt, &frame.lidar_native_m)
                    .map_err(metrics_err)?;
                corrected = Some(out.depth_m);
            }
            if let Some(dir) = opts.images {
                if i < opts.num_images {
                    let rgb = raw.read_image(f)?;
                    fd_kitti::image_io::write_png(&dir.join(format!("{i:06}_rgb.png")), &rgb)?;
                    write_pair(dir, &format!("{i:06}_net"), &pred, &gt, ratio)?;
                    if opts.gt_source == GtSource::SynthNpy {
                        write_colormap_png(
                            &dir.join(format!("{i:06}_gt.png")),
                            &gt,
                            &ColorizeOptions::default(),
                        )?;
                    }
                    if let Some(c) = &corrected {
                        write_pair(dir, &format!("{i:06}_net_gdc"), c, &gt, 1.0)?;
                    }
                }
            }
            Ok(())
        })();
        r.map_err(|cause| TrainError::Evaluate {
            frame: id.clone(),
            cause: Box::new(cause),
        })?;
        progress();
    }
    Ok(rows)
}

/// Depth (metric, as predicted) and error (after the median-GT ratio) images of one frame.
fn write_pair(
    dir: &Path,
    stem: &str,
    pred_m: &DepthMap,
    gt_m: &DepthMap,
    ratio: f32,
) -> Result<(), TrainError> {
    write_colormap_png(
        &dir.join(format!("{stem}_depth.png")),
        pred_m,
        &ColorizeOptions::default(),
    )?;
    let err = colorize_error(&pred_m.scaled(ratio), gt_m, &ErrorMapOptions::default())?;
    fd_kitti::image_io::write_png(&dir.join(format!("{stem}_error.png")), &err)?;
    Ok(())
}
