//! The preprocessing pipeline: from a validated [`Crop`] to the square RGB and surface-normal
//! images the CNN consumes.
//!
//! Steps, each switchable through [`PrepareOptions`]: depth hole filling, surface normals,
//! squaring by border replication, resizing, and background fading towards the ImageNet mean.

use std::borrow::Cow;

use ::image::{GrayImage, RgbImage};
use serde::{Deserialize, Serialize};

use super::depth::{self, ForegroundRule};
use super::image::{Crop, DepthImage, ImageError, Limits};
use super::resample::{square_resize, Pad};

/// ImageNet per-channel mean (0.485, 0.456, 0.406) × 255, rounded. The paper fades into the
/// ILSVRC12 mean *image*; that image is essentially this constant colour with faint structure, and
/// a constant needs no data file and is independent of the output size.
pub const IMAGENET_MEAN_RGB: [u8; 3] = [124, 116, 104];

/// Options of [`prepare`]; the defaults are the published pipeline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PrepareOptions {
    pub fill_holes: bool,
    pub normals: bool,
    pub square: bool,
    pub fade: bool,
    /// Side of the square output images, in pixels.
    pub input_size: u32,
    /// Seed of the random visiting order of the hole filling, so results are reproducible.
    pub seed: u64,
    /// R of the fading function for the RGB image, in pixels of the resized image.
    pub fade_radius_rgb: f32,
    /// R of the fading function for the normals image, in pixels of the resized image.
    pub fade_radius_normals: f32,
    /// β of the fading function.
    pub fade_beta: f32,
    /// The colour the background fades into, for both images.
    pub fade_colour: [u8; 3],
    /// Depth-derived foreground (used when no mask is given): largest depth step in millimetres
    /// between neighbouring pixels of the object.
    pub mask_step_mm: u16,
    /// Depth-derived foreground: how far, in millimetres, the object may extend in depth from the
    /// surface seen at the crop centre.
    pub mask_depth_range_mm: u16,
    /// Validation limits applied when decoding inputs.
    pub limits: Limits,
}

impl Default for PrepareOptions {
    fn default() -> Self {
        PrepareOptions {
            fill_holes: true,
            normals: true,
            square: true,
            fade: true,
            input_size: 224,
            seed: 0,
            fade_radius_rgb: 30.0,
            fade_radius_normals: 20.0,
            fade_beta: 0.75,
            fade_colour: IMAGENET_MEAN_RGB,
            mask_step_mm: 6,
            mask_depth_range_mm: 80,
            limits: Limits::default(),
        }
    }
}

/// Largest accepted `input_size`: beyond this the output is no longer a CNN input but a memory
/// hazard.
pub const MAX_INPUT_SIZE: u32 = 2048;

impl PrepareOptions {
    /// Rejects options that cannot produce a meaningful output.
    pub fn validate(&self) -> Result<(), ImageError> {
        if !(8..=MAX_INPUT_SIZE).contains(&self.input_size) {
            return Err(ImageError::InvalidOptions(format!(
                "input_size {} is outside 8..={MAX_INPUT_SIZE}",
                self.input_size
            )));
        }
        for (name, v) in [
            ("fade_radius_rgb", self.fade_radius_rgb),
            ("fade_radius_normals", self.fade_radius_normals),
            ("fade_beta", self.fade_beta),
        ] {
            if !v.is_finite() || !(0.0..=1.0e4).contains(&v) {
                return Err(ImageError::InvalidOptions(format!(
                    "{name} {v} is outside 0..=10000"
                )));
            }
        }
        Ok(())
    }
}

/// Where the foreground used for fading came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MaskSource {
    /// Supplied with the crop.
    Provided,
    /// Derived from depth by [`depth::derive_foreground`].
    Derived,
    /// Neither mask nor depth: no foreground is known and nothing is faded.
    None,
}

/// Which steps actually ran (a step can be enabled but not apply, e.g. normals without depth).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Steps {
    pub fill_holes: bool,
    pub normals: bool,
    pub derive_mask: bool,
    pub square: bool,
    pub resize: bool,
    pub fade: bool,
}

/// What was done to a crop, for API responses and logs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PrepareReport {
    pub steps: Steps,
    /// False when the crop had no depth: only the RGB image is produced.
    pub depth_used: bool,
    pub mask: MaskSource,
    /// Share of the input crop's pixels that are foreground; `None` without mask and depth.
    pub foreground_fraction: Option<f32>,
    /// Number of missing depth pixels that hole filling filled.
    pub filled_pixels: usize,
    pub input_width: u32,
    pub input_height: u32,
}

/// Output of [`prepare`]: images of `input_size` × `input_size`.
#[derive(Debug, Clone, PartialEq)]
pub struct Prepared {
    pub rgb: RgbImage,
    /// Colour-coded surface normals; `None` when the crop has no depth or normals are disabled.
    pub normals: Option<RgbImage>,
    pub report: PrepareReport,
}

/// Every image the pipeline produces on the way, for inspection (`lore preprocess --out`).
#[derive(Debug, Clone, Default)]
pub struct Intermediates {
    pub depth_raw: Option<GrayImage>,
    pub depth_filled: Option<GrayImage>,
    pub normals: Option<RgbImage>,
    pub mask: Option<GrayImage>,
    pub rgb_squared: Option<RgbImage>,
    pub normals_squared: Option<RgbImage>,
    pub mask_squared: Option<GrayImage>,
    pub rgb_resized: Option<RgbImage>,
    pub normals_resized: Option<RgbImage>,
    pub mask_resized: Option<GrayImage>,
}

/// Runs the pipeline on a crop.
pub fn prepare(crop: &Crop, opts: &PrepareOptions) -> Result<Prepared, ImageError> {
    run(crop, opts, None)
}

/// Like [`prepare`], also returning every intermediate image.
pub fn prepare_with_intermediates(
    crop: &Crop,
    opts: &PrepareOptions,
) -> Result<(Prepared, Intermediates), ImageError> {
    let mut inter = Intermediates::default();
    let prepared = run(crop, opts, Some(&mut inter))?;
    Ok((prepared, inter))
}

fn run(
    crop: &Crop,
    opts: &PrepareOptions,
    mut keep: Option<&mut Intermediates>,
) -> Result<Prepared, ImageError> {
    opts.validate()?;
    let mut steps = Steps::default();
    let mut filled_pixels = 0;

    // Depth: fill, then normals. The filled map is also what the foreground rule reads, so holes
    // inside the object do not punch holes in a derived mask.
    let mut depth_map: Option<DepthImage> = None;
    if let Some(d) = crop.depth() {
        // Both depth pictures share the raw map's range so they can be compared.
        let range = keep.as_ref().map(|_| depth::display_range(d));
        if let (Some(k), Some(range)) = (keep.as_deref_mut(), range) {
            k.depth_raw = Some(depth::visualise(d, range));
        }
        let mut d = d.clone();
        if opts.fill_holes {
            filled_pixels = depth::fill_holes(&mut d, opts.seed);
            steps.fill_holes = true;
            if let (Some(k), Some(range)) = (keep.as_deref_mut(), range) {
                k.depth_filled = Some(depth::visualise(&d, range));
            }
        }
        depth_map = Some(d);
    }
    let normals = match (&depth_map, opts.normals) {
        (Some(d), true) => {
            steps.normals = true;
            Some(depth::normals(d))
        }
        _ => None,
    };

    let (mask, source) = match (crop.mask(), &depth_map) {
        (Some(m), _) => (Some(Cow::Borrowed(m)), MaskSource::Provided),
        (None, Some(d)) => {
            steps.derive_mask = true;
            let rule = ForegroundRule {
                step_mm: opts.mask_step_mm,
                depth_range_mm: opts.mask_depth_range_mm,
            };
            let derived = depth::derive_foreground(d, rule);
            (Some(Cow::Owned(derived)), MaskSource::Derived)
        }
        (None, None) => (None, MaskSource::None),
    };
    let foreground_fraction = mask.as_ref().map(|m| {
        let n = m.as_raw().iter().filter(|&&v| v != 0).count();
        n as f32 / m.as_raw().len().max(1) as f32
    });
    if let Some(k) = keep.as_deref_mut() {
        k.normals = normals.clone();
        k.mask = mask.as_deref().cloned();
    }

    let (w, h) = crop.rgb().dimensions();
    let n = opts.input_size;
    let square = opts.square && w != h;
    steps.square = square;
    let side = if square { (w.max(h), w.max(h)) } else { (w, h) };
    steps.resize = side != (n, n);
    if let Some(k) = keep.as_deref_mut() {
        if square {
            k.rgb_squared = Some(square_replicate(crop.rgb()));
            k.normals_squared = normals.as_ref().map(square_replicate);
            k.mask_squared = mask.as_deref().map(square_zero);
        }
    }
    let mut rgb = resize_rgb(crop.rgb(), square, n);
    let mut normals = normals.as_ref().map(|img| resize_rgb(img, square, n));
    let mask = mask.as_deref().map(|m| resize_mask(m, square, n));
    if let Some(k) = keep {
        if steps.resize {
            k.rgb_resized = Some(rgb.clone());
            k.normals_resized = normals.clone();
            k.mask_resized = mask.clone();
        }
    }

    if opts.fade {
        if let Some(m) = &mask {
            if m.as_raw().iter().any(|&v| v != 0) {
                steps.fade = true;
                let d2 = squared_distance_to_foreground(m);
                fade(
                    &mut rgb,
                    &d2,
                    opts.fade_radius_rgb,
                    opts.fade_beta,
                    opts.fade_colour,
                );
                if let Some(nimg) = normals.as_mut() {
                    let r = opts.fade_radius_normals;
                    fade(nimg, &d2, r, opts.fade_beta, opts.fade_colour);
                }
            }
        }
    }

    Ok(Prepared {
        rgb,
        normals,
        report: PrepareReport {
            steps,
            depth_used: crop.depth().is_some(),
            mask: source,
            foreground_fraction,
            filled_pixels,
            input_width: crop.width(),
            input_height: crop.height(),
        },
    })
}

/// Pads the shorter dimension on both sides (the extra pixel, for an odd difference, goes after)
/// by repeating the border rows or columns, so the crop's centre stays the image centre.
pub fn square_replicate(img: &RgbImage) -> RgbImage {
    square_with(img.as_raw(), img.width(), img.height(), 3, None)
        .and_then(|(s, v)| RgbImage::from_raw(s, s, v))
        .unwrap_or_else(|| img.clone())
}

/// Squares a mask like [`square_replicate`] but pads with background: the replicated stripes of
/// the image are smeared border pixels, not object, and should fade like background.
pub fn square_zero(mask: &GrayImage) -> GrayImage {
    square_with(mask.as_raw(), mask.width(), mask.height(), 1, Some(0))
        .and_then(|(s, v)| GrayImage::from_raw(s, s, v))
        .unwrap_or_else(|| mask.clone())
}

/// Offset of the original inside the square: `(before, after)` padding along the short side.
pub fn square_padding(width: u32, height: u32) -> (u32, u32) {
    let diff = width.abs_diff(height);
    (diff / 2, diff - diff / 2)
}

fn square_with(src: &[u8], w: u32, h: u32, c: usize, fill: Option<u8>) -> Option<(u32, Vec<u8>)> {
    let s = w.max(h);
    let (before, _) = square_padding(w, h);
    let (wu, hu, su, b) = (w as usize, h as usize, s as usize, before as usize);
    if w == 0 || h == 0 {
        return None;
    }
    let mut out = vec![0u8; su * su * c];
    if w >= h {
        // Pad rows: copy each destination row from the clamped source row.
        for y in 0..su {
            let dst = &mut out[y * su * c..(y + 1) * su * c];
            let inside = y >= b && y < b + hu;
            match (inside, fill) {
                (false, Some(v)) => dst.fill(v),
                _ => {
                    let sy = y.saturating_sub(b).min(hu - 1);
                    dst.copy_from_slice(&src[sy * wu * c..(sy + 1) * wu * c]);
                }
            }
        }
    } else {
        for y in 0..su {
            let row = &src[y * wu * c..(y + 1) * wu * c];
            let dst = &mut out[y * su * c..(y + 1) * su * c];
            dst[b * c..(b + wu) * c].copy_from_slice(row);
            let (first, last) = (&row[..c], &row[(wu - 1) * c..]);
            for x in 0..b {
                match fill {
                    Some(v) => dst[x * c..(x + 1) * c].fill(v),
                    None => dst[x * c..(x + 1) * c].copy_from_slice(first),
                }
            }
            for x in b + wu..su {
                match fill {
                    Some(v) => dst[x * c..(x + 1) * c].fill(v),
                    None => dst[x * c..(x + 1) * c].copy_from_slice(last),
                }
            }
        }
    }
    Some((s, out))
}

fn resize_rgb(img: &RgbImage, square: bool, n: u32) -> RgbImage {
    let (w, h) = img.dimensions();
    let out = square_resize(img.as_raw(), w, h, 3, square, Pad::Replicate, n);
    RgbImage::from_raw(n, n, out).unwrap_or_else(|| RgbImage::new(n, n))
}

/// The resampled mask is a coverage map; half coverage is the boundary. An object so thin that
/// no output pixel is half covered (a far-away object in a large frame) keeps every partly
/// covered pixel instead of vanishing, which would fade the whole image away.
fn resize_mask(m: &GrayImage, square: bool, n: u32) -> GrayImage {
    let (w, h) = m.dimensions();
    let mut out = square_resize(m.as_raw(), w, h, 1, square, Pad::Zero, n);
    let threshold = if out.iter().any(|&v| v >= 128) {
        128
    } else {
        1
    };
    for v in &mut out {
        *v = if *v >= threshold { 255 } else { 0 };
    }
    GrayImage::from_raw(n, n, out).unwrap_or_else(|| GrayImage::new(n, n))
}

/// f(r) of the fading: 1 at r = 0, 0 beyond R, ((R − r)/R)^β in between.
pub fn fade_weight(r: f32, radius: f32, beta: f32) -> f32 {
    if r <= 0.0 {
        1.0
    } else if r >= radius {
        // r = R gives 0 by the formula as well; handling it here also covers R = 0.
        0.0
    } else {
        ((radius - r) / radius).powf(beta)
    }
}

/// Blends background pixels towards `colour` by the weight f(r), r being the exact Euclidean
/// distance to the nearest foreground pixel (squared distances in `d2`, one per pixel).
fn fade(img: &mut RgbImage, d2: &[u32], radius: f32, beta: f32, colour: [u8; 3]) {
    // Squared distances are integers, so f is tabulated over them, in 1/4096 steps (far below
    // the 1/255 an 8-bit output resolves); beyond R² the weight is 0 and needs no entry.
    const ONE: u32 = 1 << 12;
    let max_d2 = (radius * radius).floor().min(f32::from(u16::MAX)) as u32;
    let table: Vec<u32> = (0..=max_d2)
        .map(|k| (fade_weight((k as f32).sqrt(), radius, beta) * ONE as f32 + 0.5) as u32)
        .collect();
    let mean = colour.map(|c| u32::from(c) * ONE);
    for (p, &k) in img.as_mut().chunks_exact_mut(3).zip(d2) {
        if k == 0 {
            continue;
        }
        let w = match table.get(k as usize) {
            Some(&w) => w,
            None if (k as f32) < radius * radius => {
                (fade_weight((k as f32).sqrt(), radius, beta) * ONE as f32 + 0.5) as u32
            }
            None => 0,
        };
        for (c, m) in p.iter_mut().zip(mean) {
            let v = w * u32::from(*c) + m - w * (m / ONE);
            *c = ((v + ONE / 2) / ONE).min(255) as u8;
        }
    }
}

/// Exact squared Euclidean distance from every pixel to the nearest non-zero pixel of `mask`
/// (0 on the foreground), by the separable algorithm of Felzenszwalb and Huttenlocher. For a
/// binary mask the column pass reduces to the distance to the nearest foreground pixel in the
/// same column (a downward and an upward scan); the row pass takes the lower envelope of the
/// parabolas (x − p)² + g(p)². O(pixels). Pixels of a mask without foreground get `u32::MAX`.
pub fn squared_distance_to_foreground(mask: &GrayImage) -> Vec<u32> {
    let (w, h) = (mask.width() as usize, mask.height() as usize);
    let m = mask.as_raw();
    const FAR: u32 = u32::MAX;
    let mut g = vec![FAR; w * h];
    // The scans run row by row over all columns at once, which keeps memory access sequential.
    for y in 0..h {
        let (done, rest) = g.split_at_mut(y * w);
        let row = &mut rest[..w];
        let prev = if y > 0 {
            Some(&done[(y - 1) * w..])
        } else {
            None
        };
        for x in 0..w {
            row[x] = if m[y * w + x] != 0 {
                0
            } else {
                match prev {
                    Some(p) if p[x] != FAR => p[x] + 1,
                    _ => FAR,
                }
            };
        }
    }
    for y in (0..h.saturating_sub(1)).rev() {
        let (head, tail) = g.split_at_mut((y + 1) * w);
        for (a, &b) in head[y * w..].iter_mut().zip(&tail[..w]) {
            if b != FAR && b + 1 < *a {
                *a = b + 1;
            }
        }
    }
    let mut f = vec![0.0f32; w];
    let mut v = vec![0usize; w];
    let mut z = vec![0.0f32; w + 1];
    let mut out = vec![FAR; w * h];
    for y in 0..h {
        let row = &g[y * w..(y + 1) * w];
        for (fx, &gx) in f.iter_mut().zip(row) {
            *fx = if gx == FAR {
                INF
            } else {
                (gx as f32) * (gx as f32)
            };
        }
        lower_envelope(&f, &mut v, &mut z);
        let o = &mut out[y * w..(y + 1) * w];
        let mut k = 0;
        for (q, d) in o.iter_mut().enumerate() {
            while z[k + 1] < q as f32 {
                k += 1;
            }
            let p = v[k];
            let gp = row[p];
            *d = if gp == FAR {
                FAR
            } else {
                let dq = q.abs_diff(p) as u64;
                (dq * dq + u64::from(gp) * u64::from(gp)).min(u64::from(FAR - 1)) as u32
            };
        }
    }
    out
}

/// Stands for "no foreground in this column"; large enough never to win against a real parabola,
/// small enough to keep the intersection arithmetic finite.
const INF: f32 = 1.0e30;

/// Lower envelope of the parabolas (q − p)² + f(p): `v` gets the parabolas in order, `z` the
/// boundaries between them. Values up to 2²⁴ are exact in f32, and intersections are accurate
/// enough to pick the right parabola at every integer q for sides up to 2048.
fn lower_envelope(f: &[f32], v: &mut [usize], z: &mut [f32]) {
    let n = f.len();
    if n == 0 {
        return;
    }
    let mut k = 0usize;
    v[0] = 0;
    z[0] = f32::NEG_INFINITY;
    z[1] = f32::INFINITY;
    for q in 1..n {
        let fq = f[q] + (q * q) as f32;
        let mut s;
        loop {
            let p = v[k];
            s = (fq - (f[p] + (p * p) as f32)) / (2.0 * (q - p) as f32);
            // z[0] is −∞, so the envelope never loses its first parabola.
            if s > z[k] || k == 0 {
                break;
            }
            k -= 1;
        }
        k += 1;
        v[k] = q;
        z[k] = s;
        z[k + 1] = f32::INFINITY;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ::image::{Luma, Rgb};

    #[test]
    fn fade_weight_known_values() {
        let (r, b) = (30.0, 0.75);
        assert_eq!(fade_weight(0.0, r, b), 1.0);
        assert!((fade_weight(15.0, r, b) - 0.5f32.powf(0.75)).abs() < 1e-6);
        assert!((fade_weight(15.0, r, b) - 0.594_603_6).abs() < 1e-6);
        assert_eq!(fade_weight(30.0, r, b), 0.0);
        assert_eq!(fade_weight(31.0, r, b), 0.0);
        assert_eq!(fade_weight(0.0, 0.0, b), 1.0);
        assert_eq!(fade_weight(1.0, 0.0, b), 0.0);
    }

    fn brute_force_d2(mask: &GrayImage) -> Vec<u32> {
        let fg: Vec<(i64, i64)> = mask
            .enumerate_pixels()
            .filter(|(_, _, p)| p[0] != 0)
            .map(|(x, y, _)| (i64::from(x), i64::from(y)))
            .collect();
        mask.enumerate_pixels()
            .map(|(x, y, _)| {
                fg.iter()
                    .map(|&(fx, fy)| {
                        ((fx - i64::from(x)).pow(2) + (fy - i64::from(y)).pow(2)) as u32
                    })
                    .min()
                    .unwrap_or(u32::MAX)
            })
            .collect()
    }

    #[test]
    fn distance_transform_is_exact() {
        let mut state = 12345u64;
        for (w, h, density) in [(31, 17, 50u64), (40, 40, 3), (9, 25, 1), (1, 12, 20)] {
            let m = GrayImage::from_fn(w, h, |_, _| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                Luma([if (state >> 33) % 100 < density {
                    255
                } else {
                    0
                }])
            });
            let mut m = m;
            m.put_pixel(w / 2, h / 2, Luma([255]));
            assert_eq!(
                squared_distance_to_foreground(&m),
                brute_force_d2(&m),
                "{w}x{h}"
            );
        }
        let empty = GrayImage::new(5, 5);
        assert!(squared_distance_to_foreground(&empty)
            .iter()
            .all(|&d| d == u32::MAX));
    }

    #[test]
    fn squaring_keeps_the_object_centred() {
        // A wide image with a marker at the centre: after squaring, the marker is at the centre
        // of the square, and the padding rows repeat the border rows.
        let (w, h) = (41u32, 21u32);
        let img = RgbImage::from_fn(w, h, |x, y| {
            if (x, y) == (20, 10) {
                Rgb([255, 0, 0])
            } else {
                Rgb([x as u8, y as u8, 9])
            }
        });
        let sq = square_replicate(&img);
        assert_eq!(sq.dimensions(), (41, 41));
        assert_eq!(sq.get_pixel(20, 20).0, [255, 0, 0]);
        assert_eq!(sq.get_pixel(7, 0).0, img.get_pixel(7, 0).0);
        assert_eq!(sq.get_pixel(7, 9).0, img.get_pixel(7, 0).0);
        assert_eq!(sq.get_pixel(7, 40).0, img.get_pixel(7, 20).0);
        // Tall image, odd difference: the extra column goes to the right.
        let tall = RgbImage::from_fn(10, 15, |x, y| Rgb([x as u8, y as u8, 0]));
        let sq = square_replicate(&tall);
        assert_eq!(sq.dimensions(), (15, 15));
        assert_eq!(square_padding(10, 15), (2, 3));
        assert_eq!(sq.get_pixel(0, 4).0, [0, 4, 0]);
        assert_eq!(sq.get_pixel(2, 4).0, [0, 4, 0]);
        assert_eq!(sq.get_pixel(11, 4).0, [9, 4, 0]);
        assert_eq!(sq.get_pixel(14, 4).0, [9, 4, 0]);
        // The mask is squared with the same offset but background padding.
        let mask = GrayImage::from_fn(10, 15, |_, _| Luma([255]));
        let sm = square_zero(&mask);
        assert_eq!(sm.get_pixel(1, 7)[0], 0);
        assert_eq!(sm.get_pixel(2, 7)[0], 255);
        assert_eq!(sm.get_pixel(11, 7)[0], 255);
        assert_eq!(sm.get_pixel(12, 7)[0], 0);
        // Centroid of the foreground is the image centre.
        let (sx, sy, n) = sm
            .enumerate_pixels()
            .filter(|(_, _, p)| p[0] != 0)
            .fold((0.0, 0.0, 0.0), |(a, b, n), (x, y, _)| {
                (a + x as f64, b + y as f64, n + 1.0)
            });
        assert!((sx / n - 6.5).abs() < 1.0 && (sy / n - 7.0).abs() < 1e-9);
    }

    fn crop(w: u32, h: u32, with_depth: bool, with_mask: bool) -> Crop {
        let rgb = RgbImage::from_fn(w, h, |x, y| Rgb([(x * 3) as u8, (y * 5) as u8, 200]));
        let (cx, cy) = (w as i32 / 2, h as i32 / 2);
        let inside = |x: u32, y: u32| {
            let (dx, dy) = (x as i32 - cx, y as i32 - cy);
            dx * dx + dy * dy <= (w.min(h) as i32 / 4).pow(2)
        };
        let depth = with_depth.then(|| {
            DepthImage::from_fn(w, h, |x, y| {
                if (x + 2 * y) % 7 == 0 {
                    Luma([0])
                } else if inside(x, y) {
                    Luma([700])
                } else {
                    Luma([1100])
                }
            })
        });
        let mask =
            with_mask.then(|| GrayImage::from_fn(w, h, |x, y| Luma([u8::from(inside(x, y))])));
        Crop::new(rgb, depth, mask, &Limits::default()).unwrap()
    }

    #[test]
    fn full_pipeline_shapes_and_report() {
        let opts = PrepareOptions::default();
        let p = prepare(&crop(90, 60, true, true), &opts).unwrap();
        assert_eq!(p.rgb.dimensions(), (224, 224));
        assert_eq!(p.normals.as_ref().unwrap().dimensions(), (224, 224));
        assert!(p.report.depth_used);
        assert_eq!(p.report.mask, MaskSource::Provided);
        assert_eq!(
            p.report.steps,
            Steps {
                fill_holes: true,
                normals: true,
                derive_mask: false,
                square: true,
                resize: true,
                fade: true
            }
        );
        assert!(p.report.filled_pixels > 0);
        let f = p.report.foreground_fraction.unwrap();
        assert!(f > 0.1 && f < 0.3, "{f}");
        // Corners are far from the object: faded fully into the mean colour.
        assert_eq!(p.rgb.get_pixel(0, 0).0, IMAGENET_MEAN_RGB);
        assert_eq!(
            p.normals.as_ref().unwrap().get_pixel(223, 223).0,
            IMAGENET_MEAN_RGB
        );
    }

    #[test]
    fn derived_mask_and_rgb_only() {
        let opts = PrepareOptions::default();
        let p = prepare(&crop(60, 60, true, false), &opts).unwrap();
        assert_eq!(p.report.mask, MaskSource::Derived);
        assert!(p.report.steps.derive_mask && p.report.steps.fade);
        let f = p.report.foreground_fraction.unwrap();
        // The disc of radius 15 in 60×60 covers about 20 %.
        assert!((f - 0.196).abs() < 0.03, "{f}");

        let p = prepare(&crop(60, 40, false, false), &opts).unwrap();
        assert!(!p.report.depth_used && p.normals.is_none());
        assert_eq!(p.report.mask, MaskSource::None);
        assert!(!p.report.steps.fade && !p.report.steps.normals && !p.report.steps.fill_holes);
        assert_eq!(p.report.foreground_fraction, None);
        assert_eq!(p.rgb.dimensions(), (224, 224));

        let p = prepare(&crop(60, 40, false, true), &opts).unwrap();
        assert!(p.report.steps.fade && p.normals.is_none());
    }

    #[test]
    fn every_step_can_be_switched_off() {
        let opts = PrepareOptions {
            fill_holes: false,
            normals: false,
            square: false,
            fade: false,
            input_size: 32,
            ..PrepareOptions::default()
        };
        let c = crop(50, 30, true, true);
        let p = prepare(&c, &opts).unwrap();
        assert_eq!(
            p.report.steps,
            Steps {
                resize: true,
                ..Steps::default()
            }
        );
        assert!(p.normals.is_none());
        assert_eq!(p.rgb.dimensions(), (32, 32));
        // Without squaring or fading, the result is a plain resize of the input.
        assert_eq!(p.rgb, resize_rgb(c.rgb(), false, 32));
    }

    #[test]
    fn same_seed_same_result() {
        let c = crop(80, 70, true, false);
        let opts = PrepareOptions::default();
        let a = prepare(&c, &opts).unwrap();
        let b = prepare(&c, &opts).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn a_thin_object_survives_downsampling() {
        // One-pixel-wide object in a 1000×1000 crop: at 224 no output pixel is half covered.
        let rgb = RgbImage::from_pixel(1000, 1000, Rgb([10, 200, 10]));
        let mask = GrayImage::from_fn(1000, 1000, |x, _| Luma([u8::from(x == 500) * 255]));
        let c = Crop::new(rgb, None, Some(mask), &Limits::default()).unwrap();
        let p = prepare(&c, &PrepareOptions::default()).unwrap();
        assert!(p.report.steps.fade);
        assert_eq!(p.rgb.get_pixel(112, 112).0, [10, 200, 10]);
        assert_eq!(p.rgb.get_pixel(0, 112).0, IMAGENET_MEAN_RGB);
    }

    #[test]
    fn invalid_options_are_rejected() {
        let c = crop(20, 20, false, false);
        for opts in [
            PrepareOptions {
                input_size: 0,
                ..PrepareOptions::default()
            },
            PrepareOptions {
                fade_beta: f32::NAN,
                ..PrepareOptions::default()
            },
            PrepareOptions {
                fade_radius_rgb: -1.0,
                ..PrepareOptions::default()
            },
        ] {
            assert_eq!(prepare(&c, &opts).unwrap_err().code(), "invalid_options");
        }
    }

    #[test]
    fn intermediates_cover_every_step() {
        let (p, i) =
            prepare_with_intermediates(&crop(90, 60, true, false), &PrepareOptions::default())
                .unwrap();
        assert!(i.depth_raw.is_some() && i.depth_filled.is_some() && i.normals.is_some());
        assert!(i.mask.is_some() && i.rgb_squared.is_some() && i.mask_squared.is_some());
        assert!(i.rgb_resized.is_some() && i.normals_resized.is_some() && i.mask_resized.is_some());
        assert_eq!(i.rgb_squared.unwrap().dimensions(), (90, 90));
        assert_eq!(p.rgb.dimensions(), (224, 224));
    }

    #[test]
    fn options_round_trip_through_serde_with_defaults() {
        let opts: PrepareOptions = serde_json::from_str(r#"{"input_size": 160}"#).unwrap();
        assert_eq!(opts.input_size, 160);
        assert_eq!(opts.fade_radius_rgb, 30.0);
        let back: PrepareOptions =
            serde_json::from_str(&serde_json::to_string(&opts).unwrap()).unwrap();
        assert_eq!(back, opts);
    }
}
