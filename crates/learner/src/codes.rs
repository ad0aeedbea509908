//! Int8 codes of the node rows, and the distance intervals they give.
//!
//! At 10k nodes of d = 1280 the f32 rows take 51 MB, so a scan streams them
//! from memory and is bandwidth-bound. The codes take a quarter of that and
//! stay in the last-level cache. Every code carries a bound on how far the
//! distance it gives can lie from the f32 distance, so a search (the probe in
//! `space`) scans the codes, keeps each row whose interval could still reach
//! the k best, and re-scores those from the f32 rows: the answer is the exact
//! scan's, to the bit, including the order of ties.

use super::metric::Metric;

/// Largest code magnitude; symmetric so that negation is exact.
const CODE_MAX: f32 = 127.0;

/// Relative allowance for the rounding of the f32 distance and of the norms,
/// far above what 1280-term f32 sums can accumulate (about 1e-5).
const ROUNDING_SLACK: f64 = 1e-4;

/// Per-row int8 codes `row ≈ scale · code`, with what the bound needs.
#[derive(Debug, Clone, Default)]
pub(crate) struct RowCodes {
    codes: Vec<i8>,
    scale: Vec<f32>,
    /// `‖row − scale · code‖₂`, rounded up.
    residual: Vec<f32>,
    /// `‖row‖₂²` and `‖row‖₂`.
    sq_norm: Vec<f32>,
    norm: Vec<f32>,
}

impl RowCodes {
    fn encode(row: &[f32], codes: &mut [i8]) -> (f32, f32, f32) {
        let peak = row.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let scale = if peak > 0.0 { peak / CODE_MAX } else { 0.0 };
        let inv = if scale > 0.0 { 1.0 / scale } else { 0.0 };
        let mut residual = 0.0f64;
        let mut sq_norm = 0.0f64;
        for (c, &v) in codes.iter_mut().zip(row) {
            let q = (v * inv).round().clamp(-CODE_MAX, CODE_MAX);
            *c = q as i8;
            let e = f64::from(v) - f64::from(scale) * f64::from(q);
            residual += e * e;
            sq_norm += f64::from(v) * f64::from(v);
        }
        let residual = (residual.sqrt() * (1.0 + 1e-6)) as f32;
        (scale, residual, sq_norm as f32)
    }

    pub fn push(&mut self, row: &[f32]) {
        let start = self.codes.len();
        self.codes.resize(start + row.len(), 0);
        let (s, r, n) = Self::encode(row, &mut self.codes[start..]);
        self.scale.push(s);
        self.residual.push(r);
        self.sq_norm.push(n);
        self.norm.push(n.sqrt());
    }

    pub fn set(&mut self, slot: usize, row: &[f32]) {
        let d = row.len();
        let (s, r, n) = Self::encode(row, &mut self.codes[slot * d..(slot + 1) * d]);
        self.scale[slot] = s;
        self.residual[slot] = r;
        self.sq_norm[slot] = n;
        self.norm[slot] = n.sqrt();
    }

    /// Moves the last row into `slot` and drops the last, as the row matrix does.
    pub fn swap_remove(&mut self, slot: usize, dim: usize) {
        let last = self.scale.len() - 1;
        if slot != last {
            self.codes
                .copy_within(last * dim..(last + 1) * dim, slot * dim);
        }
        self.codes.truncate(last * dim);
        self.scale.swap_remove(slot);
        self.residual.swap_remove(slot);
        self.sq_norm.swap_remove(slot);
        self.norm.swap_remove(slot);
    }
}

/// A query coded as i16 against which the int8 codes are scanned.
struct QueryCode {
    codes: Vec<i16>,
    scale: f64,
    /// `‖q − scale · code‖₂`.
    residual: f64,
    norm: f64,
    sq_norm: f64,
}

impl QueryCode {
    fn new(q: &[f32]) -> Self {
        // The kernel sums pairs of i8·i16 products into i32 lanes, one pair per
        // 16 components per lane; the peak keeps that sum from overflowing.
        let lanes_terms = (q.len() / 8).max(1) as f64;
        let limit = (f64::from(i32::MAX) / (2.0 * 127.0 * lanes_terms)).floor();
        let code_max = limit.min(f64::from(i16::MAX));
        let peak = q.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let scale = if peak > 0.0 {
            f64::from(peak) / code_max
        } else {
            0.0
        };
        let inv = if scale > 0.0 { 1.0 / scale } else { 0.0 };
        let mut residual = 0.0f64;
        let mut sq_norm = 0.0f64;
        let codes = q
            .iter()
            .map(|&v| {
                let c = (f64::from(v) * inv).round().clamp(-code_max, code_max);
                let e = f64::from(v) - scale * c;
                residual += e * e;
                sq_norm += f64::from(v) * f64::from(v);
                c as i16
            })
            .collect();
        Self {
            codes,
            scale,
            residual: residual.sqrt() * (1.0 + 1e-6),
            norm: sq_norm.sqrt(),
            sq_norm,
        }
    }
}

/// Integer dot products of the query code with every row code.
fn scan_codes(q: &[i16], codes: &[i8], out: &mut [i32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has just been checked for the feature the function is compiled with.
        unsafe { scan_codes_avx2(q, codes, out) };
        return;
    }
    for (o, r) in out.iter_mut().zip(codes.chunks_exact(q.len())) {
        *o = dot_scalar(q, r);
    }
}

fn dot_scalar(q: &[i16], r: &[i8]) -> i32 {
    q.iter()
        .zip(r)
        .map(|(&a, &b)| i32::from(a) * i32::from(b))
        .sum()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn scan_codes_avx2(q: &[i16], codes: &[i8], out: &mut [i32]) {
    use std::arch::x86_64::*;
    let d = q.len();
    let body = d / 32 * 32;
    for (o, r) in out.iter_mut().zip(codes.chunks_exact(d)) {
        let mut acc0 = _mm256_setzero_si256();
        let mut acc1 = _mm256_setzero_si256();
        let mut i = 0;
        while i < body {
            // SAFETY: i + 32 ≤ d = r.len() = q.len(); unaligned loads.
            unsafe {
                let r0 = _mm256_cvtepi8_epi16(_mm_loadu_si128(r.as_ptr().add(i).cast()));
                let r1 = _mm256_cvtepi8_epi16(_mm_loadu_si128(r.as_ptr().add(i + 16).cast()));
                let q0 = _mm256_loadu_si256(q.as_ptr().add(i).cast());
                let q1 = _mm256_loadu_si256(q.as_ptr().add(i + 16).cast());
                acc0 = _mm256_add_epi32(acc0, _mm256_madd_epi16(r0, q0));
                acc1 = _mm256_add_epi32(acc1, _mm256_madd_epi16(r1, q1));
            }
            i += 32;
        }
        let acc = _mm256_add_epi32(acc0, acc1);
        let folded = _mm_add_epi32(
            _mm256_castsi256_si128(acc),
            _mm256_extracti128_si256(acc, 1),
        );
        let folded = _mm_add_epi32(folded, _mm_shuffle_epi32(folded, 0b01_00_11_10));
        let folded = _mm_add_epi32(folded, _mm_shuffle_epi32(folded, 0b10_11_00_01));
        *o = _mm_cvtsi128_si32(folded) + dot_scalar(&q[body..], &r[body..]);
    }
}

/// Below this many rows one thread scans the codes faster than two.
const PARALLEL_MIN_ROWS: usize = 16_384;

impl RowCodes {
    /// Lower and upper bounds of the raw distance from `q` to every coded row,
    /// in slot order.
    pub fn intervals(&self, metric: Metric, q: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let n = self.scale.len();
        let code = QueryCode::new(q);
        let mut dots = vec![0i32; n];
        let d = q.len();
        if n >= PARALLEL_MIN_ROWS {
            let half = n / 2;
            let (o1, o2) = dots.split_at_mut(half);
            let (c1, c2) = self.codes.split_at(half * d);
            std::thread::scope(|s| {
                s.spawn(|| scan_codes(&code.codes, c1, o1));
                scan_codes(&code.codes, c2, o2);
            });
        } else {
            scan_codes(&code.codes, &self.codes, &mut dots);
        }
        let mut lo = Vec::with_capacity(n);
        let mut hi = Vec::with_capacity(n);
        for (slot, &dot) in dots.iter().enumerate() {
            let rs = f64::from(self.scale[slot]);
            let approx_ip = code.scale * rs * f64::from(dot);
            // q·r − q̂·r̂ = q·e_r + e_q·r̂ with r̂ = row − e_r, bounded by Cauchy–Schwarz.
            let r_norm = f64::from(self.norm[slot]);
            let r_res = f64::from(self.residual[slot]);
            let ip_err = code.norm * r_res + code.residual * (r_norm + r_res);
            let (approx, err) = match metric {
                Metric::Cosine => (
                    1.0 - approx_ip,
                    ip_err + ROUNDING_SLACK * code.norm * r_norm + 1e-6,
                ),
                Metric::Whitened => {
                    let norms = code.sq_norm + f64::from(self.sq_norm[slot]);
                    (
                        norms - 2.0 * approx_ip,
                        2.0 * ip_err + ROUNDING_SLACK * norms + 1e-6,
                    )
                }
            };
            // The slack terms exceed the half-ulp rounding to f32 many times over.
            lo.push((approx - err) as f32);
            hi.push((approx + err) as f32);
        }
        (lo, hi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn kernel_matches_scalar_dot() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for d in [1, 15, 32, 33, 1280, 2561] {
            let q: Vec<i16> = (0..d).map(|_| rng.random_range(-20000..=20000)).collect();
            let r: Vec<i8> = (0..3 * d).map(|_| rng.random_range(-127..=127)).collect();
            let mut out = vec![0; 3];
            scan_codes(&q, &r, &mut out);
            for (o, row) in out.iter().zip(r.chunks_exact(d)) {
                assert_eq!(*o, dot_scalar(&q, row), "d={d}");
            }
        }
    }
}
