//! End-to-end tests of the `fusiondepth` binary on a small synthetic drive.

use std::path::Path;
mod common;

use common::{fusiondepth, ok, refs, s};

/// `fusiondepth synth` into `data`: `frames` frames of `width`×`height`.
fn synth(data: &Path, frames: u32, seed: u64, width: u32, height: u32) {
    ok(&[
        "synth",
        "--out",
        s(data),
        "--frames",
        &frames.to_string(),
        "--seed",
        &seed.to_string(),
        "--width",
        &width.to_string(),
        "--height",
        &height.to_string(),
    ]);
}

#[test]
fn pipeline_on_a_synthetic_drive() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("kitti");
    synth(&data, 10, 3, 416, 128);
    let split = data.join("splits/synth/test_files.txt");
    assert!(split.is_file());
    ok(&["sparsify", "--data", s(&data), "--split", s(&split)]);
    let drive = data.join("2011_09_26/2011_09_26_drive_0001_sync");
    let four: Vec<_> = std::fs::read_dir(drive.join("4beam")).unwrap().collect();
    assert!(!four.is_empty(), "no 4-beam scans written");

    let gt = tmp.path().join("gt");
    ok(&[
        "export-gt",
        "--data",
        s(&data),
        "--split",
        s(&split),
        "--out",
        s(&gt),
    ]);
    let n_lines = std::fs::read_to_string(&split).unwrap().lines().count();
    assert!(gt.join("000000.npy").is_file());
    assert!(gt.join(format!("{:06}.npy", n_lines - 1)).is_file());

    let proj = tmp.path().join("proj");
    ok(&[
        "project",
        "--data",
        s(&data),
        "--split",
        s(&split),
        "--lidar-folder",
        "4beam",
        "--net-size",
        "208x64",
        "--out",
        s(&proj),
        "--format",
        "npy",
    ]);
    let map = fd_kitti::depth_io::read_depth(&proj.join("000000.npy")).unwrap();
    assert_eq!((map.width(), map.height()), (208, 64));
    assert!(
        map.count_valid() > 50,
        "only {} LiDAR pixels",
        map.count_valid()
    );

    let pdr = tmp.path().join("pdr");
    ok(&[
        "pdr",
        "--data",
        s(&data),
        "--split",
        s(&split),
        "--net-size",
        "208x64",
        "--out",
        s(&pdr),
    ]);
    assert!(pdr.join("000000.npy").is_file() && pdr.join("000000_pdr.png").is_file());

    // GT evaluated against itself is perfect; a prediction at half the depth has AbsRel 0.5
    // and is perfect again with median scaling.
    let abs_rel = |extra: &[&str]| -> f64 {
        let report = tmp.path().join("eval.json");
        let mut args = vec![
            "eval",
            "--gt",
            s(&gt),
            "--pred",
            s(&gt),
            "--json",
            s(&report),
        ];
        args.extend_from_slice(extra);
        let table = ok(&args);
        assert!(table.contains("abs_rel"), "{table}");
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
        json["summary"]["mean"]["abs_rel"].as_f64().unwrap()
    };
    let own = abs_rel(&["--scaling", "none"]);
    assert!(own.abs() < 1e-6, "self-evaluation abs_rel {own}");
    let half = abs_rel(&["--pred-scale", "0.5", "--scaling", "none"]);
    assert!(
        (half - 0.5).abs() < 1e-4,
        "half-depth prediction abs_rel {half}"
    );
    let scaled = abs_rel(&["--pred-scale", "0.5"]);
    assert!(
        scaled < 1e-3,
        "median-scaled half-depth prediction abs_rel {scaled}"
    );

    // A prediction with NaN is refused, naming the file and the count; one of another aspect
    // ratio is scored with a warning naming it.
    let preds = tmp.path().join("bad_preds");
    std::fs::create_dir_all(&preds).unwrap();
    for entry in std::fs::read_dir(&gt).unwrap() {
        let p = entry.unwrap().path();
        std::fs::copy(&p, preds.join(p.file_name().unwrap())).unwrap();
    }
    let first = preds.join("000000.npy");
    let mut nan = fd_kitti::depth_io::read_depth(&first).unwrap();
    for v in &mut nan.as_mut_slice()[100..103] {
        *v = f32::NAN;
    }
    fd_kitti::depth_io::write_depth_npy(&first, &nan).unwrap();
    let eval_preds = || fusiondepth(&["eval", "--gt", s(&gt), "--pred", s(&preds)]);
    let out = eval_preds();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("000000.npy") && err.contains("3 of 53248 prediction values are NaN"),
        "{err}"
    );
    let square =
        fd_geom::DepthMap::from_vec(fd_geom::ImageSize::new(10, 10), vec![5.0; 100]).unwrap();
    fd_kitti::depth_io::write_depth_npy(&first, &square).unwrap();
    let out = eval_preds();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("warning") && err.contains("000000.npy") && err.contains("10x10"),
        "{err}"
    );
}

#[test]
fn bad_inputs_fail_with_the_file_named() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("kitti");
    synth(&data, 8, 0, 208, 64);
    let split = data.join("splits/synth/test_files.txt");
    let line = std::fs::read_to_string(&split).unwrap();
    let frame: u32 = line.split_whitespace().nth(1).unwrap().parse().unwrap();
    let scan = data
        .join("2011_09_26/2011_09_26_drive_0001_sync/velodyne_points/data")
        .join(format!("{frame:010}.bin"));
    let bytes = std::fs::read(&scan).unwrap();
    std::fs::write(&scan, &bytes[..bytes.len() - 5]).unwrap();
    let out = fusiondepth(&["sparsify", "--data", s(&data), "--split", s(&split)]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&format!("{frame:010}.bin")) && err.contains("not a multiple of 16"),
        "{err}"
    );

    // A split line naming a frame that does not exist.
    let bad_split = tmp.path().join("bad.txt");
    std::fs::write(&bad_split, "2011_09_26/2011_09_26_drive_0001_sync 999 l\n").unwrap();
    let out = fusiondepth(&[
        "export-gt",
        "--data",
        s(&data),
        "--split",
        s(&bad_split),
        "--out",
        s(&tmp.path().join("gt")),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("0000000999.bin"), "{err}");

    // A malformed calibration file.
    let calib = data.join("2011_09_26/calib_velo_to_cam.txt");
    let text = std::fs::read_to_string(&calib).unwrap();
    std::fs::write(&calib, text.replace("T:", "T_broken:")).unwrap();
    let out = fusiondepth(&[
        "project",
        "--data",
        s(&data),
        "--split",
        s(&split),
        "--out",
        s(&tmp.path().join("p")),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("calib_velo_to_cam.txt") && err.contains("`T`"),
        "{err}"
    );
}

/// The `step_NNNNNNNN` checkpoint folders of a run.
fn checkpoints(run: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(run.join("checkpoints"))
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with("step_"))
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

#[test]
fn train_resume_and_evaluate_a_model() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("kitti");
    synth(&data, 10, 5, 384, 128);
    let splits = data.join("splits/synth");
    let run = tmp.path().join("run");

    // The effective configuration round-trips through TOML and is accepted back.
    let config = tmp.path().join("run.toml");
    let toml = ok(&[
        "train",
        "--data",
        s(&data),
        "--split",
        s(&splits.join("train_files.txt")),
        "--val-split",
        s(&splits.join("val_files.txt")),
        "--out",
        s(&run),
        "--size",
        "192x64",
        "--batch-size",
        "2",
        "--max-steps",
        "2",
        "--threads",
        "1",
        "--checkpoint-every",
        "2",
        "--val-every",
        "2",
        "--val-gt",
        "synth",
        "--print-config",
    ]);
    assert!(toml.contains("input_hw = [64, 192]"), "{toml}");
    std::fs::write(&config, &toml).unwrap();

    // One spelling printed, both accepted: `--fusion image_only` as well as `image-only` on the
    // command line, `"image-only"` as well as `"image_only"` in a configuration file.
    let image_only = ok(&[
        "train",
        "--config",
        s(&config),
        "--fusion",
        "image_only",
        "--print-config",
    ]);
    assert!(
        image_only.contains("fusion = \"image_only\""),
        "{image_only}"
    );
    let kebab = tmp.path().join("kebab.toml");
    std::fs::write(
        &kebab,
        image_only.replace("\"image_only\"", "\"image-only\""),
    )
    .unwrap();
    let back = ok(&["train", "--config", s(&kebab), "--print-config"]);
    assert!(back.contains("fusion = \"image_only\""), "{back}");
    assert!(
        checkpoints(&run).is_empty(),
        "--print-config must not train"
    );

    ok(&["train", "--config", s(&config)]);
    assert_eq!(checkpoints(&run), ["step_00000002"]);
    assert!(run.join("log.csv").is_file());
    assert!(run.join("loss_curve.png").is_file());

    // Resuming continues from step 2 to step 4 and keeps the first checkpoint.
    ok(&[
        "train",
        "--config",
        s(&config),
        "--resume",
        "--max-steps",
        "4",
    ]);
    let after = checkpoints(&run);
    assert!(
        after.first().map(String::as_str) == Some("step_00000002")
            && after.last().map(String::as_str) == Some("step_00000004"),
        "{after:?}"
    );

    let model = run.join("checkpoints/step_00000004");
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(model.join("checkpoint.json")).unwrap())
            .unwrap();
    assert_eq!(meta["step"], 4);
    assert_eq!(meta["input_hw"], serde_json::json!([64, 192]));
    assert_eq!(meta["preprocessing"]["metres_per_unit"], 26.0);

    let json = tmp.path().join("eval.json");
    let images = tmp.path().join("images");
    let test_split = splits.join("test_files.txt");
    let eval_args = |json: &Path| {
        vec![
            "eval".to_owned(),
            "--model".into(),
            s(&model).into(),
            "--data".into(),
            s(&data).into(),
            "--split".into(),
            s(&test_split).into(),
            "--gt-source".into(),
            "synth".into(),
            "--gdc".into(),
            "--threads".into(),
            "1".into(),
            "--json".into(),
            s(json).into(),
        ]
    };
    let mut args = eval_args(&json);
    args.extend(["--images", s(&images), "--num-images", "1"].map(String::from));
    let table = ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(table.contains("network + GDC"), "{table}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = report["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    let test_frames = std::fs::read_to_string(splits.join("test_files.txt"))
        .unwrap()
        .lines()
        .count();
    for row in rows {
        for protocol in ["median_gt", "metric", "median_lidar"] {
            let p = &row[protocol];
            assert_eq!(p["images"], test_frames as u64, "{row}");
            let abs_rel = p["mean"]["abs_rel"].as_f64().unwrap();
            assert!(abs_rel.is_finite() && abs_rel > 0.0, "{row}");
        }
    }
    // GDC pulls the barely trained network's metric depth towards the LiDAR.
    let metric_abs_rel = |i: usize| rows[i]["metric"]["mean"]["abs_rel"].as_f64().unwrap();
    assert!(
        metric_abs_rel(1) < metric_abs_rel(0),
        "GDC did not reduce the metric AbsRel: {report}"
    );
    for name in [
        "000000_rgb.png",
        "000000_net_depth.png",
        "000000_net_error.png",
        "000000_net_gdc_depth.png",
        "000000_gt.png",
    ] {
        assert!(images.join(name).is_file(), "missing image {name}");
    }
    // The same evaluation with GDC on libtorch tensors: the GDC row within 0.5 % of the Rust
    // solver's (the same correction up to rounding carried through the early-stopped CG).
    let json_tensor = tmp.path().join("eval_tensor.json");
    let mut args = eval_args(&json_tensor);
    args.extend(["--gdc-device", "cpu"].map(String::from));
    ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let tensor_report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json_tensor).unwrap()).unwrap();
    let tensor_abs_rel = tensor_report["rows"][1]["metric"]["mean"]["abs_rel"]
        .as_f64()
        .unwrap();
    assert!(
        (tensor_abs_rel - metric_abs_rel(1)).abs() <= 5e-3 * metric_abs_rel(1),
        "tensor GDC AbsRel {tensor_abs_rel} vs {}",
        metric_abs_rel(1)
    );
    infer_with(&model, &data, &splits, tmp.path());
    refine_with(&model, &data, &splits, tmp.path());
}

/// Stage 2 through the CLI: the GDC teacher of the training frames from the stage-1 model
/// (resumable), a short RefineNet run, and the evaluation of the stage-2 checkpoint.
fn refine_with(stage1: &Path, data: &Path, splits: &Path, tmp: &Path) {
    let teacher = tmp.join("teacher");
    let train_split = splits.join("train_files.txt");
    let gdc = |extra: &[&str]| {
        let mut args = vec![
            "gdc",
            "--model",
            s(stage1),
            "--data",
            s(data),
            "--split",
            s(&train_split),
            "--out",
            s(&teacher),
            "--threads",
            "1",
        ];
        args.extend_from_slice(extra);
        ok(&args)
    };
    let n = fd_kitti::split::read_split(&train_split)
        .unwrap()
        .frames()
        .count();
    let msg = gdc(&[]);
    assert!(
        msg.contains(&format!("{n} frames generated, 0 already cached")),
        "{msg}"
    );
    let msg = gdc(&[]);
    assert!(
        msg.contains(&format!("0 frames generated, {n} already cached")),
        "{msg}"
    );

    let run = tmp.join("stage2");
    ok(&[
        "refine",
        "--stage1",
        s(stage1),
        "--teacher",
        s(&teacher),
        "--data",
        s(data),
        "--split",
        s(&train_split),
        "--out",
        s(&run),
        "--batch-size",
        "2",
        "--max-steps",
        "2",
        "--lr",
        "1e-4",
        "--threads",
        "1",
        "--checkpoint-every",
        "2",
    ]);
    let model = run.join("checkpoints/step_00000002");
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(model.join("checkpoint.json")).unwrap())
            .unwrap();
    assert_eq!(meta["stage"], "stage2", "{meta}");
    assert_eq!(meta["architecture"]["refine"], true, "{meta}");
    let table = ok(&[
        "eval",
        "--model",
        s(&model),
        "--data",
        s(data),
        "--split",
        s(&splits.join("test_files.txt")),
        "--gt-source",
        "synth",
        "--threads",
        "1",
    ]);
    assert!(table.contains("1 m per network unit"), "{table}");
}

/// Runs `infer` with the trained model of `train_resume_and_evaluate_a_model` over the test split
/// and on one image + scan with plain intrinsics; checks the files agree with each other.
fn infer_with(model: &Path, data: &Path, splits: &Path, tmp: &Path) {
    let out = tmp.join("infer");
    let test_split = splits.join("test_files.txt");
    let infer_args = [
        "infer",
        "--model",
        s(model),
        "--data",
        s(data),
        "--split",
        s(&test_split),
        "--sample",
        "--threads",
        "1",
        "--png16",
        "--npy",
        "--bin",
        "--color",
        "--out",
        s(&out),
    ];
    let msg = ok(&infer_args);
    assert!(msg.contains("network"), "no stage timings: {msg}");
    let test_frames = fd_kitti::split::read_split(&splits.join("test_files.txt")).unwrap();
    let npys: Vec<_> = std::fs::read_dir(out.join("depth_npy"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(npys.len(), test_frames.frames().count());
    for npy in &npys {
        let stem = npy.file_stem().unwrap().to_str().unwrap();
        let exact = fd_kitti::depth_io::read_depth(npy).unwrap();
        let png =
            fd_kitti::depth_io::read_depth(&out.join(format!("depth_png/{stem}.png"))).unwrap();
        assert_eq!(exact.size(), png.size());
        for (&a, &b) in exact.as_slice().iter().zip(png.as_slice()) {
            if a > 0.0 && a < 255.0 {
                assert!(
                    (a - b).abs() <= 0.5 / 256.0 + 1e-6,
                    "{stem}: {a} vs PNG {b}"
                );
            }
        }
        assert!(out.join(format!("cloud_bin/{stem}.bin")).is_file());
        assert!(out.join(format!("depth_color/{stem}.png")).is_file());
    }

    // Two parts with --resume into one folder: the part whose frames are all there skips
    // them; a deleted output makes its frame (and only it) be predicted again.
    let total = npys.len();
    let gone = &npys[0];
    std::fs::remove_file(gone).unwrap();
    let mut resumed = 0;
    for k in ["0/2", "1/2"] {
        let msg = ok(&[&infer_args[..], &["--resume", "--shard", k]].concat());
        let skipped = msg.lines().find(|l| l.contains("already done"));
        if let Some(line) = skipped {
            resumed += line.split(' ').next().unwrap().parse::<usize>().unwrap();
        }
    }
    assert_eq!(resumed, total - 1, "one frame was missing its .npy");
    assert!(gone.is_file(), "{} was not written again", gone.display());

    // One image + scan with plain intrinsics and an extrinsic file: the same depth as through
    // the KITTI calibration files it was taken from.
    let first = test_frames.frames().next().unwrap().clone();
    let raw = fd_kitti::KittiRaw::new(data);
    let calib = raw.calibration(first.drive.date()).unwrap();
    let cam = calib.camera(fd_kitti::Camera::Left).unwrap();
    let p = cam.p_rect;
    let m = calib.image_from_velo(fd_kitti::Camera::Left).unwrap();
    // P = K·[I | K⁻¹·p₃] for KITTI's rectified cameras, so cam_from_velo = K⁻¹·(P·rect·velo).
    let (fx, fy, cx, cy) = (p[(0, 0)], p[(1, 1)], p[(0, 2)], p[(1, 2)]);
    let mut rows = Vec::new();
    for r in 0..3 {
        let row: Vec<f64> = (0..4)
            .map(|c| match r {
                0 => (m[(0, c)] - cx * m[(2, c)]) / fx,
                1 => (m[(1, c)] - cy * m[(2, c)]) / fy,
                _ => m[(2, c)],
            })
            .collect();
        rows.push(
            row.iter()
                .map(|v| format!("{v:.17e}"))
                .collect::<Vec<_>>()
                .join(" "),
        );
    }
    let ext = tmp.join("extrinsic.txt");
    std::fs::write(&ext, rows.join("\n")).unwrap();
    let drive_dir = raw.drive_dir(&first.drive);
    let image = drive_dir.join(format!("image_02/data/{:010}.png", first.frame));
    let scan = drive_dir.join(format!("velodyne_points/data/{:010}.bin", first.frame));
    let single = tmp.join("single");
    ok(&[
        "infer",
        "--model",
        s(model),
        "--image",
        s(&image),
        "--scan",
        s(&scan),
        "--intrinsics",
        &format!("{fx},{fy},{cx},{cy}"),
        "--extrinsic",
        s(&ext),
        "--sample",
        "--threads",
        "1",
        "--npy",
        "--out",
        s(&single),
    ]);
    let one =
        fd_kitti::depth_io::read_depth(&single.join(format!("depth_npy/{:010}.npy", first.frame)))
            .unwrap();
    let name = format!("{}_{:010}_l", first.drive.name(), first.frame);
    let via_split =
        fd_kitti::depth_io::read_depth(&out.join(format!("depth_npy/{name}.npy"))).unwrap();
    assert_eq!(one.size(), via_split.size());
    // Mean, not max: float rounding of the composed matrix may move a LiDAR point by a pixel.
    let mean_rel = one
        .as_slice()
        .iter()
        .zip(via_split.as_slice())
        .map(|(a, b)| f64::from(((a - b) / b.max(1e-3)).abs()))
        .sum::<f64>()
        / one.as_slice().len() as f64;
    assert!(
        mean_rel < 1e-3,
        "pinhole vs KITTI calibration: mean relative difference {mean_rel}"
    );

    // An image that does not match the calibration's size is refused, naming the image.
    let small = tmp.join("small.png");
    image::RgbImage::new(100, 50).save(&small).unwrap();
    let res = fusiondepth(&[
        "infer",
        "--model",
        s(model),
        "--image",
        s(&small),
        "--scan",
        s(&scan),
        "--calib-dir",
        s(&data.join(first.drive.date())),
        "--out",
        s(&tmp.join("bad")),
    ]);
    assert_eq!(res.status.code(), Some(2));
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(err.contains("small.png"), "{err}");
}

#[test]
fn train_and_eval_reject_bad_configurations() {
    let tmp = tempfile::tempdir().unwrap();
    let config = tmp.path().join("bad.toml");
    std::fs::write(&config, "seed = 1\nlearning_rate = 0.1\n").unwrap();
    let out = fusiondepth(&["train", "--config", s(&config)]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad.toml") && err.contains("learning_rate"),
        "{err}"
    );

    let missing = tmp.path().join("no_model");
    let out = fusiondepth(&[
        "eval",
        "--model",
        s(&missing),
        "--data",
        s(tmp.path()),
        "--split",
        s(&config),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no_model"), "{err}");
}

#[test]
fn gdc_batch_corrects_predictions_resumes_and_reports_bad_frames() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("kitti");
    synth(&data, 10, 4, 416, 128);
    let split = data.join("splits/synth/test_files.txt");
    let frames: Vec<_> = fd_kitti::split::read_split(&split)
        .unwrap()
        .frames()
        .cloned()
        .collect();
    assert!(frames.len() >= 2);
    let drive_dir = data.join("2011_09_26/2011_09_26_drive_0001_sync");
    let gt = |f: &fd_kitti::FrameRef| {
        fd_kitti::depth_io::read_depth_npy(
            &drive_dir
                .join("gt/depth_02")
                .join(format!("{:010}.npy", f.frame)),
        )
        .unwrap()
    };
    // The typical monocular error: right structure, wrong scale (GT × 1.25); frame 1's at half
    // resolution (the LiDAR is then projected with the camera scaled to it).
    const SCALE: f32 = 1.25;
    let pred = tmp.path().join("pred");
    std::fs::create_dir_all(&pred).unwrap();
    for (i, f) in frames.iter().enumerate() {
        let mut d = gt(f).scaled(SCALE);
        if i == 1 {
            let s = d.size();
            let half = fd_geom::ImageSize::new(s.width / 2, s.height / 2);
            d = fd_geom::DepthMap::from_vec(half, vec![12.0; half.area()]).unwrap();
        }
        fd_kitti::depth_io::write_depth_npy(&pred.join(format!("{i:06}.npy")), &d).unwrap();
    }
    let out = tmp.path().join("gdc");
    let args = [
        "gdc",
        "--data",
        s(&data),
        "--split",
        s(&split),
        "--pred",
        s(&pred),
        "--out",
        s(&out),
        "--png",
    ];
    let msg = ok(&args);
    assert!(
        msg.contains(&format!("{} frames corrected", frames.len())),
        "{msg}"
    );
    // GDC only touches pixels near the LiDAR's pitch band; those it changed must have moved
    // towards the GT, and there must be a fair number of them.
    let f0 = &frames[0];
    let gt0 = gt(f0);
    let corrected = fd_kitti::depth_io::read_depth(&out.join("000000.npy")).unwrap();
    let (mut before, mut after, mut n, mut with_gt) = (0.0f64, 0.0f64, 0usize, 0usize);
    for (&c, &g) in corrected.as_slice().iter().zip(gt0.as_slice()) {
        if g > 1.0 && g < 80.0 {
            with_gt += 1;
            if c != g * SCALE {
                before += f64::from((g * SCALE - g).abs() / g);
                after += f64::from((c - g).abs() / g);
                n += 1;
            }
        }
    }
    assert!(n * 20 > with_gt, "GDC changed only {n} of {with_gt} pixels");
    assert!(
        after < 0.5 * before,
        "GDC did not move the depth towards the LiDAR: AbsRel {:.3} -> {:.3} on {n} pixels",
        before / n as f64,
        after / n as f64
    );
    let half = fd_kitti::depth_io::read_depth(&out.join("000001.npy")).unwrap();
    assert_eq!(half.size().width, gt(&frames[1]).size().width / 2);
    assert!(out.join("000000.png").is_file());

    // Split over two parts into one folder (as a job array would, each with its own lock),
    // the split is covered exactly once, with the files of the whole run.
    let parts = tmp.path().join("gdc_parts");
    let mut part_args = args.to_vec();
    part_args[8] = s(&parts);
    for k in ["1/2", "0/2"] {
        let mut a = part_args.clone();
        a.extend(["--shard", k]);
        let msg = ok(&a);
        let expect = frames.len() / 2 + usize::from(k == "0/2" && frames.len() % 2 == 1);
        assert!(
            msg.contains(&format!("{expect} frames corrected")) && msg.contains("part "),
            "{k}: {msg}"
        );
    }
    let names = |dir: &std::path::Path| {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| !n.starts_with('.'))
            .collect();
        v.sort();
        v
    };
    assert_eq!(names(&parts), names(&out));
    for n in names(&out) {
        assert_eq!(
            std::fs::read(parts.join(&n)).unwrap(),
            std::fs::read(out.join(&n)).unwrap(),
            "{n}"
        );
    }
    let bad = fusiondepth(&[&part_args[..], &["--shard", "2/2"]].concat());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(!bad.status.success() && err.contains("2/2"), "{err}");

    // `--lidar-depth velo-x` gives GDC the official teacher's LiDAR map: velodyne x, which on
    // KITTI's calibration lies ≈ 0.27 m beyond camera z (the velodyne sits behind the camera).
    let out_velo = tmp.path().join("gdc_velo_x");
    let mut velo_args = args.to_vec();
    velo_args[8] = s(&out_velo);
    velo_args.extend(["--lidar-depth", "velo-x"]);
    ok(&velo_args);
    let velo = fd_kitti::depth_io::read_depth(&out_velo.join("000000.npy")).unwrap();
    let lidar_px: Vec<f32> = corrected
        .as_slice()
        .iter()
        .zip(velo.as_slice())
        .filter(|(c, v)| c != v)
        .map(|(c, v)| v - c)
        .collect();
    assert!(lidar_px.len() > 100, "{} pixels differ", lidar_px.len());
    let mut sorted = lidar_px.clone();
    sorted.sort_by(f32::total_cmp);
    let median = sorted[sorted.len() / 2];
    assert!(
        (0.1..0.5).contains(&median),
        "velo x − camera z: median {median} m"
    );

    // `--gdc-device cpu`: the libtorch GDC gives the Rust solver's correction (up to rounding
    // carried through the early-stopped CG).
    let out_tensor = tmp.path().join("gdc_tensor");
    let mut tensor_args = args.to_vec();
    tensor_args[8] = s(&out_tensor);
    tensor_args.extend(["--gdc-device", "cpu"]);
    let msg = ok(&tensor_args);
    assert!(
        msg.contains(&format!("{} frames corrected", frames.len())),
        "{msg}"
    );
    let tensor = fd_kitti::depth_io::read_depth(&out_tensor.join("000000.npy")).unwrap();
    let diffs: Vec<f32> = corrected
        .as_slice()
        .iter()
        .zip(tensor.as_slice())
        .map(|(a, b)| (a - b).abs())
        .collect();
    let max = diffs.iter().fold(0.0f32, |m, &d| m.max(d));
    let mean = diffs.iter().sum::<f32>() / diffs.len() as f32;
    assert!(max <= 0.15 && mean <= 1e-3, "max {max} mean {mean}");

    // A second run skips every finished frame.
    let msg = ok(&args);
    assert!(
        msg.contains("0 frames corrected")
            && msg.contains(&format!("{} already done", frames.len())),
        "{msg}"
    );

    // A truncated prediction fails that frame by name; the others are still written.
    std::fs::remove_dir_all(&out).unwrap();
    let bad = pred.join("000000.npy");
    let bytes = std::fs::read(&bad).unwrap();
    std::fs::write(&bad, &bytes[..bytes.len() / 2]).unwrap();
    let res = fusiondepth(&args);
    assert_eq!(res.status.code(), Some(2));
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(err.contains("000000.npy"), "{err}");
    assert!(out.join("000001.npy").is_file());
    assert!(!out.join("000000.npy").exists());
    // The summary does not count the failed frame as corrected, and the error names it once.
    let summary = String::from_utf8_lossy(&res.stdout);
    assert!(
        summary.contains(&format!("{} frames corrected", frames.len() - 1))
            && summary.contains("1 failed"),
        "{summary}"
    );
    let label = format!("{} {} ", f0.drive.folder(), f0.frame);
    let first = err
        .lines()
        .find(|l| l.contains("first:"))
        .expect("a final error line");
    assert_eq!(first.matches(&label).count(), 1, "{first}");
}

#[test]
fn eval_scores_submission_files_on_a_completion_val_selection() {
    use fd_kitti::completion::{submission_file_name, CompletionSet};
    let tmp = tempfile::tempdir().unwrap();
    // GT (and GT × 1.1) within the metrics' 80 m clamp, so only quantisation is left.
    let layout = common::completion_layout(tmp.path(), 2, |o| o.gt_max_depth_m = 70.0);
    let dataset = layout.dataset();
    let frames = dataset.frames(CompletionSet::ValSelection).unwrap();
    assert!(!frames.is_empty());
    // Submissions: the GT itself, and the GT 10 % too far.
    let write = |dir: &Path, factor: f32| {
        for f in &frames {
            let gt = dataset.read_gt(f).unwrap();
            fd_kitti::depth_io::write_depth_png(
                &dir.join(submission_file_name(f)),
                &gt.scaled(factor),
            )
            .unwrap();
        }
    };
    let (exact, far) = (tmp.path().join("exact"), tmp.path().join("far"));
    write(&exact, 1.0);
    write(&far, 1.1);
    let rmse_mm = |pred: &Path, scaling: &str| {
        let json = tmp.path().join("m.json");
        ok(&[
            "eval",
            "--completion-root",
            s(&layout.root),
            "--pred",
            s(pred),
            "--scaling",
            scaling,
            "--json",
            s(&json),
        ]);
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        assert_eq!(v["summary"]["images"], frames.len() as u64, "{v}");
        v["summary"]["mean"]["rmse_mm"].as_f64().unwrap()
    };
    let exact_mm = rmse_mm(&exact, "none");
    let far_mm = rmse_mm(&far, "none");
    let far_scaled_mm = rmse_mm(&far, "median");
    // 1/256 m quantisation bounds the exact error; 10 % is metres; median scaling undoes it.
    assert!(exact_mm < 3.0, "exact submission RMSE {exact_mm} mm");
    assert!(
        far_mm > 100.0 * exact_mm.max(1.0),
        "10 % too far: RMSE {far_mm} mm"
    );
    assert!(
        far_scaled_mm < 0.1 * far_mm,
        "median scaling left {far_scaled_mm} mm"
    );

    // A missing submission file is named.
    std::fs::remove_file(exact.join(submission_file_name(&frames[0]))).unwrap();
    let res = fusiondepth(&[
        "eval",
        "--completion-root",
        s(&layout.root),
        "--pred",
        s(&exact),
    ]);
    assert_eq!(res.status.code(), Some(2));
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(err.contains(&submission_file_name(&frames[0])), "{err}");
}

#[test]
fn train_in_depth_completion_mode_on_a_synthetic_layout() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, completion) = (tmp.path().join("kitti"), tmp.path().join("completion"));
    let out = ok(&[
        "synth",
        "--out",
        s(&data),
        "--frames",
        "10",
        "--width",
        "384",
        "--height",
        "128",
        "--completion",
        s(&completion),
        "--crop",
        "352x96",
    ]);
    assert!(out.contains("depth-completion layout"), "{out}");
    let run = tmp.path().join("run");
    let flags = |out: &Path| -> Vec<String> {
        let mut v: Vec<String> = [
            "train",
            "--data",
            s(&data),
            "--completion-root",
            s(&completion),
            "--size",
            "192x64",
            "--batch-size",
            "2",
            "--max-steps",
            "2",
            "--threads",
            "1",
            "--val-every",
            "2",
            "--out",
        ]
        .map(String::from)
        .to_vec();
        v.push(s(out).to_owned());
        v
    };
    let mut print = flags(&run);
    print.push("--print-config".into());
    let toml = ok(&refs(&print));
    assert!(
        toml.contains("[completion]") && toml.contains("crop_hw = [352, 1216]"),
        "{toml}"
    );
    // The crop of this small drive comes from a config file.
    let config = tmp.path().join("run.toml");
    std::fs::write(
        &config,
        toml.replace("crop_hw = [352, 1216]", "crop_hw = [96, 352]"),
    )
    .unwrap();
    ok(&["train", "--config", s(&config)]);
    assert_eq!(checkpoints(&run), ["step_00000002"]);
    let meta =
        std::fs::read_to_string(run.join("checkpoints/step_00000002/checkpoint.json")).unwrap();
    assert!(meta.contains("\"full_scan\""), "{meta}");
    let val = std::fs::read_to_string(run.join("val.jsonl")).unwrap();
    assert!(val.contains("rmse_mm") && val.contains("abs_rel"), "{val}");

    // Without the crop fitting the drive, the error names the frame and the sizes.
    let bad = fusiondepth(&refs(&flags(&tmp.path().join("bad"))));
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        err.contains("1216x352") || err.contains("1216×352"),
        "{err}"
    );
}

#[test]
fn a_redirected_log_has_no_colour_escapes() {
    let tmp = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_fusiondepth"))
        .args(["synth", "--out", s(&tmp.path().join("d")), "--frames", "8"])
        .args(["--width", "128", "--height", "64"])
        .env("FUSIONDEPTH_LOG", "info")
        .output()
        .unwrap();
    assert!(out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("INFO"), "no log line to look at: {err}");
    assert!(
        !err.contains('\u{1b}'),
        "colour escapes in a piped log: {err:?}"
    );
}
