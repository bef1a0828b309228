//! Synthetic drives and run configs for the training tests.

use std::path::Path;

use fd_geom::LidarAlignment;
use fd_synth::{generate_drive, SynthConfig, SynthDrive};
use fd_train::data::ResizeFilter;
use fd_train::eval::GtSource;
use fd_train::{RunCommon, RunConfig};

/// A drive of `frames` frames at `width`×`height` under `out`.
pub fn drive(out: &Path, frames: usize, width: usize, height: usize) -> SynthDrive {
    let cfg = SynthConfig {
        frames,
        seed: 7,
        width,
        height,
        ..SynthConfig::default()
    };
    generate_drive(&cfg, out, &|_, _| ()).expect("synthetic drive")
}

/// A small CPU run over `drive` at `input_hw`.
pub fn run_config(drive: &SynthDrive, out: &Path, input_hw: [usize; 2]) -> RunConfig {
    let mut cfg = RunConfig {
        common: RunCommon {
            data_dir: drive.root.clone(),
            train_split: drive.split_dir.join("train_files.txt"),
            val_split: None,
            seed: 1,
            val_gt: GtSource::SynthNpy,
            checkpoint_every: 0,
            val_every: 0,
            torch_threads: 2,
            ..RunCommon::default()
        },
        out_dir: out.to_owned(),
        ..RunConfig::default()
    };
    cfg.common.data.input_hw = input_hw;
    cfg.common.data.resize = ResizeFilter::Triangle;
    cfg.common.data.lidar_alignment = LidarAlignment::Pad;
    cfg.common.data.workers = 2;
    cfg
}
