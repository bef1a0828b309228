//! fd-infer on a synthetic drive (128×384, 8 frames) with random-init 64×192 checkpoints:
//! (a) PNG16 round trip, (b) velodyne-frame clouds re-project onto their pixels, (c) bad inputs
//! are named errors, (d) preprocessing equals fd-train's eval preprocessing, (e) streaming equals
//! one-by-one prediction; plus the refined (stage-2) path, GDC, LiDAR scaling and the
//! pseudo-LiDAR export over a KITTI object layout.

mod common;

use std::ops::ControlFlow;
use std::sync::Arc;

use common::{fixture, INPUT_HW};
use fd_gdc::GdcParams;
use fd_geom::{BeamSampler, DepthMap, ImageSize, LidarAlignment, PointCloud};
use fd_infer::stream::{raw_frame_name, CalibSource};
use fd_infer::{
    export_detection, run_stream, BeamMode, CameraCalib, DepthScale, DetectionExport, FrameFiles,
    FrameInput, FrameSource, FrameWriter, InferError, OutputOptions, Prediction, PredictorOptions,
    StreamOptions,
};
use fd_kitti::depth_io::{read_depth_npy, read_depth_png, KITTI_DEPTH_MAX_M};
use fd_kitti::object::{KittiObject, ObjectCalib, ObjectSplit};
use fd_kitti::velodyne::read_bin;
use fd_kitti::Camera;
use fd_metrics::resize_bilinear_cv2;
use fd_train::data::DataConfig;
use fd_train::eval::{load_eval_frame, predict_disparity};
use nalgebra::{Matrix3x4, Vector4};
use tch::{Device, Tensor};

fn load_raw_frame(index: u32) -> FrameInput {
    let f = fixture();
    FrameSource::KittiRaw {
        raw: f.raw(),
        frame: f.frame(index),
    }
    .load()
    .expect("frame")
}

fn sorted_median(mut v: Vec<f32>) -> f32 {
    v.sort_by(f32::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

/// Every point of a velodyne `.bin` must project through `m` onto the centre of a distinct
/// pixel whose depth is the point's camera z; returns how many points there were.
fn assert_reprojects(bin: &std::path::Path, m: &Matrix3x4<f64>, depth: &DepthMap) -> usize {
    let scan = read_bin(bin).expect("cloud .bin");
    let size = depth.size();
    let mut hit = vec![false; size.area()];
    for p in &scan.cloud.points {
        let x = m * Vector4::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]), 1.0);
        let (u, v) = (x[0] / x[2], x[1] / x[2]);
        let (c, r) = (u.round(), v.round());
        assert!(
            (u - c).abs() < 0.02 && (v - r).abs() < 0.02,
            "point {p:?} projects to ({u}, {v}), not a pixel centre"
        );
        assert!(c >= 0.0 && r >= 0.0 && (c as usize) < size.width && (r as usize) < size.height);
        let (r, c) = (r as usize, c as usize);
        let d = f64::from(depth.get(r, c));
        assert!(
            (x[2] - d).abs() <= 1e-4 * d.max(1.0),
            "pixel ({r}, {c}): point depth {} vs map {d}",
            x[2]
        );
        assert!(!hit[r * size.width + c], "two points on pixel ({r}, {c})");
        hit[r * size.width + c] = true;
    }
    scan.cloud.len()
}

#[test]
fn preprocessing_and_network_equal_training_eval() {
    let f = fixture();
    let pred = f.predictor(PredictorOptions {
        beams: BeamMode::Checkpoint,
        ..PredictorOptions::default()
    });
    let meta = pred.meta().clone();
    // The eval pipeline as fd-train runs it for this checkpoint (window: its default for the size).
    let cfg = DataConfig {
        input_hw: meta.input_hw,
        beams: meta.preprocessing.beams.clone(),
        lidar_alignment: meta.preprocessing.lidar_alignment,
        pdr_mode: meta.preprocessing.pdr_mode,
        pdr_window: None,
        ..DataConfig::default()
    };
    let sampler = BeamSampler::new(cfg.beams.clone()).unwrap();
    let raw = f.raw();
    for index in [2, 5] {
        let frame = f.frame(index);
        let ev = load_eval_frame(&raw, &frame, &cfg, &sampler).unwrap();
        let prepared = pred.prepare(load_raw_frame(index)).unwrap();
        let [h, w] = INPUT_HW.map(|d| d as i64);
        let t = |v: &[f32], c: i64| Tensor::from_slice(v).view([1, c, h, w]);
        assert!(ev.color.equal(&t(&prepared.color_chw, 3)), "RGB differs");
        assert!(ev.pdr.equal(&t(&prepared.pdr, 2)), "PDR differs");
        assert!(
            ev.lidar_div100.equal(&t(&prepared.lidar_div100, 1)),
            "LiDAR map differs"
        );
        // Not trivially equal: the frame has LiDAR pixels and PDR centres.
        assert!(
            prepared.lidar_pixels_net > 20,
            "{}",
            prepared.lidar_pixels_net
        );
        assert!(prepared.pdr[(h * w) as usize..].contains(&1.0));

        let eval_disp = predict_disparity(&pred.model().nets, &ev, Device::Cpu).unwrap();
        let (disp, mpu) = pred.network_disparity(&prepared).unwrap();
        assert_eq!(disp, eval_disp);
        assert_eq!(mpu, meta.preprocessing.metres_per_unit);
        // Native depth by the evaluation's convention: cv2 resize of the disparity, invert, ×26.
        let out = pred.predict_prepared(prepared).unwrap();
        let mut expected = resize_bilinear_cv2(&eval_disp, ev.native_size).unwrap();
        for v in expected.as_mut_slice() {
            *v = (1.0 / *v) * mpu as f32;
        }
        assert_eq!(out.depth_m, expected);
        assert_eq!(out.depth_m.size(), f.drive.size);
        let t = out.timings;
        assert!(t.network > std::time::Duration::ZERO && t.read > std::time::Duration::ZERO);
    }
}

#[test]
fn png16_round_trip_is_within_quantisation_and_clips_far_depths() {
    let f = fixture();
    let pred = f.predictor(PredictorOptions::default());
    let mut p = pred.predict(load_raw_frame(3)).unwrap();
    // Push a few pixels past what a KITTI PNG can hold, and one below half a quantum.
    let n = p.depth_m.as_slice().len();
    for (i, v) in [300.0f32, 1000.0, 255.99, 0.001].into_iter().enumerate() {
        p.depth_m.as_mut_slice()[i * 97 % n] = v;
    }
    let dir = f.scratch("png16");
    let writer = FrameWriter::new(
        &dir,
        OutputOptions::none()
            .with_depth_png()
            .with_depth_npy()
            .with_depth_color(),
    );
    let written = writer.write(&mut p).unwrap();
    assert_eq!(written.paths.len(), 3);
    assert_eq!(written.png_clipped, 2);
    let png = writer.depth_png_path(&p.name).unwrap();
    assert_eq!(png, dir.join("depth_png").join(format!("{}.png", p.name)));
    let back = read_depth_png(&png).unwrap();
    assert_eq!(back.size(), p.depth_m.size());
    for (&d, &b) in p.depth_m.as_slice().iter().zip(back.as_slice()) {
        if d >= KITTI_DEPTH_MAX_M {
            assert_eq!(b, KITTI_DEPTH_MAX_M, "{d} m must clip");
        } else {
            assert!(
                (b - d).abs() <= 0.5 / 256.0 + 1e-6 * d,
                "{d} m read back as {b}"
            );
        }
    }
    let npy = read_depth_npy(&dir.join("depth_npy").join(format!("{}.npy", p.name))).unwrap();
    assert_eq!(npy, p.depth_m);
    let color = image::open(dir.join("depth_color").join(format!("{}.png", p.name))).unwrap();
    assert_eq!((color.width(), color.height()), (384, 128));
    assert!(p.timings.write > std::time::Duration::ZERO);
}

#[test]
fn velodyne_clouds_reproject_onto_their_pixels_for_raw_and_pinhole_calibrations() {
    let f = fixture();
    let pred = f.predictor(PredictorOptions::default());
    let input = load_raw_frame(4);
    let raw_calib = input.calib.clone();
    // The same camera as plain intrinsics + extrinsic (camera 2's own frame).
    let cam_from_velo = raw_calib.camera_from_rect().unwrap() * raw_calib.rect_from_velo;
    let pinhole = Arc::new(
        CameraCalib::from_intrinsics(
            raw_calib.intrinsics_px(),
            cam_from_velo,
            Some(f.drive.size),
            "pinhole",
        )
        .unwrap(),
    );
    let dir = f.scratch("clouds");
    for (tag, calib) in [("raw", raw_calib), ("pinhole", pinhole)] {
        let frame = FrameInput {
            name: format!("frame4_{tag}"),
            calib: calib.clone(),
            ..input.clone()
        };
        let mut p = pred.predict(frame).unwrap();
        let writer = FrameWriter::new(
            &dir,
            OutputOptions::none().with_cloud_bin().with_cloud_ply(),
        );
        let written = writer.write(&mut p).unwrap();
        let valid = p.depth_m.as_slice().iter().filter(|&&d| d > 0.0).count();
        let bin = writer.cloud_bin_path(&p.name).unwrap();
        let n = assert_reprojects(&bin, &calib.image_from_velo, &p.depth_m);
        assert_eq!(n, valid, "{tag}: one point per depth pixel");
        assert_eq!(written.cloud_points, valid);
        let ply = std::fs::read(dir.join("cloud_ply").join(format!("{}.ply", p.name))).unwrap();
        let header = String::from_utf8_lossy(&ply[..300]);
        assert!(
            header.contains(&format!("element vertex {valid}")) && header.contains("red"),
            "{header}"
        );
    }
}

fn expect_err(r: Result<Prediction, InferError>) -> (InferError, String) {
    let e = r.expect_err("must fail");
    let s = e.to_string();
    (e, s)
}

#[test]
fn bad_inputs_are_errors_naming_the_file_and_problem() {
    let f = fixture();
    let pred = f.predictor(PredictorOptions::default());
    let good = load_raw_frame(2);

    // Image size vs S_rect_02.
    let small =
        image::imageops::resize(&good.image, 380, 128, image::imageops::FilterType::Triangle);
    let (e, s) = expect_err(pred.predict(FrameInput {
        image: small,
        ..good.clone()
    }));
    assert!(matches!(e, InferError::ImageSizeMismatch { .. }), "{s}");
    assert!(
        s.contains("calib_cam_to_cam.txt")
            && s.contains("S_rect_02")
            && s.contains("380x128")
            && s.contains("384x128")
            && s.contains("0000000002.png"),
        "{s}"
    );

    // Principal point outside the image.
    let calib = CameraCalib::from_intrinsics(
        [300.0, 300.0, 500.0, 64.0],
        good.calib.rect_from_velo,
        None,
        "my_camera.yaml",
    )
    .unwrap();
    let (e, s) = expect_err(pred.predict(FrameInput {
        calib: Arc::new(calib),
        ..good.clone()
    }));
    assert!(matches!(e, InferError::PrincipalPointOutside { .. }), "{s}");
    assert!(s.contains("my_camera.yaml") && s.contains("500.0"), "{s}");
    assert!(CameraCalib::from_intrinsics(
        [-1.0, 300.0, 100.0, 64.0],
        good.calib.rect_from_velo,
        None,
        "neg"
    )
    .is_err());

    // Empty and truncated scan files, named.
    let dir = f.scratch("bad_scans");
    let image_path = good.image_path.clone().unwrap();
    for (bytes, problem) in [
        (vec![], "empty scan"),
        (vec![0u8; 37], "not a multiple of 16"),
    ] {
        let scan = dir.join(format!("scan_{}.bin", bytes.len()));
        std::fs::write(&scan, &bytes).unwrap();
        let files = FrameFiles {
            name: "bad".into(),
            image: image_path.clone(),
            scan: scan.clone(),
            calib: CalibSource::Ready(good.calib.clone()),
        };
        let s = files.load().unwrap_err().to_string();
        assert!(
            s.contains(&*scan.to_string_lossy()) && s.contains(problem),
            "{s}"
        );
    }
    // A scan with no point in front of the camera, and an empty in-memory cloud.
    let behind = PointCloud::new(vec![[-5.0, 0.0, 0.0, 0.0], [-10.0, 1.0, 0.5, 0.0]]);
    let (e, s) = expect_err(pred.predict(FrameInput {
        cloud: behind,
        ..good.clone()
    }));
    assert!(matches!(e, InferError::EmptyScan { .. }), "{s}");
    assert!(
        s.contains("none of the 2 points projects") && s.contains("0000000002.bin"),
        "{s}"
    );
    let (e, s) = expect_err(pred.predict(FrameInput {
        cloud: PointCloud::default(),
        ..good.clone()
    }));
    assert!(
        matches!(e, InferError::EmptyScan { .. }) && s.contains("no points"),
        "{s}"
    );

    // A checkpoint whose metadata names another architecture than its weights.
    let ck = f.scratch("bad_ckpt");
    // The ~90 MB weights as a hard link (never written to); the metadata as a copy.
    let weights = "weights.safetensors";
    std::fs::hard_link(f.stage1.join(weights), ck.join(weights))
        .or_else(|_| std::fs::copy(f.stage1.join(weights), ck.join(weights)).map(|_| ()))
        .unwrap();
    std::fs::copy(f.stage1.join("checkpoint.json"), ck.join("checkpoint.json")).unwrap();
    let meta_path = ck.join("checkpoint.json");
    let mut j: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&meta_path).unwrap()).unwrap();
    j["architecture"]["fusion"] = "image_only".into();
    std::fs::write(&meta_path, serde_json::to_vec(&j).unwrap()).unwrap();
    let s = fd_infer::Predictor::load(&ck, PredictorOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        s.contains("weights.safetensors") && s.contains("unexpected") && s.contains("beam_encoder"),
        "{s}"
    );
    // Unreadable metadata.
    std::fs::write(&meta_path, b"{ not json").unwrap();
    let e = fd_infer::Predictor::load(&ck, PredictorOptions::default()).unwrap_err();
    let s = e.to_string();
    assert!(
        matches!(e, InferError::Checkpoint { .. }) && s.contains("checkpoint.json"),
        "{s}"
    );
}

#[test]
fn streaming_equals_one_by_one_and_reports_bad_frames_by_name() {
    let f = fixture();
    let pred = f.predictor(PredictorOptions {
        beams: BeamMode::Checkpoint,
        ..PredictorOptions::default()
    });
    let raw = f.raw();
    let frames: Vec<_> = [1, 2, 3, 4].map(|i| f.frame(i)).to_vec();
    let mut sources = FrameSource::kitti_raw(&raw, &frames);
    let missing = f.scratch("stream").join("missing.bin");
    sources.insert(
        2,
        FrameSource::Files(FrameFiles {
            name: "broken".into(),
            image: raw.image_path(&frames[0]).unwrap(),
            scan: missing.clone(),
            calib: CalibSource::KittiRawDir(raw.date_dir(frames[0].drive.date()), Camera::Left),
        }),
    );
    let out = f.scratch("stream_out");
    let writer = FrameWriter::new(&out, OutputOptions::none().with_depth_png());
    let mut seen = Vec::new();
    let mut depths = Vec::new();
    let summary = run_stream(
        &pred,
        sources,
        Some(&writer),
        &StreamOptions { prefetch: 2 },
        &mut |r| {
            seen.push((r.index, r.name.to_owned(), r.outcome.is_ok()));
            if let Ok((p, w)) = r.outcome {
                assert_eq!(w.paths.len(), 1);
                depths.push((p.name.clone(), p.depth_m.clone()));
            }
            ControlFlow::Continue(())
        },
    )
    .unwrap();
    assert_eq!(summary.frames, 5);
    assert_eq!(summary.succeeded, 4);
    assert_eq!(summary.failures.len(), 1);
    let fail = &summary.failures[0];
    assert_eq!((fail.index, fail.name.as_str()), (2, "broken"));
    assert!(fail.error.contains("missing.bin"), "{}", fail.error);
    let order: Vec<usize> = seen.iter().map(|s| s.0).collect();
    assert_eq!(order, vec![0, 1, 2, 3, 4]);
    assert!(summary.mean_timings.network > std::time::Duration::ZERO);

    for (frame, (name, streamed)) in frames.iter().zip(&depths) {
        assert_eq!(name, &raw_frame_name(frame));
        let one = pred
            .predict(
                FrameSource::KittiRaw {
                    raw: raw.clone(),
                    frame: frame.clone(),
                }
                .load()
                .unwrap(),
            )
            .unwrap();
        assert_eq!(&one.depth_m, streamed, "{name}");
        assert!(out.join("depth_png").join(format!("{name}.png")).is_file());
    }

    // A callback can stop the stream.
    let mut calls = 0;
    let s = run_stream(
        &pred,
        FrameSource::kitti_raw(&raw, &frames),
        None,
        &StreamOptions::default(),
        &mut |_| {
            calls += 1;
            ControlFlow::Break(())
        },
    )
    .unwrap();
    assert!(s.stopped && calls == 1 && s.succeeded == 1);
}

#[test]
fn stage2_checkpoint_uses_the_refined_metric_depth() {
    let f = fixture();
    tch::set_num_threads(1);
    let opts = PredictorOptions {
        beams: BeamMode::Checkpoint,
        ..PredictorOptions::default()
    };
    let refined = fd_infer::Predictor::load(&f.stage2, opts.clone()).unwrap();
    assert!(refined.uses_refine());
    let r = refined.predict(load_raw_frame(3)).unwrap();
    assert!(r.refined);
    // The same refined disparity as fd-train's stage-2 evaluation path.
    let meta = refined.meta();
    let cfg = DataConfig {
        input_hw: meta.input_hw,
        beams: meta.preprocessing.beams.clone(),
        lidar_alignment: meta.preprocessing.lidar_alignment,
        pdr_mode: meta.preprocessing.pdr_mode,
        ..DataConfig::default()
    };
    let sampler = BeamSampler::new(cfg.beams.clone()).unwrap();
    let ev = load_eval_frame(&f.raw(), &f.frame(3), &cfg, &sampler).unwrap();
    let train_disp =
        fd_train::stage2::predict_refined_disparity(&refined.model().nets, &ev, &cfg, Device::Cpu)
            .unwrap();
    for (a, b) in r.disparity_net.as_slice().iter().zip(train_disp.as_slice()) {
        assert!((a - b).abs() <= 1e-5 * b.abs(), "{a} vs {b}");
    }
    assert_eq!(r.metres_per_unit, 1.0);
    assert!(r
        .depth_m
        .as_slice()
        .iter()
        .all(|d| d.is_finite() && *d > 0.0));
    let initial = fd_infer::Predictor::load(
        &f.stage2,
        PredictorOptions {
            refine: false,
            ..opts
        },
    )
    .unwrap();
    let s1 = initial.predict(load_raw_frame(3)).unwrap();
    assert!(!s1.refined && s1.metres_per_unit == 26.0);
    assert_ne!(s1.depth_m, r.depth_m);
}

#[test]
fn gdc_pastes_the_lidar_and_lidar_scaling_matches_medians() {
    let f = fixture();
    let pred = f.predictor(PredictorOptions {
        beams: BeamMode::Checkpoint,
        gdc: Some(GdcParams::fusiondepth_beams()),
        ..PredictorOptions::default()
    });
    let p = pred.predict(load_raw_frame(5)).unwrap();
    let gdc = p.gdc.expect("GDC ran");
    assert!(p.network_depth_m.is_some());
    let mut lidar_px = 0;
    for (&l, &d) in p.lidar_native_m.as_slice().iter().zip(p.depth_m.as_slice()) {
        if l > 0.0 {
            assert_eq!(d, l);
            lidar_px += 1;
        }
    }
    assert!(lidar_px > 20 && gdc.anchors <= lidar_px);

    // The same correction on libtorch tensors (CPU here): the Rust solver's, up to rounding
    // carried through the early-stopped CG.
    let on_tensors = f.predictor(PredictorOptions {
        beams: BeamMode::Checkpoint,
        gdc: Some(GdcParams::fusiondepth_beams()),
        gdc_device: Some(tch::Device::Cpu),
        ..PredictorOptions::default()
    });
    let t = on_tensors.predict(load_raw_frame(5)).unwrap();
    let t_gdc = t.gdc.expect("GDC ran");
    assert_eq!((t_gdc.status, t_gdc.free), (gdc.status, gdc.free));
    assert!(t_gdc.iterations.abs_diff(gdc.iterations) <= 1);
    let diffs: Vec<f32> = t
        .depth_m
        .as_slice()
        .iter()
        .zip(p.depth_m.as_slice())
        .map(|(a, b)| (a - b).abs())
        .collect();
    let max = diffs.iter().fold(0.0f32, |m, &d| m.max(d));
    let mean = diffs.iter().sum::<f32>() / gdc.free.max(1) as f32;
    assert!(
        max <= 0.15 && mean <= 5e-3,
        "max {max} mean over free {mean}"
    );

    let scaled = f.predictor(PredictorOptions {
        beams: BeamMode::Checkpoint,
        scale: DepthScale::LidarMedian,
        ..PredictorOptions::default()
    });
    let p = scaled.predict(load_raw_frame(5)).unwrap();
    // The rule: medians over the LiDAR pixels (1 mm … 80 m) inside the Garg crop.
    let crop = fd_metrics::Crop::garg(p.lidar_native_m.size());
    let width = p.lidar_native_m.width();
    let (l, d): (Vec<f32>, Vec<f32>) = p
        .lidar_native_m
        .as_slice()
        .iter()
        .zip(p.depth_m.as_slice())
        .enumerate()
        .filter(|&(i, (&l, _))| l > 1e-3 && l < 80.0 && crop.contains(i / width, i % width))
        .map(|(_, (&l, &d))| (l, d))
        .unzip();
    let (ml, md) = (sorted_median(l), sorted_median(d));
    assert!(
        (ml - md).abs() < 1e-3 * ml,
        "LiDAR median {ml} vs depth median {md}"
    );
    assert!((p.metres_per_unit - 26.0).abs() > 1e-3);
}

/// Writes frames 0..3 of the synthetic drive as a KITTI object `training/` split.
fn object_layout(root: &std::path::Path) -> KittiObject {
    let f = fixture();
    let calib = f.raw().calibration(&f.drive.date).unwrap();
    let fmt = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:.12e}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    let mut text = String::new();
    for cam in Camera::ALL {
        let p = calib
            .camera(cam)
            .unwrap_or(calib.camera(Camera::Left).unwrap())
            .p_rect;
        let rows: Vec<f64> = (0..3)
            .flat_map(|r| (0..4).map(move |c| (r, c)))
            .map(|(r, c)| p[(r, c)])
            .collect();
        text.push_str(&format!("P{}: {}\n", cam.index(), fmt(&rows)));
    }
    let r: Vec<f64> = (0..3)
        .flat_map(|i| (0..3).map(move |j| (i, j)))
        .map(|(i, j)| calib.r_rect_00[(i, j)])
        .collect();
    text.push_str(&format!("R0_rect: {}\n", fmt(&r)));
    let t: Vec<f64> = (0..3)
        .flat_map(|i| (0..4).map(move |j| (i, j)))
        .map(|(i, j)| calib.cam0_from_velo[(i, j)])
        .collect();
    text.push_str(&format!("Tr_velo_to_cam: {}\n", fmt(&t)));
    let split = root.join("training");
    for d in ["image_2", "velodyne", "calib"] {
        std::fs::create_dir_all(split.join(d)).unwrap();
    }
    for id in 0..3u32 {
        std::fs::copy(
            f.drive.image_path(Camera::Left, id as usize),
            split.join("image_2").join(format!("{id:06}.png")),
        )
        .unwrap();
        std::fs::copy(
            f.raw().velodyne_path(&f.frame(id).drive, id),
            split.join("velodyne").join(format!("{id:06}.bin")),
        )
        .unwrap();
        std::fs::write(split.join("calib").join(format!("{id:06}.txt")), &text).unwrap();
    }
    KittiObject::new(root, ObjectSplit::Training)
}

#[test]
fn pseudo_lidar_export_over_an_object_layout() {
    let f = fixture();
    let dir = f.scratch("object");
    let obj = object_layout(&dir.join("kitti_object"));
    let pred = f.predictor(PredictorOptions {
        beams: BeamMode::Checkpoint,
        ..PredictorOptions::default()
    });
    let out = dir.join("export");
    let export = DetectionExport::default();
    let summary = export_detection(&pred, &obj, None, &out, &export, &mut |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
    assert_eq!(
        (summary.frames, summary.succeeded),
        (3, 3),
        "{:?}",
        summary.failures
    );
    for id in 0..3u32 {
        let png = out.join(format!("training/depth/{id:06}.png"));
        let bin = out.join(format!("training/pseudo-lidar_velodyne/{id:06}.bin"));
        let depth = read_depth_png(&png).unwrap();
        assert_eq!(depth.size(), ImageSize::new(384, 128));
        let calib = ObjectCalib::read(&obj.calib_path(id)).unwrap();
        let m = calib.image_from_velo(Camera::Left);
        // The PNG is quantised; compare against the in-memory prediction instead.
        let input = FrameSource::kitti_object(&obj, &[id], Camera::Left)
            .remove(0)
            .load()
            .unwrap();
        let p = pred.predict(input).unwrap();
        let n = assert_reprojects(&bin, &m, &p.depth_m);
        let valid = p.depth_m.as_slice().iter().filter(|&&d| d > 0.0).count();
        assert!(n > 0 && n <= valid);
        let scan = read_bin(&bin).unwrap();
        assert!(
            scan.cloud.points.iter().all(|q| q[2] < 1.0),
            "height filter"
        );
    }
}

#[test]
fn images_of_any_size_work_with_pinhole_calibrations() {
    let f = fixture();
    let pred = f.predictor(PredictorOptions::default());
    let good = load_raw_frame(6);
    let [fx, fy, cx, cy] = good.calib.intrinsics_px();
    let cam_from_velo = good.calib.camera_from_rect().unwrap() * good.calib.rect_from_velo;
    // Larger than twice the network size (no official padding exists) and smaller.
    for (w, h, alignment) in [
        (500u32, 160u32, LidarAlignment::Aligned),
        (300, 100, LidarAlignment::Pad),
    ] {
        let (sx, sy) = (f64::from(w) / 384.0, f64::from(h) / 128.0);
        let k = [
            fx * sx,
            fy * sy,
            (cx + 0.5) * sx - 0.5,
            (cy + 0.5) * sy - 0.5,
        ];
        let calib = CameraCalib::from_intrinsics(k, cam_from_velo, None, "scaled").unwrap();
        let image =
            image::imageops::resize(&good.image, w, h, image::imageops::FilterType::Triangle);
        let input = FrameInput::new("scaled", image, good.cloud.clone(), Arc::new(calib));
        let prepared = pred.prepare(input).unwrap();
        assert_eq!(prepared.lidar_alignment, alignment, "{w}x{h}");
        assert!(prepared.lidar_pixels_net > 20);
        let p = pred.predict_prepared(prepared).unwrap();
        assert_eq!(p.depth_m.size(), ImageSize::new(w as usize, h as usize));
        assert!(p
            .depth_m
            .as_slice()
            .iter()
            .all(|d| d.is_finite() && *d > 0.0));
    }
}
