//! Forward time of DepthNet (image + PDR encoders and the fused decoder) and of the RefineNet
//! decoder (given fused features and the 6-channel maps) at 192×640, batch 1, eval mode, no
//! grad; CPU unless `FUSIONDEPTH_DEVICE=cuda[:N]`. After criterion's figures it prints a
//! median-of-10 comparison with the same networks in PyTorch (benches/torch_forward.py) when the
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

struct Setup {
    model: FusionModel,
    color: Tensor,
    pdr: Tensor,
    fused: Features,
    maps: PerScale<Tensor>,
    device: Device,
}

fn setup() -> Setup {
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

fn median_ms(f: impl Fn()) -> f64 {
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
    (t[RUNS / 2 - 1] + t[RUNS / 2]) / 2.0
}

fn torch_python() -> Option<std::path::PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv-torch/bin/python");
    p.is_file().then_some(p)
}

fn compare(s: &Setup) {
    let threads = tch::get_num_threads();
    let ours = (median_ms(|| depthnet(s)), median_ms(|| refinenet(s)));
    println!(
        "\nfd-nn forward, {H}×{W}, batch 1, {:?}, {threads} threads, median of {RUNS}:",
        s.device
    );
    let Some(py) = torch_python().filter(|_| s.device == Device::Cpu) else {
        println!(
            "  DepthNet  {:8.1} ms\n  RefineNet {:8.1} ms",
            ours.0, ours.1
        );
        println!("  (no PyTorch comparison: CPU only, and needs .venv-torch from scripts/setup-torch.sh)");
        return;
    };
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
        .output();
    let theirs = out
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| serde_json::from_slice::<serde_json::Value>(&o.stdout).ok())
        .and_then(|j| {
            Some((
                j["depthnet_ms"].as_f64()?,
                j["refinenet_ms"].as_f64()?,
                j["torch"].as_str()?.to_owned(),
            ))
        });
    match theirs {
        Some((d, r, version)) => {
            println!(
                "  {:10} {:>10} {:>14} {:>7}",
                "", "tch (ms)", "PyTorch (ms)", "ratio"
            );
            println!(
                "  {:10} {:>10.1} {:>14.1} {:>7.2}",
                "DepthNet",
                ours.0,
                d,
                ours.0 / d
            );
            println!(
                "  {:10} {:>10.1} {:>14.1} {:>7.2}",
                "RefineNet",
                ours.1,
                r,
                ours.1 / r
            );
            println!("  (PyTorch {version}, same threads; ratio = tch / PyTorch, lower is faster)");
        }
        None => {
            println!(
                "  DepthNet  {:8.1} ms\n  RefineNet {:8.1} ms",
                ours.0, ours.1
            );
            println!("  (PyTorch comparison failed to run: {})", script.display());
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
