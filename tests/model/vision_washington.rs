//! The preprocessing pipeline over every frame of the RGB-D Object Dataset subset in the shared
//! data directory (real Kinect depth with holes). Skips, with a message, when the data is absent.

use std::path::{Path, PathBuf};

use lore_vision::depth::{self, ForegroundRule};
use lore_vision::{decode_crop, prepare, ImageInput, Limits, MaskSource, PrepareOptions};

fn data_root() -> PathBuf {
    std::env::var_os("LORE_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data")))
        .join("rgbd-washington")
}

fn crops(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            crops(&p, out);
        } else if p.to_string_lossy().ends_with("_crop.png") {
            out.push(p);
        }
    }
}

fn sibling(rgb: &Path, suffix: &str) -> PathBuf {
    let s = rgb.to_string_lossy();
    PathBuf::from(format!("{}{suffix}", &s[..s.len() - "_crop.png".len()]))
}

fn read(p: &Path) -> Option<ImageInput> {
    std::fs::read(p).ok().map(ImageInput::encoded)
}

#[test]
fn every_washington_frame_goes_through_the_pipeline() {
    let root = data_root();
    let mut frames = Vec::new();
    crops(&root, &mut frames);
    if frames.is_empty() {
        eprintln!(
            "skipping: no RGB-D crops under {} (set LORE_SHARED_DATA)",
            root.display()
        );
        return;
    }
    frames.sort();
    let opts = PrepareOptions::default();
    let limits = Limits::default();
    let rule = ForegroundRule {
        step_mm: opts.mask_step_mm,
        depth_range_mm: opts.mask_depth_range_mm,
    };
    let (mut without_mask, mut ious) = (Vec::new(), Vec::new());
    let mut holes = 0usize;
    for rgb_path in &frames {
        let name = rgb_path.file_name().unwrap().to_string_lossy().into_owned();
        let rgb = read(rgb_path).unwrap();
        let depth = read(&sibling(rgb_path, "_depthcrop.png")).expect("depth beside every crop");
        let mask = read(&sibling(rgb_path, "_maskcrop.png"));
        if mask.is_none() {
            without_mask.push(name.clone());
        }
        let crop = decode_crop(&rgb, Some(&depth), mask.as_ref(), &limits)
            .unwrap_or_else(|e| panic!("{name}: {e}"));

        let mut filled = crop.depth().unwrap().clone();
        let missing = filled.as_raw().iter().filter(|&&v| v == 0).count();
        holes += missing;
        assert_eq!(depth::fill_holes(&mut filled, opts.seed), missing, "{name}");
        assert!(
            filled.as_raw().iter().all(|&v| v != 0),
            "{name}: missing depth remains"
        );

        let p = prepare(&crop, &opts).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(p.rgb.dimensions(), (224, 224), "{name}");
        assert_eq!(
            p.normals.as_ref().map(|n| n.dimensions()),
            Some((224, 224)),
            "{name}"
        );
        assert_eq!(p.report.filled_pixels, missing, "{name}");
        let f = p.report.foreground_fraction.unwrap();
        assert!(f > 0.0 && f <= 1.0, "{name}: foreground {f}");
        assert_eq!(
            p.report.mask,
            if mask.is_some() {
                MaskSource::Provided
            } else {
                MaskSource::Derived
            },
            "{name}"
        );

        // The depth-derived foreground against the dataset's mask, for the documentation.
        if let Some(m) = crop.mask() {
            let derived = depth::derive_foreground(&filled, rule);
            let (mut inter, mut union) = (0usize, 0usize);
            for (a, b) in derived.as_raw().iter().zip(m.as_raw()) {
                inter += usize::from(*a != 0 && *b != 0);
                union += usize::from(*a != 0 || *b != 0);
            }
            ious.push(inter as f64 / union.max(1) as f64);
        }

        // The same frame without its mask: the foreground comes from depth.
        let unmasked = decode_crop(&rgb, Some(&depth), None, &limits).unwrap();
        let p = prepare(&unmasked, &opts).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(p.report.mask, MaskSource::Derived, "{name}");
        assert!(p.report.steps.fade, "{name}");
        assert_eq!(
            p.normals.as_ref().map(|n| n.dimensions()),
            Some((224, 224)),
            "{name}"
        );

        // The same frame without depth (RGB only) and without mask must work as well.
        let rgb_only = decode_crop(&rgb, None, None, &limits).unwrap();
        let p = prepare(&rgb_only, &opts).unwrap();
        assert!(p.normals.is_none() && !p.report.depth_used, "{name}");
        assert_eq!(p.rgb.dimensions(), (224, 224), "{name}");
    }
    // The dataset documents one missing mask (apple_1_1_22); it is not among the subsampled
    // frames here, so every frame is also run without its mask above.
    eprintln!("frames without a mask file: {without_mask:?}");
    ious.sort_by(f64::total_cmp);
    let mean = ious.iter().sum::<f64>() / ious.len() as f64;
    eprintln!(
        "{} frames, {holes} missing depth pixels filled; derived-mask IoU vs dataset mask: \
         mean {mean:.3}, median {:.3}, 10th percentile {:.3}, min {:.3}",
        frames.len(),
        ious[ious.len() / 2],
        ious[ious.len() / 10],
        ious[0]
    );
    assert!(frames.len() >= 385);
    // A loose floor: the rule is a fallback, but a regression that breaks it shows up here.
    assert!(mean > 0.7, "derived-mask mean IoU {mean:.3}");
}

/// Regenerates the example figures of `docs/pipeline.md`:
/// `cargo test --release --test model vision_washington -- --ignored regenerate_doc_images`.
/// Each figure has one row per foreground source (dataset mask, then mask derived from depth)
/// and one 80×80 tile per step: input RGB, raw depth, filled depth, normals, foreground, squared
/// and resized RGB, squared and resized normals, faded RGB, faded normals.
#[test]
#[ignore = "regenerates the figures in docs/images; run on demand"]
fn regenerate_doc_images() {
    use image::imageops::{self, FilterType};
    use image::{DynamicImage, RgbImage};
    use lore_vision::prepare_with_intermediates;

    const TILE: u32 = 80;
    let root = data_root();
    let out = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/images"));
    std::fs::create_dir_all(&out).unwrap();
    let opts = PrepareOptions::default();
    let fit = |img: DynamicImage| -> RgbImage {
        let rgb = img.to_rgb8();
        let (w, h) = rgb.dimensions();
        let s = TILE as f32 / w.max(h) as f32;
        let (tw, th) = (
            ((w as f32 * s) as u32).max(1),
            ((h as f32 * s) as u32).max(1),
        );
        let small = imageops::resize(&rgb, tw, th, FilterType::Triangle);
        let mut tile = RgbImage::from_pixel(TILE, TILE, image::Rgb([40, 40, 40]));
        imageops::overlay(
            &mut tile,
            &small,
            i64::from((TILE - tw) / 2),
            i64::from((TILE - th) / 2),
        );
        tile
    };
    for (dir, frame) in [
        ("apple/apple_1", "apple_1_1_101"),
        ("banana/banana_1", "banana_1_1_6"),
        ("bowl/bowl_1", "bowl_1_2_156"),
    ] {
        let base = root.join(dir).join(frame);
        let file = |s: &str| PathBuf::from(format!("{}{s}", base.display()));
        let Some(rgb) = read(&file("_crop.png")) else {
            eprintln!("skipping: {} not found", base.display());
            return;
        };
        let depth = read(&file("_depthcrop.png")).unwrap();
        let mask = read(&file("_maskcrop.png")).unwrap();
        let mut sheet = RgbImage::new(TILE * 9, TILE * 2);
        for (row, mask) in [Some(&mask), None].into_iter().enumerate() {
            let crop = decode_crop(&rgb, Some(&depth), mask, &Limits::default()).unwrap();
            let (p, i) = prepare_with_intermediates(&crop, &opts).unwrap();
            let tiles = [
                DynamicImage::ImageRgb8(crop.rgb().clone()),
                DynamicImage::ImageLuma8(i.depth_raw.unwrap()),
                DynamicImage::ImageLuma8(i.depth_filled.unwrap()),
                DynamicImage::ImageRgb8(i.normals.unwrap()),
                DynamicImage::ImageLuma8(i.mask.unwrap()),
                DynamicImage::ImageRgb8(i.rgb_resized.unwrap()),
                DynamicImage::ImageRgb8(i.normals_resized.unwrap()),
                DynamicImage::ImageRgb8(p.rgb),
                DynamicImage::ImageRgb8(p.normals.unwrap()),
            ];
            for (col, t) in tiles.into_iter().enumerate() {
                let tile = fit(t);
                imageops::replace(
                    &mut sheet,
                    &tile,
                    i64::from(TILE * col as u32),
                    i64::from(TILE * row as u32),
                );
            }
        }
        let path = out.join(format!("{frame}.png"));
        sheet.save(&path).unwrap();
        eprintln!("wrote {}", path.display());
    }
}
