//! `fusiondepth gdc`: batch graph-based depth correction of a split's depth predictions with the
//! frames' sparse LiDAR (the stage-2 "enhanced depth" teacher, or post-processing), in parallel
//! and resumable: finished frames are skipped, every file is written atomically, and a failed
//! frame is reported by name without stopping the batch.

use super::{for_each_parallel, indexed_path, open_split, read_lidar};
use crate::args::{GdcArgs, GdcPreset, PredKind};
use anyhow::{Context, Result};
use fd_geom::projection::{project_velodyne_scaled, DepthKind, ProjectionOptions};
use fd_geom::sparsify::BeamSampler;
use fd_kitti::FrameRef;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The GDC parameters the arguments ask for.
fn params(args: &GdcArgs) -> fd_gdc::GdcParams {
    let preset = match args.params {
        GdcPreset::Beams => fd_gdc::GdcParams::fusiondepth_beams(),
        GdcPreset::Random => fd_gdc::GdcParams::fusiondepth_random(),
        GdcPreset::Completion => fd_gdc::GdcParams::completion(),
    };
    fd_gdc::GdcParams {
        solver: args.solver.into(),
        ..preset
    }
}

/// Which solver corrects the frames.
pub(crate) enum FrameSolver {
    /// `fd_gdc::correct` (Rust, CPU).
    Cpu,
    /// `fd_gdc_torch::correct_on_device` (libtorch tensors), one frame at a time: the frames
    /// in flight read, project and write in parallel, but their GPU temporaries (up to a few
    /// hundred MB a frame) would add up, and kernels on one stream run in turn anyway.
    #[cfg(feature = "nn")]
    Device(tch::Device, fd_gdc_torch::KnnSearch, std::sync::Mutex<()>),
}

impl FrameSolver {
    fn from_args(args: &GdcArgs) -> Result<Self> {
        let Some(spec) = &args.gdc_device else {
            return Ok(Self::Cpu);
        };
        #[cfg(feature = "nn")]
        {
            let device = fd_nn::parse_device(spec)?;
            Ok(Self::Device(
                device,
                fd_gdc_torch::KnnSearch::for_device(device),
                std::sync::Mutex::new(()),
            ))
        }
        #[cfg(not(feature = "nn"))]
        {
            let _ = spec;
            Err(anyhow::anyhow!(
                "`gdc --gdc-device` runs GDC on libtorch, and this fusiondepth was built without \
                 it (`--no-default-features`); build it with the default `nn` feature"
            ))
        }
    }

    fn correct(
        &self,
        pred_m: &fd_geom::DepthMap,
        lidar: &fd_geom::DepthMap,
        calib: &fd_gdc::GdcCalib,
        params: &fd_gdc::GdcParams,
    ) -> Result<fd_gdc::GdcOutput> {
        match self {
            Self::Cpu => Ok(fd_gdc::correct(pred_m, lidar, calib, params)?),
            #[cfg(feature = "nn")]
            Self::Device(device, search, one_at_a_time) => {
                let _turn = one_at_a_time.lock().unwrap_or_else(|e| e.into_inner());
                Ok(fd_gdc_torch::correct_on_device(
                    *device, pred_m, lidar, calib, params, None, search,
                )?
                .0)
            }
        }
    }
}

/// True when `path` holds a readable depth map (a finished frame of an earlier run).
fn finished(path: &Path) -> bool {
    path.is_file() && fd_kitti::depth_io::read_depth(path).is_ok()
}

/// Runs the command.
pub fn run(args: GdcArgs) -> Result<()> {
    if args.model.is_some() {
        #[cfg(feature = "nn")]
        return run_teacher(&args);
        #[cfg(not(feature = "nn"))]
        return Err(super::needs_networks("`gdc --model`"));
    }
    let Some(pred_dir) = &args.pred else {
        anyhow::bail!("give --pred DIR (prediction files) or --model CKPT (stage-1 teacher)");
    };
    let (raw, split) = open_split(&args.split)?;
    let shard = args.shard.resolve()?;
    // Each frame keeps its position in the split: the name of its output file.
    let frames: Vec<(usize, FrameRef)> = shard.select(split.frames().cloned());
    let _lock = fd_kitti::lock::FolderLock::acquire_shard(&args.out, shard)?;
    let sampler = if args.no_sampling {
        None
    } else {
        Some(BeamSampler::new(fd_geom::sparsify::BeamSelection::Rows(
            super::sparsify::preset_rows(args.beam_set),
        ))?)
    };
    let params = params(&args);
    let lidar_depth = args.lidar_depth.into();
    let solver = FrameSolver::from_args(&args)?;
    let skipped = AtomicUsize::new(0);
    let corrected_frames = AtomicUsize::new(0);
    let uncorrected = AtomicUsize::new(0);
    let iterations = AtomicUsize::new(0);
    let started = std::time::Instant::now();
    let label = |(_, frame): &(usize, FrameRef)| super::frame_label(frame);
    let result = for_each_parallel(&frames, "frames", label, |_, (i, frame)| {
        let i = *i;
        let out_npy = indexed_path(&args.out, i, "npy");
        if !args.overwrite && finished(&out_npy) {
            skipped.fetch_add(1, Ordering::Relaxed);
            return Ok(());
        }
        let pred_path = fd_eval::find(pred_dir, &format!("{i:06}"))?;
        let pred = fd_kitti::depth_io::read_depth(&pred_path)?;
        let pred_m = to_depth(pred, args.pred_kind, args.pred_scale)
            .with_context(|| format!("prediction {}", pred_path.display()))?;
        let (lidar, gdc_calib) = lidar_for_prediction(
            &raw,
            frame,
            pred_m.size(),
            &args.lidar_folder,
            &sampler,
            lidar_depth,
        )?;
        // The caller names the frame.
        let corrected = solver
            .correct(&pred_m, &lidar, &gdc_calib, &params)
            .context("GDC")?;
        fd_kitti::depth_io::write_depth_npy(&out_npy, &corrected.depth_m)?;
        if args.png {
            fd_kitti::depth_io::write_depth_png(
                &indexed_path(&args.out, i, "png"),
                &corrected.depth_m,
            )?;
        }
        if corrected.status == fd_gdc::GdcStatus::Corrected {
            corrected_frames.fetch_add(1, Ordering::Relaxed);
            iterations.fetch_add(corrected.cg.iterations, Ordering::Relaxed);
        } else {
            tracing::warn!(
                "{}: not corrected ({:?}); the prediction was written with the LiDAR pasted",
                super::frame_label(frame),
                corrected.status
            );
            uncorrected.fetch_add(1, Ordering::Relaxed);
        }
        Ok(())
    });
    let (skipped, corrected, uncorrected) = (
        skipped.into_inner(),
        corrected_frames.into_inner(),
        uncorrected.into_inner(),
    );
    let failed = frames.len() - skipped - corrected - uncorrected;
    let part = if shard.is_partial() {
        format!(" (part {shard} of the split)")
    } else {
        String::new()
    };
    println!(
        "GDC: {corrected} frames corrected, {uncorrected} written uncorrected (nothing to solve), \
         {failed} failed, {skipped} already done, into {}{part} ({:.2} s; mean {:.1} CG iterations)",
        args.out.display(),
        started.elapsed().as_secs_f64(),
        iterations.into_inner() as f64 / corrected.max(1) as f64
    );
    result
}

#[cfg(feature = "nn")]
/// `gdc --model`: the stage-2 teacher cache of a split (stage-1 depth → LiDAR median scale → GDC),
/// resumable, each camera with its own projection.
fn run_teacher(args: &GdcArgs) -> Result<()> {
    let Some(model) = &args.model else {
        anyhow::bail!("--model is required here");
    };
    anyhow::ensure!(
        args.split.data.is_dir(),
        "data root {} is not a folder",
        args.split.data.display()
    );
    if args.threads > 0 {
        tch::set_num_threads(args.threads as i32);
    }
    let shard = args.shard.resolve()?;
    let cfg = fd_train::stage2::teacher::TeacherConfig {
        shard,
        gdc: params(args),
        lidar_depth: args.lidar_depth.into(),
        overwrite: args.overwrite,
        gdc_device: args
            .gdc_device
            .as_deref()
            .map(fd_nn::parse_device)
            .transpose()?,
        ..Default::default()
    };
    let total = shard
        .select(fd_kitti::split::read_split(&args.split.split)?.frames())
        .len();
    let _lock = fd_kitti::lock::FolderLock::acquire_shard(&args.out, shard)?;
    let pb = crate::progress::bar(total as u64, "frames");
    let mut failures = Vec::new();
    let mut progress = |p: &fd_train::stage2::teacher::TeacherProgress| {
        use std::ops::ControlFlow;
        if let fd_train::stage2::teacher::TeacherOutcome::Failed(e) = p.outcome {
            let msg = format!("{}: {e}", super::frame_label(p.frame));
            pb.println(format!("error: {msg}"));
            failures.push(msg);
        }
        pb.set_position(p.done as u64);
        ControlFlow::Continue(())
    };
    let summary = fd_train::stage2::teacher::generate_teacher_for_split(
        model,
        &args.split.data,
        &args.split.split,
        &args.out,
        &cfg,
        fd_nn::parse_device(&args.device)?,
        &mut progress,
    )
    .with_context(|| format!("teacher from {}", model.display()));
    pb.finish_and_clear();
    let summary = summary?;
    println!(
        "teacher: {} frames generated, {} already cached, {} failed, into {} (network {:.1} s, GDC {:.1} s)",
        summary.generated,
        summary.cached,
        summary.failed.len(),
        args.out.display(),
        summary.net_s,
        summary.gdc_s
    );
    anyhow::ensure!(
        summary.failed.is_empty(),
        "{} of {total} frames failed; first: {}",
        summary.failed.len(),
        failures
            .first()
            .or(summary.failed.first())
            .map_or("?", String::as_str)
    );
    Ok(())
}

/// Prediction file contents as depth in metres.
fn to_depth(pred: fd_geom::DepthMap, kind: PredKind, scale: f32) -> Result<fd_geom::DepthMap> {
    let size = pred.size();
    let v: Vec<f32> = pred
        .into_vec()
        .into_iter()
        .map(|x| match kind {
            PredKind::Depth => x * scale,
            PredKind::Disparity if x > 0.0 => scale / x,
            PredKind::Disparity => 0.0,
        })
        .collect();
    Ok(fd_geom::DepthMap::from_vec(size, v)?)
}

/// The sparse LiDAR map and GDC camera of one frame for a prediction of `size`: the scan is
/// projected with the frame camera's P scaled to that size (as GDC lifts pixels with that P).
fn lidar_for_prediction(
    raw: &fd_kitti::KittiRaw,
    frame: &FrameRef,
    size: fd_geom::ImageSize,
    lidar_folder: &str,
    sampler: &Option<BeamSampler>,
    lidar_depth: DepthKind,
) -> Result<(fd_geom::DepthMap, fd_gdc::GdcCalib)> {
    let calib = raw.calibration(frame.drive.date())?;
    let cam = calib.camera(frame.camera)?;
    let image_from_velo = calib.image_from_velo(frame.camera)?;
    let sx = size.width as f64 / cam.size.width as f64;
    let sy = size.height as f64 / cam.size.height as f64;
    let mut cloud = read_lidar(raw, frame, lidar_folder)?;
    if let Some(s) = sampler {
        cloud = s.sample(&cloud);
    }
    let opts = ProjectionOptions {
        depth: lidar_depth,
        ..ProjectionOptions::default()
    };
    let lidar =
        project_velodyne_scaled(&cloud, &image_from_velo, sx, sy, size, &opts)?.to_depth_map();
    // The P of the resized image under the same centre mapping as the projection
    // (x' = (x + 0.5)·s − 0.5), so GDC lifts each pixel along the ray its LiDAR point came from.
    let mut p = cam.p_rect;
    for c in 0..4 {
        let w = p[(2, c)];
        p[(0, c)] = p[(0, c)] * sx + (0.5 * sx - 0.5) * w;
        p[(1, c)] = p[(1, c)] * sy + (0.5 * sy - 0.5) * w;
    }
    Ok((lidar, fd_gdc::GdcCalib::from_matrix(&p)?))
}
