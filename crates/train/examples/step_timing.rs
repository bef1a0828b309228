//! Per-stage timing of one stage-1 training step on a small synthetic drive (CPU):
//! building one batch, forward, loss, backward and the Adam step, at 192×64 batch 4 and
//! 640×192 batch 2. Run with
//! `cargo run -p fd-train --release --example step_timing [-- THREADS [small]]`.

use std::time::Instant;

use fd_kitti::KittiRaw;
use fd_nn::FusionModel;
use fd_train::adam::Adam;
use fd_train::data::{collate, DataConfig, ResizeFilter, TrainDataset};
use fd_train::{stage1_forward, GridConvention, LossConfig};
use tch::Device;

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

fn main() {
    let threads: i32 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(2);
    tch::set_num_threads(threads);
    println!(
        "torch threads {} (interop {})",
        tch::get_num_threads(),
        tch::get_num_interop_threads()
    );
    let tmp = tempfile::tempdir().unwrap();
    let synth = fd_synth::SynthConfig {
        frames: 12,
        width: 384,
        height: 128,
        ..Default::default()
    };
    let drive = fd_synth::generate_drive(&synth, tmp.path(), &|_, _| ()).unwrap();
    let big = std::env::args().nth(2).as_deref() != Some("small");
    let configs: &[([usize; 2], usize)] = if big {
        &[([64, 192], 4), ([192, 640], 2)]
    } else {
        &[([64, 192], 4)]
    };
    for &(hw, bs) in configs {
        for filter in [ResizeFilter::Lanczos3, ResizeFilter::Triangle] {
            let data = DataConfig {
                workers: 1,
                resize: filter,
                input_hw: hw,
                ..DataConfig::default()
            };
            let ds = TrainDataset::from_split_file(
                KittiRaw::new(&drive.root),
                &drive.split_dir.join("train_files.txt"),
                data.clone(),
            )
            .unwrap();
            let t = Instant::now();
            let samples: Vec<_> = (0..bs).map(|i| ds.sample(i, 0, 0).unwrap()).collect();
            let t_samples = ms(t);
            let t = Instant::now();
            let _ = collate(&samples, &data).unwrap();
            println!(
                "{}x{} bs {bs} {filter:?}: samples {t_samples:.1} ms (1 thread), collate {:.1} ms",
                hw[1],
                hw[0],
                ms(t)
            );
        }
        let data = DataConfig {
            input_hw: hw,
            ..DataConfig::default()
        };
        let ds = TrainDataset::from_split_file(
            KittiRaw::new(&drive.root),
            &drive.split_dir.join("train_files.txt"),
            data.clone(),
        )
        .unwrap();
        let samples: Vec<_> = (0..bs).map(|i| ds.sample(i, 0, 0).unwrap()).collect();
        let batch = collate(&samples, &data).unwrap();
        tch::manual_seed(0);
        let model = FusionModel::new(
            fd_train::stage1::ModelConfig::default().architecture(),
            Device::Cpu,
        );
        let params = fd_train::adam::trainable(&model.vs);
        let n_params: i64 = params.values().map(|p| p.numel() as i64).sum();
        let mut opt = Adam::new(params, 1e-4);
        let mut acc = [0f64; 5];
        let reps = 4;
        for rep in 0..=reps {
            let t = Instant::now();
            let out = stage1_forward(
                &model.nets,
                &batch,
                &LossConfig::default(),
                GridConvention::Official,
                true,
            )
            .unwrap();
            let t_fwd = ms(t);
            let t = Instant::now();
            let loss = out.terms.total.double_value(&[]);
            let _ = out.terms.named();
            let t_read = ms(t);
            let t = Instant::now();
            opt.zero_grad();
            let t_zero = ms(t);
            let t = Instant::now();
            out.terms.total.backward();
            let t_bwd = ms(t);
            let t = Instant::now();
            opt.step();
            let t_adam = ms(t);
            if rep > 0 {
                for (a, v) in acc.iter_mut().zip([t_fwd, t_read, t_zero, t_bwd, t_adam]) {
                    *a += v / reps as f64;
                }
            } else {
                println!("  warm-up loss {loss:.4}");
            }
        }
        println!(
            "{}x{} bs {bs} ({n_params} params): forward+loss {:.0} ms, read terms {:.1} ms, zero_grad {:.1} ms, backward {:.0} ms, adam {:.0} ms, step total {:.0} ms => {:.2} samples/s",
            hw[1], hw[0], acc[0], acc[1], acc[2], acc[3], acc[4],
            acc.iter().sum::<f64>(),
            bs as f64 / (acc.iter().sum::<f64>() / 1e3)
        );
    }
}
