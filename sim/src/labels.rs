//! Label images: 8-bit grey PNGs whose pixel is a class id ([`UNLABELLED`] = none),
//! listed in `label.txt` with the same `timestamp path` lines as `rgb.txt`.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{DynamicImage, GrayImage};
use semlink_rgbd::tum::{read_index, IndexEntry};

use crate::classes::{SimClass, UNLABELLED};
use crate::{SimError, SimResult};

/// A per-pixel class id image.
pub type LabelImage = GrayImage;

pub const LABEL_LIST: &str = "label.txt";
pub const LABEL_DIR: &str = "label";

pub fn write_label_png(path: &Path, labels: &LabelImage) -> SimResult<()> {
    let file = File::create(path).map_err(|e| SimError::io(path, e))?;
    let encoder = PngEncoder::new_with_quality(
        BufWriter::new(file),
        CompressionType::Fast,
        FilterType::Adaptive,
    );
    labels
        .write_with_encoder(encoder)
        .map_err(|e| SimError::Image {
            path: path.to_path_buf(),
            why: e.to_string(),
        })
}

/// Reads a label PNG; anything but 8-bit greyscale is an error.
pub fn read_label_png(path: &Path) -> SimResult<LabelImage> {
    let bytes = std::fs::read(path).map_err(|e| SimError::io(path, e))?;
    let img = image::load_from_memory(&bytes).map_err(|e| SimError::Image {
        path: path.to_path_buf(),
        why: format!("cannot decode label image: {e}"),
    })?;
    match img {
        DynamicImage::ImageLuma8(g) => Ok(g),
        other => Err(SimError::Image {
            path: path.to_path_buf(),
            why: format!(
                "expected an 8-bit greyscale label PNG, found {:?}",
                other.color()
            ),
        }),
    }
}

/// Reads `DIR/label.txt`.
pub fn read_label_index(dump_dir: &Path) -> SimResult<Vec<IndexEntry>> {
    Ok(read_index(&dump_dir.join(LABEL_LIST))?)
}

/// Pixels per class id in `SimClass` order, plus the unlabelled count last.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ClassCounts {
    pub per_class: [u64; SimClass::COUNT],
    pub unlabelled: u64,
}

impl ClassCounts {
    pub fn of(labels: &[u8]) -> Self {
        let mut hist = [0u64; 256];
        for &l in labels {
            hist[usize::from(l)] += 1;
        }
        let mut c = Self::default();
        c.per_class.copy_from_slice(&hist[..SimClass::COUNT]);
        c.unlabelled = hist[SimClass::COUNT..].iter().sum();
        debug_assert!(hist[usize::from(UNLABELLED)] <= c.unlabelled);
        c
    }

    pub fn add(&mut self, other: &Self) {
        for (a, b) in self.per_class.iter_mut().zip(&other.per_class) {
            *a += b;
        }
        self.unlabelled += other.unlabelled;
    }

    pub fn total(&self) -> u64 {
        self.per_class.iter().sum::<u64>() + self.unlabelled
    }

    /// Share of all pixels per class, in `SimClass::ALL` order.
    pub fn shares(&self) -> Vec<(SimClass, f64)> {
        let total = self.total().max(1) as f64;
        SimClass::ALL
            .iter()
            .zip(&self.per_class)
            .map(|(c, &n)| (*c, n as f64 / total))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn label_png_round_trips_and_rejects_other_formats() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("l.png");
        let img = LabelImage::from_fn(5, 3, |x, y| image::Luma([((x + y) % 7) as u8]));
        write_label_png(&p, &img).unwrap();
        assert_eq!(read_label_png(&p).unwrap(), img);

        let rgb = image::RgbImage::new(2, 2);
        rgb.save(&p).unwrap();
        let msg = read_label_png(&p).unwrap_err().to_string();
        assert!(
            msg.contains("l.png") && msg.contains("8-bit greyscale"),
            "{msg}"
        );
    }

    #[test]
    fn counts_split_classes_and_unlabelled() {
        let c = ClassCounts::of(&[0, 0, 1, 6, 255, 200]);
        assert_eq!(c.per_class, [2, 1, 0, 0, 0, 0, 1]);
        assert_eq!(c.unlabelled, 2);
        assert_eq!(c.total(), 6);
    }
}
