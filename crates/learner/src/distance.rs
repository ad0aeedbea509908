//! The distance kernels under every nearest-node search, and the network's
//! metric in the form other code measures with.
//!
//! A *row* is a vector mapped into metric space by [`Soinn::metric_row`]
//! (the unit vector for cosine, the whitened vector for Mahalanobis); node
//! rows are stored that way ([`NodeRecord::row`]). [`Metric::distance`] and
//! [`Metric::distances`] are the distance the network's thresholds, margins and
//! reported distances use, computed by the same kernels as its searches, so a
//! caller that measures with them agrees with the network to the bit.
//!
//! [`Soinn::metric_row`]: super::Soinn::metric_row
//! [`NodeRecord::row`]: super::NodeRecord::row

use super::lanes::{dot_lanes, in_order};
// Kept reachable here for the baselines' kernels.
pub(crate) use super::lanes::lane_sum;
use super::metric::Metric;

#[inline(always)]
fn squared_gap(x: f32, y: f32) -> f32 {
    let d = x - y;
    d * d
}

#[inline(always)]
fn sq_l2_lanes(a: &[f32], b: &[f32]) -> f32 {
    lane_sum(a, b, squared_gap, in_order)
}

// The same lane-wise sums compiled for AVX2: twice the width, and bit for bit
// the same result. (A generic "run this closure on AVX2" wrapper measured a
// quarter slower here, so each kernel has its own copy.)
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn dot_avx2(a: &[f32], b: &[f32]) -> f32 {
    dot_lanes(a, b)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn sq_l2_avx2(a: &[f32], b: &[f32]) -> f32 {
    sq_l2_lanes(a, b)
}

#[inline]
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has just been checked for the feature the function is compiled with.
        return unsafe { dot_avx2(a, b) };
    }
    dot_lanes(a, b)
}

#[inline]
pub(crate) fn sq_l2(a: &[f32], b: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: as in `dot`.
        return unsafe { sq_l2_avx2(a, b) };
    }
    sq_l2_lanes(a, b)
}

/// Raw comparable distance between a query row and a stored row: `1 − cos`
/// for cosine, squared Euclidean in whitened space. [`true_distance`] maps it
/// to the distance used by thresholds and density.
#[inline]
pub(crate) fn raw_distance(metric: Metric, q: &[f32], r: &[f32]) -> f32 {
    match metric {
        Metric::Cosine => 1.0 - dot(q, r),
        Metric::Whitened => sq_l2(q, r),
    }
}

#[inline]
pub(crate) fn true_distance(metric: Metric, raw: f32) -> f32 {
    match metric {
        Metric::Cosine => raw.max(0.0),
        Metric::Whitened => raw.max(0.0).sqrt(),
    }
}

/// Raw distances from `q` to each row of the row-major matrix `rows`
/// (`q.len()` wide), in order.
pub(crate) fn raw_distances<'a>(
    metric: Metric,
    q: &'a [f32],
    rows: &'a [f32],
) -> impl Iterator<Item = f32> + 'a {
    let d = q.len();
    // `chunks_exact` rejects a width of zero; a zero-width query has no rows.
    (d > 0)
        .then(|| rows.chunks_exact(d))
        .into_iter()
        .flatten()
        .map(move |r| raw_distance(metric, q, r))
}

impl Metric {
    /// Distance between two rows in metric space: what the network's
    /// thresholds, confidences and reported distances are made of.
    pub fn distance(self, a: &[f32], b: &[f32]) -> f32 {
        true_distance(self, raw_distance(self, a, b))
    }

    /// [`Metric::distance`] from the row `q` to each row of the row-major
    /// matrix `rows` (`q.len()` wide), in order.
    pub fn distances<'a>(self, q: &'a [f32], rows: &'a [f32]) -> impl Iterator<Item = f32> + 'a {
        raw_distances(self, q, rows).map(move |r| true_distance(self, r))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn wide_kernels_give_the_portable_bits() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        for d in [1, 16, 31, 1280, 2560] {
            let a: Vec<f32> = (0..d).map(|_| rng.random::<f32>() - 0.5).collect();
            let b: Vec<f32> = (0..d).map(|_| rng.random::<f32>() * 40.0).collect();
            assert_eq!(dot(&a, &b).to_bits(), dot_lanes(&a, &b).to_bits(), "d={d}");
            assert_eq!(
                sq_l2(&a, &b).to_bits(),
                sq_l2_lanes(&a, &b).to_bits(),
                "d={d}"
            );
        }
    }

    #[test]
    fn matrix_distances_are_the_pairwise_ones() {
        let q = [0.5f32, 0.25, 0.0];
        let rows = [1.0f32, 0.0, 0.0, 0.0, 0.0, 1.0];
        for metric in [Metric::Cosine, Metric::Whitened] {
            let all: Vec<f32> = metric.distances(&q, &rows).collect();
            assert_eq!(
                all,
                vec![
                    metric.distance(&q, &rows[..3]),
                    metric.distance(&q, &rows[3..])
                ]
            );
        }
        assert_eq!(Metric::Cosine.distance(&q, &rows[..3]), 0.5);
        assert_eq!(Metric::Whitened.distance(&q, &rows[3..]), 1.3125f32.sqrt());
        assert_eq!(Metric::Cosine.distances(&[], &rows).count(), 0);
    }
}
