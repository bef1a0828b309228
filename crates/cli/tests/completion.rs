//! Depth-completion mode of the `fusiondepth` binary on a synthetic completion layout (a
//! 320×96 drive cropped to 300×80) with a random-init 64×192 full-scan checkpoint: `infer
//! --completion-root` writes submission PNG16s that `eval --completion-root --pred` scores as
//! `eval --model --completion-root` scores the in-memory predictions; the test set gives one
//! file per frame; a broken velodyne_raw PNG fails its frame by name and the rest are written.

use std::path::Path;
mod common;

use common::{fusiondepth, ok, s};

use fd_kitti::completion::{submission_file_name, CompletionSet};
use fd_nn::checkpoint::Stage;
use fd_nn::{Architecture, CheckpointMeta, Fusion, FusionModel, LidarInput};

/// The summary means of an `eval --json` report.
fn means(json: &Path) -> serde_json::Value {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap();
    v["summary"]["mean"].clone()
}

fn sorted_names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    v.sort();
    v
}

#[test]
fn infer_and_eval_on_a_completion_layout() {
    let tmp = tempfile::tempdir().unwrap();
    let layout = common::completion_layout(tmp.path(), 7, |o| o.selection_frames = vec![2, 5]);
    let root = s(&layout.root);

    let arch = Architecture::depth_only(Fusion::Feature);
    let model = tmp.path().join("ckpt");
    let mut meta = CheckpointMeta::new(arch, [64, 192], Stage::Stage1);
    meta.preprocessing.lidar_input = LidarInput::FullScan;
    tch::manual_seed(3);
    FusionModel::new(arch, tch::Device::Cpu)
        .save_checkpoint(&model, &meta)
        .unwrap();
    let model = s(&model);

    // Val selection: submission files, then scored from disk and from memory alike.
    let sub = tmp.path().join("val_sub");
    let colour = tmp.path().join("val_colour");
    let msg = ok(&[
        "infer",
        "--model",
        model,
        "--completion-root",
        root,
        "--set",
        "val_selection",
        "--out",
        s(&sub),
        "--colour",
        s(&colour),
        "--threads",
        "1",
    ]);
    assert!(msg.contains("frames/s") && msg.contains("network"), "{msg}");
    let selection = layout.frames(CompletionSet::ValSelection);
    let expected: Vec<String> = {
        let mut v: Vec<String> = selection.iter().map(submission_file_name).collect();
        v.sort();
        v
    };
    assert_eq!(sorted_names(&sub), expected);
    assert_eq!(sorted_names(&colour).len(), selection.len());

    let eval = |extra: &[&str], json: &Path| {
        let mut args = vec!["eval", "--completion-root", root, "--json", s(json)];
        args.extend_from_slice(extra);
        let table = ok(&args);
        assert!(table.contains("rmse_mm"), "{table}");
        means(json)
    };
    for scaling in ["median", "none"] {
        let from_files = eval(
            &["--pred", s(&sub), "--scaling", scaling],
            &tmp.path().join("files.json"),
        );
        let from_model = eval(
            &["--model", model, "--threads", "1", "--scaling", scaling],
            &tmp.path().join("model.json"),
        );
        for key in ["rmse_mm", "mae_mm", "irmse_per_km", "imae_per_km"] {
            let (a, b) = (
                from_files[key].as_f64().unwrap(),
                from_model[key].as_f64().unwrap(),
            );
            assert!(a > 0.0 && a.is_finite(), "{key} {a}");
            assert!(
                (a - b).abs() <= 1e-3 * b.abs(),
                "{scaling} {key}: PNG files {a} vs in memory {b}"
            );
        }
    }
    // GDC with the dense velodyne_raw pulls the random network's metric depth to the LiDAR.
    let plain = means(&tmp.path().join("model.json"))["rmse_mm"]
        .as_f64()
        .unwrap();
    let gdc = eval(
        &[
            "--model",
            model,
            "--threads",
            "1",
            "--scaling",
            "none",
            "--gdc",
        ],
        &tmp.path().join("gdc.json"),
    )["rmse_mm"]
        .as_f64()
        .unwrap();
    assert!(gdc < plain, "GDC RMSE {gdc} mm vs {plain} mm without");

    // Test set: one submission file per test frame, nothing else.
    let test_sub = tmp.path().join("test_sub");
    let msg = ok(&[
        "infer",
        "--model",
        model,
        "--completion-root",
        root,
        "--set",
        "test",
        "--out",
        s(&test_sub),
        "--threads",
        "1",
    ]);
    assert!(msg.contains("zip"), "{msg}");
    let test = layout.frames(CompletionSet::Test);
    assert!(!test.is_empty());
    let mut expected: Vec<String> = test.iter().map(submission_file_name).collect();
    expected.sort();
    assert_eq!(sorted_names(&test_sub), expected);

    // A truncated velodyne_raw PNG: that frame is named, the others are still written.
    let dataset = layout.dataset();
    let broken = dataset.sparse_path(&selection[1]);
    let bytes = std::fs::read(&broken).unwrap();
    std::fs::write(&broken, &bytes[..bytes.len() / 2]).unwrap();
    let out = tmp.path().join("broken_sub");
    let res = fusiondepth(&[
        "infer",
        "--model",
        model,
        "--completion-root",
        root,
        "--set",
        "val_selection",
        "--out",
        s(&out),
        "--threads",
        "1",
    ]);
    assert_eq!(res.status.code(), Some(2));
    let err = String::from_utf8_lossy(&res.stderr);
    let broken_name = broken.file_name().unwrap().to_str().unwrap();
    assert!(err.contains(broken_name), "{err}");
    let written = sorted_names(&out);
    assert_eq!(written.len(), selection.len() - 1, "{written:?}");
    assert!(!written.contains(&submission_file_name(&selection[1])));
}
