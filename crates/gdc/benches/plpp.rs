//! fd-gdc against Pseudo-LiDAR++'s own `GDC()`, side by side in one run, on the same 375×1242
//! frames of a synthetic drive (FusionDepth's teacher settings).
//!
//! Needs `PLPP_DIR` (a Pseudo-LiDAR++ checkout: the folder holding `gdc/gdc.py`) and a Python
//! with numpy, scipy and pykdtree (`PLPP_PYTHON`, default `python3`); without them it says so
//! and exits successfully. Run: `PLPP_DIR=… cargo bench -p fd-gdc --bench plpp`.
//!
//! For each thread count (1 and 2: BLAS threads for PL++, rayon threads for us) and each frame
//! the two run one after the other, the order alternating between frames, so that drifting
//! machine load hits both alike. Each side's time covers its correction call only (inputs
//! already in memory). Prints per-frame times, the ratio of the medians, the load average
//! before and after, and how far the two outputs are apart.

mod common;

use common::{load_average, median};

use common::{drive_frame, BenchFrame};
use fd_gdc::{correct, GdcParams, GdcSolver};
use serde_json::{json, Value};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::time::Instant;

/// Frames of the drive (the issue asks for at least 8).
const FRAMES: usize = 8;
/// Passes over the frames per thread count; medians are taken over all of them.
const PASSES: usize = 2;

/// Writes a little-endian float32 `.npy` of `height × width`.
fn write_npy(path: &Path, height: usize, width: usize, values: impl Iterator<Item = f32>) {
    let mut header =
        format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({height}, {width}), }}");
    // Magic (6) + version (2) + length (2) + header + newline, padded to a multiple of 64.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    for v in values {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    std::fs::write(path, bytes).expect("write npy");
}

/// Reads back a float32 `.npy` written by numpy (C order).
fn read_npy_f32(path: &Path) -> Vec<f32> {
    let bytes = std::fs::read(path).expect("read npy");
    let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    bytes[10 + header_len..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

struct Worker {
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
}

impl Worker {
    /// Starts the PL++ worker with `threads` BLAS threads, or says why it cannot run.
    fn start(python: &str, plpp_dir: &Path, threads: usize) -> Result<Self, String> {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/plpp_gdc_worker.py");
        let mut cmd = Command::new(python);
        cmd.arg(&script)
            .env("PLPP_DIR", plpp_dir)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped());
        for var in [
            "OMP_NUM_THREADS",
            "OPENBLAS_NUM_THREADS",
            "MKL_NUM_THREADS",
            "VECLIB_MAXIMUM_THREADS",
            "NUMEXPR_NUM_THREADS",
        ] {
            cmd.env(var, threads.to_string());
        }
        let mut child = cmd
            .spawn()
            .map_err(|e| format!("cannot start {python}: {e}"))?;
        let stdin = child.stdin.take().expect("piped");
        let mut stdout = BufReader::new(child.stdout.take().expect("piped"));
        let mut line = String::new();
        stdout.read_line(&mut line).map_err(|e| e.to_string())?;
        let answer: Value =
            serde_json::from_str(&line).map_err(|_| format!("worker said: {line:?}"))?;
        if let Some(e) = answer.get("error") {
            return Err(e.to_string());
        }
        Ok(Self {
            child,
            stdin,
            stdout,
        })
    }

    /// Runs GDC() on one frame's files; returns the seconds spent inside it.
    fn run(&mut self, request: &Value) -> f64 {
        writeln!(self.stdin, "{request}").expect("write to worker");
        self.stdin.flush().expect("flush worker");
        let mut line = String::new();
        self.stdout.read_line(&mut line).expect("read from worker");
        let answer: Value = serde_json::from_str(&line).expect("worker answer");
        match answer.get("seconds").and_then(Value::as_f64) {
            Some(s) => s,
            None => panic!("PL++ GDC failed: {answer}"),
        }
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One frame's files and request.
struct Prepared {
    frame: BenchFrame,
    request: Value,
    out: PathBuf,
}

fn prepare(dir: &Path, index: usize, params: &GdcParams) -> Prepared {
    let frame = drive_frame(index);
    let (h, w) = (frame.pred.height(), frame.pred.width());
    let pred = dir.join(format!("pred_{index}.npy"));
    let lidar = dir.join(format!("lidar_{index}.npy"));
    let out = dir.join(format!("plpp_out_{index}.npy"));
    write_npy(&pred, h, w, frame.pred.as_slice().iter().copied());
    // PL++'s convention: −1 = no return.
    write_npy(
        &lidar,
        h,
        w,
        frame
            .lidar
            .as_slice()
            .iter()
            .map(|&v| if v > 0.0 { v } else { -1.0 }),
    );
    let c = &frame.calib;
    let request = json!({
        "pred": pred, "lidar": lidar, "out": out,
        "calib": {"f_u": c.f_u, "f_v": c.f_v, "c_u": c.c_u, "c_v": c.c_v, "b_x": c.b_x, "b_y": c.b_y},
        "gdc": {
            "k": params.k, "W_tol": params.w_tol, "recon_tol": params.recon_tol, "method": "cg",
            "consider_range": [params.consider_range_deg.0, params.consider_range_deg.1],
            "subsample": false,
        },
    });
    Prepared {
        frame,
        request,
        out,
    }
}

fn main() {
    let Some(plpp_dir) = std::env::var_os("PLPP_DIR").map(PathBuf::from) else {
        eprintln!(
            "plpp bench skipped: set PLPP_DIR to a Pseudo-LiDAR++ checkout (the folder with \
             gdc/gdc.py) and PLPP_PYTHON to a Python with numpy, scipy and pykdtree"
        );
        return;
    };
    let python = std::env::var("PLPP_PYTHON").unwrap_or_else(|_| "python3".into());
    let params = GdcParams::fusiondepth_beams();
    let dir = std::env::temp_dir().join(format!("fd-gdc-plpp-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let frames: Vec<Prepared> = (0..FRAMES).map(|i| prepare(&dir, i, &params)).collect();
    for f in &frames {
        eprintln!(
            "[frame {}] {} LiDAR pixels",
            f.frame.label,
            f.frame.lidar.count_valid()
        );
    }

    for threads in [1, 2] {
        let mut worker = match Worker::start(&python, &plpp_dir, threads) {
            Ok(w) => w,
            Err(e) => {
                eprintln!("plpp bench skipped: the PL++ worker cannot run: {e}");
                let _ = std::fs::remove_dir_all(&dir);
                return;
            }
        };
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        let load_before = load_average();
        let (mut ours_ms, mut plpp_ms) = (Vec::new(), Vec::new());
        for pass in 0..PASSES {
            for (i, f) in frames.iter().enumerate() {
                let run_ours = || {
                    let t = Instant::now();
                    let out = pool
                        .install(|| correct(&f.frame.pred, &f.frame.lidar, &f.frame.calib, &params))
                        .expect("fd-gdc");
                    (t.elapsed().as_secs_f64() * 1e3, out)
                };
                let (ours, plpp, out) = if (i + pass) % 2 == 0 {
                    let (ms, out) = run_ours();
                    (ms, worker.run(&f.request) * 1e3, out)
                } else {
                    let plpp = worker.run(&f.request) * 1e3;
                    let (ms, out) = run_ours();
                    (ms, plpp, out)
                };
                ours_ms.push(ours);
                plpp_ms.push(plpp);
                if pass == 0 && threads == 1 {
                    let theirs = read_npy_f32(&f.out);
                    let free = out.masks.free_pixels();
                    let diffs: Vec<f64> = free
                        .iter()
                        .map(|&px| {
                            let px = px as usize;
                            f64::from((out.depth_m.as_slice()[px] - theirs[px]).abs())
                        })
                        .collect();
                    let max = diffs.iter().fold(0.0f64, |m, &d| m.max(d));
                    let mean = diffs.iter().sum::<f64>() / diffs.len().max(1) as f64;
                    eprintln!(
                        "[{}] N_free {} N_anchor {} CG {} iters | ours vs PL++ over corrected \
                         pixels: max |Δ| {max:.3e} m, mean |Δ| {mean:.3e} m",
                        f.frame.label,
                        out.masks.free_count(),
                        out.masks.anchor_count(),
                        out.cg.iterations,
                    );
                }
                eprintln!(
                    "[{} thread(s), pass {pass}, {}] fd-gdc {ours:.1} ms, PL++ GDC() {plpp:.1} ms",
                    threads, f.frame.label
                );
            }
        }
        let (ours, plpp) = (median(ours_ms), median(plpp_ms));
        eprintln!(
            "== {threads} thread(s), {FRAMES} frames × {PASSES} passes, 375x1242, {} solver: \
             fd-gdc {ours:.1} ms/frame, PL++ GDC() {plpp:.1} ms/frame (medians) → {:.1}× | load \
             before {load_before}, after {}",
            GdcSolver::default().name(),
            plpp / ours,
            load_average()
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
