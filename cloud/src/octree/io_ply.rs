//! The map as a coloured point cloud: binary little-endian PLY, one vertex
//! per occupied leaf centre with its class colour, class (`label`, -1 when
//! unlabelled) and the class's posterior (`confidence`). MeshLab,
//! CloudCompare, Open3D and `plyfile` read it.

use std::io::{BufRead, Write};
use std::path::Path;

use super::semantic_map::SemanticOctree;
use crate::{CloudError, CloudResult};

/// The header's element and properties, as parsed by [`read_ply_header`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlyHeader {
    pub format: String,
    pub vertices: usize,
    /// `(type, name)` of the vertex properties, in order.
    pub properties: Vec<(String, String)>,
}

impl SemanticOctree {
    /// Writes the occupied leaves; returns how many.
    pub fn write_ply(&self, path: &Path) -> CloudResult<usize> {
        let io = |e: std::io::Error| CloudError::Internal(format!("{}: {e}", path.display()));
        let mut w = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
        let n = self.write_ply_to(&mut w).map_err(io)?;
        w.flush().map_err(io)?;
        Ok(n)
    }

    pub fn write_ply_to(&self, w: &mut impl Write) -> std::io::Result<usize> {
        let voxels: Vec<_> = self.occupied_leaves().collect();
        write!(
            w,
            "ply\nformat binary_little_endian 1.0\ncomment semlink semantic octree, \
             resolution {} m, {} classes\nelement vertex {}\nproperty float x\nproperty float y\n\
             property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n\
             property int label\nproperty float confidence\nend_header\n",
            self.resolution_m(),
            self.n_classes(),
            voxels.len()
        )?;
        let mut buf = Vec::with_capacity(voxels.len() * 23);
        for v in &voxels {
            for c in [v.center.x, v.center.y, v.center.z] {
                buf.extend_from_slice(&(c as f32).to_le_bytes());
            }
            buf.extend_from_slice(&v.color.unwrap_or(super::palette::UNLABELLED));
            let (label, conf) = v.class.map_or((-1i32, 0.0f32), |(c, p)| (i32::from(c), p));
            buf.extend_from_slice(&label.to_le_bytes());
            buf.extend_from_slice(&conf.to_le_bytes());
        }
        w.write_all(&buf)?;
        Ok(voxels.len())
    }
}

/// Parses a PLY header up to `end_header` (the vertex element's properties).
pub fn read_ply_header(r: &mut impl BufRead) -> CloudResult<PlyHeader> {
    let bad = |why: &str| CloudError::Internal(format!("PLY header: {why}"));
    let mut line = String::new();
    let mut next = |line: &mut String| -> CloudResult<bool> {
        line.clear();
        let n = r.read_line(line).map_err(|e| bad(&e.to_string()))?;
        Ok(n > 0)
    };
    if !next(&mut line)? || line.trim_end() != "ply" {
        return Err(bad("first line is not `ply`"));
    }
    let (mut format, mut vertices, mut properties) = (None, None, Vec::new());
    let mut in_vertex = false;
    while next(&mut line)? {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["end_header"] => {
                return Ok(PlyHeader {
                    format: format.ok_or_else(|| bad("no format line"))?,
                    vertices: vertices.ok_or_else(|| bad("no vertex element"))?,
                    properties,
                })
            }
            ["format", f, "1.0"] => format = Some(f.to_string()),
            ["comment", ..] | [] => {}
            ["element", "vertex", n] => {
                vertices = Some(n.parse().map_err(|_| bad("vertex count"))?);
                in_vertex = true;
            }
            ["element", ..] => in_vertex = false,
            ["property", ty, name] if in_vertex => {
                properties.push((ty.to_string(), name.to_string()))
            }
            ["property", ..] => {}
            _ => return Err(bad(&format!("unexpected line {line:?}"))),
        }
    }
    Err(bad("no end_header"))
}

#[cfg(test)]
mod tests {
    use super::super::scan::InsertConfig;
    use super::super::semantic_map::{test_scan, SemanticMapConfig};
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn writes_a_standard_binary_ply() {
        let mut map = SemanticOctree::new(SemanticMapConfig::new(0.05, 8)).expect("map");
        map.insert_scan(&test_scan(8, Point3::origin()), &InsertConfig::default())
            .expect("insert");
        let mut bytes = Vec::new();
        let n = map.write_ply_to(&mut bytes).expect("write");
        assert_eq!(n, map.occupied_leaves().count());
        let mut r = std::io::Cursor::new(&bytes);
        let header = read_ply_header(&mut r).expect("header");
        assert_eq!(header.format, "binary_little_endian");
        assert_eq!(header.vertices, n);
        let props: Vec<(&str, &str)> = header
            .properties
            .iter()
            .map(|(t, p)| (t.as_str(), p.as_str()))
            .collect();
        assert_eq!(
            props,
            [
                ("float", "x"),
                ("float", "y"),
                ("float", "z"),
                ("uchar", "red"),
                ("uchar", "green"),
                ("uchar", "blue"),
                ("int", "label"),
                ("float", "confidence")
            ]
        );
        let body = &bytes[r.position() as usize..];
        assert_eq!(body.len(), n * 23);
        // The first vertex: a labelled occupied cell of the map.
        let f = |o: usize| f32::from_le_bytes([body[o], body[o + 1], body[o + 2], body[o + 3]]);
        let v = map
            .query(&Point3::new(
                f64::from(f(0)),
                f64::from(f(4)),
                f64::from(f(8)),
            ))
            .expect("cell");
        let label = i32::from_le_bytes([body[15], body[16], body[17], body[18]]);
        assert_eq!(v.class.map(|c| i32::from(c.0)), Some(label));
        assert_eq!(v.color, Some([body[12], body[13], body[14]]));
        assert!(read_ply_header(&mut std::io::Cursor::new(b"plx\n")).is_err());
    }
}
