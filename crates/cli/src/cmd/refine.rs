//! `fusiondepth refine`: stage-2 training — the RefineNet distilled from the GDC teacher cache
//! (`fusiondepth gdc --model`) on top of frozen, eval-mode stage-1 networks, with the same
//! progress bar, checkpoints and resume as stage 1.

use crate::args::RefineArgs;
use anyhow::{Context, Result};
use fd_train::refine::{RefineLossConfig, RefineRunConfig};

/// The configuration file (or the defaults) with the flags applied on top.
fn run_config(args: &RefineArgs) -> Result<RefineRunConfig> {
    let mut cfg = match &args.config {
        Some(path) => super::train::read_config(path)?,
        None => RefineRunConfig::default(),
    };
    let set = |dst: &mut std::path::PathBuf, v: &Option<std::path::PathBuf>| {
        if let Some(v) = v {
            *dst = v.clone();
        }
    };
    set(&mut cfg.stage1_checkpoint, &args.stage1);
    set(&mut cfg.teacher_dir, &args.teacher);
    set(&mut cfg.data_dir, &args.data);
    set(&mut cfg.train_split, &args.split);
    set(&mut cfg.out_dir, &args.out);
    if let Some(v) = &args.val_split {
        cfg.val_split = Some(v.clone());
    }
    if let Some(v) = args.batch_size {
        cfg.optim.batch_size = v;
    }
    if let Some(v) = args.lr {
        cfg.optim.lr = Some(v);
    }
    if let Some(v) = args.epochs {
        cfg.optim.epochs = Some(v);
    }
    if let Some(v) = args.max_steps {
        cfg.optim.max_steps = Some(v);
    }
    if let Some(v) = &args.device {
        cfg.device = v.clone();
    }
    if let Some(v) = args.threads {
        cfg.torch_threads = v;
    }
    if let Some(v) = args.checkpoint_every {
        cfg.checkpoint_every = v;
    }
    if let Some(v) = args.val_every {
        cfg.val_every = v;
    }
    if let Some(v) = args.val_gt {
        cfg.val_gt = super::train::gt_source(v);
    }
    if args.official_loss {
        cfg.loss = RefineLossConfig::official();
    }
    cfg.resume |= args.resume;
    Ok(cfg)
}

/// Runs the command.
pub fn run(args: RefineArgs) -> Result<()> {
    let cfg = run_config(&args)?;
    if args.print_config {
        print!(
            "{}",
            toml::to_string(&cfg).context("formatting the configuration")?
        );
        return Ok(());
    }
    for (what, path, flag) in [
        ("stage-1 checkpoint", &cfg.stage1_checkpoint, "--stage1"),
        ("teacher cache", &cfg.teacher_dir, "--teacher"),
        ("data root", &cfg.data_dir, "--data"),
    ] {
        anyhow::ensure!(
            path.is_dir(),
            "{what} `{}` is not a folder (give {flag} or set it in --config)",
            path.display()
        );
    }
    anyhow::ensure!(
        cfg.train_split.is_file(),
        "training split `{}` is not a file (give --split)",
        cfg.train_split.display()
    );
    let summary = super::train::with_progress(|progress| {
        fd_train::refine::train_refine(&cfg, progress)
            .with_context(|| format!("stage-2 training into {}", cfg.out_dir.display()))
    })?;
    println!(
        "trained the RefineNet {} steps ({} in this run, {:.2} samples/s); last checkpoint: {}",
        summary.steps,
        summary.steps_this_run,
        summary.samples_per_s,
        summary
            .last_checkpoint
            .as_deref()
            .map_or_else(|| "none".into(), |p| p.display().to_string())
    );
    Ok(())
}
