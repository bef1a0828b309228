//! `fusiondepth infer` and `fusiondepth export-detection`: a trained model over KITTI raw frames,
//! one image + scan + calibration, a KITTI object split, or a set of a KITTI depth-completion
//! layout (benchmark submission PNGs); the model stays loaded and the next frame is read and
//! preprocessed while the network runs on the current one.

use crate::args::{
    CameraArg, CompletionSetArg, ExportDetectionArgs, InferArgs, ObjectSplitArg, PlyFrameArg,
    PredictArgs,
};
use anyhow::{Context, Result};
use fd_gdc::GdcParams;
use fd_geom::sparsify::{BeamRows, BeamSelection};
use fd_infer::predictor::{BeamMode, DepthScale};
use fd_infer::{
    CameraCalib, CloudOptions, CompletionSink, DetectionExport, FrameFiles, FrameReport,
    FrameSource, FrameWriter, OutputOptions, PredictionSink, Predictor, PredictorOptions,
    StreamOptions, StreamSummary,
};
use fd_kitti::completion::{CompletionDataset, CompletionSet, SubmissionWriter};
use fd_kitti::object::{KittiObject, ObjectSplit};
use fd_kitti::pointcloud_io::PointFrame;
use fd_kitti::{Camera, KittiRaw};
use nalgebra::Matrix4;
use std::ops::ControlFlow;
use std::path::Path;
use std::sync::Arc;

/// The camera of a flag.
fn camera(arg: CameraArg) -> Camera {
    match arg {
        CameraArg::L => Camera::Left,
        CameraArg::R => Camera::Right,
    }
}

/// Loads the model with the flags' inference settings.
fn predictor(args: &PredictArgs) -> Result<Predictor> {
    let beams = match (&args.rows, args.sample) {
        (Some(rows), _) => BeamMode::Select(BeamSelection::Rows(BeamRows::new(rows.clone())?)),
        (None, true) => BeamMode::Checkpoint,
        (None, false) => BeamMode::AsIs,
    };
    predictor_with(args, beams, GdcParams::fusiondepth_beams())
}

/// Loads the model with `beams` and, under `--gdc`, the GDC parameters `gdc`.
fn predictor_with(args: &PredictArgs, beams: BeamMode, gdc: GdcParams) -> Result<Predictor> {
    if args.threads > 0 {
        tch::set_num_threads(args.threads as i32);
    }
    let opts = PredictorOptions {
        device: fd_nn::parse_device(&args.device)?,
        beams,
        scale: if args.lidar_scale {
            DepthScale::LidarMedian
        } else {
            DepthScale::Checkpoint
        },
        gdc: args.gdc.then_some(gdc),
        gdc_device: args
            .gdc_device
            .as_deref()
            .map(fd_nn::parse_device)
            .transpose()?,
        refine: !args.no_refine,
        check_image_size: !args.no_size_check,
        ..PredictorOptions::default()
    };
    Ok(Predictor::load(&args.model, opts)?)
}

/// Reads a camera-from-velodyne transform: 12 (3×4) or 16 (4×4) numbers, row-major; a leading
/// `Name:` label (as in KITTI calib lines) is ignored.
fn read_extrinsic(path: &Path) -> Result<Matrix4<f64>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading the extrinsic {}", path.display()))?;
    let mut v = Vec::new();
    for tok in text.split_whitespace() {
        if tok.ends_with(':') && v.is_empty() {
            continue;
        }
        let x: f64 = tok
            .parse()
            .map_err(|_| anyhow::anyhow!("{}: `{tok}` is not a number", path.display()))?;
        anyhow::ensure!(x.is_finite(), "{}: `{tok}` is not finite", path.display());
        v.push(x);
    }
    anyhow::ensure!(
        v.len() == 12 || v.len() == 16,
        "{}: expected 12 (3×4) or 16 (4×4) numbers, found {}",
        path.display(),
        v.len()
    );
    let mut m = Matrix4::identity();
    for (i, x) in v.iter().enumerate() {
        m[(i / 4, i % 4)] = *x;
    }
    if v.len() == 16 {
        anyhow::ensure!(
            m.row(3)
                .iter()
                .zip([0.0, 0.0, 0.0, 1.0])
                .all(|(a, b)| *a == b),
            "{}: the last row of a 4×4 transform must be 0 0 0 1",
            path.display()
        );
    }
    Ok(m)
}

/// The frames the flags name.
fn sources(args: &InferArgs) -> Result<Vec<FrameSource>> {
    if let (Some(data), Some(split)) = (&args.data, &args.split) {
        anyhow::ensure!(
            data.is_dir(),
            "data root {} is not a folder",
            data.display()
        );
        let split = fd_kitti::split::read_split(split)?;
        let frames: Vec<_> = split.frames().cloned().collect();
        return Ok(FrameSource::kitti_raw(&KittiRaw::new(data), &frames));
    }
    let (Some(image), Some(scan)) = (&args.image, &args.scan) else {
        anyhow::bail!("give --data and --split, or --image and --scan with a calibration");
    };
    let cam = camera(args.camera);
    let calib = if let Some(dir) = &args.calib_dir {
        CameraCalib::load_kitti_raw_dir(dir, cam)?
    } else if let Some(file) = &args.object_calib {
        CameraCalib::load_kitti_object_file(file, cam)?
    } else if let (Some(k), Some(ext)) = (&args.intrinsics, &args.extrinsic) {
        anyhow::ensure!(
            k.len() == 4,
            "--intrinsics takes fx,fy,cx,cy (4 numbers), got {}",
            k.len()
        );
        let cam_from_velo = read_extrinsic(ext)?;
        CameraCalib::from_intrinsics(
            [k[0], k[1], k[2], k[3]],
            cam_from_velo,
            None,
            &ext.display().to_string(),
        )?
    } else {
        anyhow::bail!(
            "--image needs a calibration: --calib-dir, --object-calib, or --intrinsics with --extrinsic"
        );
    };
    let name = image
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("frame")
        .to_string();
    Ok(vec![FrameSource::Files(FrameFiles {
        name,
        image: image.clone(),
        scan: scan.clone(),
        calib: fd_infer::stream::CalibSource::Ready(Arc::new(calib)),
    })])
}

/// Runs `sources` with a progress bar; failures are printed by name as they happen.
fn stream(
    predictor: &Predictor,
    sources: Vec<FrameSource>,
    writer: Option<&dyn PredictionSink>,
    prefetch: usize,
) -> Result<StreamSummary> {
    let pb = crate::progress::bar(sources.len() as u64, "frames");
    let mut progress = |r: &FrameReport| {
        if let Err(e) = &r.outcome {
            pb.println(format!("error: {}: {e}", r.name));
        }
        pb.inc(1);
        ControlFlow::Continue(())
    };
    let summary = fd_infer::run_stream_to(
        predictor,
        sources,
        writer,
        &StreamOptions { prefetch },
        &mut progress,
    );
    pb.finish_and_clear();
    Ok(summary?)
}

/// Prints the per-stage mean times and fails when a frame failed.
fn report(summary: &StreamSummary, out: &Path) -> Result<()> {
    let n = summary.succeeded.max(1) as f64;
    println!(
        "{} of {} frames in {:.2} s ({:.2} frames/s) into {}",
        summary.succeeded,
        summary.frames,
        summary.wall.as_secs_f64(),
        n / summary.wall.as_secs_f64().max(1e-9),
        out.display()
    );
    println!("mean time per frame by stage (ms):");
    for (name, d) in summary.mean_timings.stages() {
        println!("  {name:<9} {:>9.1}", d.as_secs_f64() * 1e3);
    }
    println!(
        "  {:<9} {:>9.1}",
        "total",
        summary.mean_timings.total().as_secs_f64() * 1e3
    );
    if let Some(first) = summary.failures.first() {
        anyhow::bail!(
            "{} of {} frames failed; first: {}: {}",
            summary.failures.len(),
            summary.frames,
            first.name,
            first.error
        );
    }
    Ok(())
}

/// The cloud settings of the flags.
fn cloud_options(args: &PredictArgs) -> Result<CloudOptions> {
    anyhow::ensure!(args.stride >= 1, "--stride must be at least 1");
    Ok(CloudOptions {
        max_depth_m: args.max_depth,
        stride: args.stride,
        ..CloudOptions::default()
    })
}

/// Runs `infer`.
pub fn run(args: InferArgs) -> Result<()> {
    if let Some(root) = &args.completion_root {
        return run_completion(&args, root);
    }
    let shard = args.shard.resolve()?;
    let sources: Vec<FrameSource> = shard
        .select(sources(&args)?)
        .into_iter()
        .map(|(_, s)| s)
        .collect();
    let predictor = predictor(&args.predict)?;
    let mut opts = OutputOptions::none();
    let none_chosen = !(args.png16 || args.npy || args.color || args.ply || args.bin);
    if args.png16 || none_chosen {
        opts = opts.with_depth_png();
    }
    if args.npy {
        opts = opts.with_depth_npy();
    }
    if args.color || none_chosen {
        opts = opts.with_depth_color();
    }
    if args.ply {
        opts = opts.with_cloud_ply();
    }
    if args.bin {
        opts = opts.with_cloud_bin();
    }
    opts.cloud = cloud_options(&args.predict)?;
    opts.cloud.ply_frame = match args.ply_frame {
        PlyFrameArg::Velodyne => PointFrame::Velodyne,
        PlyFrameArg::Rect => PointFrame::Rect,
        PlyFrameArg::Camera => PointFrame::Camera,
    };
    let _lock = fd_kitti::lock::FolderLock::acquire_shard(&args.out, shard)?;
    let writer = FrameWriter::new(&args.out, opts);
    let before = sources.len();
    let sources: Vec<FrameSource> = if args.resume {
        sources
            .into_iter()
            .filter(|s| !writer.has_outputs(&s.name()))
            .collect()
    } else {
        sources
    };
    if sources.len() < before {
        println!(
            "{} of {before} frames already done in {}, skipped (--resume)",
            before - sources.len(),
            args.out.display()
        );
    }
    if sources.is_empty() {
        return Ok(());
    }
    let summary = stream(&predictor, sources, Some(&writer), args.prefetch)?;
    report(&summary, &args.out)
}

/// `infer --completion-root`: every frame of a cropped completion set to submission PNG16s.
fn run_completion(args: &InferArgs, root: &Path) -> Result<()> {
    let set = match args.set {
        Some(CompletionSetArg::ValSelection) => CompletionSet::ValSelection,
        Some(CompletionSetArg::Test) => CompletionSet::Test,
        None => anyhow::bail!("--completion-root needs --set val_selection|test"),
    };
    let dataset = CompletionDataset::selection_only(root);
    let frames = dataset.frames(set)?;
    anyhow::ensure!(
        !frames.is_empty(),
        "{}: the {set} set has no frames",
        root.display()
    );
    let shard = args.shard.resolve()?;
    let frames: Vec<_> = shard.select(frames).into_iter().map(|(_, f)| f).collect();
    // The velodyne_raw maps are the whole scan, already projected: nothing to sub-sample.
    let predictor = predictor_with(&args.predict, BeamMode::AsIs, GdcParams::completion())?;
    warn_if_sampled(&predictor);
    let _lock = fd_kitti::lock::FolderLock::acquire_shard(&args.out, shard)?;
    // The frames' own (cropped) size; real KITTI frames are all 1216×352.
    let mut sink = CompletionSink::new(SubmissionWriter::new(&args.out).with_size(None), &frames);
    if let Some(dir) = &args.colour_dir {
        sink = sink.with_colour_dir(dir);
    }
    let summary = stream(
        &predictor,
        FrameSource::completion(&dataset, &frames),
        Some(&sink),
        args.prefetch,
    )?;
    if set == CompletionSet::Test && summary.failures.is_empty() && !shard.is_partial() {
        println!(
            "submission: zip the {} PNGs of {} (no folder inside the zip) for the KITTI depth-completion server",
            summary.succeeded,
            args.out.display()
        );
    }
    report(&summary, &args.out)
}

/// Warns when a model that learnt from sub-sampled scans is given full `velodyne_raw` maps.
pub(crate) fn warn_if_sampled(predictor: &Predictor) {
    let pre = &predictor.meta().preprocessing;
    if pre.lidar_input == fd_nn::LidarInput::SampledScan {
        tracing::warn!(
            "{} was trained on sub-sampled scans ({:?}); the velodyne_raw maps are the full scan, \
             far denser than its training input",
            predictor.dir().display(),
            pre.beams
        );
    }
}

/// Parses `0-99` / `3,7,12` / `0-9,20`.
fn parse_ids(s: &str) -> Result<Vec<u32>> {
    let mut ids = Vec::new();
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let bad = || anyhow::anyhow!("--ids: `{part}` is not an id or a range like 0-99");
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b): (u32, u32) = (
                    a.trim().parse().map_err(|_| bad())?,
                    b.trim().parse().map_err(|_| bad())?,
                );
                anyhow::ensure!(a <= b, "--ids: empty range `{part}`");
                ids.extend(a..=b);
            }
            None => ids.push(part.parse().map_err(|_| bad())?),
        }
    }
    anyhow::ensure!(!ids.is_empty(), "--ids names no frame");
    Ok(ids)
}

/// Runs `export-detection`.
pub fn run_detection(args: ExportDetectionArgs) -> Result<()> {
    anyhow::ensure!(
        args.kitti_object.is_dir(),
        "KITTI object root {} is not a folder",
        args.kitti_object.display()
    );
    let split = match args.object_split {
        ObjectSplitArg::Training => ObjectSplit::Training,
        ObjectSplitArg::Testing => ObjectSplit::Testing,
    };
    let obj = KittiObject::new(&args.kitti_object, split);
    let ids = args.ids.as_deref().map(parse_ids).transpose()?;
    let shard = args.shard.resolve()?;
    let predictor = predictor(&args.predict)?;
    let export = DetectionExport {
        cloud: CloudOptions {
            max_height_m: Some(args.max_height),
            ..cloud_options(&args.predict)?
        },
        ..DetectionExport::default()
    };
    // A part of a split job: its share of the listed frames, or of all.
    let ids = if shard.is_partial() {
        let all = match ids {
            Some(ids) => ids,
            None => obj.frames(export.camera)?,
        };
        Some(shard.select(all).into_iter().map(|(_, id)| id).collect())
    } else {
        ids
    };
    let total = match &ids {
        Some(ids) => ids.len(),
        None => obj.frames(export.camera)?.len(),
    };
    let _lock = fd_kitti::lock::FolderLock::acquire_shard(&args.out, shard)?;
    let pb = crate::progress::bar(total as u64, "frames");
    let mut progress = |r: &FrameReport| {
        if let Err(e) = &r.outcome {
            pb.println(format!("error: {}: {e}", r.name));
        }
        pb.inc(1);
        ControlFlow::Continue(())
    };
    let summary = fd_infer::export_detection(
        &predictor,
        &obj,
        ids.as_deref(),
        &args.out,
        &export,
        &mut progress,
    );
    pb.finish_and_clear();
    report(&summary?, &args.out.join(split.folder()))
}
