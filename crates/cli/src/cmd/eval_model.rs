//! `fusiondepth eval --model`: a trained model over a split, the Eigen metrics under every
//! protocol side by side (per-image GT median scaling as in the paper's tables; metric, the
//! network's own scale; scale from the sparse LiDAR points only), optionally after GDC, with
//! depth and error images of the first frames. With `--completion-root`: the model over a
//! depth-completion val selection, scored with the completion metrics ([`run_completion`]).

use crate::args::{EvalArgs, GtSourceArg};
use anyhow::{Context, Result};
use fd_geom::projection::{project_velodyne, DepthKind, ProjectionOptions};
use fd_geom::{BeamSampler, DepthMap};
use fd_kitti::colormap::{colorize_error, write_colormap_png, ColorizeOptions, ErrorMapOptions};
use fd_kitti::{FrameRef, KittiRaw};
use fd_metrics::{
    eigen_metrics, format_table, EigenConfig, EigenMetrics, MetricsAccumulator, Scaling, TableStyle,
};
use fd_nn::{CheckpointMeta, FusionModel};
use fd_train::data::DataConfig;
use fd_train::eval::{load_eval_frame, predict_disparity, read_gt};
use std::ops::ControlFlow;
use std::path::Path;

/// The data pipeline settings a checkpoint was trained with (no augmentation).
pub(crate) fn data_config_for(meta: &CheckpointMeta) -> DataConfig {
    fd_train::stage2::teacher::data_config_for(meta, &DataConfig::default())
}

/// Loads a checkpoint folder (ours or official) for inference.
pub(crate) fn load_model(dir: &Path, device: &str) -> Result<(FusionModel, CheckpointMeta)> {
    let device = fd_nn::parse_device(device)?;
    FusionModel::load_any(dir, device).with_context(|| format!("loading model {}", dir.display()))
}

/// Whether the model's depth comes from its RefineNet (a stage-2 checkpoint, depth in metres),
/// and metres per network depth unit.
pub(crate) fn depth_units(model: &FusionModel, meta: &CheckpointMeta) -> (bool, f32) {
    let refined = meta.stage == fd_nn::checkpoint::Stage::Stage2 && model.nets.refine.is_some();
    if refined {
        (true, 1.0)
    } else {
        (false, meta.preprocessing.metres_per_unit as f32)
    }
}

/// Per-estimator accumulators under the three protocols.
pub(crate) struct ProtocolRows {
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
    ) -> Result<f32> {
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
pub(crate) fn protocol_table(rows: &[ProtocolRows]) -> String {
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
) -> Result<DepthMap> {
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
pub(crate) struct ModelEvalOptions<'a> {
    /// Row label of the network.
    pub label: &'a str,
    /// GT of the evaluation.
    pub gt_source: GtSourceArg,
    /// Also evaluate after GDC.
    pub gdc: bool,
    /// Folder for depth/error images of the first `num_images` frames.
    pub images: Option<&'a Path>,
    /// How many frames get images.
    pub num_images: usize,
}

/// Evaluates `model` on `frames` under the three protocols (and after GDC when asked).
pub(crate) fn evaluate_model(
    model: &FusionModel,
    meta: &CheckpointMeta,
    device: tch::Device,
    raw: &KittiRaw,
    frames: &[FrameRef],
    opts: &ModelEvalOptions,
) -> Result<Vec<ProtocolRows>> {
    let data_cfg = data_config_for(meta);
    let (refined, units) = depth_units(model, meta);
    let sampler = BeamSampler::new(data_cfg.beams.clone())?;
    let gt_source = super::train::gt_source(opts.gt_source);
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
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut rows = vec![ProtocolRows::new(opts.label)];
    if gdc_params.is_some() {
        rows.push(ProtocolRows::new(&format!("{} + GDC", opts.label)));
    }
    let pb = crate::progress::bar(frames.len() as u64, "frames");
    for (i, f) in frames.iter().enumerate() {
        let id = super::frame_label(f);
        let r = (|| -> Result<()> {
            let frame = load_eval_frame(raw, f, &data_cfg, &sampler)?;
            let disp = if refined {
                fd_train::stage2::predict_refined_disparity(&model.nets, &frame, &data_cfg, device)?
            } else {
                predict_disparity(&model.nets, &frame, device)?
            };
            let gt = read_gt(raw, f, gt_source, frame.native_size)?;
            let pred = fd_metrics::depth_from_disparity(&disp, frame.native_size, units)?;
            let ratio = rows[0].push(&id, &pred, &gt, &frame.lidar_native_m)?;
            let mut corrected = None;
            if let Some(params) = &gdc_params {
                let lidar = sparse_camera_z(raw, f, &sampler, frame.native_size)?;
                let calib = raw.calibration(f.drive.date())?;
                let cam = calib.camera(f.camera)?;
                let gdc_calib = fd_gdc::GdcCalib::from_matrix(&cam.p_rect)?;
                let out = fd_gdc::correct(&pred, &lidar, &gdc_calib, params)?;
                rows[1].push(&id, &out.depth_m, &gt, &frame.lidar_native_m)?;
                corrected = Some(out.depth_m);
            }
            if let Some(dir) = opts.images {
                if i < opts.num_images {
                    let rgb = raw.read_image(f)?;
                    fd_kitti::image_io::write_png(&dir.join(format!("{i:06}_rgb.png")), &rgb)?;
                    write_pair(dir, &format!("{i:06}_net"), &pred, &gt, ratio)?;
                    if opts.gt_source == GtSourceArg::Synth {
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
        r.with_context(|| format!("evaluating frame {id}"))?;
        pb.inc(1);
    }
    pb.finish_and_clear();
    Ok(rows)
}

/// Runs the model evaluation.
pub fn run(args: &EvalArgs) -> Result<()> {
    let (Some(model_dir), Some(data), Some(split_path)) = (&args.model, &args.data, &args.split)
    else {
        anyhow::bail!("--model needs --data and --split");
    };
    anyhow::ensure!(
        data.is_dir(),
        "data root {} is not a folder",
        data.display()
    );
    if args.threads > 0 {
        tch::set_num_threads(args.threads as i32);
    }
    let (model, meta) = load_model(model_dir, &args.device)?;
    let device = fd_nn::parse_device(&args.device)?;
    let (_, units) = depth_units(&model, &meta);
    let raw = KittiRaw::new(data);
    let split = fd_kitti::split::read_split(split_path)?;
    let frames: Vec<FrameRef> = split.frames().cloned().collect();
    anyhow::ensure!(
        !frames.is_empty(),
        "{}: split has no frames",
        split_path.display()
    );
    let rows = evaluate_model(
        &model,
        &meta,
        device,
        &raw,
        &frames,
        &ModelEvalOptions {
            label: "network",
            gt_source: args.gt_source,
            gdc: args.gdc,
            images: args.images.as_deref(),
            num_images: args.num_images,
        },
    )?;
    let mut table = format!(
        "{} on {} frames of {} (GT: {:?}; Garg crop, 1e-3..80 m; {} m per network unit)\n\n",
        model_dir.display(),
        frames.len(),
        split_path.display(),
        args.gt_source,
        units
    );
    table.push_str(&protocol_table(&rows));
    println!("{table}");
    if let Some(path) = &args.json {
        let json = serde_json::json!({
            "model": model_dir.display().to_string(),
            "split": split_path.display().to_string(),
            "metres_per_unit": units,
            "rows": rows.iter().map(ProtocolRows::to_json).collect::<Vec<_>>(),
        });
        let text = serde_json::to_string_pretty(&json)?;
        fd_kitti::atomic::write_bytes_atomic(path, text.as_bytes())?;
    }
    Ok(())
}

/// Depth (metric, as predicted) and error (after the median-GT ratio) images of one frame.
fn write_pair(
    dir: &Path,
    stem: &str,
    pred_m: &DepthMap,
    gt_m: &DepthMap,
    ratio: f32,
) -> Result<()> {
    write_colormap_png(
        &dir.join(format!("{stem}_depth.png")),
        pred_m,
        &ColorizeOptions::default(),
    )?;
    let err = colorize_error(&pred_m.scaled(ratio), gt_m, &ErrorMapOptions::default())?;
    fd_kitti::image_io::write_png(&dir.join(format!("{stem}_error.png")), &err)?;
    Ok(())
}

/// `eval --model --completion-root`: the model over the val selection in memory (the loader
/// thread reads and preprocesses the next frame while the network runs), scored like
/// `eval --completion-root --pred` scores files.
pub fn run_completion(args: &EvalArgs, root: &Path) -> Result<()> {
    use fd_infer::{
        run_stream_to, BeamMode, FrameReport, FrameSource, Predictor, PredictorOptions,
        StreamOptions,
    };
    let Some(model_dir) = &args.model else {
        anyhow::bail!("--completion-root without --pred needs --model");
    };
    let (dataset, frames) = super::eval::val_selection(root)?;
    let mut eval = super::eval::CompletionEval::new(args)?;
    if args.threads > 0 {
        tch::set_num_threads(args.threads as i32);
    }
    let predictor = Predictor::load(
        model_dir,
        PredictorOptions {
            device: fd_nn::parse_device(&args.device)?,
            beams: BeamMode::AsIs,
            gdc: args.gdc.then(fd_gdc::GdcParams::completion),
            ..PredictorOptions::default()
        },
    )?;
    super::infer::warn_if_sampled(&predictor);
    let by_name: std::collections::HashMap<String, &fd_kitti::completion::CompletionFrame> = frames
        .iter()
        .map(|f| (fd_infer::completion_frame_name(f), f))
        .collect();
    let pb = crate::progress::bar(frames.len() as u64, "frames");
    let mut failure: Option<anyhow::Error> = None;
    let mut progress = |r: &FrameReport| {
        let scored = (|| -> Result<()> {
            let frame = by_name
                .get(r.name)
                .ok_or_else(|| anyhow::anyhow!("{}: not a val-selection frame", r.name))?;
            let (pred, _) = r.outcome.map_err(|e| anyhow::anyhow!("{e}"))?;
            let gt = dataset.read_gt(frame)?;
            eval.push(frame, &pred.depth_m, &gt, &format!("prediction of {frame}"))
        })();
        pb.inc(1);
        match scored {
            Ok(()) => ControlFlow::Continue(()),
            Err(e) => {
                failure = Some(e.context(format!("evaluating frame {}", r.name)));
                ControlFlow::Break(())
            }
        }
    };
    let summary = run_stream_to(
        &predictor,
        FrameSource::completion(&dataset, &frames),
        None,
        &StreamOptions::default(),
        &mut progress,
    );
    pb.finish_and_clear();
    let summary = summary?;
    if let Some(e) = failure {
        return Err(e);
    }
    println!(
        "{} on the {} val-selection frames of {}{} ({:.2} frames/s)\n",
        model_dir.display(),
        frames.len(),
        root.display(),
        if args.gdc { ", after GDC" } else { "" },
        summary.succeeded as f64 / summary.wall.as_secs_f64().max(1e-9)
    );
    eval.finish(args.json.as_deref())
}
