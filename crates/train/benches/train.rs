//! Data pipeline samples/s (native 1242×375 synthetic drive → 640×192 triplets with LiDAR map
//! and PDRs, on the loader's worker threads) and one training step at 640×192, batch 2, CPU.

use std::ops::ControlFlow;
use std::sync::Arc;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use fd_kitti::KittiRaw;
use fd_nn::FusionModel;
use fd_train::adam::Adam;
use fd_train::data::{collate, epoch_batches, DataConfig, Loader, TrainDataset};
use fd_train::{stage1_forward, GridConvention, LossConfig};
use tch::Device;

fn bench(c: &mut Criterion) {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = fd_synth::SynthConfig {
        frames: 12,
        ..fd_synth::SynthConfig::default()
    };
    let drive = fd_synth::generate_drive(&cfg, tmp.path(), &|_, _| ()).unwrap();
    let data = DataConfig {
        workers: 2,
        ..DataConfig::default()
    };
    let ds = Arc::new(
        TrainDataset::from_split_file(
            KittiRaw::new(&drive.root),
            &drive.split_dir.join("train_files.txt"),
            data.clone(),
        )
        .unwrap(),
    );
    let n = ds.len().min(8);
    let mut g = c.benchmark_group("pipeline");
    g.sample_size(10);
    g.throughput(Throughput::Elements(n as u64));
    g.bench_function("640x192_triplets_2_workers", |b| {
        b.iter(|| {
            let batches = epoch_batches(n, 2, 0, 0);
            let loader = Loader::start(ds.clone(), batches, 0, 0).unwrap();
            for batch in loader {
                batch.unwrap();
            }
        })
    });
    g.finish();

    tch::set_num_threads(2);
    let samples: Vec<_> = (0..2).map(|i| ds.sample(i, 0, 0).unwrap()).collect();
    let batch = collate(&samples, &data).unwrap();
    tch::manual_seed(0);
    let model = FusionModel::new(
        fd_train::stage1::ModelConfig::default().architecture(),
        Device::Cpu,
    );
    let params = fd_train::adam::trainable(&model.vs);
    let mut opt = Adam::new(params, 1e-4);
    let mut g = c.benchmark_group("train_step");
    g.sample_size(10);
    g.bench_function("640x192_batch2_cpu", |b| {
        b.iter(|| {
            let out = stage1_forward(
                &model.nets,
                &batch,
                &LossConfig::default(),
                GridConvention::Official,
                true,
            )
            .unwrap();
            opt.zero_grad();
            out.terms.total.backward();
            opt.step();
            ControlFlow::<()>::Continue(())
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
