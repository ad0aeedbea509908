//! Lane-wise f32 sums that vectorise and give the same bits on every build,
//! under the distance kernels and the whitening product alike.

/// Lanes of the accumulators: two AVX registers, or four SSE ones.
pub const LANES: usize = 16;

/// `Σ term(a_i, b_i)` over [`LANES`] independent accumulators, so that the loop
/// vectorises: the whole chunks go lane by lane, `fold` reduces the lanes, and
/// the leftover pairs are then added in order. Every kernel with the same
/// `term` and `fold` gives the same bits, whatever it is compiled for, since
/// each lane adds in the same order and nothing is fused.
#[inline(always)]
pub fn lane_sum(
    a: &[f32],
    b: &[f32],
    term: impl Fn(f32, f32) -> f32,
    fold: impl FnOnce(&[f32; LANES]) -> f32,
) -> f32 {
    let mut acc = [0.0f32; LANES];
    let ca = a.chunks_exact(LANES);
    let cb = b.chunks_exact(LANES);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..LANES {
            acc[k] += term(x[k], y[k]);
        }
    }
    let mut s = fold(&acc);
    for (&x, &y) in ra.iter().zip(rb) {
        s += term(x, y);
    }
    s
}

#[inline(always)]
fn product(x: f32, y: f32) -> f32 {
    x * y
}

#[inline(always)]
pub(crate) fn in_order(acc: &[f32; LANES]) -> f32 {
    acc.iter().sum()
}

#[inline(always)]
pub(crate) fn dot_lanes(a: &[f32], b: &[f32]) -> f32 {
    lane_sum(a, b, product, in_order)
}
