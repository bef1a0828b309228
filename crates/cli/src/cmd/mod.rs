//! One module per subcommand; each is a few lines of glue around library calls.

mod bench;
#[cfg(feature = "nn")]
mod demo;
mod eval;
#[cfg(feature = "nn")]
mod eval_model;
mod export_gt;
mod gdc;
#[cfg(feature = "nn")]
mod infer;
mod pdr;
mod project;
#[cfg(feature = "nn")]
mod refine;
mod sparsify;
mod synth;
#[cfg(feature = "nn")]
mod train;

use crate::args::{Command, DepthKindArg, PixelArg, SplitArgs};
use anyhow::{Context, Result};
use fd_geom::projection::{DepthKind, PixelConvention, ProjectionOptions};
use fd_geom::PointCloud;
use fd_kitti::{FrameRef, KittiRaw, Split};
use std::path::{Path, PathBuf};

/// Runs one subcommand.
pub fn run(command: Command) -> Result<()> {
    match command {
        Command::Synth(a) => synth::run(a),
        Command::Sparsify(a) => sparsify::run(a),
        Command::Project(a) => project::run(a),
        Command::Pdr(a) => pdr::run(a),
        Command::ExportGt(a) => export_gt::run(a),
        // A model evaluation runs a network; files need none.
        #[cfg(feature = "nn")]
        Command::Eval(a) if a.model.is_some() => match &a.completion_root {
            Some(root) => eval_model::run_completion(&a, root),
            None => eval_model::run(&a),
        },
        #[cfg(not(feature = "nn"))]
        Command::Eval(a) if a.model.is_some() => Err(needs_networks("`eval --model`")),
        Command::Eval(a) => eval::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Gdc(a) => gdc::run(a),
        #[cfg(feature = "nn")]
        Command::Train(a) => train::run(a),
        #[cfg(feature = "nn")]
        Command::Refine(a) => refine::run(a),
        #[cfg(feature = "nn")]
        Command::Infer(a) => infer::run(a),
        #[cfg(feature = "nn")]
        Command::ExportDetection(a) => infer::run_detection(a),
        #[cfg(feature = "nn")]
        Command::Demo(a) => demo::run(a),
        #[cfg(not(feature = "nn"))]
        Command::Train(_)
        | Command::Refine(_)
        | Command::Infer(_)
        | Command::ExportDetection(_)
        | Command::Demo(_) => Err(needs_networks("this subcommand")),
    }
}

/// The error of a subcommand (or option) that runs a network in a binary built without them.
#[cfg(not(feature = "nn"))]
pub(crate) fn needs_networks(what: &str) -> anyhow::Error {
    anyhow::anyhow!(
        "{what} runs a network, and this fusiondepth was built without libtorch \
         (`--no-default-features`); build it with the default `nn` feature"
    )
}

/// A KITTI raw root and a split file, both checked to exist.
pub(crate) fn open_split(args: &SplitArgs) -> Result<(KittiRaw, Split)> {
    anyhow::ensure!(
        args.data.is_dir(),
        "data root {} is not a folder",
        args.data.display()
    );
    let split = fd_kitti::split::read_split(&args.split)?;
    anyhow::ensure!(
        !split.is_empty(),
        "{}: split has no frames",
        args.split.display()
    );
    Ok((KittiRaw::new(&args.data), split))
}

/// The LiDAR scan of a frame from `folder`: `velodyne_points` means the raw scans
/// (`velodyne_points/data/%010d.bin`); any other name is a sparsified folder in the official
/// layout (`<drive>/<folder>/%010d.bin`, e.g. `4beam`).
pub(crate) fn read_lidar(raw: &KittiRaw, frame: &FrameRef, folder: &str) -> Result<PointCloud> {
    let path = lidar_path(raw, frame, folder);
    let scan = fd_kitti::velodyne::read_bin(&path)?;
    if scan.dropped_nonfinite > 0 {
        tracing::warn!(
            "{}: dropped {} non-finite points",
            path.display(),
            scan.dropped_nonfinite
        );
    }
    Ok(scan.cloud)
}

/// Where [`read_lidar`] reads from.
pub(crate) fn lidar_path(raw: &KittiRaw, frame: &FrameRef, folder: &str) -> PathBuf {
    if folder == "velodyne_points" {
        raw.velodyne_path(&frame.drive, frame.frame)
    } else {
        raw.drive_dir(&frame.drive)
            .join(folder)
            .join(format!("{:010}.bin", frame.frame))
    }
}

/// Projection options from the CLI flags.
pub(crate) fn projection_options(depth: DepthKindArg, pixel: PixelArg) -> ProjectionOptions {
    ProjectionOptions {
        depth: match depth {
            DepthKindArg::CameraZ => DepthKind::CameraZ,
            DepthKindArg::VeloX => DepthKind::VeloX,
        },
        pixel: match pixel {
            PixelArg::Devkit => PixelConvention::KittiDevkit,
            PixelArg::Centered => PixelConvention::Centered,
        },
    }
}

/// A split line's label for messages, e.g. `2011_09_26/2011_09_26_drive_0001_sync 12 l`.
pub(crate) fn frame_label(frame: &FrameRef) -> String {
    let side = match frame.camera {
        fd_kitti::Camera::Right => 'r',
        _ => 'l',
    };
    format!("{} {} {side}", frame.drive.folder(), frame.frame)
}

/// The output file of split entry `index` in `dir`.
pub(crate) fn indexed_path(dir: &Path, index: usize, ext: &str) -> PathBuf {
    dir.join(format!("{index:06}.{ext}"))
}

/// Runs `work` for every item in parallel with a progress bar; failures are reported by name
/// and do not stop the batch. Returns an error summarising the failures, if any.
pub(crate) fn for_each_parallel<T, F>(
    items: &[T],
    what: &str,
    label: impl Fn(&T) -> String + Sync,
    work: F,
) -> Result<()>
where
    T: Sync,
    F: Fn(usize, &T) -> Result<()> + Sync,
{
    use rayon::prelude::*;
    let pb = crate::progress::bar(items.len() as u64, what);
    let failures: Vec<String> = items
        .par_iter()
        .enumerate()
        .filter_map(|(i, item)| {
            let r = work(i, item).with_context(|| label(item));
            pb.inc(1);
            r.err().map(|e| format!("{e:#}"))
        })
        .collect();
    pb.finish_and_clear();
    for f in &failures {
        tracing::error!("{f}");
    }
    anyhow::ensure!(
        failures.is_empty(),
        "{} of {} {what} failed; first: {}",
        failures.len(),
        items.len(),
        failures[0]
    );
    Ok(())
}
