//! Forward time of DepthNet (image + PDR encoders and the fused decoder) and of the RefineNet
//! decoder (given fused features and the 6-channel maps) at 192×640, batch 1, eval mode, no
//! grad; CPU unless `FUSIONDEPTH_DEVICE=cuda[:N]`. After criterion's figures it prints a
//! min/median comparison (3 alternating rounds of 10 runs) with the same networks in PyTorch (benches/torch_forward.py) when the
//! project's torch Python (`.venv-torch`, scripts/setup-torch.sh) is present.
//!
//! `cargo bench -p fd-nn --bench forward`

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use criterion::Criterion;
use fd_nn::nets::DepthInput;
use fd_nn::{Architecture, Features, FusionModel, PerScale};
use tch::{Device, Kind, Tensor};

const H: i64 = 192;
const W: i64 = 640;
const RUNS: usize = 10;
const ROUNDS: usize = 3;

struct Setup {
    model: FusionModel,
    color: Tensor,
    pdr: Tensor,
    fused: Features,
    maps: PerScale<Tensor>,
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
    let color = Tensor::rand([1, 3, H, W], opts);
    let pdr = Tensor::rand([1, 2, H, W], opts);
    let fwd = tch::no_grad(|| {
        model.nets.depth.forward_t(
            &DepthInput {
                color: &color,
                pdr: Some(&pdr),
                lidar_div100: None,
            },
            false,
        )
    })
    .expect("depth forward");
    let fused = fwd.image.fused_sum(fwd.pdr.as_ref().expect("PDR features"));
    let maps = std::array::from_fn(|s| Tensor::rand([1, 6, H >> s, W >> s], opts));
    Setup {
        model,
        color,
        pdr,
        fused,
        maps,
        device,
    }
}

fn sync(device: Device) {
    if let Device::Cuda(i) = device {
        tch::Cuda::synchronize(i as i64);
    }
}

fn depthnet(s: &Setup) {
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

fn refinenet(s: &Setup) {
    let refine = s.model.nets.refine.as_ref().expect("refine net");
    let out = tch::no_grad(|| refine.forward(&s.fused, &s.maps));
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
/// PyTorch's DepthNet and RefineNet timings and its version.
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
        pair("depthnet_ms")?,
        pair("refinenet_ms")?,
        j["torch"].as_str()?.to_owned(),
    ))
}

/// Element-wise (min of mins, min of medians) over rounds.
fn best(a: (f64, f64), b: (f64, f64)) -> (f64, f64) {
    (a.0.min(b.0), a.1.min(b.1))
}

fn compare(s: &Setup) {
    let threads = tch::get_num_threads();
    // Alternate tch and PyTorch in a few rounds so a burst of other load on a shared machine
    // does not land on one side only.
    let inf = (f64::INFINITY, f64::INFINITY);
    let (mut depth, mut refine) = (inf, inf);
    let mut torch: Option<TorchTimings> = None;
    for _ in 0..ROUNDS {
        depth = best(depth, timings_ms(|| depthnet(s)));
        refine = best(refine, timings_ms(|| refinenet(s)));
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
        "\nforward at {H}×{W}, batch 1, {:?}, {threads} threads, best of {ROUNDS} rounds × {RUNS} runs (min / median ms):",
        s.device
    );
    match torch {
        Some((d, r, version)) => {
            println!(
                "  {:10} {:>18} {:>18} {:>12}",
                "", "tch", "PyTorch", "ratio(min)"
            );
            for (name, ours, py) in [("DepthNet", depth, d), ("RefineNet", refine, r)] {
                println!(
                    "  {name:10} {:>8.1} / {:>7.1} {:>8.1} / {:>7.1} {:>12.2}",
                    ours.0,
                    ours.1,
                    py.0,
                    py.1,
                    ours.0 / py.0
                );
            }
            println!("  (PyTorch {version} from .venv-torch, same threads; ratio = tch / PyTorch)");
        }
        None => {
            for (name, ours) in [("DepthNet", depth), ("RefineNet", refine)] {
                println!("  {name:10} {:>8.1} / {:>7.1}", ours.0, ours.1);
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
        let mut g = c.benchmark_group("forward_192x640_b1");
        g.bench_function("depthnet", |b| b.iter(|| depthnet(&s)));
        g.bench_function("refinenet", |b| b.iter(|| refinenet(&s)));
        g.finish();
    }
    c.final_summary();
    // `cargo bench -- --list` / `--test` only check the harness; time only on a real run.
    let args: Vec<String> = std::env::args().collect();
    if !args.iter().any(|a| a == "--list" || a == "--test") {
        compare(&s);
    }
}
