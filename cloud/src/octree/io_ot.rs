//! OctoMap `.ot` files, as `AbstractOcTree::write` makes them: a text header
//! (`# Octomap OcTree file`, `id <type>`, `size <nodes>`, `res <m>`, `data`)
//! then the nodes in pre-order, each its payload (`OcTreeNode`: `f32`
//! log-odds; `ColorOcTreeNode`: log-odds, then `r g b` bytes) and one byte
//! with a bit per existing child. liboctomap's `AbstractOcTree::read` reads
//! them (tests/tests/octomap_ot.rs checks it with `tests/octomap/check_ot`).

use std::io::Write;
use std::path::Path;

use super::insert::OccupancyOctree;
use super::semantic_map::SemanticOctree;
use super::tree::{Octree, Payload};
use crate::{CloudError, CloudResult};

/// `ColorOcTreeNode`'s default colour, which it reads as "no colour set".
const NO_COLOR: [u8; 3] = [255, 255, 255];

/// A number as C++'s `ostream << double` prints it (`%g`, 6 significant digits).
pub fn format_g6(x: f64) -> String {
    if x == 0.0 || !x.is_finite() {
        return format!("{x}");
    }
    let sci = format!("{x:.5e}");
    let (mantissa, exp) = sci.split_once('e').unwrap_or((&sci, "0"));
    let exp: i32 = exp.parse().unwrap_or(0);
    let trim = |s: &str| -> String {
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s.to_string()
        }
    };
    if !(-4..6).contains(&exp) {
        let sign = if exp < 0 { '-' } else { '+' };
        format!("{}e{sign}{:02}", trim(mantissa), exp.abs())
    } else {
        trim(&format!("{x:.*}", (5 - exp) as usize))
    }
}

fn write_header(
    w: &mut impl Write,
    tree_type: &str,
    nodes: usize,
    res: f64,
) -> std::io::Result<()> {
    write!(
        w,
        "# Octomap OcTree file\n# (feel free to add / change comments, but leave the first \
         line as it is!)\n#\nid {tree_type}\nsize {nodes}\nres {}\ndata\n",
        format_g6(res)
    )
}

/// Header and pre-order node stream, `payload` writing each node's bytes.
fn write_tree<P: Payload>(
    w: &mut impl Write,
    tree: &Octree<P>,
    tree_type: &str,
    mut payload: impl FnMut(super::tree::NodeId, &P, &mut Vec<u8>),
) -> std::io::Result<()> {
    write_header(w, tree_type, tree.num_nodes(), tree.resolution_m())?;
    let mut buf = Vec::with_capacity(1 << 16);
    for (id, _) in tree.preorder() {
        payload(id, tree.payload(id), &mut buf);
        buf.push(tree.child_mask(id));
        if buf.len() >= 1 << 16 {
            w.write_all(&buf)?;
            buf.clear();
        }
    }
    w.write_all(&buf)
}

fn create(path: &Path) -> CloudResult<std::io::BufWriter<std::fs::File>> {
    std::fs::File::create(path)
        .map(std::io::BufWriter::new)
        .map_err(|e| CloudError::Internal(format!("{}: {e}", path.display())))
}

fn finish(path: &Path, r: std::io::Result<()>) -> CloudResult<()> {
    r.map_err(|e| CloudError::Internal(format!("writing {}: {e}", path.display())))
}

impl SemanticOctree {
    /// The map as an OctoMap `ColorOcTree` (`.ot`): occupancy log-odds and,
    /// for leaves with classes, the most probable class's colour (occupied
    /// leaves without: grey; free leaves: white, OctoMap's "unset"). Inner
    /// nodes get the average colour of their coloured children, as
    /// `ColorOcTree::updateInnerOccupancy` computes it.
    pub fn write_color_ot(&self, path: &Path) -> CloudResult<()> {
        let mut w = create(path)?;
        finish(
            path,
            self.write_color_ot_to(&mut w).and_then(|()| w.flush()),
        )
    }

    pub fn write_color_ot_to(&self, w: &mut impl Write) -> std::io::Result<()> {
        let tree = self.tree();
        let mut colors = vec![NO_COLOR; tree.slot_count()];
        if let Some(root) = tree.root() {
            self.inner_colors(root, &mut colors);
        }
        write_tree(w, tree, "ColorOcTree", |id, cell, buf| {
            buf.extend_from_slice(&cell.log_odds.to_le_bytes());
            buf.extend_from_slice(&colors[id.index()]);
        })
    }

    /// Post-order: leaf colours, then `getAverageChildColor` upwards.
    fn inner_colors(&self, id: super::tree::NodeId, colors: &mut [[u8; 3]]) -> [u8; 3] {
        let tree = self.tree();
        let color = if tree.has_children(id) {
            let (mut sum, mut n) = ([0u32; 3], 0u32);
            for i in 0..8 {
                if let Some(c) = tree.child(id, i) {
                    let cc = self.inner_colors(c, colors);
                    if cc != NO_COLOR {
                        for (s, v) in sum.iter_mut().zip(cc) {
                            *s += u32::from(v);
                        }
                        n += 1;
                    }
                }
            }
            if n == 0 {
                NO_COLOR
            } else {
                sum.map(|s| (s / n) as u8)
            }
        } else {
            let cell = tree.payload(id);
            if cell.has_classes() {
                self.palette().color(self.classes().argmax(cell.classes).0)
            } else if self.model().is_occupied(cell.log_odds) {
                super::palette::UNLABELLED
            } else {
                NO_COLOR
            }
        };
        colors[id.index()] = color;
        color
    }
}

impl OccupancyOctree {
    /// The map as an OctoMap `OcTree` (`.ot`), byte for byte what
    /// liboctomap's `OcTree::write` gives for the same tree.
    pub fn write_ot(&self, path: &Path) -> CloudResult<()> {
        let mut w = create(path)?;
        finish(path, self.write_ot_to(&mut w).and_then(|()| w.flush()))
    }

    pub fn write_ot_to(&self, w: &mut impl Write) -> std::io::Result<()> {
        write_tree(w, self.tree(), "OcTree", |_, cell, buf| {
            buf.extend_from_slice(&cell.log_odds.to_le_bytes());
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resolutions_print_as_cpp_streams_do() {
        assert_eq!(format_g6(0.05), "0.05");
        assert_eq!(format_g6(0.02), "0.02");
        assert_eq!(format_g6(0.1), "0.1");
        assert_eq!(format_g6(1.0), "1");
        assert_eq!(format_g6(0.123456789), "0.123457");
        assert_eq!(format_g6(0.00001), "1e-05");
        assert_eq!(format_g6(1234567.0), "1.23457e+06");
    }
}

#[cfg(test)]
mod color_tests {
    use super::super::scan::InsertConfig;
    use super::super::semantic_map::{test_scan, SemanticMapConfig};
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn color_ot_has_octomaps_layout() {
        let mut map = SemanticOctree::new(SemanticMapConfig::new(0.1, 8)).expect("map");
        map.insert_scan(&test_scan(8, Point3::origin()), &InsertConfig::default())
            .expect("insert");
        let mut bytes = Vec::new();
        map.write_color_ot_to(&mut bytes).expect("write");
        let header = format!(
            "# Octomap OcTree file\n# (feel free to add / change comments, but leave the first \
             line as it is!)\n#\nid ColorOcTree\nsize {}\nres 0.1\ndata\n",
            map.tree().num_nodes()
        );
        assert!(bytes.starts_with(header.as_bytes()));
        // Per node: f32 log-odds, r g b, children byte.
        assert_eq!(bytes.len() - header.len(), map.tree().num_nodes() * 8);
        let root = &bytes[header.len()..header.len() + 8];
        let root_value = f32::from_le_bytes([root[0], root[1], root[2], root[3]]);
        let root_id = map.tree().root().expect("root");
        assert_eq!(root_value, map.tree().payload(root_id).log_odds);
        assert_eq!(root[7], map.tree().child_mask(root_id));
        // The root's colour is an average of the classes' colours: not unset.
        assert_ne!([root[4], root[5], root[6]], NO_COLOR);
    }
}
