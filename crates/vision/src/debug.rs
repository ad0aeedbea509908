//! Writing the pipeline's intermediate images to disk, for `lore preprocess --out DIR` and for
//! the documentation.

use std::path::{Path, PathBuf};

use super::image::{Crop, ImageError};
use super::prepare::{prepare_with_intermediates, PrepareOptions, PrepareReport};

/// Why intermediates could not be written.
#[derive(Debug, thiserror::Error)]
pub enum IntermediatesError {
    #[error(transparent)]
    Image(#[from] ImageError),
    #[error("cannot create {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write {path}: {source}")]
    Write {
        path: PathBuf,
        source: ::image::ImageError,
    },
}

/// Runs the pipeline and writes every intermediate as a PNG into `out_dir` (created if needed).
/// Files are numbered in pipeline order; steps that did not run produce no file. Returns the
/// written paths and the report of the run.
pub fn write_intermediates(
    crop: &Crop,
    opts: &PrepareOptions,
    out_dir: &Path,
) -> Result<(Vec<PathBuf>, PrepareReport), IntermediatesError> {
    let (prepared, inter) = prepare_with_intermediates(crop, opts)?;
    std::fs::create_dir_all(out_dir).map_err(|source| IntermediatesError::Io {
        path: out_dir.to_path_buf(),
        source,
    })?;
    let mut written = Vec::new();
    let mut save = |name: &str, img: Option<&dyn Savable>| -> Result<(), IntermediatesError> {
        if let Some(img) = img {
            let path = out_dir.join(name);
            img.save_png(&path)
                .map_err(|source| IntermediatesError::Write {
                    path: path.clone(),
                    source,
                })?;
            written.push(path);
        }
        Ok(())
    };
    save("00_rgb_input.png", Some(crop.rgb()))?;
    save(
        "01_depth_raw.png",
        inter.depth_raw.as_ref().map(|i| i as &dyn Savable),
    )?;
    save(
        "02_depth_filled.png",
        inter.depth_filled.as_ref().map(|i| i as &dyn Savable),
    )?;
    save(
        "03_normals.png",
        inter.normals.as_ref().map(|i| i as &dyn Savable),
    )?;
    save(
        "04_mask.png",
        inter.mask.as_ref().map(|i| i as &dyn Savable),
    )?;
    save(
        "05_rgb_squared.png",
        inter.rgb_squared.as_ref().map(|i| i as &dyn Savable),
    )?;
    save(
        "06_normals_squared.png",
        inter.normals_squared.as_ref().map(|i| i as &dyn Savable),
    )?;
    save(
        "07_mask_squared.png",
        inter.mask_squared.as_ref().map(|i| i as &dyn Savable),
    )?;
    save(
        "08_rgb_resized.png",
        inter.rgb_resized.as_ref().map(|i| i as &dyn Savable),
    )?;
    save(
        "09_normals_resized.png",
        inter.normals_resized.as_ref().map(|i| i as &dyn Savable),
    )?;
    save(
        "10_mask_resized.png",
        inter.mask_resized.as_ref().map(|i| i as &dyn Savable),
    )?;
    save("11_rgb_final.png", Some(&prepared.rgb))?;
    save(
        "12_normals_final.png",
        prepared.normals.as_ref().map(|i| i as &dyn Savable),
    )?;
    Ok((written, prepared.report))
}

/// Lets one closure save both grey and colour images.
trait Savable {
    fn save_png(&self, path: &Path) -> Result<(), ::image::ImageError>;
}

impl Savable for ::image::RgbImage {
    fn save_png(&self, path: &Path) -> Result<(), ::image::ImageError> {
        self.save_with_format(path, ::image::ImageFormat::Png)
    }
}

impl Savable for ::image::GrayImage {
    fn save_png(&self, path: &Path) -> Result<(), ::image::ImageError> {
        self.save_with_format(path, ::image::ImageFormat::Png)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::{DepthImage, Limits};
    use ::image::{Luma, Rgb, RgbImage};

    #[test]
    fn writes_one_png_per_step() {
        let rgb = RgbImage::from_fn(30, 20, |x, y| Rgb([x as u8 * 8, y as u8 * 8, 50]));
        let depth = DepthImage::from_fn(30, 20, |x, y| {
            Luma([if (x * y) % 5 == 0 { 0 } else { 800 + x as u16 }])
        });
        let crop = Crop::new(rgb, Some(depth), None, &Limits::default()).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let (paths, report) =
            write_intermediates(&crop, &PrepareOptions::default(), dir.path()).unwrap();
        assert_eq!(paths.len(), 13);
        assert!(report.steps.derive_mask);
        for p in &paths {
            let img = ::image::open(p).unwrap();
            assert!(img.width() > 0);
        }
    }
}
