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
