//! `fusiondepth eval`: metrics of predicted depth files against GT files (same names), with the
//! official Eigen protocol (Garg crop, per-image median scaling by default) or the completion
//! metrics, and colour images of the first few frames (`fd_eval`); `--model` evaluates a trained
//! model instead (`eval_model`).

use crate::args::{CropArg, EvalArgs, PredKind, ScalingArg};
use anyhow::Result;
use fd_eval::{CompletionEval, FileEvalOptions, Protocol, Report};
use fd_metrics::{CompletionConfig, CropRule, EigenConfig, Scaling};
use std::path::Path;

/// Evaluates prediction files (a folder pair, or a completion val selection) and prints the
/// table; `--model` runs go to `eval_model` instead (see [`super::run`]).
pub fn run(args: EvalArgs) -> Result<()> {
    if let Some(root) = &args.completion_root {
        let Some(pred_dir) = &args.pred else {
            anyhow::bail!("--completion-root needs --pred DIR or --model CKPT");
        };
        return run_val_selection(&args, root, pred_dir);
    }
    let (Some(gt_dir), Some(pred_dir)) = (&args.gt, &args.pred) else {
        anyhow::bail!("give either --gt and --pred (files) or --model, --data and --split");
    };
    let protocol = if args.completion {
        Protocol::Completion(completion_config(&args)?)
    } else {
        Protocol::Eigen(EigenConfig {
            crop: match args.crop {
                CropArg::Garg => CropRule::Garg,
                CropArg::Eigen => CropRule::Eigen,
                CropArg::None => CropRule::None,
            },
            scaling: match args.scaling {
                ScalingArg::Median => Scaling::MedianGt,
                ScalingArg::None => Scaling::None,
                ScalingArg::Lidar => Scaling::MedianLidar,
            },
            ..Default::default()
        })
    };
    let opts = FileEvalOptions {
        protocol,
        pred_kind: match args.pred_kind {
            PredKind::Depth => fd_eval::PredKind::Depth,
            PredKind::Disparity => fd_eval::PredKind::Disparity,
        },
        pred_scale: args.pred_scale,
        lidar_dir: args.lidar.clone(),
        images: args.images.clone(),
        num_images: args.num_images,
    };
    let files = fd_eval::depth_files(gt_dir)?.len();
    let pb = crate::progress::bar(files as u64, "images");
    let report = fd_eval::evaluate_folders(gt_dir, pred_dir, &opts, &mut || pb.inc(1));
    pb.finish_and_clear();
    print_report(&report?, args.json.as_deref())
}

/// Completion metrics of submission-named predictions on a completion root's val selection.
fn run_val_selection(args: &EvalArgs, root: &Path, pred_dir: &Path) -> Result<()> {
    let eval = completion_eval(args)?;
    let frames = fd_eval::val_selection(root)?.1.len();
    let pb = crate::progress::bar(frames as u64, "images");
    let report = fd_eval::evaluate_val_selection(root, pred_dir, eval, &mut || pb.inc(1));
    pb.finish_and_clear();
    print_report(&report?, args.json.as_deref())
}

/// `--scaling median|none` as the completion settings (LiDAR scaling is Eigen-only).
fn completion_config(args: &EvalArgs) -> Result<CompletionConfig> {
    anyhow::ensure!(
        args.scaling != ScalingArg::Lidar,
        "completion evaluation supports --scaling median or none"
    );
    Ok(CompletionConfig {
        median_scaling: args.scaling == ScalingArg::Median,
        ..Default::default()
    })
}

/// The completion evaluation `args` ask for (`--scaling`, `--images`, `--num-images`).
pub(crate) fn completion_eval(args: &EvalArgs) -> Result<CompletionEval> {
    Ok(CompletionEval::new(
        completion_config(args)?,
        args.images.as_deref(),
        args.num_images,
    )?)
}

/// Prints the warnings (stderr) and the table, and writes the JSON report when asked.
pub(crate) fn print_report(report: &Report, json_path: Option<&Path>) -> Result<()> {
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    println!("{}", report.table);
    if let Some(path) = json_path {
        fd_kitti::atomic::write_bytes_atomic(path, report.json.as_bytes())?;
    }
    Ok(())
}
