//! The `timestamp filename` list files and `groundtruth.txt`.

use std::path::{Path, PathBuf};

use crate::stamp::parse_seconds_ns;
use crate::{RgbdError, RgbdResult};

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IndexEntry {
    pub stamp_ns: u64,
    /// Relative to the dump directory, as written in the list file.
    pub file: PathBuf,
}

/// A ground-truth pose: camera-to-world translation and unit quaternion (x y z w).
#[derive(Debug, Clone, PartialEq)]
pub struct PoseStamped {
    pub stamp_ns: u64,
    pub translation: [f64; 3],
    pub quaternion_xyzw: [f64; 4],
}

/// Reads `rgb.txt` / `depth.txt`: comments start with `#`; timestamps must increase.
pub fn read_index(path: &Path) -> RgbdResult<Vec<IndexEntry>> {
    let text = std::fs::read_to_string(path).map_err(|e| RgbdError::io(path, e))?;
    let mut entries: Vec<IndexEntry> = Vec::new();
    for (line_no, fields) in data_lines(&text) {
        let parse_err = |why: String| RgbdError::Parse {
            path: path.to_path_buf(),
            line: line_no,
            why,
        };
        let [stamp, file] = fields[..] else {
            return Err(parse_err(format!(
                "expected `timestamp filename`, found {} fields",
                fields.len()
            )));
        };
        let stamp_ns =
            parse_seconds_ns(stamp).ok_or_else(|| parse_err(format!("bad timestamp `{stamp}`")))?;
        if let Some(prev) = entries.last() {
            if stamp_ns <= prev.stamp_ns {
                return Err(parse_err(format!(
                    "timestamps must increase: `{stamp}` follows {}",
                    crate::stamp::format_seconds(prev.stamp_ns)
                )));
            }
        }
        let file = PathBuf::from(file);
        if file.is_absolute() || file.components().any(|c| c.as_os_str() == "..") {
            return Err(parse_err(format!(
                "file `{}` must be relative and stay inside the dump",
                file.display()
            )));
        }
        entries.push(IndexEntry { stamp_ns, file });
    }
    Ok(entries)
}

/// Reads `groundtruth.txt`: `timestamp tx ty tz qx qy qz qw`.
pub fn read_groundtruth(path: &Path) -> RgbdResult<Vec<PoseStamped>> {
    let text = std::fs::read_to_string(path).map_err(|e| RgbdError::io(path, e))?;
    let mut poses = Vec::new();
    for (line_no, fields) in data_lines(&text) {
        let parse_err = |why: String| RgbdError::Parse {
            path: path.to_path_buf(),
            line: line_no,
            why,
        };
        if fields.len() != 8 {
            return Err(parse_err(format!(
                "expected `timestamp tx ty tz qx qy qz qw`, found {} fields",
                fields.len()
            )));
        }
        let stamp_ns = parse_seconds_ns(fields[0])
            .ok_or_else(|| parse_err(format!("bad timestamp `{}`", fields[0])))?;
        let mut v = [0.0f64; 7];
        for (slot, text) in v.iter_mut().zip(&fields[1..]) {
            *slot = text
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| parse_err(format!("bad number `{text}`")))?;
        }
        poses.push(PoseStamped {
            stamp_ns,
            translation: [v[0], v[1], v[2]],
            quaternion_xyzw: [v[3], v[4], v[5], v[6]],
        });
    }
    Ok(poses)
}

/// Non-comment, non-blank lines with their 1-based numbers, split on whitespace.
fn data_lines(text: &str) -> impl Iterator<Item = (usize, Vec<&str>)> {
    text.lines().enumerate().filter_map(|(i, line)| {
        let line = line.trim();
        (!line.is_empty() && !line.starts_with('#'))
            .then(|| (i + 1, line.split_whitespace().collect()))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(text: &str) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rgb.txt");
        std::fs::write(&path, text).unwrap();
        (dir, path)
    }

    #[test]
    fn reads_entries_and_skips_comments() {
        let (_d, p) =
            write("# color images\n# timestamp filename\n1.5 rgb/1.5.png\n\n2.0 rgb/2.0.png\n");
        let e = read_index(&p).unwrap();
        assert_eq!(e.len(), 2);
        assert_eq!(e[0].stamp_ns, 1_500_000_000);
        assert_eq!(e[1].file, PathBuf::from("rgb/2.0.png"));
    }

    #[test]
    fn non_monotonic_names_file_and_line() {
        let (_d, p) = write("# x\n2.0 rgb/a.png\n1.0 rgb/b.png\n");
        let msg = read_index(&p).unwrap_err().to_string();
        assert!(msg.contains("rgb.txt:3"), "{msg}");
        assert!(msg.contains("must increase"), "{msg}");
    }

    #[test]
    fn malformed_lines_are_errors() {
        for text in [
            "1.0\n",
            "x rgb/a.png\n",
            "1.0 /etc/passwd\n",
            "1.0 ../a.png\n",
        ] {
            let (_d, p) = write(text);
            assert!(
                matches!(read_index(&p), Err(RgbdError::Parse { line: 1, .. })),
                "{text}"
            );
        }
    }

    #[test]
    fn groundtruth_parses() {
        let (_d, p) =
            write("# gt\n1305031228.5331 1.2933 0.6479 1.5589 0.6614 0.6499 -0.2930 -0.2330\n");
        let g = read_groundtruth(&p).unwrap();
        assert_eq!(g[0].stamp_ns, 1_305_031_228_533_100_000);
        assert_eq!(g[0].quaternion_xyzw[3], -0.2330);
    }
}
