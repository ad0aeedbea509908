//! The dense loops behind the baselines: dot products and `y += a·x` over `f32` rows, written with
//! independent accumulators so that they vectorise, and compiled a second time for AVX2 + FMA where
//! the CPU has them (the default x86-64 target only promises SSE2).
//!
//! Callers pass whole blocks of work (a matrix against a vector, a full pass over a data set), so the
//! feature check happens once per block and the inner loops inline into the wide copy.

use lore_learner::kernels::{lane_sum, LANES};

#[inline(always)]
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f32 {
    // The network's lane accumulation; the lanes fold pairwise here (in order
    // in the network), so each keeps its own numbers.
    lane_sum(
        a,
        b,
        |x, y| x * y,
        |acc| {
            let mut s = 0.0f32;
            for k in 0..LANES / 2 {
                s += acc[k] + acc[k + LANES / 2];
            }
            s
        },
    )
}

/// `y += a·x`.
#[inline(always)]
pub(crate) fn axpy(a: f32, x: &[f32], y: &mut [f32]) {
    for (yi, &xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}

/// Runs `f` in a copy compiled for AVX2 and FMA when the CPU has them. `f` must be marked
/// `#[inline(always)]` (with everything it calls in its hot loop) for the wide copy to help.
#[inline(always)]
pub(crate) fn wide<R>(f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2,fma")]
        unsafe fn avx2<R>(f: impl FnOnce() -> R) -> R {
            f()
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has just been checked for the features the function is compiled with.
            return unsafe { avx2(f) };
        }
    }
    f()
}

/// `out[r] = rows[r]·x + bias[r]` for the `out.len()` rows of the row-major `rows` (stride `stride`,
/// the first `x.len()` values of each row used; with `stride > x.len()` the value after them is the
/// row's bias).
pub(crate) fn affine(rows: &[f32], stride: usize, x: &[f32], out: &mut [f32]) {
    let d = x.len();
    wide(|| {
        for (o, row) in out.iter_mut().zip(rows.chunks_exact(stride)) {
            *o = dot(&row[..d], x) + if stride > d { row[d] } else { 0.0 };
        }
    })
}

/// Index of the row of `rows` (row-major, `x.len()` wide) nearest `x` in Euclidean distance, given
/// each row's squared norm; the first of equally near rows.
pub(crate) fn nearest(rows: &[f32], norms: &[f32], x: &[f32]) -> Option<usize> {
    let d = x.len();
    if d == 0 {
        return None;
    }
    wide(|| {
        let mut best: Option<(usize, f32)> = None;
        // ‖r − x‖² = ‖r‖² − 2 r·x + ‖x‖²; the last term is common to every row.
        for (i, (row, &n)) in rows.chunks_exact(d).zip(norms).enumerate() {
            let s = n - 2.0 * dot(row, x);
            if best.is_none_or(|(_, b)| s < b) {
                best = Some((i, s));
            }
        }
        best.map(|(i, _)| i)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernels_match_plain_loops() {
        let a: Vec<f32> = (0..37).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..37).map(|i| (i as f32 * 0.11).cos()).collect();
        let plain: f32 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        assert!((dot(&a, &b) - plain).abs() < 1e-5);
        let mut y = b.clone();
        axpy(0.5, &a, &mut y);
        assert!((y[3] - (b[3] + 0.5 * a[3])).abs() < 1e-7);

        let rows: Vec<f32> = (0..5 * 37).map(|i| ((i * 7 % 13) as f32).sin()).collect();
        let norms: Vec<f32> = rows.chunks(37).map(|r| dot(r, r)).collect();
        let mut out = vec![0.0; 5];
        affine(&rows, 37, &a, &mut out);
        assert!((out[2] - dot(&rows[74..111], &a)).abs() < 1e-5);
        let sq = |r: &[f32]| {
            r.iter()
                .zip(&a)
                .map(|(p, q)| (p - q) * (p - q))
                .sum::<f32>()
        };
        let want = (0..5)
            .min_by(|&i, &j| {
                sq(&rows[i * 37..(i + 1) * 37]).total_cmp(&sq(&rows[j * 37..(j + 1) * 37]))
            })
            .unwrap();
        assert_eq!(nearest(&rows, &norms, &a), Some(want));
        assert_eq!(nearest(&[], &[], &a), None);
    }
}
