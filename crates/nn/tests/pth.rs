//! The `.pth` reader on genuine PyTorch files: the fixture's `pose.pth`, and (when the project's
//! torch Python is installed) files torch writes at test time in both container formats.

mod common;

use std::path::Path;
use std::process::Command;

use common::*;
use fd_nn::checkpoint::{read_safetensors, read_state_dict, OfficialFolder, Stage};
use fd_nn::nets::DepthInput;
use fd_nn::pth::{read_pth, PthEntry, Value};
use fd_nn::raw::DType;
use fd_nn::{Architecture, FusionModel};
use tch::Kind;

#[test]
fn genuine_pose_pth_equals_the_bundle_and_reproduces_the_poses() {
    let Some(dir) = fixture() else { return };
    let pth = read_pth(&dir.join("pose.pth")).unwrap();
    let keys: Vec<&str> = pth.entries.iter().map(|(k, _)| k.as_str()).collect();
    let want_keys: Vec<String> = (0..4)
        .flat_map(|n| [format!("net.{n}.weight"), format!("net.{n}.bias")])
        .collect();
    assert_eq!(keys, want_keys, "README §3 key order");
    let (bundle, _) = read_safetensors(&dir.join(WEIGHTS)).unwrap();
    for (k, t) in pth.tensors() {
        assert_eq!(t.dtype, DType::F32, "{k}");
        let b = &bundle
            .iter()
            .find(|(n, _)| *n == format!("pose.{k}"))
            .unwrap()
            .1;
        assert_eq!(t.shape, b.shape, "{k}");
        // f16 → f32 widening is exact, so the values must agree bit for bit.
        assert_eq!(t.to_f64_vec(), b.to_f64_vec(), "{k}");
    }

    // The decoder loaded from the genuine file gives the same poses, bit for bit, as the one
    // rebuilt from the f16 bundle (same values: pose.pth holds them widened to f32). Parity of
    // those poses with the official outputs is `parity_eval`'s.
    let from_bundle = official_model(&dir);
    let mut model = official_model(&dir);
    let sd = read_state_dict(&dir.join("pose.pth")).unwrap();
    assert_eq!(model.load_stem("pose", &sd).unwrap(), 8);
    let x = inputs(&dir, Kind::Float);
    let predict = |m: &fd_nn::FusionModel| {
        let pose = m.nets.pose.as_ref().unwrap();
        let [prev, cur, next] = &x.color;
        let [pp, pc, pn] = &x.pdr;
        tch::no_grad(|| pose.predict_t([prev, cur, next], Some([pp, pc, pn]), false))
    };
    let (poses, want) = (predict(&model), predict(&from_bundle));
    for (tag, p, w) in [
        ("m1", &poses.prev, &want.prev),
        ("p1", &poses.next, &want.next),
    ] {
        assert!(p.axisangle.equal(&w.axisangle), "pose.pth axisangle.{tag}");
        assert!(
            p.translation.equal(&w.translation),
            "pose.pth translation.{tag}"
        );
        assert!(
            p.src_from_cur.equal(&w.src_from_cur),
            "pose.pth cam_T_cam.{tag}"
        );
    }
}

fn run_python(args: &[&str]) -> Option<()> {
    let py = torch_python()?;
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/make_pth.py");
    let out = Command::new(&py)
        .arg("-W")
        .arg("ignore")
        .arg(&script)
        .args(args)
        .output()
        .expect("running the torch Python");
    assert!(
        out.status.success(),
        "{} failed: {}",
        script.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    Some(())
}

#[test]
fn torch_written_files_round_trip_in_both_formats() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().to_str().unwrap();
    if run_python(&["dtypes", out]).is_none() {
        return;
    }
    let expected: serde_json::Value =
        serde_json::from_slice(&std::fs::read(tmp.path().join("expected.json")).unwrap()).unwrap();
    let expected = expected.as_object().unwrap();
    for file in ["zip.pth", "legacy.pth"] {
        let pth = read_pth(&tmp.path().join(file)).unwrap_or_else(|e| panic!("{file}: {e}"));
        let mut n = 0;
        for (k, want) in expected {
            let Some(PthEntry::Tensor(t)) = pth.get(k) else {
                panic!("{file}: `{k}` missing or not a tensor")
            };
            let dtype = match want["dtype"].as_str().unwrap() {
                "float32" => DType::F32,
                "float16" => DType::F16,
                "bfloat16" => DType::BF16,
                "float64" => DType::F64,
                "int64" => DType::I64,
                "int32" => DType::I32,
                "uint8" => DType::U8,
                "bool" => DType::Bool,
                other => panic!("unexpected dtype {other}"),
            };
            assert_eq!(t.dtype, dtype, "{file} {k}");
            let shape: Vec<usize> = want["shape"]
                .as_array()
                .unwrap()
                .iter()
                .map(|d| d.as_u64().unwrap() as usize)
                .collect();
            assert_eq!(t.shape, shape, "{file} {k}");
            let bytes: Vec<u8> = want["bytes"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_u64().unwrap() as u8)
                .collect();
            assert_eq!(t.data, bytes, "{file} {k}");
            n += 1;
        }
        assert_eq!(n, 14);
        assert_eq!(
            pth.get("height"),
            Some(&PthEntry::Other(Value::Int(96))),
            "{file}"
        );
        assert_eq!(
            pth.get("use_stereo"),
            Some(&PthEntry::Other(Value::Bool(false))),
            "{file}"
        );
        // Key order is the file's.
        assert_eq!(pth.entries.first().map(|(k, _)| k.as_str()), Some("f32"));
    }
}

#[test]
fn official_pth_folder_loads_and_reproduces_the_fused_disparities() {
    let Some(dir) = fixture() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let bundle = dir.join(WEIGHTS);
    if run_python(&[
        "official",
        bundle.to_str().unwrap(),
        tmp.path().to_str().unwrap(),
    ])
    .is_none()
    {
        return;
    }
    // `infer` loads any folder without flags: architecture and input size come from the files.
    let (model, meta) = FusionModel::load_any(tmp.path(), device()).unwrap();
    assert_eq!(meta.architecture, Architecture::default());
    assert_eq!(meta.input_hw, [96, 320]);
    assert_eq!(meta.stage, Stage::Stage2);
    // Bit for bit the networks rebuilt from the f16 bundle: the same values, so the same
    // outputs on any CPU (parity with the official outputs is `parity_eval`'s).
    let x = inputs(&dir, Kind::Float);
    let from_bundle = official_model(&dir);
    let forward = |m: &FusionModel| {
        tch::no_grad(|| {
            m.nets.depth.forward_t(
                &DepthInput {
                    color: &x.color[1],
                    pdr: Some(&x.pdr[1]),
                    lidar_div100: None,
                },
                false,
            )
        })
        .unwrap()
    };
    let (fwd, want) = (forward(&model), forward(&from_bundle));
    for s in 0..4 {
        assert!(
            fwd.out.disp[s].equal(&want.out.disp[s]),
            "official .pth folder disp_fused.s{s}"
        );
    }
    // A folder with a decoder but no encoder is refused, naming the file.
    std::fs::remove_file(tmp.path().join("encoder.pth")).unwrap();
    let err = OfficialFolder::read(tmp.path()).unwrap_err().to_string();
    assert!(err.contains("encoder.pth"), "{err}");
}

#[test]
fn corrupt_files_give_errors_naming_the_file() {
    let Some(dir) = fixture() else { return };
    let bytes = std::fs::read(dir.join("pose.pth")).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let cut = tmp.path().join("cut.pth");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let err = read_state_dict(&cut).unwrap_err();
    assert!(err.to_string().contains("cut.pth"), "{err}");
    let text = tmp.path().join("notes.pth");
    std::fs::write(&text, b"not a checkpoint").unwrap();
    let err = read_state_dict(&text).unwrap_err();
    assert!(err.to_string().contains("notes.pth"), "{err}");
}
