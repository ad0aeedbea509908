//! Depth processing: hole filling, surface normals, and foreground derivation when no mask is
//! given.

use ::image::{GrayImage, RgbImage};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::image::DepthImage;

const HALF: i64 = 2; // 5×5 window

/// Fills every missing (0) pixel with the median of the valid values in its 5×5 window.
///
/// Missing pixels are visited in a seeded random order so that holes, which sit mostly along
/// object borders, are not always grown from the same side (which would systematically shift
/// edges). Filled values count as valid for later fills, so large holes close from their rim
/// inwards. Work is organised in rounds: a round holds the missing pixels that currently have a
/// valid neighbour, shuffled; pixels that become fillable during a round wait for the next one.
/// Each missing pixel is queued once, so the cost is O(missing × 25) regardless of hole shape.
///
/// Returns the number of pixels filled. A map without any valid value is left unchanged (the
/// validation step rejects such inputs before they get here).
pub fn fill_holes(depth: &mut DepthImage, seed: u64) -> usize {
    let (w, h) = (depth.width() as usize, depth.height() as usize);
    let data: &mut [u16] = depth;
    if !data.iter().any(|&v| v != 0) {
        return 0;
    }
    let mut queued = vec![false; w * h];
    let mut current: Vec<u32> = Vec::new();
    for y in 0..h {
        let row = &data[y * w..(y + 1) * w];
        // Most rows of a real depth map have few holes; a vectorised search skips them quickly.
        if !row.contains(&0) {
            continue;
        }
        for (x, _) in row.iter().enumerate().filter(|(_, &v)| v == 0) {
            if has_valid_neighbour(data, w, h, x, y) {
                queued[y * w + x] = true;
                current.push((y * w + x) as u32);
            }
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut next: Vec<u32> = Vec::new();
    let mut filled = 0;
    let mut window = [u16::MAX; 32];
    while !current.is_empty() {
        current.shuffle(&mut rng);
        for &i in &current {
            let i = i as usize;
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            let (x0, x1) = (
                (x - HALF).max(0) as usize,
                (x + HALF).min(w as i64 - 1) as usize,
            );
            let (y0, y1) = (
                (y - HALF).max(0) as usize,
                (y + HALF).min(h as i64 - 1) as usize,
            );
            // Branch-free gather: every value is written, only valid ones advance the cursor;
            // the tail stays u16::MAX so it ranks above every valid value.
            window.fill(u16::MAX);
            let mut n = 0;
            for yy in y0..=y1 {
                let row = &data[yy * w..yy * w + w];
                for &v in &row[x0..=x1] {
                    window[n] = v;
                    n += usize::from(v != 0);
                }
            }
            window[n] = u16::MAX;
            // A queued pixel had a valid neighbour when queued and values are never removed, so
            // n ≥ 1 always holds; the guard only keeps a logic error from writing garbage.
            if n == 0 {
                continue;
            }
            data[i] = median_of_first(&window, n);
            filled += 1;
            for yy in y0..=y1 {
                for xx in x0..=x1 {
                    let j = yy * w + xx;
                    if data[j] == 0 && !queued[j] {
                        queued[j] = true;
                        next.push(j as u32);
                    }
                }
            }
        }
        std::mem::swap(&mut current, &mut next);
        next.clear();
    }
    filled
}

fn has_valid_neighbour(data: &[u16], w: usize, h: usize, x: usize, y: usize) -> bool {
    let (x0, x1) = (x.saturating_sub(2), (x + 2).min(w - 1));
    let (y0, y1) = (y.saturating_sub(2), (y + 2).min(h - 1));
    (y0..=y1).any(|yy| data[yy * w + x0..=yy * w + x1].iter().any(|&v| v != 0))
}

/// Median of `window[..n]` (1 ≤ n ≤ 25), the rest of the window being u16::MAX; for an even
/// count, the mean of the two middle values (rounded down), which lies within the inputs' range.
///
/// Each value's rank is counted against all 32 entries: comparisons without a branch in u16
/// lanes, which the compiler vectorises, instead of a sort whose branches mispredict on every
/// fill. The window is padded to 32 so the count is whole vectors.
fn median_of_first(window: &[u16; 32], n: usize) -> u16 {
    if n == 0 {
        return 0;
    }
    let (k_lo, k_hi) = ((n - 1) / 2, n / 2);
    let (mut lo, mut hi) = (window[0], window[0]);
    for &x in &window[..n] {
        let mut lt = 0u16;
        let mut le = 0u16;
        for &y in window {
            lt += u16::from(y < x);
            le += u16::from(y <= x);
        }
        let (lt, le) = (usize::from(lt), usize::from(le));
        // x occupies the sorted positions lt..le (padding never sorts below a valid value).
        if lt <= k_lo && k_lo < le {
            lo = x;
        }
        if lt <= k_hi && k_hi < le {
            hi = x;
        }
    }
    ((u32::from(lo) + u32::from(hi)) / 2) as u16
}

/// Colour-coded surface normals of a depth map.
///
/// Gradients are 3×3 Sobel responses divided by 8, i.e. millimetres of depth per pixel, with the
/// image border replicated. With x to the right, y down and z the depth (away from the camera),
/// the tangents are tx = (1, 0, ∂z/∂x) and ty = (0, 1, ∂z/∂y), and the normal is
/// n = tx × ty = (−∂z/∂x, −∂z/∂y, 1), normalised. So n_z > 0 always (B ≥ 128) and a surface
/// facing the camera is (0, 0, 1) → RGB (128, 128, 255); a surface receding to the right
/// (depth growing with x) has n_x < 0, i.e. R < 128. Each component maps [−1, 1] → [0, 255].
///
/// Pixels whose 3×3 neighbourhood contains a missing value (only possible when hole filling is
/// switched off) get the camera-facing normal rather than the huge gradient a 0 would cause.
pub fn normals(depth: &DepthImage) -> RgbImage {
    let (w, h) = (depth.width() as usize, depth.height() as usize);
    let d: &[u16] = depth;
    if w == 0 || h == 0 {
        return RgbImage::default();
    }
    let holes = d.contains(&0);
    let flat = encode_normal(0.0, 0.0);
    let mut out = vec![0u8; w * h * 3];
    // Per row: column sums, Sobel responses and the encoding each run as separate loops over
    // plain arrays, which the compiler vectorises; only the final interleaving is scalar.
    let mut vs = vec![0i32; w];
    let mut vd = vec![0i32; w];
    let mut gx = vec![0f32; w];
    let mut gy = vec![0f32; w];
    let mut enc = vec![[0f32; 3]; w];
    let mut bad = vec![false; w];
    for y in 0..h {
        let up = &d[y.saturating_sub(1) * w..][..w];
        let mid = &d[y * w..][..w];
        let down = &d[(y + 1).min(h - 1) * w..][..w];
        for x in 0..w {
            let (u, m, dn) = (i32::from(up[x]), i32::from(mid[x]), i32::from(down[x]));
            vs[x] = u + 2 * m + dn;
            vd[x] = dn - u;
        }
        for x in 0..w {
            let (xm, xp) = (x.saturating_sub(1), (x + 1).min(w - 1));
            gx[x] = (vs[xp] - vs[xm]) as f32 * 0.125;
            gy[x] = (vd[xm] + 2 * vd[x] + vd[xp]) as f32 * 0.125;
        }
        for ((e, &a), &b) in enc.iter_mut().zip(&gx).zip(&gy) {
            let inv = 1.0 / (a * a + b * b + 1.0).sqrt();
            // Components lie in [−1, 1], so (c + 1)·127.5 + 0.5 is in [0.5, 255.5]: truncating
            // it rounds to nearest.
            *e = [
                (1.0 - a * inv) * 127.5 + 0.5,
                (1.0 - b * inv) * 127.5 + 0.5,
                (1.0 + inv) * 127.5 + 0.5,
            ];
        }
        if holes {
            for x in 0..w {
                let xm = x.saturating_sub(1);
                let xp = (x + 1).min(w - 1);
                // A missing value anywhere in the window (the centre included, whose normal is
                // undefined) would produce a meaningless slope of hundreds of mm per pixel.
                bad[x] = [up, mid, down]
                    .iter()
                    .any(|r| r[xm] == 0 || r[x] == 0 || r[xp] == 0);
            }
        }
        let o = &mut out[y * w * 3..(y + 1) * w * 3];
        for ((px, e), &b) in o.chunks_exact_mut(3).zip(&enc).zip(&bad) {
            if holes && b {
                px.copy_from_slice(&flat);
            } else {
                px[0] = e[0].min(255.0) as u8;
                px[1] = e[1].min(255.0) as u8;
                px[2] = e[2].min(255.0) as u8;
            }
        }
    }
    RgbImage::from_raw(w as u32, h as u32, out).unwrap_or_default()
}

/// The normal (−gx, −gy, 1)/‖·‖ colour-coded.
fn encode_normal(gx: f32, gy: f32) -> [u8; 3] {
    let inv = 1.0 / (gx * gx + gy * gy + 1.0).sqrt();
    // Components lie in [−1, 1], so (c + 1)·127.5 + 0.5 is in [0.5, 255.5]: truncation rounds.
    let q = |c: f32| ((c + 1.0) * 127.5 + 0.5).min(255.0) as u8;
    [q(-gx * inv), q(-gy * inv), q(inv)]
}

/// Parameters of the depth-based foreground rule used when no mask is supplied.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForegroundRule {
    /// Largest depth step, in millimetres at 1 m from the camera, between 4-connected pixels of
    /// one surface. It scales with the square of the depth, as the depth quantisation of
    /// disparity-based sensors (Kinect, stereo) does, so one setting serves near and far crops.
    pub step_mm: u16,
    /// Largest distance, in millimetres, behind the seed depth that still counts as object;
    /// stops the fill from running along a supporting table into the background.
    pub depth_range_mm: u16,
}

/// Derives a foreground mask from depth: the connected depth layer nearest the camera at the
/// crop centre.
///
/// The seed depth is the 10th percentile of the valid depths in the central window (the middle
/// third of the crop in each direction, at least 3×3): the nearest surface there, robust to a few
/// noisy pixels. Every valid pixel of the window within the step tolerance of it is a seed. From
/// the seeds the fill spreads to 4-neighbours that are valid, differ from the current pixel by at
/// most the step tolerance (see [`ForegroundRule::step_mm`]), and lie within `depth_range_mm` of the seed depth on either side; the last bound
/// keeps the fill from running along a supporting table into the background. Missing pixels are
/// never foreground. If the central window has no valid depth, the valid pixel nearest the centre
/// is the seed, so the mask is never empty for a map with at least one valid value.
pub fn derive_foreground(depth: &DepthImage, rule: ForegroundRule) -> GrayImage {
    let (w, h) = (depth.width() as usize, depth.height() as usize);
    let d: &[u16] = depth;
    let mut mask = vec![0u8; w * h];
    if w == 0 || h == 0 {
        return GrayImage::default();
    }
    let (cx0, cx1) = central_span(w);
    let (cy0, cy1) = central_span(h);
    let mut central: Vec<u16> = (cy0..cy1)
        .flat_map(|y| d[y * w + cx0..y * w + cx1].iter().copied())
        .filter(|&v| v != 0)
        .collect();
    let mut stack: Vec<u32> = Vec::new();
    let seed_depth = if central.is_empty() {
        match nearest_valid_to_centre(d, w, h) {
            Some(i) => {
                stack.push(i as u32);
                mask[i] = 255;
                d[i]
            }
            None => return GrayImage::from_raw(w as u32, h as u32, mask).unwrap_or_default(),
        }
    } else {
        let k = central.len() / 10;
        let (_, v, _) = central.select_nth_unstable(k);
        let v = *v;
        for y in cy0..cy1 {
            for x in cx0..cx1 {
                let i = y * w + x;
                if d[i] != 0 && u32::from(d[i].abs_diff(v)) <= step_at(rule.step_mm, v) {
                    mask[i] = 255;
                    stack.push(i as u32);
                }
            }
        }
        v
    };
    let lo = seed_depth.saturating_sub(rule.depth_range_mm);
    let hi = seed_depth.saturating_add(rule.depth_range_mm);
    while let Some(i) = stack.pop() {
        let i = i as usize;
        let (x, y) = (i % w, i / w);
        let v = d[i];
        let tol = step_at(rule.step_mm, v);
        let mut visit = |j: usize| {
            let u = d[j];
            if mask[j] == 0 && u != 0 && u32::from(u.abs_diff(v)) <= tol && u >= lo && u <= hi {
                mask[j] = 255;
                stack.push(j as u32);
            }
        };
        if x > 0 {
            visit(i - 1);
        }
        if x + 1 < w {
            visit(i + 1);
        }
        if y > 0 {
            visit(i - w);
        }
        if y + 1 < h {
            visit(i + w);
        }
    }
    GrayImage::from_raw(w as u32, h as u32, mask).unwrap_or_default()
}

/// The step tolerance at depth `z`: `step_mm` × (z / 1 m)², at least 1 mm.
fn step_at(step_mm: u16, z: u16) -> u32 {
    let z = u64::from(z);
    ((u64::from(step_mm) * z * z / 1_000_000) as u32).max(1)
}

fn central_span(n: usize) -> (usize, usize) {
    let len = (n / 3).max(3).min(n);
    let start = (n - len) / 2;
    (start, start + len)
}

fn nearest_valid_to_centre(d: &[u16], w: usize, h: usize) -> Option<usize> {
    let (cx, cy) = (w as i64 / 2, h as i64 / 2);
    d.iter()
        .enumerate()
        .filter(|(_, &v)| v != 0)
        .min_by_key(|(i, _)| {
            let (x, y) = ((*i % w) as i64, (*i / w) as i64);
            (x - cx).pow(2) + (y - cy).pow(2)
        })
        .map(|(i, _)| i)
}

/// The 1st and 99th percentile of the valid depths: a display range that a few far outliers
/// cannot stretch. `(0, 1)` for a map without valid values.
pub fn display_range(depth: &DepthImage) -> (u16, u16) {
    let mut valid: Vec<u16> = depth.as_raw().iter().copied().filter(|&v| v != 0).collect();
    if valid.is_empty() {
        return (0, 1);
    }
    let n = valid.len();
    let lo = *valid.select_nth_unstable(n / 100).1;
    let hi = *valid.select_nth_unstable(n - 1 - n / 100).1;
    (lo, hi)
}

/// Depth as an 8-bit picture for inspection: near is bright, far is dark, missing is black. The
/// range `lo..=hi` maps to 255..=32 (values beyond are clamped), so the farthest surface stays
/// distinguishable from a hole; pass the same range for maps that should be compared.
pub fn visualise(depth: &DepthImage, (lo, hi): (u16, u16)) -> GrayImage {
    let span = f32::from(hi.saturating_sub(lo).max(1));
    let data = depth
        .as_raw()
        .iter()
        .map(|&v| {
            if v == 0 {
                0
            } else {
                let t = (f32::from(v.clamp(lo, hi.max(lo)) - lo) / span).clamp(0.0, 1.0);
                (255.0 - t * 223.0 + 0.5) as u8
            }
        })
        .collect();
    GrayImage::from_raw(depth.width(), depth.height(), data).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;
    use ::image::Luma;

    fn depth_from_fn(w: u32, h: u32, f: impl Fn(u32, u32) -> u16) -> DepthImage {
        DepthImage::from_fn(w, h, |x, y| Luma([f(x, y)]))
    }

    fn decode(c: u8) -> f32 {
        f32::from(c) / 127.5 - 1.0
    }

    fn median(v: &[u16]) -> u16 {
        let mut w = [u16::MAX; 32];
        w[..v.len()].copy_from_slice(v);
        median_of_first(&w, v.len())
    }

    #[test]
    fn median_of_odd_and_even_counts() {
        assert_eq!(median(&[5, 1, 3]), 3);
        assert_eq!(median(&[4, 1, 3, 10]), 3);
        assert_eq!(median(&[7]), 7);
        assert_eq!(median(&[2, 2, 2, 9]), 2);
        assert_eq!(median(&[9, 2, 9, 2, 9]), 9);
        assert_eq!(median(&[u16::MAX, 1]), 32768);
        // Against a sort, on all lengths and many value patterns including ties.
        let mut state = 7u32;
        for n in 1..=25 {
            for _ in 0..200 {
                let v: Vec<u16> = (0..n)
                    .map(|_| {
                        state = state.wrapping_mul(1_103_515_245).wrapping_add(12345);
                        1 + ((state >> 16) % 40) as u16
                    })
                    .collect();
                let mut s = v.clone();
                s.sort_unstable();
                let expected = if n % 2 == 1 {
                    s[n / 2]
                } else {
                    ((u32::from(s[n / 2 - 1]) + u32::from(s[n / 2])) / 2) as u16
                };
                assert_eq!(median(&v), expected, "{v:?}");
            }
        }
    }

    #[test]
    fn filled_depth_has_no_zeros_and_values_within_neighbour_range() {
        // A ramp with scattered holes plus one large hole: every filled value must lie within the
        // range of the values present in its 5×5 window at fill time, so in particular within the
        // range of the whole surrounding ramp region.
        let (w, h) = (60u32, 40u32);
        let original = depth_from_fn(w, h, |x, y| 700 + (x * 3 + y) as u16);
        let mut holed = original.clone();
        for (i, p) in holed.pixels_mut().enumerate() {
            if (i * 7919) % 5 == 0 {
                p[0] = 0;
            }
        }
        for y in 10..30 {
            for x in 15..45 {
                holed.put_pixel(x, y, Luma([0]));
            }
        }
        let missing = holed.as_raw().iter().filter(|&&v| v == 0).count();
        let mut filled = holed.clone();
        let n = fill_holes(&mut filled, 7);
        assert_eq!(n, missing);
        assert!(filled.as_raw().iter().all(|&v| v != 0));
        for y in 0..h {
            for x in 0..w {
                if holed.get_pixel(x, y)[0] != 0 {
                    assert_eq!(filled.get_pixel(x, y), holed.get_pixel(x, y));
                    continue;
                }
                // The neighbours in the final map bound the median taken when the pixel was
                // filled only loosely, so check against the 5×5 window of the ground truth
                // expanded by the hole: values can only come from the ramp, hence lie within
                // the ramp's overall range, and for isolated holes within the local window.
                let v = filled.get_pixel(x, y)[0];
                let lo = original.as_raw().iter().min().copied().unwrap_or(0);
                let hi = original.as_raw().iter().max().copied().unwrap_or(0);
                assert!((lo..=hi).contains(&v));
                let isolated = !(10..30).contains(&y) || !(15..45).contains(&x);
                if isolated {
                    let mut wlo = u16::MAX;
                    let mut whi = 0;
                    for yy in y.saturating_sub(2)..(y + 3).min(h) {
                        for xx in x.saturating_sub(2)..(x + 3).min(w) {
                            let u = filled.get_pixel(xx, yy)[0];
                            if (xx, yy) != (x, y) {
                                wlo = wlo.min(u);
                                whi = whi.max(u);
                            }
                        }
                    }
                    assert!(
                        (wlo..=whi).contains(&v),
                        "({x},{y}) {v} not in {wlo}..={whi}"
                    );
                }
            }
        }
    }

    #[test]
    fn each_fill_is_a_median_of_its_window_at_fill_time() {
        // Re-run the fill one pixel at a time by recording the order: with a single missing pixel
        // the result must be exactly the median of its 24 neighbours.
        let mut d = depth_from_fn(9, 9, |x, y| 100 + (x * 10 + y) as u16);
        d.put_pixel(4, 4, Luma([0]));
        let mut neighbours: Vec<u16> = Vec::new();
        for y in 2..7 {
            for x in 2..7 {
                if (x, y) != (4, 4) {
                    neighbours.push(d.get_pixel(x, y)[0]);
                }
            }
        }
        let expected = median(&neighbours);
        fill_holes(&mut d, 1);
        assert_eq!(d.get_pixel(4, 4)[0], expected);
    }

    #[test]
    fn fill_is_deterministic_for_a_seed() {
        let mut base = depth_from_fn(50, 50, |x, y| {
            if (x + y) % 3 == 0 {
                0
            } else {
                900 + x as u16 * 5
            }
        });
        for y in 5..45 {
            for x in 20..30 {
                base.put_pixel(x, y, Luma([0]));
            }
        }
        let mut a = base.clone();
        let mut b = base.clone();
        let mut c = base.clone();
        fill_holes(&mut a, 42);
        fill_holes(&mut b, 42);
        fill_holes(&mut c, 43);
        assert_eq!(a, b);
        // A different seed visits holes in another order; on this ramp that changes some values.
        assert_ne!(a, c);
    }

    #[test]
    fn fill_terminates_on_a_single_valid_pixel() {
        let mut d = depth_from_fn(300, 200, |_, _| 0);
        d.put_pixel(299, 199, Luma([1234]));
        let n = fill_holes(&mut d, 0);
        assert_eq!(n, 300 * 200 - 1);
        assert!(d.as_raw().iter().all(|&v| v == 1234));
    }

    #[test]
    fn all_missing_map_is_left_alone() {
        let mut d = depth_from_fn(10, 10, |_, _| 0);
        assert_eq!(fill_holes(&mut d, 0), 0);
    }

    #[test]
    fn tilted_plane_gives_one_constant_normal() {
        // z = 1000 + 2x + 1y (mm): gradients (2, 1) → n = (−2, −1, 1)/√6 everywhere, borders
        // included for the interior rows/columns where the replicated border keeps the slope.
        let d = depth_from_fn(40, 30, |x, y| 1000 + 2 * x as u16 + y as u16);
        let n = normals(&d);
        let expected = encode_normal(2.0, 1.0);
        for y in 1..29 {
            for x in 1..39 {
                assert_eq!(n.get_pixel(x, y).0, expected);
            }
        }
        let s = 6f32.sqrt();
        assert!((decode(expected[0]) + 2.0 / s).abs() < 0.01);
        assert!((decode(expected[1]) + 1.0 / s).abs() < 0.01);
        assert!((decode(expected[2]) - 1.0 / s).abs() < 0.01);
    }

    #[test]
    fn flat_surface_facing_camera_is_128_128_255() {
        let d = depth_from_fn(10, 10, |_, _| 800);
        assert!(normals(&d).pixels().all(|p| p.0 == [128, 128, 255]));
    }

    #[test]
    fn sphere_gives_radial_normals() {
        // A sphere of radius 100 pixels facing the camera, at 10 mm per pixel laterally (depth
        // is integer millimetres, so a finer scale would drown the slope in rounding). In the
        // pixel/millimetre units of the gradients this is the surface z = c − 10·√(R² − ρ²),
        // whose normal (−∂z/∂x, −∂z/∂y, 1) points towards the centre with |∂z/∂ρ| =
        // 10ρ/√(R² − ρ²).
        let (size, r) = (201i64, 100.0f32);
        let c = size / 2;
        let d = depth_from_fn(size as u32, size as u32, |x, y| {
            let (dx, dy) = ((x as i64 - c) as f32, (y as i64 - c) as f32);
            (5000.0 - 10.0 * (r * r - dx * dx - dy * dy).max(0.0).sqrt()).round() as u16
        });
        let n = normals(&d);
        let mut checked = 0;
        for y in 0..size {
            for x in 0..size {
                let (dx, dy) = ((x - c) as f32, (y - c) as f32);
                let rho = (dx * dx + dy * dy).sqrt();
                if !(25.0..=90.0).contains(&rho) {
                    continue;
                }
                let p = n.get_pixel(x as u32, y as u32).0;
                let (nx, ny, nz) = (decode(p[0]), decode(p[1]), decode(p[2]));
                let m = (nx * nx + ny * ny).sqrt();
                let cos = -(nx * dx + ny * dy) / (m * rho);
                assert!(cos > 0.98, "({x},{y}) cos {cos}");
                let g = 10.0 * rho / (r * r - rho * rho).sqrt();
                let expected = g / (g * g + 1.0).sqrt();
                assert!((m - expected).abs() < 0.03, "({x},{y}) {m} vs {expected}");
                assert!(nz > 0.0);
                checked += 1;
            }
        }
        assert!(checked > 20_000);
    }

    #[test]
    fn normals_ignore_missing_neighbours() {
        let mut d = depth_from_fn(10, 10, |x, _| 1000 + 50 * x as u16);
        d.put_pixel(5, 5, Luma([0]));
        let n = normals(&d);
        for y in 4..=6 {
            for x in 4..=6 {
                assert_eq!(n.get_pixel(x, y).0, [128, 128, 255]);
            }
        }
    }

    #[test]
    fn foreground_is_the_near_layer_at_the_centre() {
        // A 600 mm disc on a 900 mm background, joined by nothing: the mask is exactly the disc.
        let d = depth_from_fn(60, 40, |x, y| {
            let (dx, dy) = (x as i32 - 30, y as i32 - 20);
            if dx * dx + dy * dy <= 100 {
                600
            } else if x == 0 {
                0
            } else {
                900
            }
        });
        let rule = ForegroundRule {
            step_mm: 15,
            depth_range_mm: 200,
        };
        let m = derive_foreground(&d, rule);
        for (x, y, p) in m.enumerate_pixels() {
            let (dx, dy) = (x as i32 - 30, y as i32 - 20);
            assert_eq!(p[0] == 255, dx * dx + dy * dy <= 100, "({x},{y})");
        }
    }

    #[test]
    fn foreground_seeds_from_the_nearest_valid_pixel_when_the_centre_is_empty() {
        let d = depth_from_fn(30, 30, |x, _| if x < 25 { 0 } else { 700 });
        let m = derive_foreground(
            &d,
            ForegroundRule {
                step_mm: 10,
                depth_range_mm: 100,
            },
        );
        assert!(m.pixels().any(|p| p[0] == 255));
        assert!(m
            .enumerate_pixels()
            .all(|(x, _, p)| (p[0] == 255) == (x >= 25)));
    }
}
