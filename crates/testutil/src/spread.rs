//! Parity tolerances that hold on any CPU.
//!
//! A float32 result of ours and the reference's float32 result are both roundings of one exact
//! value, made by different kernels (AVX-512 or AVX2, other oneDNN algorithms, other summation
//! orders). How far apart they may be depends on the computation, not on a constant typed in a
//! test: a first-layer gradient summed over 60 000 pixels with heavy cancellation differs by
//! 1e-2 of its largest element between an Intel and an AMD CPU, a disparity after a sigmoid by
//! 1e-7. So each check evaluates the same quantity once more in float64 on the machine running
//! the test, measures how far this machine's float32 kernels are from it (the rounding error any
//! CPU's kernels make, up to a factor), and allows a stated multiple of that:
//!
//! - `ours_f32` vs `reference` ≤ [`MARGIN`] · spread: we reproduce the official result as closely as
//!   float32 can;
//! - `ours_f64` vs `reference` ≤ [`MARGIN`] · spread: the official value sits within float32 noise of
//!   the exact value of *our* formulas, so a wrong formula fails however noisy float32 is.
//!
//! spread = max(d(f32 run, ours_f64) over the float32 runs, [`SPREAD_FLOOR`]); the floor keeps a tolerance from
//! reaching zero where float32 happens to round to the float64 value.
//!
//! One CPU's default kernels are not a fair sample of "any CPU": on an AMD EPYC (AVX2) the
//! pose encoder's first-layer weight gradient is 2e-4 (L2) from float64 with oneDNN's AVX2
//! kernels, 9e-3 with its SSE4.1/AVX kernels, and the Intel AVX-512 reference is 1.3e-2 away.
//! So the spread is the largest over the default run and [`KERNEL_VARIANTS`]: the same float32
//! computation re-run in child processes of the test binary with oneDNN and ATen capped at
//! other instruction sets ([`f32_runs`]).

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::Command;

/// Four units of float32 rounding (u = 2⁻²⁴): the smallest spread a check assumes.
pub const SPREAD_FLOOR: f64 = 4.0 * 5.960_464_477_539_063e-8;

/// Allowed distance from the reference, in units of this machine's float32-vs-float64 spread.
/// Ours and the reference are two float32 roundings of one exact value, so by the triangle
/// inequality they are at most (our error + the reference's error) apart: 2 spreads when the
/// reference machine's kernels round as coarsely as this machine's. The other factor of 2 leaves
/// room for kernels that round up to twice as coarsely. The measured figures behind it are in
/// the tests that use it.
pub const MARGIN: f64 = 4.0;

/// How two evaluations of one tensor are compared; both are relative to the reference's size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Distance {
    /// `max|a − b| / max|ref|`: element-wise outputs without cancellation (features,
    /// disparities, warped images, poses, scalars).
    MaxRel,
    /// `‖a − b‖₂ / ‖ref‖₂`: reductions with cancellation (gradients), where single elements can
    /// be pure rounding noise while the tensor as a whole is right.
    L2Rel,
}

impl Distance {
    /// The distance of `a` from `b`, relative to the size of `reference`.
    pub fn between(self, a: &[f64], b: &[f64], reference: &[f64]) -> f64 {
        assert_eq!(a.len(), b.len(), "length mismatch");
        let nan_to_inf = |d: f64| if d.is_nan() { f64::INFINITY } else { d };
        match self {
            Distance::MaxRel => {
                let d = a
                    .iter()
                    .zip(b)
                    .fold(0.0f64, |m, (x, y)| m.max(nan_to_inf((x - y).abs())));
                let scale = reference.iter().fold(0.0f64, |m, x| m.max(x.abs()));
                d / scale.max(f64::MIN_POSITIVE)
            }
            Distance::L2Rel => {
                let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum();
                let scale: f64 = reference.iter().map(|x| x * x).sum();
                nan_to_inf(d.sqrt()) / scale.sqrt().max(f64::MIN_POSITIVE)
            }
        }
    }

    fn label(self) -> &'static str {
        match self {
            Distance::MaxRel => "max-rel",
            Distance::L2Rel => "l2-rel",
        }
    }
}

/// What [`check_f32_parity`] measured, all in the chosen [`Distance`].
#[derive(Debug, Clone, Copy)]
pub struct Spread {
    /// The largest distance of a float32 run (ours, or a kernel variant) from float64.
    pub f32_vs_f64: f64,
    /// The reference's float32 result against this machine's float64 result.
    pub ref_vs_f64: f64,
    /// Our float32 result against the reference's.
    pub ours_vs_ref: f64,
    /// The tolerance both checks used: [`MARGIN`] · max(`f32_vs_f64`, [`SPREAD_FLOOR`]).
    pub tolerance: f64,
}

/// Asserts that `ours_f32` and `ours_f64` both lie within [`MARGIN`] times the float32 rounding
/// spread of `reference` (module docs), and prints the figures for the report. The spread is
/// the largest distance from `ours_f64` among `ours_f32` and `other_f32` (the same computation
/// with other kernels; may be empty).
pub fn check_f32_parity(
    name: &str,
    distance: Distance,
    ours_f32: &[f64],
    other_f32: &[&[f64]],
    ours_f64: &[f64],
    reference: &[f64],
) -> Spread {
    assert_eq!(ours_f32.len(), reference.len(), "{name}: length mismatch");
    assert_eq!(ours_f64.len(), reference.len(), "{name}: length mismatch");
    let own = distance.between(ours_f32, ours_f64, reference);
    let mut f32_vs_f64 = own;
    for other in other_f32 {
        assert_eq!(other.len(), reference.len(), "{name}: length mismatch");
        f32_vs_f64 = f32_vs_f64.max(distance.between(other, ours_f64, reference));
    }
    let spread = Spread {
        f32_vs_f64,
        ref_vs_f64: distance.between(reference, ours_f64, reference),
        ours_vs_ref: distance.between(ours_f32, reference, reference),
        tolerance: MARGIN * f32_vs_f64.max(SPREAD_FLOOR),
    };
    eprintln!(
        "parity {name} ({}): f32-vs-f64 {:.2e} (default kernels {own:.2e}), ref-vs-f64 {:.2e}, ours-vs-ref {:.2e}, tolerance {:.2e}",
        distance.label(),
        spread.f32_vs_f64,
        spread.ref_vs_f64,
        spread.ours_vs_ref,
        spread.tolerance
    );
    assert!(
        spread.ours_vs_ref <= spread.tolerance,
        "{name}: ours vs reference {:e} > {:e} = {MARGIN} x the f32-vs-f64 spread",
        spread.ours_vs_ref,
        spread.tolerance
    );
    assert!(
        spread.ref_vs_f64 <= spread.tolerance,
        "{name}: reference vs our float64 {:e} > {:e} = {MARGIN} x the f32-vs-f64 spread",
        spread.ref_vs_f64,
        spread.tolerance
    );
    spread
}

/// Named float results of one evaluation (tensors flattened to f64).
pub type Values = BTreeMap<String, Vec<f64>>;

/// Environment settings under which libtorch picks other float32 kernels on the same CPU:
/// oneDNN (convolutions and their gradients) capped at AVX2, AVX and SSE4.1, ATen's vectorised
/// kernels at AVX2 and at the scalar default. Where a cap exceeds the CPU it changes nothing.
pub const KERNEL_VARIANTS: &[(&str, &[(&str, &str)])] = &[
    (
        "avx2",
        &[
            ("ONEDNN_MAX_CPU_ISA", "AVX2"),
            ("ATEN_CPU_CAPABILITY", "avx2"),
        ],
    ),
    ("onednn-avx", &[("ONEDNN_MAX_CPU_ISA", "AVX")]),
    (
        "sse41-scalar",
        &[
            ("ONEDNN_MAX_CPU_ISA", "SSE41"),
            ("ATEN_CPU_CAPABILITY", "default"),
        ],
    ),
];

/// Set in a child started by `kernel_variants`: where it writes its float32 [`Values`].
const CHILD_OUT_ENV: &str = "FD_SPREAD_VARIANT_OUT";

fn in_variant_child() -> bool {
    std::env::var_os(CHILD_OUT_ENV).is_some()
}

fn write_child_values(values: &Values) {
    let path = PathBuf::from(std::env::var_os(CHILD_OUT_ENV).expect("not a variant child"));
    write_values(&path, values);
}

/// The precision a parity computation runs in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Precision {
    /// Weights and inputs in float32, as the reference ran.
    F32,
    /// The same computation in float64: the value the float32 runs are rounding errors of.
    F64,
}

/// Runs `compute` in float32 and float64 and, when `with_variants`, in float32 under each
/// [`KERNEL_VARIANTS`] entry in child processes of the test binary re-running `test_name`.
/// Returns `None` in such a child (after handing its float32 values to the parent): the test
/// then returns at once. Tests on a GPU pass `with_variants = false`: the caps are CPU-only.
pub fn f32_runs(
    test_name: &str,
    with_variants: bool,
    compute: impl Fn(Precision) -> Values,
) -> Option<F32Runs> {
    let ours = compute(Precision::F32);
    if in_variant_child() {
        write_child_values(&ours);
        return None;
    }
    let variants = if with_variants {
        kernel_variants(test_name)
    } else {
        Vec::new()
    };
    Some(F32Runs {
        ours,
        variants,
        exact: compute(Precision::F64),
    })
}

/// Length-prefixed little-endian: count, then per entry name length, name, value count, values.
fn write_values(path: &Path, values: &Values) {
    let mut bytes = Vec::new();
    bytes.extend((values.len() as u64).to_le_bytes());
    for (name, v) in values {
        bytes.extend((name.len() as u64).to_le_bytes());
        bytes.extend(name.as_bytes());
        bytes.extend((v.len() as u64).to_le_bytes());
        for x in v {
            bytes.extend(x.to_le_bytes());
        }
    }
    std::fs::File::create(path)
        .and_then(|mut f| f.write_all(&bytes))
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
}

fn read_values(path: &Path) -> Values {
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut rest = bytes.as_slice();
    let mut take = |n: usize| -> Vec<u8> {
        assert!(rest.len() >= n, "{}: truncated", path.display());
        let (head, tail) = rest.split_at(n);
        rest = tail;
        head.to_vec()
    };
    let mut out = Values::new();
    let word = |b: Vec<u8>| u64::from_le_bytes(b.try_into().expect("8 bytes")) as usize;
    let entries = word(take(8));
    for _ in 0..entries {
        let len = word(take(8));
        let name = String::from_utf8(take(len)).expect("utf-8 name");
        let len = word(take(8));
        let v = take(8 * len)
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect();
        out.insert(name, v);
    }
    out
}

/// Re-runs the test `test_name` of the current test binary once per [`KERNEL_VARIANTS`] entry,
/// in a child process with that entry's environment (the caps must be set before libtorch
/// first dispatches, so they cannot be changed in this process), and returns each child's
/// float32 [`Values`] with the variant's label.
fn kernel_variants(test_name: &str) -> Vec<(&'static str, Values)> {
    let exe = std::env::current_exe().expect("test binary path");
    let dir = std::env::temp_dir();
    KERNEL_VARIANTS
        .iter()
        .map(|(label, env)| {
            let out = dir.join(format!(
                "fd-spread-{}-{test_name}-{label}.bin",
                std::process::id()
            ));
            let mut cmd = Command::new(&exe);
            cmd.args([test_name, "--exact", "--test-threads=1", "--nocapture"])
                .env(CHILD_OUT_ENV, &out);
            for (k, v) in env.iter() {
                cmd.env(k, v);
            }
            let run = cmd
                .output()
                .unwrap_or_else(|e| panic!("{}: {e}", exe.display()));
            assert!(
                run.status.success() && out.is_file(),
                "kernel variant {label} of {test_name} failed ({}):\n{}{}",
                run.status,
                String::from_utf8_lossy(&run.stdout),
                String::from_utf8_lossy(&run.stderr)
            );
            let values = read_values(&out);
            let _ = std::fs::remove_file(&out);
            (*label, values)
        })
        .collect()
}

/// The float32 runs (ours and the kernel variants) and the float64 run of one test, checked
/// against reference values by name.
pub struct F32Runs {
    /// Our float32 values with this machine's default kernels.
    pub ours: Values,
    /// The same with each kernel variant, labelled.
    pub variants: Vec<(&'static str, Values)>,
    /// The same computation in float64.
    pub exact: Values,
}

impl F32Runs {
    /// The float32 (default kernels) and float64 values named `name`.
    pub fn pair(&self, name: &str) -> (&[f64], &[f64]) {
        (
            self.ours
                .get(name)
                .unwrap_or_else(|| panic!("{name}: not in the float32 run")),
            self.exact
                .get(name)
                .unwrap_or_else(|| panic!("{name}: not in the float64 run")),
        )
    }

    /// The shape a test recorded for `name` under `{name}.shape` (float32 run).
    pub fn shape(&self, name: &str) -> Vec<usize> {
        self.pair(&format!("{name}.shape"))
            .0
            .iter()
            .map(|&d| d as usize)
            .collect()
    }

    /// [`check_f32_parity`] on the values named `name` in every run.
    pub fn check(&self, name: &str, distance: Distance, reference: &[f64]) -> Spread {
        let get = |run: &Values, what: &str| -> Vec<f64> {
            run.get(name)
                .unwrap_or_else(|| panic!("{name}: not in the {what} run"))
                .clone()
        };
        let others: Vec<Vec<f64>> = self
            .variants
            .iter()
            .map(|(label, run)| get(run, label))
            .collect();
        let others: Vec<&[f64]> = others.iter().map(Vec::as_slice).collect();
        check_f32_parity(
            name,
            distance,
            &get(&self.ours, "float32"),
            &others,
            &get(&self.exact, "float64"),
            reference,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distances_are_relative_to_the_reference() {
        let r = [2.0, -4.0];
        assert_eq!(Distance::MaxRel.between(&[2.0, -3.0], &r, &r), 0.25);
        let l2 = Distance::L2Rel.between(&[2.0, -3.0], &r, &r);
        assert!((l2 - 1.0 / 20f64.sqrt()).abs() < 1e-15);
        assert_eq!(
            Distance::MaxRel.between(&[f64::NAN, -4.0], &r, &r),
            f64::INFINITY
        );
    }

    #[test]
    fn a_reference_within_the_f32_spread_passes_and_a_wrong_formula_fails() {
        let exact = [1.0, 2.0, 3.0];
        let ours32 = [1.0 + 1e-6, 2.0, 3.0];
        let reference = [1.0 - 1e-6, 2.0, 3.0];
        let s = check_f32_parity("ok", Distance::MaxRel, &ours32, &[], &exact, &reference);
        assert!(s.ours_vs_ref <= s.tolerance);
        let wrong = [1.1, 2.0, 3.0];
        let r = std::panic::catch_unwind(|| {
            check_f32_parity("wrong", Distance::MaxRel, &ours32, &[], &exact, &wrong)
        });
        assert!(r.is_err());
    }

    #[test]
    fn the_floor_keeps_an_exact_f32_result_from_a_zero_tolerance() {
        let x = [1.0, 2.0];
        let s = check_f32_parity("exact", Distance::L2Rel, &x, &[], &x, &x);
        assert_eq!(s.tolerance, MARGIN * SPREAD_FLOOR);
    }

    #[test]
    fn a_coarser_kernel_variant_widens_the_tolerance() {
        let exact = [1.0, 2.0];
        let ours = [1.0 + 1e-6, 2.0];
        let coarse = [1.0 - 1e-4, 2.0];
        let reference = [1.0 + 2e-4, 2.0];
        let s = check_f32_parity("v", Distance::MaxRel, &ours, &[&coarse], &exact, &reference);
        assert!((s.f32_vs_f64 - 0.5e-4).abs() < 1e-15, "{}", s.f32_vs_f64);
        let r = std::panic::catch_unwind(|| {
            check_f32_parity("v", Distance::MaxRel, &ours, &[], &exact, &reference)
        });
        assert!(r.is_err());
    }

    #[test]
    fn child_values_round_trip() {
        let mut v = Values::new();
        v.insert("a".into(), vec![1.5, -0.0, f64::INFINITY]);
        v.insert("grad.x".into(), vec![]);
        let path = std::env::temp_dir().join(format!("fd-spread-rt-{}.bin", std::process::id()));
        write_values(&path, &v);
        assert_eq!(read_values(&path), v);
        let _ = std::fs::remove_file(&path);
    }
}
