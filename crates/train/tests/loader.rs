//! The loader: W workers writing samples straight into batch tensors give, batch for batch and
//! in epoch order, exactly what collating the samples one by one gives; a sample that fails is
//! delivered in its turn as an error naming its file, and loading stops there.

mod common;

use std::sync::Arc;

use common::synth;
use fd_kitti::KittiRaw;
use fd_train::data::{collate, epoch_batches, DataConfig, Loader, TrainBatch, TrainDataset};
use tch::Tensor;

fn dataset(drive: &fd_synth::SynthDrive, workers: usize) -> Arc<TrainDataset> {
    let data = DataConfig {
        input_hw: [64, 128],
        workers,
        prefetch: 1,
        ..DataConfig::default()
    };
    Arc::new(
        TrainDataset::from_split_file(
            KittiRaw::new(&drive.root),
            &drive.split_dir.join("train_files.txt"),
            data,
        )
        .unwrap(),
    )
}

fn same(a: &Tensor, b: &Tensor) -> bool {
    a.size() == b.size() && a.equal(b)
}

fn equal_batches(a: &TrainBatch, b: &TrainBatch) -> bool {
    let frames = |x: &fd_train::PerFrame<Tensor>, y: &fd_train::PerFrame<Tensor>| {
        x.as_array()
            .into_iter()
            .zip(y.as_array())
            .all(|(p, q)| same(p, q))
    };
    frames(&a.color, &b.color)
        && frames(&a.color_aug, &b.color_aug)
        && frames(&a.pdr, &b.pdr)
        && same(&a.lidar_div100, &b.lidar_div100)
        && (0..4).all(|s| {
            same(&a.color_pyramid[s], &b.color_pyramid[s])
                && same(&a.k[s], &b.k[s])
                && same(&a.inv_k[s], &b.inv_k[s])
        })
}

#[test]
fn batches_written_by_workers_equal_collated_samples_in_epoch_order() {
    let tmp = tempfile::tempdir().unwrap();
    let drive = synth::drive(&tmp.path().join("data"), 12, 256, 128);
    let (seed, epoch) = (5, 2);
    for workers in [1, 3] {
        let ds = dataset(&drive, workers);
        let batches = epoch_batches(ds.len(), 2, seed, epoch);
        assert!(batches.len() >= 3, "{} batches", batches.len());
        let loaded: Vec<TrainBatch> = Loader::start(ds.clone(), batches.clone(), seed, epoch)
            .unwrap()
            .map(|b| b.unwrap())
            .collect();
        assert_eq!(loaded.len(), batches.len());
        for (batch, idx) in loaded.iter().zip(&batches) {
            let samples: Vec<_> = idx
                .iter()
                .map(|&i| ds.sample(i, seed, epoch).unwrap())
                .collect();
            let want = collate(&samples, ds.config()).unwrap();
            assert!(
                equal_batches(batch, &want),
                "{workers} workers: batch {idx:?} differs from its collated samples"
            );
        }
        // Another epoch draws other augmentations.
        let other: Vec<TrainBatch> = Loader::start(ds.clone(), batches.clone(), seed, epoch + 1)
            .unwrap()
            .map(|b| b.unwrap())
            .collect();
        assert!(loaded
            .iter()
            .zip(&other)
            .any(|(a, b)| !same(&a.color_aug.cur, &b.color_aug.cur)));
    }
}

#[test]
fn a_failing_sample_is_delivered_in_its_turn_and_ends_the_epoch() {
    let tmp = tempfile::tempdir().unwrap();
    let drive = synth::drive(&tmp.path().join("data"), 12, 256, 128);
    let ds = dataset(&drive, 2);
    let batches = epoch_batches(ds.len(), 2, 1, 0);
    // The centre image of the first sample of a batch that no earlier batch reads.
    let reads = |i: usize, f: &fd_kitti::FrameRef| {
        let g = &ds.frames()[i];
        [g.neighbour(-1), Some(g.clone()), g.neighbour(1)].contains(&Some(f.clone()))
    };
    let (k, victim) = (1..batches.len())
        .map(|k| (k, ds.frames()[batches[k][0]].clone()))
        .find(|(k, f)| !batches[..*k].iter().flatten().any(|&i| reads(i, f)))
        .expect("a batch whose frame no earlier batch reads");
    let path = ds.raw().image_path(&victim).unwrap();
    std::fs::remove_file(&path).unwrap();
    let results: Vec<_> = Loader::start(ds, batches, 1, 0).unwrap().collect();
    assert_eq!(
        results.len(),
        k + 1,
        "{k} good batches, then the error, then nothing"
    );
    assert!(results[..k].iter().all(Result::is_ok));
    let err = results[k].as_ref().unwrap_err().to_string();
    let stem = path.file_stem().unwrap().to_string_lossy().to_string();
    assert!(err.contains(&stem), "{err}");
}
