//! `fusiondepth eval --model`: a trained model over a split under every Eigen protocol side by
//! side, optionally after GDC, with images of the first frames (`fd_train::model_eval`); with
//! `--completion-root`, over a depth-completion val selection with the completion metrics
//! (`fd_infer::evaluate_completion`).

use crate::args::EvalArgs;
use anyhow::{Context, Result};
use fd_kitti::{FrameRef, KittiRaw};
use fd_nn::{CheckpointMeta, FusionModel};
use fd_train::model_eval::{depth_units, evaluate_model, protocol_table, ModelEvalOptions};
use std::path::Path;

/// Loads a checkpoint folder (ours or official) for inference.
pub(crate) fn load_model(dir: &Path, device: &str) -> Result<(FusionModel, CheckpointMeta)> {
    let device = fd_nn::parse_device(device)?;
    FusionModel::load_any(dir, device).with_context(|| format!("loading model {}", dir.display()))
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
    let pb = crate::progress::bar(frames.len() as u64, "frames");
    let rows = evaluate_model(
        &model,
        &meta,
        device,
        &raw,
        &frames,
        &ModelEvalOptions {
            label: "network",
            gt_source: super::train::gt_source(args.gt_source),
            gdc: args.gdc,
            gdc_device: gdc_device(args)?,
            images: args.images.as_deref(),
            num_images: args.num_images,
        },
        &mut || pb.inc(1),
    );
    pb.finish_and_clear();
    let rows = rows?;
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
            "rows": rows.iter().map(|r| r.to_json()).collect::<Vec<_>>(),
        });
        let text = serde_json::to_string_pretty(&json)?;
        fd_kitti::atomic::write_bytes_atomic(path, text.as_bytes())?;
    }
    Ok(())
}

/// `eval --model --completion-root`: the model over the val selection in memory, scored like
/// `eval --completion-root --pred` scores files.
pub fn run_completion(args: &EvalArgs, root: &Path) -> Result<()> {
    use fd_infer::{BeamMode, Predictor, PredictorOptions};
    let Some(model_dir) = &args.model else {
        anyhow::bail!("--completion-root without --pred needs --model");
    };
    let eval = super::eval::completion_eval(args)?;
    if args.threads > 0 {
        tch::set_num_threads(args.threads as i32);
    }
    let predictor = Predictor::load(
        model_dir,
        PredictorOptions {
            device: fd_nn::parse_device(&args.device)?,
            beams: BeamMode::AsIs,
            gdc: args.gdc.then(fd_gdc::GdcParams::completion),
            gdc_device: gdc_device(args)?,
            ..PredictorOptions::default()
        },
    )?;
    super::infer::warn_if_sampled(&predictor);
    let frames = fd_eval::val_selection(root)?.1.len();
    let pb = crate::progress::bar(frames as u64, "frames");
    let outcome = fd_infer::evaluate_completion(&predictor, root, eval, &mut || pb.inc(1));
    pb.finish_and_clear();
    let (report, summary) = outcome?;
    println!(
        "{} on the {} val-selection frames of {}{} ({:.2} frames/s)\n",
        model_dir.display(),
        frames,
        root.display(),
        if args.gdc { ", after GDC" } else { "" },
        summary.succeeded as f64 / summary.wall.as_secs_f64().max(1e-9)
    );
    super::eval::print_report(&report, args.json.as_deref())
}

/// `--gdc-device`, parsed (`None`: the Rust solver).
fn gdc_device(args: &EvalArgs) -> Result<Option<tch::Device>> {
    Ok(args
        .gdc_device
        .as_deref()
        .map(fd_nn::parse_device)
        .transpose()?)
}
