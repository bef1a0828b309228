//! Shared fixture: one synthetic drive (128×384, 8 frames) and random-init checkpoints at
//! 64×192, built once per test binary under cargo's target tmp dir.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use fd_infer::{Predictor, PredictorOptions};
use fd_kitti::{Camera, DriveId, FrameRef, KittiRaw};
use fd_nn::checkpoint::Stage;
use fd_nn::{Architecture, CheckpointMeta, Fusion, FusionModel};
use fd_synth::{generate_drive, SynthConfig, SynthDrive};
use tch::Device;

pub struct Fixture {
    pub root: PathBuf,
    pub drive: SynthDrive,
    /// Stage-1 feature-fusion checkpoint (no pose, no refine).
    pub stage1: PathBuf,
    /// Stage-2 checkpoint with a RefineNet.
    pub stage2: PathBuf,
}

pub const INPUT_HW: [usize; 2] = [64, 192];

fn save(dir: &Path, arch: Architecture, stage: Stage, seed: i64) {
    tch::manual_seed(seed);
    let model = FusionModel::new(arch, Device::Cpu);
    let meta = CheckpointMeta::new(arch, INPUT_HW, stage);
    model.save_checkpoint(dir, &meta).expect("save checkpoint");
}

const PREFIX: &str = "fd-infer-fixture-";

/// Statics are never dropped, so each run's fixture (~200 MB of checkpoints) is removed by a
/// later run once its process is gone.
fn remove_stale_fixtures(tmp: &Path) {
    if !Path::new("/proc/self").exists() {
        return;
    }
    let Ok(entries) = std::fs::read_dir(tmp) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(pid) = name.to_str().and_then(|n| n.strip_prefix(PREFIX)) else {
            continue;
        };
        if !Path::new("/proc").join(pid).exists() {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}

pub fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        tch::set_num_threads(1);
        let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
        remove_stale_fixtures(&tmp);
        let root = tmp.join(format!("{PREFIX}{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let cfg = SynthConfig {
            frames: 8,
            seed: 11,
            width: 384,
            height: 128,
            ..SynthConfig::default()
        };
        let drive = generate_drive(&cfg, &root.join("kitti"), &|_, _| ()).expect("synthetic drive");
        let arch = Architecture::depth_only(Fusion::Feature);
        let stage1 = root.join("ckpt_stage1");
        save(&stage1, arch, Stage::Stage1, 5);
        let stage2 = root.join("ckpt_stage2");
        save(
            &stage2,
            Architecture {
                refine: true,
                ..arch
            },
            Stage::Stage2,
            6,
        );
        Fixture {
            root,
            drive,
            stage1,
            stage2,
        }
    })
}

impl Fixture {
    pub fn raw(&self) -> KittiRaw {
        KittiRaw::new(&self.drive.root)
    }

    pub fn frame(&self, index: u32) -> FrameRef {
        let drive =
            DriveId::parse(&format!("{}/{}", self.drive.date, self.drive.drive)).expect("drive id");
        FrameRef::new(drive, index, Camera::Left)
    }

    pub fn predictor(&self, opts: PredictorOptions) -> Predictor {
        tch::set_num_threads(1);
        Predictor::load(&self.stage1, opts).expect("predictor")
    }

    /// A fresh scratch folder for one test.
    pub fn scratch(&self, name: &str) -> PathBuf {
        let d = self.root.join("scratch").join(name);
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).expect("scratch dir");
        d
    }
}
