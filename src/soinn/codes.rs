//! Int8 codes of the node rows, and the exact nearest-node search built on them.
//!
//! At 10k nodes of d = 1280 the f32 rows take 51 MB, so a scan streams them
//! from memory and is bandwidth-bound. The codes take a quarter of that and
//! stay in the last-level cache. Every code carries a bound on how far the
//! distance it gives can lie from the f32 distance, so a search scans the
//! codes, keeps each row whose interval could still reach the k best, and
//! re-scores those from the f32 rows: the answer is the exact scan's, to the
//! bit, including the order of ties.

use super::graph::NodeId;
use super::metric::Metric;
use super::search::{raw_distance, Space};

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

    /// Moves the last row into `slot` and drops the last, as [`Space`] does.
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

/// Distance intervals from one query to every row, and exact selections from
/// them.
pub(crate) struct Probe<'a> {
    space: &'a Space,
    q: &'a [f32],
    /// Lower and upper bound of each slot's raw distance.
    lo: Vec<f32>,
    hi: Vec<f32>,
}

impl<'a> Probe<'a> {
    pub fn new(space: &'a Space, q: &'a [f32]) -> Self {
        let n = space.len();
        let code = QueryCode::new(q);
        let mut dots = vec![0i32; n];
        let codes = &space.codes().codes;
        let d = space.dim;
        if n >= PARALLEL_MIN_ROWS {
            let half = n / 2;
            let (o1, o2) = dots.split_at_mut(half);
            let (c1, c2) = codes.split_at(half * d);
            std::thread::scope(|s| {
                s.spawn(|| scan_codes(&code.codes, c1, o1));
                scan_codes(&code.codes, c2, o2);
            });
        } else {
            scan_codes(&code.codes, codes, &mut dots);
        }
        let rc = space.codes();
        let mut lo = Vec::with_capacity(n);
        let mut hi = Vec::with_capacity(n);
        for (slot, &dot) in dots.iter().enumerate() {
            let rs = f64::from(rc.scale[slot]);
            let approx_ip = code.scale * rs * f64::from(dot);
            // q·r − q̂·r̂ = q·e_r + e_q·r̂ with r̂ = row − e_r, bounded by Cauchy–Schwarz.
            let r_norm = f64::from(rc.norm[slot]);
            let r_res = f64::from(rc.residual[slot]);
            let ip_err = code.norm * r_res + code.residual * (r_norm + r_res);
            let (approx, err) = match space.metric {
                Metric::Cosine => (
                    1.0 - approx_ip,
                    ip_err + ROUNDING_SLACK * code.norm * r_norm + 1e-6,
                ),
                Metric::Whitened => {
                    let norms = code.sq_norm + f64::from(rc.sq_norm[slot]);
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
        Self { space, q, lo, hi }
    }

    /// The `k` nearest slots accepted by `keep`, ranked by raw distance plus
    /// `bias(slot)`, as (ranking value, id) sorted by value then id: exactly
    /// what ranking the f32 distances of every slot gives.
    pub fn nearest(
        &self,
        k: usize,
        keep: impl Fn(usize) -> bool,
        bias: Option<&dyn Fn(usize) -> f32>,
    ) -> Vec<(f32, NodeId)> {
        if k == 0 {
            return Vec::new();
        }
        let b = |slot: usize| bias.map_or(0.0, |f| f(slot));
        // The k-th smallest upper bound: no row whose lower bound exceeds it can
        // be among the k nearest.
        let mut uppers: Vec<f32> = Vec::with_capacity(k + 1);
        for slot in 0..self.hi.len() {
            if !keep(slot) {
                continue;
            }
            let h = self.hi[slot] + b(slot);
            if uppers.len() == k && h >= uppers[k - 1] {
                continue;
            }
            let pos = uppers.partition_point(|&u| u <= h);
            uppers.insert(pos, h);
            uppers.truncate(k);
        }
        let Some(&cut) = uppers.last() else {
            return Vec::new();
        };
        let cut = if uppers.len() < k { f32::INFINITY } else { cut };
        let mut best: Vec<(f32, NodeId)> = Vec::with_capacity(k + 1);
        for slot in 0..self.lo.len() {
            if self.lo[slot] + b(slot) > cut || !keep(slot) {
                continue;
            }
            let v = raw_distance(self.space.metric, self.q, self.space.row(slot)) + b(slot);
            let id = self.space.ids[slot];
            if best.len() == k && (v, id) >= best[k - 1] {
                continue;
            }
            let pos = best.partition_point(|&e| e < (v, id));
            best.insert(pos, (v, id));
            best.truncate(k);
        }
        best
    }

    /// The raw distance to the nearest row of every class present and that
    /// row's node, indexed by class (infinite distance for classes without
    /// rows); ties go to the smaller id, as in [`Probe::nearest`].
    pub fn nearest_per_class(&self, classes: usize) -> Vec<(f32, NodeId)> {
        let mut cut = vec![f32::INFINITY; classes];
        for (slot, &h) in self.hi.iter().enumerate() {
            let c = self.space.classes[slot] as usize;
            cut[c] = cut[c].min(h);
        }
        let mut best = vec![(f32::INFINITY, NodeId::MAX); classes];
        for (slot, &l) in self.lo.iter().enumerate() {
            let c = self.space.classes[slot] as usize;
            if l > cut[c] {
                continue;
            }
            let v = raw_distance(self.space.metric, self.q, self.space.row(slot));
            let id = self.space.ids[slot];
            if (v, id) < best[c] {
                best[c] = (v, id);
            }
        }
        best
    }

    /// Rows an unfiltered `nearest(k)` re-scores: how tight the bounds are.
    #[cfg(test)]
    pub fn rescored(&self, k: usize) -> usize {
        let mut his = self.hi.clone();
        if his.is_empty() {
            return 0;
        }
        let k = k.min(his.len()).max(1);
        let (_, &mut cut, _) = his.select_nth_unstable_by(k - 1, f32::total_cmp);
        self.lo.iter().filter(|&&l| l <= cut).count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Rows in a few tight clusters, so that near-ties and wide bound bands
    /// both occur.
    fn space(metric: Metric, n: usize, dim: usize, seed: u64) -> Space {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let centres: Vec<Vec<f32>> = (0..6)
            .map(|_| (0..dim).map(|_| rng.random::<f32>() - 0.5).collect())
            .collect();
        let mut s = Space::new(dim, metric);
        for i in 0..n {
            let c = &centres[i % centres.len()];
            let mut row: Vec<f32> = c
                .iter()
                .map(|v| v + 0.02 * (rng.random::<f32>() - 0.5))
                .collect();
            match metric {
                Metric::Cosine => {
                    let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt();
                    row.iter_mut().for_each(|v| *v /= norm);
                }
                Metric::Whitened => row.iter_mut().for_each(|v| *v *= 40.0),
            }
            // A few exact duplicates tie on distance and must rank by id.
            if i % 17 == 5 {
                let prev = s.row(s.len() - 1).to_vec();
                row = prev;
            }
            s.push(i as NodeId * 3 + 1, (i % 5) as u32, &row);
        }
        s
    }

    fn query(s: &Space, rng: &mut ChaCha8Rng) -> Vec<f32> {
        let base = s.row(rng.random_range(0..s.len())).to_vec();
        let mut q: Vec<f32> = base
            .iter()
            .map(|v| v + 0.01 * v.abs().max(0.01) * (rng.random::<f32>() - 0.5))
            .collect();
        if s.metric == Metric::Cosine {
            let norm = q.iter().map(|v| v * v).sum::<f32>().sqrt();
            q.iter_mut().for_each(|v| *v /= norm);
        }
        q
    }

    #[test]
    fn probe_answers_equal_the_f32_scan() {
        for metric in [Metric::Cosine, Metric::Whitened] {
            for dim in [1280, 77] {
                let mut s = space(metric, 600, dim, 3);
                // Removal and in-place updates must keep the codes in step.
                for id in [1, 31, 601] {
                    s.remove(id);
                }
                let moved = s.ids[10];
                s.update_row(moved, |r| r.iter_mut().for_each(|v| *v *= 0.9));
                let mut rng = ChaCha8Rng::seed_from_u64(9);
                for _ in 0..40 {
                    let q = query(&s, &mut rng);
                    let exact = s.scan(&q);
                    let probe = s.probe(&q);
                    for k in [1, 2, 5, 32] {
                        assert_eq!(
                            probe.nearest(k, |_| true, None),
                            s.nearest_filtered(&exact, k, |_| true),
                            "{metric:?} d={dim} k={k}"
                        );
                        let keep = |slot: usize| s.classes[slot] != 2;
                        assert_eq!(
                            probe.nearest(k, keep, None),
                            s.nearest_filtered(&exact, k, keep)
                        );
                        let bias = |slot: usize| (s.ids[slot] % 7) as f32 * 1e-3;
                        let biased: Vec<f32> = exact
                            .iter()
                            .enumerate()
                            .map(|(slot, d)| d + bias(slot))
                            .collect();
                        assert_eq!(
                            probe.nearest(k, |_| true, Some(&bias)),
                            s.nearest_filtered(&biased, k, |_| true)
                        );
                    }
                    let mut per_class = vec![(f32::INFINITY, NodeId::MAX); 5];
                    for (slot, &d) in exact.iter().enumerate() {
                        let c = s.classes[slot] as usize;
                        if (d, s.ids[slot]) < per_class[c] {
                            per_class[c] = (d, s.ids[slot]);
                        }
                    }
                    assert_eq!(probe.nearest_per_class(5), per_class);
                }
            }
        }
    }

    #[test]
    fn bounds_prune_most_rows() {
        let s = space(Metric::Cosine, 3000, 1280, 4);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let q = query(&s, &mut rng);
        // Six clusters: the band around the winner should hold about one.
        let rescored = s.probe(&q).rescored(5);
        assert!(rescored < 3000 / 3, "{rescored} of 3000 rows re-scored");
    }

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
