//! Depth-completion mode on the shared synthetic drive (128×384) written in the KITTI
//! completion layout with a 352×96 crop, with the random-init 64×192 checkpoint: (a) a projected
//! sparse map gives the scan path's LiDAR map and PDR, (b) submission PNGs read back within the
//! PNG16 quantisation of the in-memory prediction and streaming equals one-by-one prediction,
//! (c) bad inputs are errors naming the file; plus full-scan checkpoints and GDC on sparse maps.

mod common;

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use common::fixture;
use fd_gdc::GdcParams;
use fd_geom::{project_velodyne, DepthMap, ImageSize, LidarMapOptions};
use fd_infer::{
    load_completion_frame, run_stream_to, BeamMode, CameraCalib, CompletionSink, FrameInput,
    FrameSource, InferError, Prediction, PredictionSink, Predictor, PredictorOptions,
    SparseFrameInput, StreamOptions,
};
use fd_kitti::completion::{
    submission_file_name, CompletionDataset, CompletionSet, SubmissionWriter,
};
use fd_kitti::depth_io::{read_depth_png, write_depth_png, KITTI_DEPTH_MAX_M};
use fd_kitti::velodyne::read_bin;
use fd_nn::LidarInput;
use fd_synth::completion::{write_completion_layout, CompletionLayoutOptions, SynthCompletion};

const CROP: ImageSize = ImageSize::new(352, 96);

/// A completion layout of the fixture's drive in a fresh folder (tests alter their own copy).
fn layout(name: &str) -> SynthCompletion {
    let f = fixture();
    // Three drive frames × two cameras in the val selection, two test frames.
    let opts = CompletionLayoutOptions {
        selection_frames: vec![1, 4, 6],
        test_frames: vec![3, 5],
        ..CompletionLayoutOptions::for_drive(&f.drive).with_crop(CROP)
    };
    let l = write_completion_layout(&f.drive, &f.scratch(name), &opts, &|_, _| ())
        .expect("completion layout");
    assert!(!l.selection.is_empty() && !l.test.is_empty(), "{l:?}");
    l
}

fn predictor(beams: BeamMode) -> Predictor {
    fixture().predictor(PredictorOptions {
        beams,
        ..PredictorOptions::default()
    })
}

/// The fixture's stage-1 weights under a `checkpoint.json` that says "trained on full scans".
fn full_scan_checkpoint() -> PathBuf {
    let f = fixture();
    let dir = f.root.join("ckpt_full_scan");
    if dir.join("checkpoint.json").is_file() {
        return dir;
    }
    let tmp = f
        .root
        .join(format!("ckpt_full_scan.{:?}", std::thread::current().id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).unwrap();
    let weights = "weights.safetensors";
    if std::fs::hard_link(f.stage1.join(weights), tmp.join(weights)).is_err() {
        std::fs::copy(f.stage1.join(weights), tmp.join(weights)).unwrap();
    }
    let text = std::fs::read_to_string(f.stage1.join("checkpoint.json")).unwrap();
    let mut meta: fd_nn::CheckpointMeta = serde_json::from_str(&text).unwrap();
    meta.preprocessing.lidar_input = LidarInput::FullScan;
    std::fs::write(
        tmp.join("checkpoint.json"),
        serde_json::to_string_pretty(&meta).unwrap(),
    )
    .unwrap();
    // Another test thread may have won the race; either copy is the same.
    let _ = std::fs::rename(&tmp, &dir);
    let _ = std::fs::remove_dir_all(&tmp);
    dir
}

fn assert_png_matches(png: &Path, exact: &DepthMap) {
    let read = read_depth_png(png).expect("submission PNG");
    assert_eq!(read.size(), exact.size(), "{}", png.display());
    let mut compared = 0;
    for (&a, &b) in exact.as_slice().iter().zip(read.as_slice()) {
        if a > 0.0 && a < KITTI_DEPTH_MAX_M {
            assert!(
                (a - b).abs() <= 0.5 / 256.0 + 1e-6,
                "{}: {a} vs PNG {b}",
                png.display()
            );
            compared += 1;
        }
    }
    assert!(compared > exact.size().area() / 2, "{compared} pixels");
}

#[test]
fn sparse_map_of_a_scan_gives_the_scan_paths_network_inputs() {
    let l = layout("equal_inputs");
    let ds = l.dataset();
    let frame = &l.selection[0];
    let r = frame.frame_ref().unwrap().clone();
    let input = load_completion_frame(&ds, frame).unwrap();
    assert_eq!(input.sparse_native_m.size(), CROP);
    assert_eq!(input.name, fd_kitti::completion::submission_stem(frame));

    // The same frame as a scan with the calibration moved to the crop (K of the intrinsics file
    // is the crop of P_rect's, so both describe one camera).
    let f = fixture();
    let calib = fd_kitti::Calibration::load_dir(&f.drive.date_dir).unwrap();
    let full = CameraCalib::from_kitti_raw(&calib, r.camera).unwrap();
    let cropped = CameraCalib {
        p_rect: l.crop.crop_projection(&full.p_rect),
        image_from_velo: l.crop.crop_projection(&full.image_from_velo),
        image_size: Some(CROP),
        ..full
    };
    assert_eq!(
        cropped.p_rect.fixed_view::<3, 3>(0, 0).into_owned(),
        input.k,
        "intrinsics file vs cropped P_rect"
    );
    let cloud = read_bin(&f.drive.velodyne_path(r.frame as usize))
        .unwrap()
        .cloud;
    let pred = predictor(BeamMode::AsIs);
    let scan_frame = FrameInput::new(
        "scan",
        input.image.clone(),
        cloud.clone(),
        Arc::new(cropped.clone()),
    );
    let via_scan = pred.prepare(scan_frame).unwrap();
    assert!(
        via_scan.lidar_pixels_net > 500,
        "{}",
        via_scan.lidar_pixels_net
    );

    // The scan projected the way the scan path projects it: identical network inputs.
    let projection = LidarMapOptions::default().projection;
    let sparse =
        project_velodyne(&cloud, &cropped.image_from_velo, CROP, &projection).to_depth_map();
    let exact = pred
        .prepare_sparse(SparseFrameInput {
            sparse_native_m: sparse.clone(),
            ..input.clone()
        })
        .unwrap();
    assert_eq!(exact.color_chw, via_scan.color_chw);
    assert_eq!(exact.lidar_div100, via_scan.lidar_div100, "LiDAR map");
    assert_eq!(exact.pdr, via_scan.pdr, "PDR");
    assert_eq!(exact.lidar_points, sparse.count_valid());
    assert_eq!(exact.lidar_native_m, sparse);

    // Through a PNG16: the same pixels, values within the 1/256 m quantisation (÷100).
    let png = l.root.join("projected.png");
    write_depth_png(&png, &sparse).unwrap();
    let quantised = pred
        .prepare_sparse(SparseFrameInput {
            sparse_native_m: read_depth_png(&png).unwrap(),
            ..input.clone()
        })
        .unwrap();
    let tol = 1.0 / 256.0 / 100.0 + 1e-7;
    for (name, a, b) in [
        ("LiDAR map", &quantised.lidar_div100, &via_scan.lidar_div100),
        ("PDR", &quantised.pdr, &via_scan.pdr),
    ] {
        for (i, (&x, &y)) in a.iter().zip(b.iter()).enumerate() {
            assert_eq!(
                x > 0.0,
                y > 0.0,
                "{name}: pixel {i} set differs ({x} vs {y})"
            );
            assert!((x - y).abs() <= tol, "{name}: pixel {i}: {x} vs {y}");
        }
    }
    // The layout's own velodyne_raw (centred pixels) is a different projection of the same
    // scan: about as many network pixels, but not the same map.
    let own = pred.prepare_sparse(input).unwrap();
    let (a, b) = (
        own.lidar_pixels_net as f64,
        via_scan.lidar_pixels_net as f64,
    );
    assert!((a - b).abs() < 0.1 * b, "{a} vs {b} network LiDAR pixels");
}

#[test]
fn submission_pngs_read_back_and_streaming_equals_one_by_one() {
    let l = layout("submission");
    let ds = CompletionDataset::selection_only(&l.root);
    let pred = Predictor::load(
        &full_scan_checkpoint(),
        PredictorOptions {
            beams: BeamMode::Checkpoint,
            ..PredictorOptions::default()
        },
    )
    .unwrap();
    // A full-scan checkpoint is not sub-sampled even when asked for its beams.
    assert_eq!(pred.preprocessor().config().beams, None);
    for set in [CompletionSet::ValSelection, CompletionSet::Test] {
        let frames = ds.frames(set).unwrap();
        assert_eq!(frames, l.frames(set), "{set}");
        let out = l.root.join(format!("submission_{set}"));
        let colour = l.root.join(format!("colour_{set}"));
        let sink = CompletionSink::new(SubmissionWriter::new(&out).with_size(Some(CROP)), &frames)
            .with_colour_dir(&colour);
        let mut streamed: Vec<Prediction> = Vec::new();
        let summary = run_stream_to(
            &pred,
            FrameSource::completion(&ds, &frames),
            Some(&sink as &dyn PredictionSink),
            &StreamOptions::default(),
            &mut |r| {
                let (p, written) = r.outcome.expect("frame");
                assert_eq!(written.paths.len(), 2);
                streamed.push(p.clone());
                ControlFlow::Continue(())
            },
        )
        .unwrap();
        assert_eq!(summary.succeeded, frames.len(), "{:?}", summary.failures);
        assert_eq!(streamed.len(), frames.len());
        for (frame, p) in frames.iter().zip(&streamed) {
            assert_eq!(p.depth_m.size(), CROP);
            assert!(p.timings.network > std::time::Duration::ZERO);
            let one = pred
                .predict_sparse(load_completion_frame(&ds, frame).unwrap())
                .unwrap();
            assert_eq!(one.depth_m, p.depth_m, "{frame}: stream vs one by one");
            assert_png_matches(&out.join(submission_file_name(frame)), &p.depth_m);
            assert!(colour.join(format!("{}.png", p.name)).is_file());
        }
        let mut names: Vec<_> = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        let mut expected: Vec<_> = frames.iter().map(submission_file_name).collect();
        expected.sort();
        assert_eq!(
            names, expected,
            "{set}: the submission folder holds only the PNGs"
        );
    }
}

#[test]
fn gdc_and_lidar_scaling_use_the_sparse_map() {
    let l = layout("gdc");
    let ds = l.dataset();
    let input = load_completion_frame(&ds, &l.test[0]).unwrap();
    let lidar = input.sparse_native_m.clone();
    let mean_err = |d: &DepthMap| {
        let (mut sum, mut n) = (0.0f64, 0usize);
        for (&p, &g) in d.as_slice().iter().zip(lidar.as_slice()) {
            if g > 0.0 {
                sum += f64::from((p - g).abs() / g);
                n += 1;
            }
        }
        sum / n as f64
    };
    let opts = |scale, gdc| PredictorOptions {
        scale,
        gdc,
        ..PredictorOptions::default()
    };
    let f = fixture();
    let plain = Predictor::load(&f.stage1, opts(fd_infer::DepthScale::Checkpoint, None))
        .unwrap()
        .predict_sparse(input.clone())
        .unwrap();
    let scaled = Predictor::load(&f.stage1, opts(fd_infer::DepthScale::LidarMedian, None))
        .unwrap()
        .predict_sparse(input.clone())
        .unwrap();
    let corrected = Predictor::load(
        &f.stage1,
        opts(
            fd_infer::DepthScale::LidarMedian,
            Some(GdcParams::completion()),
        ),
    )
    .unwrap()
    .predict_sparse(input)
    .unwrap();
    // LiDAR scaling: the same depth times one factor that brings the median over the LiDAR
    // pixels onto the LiDAR's median.
    let factor = scaled.metres_per_unit / plain.metres_per_unit;
    for (&a, &b) in scaled
        .depth_m
        .as_slice()
        .iter()
        .zip(plain.depth_m.as_slice())
    {
        assert!((f64::from(a) - factor * f64::from(b)).abs() <= 1e-5 * f64::from(a));
    }
    let median = |mut v: Vec<f32>| {
        v.sort_by(f32::total_cmp);
        let n = v.len();
        f64::from(v[(n - 1) / 2] + v[n / 2]) / 2.0
    };
    // The rule: the LiDAR pixels (1 mm … 80 m) inside the Garg crop.
    let crop = fd_metrics::Crop::garg(lidar.size());
    let width = lidar.width();
    let at_lidar = |d: &DepthMap| -> Vec<f32> {
        d.as_slice()
            .iter()
            .zip(lidar.as_slice())
            .enumerate()
            .filter(|&(i, (_, &g))| g > 1e-3 && g < 80.0 && crop.contains(i / width, i % width))
            .map(|(_, (&p, _))| p)
            .collect()
    };
    let lidar_median = median(at_lidar(&lidar));
    let pred_median = median(at_lidar(&scaled.depth_m));
    assert!(
        (pred_median - lidar_median).abs() < 1e-4 * lidar_median,
        "median {pred_median} vs LiDAR {lidar_median}"
    );
    // GDC on the dense sparse map pulls the depth onto the LiDAR.
    let (e_scaled, e_gdc) = (mean_err(&scaled.depth_m), mean_err(&corrected.depth_m));
    assert_eq!(corrected.lidar_native_m, lidar);
    assert!(corrected.gdc.is_some());
    assert!(
        e_gdc < 0.5 * e_scaled,
        "relative error at LiDAR pixels: scaled {e_scaled:.3}, GDC {e_gdc:.3}"
    );
}

fn err_text(r: Result<impl std::fmt::Debug, InferError>) -> String {
    r.expect_err("expected an error").to_string()
}

#[test]
fn bad_completion_inputs_are_errors_naming_the_file() {
    let l = layout("bad_inputs");
    let ds = CompletionDataset::selection_only(&l.root);
    let pred = predictor(BeamMode::AsIs);
    let frame = &l.selection[0];
    let input = load_completion_frame(&ds, frame).unwrap();
    let sparse_path = ds.sparse_path(frame);
    let image_path = ds.image_path(frame).unwrap();
    let file = |p: &Path| p.file_name().unwrap().to_str().unwrap().to_owned();

    // A sparse map of another size than the image: both files named.
    let small = DepthMap::from_vec(ImageSize::new(100, 50), vec![5.0; 5000]).unwrap();
    let msg = err_text(pred.prepare_sparse(SparseFrameInput {
        sparse_native_m: small,
        ..input.clone()
    }));
    assert!(
        msg.contains(&file(&sparse_path)) && msg.contains(&file(&image_path)),
        "{msg}"
    );

    // All zero: nothing to work with.
    let zeros = DepthMap::zeros(CROP);
    let msg = err_text(pred.prepare_sparse(SparseFrameInput {
        sparse_native_m: zeros,
        ..input.clone()
    }));
    assert!(
        msg.contains(&file(&sparse_path)) && msg.contains("no pixel"),
        "{msg}"
    );

    // NaN and negative values.
    for bad in [f32::NAN, -1.0] {
        let mut m = input.sparse_native_m.clone();
        m.as_mut_slice()[CROP.width * 10 + 7] = bad;
        let msg = err_text(pred.prepare_sparse(SparseFrameInput {
            sparse_native_m: m,
            ..input.clone()
        }));
        assert!(
            msg.contains(&file(&sparse_path)) && msg.contains("row 10, column 7"),
            "{msg}"
        );
    }

    // A checkpoint that sub-samples beams cannot take a projected map.
    let msg = err_text(predictor(BeamMode::Checkpoint).prepare_sparse(input.clone()));
    assert!(msg.contains("sub-sampled"), "{msg}");

    // On disk, in a stream: an all-zero velodyne_raw, a missing intrinsics file and a truncated
    // PNG fail their frames by name; the other frames are predicted.
    let frames = ds.frames(CompletionSet::ValSelection).unwrap();
    assert!(frames.len() >= 4, "{frames:?}");
    write_depth_png(&ds.sparse_path(&frames[0]), &DepthMap::zeros(CROP)).unwrap();
    let intrinsics = ds.intrinsics_path(&frames[1]).unwrap();
    std::fs::remove_file(&intrinsics).unwrap();
    let truncated = ds.sparse_path(&frames[2]);
    let bytes = std::fs::read(&truncated).unwrap();
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let msg = err_text(load_completion_frame(&ds, &frames[1]));
    assert!(msg.contains(&file(&intrinsics)), "{msg}");

    let out = l.root.join("submission");
    let sink = CompletionSink::new(SubmissionWriter::new(&out).with_size(None), &frames);
    let summary = run_stream_to(
        &pred,
        FrameSource::completion(&ds, &frames),
        Some(&sink),
        &StreamOptions::default(),
        &mut |_| ControlFlow::Continue(()),
    )
    .unwrap();
    assert_eq!(
        summary.succeeded,
        frames.len() - 3,
        "{:?}",
        summary.failures
    );
    let failed: Vec<(&str, &str)> = summary
        .failures
        .iter()
        .map(|f| (f.name.as_str(), f.error.as_str()))
        .collect();
    for (i, path) in [
        (0, ds.sparse_path(&frames[0])),
        (1, intrinsics),
        (2, truncated),
    ] {
        let (name, error) = failed[i];
        assert_eq!(name, fd_kitti::completion::submission_stem(&frames[i]));
        assert!(error.contains(&file(&path)), "{error}");
    }
    for f in &frames[3..] {
        assert!(out.join(submission_file_name(f)).is_file(), "{f}");
    }
    for f in &frames[..3] {
        assert!(!out.join(submission_file_name(f)).exists(), "{f}");
    }
}
