//! `fusiondepth demo`: the pipeline end to end on a built-in synthetic drive.
//!
//! Generates a KITTI-format drive, samples 4 beams from its 64-beam scans, builds the network
//! inputs (LiDAR map, PDR) and the official GT, trains a small stage-1 FusionDepth model on the
//! training frames for a few minutes, and evaluates it (alone and with GDC) next to two
//! estimators that need no learning — a ground-plane prior and that prior corrected by GDC with
//! the 4 beams — on the held-out test frames, writing depth/error images and a metrics table.

use crate::args::{
    BeamPreset, DemoArgs, DepthKindArg, GtFormat, PdrArgs, PdrModeArg, PixelArg, SparsifyArgs,
    SplitArgs,
};
use anyhow::{Context, Result};
use fd_geom::projection::project_velodyne;
use fd_geom::DepthMap;
use fd_kitti::colormap::{colorize_error, write_colormap_png, ColorizeOptions, ErrorMapOptions};
use fd_kitti::{Camera, KittiRaw};
use fd_train::eval::GtSource;
use fd_train::model_eval::{evaluate_model, protocol_table, ModelEvalOptions, ProtocolRows};
use fd_train::{RunCommon, RunConfig};
use rayon::prelude::*;
use std::path::Path;

/// Camera height above the road assumed by the ground-plane prior (KITTI's mount), metres.
const PRIOR_CAMERA_HEIGHT_M: f32 = 1.65;

/// A depth prior with no learning: every pixel below the horizon sees a flat road
/// (z = fy·h / (v − cy)), everything else is at 80 m.
fn ground_plane_prior(size: fd_geom::ImageSize, fy: f32, cy: f32) -> DepthMap {
    let mut d = DepthMap::zeros(size);
    for row in 0..size.height {
        let dv = row as f32 - cy;
        let z = if dv > 0.0 {
            (fy * PRIOR_CAMERA_HEIGHT_M / dv).min(80.0)
        } else {
            80.0
        };
        for col in 0..size.width {
            d.set(row, col, z);
        }
    }
    d
}

/// Runs the demo.
pub fn run(args: DemoArgs) -> Result<()> {
    let out = &args.out;
    let data = out.join("kitti");
    let cfg = fd_synth::SynthConfig {
        frames: args.frames,
        seed: args.seed,
        ..Default::default()
    };
    eprintln!(
        "[1/7] generating a {}-frame synthetic drive in {}",
        cfg.frames,
        data.display()
    );
    let drive = super::synth::generate(&cfg, &data)?;
    let test_split = drive.split_dir.join("test_files.txt");
    let split_args = SplitArgs {
        data: data.clone(),
        split: test_split.clone(),
    };

    eprintln!("[2/7] sampling 4 beams (rows 2,7,12,16) from the 64-beam scans");
    for name in ["train_files.txt", "val_files.txt", "test_files.txt"] {
        super::sparsify::run(SparsifyArgs {
            split: SplitArgs {
                data: data.clone(),
                split: drive.split_dir.join(name),
            },
            beams: BeamPreset::Fusiondepth,
            rows: None,
            random: None,
            seed: 0,
            out_folder: "4beam".into(),
        })?;
    }

    eprintln!("[3/7] building PDRs (640x192, official stencil) of the test frames");
    super::pdr::run(PdrArgs {
        split: split_args.clone(),
        lidar_folder: "4beam".into(),
        mode: PdrModeArg::Stencil,
        radius: 2.0,
        net_size: "640x192".into(),
        alignment: crate::args::AlignmentArg::Pad,
        flip: false,
        out: out.join("pdr"),
    })?;

    eprintln!("[4/7] exporting the official GT (64 beams, velodyne x, devkit pixels)");
    super::export_gt::run(crate::args::ExportGtArgs {
        split: split_args.clone(),
        depth: DepthKindArg::VeloX,
        pixel: PixelArg::Devkit,
        left_camera_only: true,
        format: GtFormat::Npy,
        out: out.join("gt"),
    })?;

    eprintln!("[5/7] evaluating the estimators without learning: ground-plane prior, prior + GDC");
    let mut rows = evaluate(&data, &test_split, out)?;

    if args.train_steps > 0 {
        let size = crate::args::parse_size(&args.size)?;
        let mut cfg = RunConfig {
            common: RunCommon {
                data_dir: data.clone(),
                train_split: drive.split_dir.join("train_files.txt"),
                val_split: Some(drive.split_dir.join("val_files.txt")),
                seed: args.seed,
                checkpoint_every: 100,
                val_every: 0,
                val_max_frames: 8,
                val_gt: GtSource::SynthNpy,
                torch_threads: args.threads,
                ..RunCommon::default()
            },
            out_dir: out.join("train"),
            ..RunConfig::default()
        };
        cfg.common.data.input_hw = [size.height, size.width];
        // The official pad-and-pool map needs a network at least half the native size; the
        // small CPU network places the LiDAR with the image resize instead.
        cfg.common.data.lidar_alignment = fd_geom::LidarAlignment::Aligned;
        // A short run: batch 4 at twice the official rate, one schedule step for the whole run.
        cfg.common.optim.batch_size = 4;
        cfg.common.optim.lr = Some(2e-4);
        cfg.common.optim.epochs = Some(10_000);
        cfg.common.optim.max_steps = Some(args.train_steps);
        eprintln!(
            "[6/7] training stage 1 (DepthNet + PoseNet, {}x{}, batch 4) for {} steps into {}",
            size.width,
            size.height,
            args.train_steps,
            cfg.out_dir.display()
        );
        let summary = super::train::train_with_progress(&cfg)?;
        let ckpt = summary
            .last_checkpoint
            .ok_or_else(|| anyhow::anyhow!("training wrote no checkpoint"))?;
        eprintln!("[7/7] evaluating the trained model ({})", ckpt.display());
        let (model, meta) = super::eval_model::load_model(&ckpt, "cpu")?;
        let raw = KittiRaw::new(&data);
        let frames: Vec<_> = fd_kitti::split::read_split(&test_split)?
            .frames()
            .cloned()
            .collect();
        let pb = crate::progress::bar(frames.len() as u64, "frames");
        let evaluated = evaluate_model(
            &model,
            &meta,
            tch::Device::Cpu,
            &raw,
            &frames,
            &ModelEvalOptions {
                label: "FusionDepth stage 1",
                gt_source: GtSource::Velodyne,
                gdc: true,
                gdc_device: None,
                images: Some(&out.join("images")),
                num_images: 3,
            },
            &mut || pb.inc(1),
        );
        pb.finish_and_clear();
        rows.extend(evaluated?);
    }

    let mut table = String::from(
        "Eigen metrics on the synthetic test frames (GT: projected 64-beam velodyne; Garg crop, \
         depth in (1e-3, 80) m)\n\n",
    );
    table.push_str(&protocol_table(&rows));
    println!("{table}");
    fd_kitti::atomic::write_bytes_atomic(&out.join("metrics.md"), table.as_bytes())?;
    println!(
        "images: {0}/images (rgb, depth, error), {0}/pdr, GT: {0}/gt, drive: {1}, training logs: {0}/train",
        out.display(),
        data.display()
    );
    Ok(())
}

/// Evaluates the estimators over the split and writes images of the first frames.
fn evaluate(data: &Path, split_path: &Path, out: &Path) -> Result<Vec<ProtocolRows>> {
    let raw = KittiRaw::new(data);
    let split = fd_kitti::split::read_split(split_path)?;
    let frames: Vec<_> = split.frames().cloned().collect();
    let images = out.join("images");
    let params = fd_gdc::GdcParams::fusiondepth_beams();
    type Maps = (DepthMap, DepthMap, DepthMap, DepthMap);
    let results: Vec<Result<Maps>> = frames
        .par_iter()
        .map(|frame| -> Result<Maps> {
            let calib = raw.calibration(frame.drive.date())?;
            let cam = calib.camera(Camera::Left)?;
            let image_from_velo = calib.image_from_velo(Camera::Left)?;
            let opts = super::projection_options(DepthKindArg::VeloX, PixelArg::Devkit);
            let gt = project_velodyne(
                &super::read_lidar(&raw, frame, "velodyne_points")?,
                &image_from_velo,
                cam.size,
                &opts,
            )
            .to_depth_map();
            let lidar4 = project_velodyne(
                &super::read_lidar(&raw, frame, "4beam")?,
                &image_from_velo,
                cam.size,
                &opts,
            )
            .to_depth_map();
            let [fy, cy] = [cam.p_rect[(1, 1)] as f32, cam.p_rect[(1, 2)] as f32];
            let prior = ground_plane_prior(cam.size, fy, cy);
            let gdc_calib = fd_gdc::GdcCalib::from_matrix(&cam.p_rect)?;
            let corrected = fd_gdc::correct(&prior, &lidar4, &gdc_calib, &params)
                .with_context(|| format!("GDC on {}", super::frame_label(frame)))?
                .depth_m;
            Ok((gt, lidar4, prior, corrected))
        })
        .collect();
    let mut rows = vec![
        ProtocolRows::new("ground-plane prior"),
        ProtocolRows::new("prior + GDC (4 beams)"),
    ];
    for (i, (frame, r)) in frames.iter().zip(results).enumerate() {
        let (gt, lidar4, prior, corrected) = r?;
        let id = super::frame_label(frame);
        for (row, pred) in rows.iter_mut().zip([&prior, &corrected]) {
            row.push(&id, pred, &gt, &lidar4)?;
        }
        if i < 3 {
            let opts = ColorizeOptions::default();
            write_colormap_png(&images.join(format!("{i:06}_prior.png")), &prior, &opts)?;
            write_colormap_png(
                &images.join(format!("{i:06}_prior_gdc.png")),
                &corrected,
                &opts,
            )?;
            let err = colorize_error(&corrected, &gt, &ErrorMapOptions::default())?;
            fd_kitti::image_io::write_png(
                &images.join(format!("{i:06}_prior_gdc_error.png")),
                &err,
            )?;
            let rgb = raw.read_image(frame)?;
            fd_kitti::image_io::write_png(&images.join(format!("{i:06}_rgb.png")), &rgb)?;
        }
    }
    Ok(rows)
}
