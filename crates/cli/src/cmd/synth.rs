//! `fusiondepth synth`: write a synthetic KITTI-format drive.

use crate::args::SynthArgs;
use anyhow::{Context, Result};

/// Generates the drive and prints where it went.
pub fn run(args: SynthArgs) -> Result<()> {
    let mut cfg = fd_synth::SynthConfig {
        frames: args.frames,
        seed: args.seed,
        ..Default::default()
    };
    if let Some(w) = args.width {
        cfg.width = w;
    }
    if let Some(h) = args.height {
        cfg.height = h;
    }
    let drive = generate(&cfg, &args.out)?;
    println!(
        "wrote {} frames of {}/{} to {}",
        cfg.frames,
        drive.date,
        drive.drive,
        args.out.display()
    );
    if let Some(out) = &args.completion {
        let mut opts = fd_synth::completion::CompletionLayoutOptions::for_drive(&drive);
        if let Some(crop) = &args.crop {
            opts = opts.with_crop(crate::args::parse_size(crop)?);
        }
        let opts = opts.with_train_neighbours();
        let pb = crate::progress::bar(0, "camera frames");
        let layout =
            fd_synth::completion::write_completion_layout(&drive, out, &opts, &|done, total| {
                pb.set_length(total as u64);
                pb.set_position(done as u64);
            })
            .with_context(|| format!("writing the completion layout to {}", out.display()))?;
        pb.finish_and_clear();
        println!(
            "wrote the depth-completion layout to {} ({} train, {} val, {} val-selection, {} test \
             frames, crop {}); RGB and calibration of train/val stay in {}",
            out.display(),
            layout.train.len(),
            layout.val.len(),
            layout.selection.len(),
            layout.test.len(),
            opts.crop,
            args.out.display()
        );
    }
    Ok(())
}

/// Generates a drive with a progress bar.
pub(crate) fn generate(
    cfg: &fd_synth::SynthConfig,
    out: &std::path::Path,
) -> Result<fd_synth::SynthDrive> {
    let pb = crate::progress::bar(cfg.frames as u64, "frames");
    let drive = fd_synth::generate_drive(cfg, out, &|done, _total| pb.set_position(done as u64))
        .with_context(|| format!("generating a synthetic drive in {}", out.display()))?;
    pb.finish_and_clear();
    Ok(drive)
}
