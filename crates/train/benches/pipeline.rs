//! The training data pipeline at real size, on a synthetic 1242×375 drive stored as PNG and as
//! JPEG (quality 92, monodepth2's conversion):
//! - samples/s of one core (`TrainDataset::sample_into` on one thread with its scratch, what a
//!   loader worker does) over a shuffled epoch, with the frame cache off, bounded to 1/8 of the
//!   frames (a 2 GiB cache against KITTI's ~40 000 Eigen-Zhou frames; the second epoch, with
//!   the epoch's order planned as the loader plans it), and holding the whole set (a second
//!   epoch);
//! - the `Loader` (batches written into their tensors) at 1 and N workers, cache off, and the
//!   scaling between them;
//! - the cache hit rate of each run and the peak RSS.
//!
//! `cargo bench -p fd-train --bench pipeline`. Settings: `FD_BENCH_FRAMES` (default 120),
//! `FD_BENCH_WORKERS` (default the core count), `FD_BENCH_NOISE` (camera noise in ± levels that
//! brings the renderer's PNGs to KITTI's ~800 KiB, default 4), `FD_BENCH_DIR` (keep the drive
//! there and reuse it; default a temporary folder).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use fd_kitti::{ImageExt, ImagePolicy, KittiRaw};
use fd_testutil::bench::{load_average, peak_rss_mib};
use fd_train::data::{epoch_batches, epoch_order, DataConfig, Loader, TrainDataset, TrainSample};

/// The allocator the `fusiondepth` binary uses (see its main.rs).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn env_usize(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Adds camera noise to every `.png` of the drive's camera folders (uniform in ±`noise` levels,
/// from a fixed hash, so runs are comparable): the renderer's images are smoother than a real
/// camera's and compress (so decode) far better than KITTI's PNGs. Then writes a `.jpg`
/// (quality 92) beside each.
fn add_noise_and_jpegs(drive_dir: &Path, noise: i32) {
    for cam in ["image_02", "image_03"] {
        let dir = drive_dir.join(cam).join("data");
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.extension().is_some_and(|x| x == "png") {
                let mut img = fd_kitti::image_io::read_rgb(&p).expect("synthetic PNG");
                if noise > 0 {
                    let mut h: u64 = p.to_string_lossy().bytes().map(u64::from).sum();
                    for v in img.iter_mut() {
                        h = h
                            .wrapping_mul(6364136223846793005)
                            .wrapping_add(1442695040888963407);
                        let n = ((h >> 33) % (2 * noise as u64 + 1)) as i32 - noise;
                        *v = (i32::from(*v) + n).clamp(0, 255) as u8;
                    }
                    fd_kitti::image_io::write_png(&p, &img).expect("PNG write");
                }
                fd_kitti::image_io::write_jpeg(&p.with_extension("jpg"), &img, 92)
                    .expect("JPEG write");
            }
        }
    }
}

fn mean_size_kib(dir: &Path, ext: &str) -> f64 {
    let sizes: Vec<u64> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == ext))
        .filter_map(|e| e.metadata().ok().map(|m| m.len()))
        .collect();
    sizes.iter().sum::<u64>() as f64 / sizes.len().max(1) as f64 / 1024.0
}

/// The drive (generated, noised and converted unless `dir` already holds it) and its root.
fn drive(dir: &Path, frames: usize) -> (PathBuf, PathBuf) {
    let synth = fd_synth::SynthConfig {
        frames,
        ..fd_synth::SynthConfig::default()
    };
    let done = dir.join("bench_ready");
    let root = dir.to_path_buf();
    let drive_dir = root.join(&synth.date).join(synth.drive_folder());
    if !done.is_file() {
        eprintln!(
            "generating a {frames}-frame 1242x375 drive in {} ...",
            dir.display()
        );
        let drive = fd_synth::generate_drive(&synth, dir, &|_, _| ()).expect("synthetic drive");
        add_noise_and_jpegs(&drive.drive_dir, env_usize("FD_BENCH_NOISE", 4) as i32);
        std::fs::write(&done, frames.to_string()).expect("marker");
    }
    (root, drive_dir)
}

/// One core: `sample_into` over the shuffled epochs `epochs` of `ds` on this thread; samples/s
/// and cache hit rate of the last epoch.
fn one_core(ds: &TrainDataset, epochs: u64) -> (f64, f64) {
    let mut sample = TrainSample::zeroed(0, ds.layout());
    let mut scratch = ds.scratch().expect("scratch");
    let (mut rate, mut hit_rate) = (0.0, 0.0);
    for epoch in 0..epochs {
        let order = epoch_order(ds.len(), 1, epoch);
        // What the loader does at an epoch's start.
        ds.plan_epoch(&order);
        let before = ds.cache_stats();
        let t = Instant::now();
        for &i in &order {
            ds.sample_into(i, 1, epoch, &mut scratch, sample.buffers())
                .expect("sample");
        }
        rate = order.len() as f64 / t.elapsed().as_secs_f64();
        let after = ds.cache_stats();
        let (hits, lookups) = (
            after.hits - before.hits,
            after.hits + after.misses - before.hits - before.misses,
        );
        hit_rate = hits as f64 / lookups.max(1) as f64;
    }
    (rate, hit_rate)
}

fn main() {
    let frames = env_usize("FD_BENCH_FRAMES", 120);
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    let workers = env_usize("FD_BENCH_WORKERS", cores);
    let tmp = tempfile::tempdir().expect("temp dir");
    let dir =
        std::env::var_os("FD_BENCH_DIR").map_or_else(|| tmp.path().to_path_buf(), PathBuf::from);
    let (root, drive_dir) = drive(&dir, frames);
    let img_dir = drive_dir.join("image_02").join("data");
    let split = root.join("splits").join("synth").join("train_files.txt");
    println!(
        "drive: {frames} frames 1242x375, PNG {:.0} KiB/frame, JPEG q92 {:.0} KiB/frame; {cores} cores; load average {}",
        mean_size_kib(&img_dir, "png"),
        mean_size_kib(&img_dir, "jpg"),
        load_average()
    );
    // What one cached frame takes (RGB at 640x192 plus its LiDAR map), to size the bounded run.
    let frame_mib = 3.0 * 640.0 * 192.0 / (1 << 20) as f64 * 1.05;
    for ext in [ImageExt::Png, ImageExt::Jpg] {
        let raw = KittiRaw::new(&root).with_image_policy(ImagePolicy {
            prefer: ext,
            fallback: false,
        });
        let dataset = |cache_mib: usize, workers: usize| {
            TrainDataset::from_split_file(
                raw.clone(),
                &split,
                DataConfig {
                    workers,
                    cache_mib,
                    ..DataConfig::default()
                },
            )
            .expect("dataset")
        };
        let e = ext.as_str();
        let n = dataset(0, 1).len();
        let eighth_mib = ((n as f64 / 8.0 * frame_mib).ceil() as usize).max(1);
        for (what, cache_mib, epochs) in [
            ("cache off", 0, 1),
            ("cache 1/8 of the frames", eighth_mib, 2),
            ("whole set cached, 2nd epoch", 1 << 16, 2),
        ] {
            let ds = dataset(cache_mib, 1);
            let (rate, hit_rate) = one_core(&ds, epochs);
            println!(
                "{e:>4} one core, {what:<28}: {rate:6.1} samples/s, hit rate {:4.1} % ({n} samples/epoch, load {})",
                100.0 * hit_rate,
                load_average()
            );
        }
        let mut rates = Vec::new();
        for w in [1, workers] {
            if rates.iter().any(|&(ww, _)| ww == w) {
                continue;
            }
            let ds = Arc::new(dataset(0, w));
            let batches = epoch_batches(n, 4, 2, 0);
            let samples: usize = batches.iter().map(Vec::len).sum();
            let t = Instant::now();
            for b in Loader::start(ds, batches, 2, 0).expect("loader") {
                b.expect("batch");
            }
            let rate = samples as f64 / t.elapsed().as_secs_f64();
            println!(
                "{e:>4} Loader, {w} worker(s), batch 4, cache off: {rate:6.1} samples/s (load {})",
                load_average()
            );
            rates.push((w, rate));
        }
        if let [(1, r1), (w, rw)] = rates[..] {
            println!(
                "{e:>4} scaling: {w} workers give {:.2}x one worker ({:.2} per worker)",
                rw / r1,
                rw / r1 / w as f64
            );
        }
    }
    println!("peak RSS {:.0} MiB", peak_rss_mib());
}
