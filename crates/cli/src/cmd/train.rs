//! `fusiondepth train`: stage-1 training (DepthNet + PoseNet) with a progress bar showing the
//! loss, samples/s and ETA; validation lines and checkpoints are printed as they happen.

use crate::args::{FusionArg, GtSourceArg, LidarLossArg, RunFlags, TrainArgs};
use anyhow::{Context, Result};
use fd_geom::sparsify::{BeamRows, BeamSelection};
use fd_nn::Fusion;
use fd_train::eval::{GtSource, Protocol};
use fd_train::{LidarLoss, RunCommon, RunConfig, StepReport, TrainSummary};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

/// Reads a run configuration (stage 1 or 2): TOML for `.toml`, JSON otherwise; unknown keys
/// are errors either way.
pub(crate) fn read_config<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading the run configuration {}", path.display()))?;
    let is_toml = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("toml"));
    let parsed = if is_toml {
        toml::from_str(&text).map_err(anyhow::Error::from)
    } else {
        serde_json::from_str(&text).map_err(anyhow::Error::from)
    };
    parsed.with_context(|| format!("{}: invalid run configuration", path.display()))
}

/// The fd-nn fusion mode of a flag.
pub(crate) fn fusion(arg: FusionArg) -> Fusion {
    match arg {
        FusionArg::Feature => Fusion::Feature,
        FusionArg::ImageOnly => Fusion::ImageOnly,
        FusionArg::InputSparse => Fusion::InputSparse,
        FusionArg::InputPdr => Fusion::InputPdr,
        FusionArg::Output => Fusion::Output,
    }
}

/// The fd-train GT source of a flag.
pub(crate) fn gt_source(arg: GtSourceArg) -> GtSource {
    match arg {
        GtSourceArg::Velodyne => GtSource::Velodyne,
        GtSourceArg::Synth => GtSource::SynthNpy,
    }
}

/// Applies the [`RunFlags`] shared by `train` and `refine` to either stage's run configuration:
/// its common part and its output folder (which stays with each stage because the two default
/// to different folders).
pub(crate) fn apply_run_flags(cfg: &mut RunCommon, out_dir: &mut PathBuf, f: &RunFlags) {
    if let Some(v) = &f.data {
        cfg.data_dir = v.clone();
    }
    if let Some(v) = &f.split {
        cfg.train_split = v.clone();
    }
    if let Some(v) = &f.val_split {
        cfg.val_split = Some(v.clone());
    }
    if let Some(v) = &f.out {
        *out_dir = v.clone();
    }
    if let Some(v) = f.batch_size {
        cfg.optim.batch_size = v;
    }
    if let Some(v) = f.epochs {
        cfg.optim.epochs = Some(v);
    }
    if let Some(v) = f.lr {
        cfg.optim.lr = Some(v);
    }
    if let Some(v) = f.max_steps {
        cfg.optim.max_steps = Some(v);
    }
    if let Some(v) = &f.device {
        cfg.device = v.clone();
    }
    if let Some(v) = f.threads {
        cfg.torch_threads = v;
    }
    if let Some(v) = f.checkpoint_every {
        cfg.checkpoint_every = v;
    }
    if let Some(v) = f.val_every {
        cfg.val_every = v;
    }
    if let Some(v) = f.keep_checkpoints {
        cfg.keep_checkpoints = v;
    }
    if let Some(v) = f.workers {
        cfg.data.workers = v;
    }
    if let Some(v) = f.cache_mib {
        cfg.data.cache_mib = v;
    }
    if let Some(v) = f.val_gt {
        cfg.val_gt = gt_source(v);
    }
    cfg.resume |= f.resume;
}

/// The configuration file (or the official defaults) with the flags applied on top.
pub(crate) fn run_config(args: &TrainArgs) -> Result<RunConfig> {
    let mut cfg: RunConfig = match &args.run.config {
        Some(path) => read_config(path)?,
        None => RunConfig::default(),
    };
    apply_run_flags(&mut cfg.common, &mut cfg.out_dir, &args.run);
    if let Some(size) = &args.size {
        let s = crate::args::parse_size(size)?;
        cfg.common.data.input_hw = [s.height, s.width];
    }
    if let Some(v) = args.fusion {
        cfg.model.fusion = fusion(v);
    }
    if let Some(v) = args.lidar_loss {
        cfg.loss.lidar = match v {
            LidarLossArg::Official => LidarLoss::default(),
            LidarLossArg::Metric => LidarLoss::Metric,
            LidarLossArg::Off => LidarLoss::Off,
        };
    }
    if let Some(points) = args.random {
        anyhow::ensure!(points > 0, "--random must be at least 1");
        cfg.common.data.beams = BeamSelection::Random {
            points,
            seed: args.seed.unwrap_or(cfg.common.seed),
        };
    } else if let Some(rows) = &args.rows {
        cfg.common.data.beams = BeamSelection::Rows(BeamRows::new(rows.clone())?);
    } else if let Some(preset) = args.beams {
        cfg.common.data.beams = BeamSelection::Rows(super::sparsify::preset_rows(preset));
    }
    if args.full_scan {
        cfg.common.data.lidar_input = fd_nn::LidarInput::FullScan;
    }
    if let Some(v) = &args.imagenet {
        cfg.model.imagenet = Some(v.clone());
    }
    if let Some(v) = args.seed {
        cfg.common.seed = v;
    }
    if let Some(root) = &args.completion_root {
        cfg.completion.get_or_insert_with(Default::default).root = root.clone();
    }
    Ok(cfg)
}

/// Prints what a training run did (`what`: e.g. "trained the RefineNet").
pub(crate) fn print_summary(what: &str, summary: &TrainSummary) {
    let ranks = if summary.world_size > 1 {
        format!(
            " over {} ranks, {:.1} MB per step and rank through the collectives",
            summary.world_size,
            summary.comm_bytes_per_step as f64 / 1e6
        )
    } else {
        String::new()
    };
    println!(
        "{what} {} steps ({} in this run, {:.2} samples/s{ranks}; mean step {}); last checkpoint: {}",
        summary.steps,
        summary.steps_this_run,
        summary.samples_per_s,
        summary.timing_mean.describe(),
        summary
            .last_checkpoint
            .as_deref()
            .map_or_else(|| "none".into(), |p| p.display().to_string())
    );
}

/// Prints a run configuration as TOML (`--print-config`; the output is a valid `--config`).
pub(crate) fn print_config(cfg: &impl serde::Serialize) -> Result<()> {
    print!(
        "{}",
        toml::to_string(cfg).context("formatting the configuration")?
    );
    Ok(())
}

/// Runs the command.
pub fn run(args: TrainArgs) -> Result<()> {
    let cfg = run_config(&args)?;
    if args.run.print_config {
        return super::train::print_config(&cfg);
    }
    anyhow::ensure!(
        !cfg.common.data_dir.as_os_str().is_empty()
            && (!cfg.common.train_split.as_os_str().is_empty() || cfg.completion.is_some()),
        "give the data root and the training split (--data, --split, or a --config), or \
         --data and --completion-root for depth completion"
    );
    if let Some(c) = &cfg.completion {
        anyhow::ensure!(
            c.root.is_dir(),
            "completion root {} is not a folder",
            c.root.display()
        );
    }
    anyhow::ensure!(
        cfg.common.data_dir.is_dir(),
        "data root {} is not a folder",
        cfg.common.data_dir.display()
    );
    let summary = train_with_progress(&cfg)?;
    if crate::progress::is_secondary_rank() {
        return Ok(());
    }
    print_summary("trained", &summary);
    println!(
        "logs: {0}/log.csv, {0}/val.jsonl, {0}/loss_curve.png",
        cfg.out_dir.display()
    );
    Ok(())
}

/// Trains `cfg` with a progress bar (loss, samples/s, ETA) and prints validation results.
pub(crate) fn train_with_progress(cfg: &RunConfig) -> Result<TrainSummary> {
    with_progress(|progress| {
        fd_train::train(cfg, progress)
            .with_context(|| format!("training into {}", cfg.out_dir.display()))
    })
}

/// Runs a trainer with a progress bar fed by its step reports (plain lines when stderr is not a
/// terminal); validation results and checkpoints are printed above the bar.
pub(crate) fn with_progress(
    run: impl FnOnce(&mut dyn FnMut(&StepReport) -> ControlFlow<()>) -> Result<TrainSummary>,
) -> Result<TrainSummary> {
    let pb = crate::progress::Progress::new(
        0,
        "step",
        "{spinner} step {pos}/{len} [{bar:30}] {msg} (elapsed {elapsed}, ETA {eta})",
    );
    let mut hinted = false;
    let mut progress = |r: &StepReport| {
        if pb.length() != Some(r.total_steps) {
            pb.set_length(r.total_steps);
        }
        let t = &r.timing_recent;
        pb.set_message(format!(
            "epoch {} loss {:.4} lr {:.1e} {:.2} samples/s, step {}",
            r.epoch,
            r.loss,
            r.lr,
            r.samples_per_s,
            t.describe()
        ));
        // Judged once the window is full: the first steps also wait for the loader to start.
        if !hinted && r.step >= fd_train::run::TIMING_WINDOW as u64 && t.is_data_bound() {
            hinted = true;
            pb.println(format!(
                "hint: steps wait for data {:.0} % of the time; more loader workers (--workers), \
                 JPEG images, or a frame cache holding the set (--cache-mib) feed them faster",
                100.0 * t.data_share()
            ));
        }
        pb.set_position(r.step);
        if let Some(val) = &r.val {
            let line = |p: Protocol| {
                val.get(p).map_or_else(String::new, |s| {
                    format!(
                        "{p:?}: AbsRel {:.4} RMSE {:.3}",
                        s.mean.abs_rel, s.mean.rmse
                    )
                })
            };
            pb.println(format!(
                "step {} validation  {}  {}  {}",
                r.step,
                line(Protocol::MedianGt),
                line(Protocol::Metric),
                line(Protocol::MedianLidar)
            ));
            for (p, s) in &val.completion {
                pb.println(format!(
                    "step {} completion {p:?}: RMSE {:.0} mm  MAE {:.0} mm  iRMSE {:.2} 1/km  iMAE {:.2} 1/km",
                    r.step, s.mean.rmse_mm, s.mean.mae_mm, s.mean.irmse_per_km, s.mean.imae_per_km
                ));
            }
        }
        if let Some(ck) = &r.checkpoint {
            pb.println(format!("step {} checkpoint {}", r.step, ck.display()));
        }
        ControlFlow::Continue(())
    };
    let summary = run(&mut progress);
    pb.finish_and_clear();
    summary
}
