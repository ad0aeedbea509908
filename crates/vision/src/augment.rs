//! Augmented copies of a teaching view (Finn, Fu & Siranart): the same object under
//! other lighting (offsets of L*, a* and b* in CIE L*a*b*) and in front of another background (the
//! foreground cut out with the mask and pasted on a plain colour, a gradient or a procedural texture).
//! A robot is taught in one room and must recognise the object in others; copies show the learner
//! some of that variation without capturing it.
//!
//! Everything is a pure function of the crop, the options and a seed, so a copy can be regenerated
//! from the stored view instead of being stored.

use ::image::{GrayImage, Rgb, RgbImage};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::depth::{self, ForegroundRule};
use super::image::{Crop, ImageError};
use super::prepare::{squared_distance_to_foreground, PrepareOptions};

/// Most copies one view may get: each costs a full feature extraction.
pub const MAX_COPIES: usize = 8;

/// Which augmentations to apply and how strongly. The defaults draw nothing (`copies = 0`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AugmentOptions {
    /// Augmented copies per view, at most [`MAX_COPIES`].
    pub copies: usize,
    /// Shift L*, a* and b* of the whole crop.
    pub lighting: bool,
    /// Replace the background (needs a mask, or depth to derive one; crops without either keep theirs).
    pub background: bool,
    /// L* offsets are drawn uniformly from ±this (L* spans 0–100).
    pub lightness_range: f32,
    /// a* and b* offsets are drawn uniformly from ±this.
    pub colour_range: f32,
    /// Width, in pixels of the crop, of the band inside the object's edge that blends into the new
    /// background: mask edges are never exact, and a hard cut leaves a rim of the old background.
    pub feather_px: f32,
}

impl Default for AugmentOptions {
    fn default() -> Self {
        Self {
            copies: 0,
            lighting: true,
            background: true,
            lightness_range: 25.0,
            colour_range: 10.0,
            feather_px: 2.0,
        }
    }
}

// Stored views record their options and are compared whole; validated options hold no NaN, so equality
// is reflexive wherever it is used.
impl Eq for AugmentOptions {}

impl AugmentOptions {
    /// Whether any copy would be made.
    pub fn enabled(&self) -> bool {
        self.copies > 0 && (self.lighting || self.background)
    }

    pub fn validate(&self) -> Result<(), ImageError> {
        let bad = |m: String| Err(ImageError::InvalidOptions(m));
        if self.copies > MAX_COPIES {
            return bad(format!(
                "augment.copies {} is over the maximum of {MAX_COPIES}",
                self.copies
            ));
        }
        if self.copies > 0 && !self.lighting && !self.background {
            return bad("augment.copies is set but neither lighting nor background is on".into());
        }
        for (name, v, max) in [
            ("lightness_range", self.lightness_range, 100.0),
            ("colour_range", self.colour_range, 100.0),
            ("feather_px", self.feather_px, 32.0),
        ] {
            if !v.is_finite() || !(0.0..=max).contains(&v) {
                return bad(format!("augment.{name} {v} is outside 0..={max}"));
            }
        }
        Ok(())
    }
}

/// The seed of copy `copy` of the view seeded `seed`: copies of one view differ, and the same
/// (seed, copy) always gives the same copy.
pub fn copy_seed(seed: u64, copy: usize) -> u64 {
    // SplitMix64 finaliser: neighbouring seeds give unrelated streams.
    let mut z = seed ^ (copy as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The `opts.copies` augmented copies of `crop`. Depth and mask are kept: lighting and background
/// change the colour image only, so the normals image and the fading silhouette stay the same.
pub fn augment_copies(
    crop: &Crop,
    opts: &AugmentOptions,
    prepare: &PrepareOptions,
    seed: u64,
) -> Result<Vec<Crop>, ImageError> {
    opts.validate()?;
    if !opts.enabled() {
        return Ok(Vec::new());
    }
    let foreground = if opts.background {
        foreground(crop, prepare)
    } else {
        None
    };
    (0..opts.copies)
        .map(|k| {
            let rgb = augment_rgb(crop.rgb(), foreground.as_ref(), opts, copy_seed(seed, k));
            Crop::new(
                rgb,
                crop.depth().cloned(),
                crop.mask().cloned(),
                &prepare.limits,
            )
        })
        .collect()
}

/// One augmented colour image. `foreground` (255 = object) enables background replacement.
pub fn augment_rgb(
    rgb: &RgbImage,
    foreground: Option<&GrayImage>,
    opts: &AugmentOptions,
    seed: u64,
) -> RgbImage {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = rgb.clone();
    if opts.background {
        // Drawn even without a foreground so the lighting offsets do not depend on whether a mask came.
        let background = Background::random(&mut rng);
        if let Some(mask) = foreground {
            let bg = background.render(rgb.width(), rgb.height());
            out = replace_background(&out, mask, &bg, opts.feather_px);
        }
    }
    if opts.lighting {
        let mut draw = |r: f32| {
            if r > 0.0 {
                rng.random_range(-r..=r)
            } else {
                0.0
            }
        };
        let offset = [
            draw(opts.lightness_range),
            draw(opts.colour_range),
            draw(opts.colour_range),
        ];
        shift_lab(&mut out, offset);
    }
    out
}

/// The object's silhouette: the crop's mask, else the layer the pipeline derives from (filled)
/// depth, else none.
pub fn foreground(crop: &Crop, opts: &PrepareOptions) -> Option<GrayImage> {
    if let Some(mask) = crop.mask() {
        return Some(mask.clone());
    }
    let mut d = crop.depth()?.clone();
    if opts.fill_holes {
        depth::fill_holes(&mut d, opts.seed);
    }
    let rule = ForegroundRule {
        step_mm: opts.mask_step_mm,
        depth_range_mm: opts.mask_depth_range_mm,
    };
    Some(depth::derive_foreground(&d, rule))
}

// --- CIE L*a*b* (sRGB primaries, D65 white) ---------------------------------------------------

const WHITE_D65: [f32; 3] = [0.950_47, 1.0, 1.088_83];

fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.040_45 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

fn linear_to_srgb(c: f32) -> f32 {
    if c <= 0.003_130_8 {
        c * 12.92
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

fn lab_f(t: f32) -> f32 {
    const D: f32 = 6.0 / 29.0;
    if t > D * D * D {
        t.cbrt()
    } else {
        t / (3.0 * D * D) + 4.0 / 29.0
    }
}

fn lab_f_inv(t: f32) -> f32 {
    const D: f32 = 6.0 / 29.0;
    if t > D {
        t * t * t
    } else {
        3.0 * D * D * (t - 4.0 / 29.0)
    }
}

/// Linear sRGB to L*a*b*.
fn linear_to_lab([r, g, b]: [f32; 3]) -> [f32; 3] {
    let x = 0.412_456_4 * r + 0.357_576_1 * g + 0.180_437_5 * b;
    let y = 0.212_672_9 * r + 0.715_152_2 * g + 0.072_175 * b;
    let z = 0.019_333_9 * r + 0.119_192 * g + 0.950_304_1 * b;
    let fx = lab_f(x / WHITE_D65[0]);
    let fy = lab_f(y / WHITE_D65[1]);
    let fz = lab_f(z / WHITE_D65[2]);
    [116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)]
}

/// L*a*b* to linear sRGB (not clamped: out-of-gamut colours come back outside 0..1).
fn lab_to_linear([l, a, b]: [f32; 3]) -> [f32; 3] {
    let fy = (l + 16.0) / 116.0;
    let fx = fy + a / 500.0;
    let fz = fy - b / 200.0;
    let x = WHITE_D65[0] * lab_f_inv(fx);
    let y = WHITE_D65[1] * lab_f_inv(fy);
    let z = WHITE_D65[2] * lab_f_inv(fz);
    [
        3.240_454_2 * x - 1.537_138_5 * y - 0.498_531_4 * z,
        -0.969_266 * x + 1.876_010_8 * y + 0.041_556 * z,
        0.055_643_4 * x - 0.204_025_9 * y + 1.057_225_2 * z,
    ]
}

/// An 8-bit sRGB colour in L*a*b*.
pub fn srgb_to_lab(rgb: [u8; 3]) -> [f32; 3] {
    linear_to_lab(rgb.map(|c| srgb_to_linear(c as f32 / 255.0)))
}

/// L*a*b* to 8-bit sRGB; colours outside the sRGB gamut are clamped per channel in linear light.
pub fn lab_to_srgb(lab: [f32; 3]) -> [u8; 3] {
    lab_to_linear(lab).map(|c| (linear_to_srgb(c.clamp(0.0, 1.0)) * 255.0).round() as u8)
}

/// Adds `[ΔL*, Δa*, Δb*]` to every pixel, L* clamped to 0..100.
pub fn shift_lab(img: &mut RgbImage, [dl, da, db]: [f32; 3]) {
    let linear: Vec<f32> = (0..=255u16)
        .map(|c| srgb_to_linear(c as f32 / 255.0))
        .collect();
    for px in img.pixels_mut() {
        let [l, a, b] = linear_to_lab(px.0.map(|c| linear[c as usize]));
        let shifted = [(l + dl).clamp(0.0, 100.0), a + da, b + db];
        px.0 = lab_to_linear(shifted)
            .map(|c| (linear_to_srgb(c.clamp(0.0, 1.0)) * 255.0).round() as u8);
    }
}

// --- Backgrounds ------------------------------------------------------------------------------

/// A synthetic background.
#[derive(Debug, Clone, PartialEq)]
pub enum Background {
    Plain([u8; 3]),
    /// Linear ramp from `from` to `to` along the direction `angle` (radians).
    Gradient {
        from: [u8; 3],
        to: [u8; 3],
        angle: f32,
    },
    /// Value noise (three octaves) between two colours: blotchy, like a cluttered scene out of focus.
    Texture {
        seed: u64,
        /// Cells across the image at the coarsest octave.
        cells: u32,
        low: [u8; 3],
        high: [u8; 3],
    },
}

impl Background {
    /// One of the three kinds with random colours, equally likely.
    pub fn random(rng: &mut impl Rng) -> Self {
        let mut colour = || -> [u8; 3] { [rng.random(), rng.random(), rng.random()] };
        let (a, b) = (colour(), colour());
        match rng.random_range(0..3u8) {
            0 => Background::Plain(a),
            1 => Background::Gradient {
                from: a,
                to: b,
                angle: rng.random_range(0.0..std::f32::consts::TAU),
            },
            _ => Background::Texture {
                seed: rng.random(),
                cells: rng.random_range(3..=10),
                low: a,
                high: b,
            },
        }
    }

    pub fn render(&self, width: u32, height: u32) -> RgbImage {
        match *self {
            Background::Plain(c) => RgbImage::from_pixel(width, height, Rgb(c)),
            Background::Gradient { from, to, angle } => {
                let (dx, dy) = (angle.cos(), angle.sin());
                // Project the corners so the ramp spans the whole image whatever the angle.
                let corners = [(0.0, 0.0), (width as f32, 0.0), (0.0, height as f32)];
                let far = (width as f32, height as f32);
                let proj = |(x, y): (f32, f32)| x * dx + y * dy;
                let values = corners.iter().chain([&far]).map(|&p| proj(p));
                let lo = values.clone().fold(f32::INFINITY, f32::min);
                let hi = values.fold(f32::NEG_INFINITY, f32::max);
                let span = (hi - lo).max(1e-6);
                RgbImage::from_fn(width, height, |x, y| {
                    let t = (proj((x as f32 + 0.5, y as f32 + 0.5)) - lo) / span;
                    Rgb(mix(from, to, t))
                })
            }
            Background::Texture {
                seed,
                cells,
                low,
                high,
            } => {
                let octaves = [
                    (cells.max(1), 0.57f32),
                    (cells * 2, 0.29),
                    (cells * 4, 0.14),
                ];
                let grids: Vec<(u32, f32, Vec<f32>)> = octaves
                    .iter()
                    .enumerate()
                    .map(|(i, &(n, weight))| {
                        let mut rng = ChaCha8Rng::seed_from_u64(copy_seed(seed, i));
                        let lattice = (0..(n + 1) * (n + 1)).map(|_| rng.random()).collect();
                        (n, weight, lattice)
                    })
                    .collect();
                let side = width.max(height).max(1) as f32;
                RgbImage::from_fn(width, height, |x, y| {
                    let (u, v) = ((x as f32 + 0.5) / side, (y as f32 + 0.5) / side);
                    let t: f32 = grids
                        .iter()
                        .map(|(n, w, lattice)| w * value_noise(lattice, *n, u, v))
                        .sum();
                    Rgb(mix(low, high, t))
                })
            }
        }
    }
}

fn mix(a: [u8; 3], b: [u8; 3], t: f32) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    [0, 1, 2].map(|i| (a[i] as f32 + (b[i] as f32 - a[i] as f32) * t).round() as u8)
}

/// Smoothly interpolated lattice values at (u, v) in the unit square; `lattice` is (n+1)².
fn value_noise(lattice: &[f32], n: u32, u: f32, v: f32) -> f32 {
    let (fx, fy) = (u * n as f32, v * n as f32);
    let (x0, y0) = ((fx as u32).min(n - 1), (fy as u32).min(n - 1));
    let smooth = |t: f32| t * t * (3.0 - 2.0 * t);
    let (tx, ty) = (smooth(fx - x0 as f32), smooth(fy - y0 as f32));
    let at = |x: u32, y: u32| lattice[(y * (n + 1) + x) as usize];
    let top = at(x0, y0) + (at(x0 + 1, y0) - at(x0, y0)) * tx;
    let bottom = at(x0, y0 + 1) + (at(x0 + 1, y0 + 1) - at(x0, y0 + 1)) * tx;
    top + (bottom - top) * ty
}

/// Pastes the foreground of `rgb` (mask 255) on `background`. Object pixels within `feather_px`
/// of the edge blend into the new background, so the mask's edge errors do not leave a rim of the old
/// one; background pixels take the new background whole.
pub fn replace_background(
    rgb: &RgbImage,
    mask: &GrayImage,
    background: &RgbImage,
    feather_px: f32,
) -> RgbImage {
    let inverted = GrayImage::from_fn(mask.width(), mask.height(), |x, y| {
        ::image::Luma([if mask.get_pixel(x, y)[0] == 0 { 255 } else { 0 }])
    });
    // Distance of each object pixel to the nearest background pixel (0 for background pixels).
    let inside = if inverted.as_raw().iter().any(|&v| v != 0) {
        squared_distance_to_foreground(&inverted)
    } else {
        vec![u32::MAX; mask.as_raw().len()]
    };
    let mut out = background.clone();
    for (i, ((o, fg), d2)) in out
        .pixels_mut()
        .zip(rgb.pixels())
        .zip(inside.iter())
        .enumerate()
    {
        if mask.as_raw()[i] == 0 {
            continue;
        }
        let alpha = if feather_px <= 0.0 || *d2 == u32::MAX {
            1.0
        } else {
            ((*d2 as f32).sqrt() / (feather_px + 1.0)).min(1.0)
        };
        o.0 = [0, 1, 2].map(|c| (fg[c] as f32 * alpha + o[c] as f32 * (1.0 - alpha)).round() as u8);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::Limits;

    fn scene(w: u32, h: u32) -> (RgbImage, GrayImage) {
        let rgb = RgbImage::from_fn(w, h, |x, y| {
            Rgb([
                (x * 7 % 256) as u8,
                (y * 5 % 256) as u8,
                ((x + y) % 256) as u8,
            ])
        });
        let (cx, cy, r) = (w as f32 / 2.0, h as f32 / 2.0, w.min(h) as f32 / 3.0);
        let mask = GrayImage::from_fn(w, h, |x, y| {
            let d = ((x as f32 + 0.5 - cx).powi(2) + (y as f32 + 0.5 - cy).powi(2)).sqrt();
            ::image::Luma([if d <= r { 255 } else { 0 }])
        });
        (rgb, mask)
    }

    #[test]
    fn lab_round_trip_is_within_one_level() {
        let mut worst = 0i32;
        for r in (0..=255).step_by(5) {
            for g in (0..=255).step_by(5) {
                for b in (0..=255).step_by(5) {
                    let c = [r as u8, g as u8, b as u8];
                    let back = lab_to_srgb(srgb_to_lab(c));
                    for i in 0..3 {
                        worst = worst.max((back[i] as i32 - c[i] as i32).abs());
                    }
                }
            }
        }
        assert!(worst <= 1, "round trip off by {worst} levels");
    }

    #[test]
    fn lab_matches_reference_values() {
        // D65 reference values (Lindbloom's calculator).
        let close =
            |got: [f32; 3], want: [f32; 3]| got.iter().zip(want).all(|(g, w)| (g - w).abs() < 0.05);
        assert!(close(srgb_to_lab([255, 255, 255]), [100.0, 0.0, 0.0]));
        assert!(close(srgb_to_lab([0, 0, 0]), [0.0, 0.0, 0.0]));
        let red = srgb_to_lab([255, 0, 0]);
        assert!(close(red, [53.24, 80.09, 67.20]), "{red:?}");
        let grey = srgb_to_lab([119, 119, 119]);
        assert!((grey[0] - 50.0).abs() < 0.3 && grey[1].abs() < 0.01 && grey[2].abs() < 0.01);
    }

    #[test]
    fn lightness_shift_moves_l_and_keeps_hue() {
        let mut img = RgbImage::from_pixel(4, 4, Rgb([90, 120, 60]));
        let before = srgb_to_lab([90, 120, 60]);
        shift_lab(&mut img, [15.0, 0.0, 0.0]);
        let after = srgb_to_lab(img.get_pixel(0, 0).0);
        assert!(
            (after[0] - before[0] - 15.0).abs() < 0.6,
            "{before:?} → {after:?}"
        );
        assert!((after[1] - before[1]).abs() < 1.5 && (after[2] - before[2]).abs() < 1.5);
        // Clamped, never wrapped: white stays white.
        let mut white = RgbImage::from_pixel(2, 2, Rgb([255, 255, 255]));
        shift_lab(&mut white, [30.0, 0.0, 0.0]);
        assert_eq!(white.get_pixel(1, 1).0, [255, 255, 255]);
        let mut black = RgbImage::from_pixel(2, 2, Rgb([10, 10, 10]));
        shift_lab(&mut black, [-60.0, 0.0, 0.0]);
        assert_eq!(black.get_pixel(1, 1).0, [0, 0, 0]);
    }

    #[test]
    fn colour_cast_moves_b_towards_yellow() {
        let mut img = RgbImage::from_pixel(2, 2, Rgb([128, 128, 128]));
        shift_lab(&mut img, [0.0, 0.0, 20.0]);
        let p = img.get_pixel(0, 0).0;
        assert!(p[0] > p[2] && p[1] > p[2], "{p:?}");
    }

    #[test]
    fn background_replacement_respects_the_mask() {
        let (rgb, mask) = scene(64, 48);
        let bg = Background::Plain([0, 255, 0]).render(64, 48);
        let out = replace_background(&rgb, &mask, &bg, 2.0);
        let inverted = GrayImage::from_fn(64, 48, |x, y| {
            ::image::Luma([if mask.get_pixel(x, y)[0] == 0 { 255 } else { 0 }])
        });
        let inside = squared_distance_to_foreground(&inverted);
        for (i, (x, y, p)) in out.enumerate_pixels().enumerate() {
            if mask.get_pixel(x, y)[0] == 0 {
                assert_eq!(p.0, [0, 255, 0], "background pixel ({x}, {y})");
            } else if inside[i] > 9 {
                assert_eq!(p.0, rgb.get_pixel(x, y).0, "object pixel ({x}, {y})");
            }
        }
        // The edge blends: a pixel on the rim is neither the object nor the background.
        let rim = (0..64 * 48).find(|&i| inside[i] == 1).unwrap() as u32;
        let (x, y) = (rim % 64, rim / 64);
        assert_ne!(out.get_pixel(x, y).0, rgb.get_pixel(x, y).0);
        assert_ne!(out.get_pixel(x, y).0, [0, 255, 0]);
        // Without feathering the cut is exact.
        let hard = replace_background(&rgb, &mask, &bg, 0.0);
        for (x, y, p) in hard.enumerate_pixels() {
            let want = if mask.get_pixel(x, y)[0] == 0 {
                [0, 255, 0]
            } else {
                rgb.get_pixel(x, y).0
            };
            assert_eq!(p.0, want);
        }
    }

    #[test]
    fn backgrounds_render_as_described() {
        let g = Background::Gradient {
            from: [0, 0, 0],
            to: [255, 255, 255],
            angle: 0.0,
        }
        .render(32, 8);
        assert!(g.get_pixel(0, 4)[0] < 10 && g.get_pixel(31, 4)[0] > 245);
        assert_eq!(g.get_pixel(10, 0), g.get_pixel(10, 7), "a horizontal ramp");
        let t = Background::Texture {
            seed: 3,
            cells: 4,
            low: [0, 0, 0],
            high: [200, 100, 50],
        }
        .render(40, 40);
        let values: std::collections::BTreeSet<u8> = t.pixels().map(|p| p[0]).collect();
        assert!(values.len() > 20, "a texture varies");
        assert!(t.pixels().all(|p| p[0] <= 200 && p[1] <= 100 && p[2] <= 50));
        // Neighbouring pixels are close: smooth blotches, not noise.
        let jump = t
            .enumerate_pixels()
            .filter(|(x, _, _)| *x > 0)
            .map(|(x, y, p)| (p[0] as i32 - t.get_pixel(x - 1, y)[0] as i32).abs())
            .max()
            .unwrap();
        assert!(jump < 40, "largest step between neighbours {jump}");
    }

    #[test]
    fn copies_are_deterministic_per_seed_and_differ_between_seeds() {
        let (rgb, mask) = scene(48, 40);
        let crop = Crop::new(rgb, None, Some(mask), &Limits::default()).unwrap();
        let opts = AugmentOptions {
            copies: 3,
            ..AugmentOptions::default()
        };
        let prep = PrepareOptions::default();
        let a = augment_copies(&crop, &opts, &prep, 11).unwrap();
        let b = augment_copies(&crop, &opts, &prep, 11).unwrap();
        let c = augment_copies(&crop, &opts, &prep, 12).unwrap();
        assert_eq!(a.len(), 3);
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_ne!(a[0].rgb(), a[1].rgb(), "copies of one view differ");
        for copy in &a {
            assert_eq!(copy.mask(), crop.mask(), "geometry is kept");
            assert_ne!(copy.rgb(), crop.rgb());
        }
    }

    #[test]
    fn lighting_only_keeps_relative_structure_and_background_only_keeps_the_object() {
        let (rgb, mask) = scene(48, 48);
        let crop = Crop::new(rgb.clone(), None, Some(mask.clone()), &Limits::default()).unwrap();
        let prep = PrepareOptions::default();
        let bg_only = AugmentOptions {
            copies: 1,
            lighting: false,
            feather_px: 0.0,
            ..AugmentOptions::default()
        };
        let copy = &augment_copies(&crop, &bg_only, &prep, 5).unwrap()[0];
        for (x, y, p) in copy.rgb().enumerate_pixels() {
            if mask.get_pixel(x, y)[0] != 0 {
                assert_eq!(p, rgb.get_pixel(x, y));
            }
        }
        // Without mask and depth there is no foreground: background-only makes unchanged copies,
        // and lighting still applies.
        let bare = Crop::new(rgb.clone(), None, None, &Limits::default()).unwrap();
        let same = &augment_copies(&bare, &bg_only, &prep, 5).unwrap()[0];
        assert_eq!(same.rgb(), &rgb);
        let lit = AugmentOptions {
            copies: 1,
            background: false,
            lightness_range: 20.0,
            ..AugmentOptions::default()
        };
        assert_ne!(
            augment_copies(&bare, &lit, &prep, 5).unwrap()[0].rgb(),
            &rgb
        );
    }

    #[test]
    fn depth_derived_foreground_is_used_without_a_mask() {
        // A near square object (500 mm) on a far wall (900 mm).
        let depth = crate::DepthImage::from_fn(40, 40, |x, y| {
            let near = (12..28).contains(&x) && (12..28).contains(&y);
            ::image::Luma([if near { 500 } else { 900 }])
        });
        let rgb = RgbImage::from_pixel(40, 40, Rgb([200, 30, 30]));
        let crop = Crop::new(rgb, Some(depth), None, &Limits::default()).unwrap();
        let fg = foreground(&crop, &PrepareOptions::default()).unwrap();
        assert_eq!(fg.get_pixel(20, 20)[0], 255);
        assert_eq!(fg.get_pixel(2, 2)[0], 0);
        let opts = AugmentOptions {
            copies: 1,
            lighting: false,
            feather_px: 0.0,
            ..AugmentOptions::default()
        };
        let copy = &augment_copies(&crop, &opts, &PrepareOptions::default(), 9).unwrap()[0];
        assert_eq!(copy.rgb().get_pixel(20, 20).0, [200, 30, 30]);
        assert!(copy.depth().is_some());
    }

    #[test]
    fn options_are_validated() {
        let ok = AugmentOptions {
            copies: MAX_COPIES,
            ..AugmentOptions::default()
        };
        assert!(ok.validate().is_ok());
        for bad in [
            AugmentOptions {
                copies: MAX_COPIES + 1,
                ..AugmentOptions::default()
            },
            AugmentOptions {
                copies: 1,
                lighting: false,
                background: false,
                ..AugmentOptions::default()
            },
            AugmentOptions {
                lightness_range: f32::NAN,
                ..AugmentOptions::default()
            },
            AugmentOptions {
                colour_range: -1.0,
                ..AugmentOptions::default()
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
        assert!(!AugmentOptions::default().enabled());
        let parsed: Result<AugmentOptions, _> = serde_json::from_str(r#"{"copies": 2, "x": 1}"#);
        assert!(parsed.is_err(), "unknown fields are refused");
    }
}
