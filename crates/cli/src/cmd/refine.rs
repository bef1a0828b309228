//! `fusiondepth refine`: stage-2 training — the RefineNet distilled from the GDC teacher cache
//! (`fusiondepth gdc --model`) on top of frozen, eval-mode stage-1 networks, with the same
//! progress bar, checkpoints and resume as stage 1.

use crate::args::RefineArgs;
use anyhow::{Context, Result};
use fd_train::stage2::{RefineLossConfig, RefineRunConfig};

/// The configuration file (or the defaults) with the flags applied on top.
fn run_config(args: &RefineArgs) -> Result<RefineRunConfig> {
    let mut cfg: RefineRunConfig = match &args.run.config {
        Some(path) => super::train::read_config(path)?,
        None => RefineRunConfig::default(),
    };
    super::train::apply_run_flags(&mut cfg.common, &mut cfg.out_dir, &args.run);
    if let Some(v) = &args.stage1 {
        cfg.stage1_checkpoint = v.clone();
    }
    if let Some(v) = &args.teacher {
        cfg.teacher_dir = v.clone();
    }
    if args.official_loss {
        cfg.loss = RefineLossConfig::official();
    }
    Ok(cfg)
}

/// Runs the command.
pub fn run(args: RefineArgs) -> Result<()> {
    let cfg = run_config(&args)?;
    if args.run.print_config {
        return super::train::print_config(&cfg);
    }
    for (what, path, flag) in [
        ("stage-1 checkpoint", &cfg.stage1_checkpoint, "--stage1"),
        ("teacher cache", &cfg.teacher_dir, "--teacher"),
        ("data root", &cfg.common.data_dir, "--data"),
    ] {
        anyhow::ensure!(
            path.is_dir(),
            "{what} `{}` is not a folder (give {flag} or set it in --config)",
            path.display()
        );
    }
    anyhow::ensure!(
        cfg.common.train_split.is_file(),
        "training split `{}` is not a file (give --split)",
        cfg.common.train_split.display()
    );
    let summary = super::train::with_progress(|progress| {
        fd_train::stage2::train_refine(&cfg, progress)
            .with_context(|| format!("stage-2 training into {}", cfg.out_dir.display()))
    })?;
    if !crate::progress::is_secondary_rank() {
        super::train::print_summary("trained the RefineNet", &summary);
    }
    Ok(())
}
