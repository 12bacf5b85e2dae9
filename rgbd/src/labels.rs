//! The labelled-dump format, shared by what writes labelled dumps (the simulator,
//! pseudo-labelling) and what reads them (segmentation training and scoring): a TUM
//! dump plus `label.txt` / `label/*.png` (a class id per pixel, [`UNLABELLED`] for
//! none) and a class table, `classes.txt`: one line per id, `<id> <name> <r> <g> <b>`.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{DynamicImage, GrayImage};

use crate::tum::{read_index, IndexEntry};
use crate::{RgbdError, RgbdResult};

/// Label value of a pixel with no class (no surface, or deliberately unlabelled).
pub const UNLABELLED: u8 = 255;

/// One row of the class table: id, name, display colour.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ClassInfo {
    pub id: u8,
    pub name: String,
    pub rgb: [u8; 3],
}

/// Reads `classes.txt`: ids must be 0, 1, 2, ... in order; `#` starts a comment line.
pub fn read_classes(path: &Path) -> RgbdResult<Vec<ClassInfo>> {
    let text = std::fs::read_to_string(path).map_err(|e| RgbdError::io(path, e))?;
    let mut classes: Vec<ClassInfo> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let err = |why: String| RgbdError::Parse {
            path: path.to_path_buf(),
            line: i + 1,
            why,
        };
        let fields: Vec<&str> = line.split_whitespace().collect();
        let [id, name, r, g, b] = fields[..] else {
            return Err(err(format!(
                "expected `id name r g b`, found {} fields",
                fields.len()
            )));
        };
        let byte = |t: &str| t.parse::<u8>().map_err(|_| err(format!("bad value `{t}`")));
        let id = byte(id)?;
        if usize::from(id) != classes.len() || id == UNLABELLED {
            return Err(err(format!(
                "expected class id {}, found {id}",
                classes.len()
            )));
        }
        classes.push(ClassInfo {
            id,
            name: name.to_string(),
            rgb: [byte(r)?, byte(g)?, byte(b)?],
        });
    }
    Ok(classes)
}

/// A per-pixel class id image.
pub type LabelImage = GrayImage;

pub const LABEL_LIST: &str = "label.txt";
pub const LABEL_DIR: &str = "label";

pub fn write_label_png(path: &Path, labels: &LabelImage) -> RgbdResult<()> {
    let file = File::create(path).map_err(|e| RgbdError::io(path, e))?;
    let encoder = PngEncoder::new_with_quality(
        BufWriter::new(file),
        CompressionType::Fast,
        FilterType::Adaptive,
    );
    labels
        .write_with_encoder(encoder)
        .map_err(|e| RgbdError::Image {
            path: path.to_path_buf(),
            why: e.to_string(),
        })
}

/// Reads a label PNG; anything but 8-bit greyscale is an error.
pub fn read_label_png(path: &Path) -> RgbdResult<LabelImage> {
    let bytes = std::fs::read(path).map_err(|e| RgbdError::io(path, e))?;
    let img = image::load_from_memory(&bytes).map_err(|e| RgbdError::Image {
        path: path.to_path_buf(),
        why: format!("label image: {e}"),
    })?;
    match img {
        DynamicImage::ImageLuma8(g) => Ok(g),
        other => Err(RgbdError::Image {
            path: path.to_path_buf(),
            why: format!(
                "expected an 8-bit greyscale label PNG, found {:?}",
                other.color()
            ),
        }),
    }
}

/// Reads `DIR/label.txt`.
pub fn read_label_index(dump_dir: &Path) -> RgbdResult<Vec<IndexEntry>> {
    read_index(&dump_dir.join(LABEL_LIST))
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
    fn bad_class_lines_name_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("classes.txt");
        for text in ["0 floor 1 2\n", "# c\n1 wall 1 2 3\n", "0 floor 1 2 300\n"] {
            std::fs::write(&p, text).unwrap();
            let msg = read_classes(&p).unwrap_err().to_string();
            assert!(msg.contains("classes.txt:"), "{msg}");
        }
        std::fs::write(&p, "# c\n0 floor 1 2 3\n1 wall 4 5 6\n").unwrap();
        let read = read_classes(&p).unwrap();
        assert_eq!(read[1].name, "wall");
        assert_eq!(read[1].rgb, [4, 5, 6]);
    }
}
