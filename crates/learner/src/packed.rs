//! The f64 kernels over packed lower triangles (row-major: row `i` holds entries `0..=i`) behind the
//! whitened metric: the streaming covariance update, its Cholesky factor and the factor's inverse.
//!
//! A refresh of the metric runs the factorisation and the inversion, each about `n³/6` multiply-adds
//! (0.35 G at 1280 dimensions), and the learner refreshes each time its input count grows by a quarter, so
//! both are blocked (four rows against four others, so that every loaded chunk serves four products) and
//! compiled for AVX2 where the CPU has it.
//! Neither changes a bit: every sum runs in the order of the plain loop it replaces (the four-lane dot
//! product of [`dot_f64`], the in-order axpys of the inversion) and nothing is fused, so every build on
//! every CPU computes the same factor, as the learned state's reproducibility requires.

/// Index into a packed lower triangle, `j ≤ i`.
#[inline]
pub fn tri(i: usize, j: usize) -> usize {
    i * (i + 1) / 2 + j
}

/// Runs a kernel compiled for AVX2 where the CPU has it, else the portable build of the same code. The
/// bodies are `#[inline(always)]` so that each build vectorises them for its own registers; since they only
/// multiply and add lane by lane (no FMA is enabled), both builds give the same bits.
macro_rules! dispatch {
    ($avx2:ident, $portable:ident, $($arg:expr),*) => {{
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2, the only feature the function is compiled for.
                return unsafe { $avx2($($arg),*) };
            }
        }
        $portable($($arg),*)
    }};
}

/// `Σ a_k b_k` over four independent lanes (whole chunks of four), the lanes reduced as
/// `(l0 + l1) + (l2 + l3)`, then the leftover products added in order: the one order every factor entry
/// is summed in.
#[inline(always)]
pub(crate) fn dot_f64(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let ca = a.chunks_exact(4);
    let cb = b.chunks_exact(4);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..4 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut s = fold(&acc);
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

#[inline(always)]
fn fold(acc: &[f64; 4]) -> f64 {
    (acc[0] + acc[1]) + (acc[2] + acc[3])
}

/// Streaming scatter update `Σ ← a·Σ + b·d dᵀ` of a packed triangle.
#[inline(always)]
fn scatter_update_body(sigma: &mut [f64], dev: &[f64], a: f64, b: f64) {
    for (i, &di) in dev.iter().enumerate() {
        let row = &mut sigma[tri(i, 0)..=tri(i, i)];
        let bi = b * di;
        for (s, &dj) in row.iter_mut().zip(&dev[..=i]) {
            *s = a * *s + bi * dj;
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn scatter_update_avx2(sigma: &mut [f64], dev: &[f64], a: f64, b: f64) {
    scatter_update_body(sigma, dev, a, b)
}

/// `Σ ← a·Σ + b·d dᵀ` over the packed lower triangle `sigma` of dimension `dev.len()`.
pub(crate) fn scatter_update(sigma: &mut [f64], dev: &[f64], a: f64, b: f64) {
    dispatch!(scatter_update_avx2, scatter_update_body, sigma, dev, a, b)
}

/// Rows of the factor (and of its inverse) computed together, and columns per block within them.
const GROUP: usize = 4;

/// The lane sums of [`dot_f64`] over `[0, len)` (`len` a multiple of four) of each of `R` rows with each
/// of `Q` others: every loaded chunk serves `R` or `Q` products.
#[inline(always)]
fn lanes_of_pairs<const R: usize, const Q: usize>(
    rows: [&[f64]; R],
    cols: [&[f64]; Q],
    len: usize,
) -> [[[f64; 4]; Q]; R] {
    let mut acc = [[[0.0f64; 4]; Q]; R];
    let rows: [&[f64]; R] = std::array::from_fn(|r| &rows[r][..len]);
    let cols: [&[f64]; Q] = std::array::from_fn(|q| &cols[q][..len]);
    let mut c = 0;
    while c < len {
        for (acc_r, row) in acc.iter_mut().zip(&rows) {
            let xs = &row[c..c + 4];
            for (a, col) in acc_r.iter_mut().zip(&cols) {
                let ys = &col[c..c + 4];
                for k in 0..4 {
                    a[k] += xs[k] * ys[k];
                }
            }
        }
        c += 4;
    }
    acc
}

/// Row `j` of a packed triangle whose rows before `j + 1` are in `head`.
#[inline(always)]
fn row_of(head: &[f64], j: usize) -> &[f64] {
    &head[tri(j, 0)..=tri(j, j)]
}

/// `L_ij = (A_ij − Σ_{k<j} L_ik L_jk) / L_jj` for the columns `j0..j0 + width` of row `i` (`j0 ≤ i`, a
/// multiple of four), given the lane sums of their dots over `[0, j0)`: each entry adds its leftover
/// products in order, the ones of the entries just found included, as [`dot_f64`] would. False if the
/// diagonal is reached and is not positive.
#[inline(always)]
fn finish_columns(head: &[f64], row: &mut [f64], i: usize, j0: usize, lanes: &[[f64; 4]]) -> bool {
    for (q, acc) in lanes.iter().enumerate() {
        let j = j0 + q;
        let mut s = fold(acc);
        if j < i {
            let row_j = row_of(head, j);
            for k in j0..j {
                s += row[k] * row_j[k];
            }
            row[j] = (row[j] - s) / row_j[j];
        } else {
            for &v in &row[j0..i] {
                s += v * v;
            }
            let d = row[i] - s;
            if !(d > 0.0 && d.is_finite()) {
                return false;
            }
            row[i] = d.sqrt();
        }
    }
    true
}

/// Row `i` of the factor from column `j_from` (a multiple of four) on, four columns at a time; row `i`
/// itself stands in for the diagonal's "row j" (its first `j0` entries are final).
#[inline(always)]
fn factor_row_from(head: &[f64], row: &mut [f64], i: usize, j_from: usize) -> bool {
    let mut j0 = j_from;
    while j0 <= i {
        let width = (i + 1 - j0).min(GROUP);
        let mut lanes = [[0.0f64; 4]; GROUP];
        {
            let prefix = &row[..j0];
            for (q, l) in lanes.iter_mut().enumerate().take(width) {
                let col = if j0 + q < i {
                    row_of(head, j0 + q)
                } else {
                    prefix
                };
                *l = lanes_of_pairs([prefix], [col], j0)[0][0];
            }
        }
        if !finish_columns(head, row, i, j0, &lanes[..width]) {
            return false;
        }
        j0 += GROUP;
    }
    true
}

/// Rows `i0..i0 + 4` of a packed triangle, each its own slice, from the part that starts at row `i0`.
#[inline(always)]
fn group_rows(group: &mut [f64], i0: usize) -> [&mut [f64]; GROUP] {
    let (r0, rest) = group.split_at_mut(i0 + 1);
    let (r1, rest) = rest.split_at_mut(i0 + 2);
    let (r2, rest) = rest.split_at_mut(i0 + 3);
    [r0, r1, r2, &mut rest[..i0 + 4]]
}

/// Rows `i0..i0 + 4` of the factor: their columns before `i0` in 4 × 4 blocks (every row of the block of
/// columns serves all four rows), then each row's last block in turn, since those depend on one another.
#[inline(always)]
fn factor_group(a: &mut [f64], i0: usize) -> bool {
    let (head, group) = a.split_at_mut(tri(i0, 0));
    let mut rows = group_rows(group, i0);
    let mut j0 = 0;
    while j0 < i0 {
        let cols: [&[f64]; GROUP] = std::array::from_fn(|q| row_of(head, j0 + q));
        let lanes = {
            let prefixes: [&[f64]; GROUP] = std::array::from_fn(|r| &rows[r][..j0]);
            lanes_of_pairs(prefixes, cols, j0)
        };
        for (r, row) in rows.iter_mut().enumerate() {
            // Columns before the row's own index: no diagonal here, so this cannot fail.
            finish_columns(head, row, i0 + r, j0, &lanes[r]);
        }
        j0 += GROUP;
    }
    for r in 0..GROUP {
        let (head, tail) = a.split_at_mut(tri(i0 + r, 0));
        if !factor_row_from(head, &mut tail[..=i0 + r], i0 + r, i0) {
            return false;
        }
    }
    true
}

#[inline(always)]
fn cholesky_body(a: &mut [f64], n: usize) -> bool {
    let mut i = 0;
    while i + GROUP <= n {
        if !factor_group(a, i) {
            return false;
        }
        i += GROUP;
    }
    for i in i..n {
        let (head, tail) = a.split_at_mut(tri(i, 0));
        if !factor_row_from(head, &mut tail[..=i], i, 0) {
            return false;
        }
    }
    true
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn cholesky_avx2(a: &mut [f64], n: usize) -> bool {
    cholesky_body(a, n)
}

/// In-place Cholesky of a packed lower triangle (row-major rows, so every inner product runs over
/// contiguous memory). Returns false if not positive definite.
pub(crate) fn cholesky_packed(a: &mut [f64], n: usize) -> bool {
    dispatch!(cholesky_avx2, cholesky_body, a, n)
}

/// `row −= C_ik M_k` for `k` in `k_from..k_to` in order, `c_row` holding `C_ik`: the terms of row `i` of
/// `M = C⁻¹`, whose row is `(eᵢ − Σ_{k<i} C_ik M_k) / C_ii`. Four rows `M_k` go through the entries they
/// share in one pass. A zero `C_ik` adds no term (subtracting a signed zero could flip the sign of a zero
/// entry), so a block holding one goes row by row.
#[inline(always)]
fn subtract_rows(done: &[f64], c_row: &[f64], row: &mut [f64], k_from: usize, k_to: usize) {
    let axpy = |row: &mut [f64], k: usize| {
        let cik = c_row[k];
        if cik != 0.0 {
            for (r, &mk) in row.iter_mut().zip(row_of(done, k)) {
                *r -= cik * mk;
            }
        }
    };
    let mut k = k_from;
    while k + GROUP <= k_to {
        let c: [f64; GROUP] = std::array::from_fn(|q| c_row[k + q]);
        if c.contains(&0.0) {
            (k..k + GROUP).for_each(|kk| axpy(row, kk));
        } else {
            let m: [&[f64]; GROUP] = std::array::from_fn(|q| row_of(done, k + q));
            subtract_block(&mut [&mut *row], &[c], m, k);
        }
        k += GROUP;
    }
    (k..k_to).for_each(|kk| axpy(row, kk));
}

/// For each output row `r`, the terms of rows `k..k + 4` of `M` in order: entries `0..=k` take all four
/// (one pass loads each `M` chunk once for every output row), entries `k + 1..=k + 3` the longer rows'.
#[inline(always)]
fn subtract_block(outs: &mut [&mut [f64]], c: &[[f64; GROUP]], m: [&[f64]; GROUP], k: usize) {
    let (m0, m1, m2, m3) = (&m[0][..=k], &m[1][..=k], &m[2][..=k], &m[3][..=k]);
    for (out, c) in outs.iter_mut().zip(c) {
        // Zipped slices of one length, so that the loop vectorises across the entries.
        let entries = out[..=k].iter_mut().zip(m0).zip(m1).zip(m2).zip(m3);
        for ((((o, &a), &b), &d), &e) in entries {
            *o = (((*o - c[0] * a) - c[1] * b) - c[2] * d) - c[3] * e;
        }
        for q in 1..GROUP {
            for j in k + 1..=k + q {
                out[j] -= c[q] * m[q][j];
            }
        }
    }
}

/// Row `i` of `M`, once every term is in.
#[inline(always)]
fn close_row(row: &mut [f64], c_ii: f64) {
    let i = row.len() - 1;
    row[i] = 1.0;
    let inv = 1.0 / c_ii;
    row.iter_mut().for_each(|r| *r *= inv);
}

/// Rows `i0..i0 + 4` of `M`: the terms of the rows before `i0` in blocks of four rows shared by all four
/// outputs, then each output's terms of the group's earlier rows, in order.
#[inline(always)]
fn invert_group(c: &[f64], m: &mut [f64], i0: usize) {
    let (done, group) = m.split_at_mut(tri(i0, 0));
    let c_rows: [&[f64]; GROUP] = std::array::from_fn(|r| row_of(c, i0 + r));
    let mut outs = group_rows(group, i0);
    let mut k = 0;
    while k < i0 {
        let cs: [[f64; GROUP]; GROUP] =
            std::array::from_fn(|r| std::array::from_fn(|q| c_rows[r][k + q]));
        if cs.iter().flatten().any(|&v| v == 0.0) {
            for (r, out) in outs.iter_mut().enumerate() {
                subtract_rows(done, c_rows[r], out, k, k + GROUP);
            }
        } else {
            let mk: [&[f64]; GROUP] = std::array::from_fn(|q| row_of(done, k + q));
            subtract_block(&mut outs, &cs, mk, k);
        }
        k += GROUP;
    }
    for r in 0..GROUP {
        let (done, rest) = m.split_at_mut(tri(i0 + r, 0));
        let row = &mut rest[..=i0 + r];
        subtract_rows(done, c_rows[r], row, i0, i0 + r);
        close_row(row, c_rows[r][i0 + r]);
    }
}

#[inline(always)]
fn invert_body(c: &[f64], n: usize, m: &mut [f64]) {
    let mut i = 0;
    while i + GROUP <= n {
        invert_group(c, m, i);
        i += GROUP;
    }
    for i in i..n {
        let (done, rest) = m.split_at_mut(tri(i, 0));
        let c_row = row_of(c, i);
        let row = &mut rest[..=i];
        subtract_rows(done, c_row, row, 0, i);
        close_row(row, c_row[i]);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn invert_avx2(c: &[f64], n: usize, m: &mut [f64]) {
    invert_body(c, n, m)
}

/// `C⁻¹` of a packed lower factor, packed the same way, accumulated in f64 and rounded to f32.
pub(crate) fn invert_lower_packed(c: &[f64], n: usize) -> Vec<f32> {
    let mut m = vec![0.0f64; c.len()];
    invert_into(c, n, &mut m);
    m.into_iter().map(|v| v as f32).collect()
}

fn invert_into(c: &[f64], n: usize, m: &mut [f64]) {
    dispatch!(invert_avx2, invert_body, c, n, m)
}

/// Solves `(C Cᵀ) y = b` given the packed lower factor.
pub fn cholesky_solve(c: &[f64], n: usize, b: &[f64]) -> Vec<f64> {
    let mut y = vec![0.0; n];
    for i in 0..n {
        let acc = dot_f64(&c[tri(i, 0)..tri(i, i)], &y[..i]);
        y[i] = (b[i] - acc) / c[tri(i, i)];
    }
    for i in (0..n).rev() {
        let mut acc = 0.0;
        for (k, yk) in y.iter().enumerate().skip(i + 1) {
            acc += c[tri(k, i)] * yk;
        }
        y[i] = (y[i] - acc) / c[tri(i, i)];
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The plain loops the kernels replace, the reference for their bits.
    fn cholesky_plain(a: &mut [f64], n: usize) -> bool {
        for i in 0..n {
            for j in 0..=i {
                let (head, tail) = a.split_at_mut(tri(i, 0));
                let row_i = &tail[..=i];
                let s = if j == i {
                    row_i[i] - dot_f64(&row_i[..i], &row_i[..i])
                } else {
                    let row_j = &head[tri(j, 0)..=tri(j, j)];
                    (row_i[j] - dot_f64(&row_i[..j], &row_j[..j])) / row_j[j]
                };
                if j == i {
                    if !(s > 0.0 && s.is_finite()) {
                        return false;
                    }
                    tail[i] = s.sqrt();
                } else {
                    tail[j] = s;
                }
            }
        }
        true
    }

    fn invert_plain(c: &[f64], n: usize) -> Vec<f32> {
        let mut m = vec![0.0f64; c.len()];
        for i in 0..n {
            let (done, rest) = m.split_at_mut(tri(i, 0));
            let row = &mut rest[..=i];
            for k in 0..i {
                let cik = c[tri(i, k)];
                if cik == 0.0 {
                    continue;
                }
                for (r, &mk) in row.iter_mut().zip(&done[tri(k, 0)..=tri(k, k)]) {
                    *r -= cik * mk;
                }
            }
            row[i] = 1.0;
            let inv = 1.0 / c[tri(i, i)];
            row.iter_mut().for_each(|r| *r *= inv);
        }
        m.into_iter().map(|v| v as f32).collect()
    }

    /// A random covariance `X Xᵀ/m + sI` packed, with some exact zeros off the diagonal when `sparse`.
    fn spd(n: usize, seed: u64, sparse: bool) -> Vec<f64> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let m = n + 3;
        let x: Vec<f64> = (0..n * m).map(|_| rng.random::<f64>() - 0.5).collect();
        let mut a = vec![0.0; n * (n + 1) / 2];
        for i in 0..n {
            for j in 0..=i {
                let s: f64 = (0..m).map(|k| x[i * m + k] * x[j * m + k]).sum();
                a[tri(i, j)] = s / m as f64 + if i == j { 1e-3 } else { 0.0 };
            }
        }
        if sparse {
            // Kept positive definite by a heavier diagonal.
            for i in 0..n {
                a[tri(i, i)] += 0.05 * n as f64;
                for j in (0..i).step_by(5).filter(|_| i % 3 == 0) {
                    a[tri(i, j)] = 0.0;
                }
            }
        }
        a
    }

    #[test]
    fn blocked_kernels_give_the_plain_loops_bits() {
        for (n, sparse) in [
            (1, false),
            (2, false),
            (5, false),
            (9, true),
            (64, false),
            (203, true),
        ] {
            let a = spd(n, n as u64, sparse);
            let (mut fast, mut plain) = (a.clone(), a.clone());
            assert!(cholesky_plain(&mut plain, n), "n={n}");
            assert!(cholesky_packed(&mut fast, n), "n={n}");
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&fast), bits(&plain), "factor, n={n}");
            // The portable build of the same kernel, whatever this CPU runs.
            let mut portable = a.clone();
            assert!(cholesky_body(&mut portable, n));
            assert_eq!(bits(&portable), bits(&plain), "portable factor, n={n}");

            let mut factor = plain.clone();
            if sparse {
                // Zeros in the factor itself exercise the inversion's row-by-row path.
                for i in (0..n).step_by(4) {
                    for j in (0..i).step_by(3) {
                        factor[tri(i, j)] = 0.0;
                    }
                }
            }
            let inv_plain = invert_plain(&factor, n);
            let inv_fast = invert_lower_packed(&factor, n);
            let mut portable = vec![0.0; factor.len()];
            invert_body(&factor, n, &mut portable);
            let f32_bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(f32_bits(&inv_fast), f32_bits(&inv_plain), "inverse, n={n}");
            let portable: Vec<f32> = portable.into_iter().map(|v| v as f32).collect();
            assert_eq!(
                f32_bits(&portable),
                f32_bits(&inv_plain),
                "portable inverse, n={n}"
            );
        }
    }

    #[test]
    fn a_matrix_that_is_not_positive_definite_is_refused() {
        let n = 6;
        let mut a = spd(n, 1, false);
        a[tri(4, 4)] = -1.0;
        assert!(!cholesky_packed(&mut a, n));
    }

    #[test]
    fn the_inverse_undoes_the_factor() {
        let n = 37;
        let mut c = spd(n, 7, false);
        assert!(cholesky_packed(&mut c, n));
        let m = invert_lower_packed(&c, n);
        for i in 0..n {
            for j in 0..=i {
                let s: f64 = (j..=i)
                    .map(|k| f64::from(m[tri(i, k)]) * c[tri(k, j)])
                    .sum();
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((s - want).abs() < 1e-4, "({i},{j}) {s}");
            }
        }
    }

    #[test]
    fn the_scatter_update_is_the_same_on_every_build() {
        let n = 45;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let sigma: Vec<f64> = (0..n * (n + 1) / 2).map(|_| rng.random::<f64>()).collect();
        let dev: Vec<f64> = (0..n).map(|_| rng.random::<f64>() - 0.5).collect();
        let (mut fast, mut portable) = (sigma.clone(), sigma);
        scatter_update(&mut fast, &dev, 0.97, 0.013);
        scatter_update_body(&mut portable, &dev, 0.97, 0.013);
        assert_eq!(fast, portable);
        assert_eq!(fast[tri(3, 2)].to_bits(), portable[tri(3, 2)].to_bits());
    }
}
