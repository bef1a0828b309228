//! Inference time per frame at 192×640, batch 1, of what `infer`, `eval --model` and the teacher
//! run ([`FusionNets::predict`]): stage 1 (image + PDR encoders, fused decoder) and stage 2
//! (encoders, image-only initial depth, refine maps, RefineNet decoder); beside them the former
//! paths (the full DepthNet forward with all four heads, as training runs it; the stage-2 path
//! that also ran the fused decoder and threw it away). CPU unless `FUSIONDEPTH_DEVICE=cuda[:N]`.
//! After criterion's figures it prints a min/median comparison (3 alternating rounds of 10
//! runs) with the same work in PyTorch (benches/torch_forward.py: the official inference, all
//! heads decoded) when the project's torch Python (`.venv-torch`, scripts/setup-torch.sh) is
//! present, with the load average before and after.
//!
//! `cargo bench -p fd-nn --bench forward`; threads from `FUSIONDEPTH_BENCH_THREADS`.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use criterion::Criterion;
use fd_nn::nets::DepthInput;
use fd_nn::refine::{refine_maps, RatioWindow};
use fd_nn::{Architecture, FusionModel, Intrinsics, IntrinsicsTensors, ModelInput, ModelOutput};
use fd_testutil::bench::load_average;
use tch::{Device, Kind, Tensor};

const H: i64 = 192;
const W: i64 = 640;
const RUNS: usize = 10;
const ROUNDS: usize = 3;

struct Setup {
    model: FusionModel,
    color: Tensor,
    pdr: Tensor,
    lidar_div100: Tensor,
    device: Device,
}

fn setup() -> Setup {
    if let Some(n) = std::env::var("FUSIONDEPTH_BENCH_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        tch::set_num_threads(n);
    }
    let device = fd_nn::device::device_from_env().expect("FUSIONDEPTH_DEVICE");
    tch::manual_seed(0);
    let arch = Architecture {
        pose: false,
        pose_pdr: false,
        ..Architecture::default()
    };
    let model = FusionModel::new(arch, device);
    let opts = (Kind::Float, device);
    // A sparse map as dense as 4 beams at 192×640 (about 2 % of the pixels), 5 to 80 m.
    let returns = Tensor::rand([1, 1, H, W], opts)
        .lt(0.02)
        .to_kind(Kind::Float);
    Setup {
        model,
        color: Tensor::rand([1, 3, H, W], opts),
        pdr: Tensor::rand([1, 2, H, W], opts),
        lidar_div100: (Tensor::rand([1, 1, H, W], opts) * 0.75 + 0.05) * returns,
        device,
    }
}

fn sync(device: Device) {
    if let Device::Cuda(i) = device {
        tch::Cuda::synchronize(i as i64);
    }
}

fn predict(s: &Setup, output: ModelOutput) {
    let input = ModelInput {
        color: &s.color,
        pdr: &s.pdr,
        lidar_div100: &s.lidar_div100,
        intrinsics: Intrinsics::KITTI,
    };
    let out = s.model.nets.predict(&input, output).expect("predict");
    drop(out);
    sync(s.device);
}

/// The stage-2 path before `FusionNets::predict` (what the predictor ran until 2026-12): the
/// full fused DepthNet forward whose output was thrown away, the image-only decode with all
/// four heads, the refine maps, the RefineNet decoder with all four heads.
fn former_stage2(s: &Setup) {
    let nets = &s.model.nets;
    let refine = nets.refine.as_ref().expect("RefineNet");
    let out = tch::no_grad(|| {
        let fwd = nets
            .depth
            .forward_t(
                &DepthInput {
                    color: &s.color,
                    pdr: Some(&s.pdr),
                    lidar_div100: None,
                },
                false,
            )
            .expect("depth forward");
        let initial = nets.depth.decode_image_only(&fwd.image);
        let hw = [H as usize, W as usize];
        let inv_k = Intrinsics::KITTI.inv_k_per_scale(hw, s.device);
        let maps = refine_maps(
            &initial.disp[0],
            &s.lidar_div100,
            &s.pdr,
            &inv_k,
            RatioWindow::for_input(hw),
        )
        .expect("refine maps");
        let fused = fwd.image.fused_sum(fwd.pdr.as_ref().expect("PDR features"));
        refine.forward(&fused, &maps.maps)
    });
    drop(out);
    sync(s.device);
}

fn full_forward(s: &Setup) {
    let out = tch::no_grad(|| {
        s.model.nets.depth.forward_t(
            &DepthInput {
                color: &s.color,
                pdr: Some(&s.pdr),
                lidar_div100: None,
            },
            false,
        )
    })
    .expect("depth forward");
    drop(out);
    sync(s.device);
}

/// `(min, median)` in ms over `RUNS` runs after 3 warm-ups. On a shared machine other load only
/// adds time, so the minimum is the fairer figure for a ratio; the median is the typical one.
fn timings_ms(f: impl Fn()) -> (f64, f64) {
    for _ in 0..3 {
        f();
    }
    let mut t: Vec<f64> = (0..RUNS)
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    (t[0], t[RUNS / 2])
}

fn torch_python() -> Option<std::path::PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv-torch/bin/python");
    p.is_file().then_some(p)
}

/// `(min, median)` ms.
type MinMedian = (f64, f64);
/// PyTorch's stage-1 and stage-2 timings and its version.
type TorchTimings = (MinMedian, MinMedian, String);

/// PyTorch's timings, when its Python is present.
fn torch_timings(threads: i32) -> Option<TorchTimings> {
    let py = torch_python()?;
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/torch_forward.py");
    let out = Command::new(py)
        .args(["-W", "ignore"])
        .arg(&script)
        .args([
            threads.to_string(),
            H.to_string(),
            W.to_string(),
            RUNS.to_string(),
        ])
        .output()
        .ok()?;
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).ok()?;
    let pair = |k: &str| Some((j[k]["min"].as_f64()?, j[k]["median"].as_f64()?));
    Some((
        pair("stage1_ms")?,
        pair("stage2_ms")?,
        j["torch"].as_str()?.to_owned(),
    ))
}

/// Element-wise (min of mins, min of medians) over rounds.
fn best(a: (f64, f64), b: (f64, f64)) -> (f64, f64) {
    (a.0.min(b.0), a.1.min(b.1))
}

fn compare(s: &Setup) {
    let threads = tch::get_num_threads();
    let load_before = load_average();
    // Alternate tch and PyTorch in a few rounds so a burst of other load on a shared machine
    // does not land on one side only.
    let inf = (f64::INFINITY, f64::INFINITY);
    let (mut stage1, mut stage2, mut full, mut former2) = (inf, inf, inf, inf);
    let mut torch: Option<TorchTimings> = None;
    for _ in 0..ROUNDS {
        stage1 = best(stage1, timings_ms(|| predict(s, ModelOutput::Stage1)));
        stage2 = best(stage2, timings_ms(|| predict(s, ModelOutput::Refined)));
        full = best(full, timings_ms(|| full_forward(s)));
        former2 = best(former2, timings_ms(|| former_stage2(s)));
        if s.device == Device::Cpu {
            if let Some((d, r, v)) = torch_timings(threads) {
                torch = Some(match torch {
                    Some((d0, r0, _)) => (best(d0, d), best(r0, r), v),
                    None => (d, r, v),
                });
            }
        }
    }
    println!(
        "\ninference at {H}×{W}, batch 1, {:?}, {threads} threads, best of {ROUNDS} rounds × {RUNS} runs (min / median ms), load average {load_before} → {}:",
        s.device,
        load_average()
    );
    match torch {
        Some((d, r, version)) => {
            println!(
                "  {:24} {:>18} {:>18} {:>12}",
                "", "tch", "PyTorch", "ratio(min)"
            );
            for (name, ours, py) in [
                ("stage 1 (predict)", stage1, d),
                ("stage 2 (predict)", stage2, r),
            ] {
                println!(
                    "  {name:24} {:>8.1} / {:>7.1} {:>8.1} / {:>7.1} {:>12.2}",
                    ours.0,
                    ours.1,
                    py.0,
                    py.1,
                    ours.0 / py.0
                );
            }
            for (name, ours, py) in [
                ("stage 1, former path", full, d),
                ("stage 2, former path", former2, r),
            ] {
                println!(
                    "  {name:24} {:>8.1} / {:>7.1} {:>18} {:>12.2}",
                    ours.0,
                    ours.1,
                    "",
                    ours.0 / py.0
                );
            }
            println!("  (PyTorch {version} from .venv-torch, same threads; ratio = tch / PyTorch)");
        }
        None => {
            for (name, ours) in [
                ("stage 1 (predict)", stage1),
                ("stage 2 (predict)", stage2),
                ("stage 1, former path", full),
                ("stage 2, former path", former2),
            ] {
                println!("  {name:24} {:>8.1} / {:>7.1}", ours.0, ours.1);
            }
            println!(
                "  (no PyTorch comparison: needs CPU and .venv-torch from scripts/setup-torch.sh)"
            );
        }
    }
}

fn main() {
    let s = setup();
    let mut c = Criterion::default().sample_size(10).configure_from_args();
    {
        let mut g = c.benchmark_group("inference_192x640_b1");
        g.bench_function("stage1_predict", |b| {
            b.iter(|| predict(&s, ModelOutput::Stage1))
        });
        g.bench_function("stage2_predict", |b| {
            b.iter(|| predict(&s, ModelOutput::Refined))
        });
        g.bench_function("stage1_former_all_heads", |b| b.iter(|| full_forward(&s)));
        g.bench_function("stage2_former_double_decode", |b| {
            b.iter(|| former_stage2(&s))
        });
        g.finish();
    }
    c.final_summary();
    // `cargo bench -- --list` / `--test` only check the harness; time only on a real run.
    let args: Vec<String> = std::env::args().collect();
    if !args.iter().any(|a| a == "--list" || a == "--test") {
        compare(&s);
    }
}
