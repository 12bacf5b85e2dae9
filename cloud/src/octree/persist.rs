//! Saving and loading a semantic map in semlink's own format, to resume it.
//!
//! Little-endian: magic `SEMLMAP\0`, version `u32` (1), resolution `f64`,
//! class count `u32`, the occupancy model (`prob_hit prob_miss clamp_min
//! clamp_max occupancy_threshold`, `f64` each), the fusion floors (`f32` ×2),
//! the palette (`u32` count, `r g b` each), node count `u64`, distribution
//! count `u64`, then the nodes in pre-order like OctoMap's `.ot`: log-odds
//! `f32`, a flags byte (bit 0: a class distribution follows, `n_classes`
//! `f32`), a byte with a bit per existing child.

use std::io::{Read, Write};
use std::path::Path;

use super::key::TREE_DEPTH;
use super::occupancy::OccupancyParams;
use super::palette::Palette;
use super::semantic::{ClassDistributions, FusionConfig, SemanticCell, NO_CLASSES};
use super::semantic_map::{SemanticMapConfig, SemanticOctree};
use super::tree::{NodeId, Octree};
use crate::{CloudError, CloudResult};

const MAGIC: &[u8; 8] = b"SEMLMAP\0";
const VERSION: u32 = 1;

impl SemanticOctree {
    pub fn save(&self, path: &Path) -> CloudResult<()> {
        let io = |e: std::io::Error| CloudError::Internal(format!("{}: {e}", path.display()));
        let mut w = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
        self.save_to(&mut w).map_err(io)?;
        w.flush().map_err(io)
    }

    pub fn save_to(&self, w: &mut impl Write) -> std::io::Result<()> {
        let cfg = self.config();
        let mut b = Vec::with_capacity(1 << 16);
        b.extend_from_slice(MAGIC);
        b.extend_from_slice(&VERSION.to_le_bytes());
        b.extend_from_slice(&cfg.resolution_m.to_le_bytes());
        b.extend_from_slice(&(cfg.n_classes as u32).to_le_bytes());
        let o = cfg.occupancy;
        for v in [
            o.prob_hit,
            o.prob_miss,
            o.clamp_min,
            o.clamp_max,
            o.occupancy_threshold,
        ] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b.extend_from_slice(&cfg.fusion.likelihood_floor.to_le_bytes());
        b.extend_from_slice(&cfg.fusion.posterior_floor.to_le_bytes());
        let palette = self.palette().colors();
        b.extend_from_slice(&(palette.len() as u32).to_le_bytes());
        for c in palette {
            b.extend_from_slice(c);
        }
        let tree = self.tree();
        let with_classes = tree.leaves().filter(|l| l.payload.has_classes()).count();
        b.extend_from_slice(&(tree.num_nodes() as u64).to_le_bytes());
        b.extend_from_slice(&(with_classes as u64).to_le_bytes());
        for (id, _) in tree.preorder() {
            let cell = tree.payload(id);
            b.extend_from_slice(&cell.log_odds.to_le_bytes());
            b.push(u8::from(cell.has_classes()));
            if cell.has_classes() {
                for p in self.classes().get(cell.classes) {
                    b.extend_from_slice(&p.to_le_bytes());
                }
            }
            b.push(tree.child_mask(id));
            if b.len() >= 1 << 16 {
                w.write_all(&b)?;
                b.clear();
            }
        }
        w.write_all(&b)
    }

    pub fn load(path: &Path) -> CloudResult<Self> {
        let bytes = std::fs::read(path)
            .map_err(|e| CloudError::Internal(format!("{}: {e}", path.display())))?;
        Self::load_from(&mut bytes.as_slice())
            .map_err(|e| CloudError::Internal(format!("{}: {e}", path.display())))
    }

    pub fn load_from(r: &mut impl Read) -> CloudResult<Self> {
        let mut rd = Reader(r);
        if &rd.array::<8>()? != MAGIC {
            return Err(bad("not a semlink map (magic)"));
        }
        let version = rd.u32()?;
        if version != VERSION {
            return Err(bad(&format!(
                "format version {version}, this build reads {VERSION}"
            )));
        }
        let resolution_m = rd.f64()?;
        let n_classes = rd.u32()? as usize;
        let occupancy = OccupancyParams {
            prob_hit: rd.f64()?,
            prob_miss: rd.f64()?,
            clamp_min: rd.f64()?,
            clamp_max: rd.f64()?,
            occupancy_threshold: rd.f64()?,
        };
        let fusion = FusionConfig {
            likelihood_floor: rd.f32()?,
            posterior_floor: rd.f32()?,
        };
        let n_colors = rd.u32()? as usize;
        if n_colors > 1 << 20 {
            return Err(bad("palette too large"));
        }
        let palette = (0..n_colors)
            .map(|_| rd.array::<3>())
            .collect::<CloudResult<Vec<_>>>()?;
        let nodes = rd.u64()?;
        let distributions = rd.u64()?;
        let mut tree = Octree::new(resolution_m)?;
        let mut classes = ClassDistributions::new(n_classes);
        let mut probs = vec![0.0f32; n_classes];
        if nodes > 0 {
            let (cell, mask) = read_node(&mut rd, &mut classes, &mut probs)?;
            let root = tree.set_root(cell)?;
            let mut stack: Vec<(NodeId, u8, u8)> = vec![(root, 0, mask)];
            while let Some(top) = stack.last_mut() {
                if top.2 == 0 {
                    stack.pop();
                    continue;
                }
                let i = top.2.trailing_zeros() as usize;
                top.2 &= !(1 << i);
                let (parent, depth) = (top.0, top.1);
                if depth >= TREE_DEPTH {
                    return Err(bad("children below the tree's depth"));
                }
                let (cell, mask) = read_node(&mut rd, &mut classes, &mut probs)?;
                let child = tree.add_child(parent, i, cell)?;
                stack.push((child, depth + 1, mask));
            }
        }
        if tree.num_nodes() as u64 != nodes || classes.len() as u64 != distributions {
            return Err(bad(&format!(
                "{} nodes and {} distributions read, header says {nodes} and {distributions}",
                tree.num_nodes(),
                classes.len()
            )));
        }
        if rd.0.read(&mut [0u8]).map_err(|e| bad(&e.to_string()))? != 0 {
            return Err(bad("data after the last node"));
        }
        let cfg = SemanticMapConfig {
            resolution_m,
            n_classes,
            occupancy,
            fusion,
            palette: Some(Palette::new(palette)),
        };
        SemanticOctree::from_parts(cfg, Some(tree), Some(classes))
    }
}

fn bad(why: &str) -> CloudError {
    CloudError::Internal(format!("malformed semlink map: {why}"))
}

fn read_node(
    rd: &mut Reader<'_, impl Read>,
    classes: &mut ClassDistributions,
    probs: &mut [f32],
) -> CloudResult<(SemanticCell, u8)> {
    let log_odds = rd.f32()?;
    let flags = rd.array::<1>()?[0];
    let mut cell = SemanticCell {
        log_odds,
        classes: NO_CLASSES,
    };
    match flags {
        0 => {}
        1 => {
            for p in probs.iter_mut() {
                *p = rd.f32()?;
            }
            cell.classes = classes.push(probs)?;
        }
        f => return Err(bad(&format!("node flags {f:#x}"))),
    }
    let mask = rd.array::<1>()?[0];
    Ok((cell, mask))
}

struct Reader<'a, R>(&'a mut R);

impl<R: Read> Reader<'_, R> {
    fn array<const N: usize>(&mut self) -> CloudResult<[u8; N]> {
        let mut b = [0u8; N];
        self.0
            .read_exact(&mut b)
            .map_err(|_| bad("file ends early"))?;
        Ok(b)
    }
    fn u32(&mut self) -> CloudResult<u32> {
        self.array().map(u32::from_le_bytes)
    }
    fn u64(&mut self) -> CloudResult<u64> {
        self.array().map(u64::from_le_bytes)
    }
    fn f32(&mut self) -> CloudResult<f32> {
        self.array().map(f32::from_le_bytes)
    }
    fn f64(&mut self) -> CloudResult<f64> {
        self.array().map(f64::from_le_bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::super::scan::InsertConfig;
    use super::super::semantic_map::test_scan;
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn load_of_save_is_the_same_map() {
        let mut map = SemanticOctree::new(SemanticMapConfig::new(0.05, 6)).expect("map");
        for k in 0..2 {
            map.insert_scan(
                &test_scan(6, Point3::new(0.0, 0.1 * f64::from(k), 0.0)),
                &InsertConfig::default(),
            )
            .expect("insert");
        }
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("map.slmap");
        map.save(&path).expect("save");
        let back = SemanticOctree::load(&path).expect("load");
        assert!(back == map);
        assert_eq!(back.tree().num_nodes(), map.tree().num_nodes());
        let p = Point3::new(0.01, 0.0, 2.51);
        assert_eq!(back.query(&p), map.query(&p));
        // A different map is not equal.
        let mut other = back;
        other
            .insert_points_occupancy_only(
                Point3::origin(),
                &[Point3::new(0.3, 0.3, 0.3)],
                &InsertConfig::default(),
            )
            .expect("insert");
        assert!(other != map);
        // An empty map too.
        let empty = SemanticOctree::new(SemanticMapConfig::new(0.1, 3)).expect("map");
        let mut bytes = Vec::new();
        empty.save_to(&mut bytes).expect("save");
        assert!(SemanticOctree::load_from(&mut bytes.as_slice()).expect("load") == empty);
    }

    #[test]
    fn damaged_files_are_refused() {
        let mut map = SemanticOctree::new(SemanticMapConfig::new(0.1, 8)).expect("map");
        map.insert_scan(&test_scan(8, Point3::origin()), &InsertConfig::default())
            .expect("insert");
        let mut bytes = Vec::new();
        map.save_to(&mut bytes).expect("save");
        let truncated = &bytes[..bytes.len() - 3];
        assert!(SemanticOctree::load_from(&mut &truncated[..]).is_err());
        let mut longer = bytes.clone();
        longer.push(0);
        assert!(SemanticOctree::load_from(&mut longer.as_slice()).is_err());
        let mut magic = bytes.clone();
        magic[0] = b'X';
        assert!(SemanticOctree::load_from(&mut magic.as_slice()).is_err());
        let mut version = bytes;
        version[8] = 9;
        let err = SemanticOctree::load_from(&mut version.as_slice()).expect_err("version");
        assert!(err.to_string().contains("version 9"), "{err}");
    }
}
