//! One table of the figures `scripts/gpu-check.sh` reports: stage-1 depth inference (image +
//! PDR encoders, fused decoder, eval mode, no grad) at batch 1 and 8, and one stage-1 training
//! step (DepthNet + PoseNet forward, the self-supervised losses, backward, Adam) at the official
//! batch of 12, all at 640×192 on `FUSIONDEPTH_DEVICE` (CPU when unset).
//!
//! `cargo bench -p fd-train --bench device_table`; `FD_TABLE_SIZE=WxH`, `FD_TABLE_RUNS=N` and
//! `FD_TABLE_TRAIN_BATCH=B` shrink it for a quick run on a CPU.

use std::time::Instant;

use fd_nn::nets::DepthInput;
use fd_nn::{Architecture, FusionModel};
use fd_train::adam::Adam;
use fd_train::{stage1_forward, GridConvention, LossConfig, PerFrame, TrainBatch};
use tch::{Device, Kind, Tensor};

fn env_or<T: std::str::FromStr>(key: &str, default: T) -> T {
    std::env::var(key)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn sync(device: Device) {
    if let Device::Cuda(i) = device {
        tch::Cuda::synchronize(i as i64);
    }
}

/// `(min, median)` milliseconds of `runs` calls after 3 warm-ups.
fn time_ms(runs: usize, device: Device, mut f: impl FnMut()) -> (f64, f64) {
    for _ in 0..3 {
        f();
    }
    sync(device);
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let start = Instant::now();
            f();
            sync(device);
            start.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    (t[0], t[t.len() / 2])
}

/// A batch of smooth random images, PDRs and a 5 % sparse LiDAR map (5–80 m) with KITTI's
/// normalised intrinsics: the shapes and value ranges of a real batch.
fn random_batch(b: i64, h: i64, w: i64, device: Device) -> TrainBatch {
    let opts = (Kind::Float, device);
    let image =
        || Tensor::rand([b, 3, h / 8, w / 8], opts).upsample_bilinear2d([h, w], false, None, None);
    let cur = image();
    let frames = PerFrame {
        prev: (&cur * 0.9 + image() * 0.1).clamp(0.0, 1.0),
        next: (&cur * 0.9 + image() * 0.1).clamp(0.0, 1.0),
        cur,
    };
    let pdr = || Tensor::rand([b, 2, h, w], opts) * 0.8;
    let mask = Tensor::rand([b, 1, h, w], opts)
        .lt(0.05)
        .to_kind(Kind::Float);
    let lidar_div100 = (Tensor::rand([b, 1, h, w], opts) * 0.75 + 0.05) * mask;
    let kmat = |s: usize, inverse: bool| {
        let (k, inv) = fd_nn::Intrinsics::KITTI.pixel_matrices([h as usize, w as usize], s);
        Tensor::from_slice(if inverse { &inv } else { &k })
            .view([1, 4, 4])
            .repeat([b, 1, 1])
            .to_device(device)
    };
    TrainBatch {
        color_pyramid: std::array::from_fn(|s| {
            frames
                .cur
                .upsample_bilinear2d([h >> s, w >> s], false, None, None)
        }),
        color_aug: frames.map(|t| t.shallow_clone()),
        pdr: PerFrame {
            prev: pdr(),
            cur: pdr(),
            next: pdr(),
        },
        color: frames,
        lidar_div100,
        k: std::array::from_fn(|s| kmat(s, false)),
        inv_k: std::array::from_fn(|s| kmat(s, true)),
    }
}

fn main() {
    let device = fd_nn::device::device_from_env().expect("FUSIONDEPTH_DEVICE");
    let size = parse_size(&std::env::var("FD_TABLE_SIZE").unwrap_or_else(|_| "640x192".into()));
    let (w, h) = size;
    let runs: usize = env_or("FD_TABLE_RUNS", 20);
    let train_batch: i64 = env_or("FD_TABLE_TRAIN_BATCH", 12);
    tch::manual_seed(0);
    let model = FusionModel::new(Architecture::default(), device);
    let mut rows: Vec<(String, f64, f64, i64)> = Vec::new();

    for b in [1i64, 8] {
        let x = random_batch(b, h, w, device);
        let (min, med) = time_ms(runs, device, || {
            let out = tch::no_grad(|| {
                model.nets.depth.forward_t(
                    &DepthInput {
                        color: &x.color.cur,
                        pdr: Some(&x.pdr.cur),
                        lidar_div100: None,
                    },
                    false,
                )
            })
            .expect("depth forward");
            drop(out);
        });
        rows.push((format!("stage-1 depth inference, batch {b}"), min, med, b));
    }

    let params = fd_train::adam::trainable(&model.vs);
    let mut opt = Adam::new(params, 1e-4);
    let batch = random_batch(train_batch, h, w, device);
    let loss = LossConfig::default();
    let train_runs = (runs / 2).max(3);
    let (min, med) = time_ms(train_runs, device, || {
        let out = stage1_forward(&model.nets, &batch, &loss, GridConvention::Official, true)
            .expect("stage-1 forward");
        opt.zero_grad();
        out.terms.total.backward();
        opt.step();
    });
    rows.push((
        format!("stage-1 training step, batch {train_batch}"),
        min,
        med,
        train_batch,
    ));

    println!(
        "device {device:?}, {w}x{h}, libtorch threads {}",
        tch::get_num_threads()
    );
    println!(
        "| {:<40} | {:>10} | {:>10} | {:>12} |",
        "what", "min ms", "median ms", "ms / sample"
    );
    println!("|{:-<42}|{:-<12}|{:-<12}|{:-<14}|", "", "", "", "");
    for (what, min, med, b) in &rows {
        println!(
            "| {what:<40} | {min:>10.2} | {med:>10.2} | {:>12.2} |",
            med / *b as f64
        );
    }
    println!("(GDC on libtorch: `cargo bench -p fd-gdc-torch --bench gdc_device`)");
}

/// `WxH` → `(W, H)`.
fn parse_size(s: &str) -> (i64, i64) {
    let (w, h) = s
        .split_once('x')
        .unwrap_or_else(|| panic!("FD_TABLE_SIZE `{s}` is not WxH"));
    let parse = |v: &str| -> i64 {
        v.parse()
            .unwrap_or_else(|_| panic!("FD_TABLE_SIZE `{s}` is not WxH"))
    };
    (parse(w), parse(h))
}
