//! Depth prediction for one frame and the Eigen evaluation of a model over a split, with both
//! protocols side by side: per-image GT median scaling, and metric (the network's own scale, or
//! the scale from the sparse LiDAR points only).

use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use fd_geom::{
    lidar_map, lidar_map_from_sparse, project_velodyne, BeamSampler, DepthKind, DepthMap,
    ImageSize, LidarMapOptions, PdrBuilder, PdrWindow, ProjectionOptions, SparseDepth,
};
use fd_kitti::completion::{CompletionDataset, CompletionFrame};
use fd_kitti::{FrameRef, KittiRaw, RgbImage};
use fd_metrics::{
    completion_metrics, depth_from_disparity, eigen_metrics, CompletionConfig, CompletionMetrics,
    CropRule, EigenConfig, EigenMetrics, MetricsAccumulator, Scaling, SplitSummary,
};
use fd_nn::{FusionNets, Intrinsics, LidarInput, ModelInput, ModelOutput};

use crate::data::DataConfig;
use crate::TrainError;

/// Where the evaluation GT comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum GtSource {
    /// The full velodyne scan projected at native resolution, velodyne-x depth (as
    /// `export_gt_depth.py`).
    #[default]
    Velodyne,
    /// Dense camera-z GT of a synthetic drive: `<drive>/gt/depth_0C/%010d.npy`.
    #[serde(alias = "synth-npy")]
    SynthNpy,
}

/// One frame prepared for inference.
#[derive(Debug)]
pub struct EvalFrame {
    /// RGB `[1,3,H,W]` in [0, 1].
    pub color: Tensor,
    /// PDR `[1,2,H,W]`.
    pub pdr: Tensor,
    /// Sparse LiDAR in metres/100 `[1,1,H,W]`.
    pub lidar_div100: Tensor,
    /// The sparse LiDAR at native resolution in metres (velodyne x), for LiDAR scaling.
    pub lidar_native_m: DepthMap,
    /// Native image size.
    pub native_size: ImageSize,
}

/// Reads and preprocesses `frame` like a training sample without augmentation (`sampler` is
/// not used for a [`LidarInput::FullScan`] configuration).
pub fn load_eval_frame(
    raw: &KittiRaw,
    frame: &FrameRef,
    cfg: &DataConfig,
    sampler: &BeamSampler,
) -> Result<EvalFrame, TrainError> {
    let img = raw.read_image(frame)?;
    let native_size = ImageSize::new(img.width() as usize, img.height() as usize);
    let calib = raw.calibration(frame.drive.date())?;
    let image_from_velo = calib.image_from_velo(frame.camera)?;
    let scan = raw.read_velodyne(&frame.drive, frame.frame)?;
    let sparse = match cfg.lidar_input {
        LidarInput::SampledScan => sampler.sample(&scan.cloud),
        LidarInput::FullScan => scan.cloud,
    };
    let opts = LidarMapOptions {
        net_size: ImageSize::new(cfg.input_hw[1], cfg.input_hw[0]),
        alignment: cfg.lidar_alignment,
        ..LidarMapOptions::default()
    };
    let map = lidar_map(&sparse, &image_from_velo, native_size, &opts, false)?;
    let velo_x = ProjectionOptions {
        depth: DepthKind::VeloX,
        ..ProjectionOptions::default()
    };
    let lidar_native_m =
        project_velodyne(&sparse, &image_from_velo, native_size, &velo_x).to_depth_map();
    eval_frame_from(&img, &map, lidar_native_m, cfg)
}

/// The network inputs of a native RGB and its network-size LiDAR map (metres).
fn eval_frame_from(
    img: &RgbImage,
    map: &SparseDepth,
    lidar_native_m: DepthMap,
    cfg: &DataConfig,
) -> Result<EvalFrame, TrainError> {
    let [h, w] = cfg.input_hw;
    let native_size = ImageSize::new(img.width() as usize, img.height() as usize);
    let filter = cfg.resize.filter();
    let small = image::imageops::resize(img, w as u32, h as u32, filter);
    let n = h * w;
    let mut chw = vec![0f32; 3 * n];
    for (i, p) in small.pixels().enumerate() {
        for c in 0..3 {
            chw[c * n + i] = f32::from(p[c]) / 255.0;
        }
    }
    let net_size = ImageSize::new(w, h);
    let div100 = map.to_depth_map_div100();
    let window = cfg
        .pdr_window
        .unwrap_or_else(|| PdrWindow::official_for(net_size));
    let pdr = PdrBuilder::new(cfg.pdr_mode, window)?.build(&div100);
    let mut pdr_planes = pdr.depth_div100.into_vec();
    pdr_planes.extend_from_slice(pdr.confidence.as_slice());
    let (h, w) = (h as i64, w as i64);
    Ok(EvalFrame {
        color: Tensor::from_slice(&chw).view([1, 3, h, w]),
        pdr: Tensor::from_slice(&pdr_planes).view([1, 2, h, w]),
        lidar_div100: Tensor::from_slice(div100.as_slice()).view([1, 1, h, w]),
        lidar_native_m,
        native_size,
    })
}

/// A depth-completion frame prepared like [`load_eval_frame`]: its RGB, its `velodyne_raw`
/// map (the full scan; also the native LiDAR for LiDAR scaling) and ground truth, cut to `crop`
/// (cropped-set frames must already be that size). Returns the frame and its GT.
pub fn load_completion_frame(
    ds: &CompletionDataset,
    frame: &CompletionFrame,
    crop: ImageSize,
    cfg: &DataConfig,
) -> Result<(EvalFrame, DepthMap), TrainError> {
    let sample = ds.read_sample(frame, Some(crop))?;
    let gt = sample.gt_m.ok_or_else(|| TrainError::NoGroundTruth {
        frame: frame.to_string(),
    })?;
    let map = lidar_map_from_sparse(
        &SparseDepth::from_depth_map(&sample.sparse_m),
        ImageSize::new(cfg.input_hw[1], cfg.input_hw[0]),
        cfg.lidar_alignment,
        false,
    )?;
    let frame = eval_frame_from(&sample.image, &map, sample.sparse_m, cfg)?;
    Ok((frame, gt))
}

/// The scale-0 scaled disparity (1/network depth, `disp_to_depth`'s first output) of the
/// stage-1 DepthNet for `frame`, at the network resolution; eval-mode BatchNorm.
pub fn predict_disparity(
    nets: &FusionNets,
    frame: &EvalFrame,
    device: Device,
) -> Result<DepthMap, TrainError> {
    model_disparity(nets, frame, ModelOutput::Stage1, Intrinsics::KITTI, device)
}

/// The scaled disparity `output` gives for `frame` at the network resolution
/// ([`FusionNets::predict`]; `intrinsics` back-project the refine maps).
pub fn model_disparity(
    nets: &FusionNets,
    frame: &EvalFrame,
    output: ModelOutput,
    intrinsics: Intrinsics,
    device: Device,
) -> Result<DepthMap, TrainError> {
    let disp = nets.predict(
        &ModelInput {
            color: &frame.color.to_device(device),
            pdr: &frame.pdr.to_device(device),
            lidar_div100: &frame.lidar_div100.to_device(device),
            intrinsics,
        },
        output,
    )?;
    let s = disp.size();
    let size = ImageSize::new(s[3] as usize, s[2] as usize);
    let data: Vec<f32> = Vec::try_from(
        disp.to_device(Device::Cpu)
            .to_kind(Kind::Float)
            .flatten(0, -1),
    )?;
    Ok(DepthMap::from_vec(size, data)?)
}

/// Reads the GT of `frame`.
pub fn read_gt(
    raw: &KittiRaw,
    frame: &FrameRef,
    source: GtSource,
    native: ImageSize,
) -> Result<DepthMap, TrainError> {
    match source {
        GtSource::Velodyne => {
            let calib = raw.calibration(frame.drive.date())?;
            let m = calib.image_from_velo(frame.camera)?;
            let scan = raw.read_velodyne(&frame.drive, frame.frame)?;
            let opts = ProjectionOptions {
                depth: DepthKind::VeloX,
                ..ProjectionOptions::default()
            };
            Ok(project_velodyne(&scan.cloud, &m, native, &opts).to_depth_map())
        }
        GtSource::SynthNpy => {
            let path = raw
                .drive_dir(&frame.drive)
                .join("gt")
                .join(format!("depth_{:02}", frame.camera.index()))
                .join(format!("{:010}.npy", frame.frame));
            Ok(fd_kitti::depth_io::read_depth_npy(&path)?)
        }
    }
}

/// The evaluation protocols reported side by side.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    /// Per-image median(GT)/median(pred) (the official default).
    #[serde(alias = "median-gt")]
    MedianGt,
    /// No GT scaling: network depth × metres-per-unit (26 for the official LiDAR term).
    Metric,
    /// Scale from the sparse LiDAR points of the frame only.
    #[serde(alias = "median-lidar")]
    MedianLidar,
}

/// Mean metrics per protocol.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EvalSummary {
    /// `(protocol, summary)`.
    pub protocols: Vec<(Protocol, SplitSummary<EigenMetrics>)>,
    /// Depth-completion metrics per protocol (completion validation only).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub completion: Vec<(Protocol, SplitSummary<CompletionMetrics>)>,
}

impl EvalSummary {
    /// The summary of `p`.
    pub fn get(&self, p: Protocol) -> Option<&SplitSummary<EigenMetrics>> {
        self.protocols.iter().find(|(q, _)| *q == p).map(|(_, s)| s)
    }
}

/// Evaluates `nets` on `frames` under the three protocols. `metres_per_unit` converts network
/// depth to metres for the metric protocol (26 after official stage 1, 1 for the metric loss).
pub fn evaluate(
    nets: &FusionNets,
    raw: &KittiRaw,
    frames: &[FrameRef],
    data: &DataConfig,
    gt: GtSource,
    metres_per_unit: f64,
    device: Device,
) -> Result<EvalSummary, TrainError> {
    evaluate_with(
        &|frame| predict_disparity(nets, frame, device),
        raw,
        frames,
        data,
        gt,
        metres_per_unit,
    )
}

/// [`evaluate`] with any predictor of the scaled disparity (1/depth in the predictor's units,
/// network resolution), e.g. a stage-2 RefineNet.
pub fn evaluate_with(
    predict: &dyn Fn(&EvalFrame) -> Result<DepthMap, TrainError>,
    raw: &KittiRaw,
    frames: &[FrameRef],
    data: &DataConfig,
    gt: GtSource,
    metres_per_unit: f64,
) -> Result<EvalSummary, TrainError> {
    let sampler = BeamSampler::new(data.beams.clone())?;
    let protocols = protocol_scalings(metres_per_unit);
    let mut accs: Vec<MetricsAccumulator<EigenMetrics>> = protocols
        .iter()
        .map(|_| MetricsAccumulator::new())
        .collect();
    for f in frames {
        let frame = load_eval_frame(raw, f, data, &sampler)?;
        let disp = predict(&frame)?;
        let gt_m = read_gt(raw, f, gt, frame.native_size)?;
        let id = format!("{} {} {:?}", f.drive.folder(), f.frame, f.camera);
        let err = |cause: fd_metrics::MetricsError| TrainError::Metrics {
            frame: id.clone(),
            cause,
        };
        // The official path (cv2-bilinear disparity to the GT size, then 1/x), once per frame.
        let depth = depth_from_disparity(&disp, gt_m.size(), 1.0).map_err(err)?;
        for ((_, scaling), acc) in protocols.iter().zip(accs.iter_mut()) {
            let cfg = EigenConfig {
                scaling: *scaling,
                ..EigenConfig::default()
            };
            let ev =
                eigen_metrics(&depth, &gt_m, Some(&frame.lidar_native_m), &cfg).map_err(err)?;
            acc.push(id.clone(), ev);
        }
    }
    Ok(EvalSummary {
        protocols: summaries(&protocols, &accs),
        completion: Vec::new(),
    })
}

/// The mean of each protocol's accumulator.
fn summaries<M: fd_metrics::MetricSet>(
    protocols: &[(Protocol, Scaling)],
    accs: &[MetricsAccumulator<M>],
) -> Vec<(Protocol, SplitSummary<M>)> {
    protocols
        .iter()
        .zip(accs)
        .filter_map(|((p, _), acc)| acc.summary().map(|s| (*p, s)))
        .collect()
}

/// The three protocols of [`evaluate_with`] and their Eigen scaling.
fn protocol_scalings(metres_per_unit: f64) -> [(Protocol, Scaling); 3] {
    [
        (Protocol::MedianGt, Scaling::MedianGt),
        (Protocol::Metric, Scaling::Fixed(metres_per_unit as f32)),
        (Protocol::MedianLidar, Scaling::MedianLidar),
    ]
}

/// Validation on depth-completion frames (e.g. the val selection), cut to `crop`: the Eigen
/// metrics over every GT pixel (no Garg crop: the frames are already the benchmark's crop) and
/// the completion metrics (RMSE/MAE mm, iRMSE/iMAE 1/km), for the three protocols. The
/// completion metrics of the median-GT protocol are the official script's (its own median over
/// `gt > 0.1`); the other two apply the Eigen evaluation's ratio (metres per unit, or
/// median(LiDAR)/median(prediction)) without further scaling.
pub fn evaluate_completion_with(
    predict: &dyn Fn(&EvalFrame) -> Result<DepthMap, TrainError>,
    ds: &CompletionDataset,
    frames: &[CompletionFrame],
    crop: ImageSize,
    data: &DataConfig,
    metres_per_unit: f64,
) -> Result<EvalSummary, TrainError> {
    let protocols = protocol_scalings(metres_per_unit);
    let mut eigen: Vec<MetricsAccumulator<EigenMetrics>> = protocols
        .iter()
        .map(|_| MetricsAccumulator::new())
        .collect();
    let mut completion: Vec<MetricsAccumulator<CompletionMetrics>> = protocols
        .iter()
        .map(|_| MetricsAccumulator::new())
        .collect();
    for f in frames {
        let (frame, gt_m) = load_completion_frame(ds, f, crop, data)?;
        let disp = predict(&frame)?;
        let id = f.to_string();
        let err = |cause: fd_metrics::MetricsError| TrainError::Metrics {
            frame: id.clone(),
            cause,
        };
        let depth = depth_from_disparity(&disp, gt_m.size(), 1.0).map_err(err)?;
        for (i, (p, scaling)) in protocols.iter().enumerate() {
            let cfg = EigenConfig {
                scaling: *scaling,
                crop: CropRule::None,
                ..EigenConfig::default()
            };
            let ev =
                eigen_metrics(&depth, &gt_m, Some(&frame.lidar_native_m), &cfg).map_err(err)?;
            let (pred, median_scaling) = match p {
                Protocol::MedianGt => (depth.clone(), true),
                _ => (depth.scaled(ev.ratio), false),
            };
            let cfg = CompletionConfig {
                median_scaling,
                ..CompletionConfig::default()
            };
            completion[i].push(
                id.clone(),
                completion_metrics(&pred, &gt_m, &cfg).map_err(err)?,
            );
            eigen[i].push(id.clone(), ev);
        }
    }
    Ok(EvalSummary {
        protocols: summaries(&protocols, &eigen),
        completion: summaries(&protocols, &completion),
    })
}
