//! Prediction files against GT files of the same names: the official Eigen protocol (Garg crop,
//! per-image median scaling by default) or the completion metrics.

use std::path::{Path, PathBuf};

use fd_geom::{DepthMap, ImageSize};
use fd_metrics::{
    completion_metrics, eigen_metrics, CompletionConfig, CompletionMetrics, EigenConfig,
    EigenMetrics, MetricsAccumulator, Scaling,
};

use crate::report::{create_image_dir, report, write_images, Report};
use crate::EvalError;

/// What the prediction files hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PredKind {
    /// Depth in metres (or network units, with a scale).
    #[default]
    Depth,
    /// Disparity = 1/depth (resized to the GT size as a disparity, as the official script does).
    Disparity,
}

/// The metric set of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Protocol {
    /// The seven Eigen metrics.
    Eigen(EigenConfig),
    /// The depth-completion metrics (mm, 1/km).
    Completion(CompletionConfig),
}

/// Settings of [`evaluate_folders`].
#[derive(Debug, Clone)]
pub struct FileEvalOptions {
    /// Metric set and its crop/scaling.
    pub protocol: Protocol,
    /// What the prediction files hold.
    pub pred_kind: PredKind,
    /// Factor applied to the predicted depth (metres per unit).
    pub pred_scale: f32,
    /// Folder of sparse LiDAR maps of the same names, for [`Scaling::MedianLidar`].
    pub lidar_dir: Option<PathBuf>,
    /// Folder for the colour images of the first `num_images` frames.
    pub images: Option<PathBuf>,
    /// How many frames get images.
    pub num_images: usize,
}

/// The depth/prediction files of a folder: `<stem>.npy` or `<stem>.png`, sorted by stem;
/// colour images (`*_color.png`, `*_pdr.png`, ...) are skipped.
pub fn depth_files(dir: &Path) -> Result<Vec<(String, PathBuf)>, EvalError> {
    let rd = std::fs::read_dir(dir).map_err(|e| EvalError::io(dir, e))?;
    let mut out = Vec::new();
    for entry in rd {
        let path = entry.map_err(|e| EvalError::io(dir, e))?.path();
        let (Some(stem), Some(ext)) = (
            path.file_stem().and_then(|s| s.to_str()),
            path.extension().and_then(|s| s.to_str()),
        ) else {
            continue;
        };
        if (ext == "npy" || ext == "png") && !stem.contains('_') && !stem.starts_with('.') {
            out.push((stem.to_string(), path.clone()));
        }
    }
    out.sort();
    Ok(out)
}

/// The file for `stem` in `dir` (`.npy` preferred over `.png`).
pub fn find(dir: &Path, stem: &str) -> Result<PathBuf, EvalError> {
    for ext in ["npy", "png"] {
        let p = dir.join(format!("{stem}.{ext}"));
        if p.is_file() {
            return Ok(p);
        }
    }
    Err(EvalError::MissingPrediction {
        dir: dir.to_owned(),
        stem: stem.to_owned(),
    })
}

/// Largest relative difference between a prediction's and the GT's aspect ratio that is
/// resized without a warning: KITTI's 1242×375 and the network's 640×192 differ by 0.6 %.
const ASPECT_WARN_REL: f64 = 0.02;

/// A prediction as metric depth at the GT size, and a warning when its aspect ratio differs
/// from the GT's by more than 2 % (it is resized anyway). Disparities are resized as
/// disparities (cv2 bilinear) and inverted, as the official script does; depths at another size
/// are resized the same way through their inverse. Non-finite values are an error (they would
/// otherwise read as "no prediction" and be clamped to the minimum depth).
pub fn prediction_at(
    pred: DepthMap,
    kind: PredKind,
    scale: f32,
    gt: &DepthMap,
    path: &Path,
) -> Result<(DepthMap, Option<String>), EvalError> {
    let total = pred.as_slice().len();
    let count = pred.as_slice().iter().filter(|v| !v.is_finite()).count();
    if count > 0 {
        return Err(EvalError::NonFinite {
            path: path.to_owned(),
            count,
            total,
        });
    }
    let aspect = |s: ImageSize| s.width as f64 / s.height as f64;
    let (pred_aspect, gt_aspect) = (aspect(pred.size()), aspect(gt.size()));
    let warning = ((pred_aspect / gt_aspect - 1.0).abs() > ASPECT_WARN_REL).then(|| {
        format!(
            "{}: the prediction is {}x{} (aspect {pred_aspect:.3}) but the GT is {}x{} (aspect {gt_aspect:.3}); resizing it anyway",
            path.display(),
            pred.size().width,
            pred.size().height,
            gt.size().width,
            gt.size().height
        )
    });
    let disp = match kind {
        PredKind::Disparity => pred,
        PredKind::Depth if pred.size() == gt.size() => return Ok((pred.scaled(scale), warning)),
        PredKind::Depth => {
            let inv: Vec<f32> = pred
                .as_slice()
                .iter()
                .map(|&d| if d > 0.0 { 1.0 / d } else { 0.0 })
                .collect();
            DepthMap::from_vec(pred.size(), inv).map_err(|cause| EvalError::Image {
                what: path.display().to_string(),
                cause,
            })?
        }
    };
    let depth = fd_metrics::depth_from_disparity(&disp, gt.size(), scale).map_err(|cause| {
        EvalError::Metrics {
            what: format!("resizing prediction {}", path.display()),
            cause,
        }
    })?;
    Ok((depth, warning))
}

/// Scores every GT file of `gt_dir` against the prediction of the same stem in `pred_dir`;
/// `progress` is called after each image.
pub fn evaluate_folders(
    gt_dir: &Path,
    pred_dir: &Path,
    opts: &FileEvalOptions,
    progress: &mut dyn FnMut(),
) -> Result<Report, EvalError> {
    let gts = depth_files(gt_dir)?;
    if gts.is_empty() {
        return Err(EvalError::NoFiles {
            dir: gt_dir.to_owned(),
            what: "GT",
        });
    }
    let lidar_dir = match opts.protocol {
        Protocol::Eigen(cfg) if cfg.scaling == Scaling::MedianLidar => Some(
            opts.lidar_dir
                .as_deref()
                .ok_or_else(|| EvalError::Options("--scaling lidar needs --lidar DIR".into()))?,
        ),
        _ => None,
    };
    create_image_dir(opts.images.as_deref())?;
    let mut eigen_acc = MetricsAccumulator::<EigenMetrics>::new();
    let mut completion_acc = MetricsAccumulator::<CompletionMetrics>::new();
    let mut warnings = Vec::new();
    for (i, (stem, gt_path)) in gts.iter().enumerate() {
        let gt = fd_kitti::depth_io::read_depth(gt_path)?;
        let pred_path = find(pred_dir, stem)?;
        let pred = fd_kitti::depth_io::read_depth(&pred_path)?;
        let (pred, warning) =
            prediction_at(pred, opts.pred_kind, opts.pred_scale, &gt, &pred_path)?;
        warnings.extend(warning);
        let lidar = match lidar_dir {
            Some(dir) => Some(fd_kitti::depth_io::read_depth(&find(dir, stem)?)?),
            None => None,
        };
        let metrics_err = |cause| EvalError::Metrics {
            what: format!("{} against {}", pred_path.display(), gt_path.display()),
            cause,
        };
        let ratio = match &opts.protocol {
            Protocol::Completion(cfg) => {
                let e = completion_metrics(&pred, &gt, cfg).map_err(metrics_err)?;
                completion_acc.push(stem.clone(), e);
                e.ratio
            }
            Protocol::Eigen(cfg) => {
                let e = eigen_metrics(&pred, &gt, lidar.as_ref(), cfg).map_err(metrics_err)?;
                eigen_acc.push(stem.clone(), e);
                e.ratio
            }
        };
        if let Some(dir) = &opts.images {
            if i < opts.num_images {
                write_images(dir, stem, &pred.scaled(ratio), &gt)?;
            }
        }
        progress();
    }
    let mut out = match opts.protocol {
        Protocol::Completion(cfg) => report(&completion_acc, cfg, "completion")?,
        Protocol::Eigen(cfg) => report(&eigen_acc, cfg, "eigen")?,
    };
    out.warnings = warnings;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use fd_kitti::depth_io::write_depth_npy;

    fn ramp(size: ImageSize, scale: f32) -> DepthMap {
        let v = (0..size.area())
            .map(|i| scale * (2.0 + (i % 89) as f32 * 0.5))
            .collect();
        DepthMap::from_vec(size, v).unwrap()
    }

    fn folders(pred_scale: f32) -> (tempfile::TempDir, PathBuf, PathBuf) {
        let tmp = tempfile::tempdir().unwrap();
        let (gt, pred) = (tmp.path().join("gt"), tmp.path().join("pred"));
        std::fs::create_dir_all(&gt).unwrap();
        std::fs::create_dir_all(&pred).unwrap();
        let size = ImageSize::new(64, 40);
        for i in 0..3 {
            write_depth_npy(&gt.join(format!("{i:06}.npy")), &ramp(size, 1.0)).unwrap();
            write_depth_npy(&pred.join(format!("{i:06}.npy")), &ramp(size, pred_scale)).unwrap();
        }
        (tmp, gt, pred)
    }

    fn eigen(scaling: Scaling) -> FileEvalOptions {
        FileEvalOptions {
            protocol: Protocol::Eigen(EigenConfig {
                scaling,
                crop: fd_metrics::CropRule::None,
                ..EigenConfig::default()
            }),
            pred_kind: PredKind::Depth,
            pred_scale: 1.0,
            lidar_dir: None,
            images: None,
            num_images: 0,
        }
    }

    fn abs_rel(report: &Report) -> f64 {
        let json: serde_json::Value = serde_json::from_str(&report.json).unwrap();
        json["summary"]["mean"]["abs_rel"].as_f64().unwrap()
    }

    #[test]
    fn a_half_depth_prediction_is_half_wrong_unless_median_scaled() {
        let (_tmp, gt, pred) = folders(0.5);
        let mut calls = 0;
        let metric =
            evaluate_folders(&gt, &pred, &eigen(Scaling::None), &mut || calls += 1).unwrap();
        assert_eq!(calls, 3);
        assert!((abs_rel(&metric) - 0.5).abs() < 1e-4, "{}", metric.json);
        let median = evaluate_folders(&gt, &pred, &eigen(Scaling::MedianGt), &mut || ()).unwrap();
        assert!(abs_rel(&median) < 1e-5, "{}", median.json);
        assert!(median.table.contains("3 images"), "{}", median.table);
        // The same folders read as disparities (1/depth), ×0.5 back to the GT.
        let opts = FileEvalOptions {
            pred_kind: PredKind::Disparity,
            ..eigen(Scaling::None)
        };
        let (_tmp2, gt2, disp) = folders(1.0);
        for i in 0..3 {
            let p = disp.join(format!("{i:06}.npy"));
            let d = fd_kitti::depth_io::read_depth(&p).unwrap();
            let inv = DepthMap::from_vec(d.size(), d.as_slice().iter().map(|v| 1.0 / v).collect());
            write_depth_npy(&p, &inv.unwrap()).unwrap();
        }
        let r = evaluate_folders(&gt2, &disp, &opts, &mut || ()).unwrap();
        assert!(abs_rel(&r) < 1e-6, "{}", r.json);
    }

    #[test]
    fn bad_predictions_are_errors_naming_the_file() {
        let (_tmp, gt, pred) = folders(1.0);
        let first = pred.join("000001.npy");
        let mut nan = fd_kitti::depth_io::read_depth(&first).unwrap();
        nan.as_mut_slice()[7] = f32::NAN;
        write_depth_npy(&first, &nan).unwrap();
        let e = evaluate_folders(&gt, &pred, &eigen(Scaling::None), &mut || ()).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("000001.npy") && msg.contains("1 of 2560"),
            "{msg}"
        );

        std::fs::remove_file(&first).unwrap();
        let e = evaluate_folders(&gt, &pred, &eigen(Scaling::None), &mut || ()).unwrap_err();
        assert!(matches!(e, EvalError::MissingPrediction { ref stem, .. } if stem == "000001"));

        let e = evaluate_folders(&gt, &pred, &eigen(Scaling::MedianLidar), &mut || ());
        assert!(matches!(e, Err(EvalError::Options(_))));
        let empty = _tmp.path().join("empty");
        std::fs::create_dir_all(&empty).unwrap();
        let e = evaluate_folders(&empty, &pred, &eigen(Scaling::None), &mut || ());
        assert!(matches!(e, Err(EvalError::NoFiles { what: "GT", .. })));
    }

    #[test]
    fn another_aspect_ratio_is_resized_with_a_warning() {
        let gt = ramp(ImageSize::new(64, 40), 1.0);
        let square = DepthMap::from_vec(ImageSize::new(10, 10), vec![5.0; 100]).unwrap();
        let (depth, warning) =
            prediction_at(square, PredKind::Depth, 1.0, &gt, Path::new("p/7.npy")).unwrap();
        assert_eq!(depth.size(), gt.size());
        assert!(depth.as_slice().iter().all(|&v| (v - 5.0).abs() < 1e-5));
        let w = warning.expect("a warning");
        assert!(w.contains("p/7.npy") && w.contains("10x10"), "{w}");
        let same = ramp(ImageSize::new(32, 20), 1.0);
        let (_, none) = prediction_at(same, PredKind::Depth, 1.0, &gt, Path::new("q")).unwrap();
        assert!(none.is_none());
    }
}
