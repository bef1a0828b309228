//! `fusiondepth sparsify`: N-beam (or N-random-point) scans from the raw velodyne scans of a
//! split, written in the official layout `<drive>/<out_folder>/%010d.bin`.

use super::{for_each_parallel, open_split, read_lidar};
use crate::args::{BeamPreset, SparsifyArgs};
use anyhow::Result;
use fd_geom::sparsify::{BeamRows, BeamSampler, BeamSelection};
use fd_kitti::FrameRef;
use std::collections::BTreeSet;

/// The beam selection the flags ask for.
pub(crate) fn selection(args: &SparsifyArgs) -> Result<BeamSelection> {
    if let Some(points) = args.random {
        anyhow::ensure!(points > 0, "--random must be at least 1");
        return Ok(BeamSelection::Random {
            points,
            seed: args.seed,
        });
    }
    let rows = match &args.rows {
        Some(rows) => BeamRows::new(rows.clone())?,
        None => preset_rows(args.beams),
    };
    Ok(BeamSelection::Rows(rows))
}

/// The grid rows of a named beam set.
pub(crate) fn preset_rows(preset: BeamPreset) -> BeamRows {
    match preset {
        BeamPreset::Fusiondepth => BeamRows::FUSIONDEPTH,
        BeamPreset::Paper => BeamRows::PAPER,
        BeamPreset::One => BeamRows::ONE,
        BeamPreset::Two => BeamRows::TWO,
        BeamPreset::Three => BeamRows::THREE,
    }
}

/// Sparsifies every distinct (drive, frame) of the split (the `l` and `r` lines of a frame share
/// one scan).
pub fn run(args: SparsifyArgs) -> Result<()> {
    let (raw, split) = open_split(&args.split)?;
    let sampler = BeamSampler::new(selection(&args)?)?;
    let mut seen = BTreeSet::new();
    let frames: Vec<FrameRef> = split
        .frames()
        .filter(|f| seen.insert((f.drive.folder().to_string(), f.frame)))
        .cloned()
        .collect();
    for_each_parallel(&frames, "scans", super::frame_label, |_, frame| {
        let cloud = read_lidar(&raw, frame, "velodyne_points")?;
        let sparse = sampler.sample(&cloud);
        let out = super::lidar_path(&raw, frame, &args.out_folder);
        fd_kitti::velodyne::write_bin(&out, &sparse)?;
        Ok(())
    })?;
    println!(
        "wrote {} sparsified scans to <drive>/{}/",
        frames.len(),
        args.out_folder
    );
    Ok(())
}
