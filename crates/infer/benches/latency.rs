//! End-to-end latency per frame at 640×192 network input, stage by stage: read (PNG + .bin +
//! calibration), preprocess (Lanczos3 resize, 4-beam sub-sampling, projection, PDR), network
//! (random-init ResNet-18 FusionDepth DepthNet), upsample (cv2-bilinear disparity → metres at
//! 1242×375), GDC, write (PNG16 + npy + magma PNG + PLY + velodyne .bin), and the whole chain
//! with and without GDC. The frame is a synthetic KITTI-sized (1242×375) drive frame with a
//! simulated HDL-64E scan.
//!
//! The `completion_1216x352` group times a KITTI depth-completion frame the same way: a
//! 1216×352 val-selection crop of the drive with its full 64-beam `velodyne_raw` map (read: RGB
//! PNG + sparse PNG16 + intrinsics; preprocess: resize, sparse map → pad-and-pool → PDR; GDC with
//! the completion preset; write: the submission PNG16).
//!
//! `cargo bench -p fd-infer --bench latency [-- completion]`; torch threads from `FD_BENCH_THREADS` (default 1:
//! on a shared 2-core machine two OpenMP threads spin against other processes and the forward
//! takes several times longer), device from `FUSIONDEPTH_DEVICE` (default cpu).

use std::path::{Path, PathBuf};
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use fd_gdc::GdcParams;
use fd_infer::{
    load_completion_frame, BeamMode, CompletionSink, FrameSource, FrameWriter, OutputOptions,
    Prediction, PredictionSink, Predictor, PredictorOptions, PreparedFrame, StageTimings,
};
use fd_kitti::completion::{SubmissionWriter, KITTI_CROP};
use fd_kitti::{Camera, DriveId, FrameRef, KittiRaw};
use fd_nn::checkpoint::Stage;
use fd_nn::{Architecture, CheckpointMeta, Fusion, FusionModel};
use fd_synth::completion::{write_completion_layout, CompletionLayoutOptions};
use fd_synth::{generate_drive, SynthConfig, SynthDrive};

/// The drive and the checkpoint both groups use.
struct Setup {
    tmp: tempfile::TempDir,
    drive: SynthDrive,
    ckpt: PathBuf,
    threads: i32,
}

fn setup() -> Setup {
    let threads = std::env::var("FD_BENCH_THREADS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    tch::set_num_threads(threads);
    let tmp = tempfile::tempdir().expect("tempdir");
    let cfg = SynthConfig {
        frames: 8,
        seed: 3,
        ..SynthConfig::default()
    };
    let drive = generate_drive(&cfg, &tmp.path().join("kitti"), &|_, _| ()).expect("drive");
    let arch = Architecture::depth_only(Fusion::Feature);
    let ckpt = tmp.path().join("ckpt");
    tch::manual_seed(0);
    FusionModel::new(arch, tch::Device::Cpu)
        .save_checkpoint(&ckpt, &CheckpointMeta::new(arch, [192, 640], Stage::Stage1))
        .expect("checkpoint");
    Setup {
        tmp,
        drive,
        ckpt,
        threads,
    }
}

/// The checkpoint loaded with `opts`, and again with GDC post-processing by `gdc`.
fn predictors(ckpt: &Path, opts: PredictorOptions, gdc: GdcParams) -> (Predictor, Predictor) {
    let pred = Predictor::load(ckpt, opts.clone()).expect("predictor");
    let with_gdc = PredictorOptions {
        gdc: Some(gdc),
        ..opts
    };
    (pred, Predictor::load(ckpt, with_gdc).expect("predictor"))
}

/// Prints the mean stage times of the end-to-end runs.
fn print_stages(group: &str, runs: [(&str, StageTimings, u32); 2], threads: i32) {
    for (label, s, k) in runs {
        if k == 0 {
            continue;
        }
        let mean = s.div(k);
        let stages: Vec<String> = mean
            .stages()
            .iter()
            .map(|(name, d)| format!("{name} {:.1} ms", d.as_secs_f64() * 1e3))
            .collect();
        eprintln!(
            "{group} end-to-end ({label}, {k} runs, {threads} torch threads): total {:.1} ms = {}",
            mean.total().as_secs_f64() * 1e3,
            stages.join(", ")
        );
    }
}

/// Both groups on one drive and checkpoint (the temp folder goes when they are done).
fn all(c: &mut Criterion) {
    let setup = setup();
    latency(c, &setup);
    completion_latency(c, &setup);
}

fn latency(c: &mut Criterion, setup: &Setup) {
    let Setup {
        tmp,
        drive,
        ckpt,
        threads,
    } = setup;
    let threads = *threads;
    let device = fd_nn::device::device_from_env().expect("FUSIONDEPTH_DEVICE");
    let opts = PredictorOptions {
        device,
        beams: BeamMode::Checkpoint,
        ..PredictorOptions::default()
    };
    let (pred, pred_gdc) = predictors(ckpt, opts, GdcParams::fusiondepth_beams());
    let raw = KittiRaw::new(&drive.root);
    let drive_id = DriveId::parse(&format!("{}/{}", drive.date, drive.drive)).expect("drive id");
    let frame = FrameRef::new(drive_id, 4, Camera::Left);
    let source = FrameSource::KittiRaw {
        raw: raw.clone(),
        frame,
    };
    let writer = FrameWriter::new(tmp.path().join("out"), OutputOptions::all());

    stage_benches(
        c,
        &FrameBench {
            group: "latency_640x192",
            write_name: "write_all",
            pred: &pred,
            pred_gdc: &pred_gdc,
            read: &|| source.clone().load().expect("read"),
            prepare: &|p, input| p.prepare(input).expect("prepare"),
            predict: &|p, input| p.predict(input).expect("predict"),
            sink: &writer,
            threads,
        },
    );
}

fn completion_latency(c: &mut Criterion, setup: &Setup) {
    let Setup {
        tmp,
        drive,
        ckpt,
        threads,
    } = setup;
    let threads = *threads;
    let device = fd_nn::device::device_from_env().expect("FUSIONDEPTH_DEVICE");
    let layout_opts = CompletionLayoutOptions {
        train_frames: vec![],
        val_frames: vec![],
        selection_frames: vec![4],
        test_frames: vec![],
        ..CompletionLayoutOptions::for_drive(drive)
    };
    let layout = write_completion_layout(
        drive,
        &tmp.path().join("completion"),
        &layout_opts,
        &|_, _| (),
    )
    .expect("completion layout");
    let ds = layout.dataset();
    let frame = layout.selection[0].clone();
    let opts = PredictorOptions {
        device,
        ..PredictorOptions::default()
    };
    let (pred, pred_gdc) = predictors(ckpt, opts, GdcParams::completion());
    let sink = CompletionSink::new(
        SubmissionWriter::new(tmp.path().join("submission")),
        std::slice::from_ref(&frame),
    );

    let input = load_completion_frame(&ds, &frame).expect("frame");
    assert_eq!(input.image.dimensions(), (1216, 352));
    assert_eq!(input.sparse_native_m.size(), KITTI_CROP);
    let prepared = pred.prepare_sparse(input.clone()).expect("prepare");
    eprintln!(
        "completion frame: {} LiDAR pixels in the 1216x352 crop, {} in the 640x192 map",
        prepared.lidar_points, prepared.lidar_pixels_net
    );
    stage_benches(
        c,
        &FrameBench {
            group: "completion_1216x352",
            write_name: "write_submission",
            pred: &pred,
            pred_gdc: &pred_gdc,
            read: &|| load_completion_frame(&ds, &frame).expect("read"),
            prepare: &|p, input| p.prepare_sparse(input).expect("prepare"),
            predict: &|p, input| p.predict_sparse(input).expect("predict"),
            sink: &sink,
            threads,
        },
    );
}

/// One kind of frame: how it is read, preprocessed, predicted end to end and written.
struct FrameBench<'a, I> {
    group: &'static str,
    write_name: &'static str,
    pred: &'a Predictor,
    pred_gdc: &'a Predictor,
    read: &'a dyn Fn() -> I,
    prepare: &'a dyn Fn(&Predictor, I) -> PreparedFrame,
    predict: &'a dyn Fn(&Predictor, I) -> Prediction,
    sink: &'a dyn PredictionSink,
    threads: i32,
}

/// Each stage on its own (read, preprocess, network, upsample, GDC, write), then the whole
/// chain with and without GDC, whose mean stage times are printed.
fn stage_benches<I: Clone>(c: &mut Criterion, f: &FrameBench<'_, I>) {
    let input = (f.read)();
    let prepared = (f.prepare)(f.pred, input.clone());
    let (disp, mpu) = f.pred.network_disparity(&prepared).expect("network");
    let base = f.pred.predict_prepared(prepared.clone()).expect("predict");

    let mut g = c.benchmark_group(f.group);
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(4));
    g.bench_function("read", |b| b.iter(|| (f.read)()));
    g.bench_function("preprocess", |b| {
        b.iter(|| (f.prepare)(f.pred, input.clone()))
    });
    g.bench_function("network", |b| {
        b.iter(|| f.pred.network_disparity(&prepared).expect("network"))
    });
    for (name, p) in [("upsample", f.pred), ("gdc", f.pred_gdc)] {
        g.bench_function(name, |b| {
            b.iter(|| {
                p.finish(prepared.clone(), disp.clone(), mpu, StageTimings::default())
                    .expect(name)
            })
        });
    }
    g.bench_function(f.write_name, |b| {
        b.iter(|| {
            let mut p = base.clone();
            f.sink.write(&mut p).expect("write")
        })
    });
    let mut runs = [
        ("no GDC", StageTimings::default(), 0u32),
        ("GDC", StageTimings::default(), 0u32),
    ];
    for ((label, sums, n), p) in runs.iter_mut().zip([f.pred, f.pred_gdc]) {
        let name = if *label == "GDC" {
            "end_to_end_gdc"
        } else {
            "end_to_end"
        };
        g.bench_function(name, |b| {
            b.iter(|| {
                let mut out = (f.predict)(p, (f.read)());
                f.sink.write(&mut out).expect("write");
                sums.add(&out.timings);
                *n += 1;
            })
        });
    }
    g.finish();
    print_stages(f.group, runs, f.threads);
}

criterion_group!(benches, all);
criterion_main!(benches);
