//! Depth processing: hole filling, surface normals, and foreground derivation when no mask is
//! given.

use ::image::{GrayImage, Luma, RgbImage};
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
        for x in 0..w {
            let i = y * w + x;
            if data[i] == 0 && has_valid_neighbour(data, w, h, x, y) {
                queued[i] = true;
                current.push(i as u32);
            }
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut next: Vec<u32> = Vec::new();
    let mut filled = 0;
    let mut window = [0u16; 25];
    while !current.is_empty() {
        current.shuffle(&mut rng);
        for &i in &current {
            let i = i as usize;
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            let (x0, x1) = ((x - HALF).max(0) as usize, (x + HALF).min(w as i64 - 1) as usize);
            let (y0, y1) = ((y - HALF).max(0) as usize, (y + HALF).min(h as i64 - 1) as usize);
            let mut n = 0;
            for yy in y0..=y1 {
                let row = &data[yy * w..yy * w + w];
                for &v in &row[x0..=x1] {
                    if v != 0 {
                        window[n] = v;
                        n += 1;
                    }
                }
            }
            // A queued pixel had a valid neighbour when queued and values are never removed, so
            // n ≥ 1 always holds; the guard only keeps a logic error from writing garbage.
            if n == 0 {
                continue;
            }
            data[i] = median(&mut window[..n]);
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

/// Median of a short slice; for an even count, the mean of the two middle values (rounded
/// down), which still lies within the range of the inputs.
fn median(v: &mut [u16]) -> u16 {
    // Insertion sort: at most 24 values, faster than a general sort or selection here.
    for i in 1..v.len() {
        let x = v[i];
        let mut j = i;
        while j > 0 && v[j - 1] > x {
            v[j] = v[j - 1];
            j -= 1;
        }
        v[j] = x;
    }
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        ((u32::from(v[n / 2 - 1]) + u32::from(v[n / 2])) / 2) as u16
    }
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
    let mut out = vec![0u8; w * h * 3];
    if w == 0 || h == 0 {
        return RgbImage::from_raw(0, 0, Vec::new()).unwrap_or_default();
    }
    let flat = encode_normal(0.0, 0.0);
    for y in 0..h {
        let ym = y.saturating_sub(1) * w;
        let y0 = y * w;
        let yp = (y + 1).min(h - 1) * w;
        let o = &mut out[y0 * 3..(y0 + w) * 3];
        for x in 0..w {
            let xm = x.saturating_sub(1);
            let xp = (x + 1).min(w - 1);
            let a = d[ym + xm];
            let b = d[ym + x];
            let c = d[ym + xp];
            let dd = d[y0 + xm];
            let f = d[y0 + xp];
            let g = d[yp + xm];
            let hh = d[yp + x];
            let k = d[yp + xp];
            let px = if a == 0 || b == 0 || c == 0 || dd == 0 || f == 0 || g == 0 || hh == 0 || k == 0
            {
                // The centre value does not enter the Sobel sums but a missing centre means
                // the normal is undefined, so it is handled the same way.
                flat
            } else if d[y0 + x] == 0 {
                flat
            } else {
                let (a, b, c) = (i32::from(a), i32::from(b), i32::from(c));
                let (dd, f) = (i32::from(dd), i32::from(f));
                let (g, hh, k) = (i32::from(g), i32::from(hh), i32::from(k));
                let gx = ((c + 2 * f + k) - (a + 2 * dd + g)) as f32 / 8.0;
                let gy = ((g + 2 * hh + k) - (a + 2 * b + c)) as f32 / 8.0;
                encode_normal(gx, gy)
            };
            o[x * 3..x * 3 + 3].copy_from_slice(&px);
        }
    }
    RgbImage::from_raw(w as u32, h as u32, out).unwrap_or_default()
}

/// The normal (−gx, −gy, 1)/‖·‖ colour-coded.
fn encode_normal(gx: f32, gy: f32) -> [u8; 3] {
    let inv = 1.0 / (gx * gx + gy * gy + 1.0).sqrt();
    let q = |c: f32| ((c + 1.0) * 127.5).round().clamp(0.0, 255.0) as u8;
    [q(-gx * inv), q(-gy * inv), q(inv)]
}

/// Parameters of the depth-based foreground rule used when no mask is supplied.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForegroundRule {
    /// Largest depth step, in millimetres, between 4-connected pixels of one surface.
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
/// noisy pixels. Every valid pixel of the window within `step_mm` of it is a seed. From the seeds
/// the fill spreads to 4-neighbours that are valid, differ from the current pixel by at most
/// `step_mm`, and lie within `depth_range_mm` of the seed depth on either side; the last bound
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
                if d[i] != 0 && d[i].abs_diff(v) <= rule.step_mm {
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
        let mut visit = |j: usize| {
            let u = d[j];
            if mask[j] == 0 && u != 0 && u.abs_diff(v) <= rule.step_mm && u >= lo && u <= hi {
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

/// Depth as an 8-bit picture for inspection: near is bright, far is dark, missing is black. The
/// valid range of the map is stretched to 32..=255 so that the farthest surface stays
/// distinguishable from a hole.
pub fn visualise(depth: &DepthImage) -> GrayImage {
    let valid = depth.as_raw().iter().copied().filter(|&v| v != 0);
    let (lo, hi) = valid.fold((u16::MAX, 0u16), |(lo, hi), v| (lo.min(v), hi.max(v)));
    let span = f32::from(hi.saturating_sub(lo).max(1));
    GrayImage::from_fn(depth.width(), depth.height(), |x, y| {
        let v = depth.get_pixel(x, y)[0];
        if v == 0 {
            Luma([0])
        } else {
            let t = f32::from(v - lo) / span;
            Luma([(255.0 - t * 223.0).round() as u8])
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn depth_from_fn(w: u32, h: u32, f: impl Fn(u32, u32) -> u16) -> DepthImage {
        DepthImage::from_fn(w, h, |x, y| Luma([f(x, y)]))
    }

    fn decode(c: u8) -> f32 {
        f32::from(c) / 127.5 - 1.0
    }

    #[test]
    fn median_of_odd_and_even_counts() {
        assert_eq!(median(&mut [5, 1, 3]), 3);
        assert_eq!(median(&mut [4, 1, 3, 10]), 3);
        assert_eq!(median(&mut [7]), 7);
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
                    assert!((wlo..=whi).contains(&v), "({x},{y}) {v} not in {wlo}..={whi}");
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
        let expected = median(&mut neighbours);
        fill_holes(&mut d, 1);
        assert_eq!(d.get_pixel(4, 4)[0], expected);
    }

    #[test]
    fn fill_is_deterministic_for_a_seed() {
        let mut base = depth_from_fn(50, 50, |x, y| if (x + y) % 3 == 0 { 0 } else { 900 + x as u16 * 5 });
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
        // A sphere of radius 800 (in pixel units; depth in mm at 1 mm per pixel so the geometry
        // is isotropic) seen from the front: n = (−x, −y, √(R²−x²−y²))/R in our convention.
        let (size, r) = (161i64, 800.0f64);
        let c = size / 2;
        let d = depth_from_fn(size as u32, size as u32, |x, y| {
            let (dx, dy) = ((x as i64 - c) as f64, (y as i64 - c) as f64);
            (5000.0 - (r * r - dx * dx - dy * dy).sqrt()).round() as u16
        });
        let n = normals(&d);
        for y in 1..size - 1 {
            for x in 1..size - 1 {
                let (dx, dy) = ((x - c) as f32, (y - c) as f32);
                let rho = (dx * dx + dy * dy).sqrt();
                if rho < 20.0 {
                    continue;
                }
                let p = n.get_pixel(x as u32, y as u32).0;
                let (nx, ny, nz) = (decode(p[0]), decode(p[1]), decode(p[2]));
                // Direction: (nx, ny) points towards the centre, i.e. against the radius.
                let cos = -(nx * dx + ny * dy) / ((nx * nx + ny * ny).sqrt() * rho);
                assert!(cos > 0.98, "({x},{y}) cos {cos}");
                // Magnitude: |n_xy| = ρ/R.
                let m = (nx * nx + ny * ny).sqrt();
                assert!((m - rho / r as f32).abs() < 0.02, "({x},{y}) {m} vs {}", rho / r as f32);
                assert!(nz > 0.0);
            }
        }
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
        assert!(m.enumerate_pixels().all(|(x, _, p)| (p[0] == 255) == (x >= 25)));
    }
}
