//! Squaring and resizing in one separable pass.
//!
//! Squaring by border replication is the same as reading the source with clamped coordinates, so
//! instead of building the padded square and then resizing it, the resampler maps each tap of the
//! square's coordinate system back into the original image (clamped for replication, or dropped
//! to 0 for background padding). This saves a full-size copy per image, which dominates on
//! 640×480 frames.

/// How the square's padding is filled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pad {
    /// Repeat the nearest border pixel (images).
    Replicate,
    /// Zero (masks: padding is background).
    Zero,
}

/// One output coordinate's taps: source indices and weights. Taps on zero padding are left out
/// after normalisation (they would add 0), so the weights of an output sum to 1 only where no
/// padding is involved.
struct Axis {
    start: Vec<usize>,
    taps: Vec<(usize, f32)>,
}

impl Axis {
    fn taps(&self, i: usize) -> &[(usize, f32)] {
        &self.taps[self.start[i]..self.start[i + 1]]
    }
}

/// Triangle (linear) filter taps mapping `dst_len` samples onto a virtual source axis of
/// `virt_len` samples, in which the real source of `src_len` samples starts at `offset`. When
/// shrinking, the filter widens with the scale so every source sample contributes (area-like
/// antialiasing); taps falling outside the virtual axis are dropped and the rest renormalised.
fn axis(src_len: usize, virt_len: usize, offset: usize, dst_len: usize, pad: Pad) -> Axis {
    let scale = virt_len as f32 / dst_len as f32;
    let support = scale.max(1.0);
    let mut start = Vec::with_capacity(dst_len + 1);
    let mut taps: Vec<(usize, f32)> = Vec::new();
    let mut row: Vec<(Option<usize>, f32)> = Vec::new();
    for i in 0..dst_len {
        start.push(taps.len());
        row.clear();
        let centre = (i as f32 + 0.5) * scale;
        let lo = ((centre - support).floor().max(0.0)) as usize;
        let hi = ((centre + support).ceil() as usize).min(virt_len);
        let mut sum = 0.0;
        for j in lo..hi {
            let t = ((j as f32 + 0.5 - centre) / support).abs();
            if t >= 1.0 {
                continue;
            }
            let w = 1.0 - t;
            let real = j as i64 - offset as i64;
            let src = if (0..src_len as i64).contains(&real) {
                Some(real as usize)
            } else {
                match pad {
                    Pad::Replicate => Some(real.clamp(0, src_len as i64 - 1) as usize),
                    Pad::Zero => None,
                }
            };
            row.push((src, w));
            sum += w;
        }
        let norm = if sum > 0.0 { 1.0 / sum } else { 0.0 };
        taps.extend(row.iter().filter_map(|&(j, w)| j.map(|j| (j, w * norm))));
    }
    start.push(taps.len());
    Axis { start, taps }
}

/// Resamples an interleaved 8-bit image of `w`×`h` with `c` channels to `n`×`n`, first padding it
/// to a centred square when `square` is set. Returns an empty buffer for empty or inconsistent
/// inputs and for channel counts other than 1, 3 and 4.
pub fn square_resize(
    src: &[u8],
    w: u32,
    h: u32,
    c: usize,
    square: bool,
    pad: Pad,
    n: u32,
) -> Vec<u8> {
    let (w, h, n) = (w as usize, h as usize, n as usize);
    if w == 0 || h == 0 || n == 0 || src.len() != w * h * c {
        return Vec::new();
    }
    let (vw, vh, ox, oy) = if square {
        let s = w.max(h);
        (s, s, (s - w) / 2, (s - h) / 2)
    } else {
        (w, h, 0, 0)
    };
    let ax = axis(w, vw, ox, n, pad);
    let ay = axis(h, vh, oy, n, pad);

    match c {
        1 => run::<1>(src, w, h, n, &ax, &ay),
        3 => run::<3>(src, w, h, n, &ax, &ay),
        4 => run::<4>(src, w, h, n, &ax, &ay),
        _ => Vec::new(),
    }
}

/// Vertical pass into f32 rows of the source width (contiguous multiply-adds that vectorise),
/// then horizontal pass gathering taps into the output. Going vertical first means the gathering
/// pass runs on `n` rows instead of all source rows. The channel count is a constant so the
/// per-tap loops unroll.
fn run<const C: usize>(src: &[u8], w: usize, h: usize, n: usize, ax: &Axis, ay: &Axis) -> Vec<u8> {
    debug_assert_eq!(src.len(), w * h * C);
    let src_row = w * C;
    let mut tmp = vec![0.0f32; src_row];
    let mut out = vec![0u8; n * n * C];
    for (y, o) in out.chunks_exact_mut(n * C).enumerate() {
        tmp.fill(0.0);
        for &(j, wt) in ay.taps(y) {
            let s = &src[j * src_row..(j + 1) * src_row];
            for (t, &v) in tmp.iter_mut().zip(s) {
                *t += wt * f32::from(v);
            }
        }
        for (x, px) in o.chunks_exact_mut(C).enumerate() {
            let mut acc = [0.5f32; C];
            for &(j, wt) in ax.taps(x) {
                let p = &tmp[j * C..j * C + C];
                for ch in 0..C {
                    acc[ch] += wt * p[ch];
                }
            }
            for ch in 0..C {
                px[ch] = acc[ch].clamp(0.0, 255.0) as u8;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_image_stays_constant() {
        for (w, h, n) in [(50, 30, 224), (640, 480, 224), (8, 8, 8), (300, 17, 64)] {
            let src = vec![77u8; w * h * 3];
            let out = square_resize(&src, w as u32, h as u32, 3, true, Pad::Replicate, n);
            assert_eq!(out.len(), (n * n * 3) as usize);
            assert!(out.iter().all(|&v| v == 77), "{w}x{h}->{n}");
        }
    }

    #[test]
    fn same_size_is_identity() {
        let src: Vec<u8> = (0..20 * 20).map(|i| (i * 7 % 256) as u8).collect();
        assert_eq!(square_resize(&src, 20, 20, 1, true, Pad::Zero, 20), src);
    }

    #[test]
    fn zero_padding_squares_a_mask_around_the_centre() {
        // A full 40×20 mask squared to 40×40 keeps rows 10..30 as object.
        let src = vec![255u8; 40 * 20];
        let out = square_resize(&src, 40, 20, 1, true, Pad::Zero, 40);
        for y in 0..40 {
            let expected = if (10..30).contains(&y) { 255 } else { 0 };
            assert!(
                out[y * 40..(y + 1) * 40].iter().all(|&v| v == expected),
                "row {y}"
            );
        }
    }

    #[test]
    fn replicate_padding_matches_explicit_squaring() {
        // Resizing the square at its own size reproduces the replicated border rows exactly.
        let (w, h) = (30usize, 12usize);
        let src: Vec<u8> = (0..w * h * 3).map(|i| (i % 251) as u8).collect();
        let out = square_resize(&src, w as u32, h as u32, 3, true, Pad::Replicate, 30);
        let before = (w - h) / 2;
        for y in 0..w {
            let sy = y.saturating_sub(before).min(h - 1);
            assert_eq!(
                &out[y * w * 3..(y + 1) * w * 3],
                &src[sy * w * 3..(sy + 1) * w * 3]
            );
        }
    }

    #[test]
    fn downscaling_averages() {
        // Alternating columns 0/200 shrunk by 2 give 100 away from the left and right edges,
        // where the filter loses its outer taps (antialiased, not aliased to 0 or 200).
        let src: Vec<u8> = (0..64 * 64)
            .map(|i| if i % 2 == 0 { 0 } else { 200 })
            .collect();
        let out = square_resize(&src, 64, 64, 1, false, Pad::Replicate, 32);
        for row in out.chunks_exact(32) {
            assert!(row[1..31].iter().all(|&v| v == 100), "{row:?}");
        }
    }

    #[test]
    fn bad_buffers_give_empty_output() {
        assert!(square_resize(&[1, 2, 3], 2, 2, 3, true, Pad::Zero, 8).is_empty());
        assert!(square_resize(&[], 0, 0, 3, true, Pad::Zero, 8).is_empty());
    }
}
