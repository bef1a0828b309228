//! Deterministic parallel vector kernels.
//!
//! Every reduction is split into fixed chunks of [`CHUNK`] elements whose partial sums are added
//! in chunk order, so results are bit-identical whatever the number of threads (and whether the
//! caller itself runs inside a rayon pool over frames).

use rayon::prelude::*;

/// Elements per parallel task and per partial sum.
pub(crate) const CHUNK: usize = 4096;

/// Number of partial sums a vector of `n` elements needs.
pub(crate) fn chunk_count(n: usize) -> usize {
    n.div_ceil(CHUNK)
}

/// Σ a·b over one chunk with four fixed-order accumulators.
#[inline]
pub(crate) fn dot_seq(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let (a4, b4) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (a4.remainder(), b4.remainder());
    for (x, y) in a4.zip(b4) {
        acc[0] += x[0] * y[0];
        acc[1] += x[1] * y[1];
        acc[2] += x[2] * y[2];
        acc[3] += x[3] * y[3];
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

/// a·b; `partials` must hold `chunk_count(a.len())` entries.
pub(crate) fn dot(a: &[f64], b: &[f64], partials: &mut [f64]) -> f64 {
    partials
        .par_iter_mut()
        .zip(a.par_chunks(CHUNK).zip(b.par_chunks(CHUNK)))
        .for_each(|(p, (x, y))| *p = dot_seq(x, y));
    partials.iter().sum()
}

/// `x += alpha·p; r −= alpha·q`, returning r·r.
pub(crate) fn update_solution(
    alpha: f64,
    p: &[f64],
    q: &[f64],
    x: &mut [f64],
    r: &mut [f64],
    partials: &mut [f64],
) -> f64 {
    partials
        .par_iter_mut()
        .zip(x.par_chunks_mut(CHUNK).zip(r.par_chunks_mut(CHUNK)))
        .zip(p.par_chunks(CHUNK).zip(q.par_chunks(CHUNK)))
        .for_each(|((part, (xc, rc)), (pc, qc))| {
            for ((xi, ri), (pi, qi)) in xc.iter_mut().zip(rc.iter_mut()).zip(pc.iter().zip(qc)) {
                *xi += alpha * pi;
                *ri -= alpha * qi;
            }
            *part = dot_seq(rc, rc);
        });
    partials.iter().sum()
}

/// `p = r + beta·p`.
pub(crate) fn update_direction(beta: f64, r: &[f64], p: &mut [f64]) {
    p.par_chunks_mut(CHUNK)
        .zip(r.par_chunks(CHUNK))
        .for_each(|(pc, rc)| {
            for (pi, ri) in pc.iter_mut().zip(rc) {
                *pi = ri + beta * *pi;
            }
        });
}

/// `out = a − b`, returning out·out.
pub(crate) fn difference(a: &[f64], b: &[f64], out: &mut [f64], partials: &mut [f64]) -> f64 {
    partials
        .par_iter_mut()
        .zip(out.par_chunks_mut(CHUNK))
        .zip(a.par_chunks(CHUNK).zip(b.par_chunks(CHUNK)))
        .for_each(|((part, oc), (ac, bc))| {
            for (o, (x, y)) in oc.iter_mut().zip(ac.iter().zip(bc)) {
                *o = x - y;
            }
            *part = dot_seq(oc, oc);
        });
    partials.iter().sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reductions_do_not_depend_on_the_thread_count() {
        let n = 3 * CHUNK + 17;
        let a: Vec<f64> = (0..n)
            .map(|i| ((i * 7919) % 1000) as f64 * 1e-3 - 0.3)
            .collect();
        let b: Vec<f64> = (0..n).map(|i| ((i * 104729) % 997) as f64 * 1e-2).collect();
        let mut partials = vec![0.0; chunk_count(n)];
        let many = dot(&a, &b, &mut partials);
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| dot(&a, &b, &mut partials));
        assert_eq!(many.to_bits(), one.to_bits());
        let naive: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        assert!((many - naive).abs() <= 1e-9 * naive.abs());
    }
}
