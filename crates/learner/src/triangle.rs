//! The triangular matrix-vector product that whitens: `C⁻¹ x` with the
//! inverse Cholesky factor packed as a lower triangle, on the lane-wise sums of
//! [`super::lanes`], so that every build gives the same bits.

use super::lanes::{dot_lanes, in_order, LANES};

/// Rows of a packed lower triangle computed together by [`lower_mat_vec`].
const BLOCK_ROWS: usize = 4;

/// `out = M x` for `M` lower triangular, packed row-major (row `i` holds
/// `M_i0 … M_ii`): each component the [`lane_sum`] dot product of its row.
#[inline(always)]
fn lower_mat_vec_lanes(m: &[f32], x: &[f32], out: &mut [f32]) {
    let n = out.len().min(x.len());
    for (i, o) in out.iter_mut().enumerate().take(n) {
        let start = i * (i + 1) / 2;
        *o = dot_lanes(&m[start..=start + i], &x[..=i]);
    }
}

// The same sums, [`BLOCK_ROWS`] consecutive rows at a time so that they share
// the loads of `x` and their sums do not wait on one another; the lanes are
// spelt out as AVX registers (the compiler leaves such a blocked loop scalar):
// per row two registers of eight lanes, multiplied then added, unfused, so
// each lane holds what the portable loop's does, and the bits are the same.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn lower_mat_vec_avx2(m: &[f32], x: &[f32], out: &mut [f32]) {
    use std::arch::x86_64::*;
    let n = out.len().min(x.len());
    let row_start = |i: usize| i * (i + 1) / 2;
    assert!(m.len() >= row_start(n), "triangle too short");
    let mut i = 0;
    while i + BLOCK_ROWS <= n {
        let common = i + 1;
        let whole = common / LANES * LANES;
        let starts: [usize; BLOCK_ROWS] = std::array::from_fn(|r| row_start(i + r));
        let mut acc = [[_mm256_setzero_ps(); 2]; BLOCK_ROWS];
        let mut c = 0;
        while c < whole {
            // SAFETY: c + 16 ≤ whole ≤ i + 1 ≤ n ≤ x.len(), and every row
            // i + r starts at `starts[r]` with i + r + 1 > c + 15 entries, all
            // inside `m` (asserted above); unaligned loads.
            unsafe {
                let x0 = _mm256_loadu_ps(x.as_ptr().add(c));
                let x1 = _mm256_loadu_ps(x.as_ptr().add(c + 8));
                for (a, &st) in acc.iter_mut().zip(&starts) {
                    let p = m.as_ptr().add(st + c);
                    a[0] = _mm256_add_ps(a[0], _mm256_mul_ps(_mm256_loadu_ps(p), x0));
                    a[1] = _mm256_add_ps(a[1], _mm256_mul_ps(_mm256_loadu_ps(p.add(8)), x1));
                }
            }
            c += LANES;
        }
        for (r, (a, &st)) in acc.iter_mut().zip(&starts).enumerate() {
            // A longer row may hold whole chunks beyond the common prefix: they
            // go into its lanes too, as in `dot_lanes`.
            let own = (i + r + 1) / LANES * LANES;
            let mut c = whole;
            while c < own {
                // SAFETY: c + 16 ≤ own ≤ i + r + 1 ≤ n: inside `x` and row i + r.
                unsafe {
                    let p = m.as_ptr().add(st + c);
                    let x0 = _mm256_loadu_ps(x.as_ptr().add(c));
                    let x1 = _mm256_loadu_ps(x.as_ptr().add(c + 8));
                    a[0] = _mm256_add_ps(a[0], _mm256_mul_ps(_mm256_loadu_ps(p), x0));
                    a[1] = _mm256_add_ps(a[1], _mm256_mul_ps(_mm256_loadu_ps(p.add(8)), x1));
                }
                c += LANES;
            }
            let mut lanes = [0.0f32; LANES];
            // SAFETY: `lanes` holds 16 floats; unaligned stores.
            unsafe {
                _mm256_storeu_ps(lanes.as_mut_ptr(), a[0]);
                _mm256_storeu_ps(lanes.as_mut_ptr().add(8), a[1]);
            }
            let mut s = in_order(&lanes);
            for (&mv, &xv) in m[st + own..=st + i + r].iter().zip(&x[own..=i + r]) {
                s += mv * xv;
            }
            out[i + r] = s;
        }
        i += BLOCK_ROWS;
    }
    for (r, o) in out.iter_mut().enumerate().take(n).skip(i) {
        *o = dot_lanes(&m[row_start(r)..=row_start(r) + r], &x[..=r]);
    }
}

/// `out = M x` for the packed lower triangle `M` (see [`lower_mat_vec_lanes`]).
pub(crate) fn lower_mat_vec(m: &[f32], x: &[f32], out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: as in `dot`.
        return unsafe { lower_mat_vec_avx2(m, x, out) };
    }
    lower_mat_vec_lanes(m, x, out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn triangular_product_is_the_row_dots_on_every_build() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for n in [1, 3, 4, 17, 70, 1280] {
            let m: Vec<f32> = (0..n * (n + 1) / 2)
                .map(|_| rng.random::<f32>() - 0.5)
                .collect();
            let x: Vec<f32> = (0..n).map(|_| rng.random::<f32>() * 3.0).collect();
            let (mut wide, mut portable) = (vec![0.0f32; n], vec![0.0f32; n]);
            lower_mat_vec(&m, &x, &mut wide);
            lower_mat_vec_lanes(&m, &x, &mut portable);
            for i in 0..n {
                assert_eq!(wide[i].to_bits(), portable[i].to_bits(), "n={n} i={i}");
                let row = &m[i * (i + 1) / 2..=i * (i + 1) / 2 + i];
                let exact: f64 = row
                    .iter()
                    .zip(&x)
                    .map(|(a, b)| f64::from(*a) * f64::from(*b))
                    .sum();
                assert!((f64::from(wide[i]) - exact).abs() < 1e-4 * (1.0 + exact.abs()));
            }
        }
    }
}
