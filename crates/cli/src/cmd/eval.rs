//! `fusiondepth eval`: metrics of predicted depth files against GT files (same names), with the
//! official Eigen protocol (Garg crop, per-image median scaling by default) or the completion
//! metrics, and colour images of the first few frames.

use crate::args::{CropArg, EvalArgs, PredKind, ScalingArg};
use anyhow::{Context, Result};
use fd_geom::DepthMap;
use fd_kitti::colormap::{colorize_error, write_colormap_png, ColorizeOptions, ErrorMapOptions};
use fd_kitti::completion::{
    submission_file_name, CompletionDataset, CompletionFrame, CompletionSet,
};
use fd_metrics::{
    completion_metrics, eigen_metrics, format_table, CompletionConfig, CompletionMetrics, CropRule,
    EigenConfig, EigenMetrics, EvalReport, MetricSet, MetricsAccumulator, Scaling, TableStyle,
};
use std::path::{Path, PathBuf};

/// The depth/prediction files of a folder: `<stem>.npy` or `<stem>.png`, sorted by stem;
/// colour images (`*_color.png`, `*_pdr.png`, ...) are skipped.
pub(crate) fn depth_files(dir: &Path) -> Result<Vec<(String, PathBuf)>> {
    let rd = std::fs::read_dir(dir).with_context(|| format!("reading folder {}", dir.display()))?;
    let mut out = Vec::new();
    for entry in rd {
        let path = entry
            .with_context(|| format!("reading folder {}", dir.display()))?
            .path();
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
pub(crate) fn find(dir: &Path, stem: &str) -> Result<PathBuf> {
    for ext in ["npy", "png"] {
        let p = dir.join(format!("{stem}.{ext}"));
        if p.is_file() {
            return Ok(p);
        }
    }
    anyhow::bail!(
        "{}: no prediction `{stem}.npy` or `{stem}.png` for GT `{stem}`",
        dir.display()
    )
}

/// Largest relative difference between a prediction's and the GT's aspect ratio that is
/// resized without a warning: KITTI's 1242×375 and the network's 640×192 differ by 0.6 %.
const ASPECT_WARN_REL: f64 = 0.02;

/// A prediction as metric depth at the GT size. Disparities are resized as disparities
/// (cv2 bilinear) and inverted, as the official script does; depths at another size are
/// resized the same way through their inverse. Non-finite values are an error (they would
/// otherwise read as "no prediction" and be clamped to the minimum depth); a prediction whose
/// aspect ratio differs from the GT's by more than 2 % is resized with a warning naming `path`.
pub(crate) fn prediction_at(
    pred: DepthMap,
    kind: PredKind,
    scale: f32,
    gt: &DepthMap,
    path: &Path,
) -> Result<DepthMap> {
    let non_finite = pred.as_slice().iter().filter(|v| !v.is_finite()).count();
    anyhow::ensure!(
        non_finite == 0,
        "{}: {non_finite} of {} prediction values are NaN or infinite",
        path.display(),
        pred.as_slice().len()
    );
    let aspect = |s: fd_geom::ImageSize| s.width as f64 / s.height as f64;
    let (pred_aspect, gt_aspect) = (aspect(pred.size()), aspect(gt.size()));
    if (pred_aspect / gt_aspect - 1.0).abs() > ASPECT_WARN_REL {
        eprintln!(
            "warning: {}: the prediction is {}x{} (aspect {pred_aspect:.3}) but the GT is {}x{} (aspect {gt_aspect:.3}); resizing it anyway",
            path.display(),
            pred.size().width,
            pred.size().height,
            gt.size().width,
            gt.size().height
        );
    }
    let disp = match kind {
        PredKind::Disparity => pred,
        PredKind::Depth if pred.size() == gt.size() => return Ok(pred.scaled(scale)),
        PredKind::Depth => {
            let inv: Vec<f32> = pred
                .as_slice()
                .iter()
                .map(|&d| if d > 0.0 { 1.0 / d } else { 0.0 })
                .collect();
            DepthMap::from_vec(pred.size(), inv)?
        }
    };
    fd_metrics::depth_from_disparity(&disp, gt.size(), scale)
        .with_context(|| format!("resizing prediction {}", path.display()))
}

/// Evaluates the folder pair and prints the table.
pub fn run(args: EvalArgs) -> Result<()> {
    if let Some(root) = &args.completion_root {
        return match (&args.model, &args.pred) {
            #[cfg(feature = "nn")]
            (Some(_), _) => super::eval_model::run_completion(&args, root),
            #[cfg(not(feature = "nn"))]
            (Some(_), _) => Err(super::needs_networks("`eval --model`")),
            (None, Some(pred_dir)) => run_val_selection(&args, root, pred_dir),
            (None, None) => anyhow::bail!("--completion-root needs --pred DIR or --model CKPT"),
        };
    }
    if args.model.is_some() {
        #[cfg(feature = "nn")]
        return super::eval_model::run(&args);
        #[cfg(not(feature = "nn"))]
        return Err(super::needs_networks("`eval --model`"));
    }
    let (Some(gt_dir), Some(pred_dir)) = (&args.gt, &args.pred) else {
        anyhow::bail!("give either --gt and --pred (files) or --model, --data and --split");
    };
    let gts = depth_files(gt_dir)?;
    anyhow::ensure!(
        !gts.is_empty(),
        "{}: no GT files (`<index>.npy|png`)",
        gt_dir.display()
    );
    if args.scaling == ScalingArg::Lidar {
        anyhow::ensure!(args.lidar.is_some(), "--scaling lidar needs --lidar DIR");
    }
    if let Some(dir) = &args.images {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let crop = match args.crop {
        CropArg::Garg => CropRule::Garg,
        CropArg::Eigen => CropRule::Eigen,
        CropArg::None => CropRule::None,
    };
    let eigen_cfg = EigenConfig {
        crop,
        scaling: match args.scaling {
            ScalingArg::Median => Scaling::MedianGt,
            ScalingArg::None => Scaling::None,
            ScalingArg::Lidar => Scaling::MedianLidar,
        },
        ..Default::default()
    };
    let completion_cfg = CompletionConfig {
        median_scaling: args.scaling == ScalingArg::Median,
        ..Default::default()
    };
    anyhow::ensure!(
        !(args.completion && args.scaling == ScalingArg::Lidar),
        "completion evaluation supports --scaling median or none"
    );
    let mut eigen_acc = MetricsAccumulator::<EigenMetrics>::new();
    let mut completion_acc = MetricsAccumulator::<CompletionMetrics>::new();
    let pb = crate::progress::bar(gts.len() as u64, "images");
    for (i, (stem, gt_path)) in gts.iter().enumerate() {
        let gt = fd_kitti::depth_io::read_depth(gt_path)?;
        let pred_path = find(pred_dir, stem)?;
        let pred = fd_kitti::depth_io::read_depth(&pred_path)?;
        let pred = prediction_at(pred, args.pred_kind, args.pred_scale, &gt, &pred_path)?;
        let lidar = match &args.lidar {
            Some(dir) if args.scaling == ScalingArg::Lidar => {
                let p = find(dir, stem)?;
                Some(fd_kitti::depth_io::read_depth(&p)?)
            }
            _ => None,
        };
        let ctx = || {
            format!(
                "evaluating {} against {}",
                pred_path.display(),
                gt_path.display()
            )
        };
        let ratio = if args.completion {
            let e = completion_metrics(&pred, &gt, &completion_cfg).with_context(ctx)?;
            completion_acc.push(stem.clone(), e);
            e.ratio
        } else {
            let e = eigen_metrics(&pred, &gt, lidar.as_ref(), &eigen_cfg).with_context(ctx)?;
            eigen_acc.push(stem.clone(), e);
            e.ratio
        };
        if let Some(dir) = &args.images {
            if i < args.num_images {
                write_images(dir, stem, &pred.scaled(ratio), &gt)?;
            }
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    let (table, json) = if args.completion {
        report(&completion_acc, completion_cfg, "completion")?
    } else {
        report(&eigen_acc, eigen_cfg, "eigen")?
    };
    println!("{table}");
    if let Some(path) = &args.json {
        fd_kitti::atomic::write_bytes_atomic(path, json.as_bytes())?;
    }
    Ok(())
}

/// Completion metrics of submission-named predictions on a completion root's val selection.
fn run_val_selection(args: &EvalArgs, root: &Path, pred_dir: &Path) -> Result<()> {
    let (dataset, frames) = val_selection(root)?;
    let mut eval = CompletionEval::new(args)?;
    let pb = crate::progress::bar(frames.len() as u64, "images");
    for f in &frames {
        let gt = dataset.read_gt(f)?;
        let pred_path = pred_dir.join(submission_file_name(f));
        let pred = fd_kitti::depth_io::read_depth(&pred_path)?;
        eval.push(f, &pred, &gt, &pred_path.display().to_string())?;
        pb.inc(1);
    }
    pb.finish_and_clear();
    eval.finish(args.json.as_deref())
}

/// The val selection of a completion root and its frames (an empty selection is an error).
pub(crate) fn val_selection(root: &Path) -> Result<(CompletionDataset, Vec<CompletionFrame>)> {
    let dataset = CompletionDataset::selection_only(root);
    let frames = dataset.frames(CompletionSet::ValSelection)?;
    anyhow::ensure!(
        !frames.is_empty(),
        "{}: the val selection has no frames",
        root.display()
    );
    Ok((dataset, frames))
}

/// The completion evaluation of the val selection, whatever the predictions come from (files
/// or a model in memory): per-frame metrics, the first frames' images, the table and the JSON.
pub(crate) struct CompletionEval<'a> {
    cfg: CompletionConfig,
    acc: MetricsAccumulator<CompletionMetrics>,
    images: Option<&'a Path>,
    num_images: usize,
    pushed: usize,
}

impl<'a> CompletionEval<'a> {
    /// The settings of `args` (`--scaling median|none`, `--images`, `--num-images`).
    pub(crate) fn new(args: &'a EvalArgs) -> Result<Self> {
        anyhow::ensure!(
            args.scaling != ScalingArg::Lidar,
            "completion evaluation supports --scaling median or none"
        );
        if let Some(dir) = &args.images {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        Ok(Self {
            cfg: CompletionConfig {
                median_scaling: args.scaling == ScalingArg::Median,
                ..Default::default()
            },
            acc: MetricsAccumulator::new(),
            images: args.images.as_deref(),
            num_images: args.num_images,
            pushed: 0,
        })
    }

    /// Scores the prediction `pred_m` of `frame` (named `source` in messages) against `gt_m`.
    pub(crate) fn push(
        &mut self,
        frame: &CompletionFrame,
        pred_m: &DepthMap,
        gt_m: &DepthMap,
        source: &str,
    ) -> Result<()> {
        anyhow::ensure!(
            pred_m.size() == gt_m.size(),
            "{source}: prediction is {}x{}, the GT of {frame} is {}x{}",
            pred_m.size().width,
            pred_m.size().height,
            gt_m.size().width,
            gt_m.size().height
        );
        let e = completion_metrics(pred_m, gt_m, &self.cfg)
            .with_context(|| format!("evaluating {source}"))?;
        if let Some(dir) = self.images {
            if self.pushed < self.num_images {
                let stem = format!("{:06}", self.pushed);
                write_images(dir, &stem, &pred_m.scaled(e.ratio), gt_m)?;
            }
        }
        self.acc.push(frame.to_string(), e);
        self.pushed += 1;
        Ok(())
    }

    /// Prints the table and writes the JSON report (when asked).
    pub(crate) fn finish(self, json_path: Option<&Path>) -> Result<()> {
        let (table, json) = report(&self.acc, self.cfg, "val_selection_cropped")?;
        println!("{table}");
        if let Some(path) = json_path {
            fd_kitti::atomic::write_bytes_atomic(path, json.as_bytes())?;
        }
        Ok(())
    }
}

/// The printed table and the JSON report of an accumulator.
fn report<C: serde::Serialize, M: MetricSet + serde::Serialize>(
    acc: &MetricsAccumulator<M>,
    cfg: C,
    label: &str,
) -> Result<(String, String)> {
    let summary = acc
        .summary()
        .ok_or_else(|| anyhow::anyhow!("no image could be evaluated"))?;
    let mut table = format_table(&[(label, summary.mean)], TableStyle::Markdown);
    table.push_str(&format!(
        "\n{} images; scale ratio median {:.3}, std/median {:.3}",
        summary.images, summary.ratio_median, summary.ratio_std_over_median
    ));
    let json = EvalReport::new(cfg, acc).to_json()?;
    Ok((table, json))
}

/// Colour images of one evaluated frame: prediction, GT (sparse), error.
fn write_images(dir: &Path, stem: &str, pred_m: &DepthMap, gt_m: &DepthMap) -> Result<()> {
    let opts = ColorizeOptions::default();
    write_colormap_png(&dir.join(format!("{stem}_pred.png")), pred_m, &opts)?;
    write_colormap_png(&dir.join(format!("{stem}_gt.png")), gt_m, &opts)?;
    let err = colorize_error(pred_m, gt_m, &ErrorMapOptions::default())?;
    fd_kitti::image_io::write_png(&dir.join(format!("{stem}_error.png")), &err)?;
    Ok(())
}
