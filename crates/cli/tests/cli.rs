//! End-to-end tests of the `fusiondepth` binary on a small synthetic drive.

use std::path::Path;
use std::process::{Command, Output};

fn fusiondepth(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fusiondepth"))
        .args(args)
        .env("FUSIONDEPTH_LOG", "error")
        .output()
        .expect("running fusiondepth")
}

fn ok(args: &[&str]) -> String {
    let out = fusiondepth(args);
    assert!(
        out.status.success(),
        "fusiondepth {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

#[test]
fn pipeline_on_a_synthetic_drive() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("kitti");
    ok(&[
        "synth",
        "--out",
        s(&data),
        "--frames",
        "10",
        "--seed",
        "3",
        "--width",
        "416",
        "--height",
        "128",
    ]);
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
}

#[test]
fn bad_inputs_fail_with_the_file_named() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("kitti");
    ok(&[
        "synth",
        "--out",
        s(&data),
        "--frames",
        "8",
        "--width",
        "208",
        "--height",
        "64",
    ]);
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
