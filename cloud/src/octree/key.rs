//! Voxel keys: OctoMap's `OcTreeKey` (three `u16`, tree depth 16, key offset
//! 32768) and the coordinate ↔ key conversions of `OcTreeBaseImpl`
//! (`coordToKeyChecked`, `keyToCoord`), which [`super::Octree`] exposes as
//! `key_from_point` / `point_from_key`.

use std::collections::{HashMap, HashSet};
use std::hash::BuildHasherDefault;

use nalgebra::Point3;
use rustc_hash::FxHasher;

/// Levels below the root; a key component addresses 2^16 cells per axis.
pub const TREE_DEPTH: u8 = 16;
/// OctoMap's `tree_max_val`: key of the cell whose lower corner is coordinate 0.
pub const KEY_OFFSET: i32 = 32768;

/// A leaf cell's address: `floor(coordinate / resolution) + 32768` per axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default)]
pub struct VoxelKey(pub [u16; 3]);

/// Fast hashing for keys (OctoMap's `KeyHash` role).
pub type KeyHasher = BuildHasherDefault<FxHasher>;
pub type KeySet = HashSet<VoxelKey, KeyHasher>;
pub type KeyMap<V> = HashMap<VoxelKey, V, KeyHasher>;

/// Spreads the bits of `v` to every third bit of a u64 (21-bit magic numbers).
fn spread3(v: u16) -> u64 {
    let mut x = u64::from(v);
    x = (x | (x << 32)) & 0x001f_0000_0000_ffff;
    x = (x | (x << 16)) & 0x001f_0000_ff00_00ff;
    x = (x | (x << 8)) & 0x100f_00f0_0f00_f00f;
    x = (x | (x << 4)) & 0x10c3_0c30_c30c_30c3;
    x = (x | (x << 2)) & 0x1249_2492_4924_9249;
    x
}

fn compact3(m: u64) -> u16 {
    let mut x = m & 0x1249_2492_4924_9249;
    x = (x ^ (x >> 2)) & 0x10c3_0c30_c30c_30c3;
    x = (x ^ (x >> 4)) & 0x100f_00f0_0f00_f00f;
    x = (x ^ (x >> 8)) & 0x001f_0000_ff00_00ff;
    x = (x ^ (x >> 16)) & 0x001f_0000_0000_ffff;
    x = (x ^ (x >> 32)) & 0x001f_ffff;
    x as u16
}

impl VoxelKey {
    /// Morton (Z-order) code with x in the lowest bit of each triple, so that
    /// bits `3·l .. 3·l+3` are OctoMap's child index at level `l`: sorting by
    /// it visits leaves in the tree's depth-first child order.
    pub fn morton(self) -> u64 {
        let [x, y, z] = self.0;
        spread3(x) | (spread3(y) << 1) | (spread3(z) << 2)
    }

    pub fn from_morton(m: u64) -> Self {
        Self([compact3(m), compact3(m >> 1), compact3(m >> 2)])
    }

    /// OctoMap's `computeChildIdx(key, TREE_DEPTH - 1 - depth)`: which child of
    /// the node at `depth` (root = 0) holds this key.
    pub fn child_index(self, depth: u8) -> usize {
        let bit = TREE_DEPTH - 1 - depth;
        let [x, y, z] = self.0;
        (((x >> bit) & 1) | (((y >> bit) & 1) << 1) | (((z >> bit) & 1) << 2)) as usize
    }

    /// The key OctoMap gives the node at `depth` holding this key (its
    /// iterators' convention: the cell's centre key, `adjustKeyAtDepth`).
    pub fn at_depth(self, depth: u8) -> Self {
        if depth >= TREE_DEPTH {
            return self;
        }
        let level = TREE_DEPTH - depth;
        let adjust = |k: u16| -> u16 {
            let mask = (u32::from(u16::MAX) << level) as u16;
            (k & mask) | (1u16 << (level - 1))
        };
        Self(self.0.map(adjust))
    }
}

/// Coordinate ↔ key conversion at one resolution (the tree holds one).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyCoder {
    resolution_m: f64,
    /// OctoMap's `resolution_factor`, `1 / resolution`.
    inv_resolution: f64,
}

impl KeyCoder {
    /// `resolution_m` must be finite and > 0 (the tree checks it).
    pub fn new(resolution_m: f64) -> Self {
        Self {
            resolution_m,
            inv_resolution: 1.0 / resolution_m,
        }
    }

    pub fn resolution_m(&self) -> f64 {
        self.resolution_m
    }

    /// `coordToKeyChecked`: `floor(c / res) + 32768`, `None` outside the tree
    /// (and for NaN).
    #[inline]
    pub fn coord_to_key(&self, coordinate: f64) -> Option<u16> {
        let scaled = self.inv_resolution * coordinate;
        // floor(s) is in range iff s is; NaN fails both tests.
        if !(-32768.0..32768.0).contains(&scaled) {
            return None;
        }
        // `floor` without a libm call (x86-64's baseline has no rounding
        // instruction): truncate, then step down for negative fractions.
        let t = scaled as i32;
        let floor = if f64::from(t) > scaled { t - 1 } else { t };
        Some((floor + KEY_OFFSET) as u16)
    }

    #[inline]
    pub fn key_from_xyz(&self, x: f64, y: f64, z: f64) -> Option<VoxelKey> {
        Some(VoxelKey([
            self.coord_to_key(x)?,
            self.coord_to_key(y)?,
            self.coord_to_key(z)?,
        ]))
    }

    /// `coordToKeyChecked(point3d)`: OctoMap's points are `f32`, widened.
    #[inline]
    pub fn key_from_f32(&self, p: [f32; 3]) -> Option<VoxelKey> {
        self.key_from_xyz(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))
    }

    pub fn key_from_point(&self, p: &Point3<f64>) -> Option<VoxelKey> {
        self.key_from_xyz(p.x, p.y, p.z)
    }

    /// `keyToCoord(key)`: centre of the leaf cell.
    #[inline]
    pub fn coord_from_key(&self, key: u16) -> f64 {
        (f64::from(i32::from(key) - KEY_OFFSET) + 0.5) * self.resolution_m
    }

    /// Edge length of a node at `depth` (`getNodeSize`).
    pub fn node_size(&self, depth: u8) -> f64 {
        self.resolution_m * f64::from(1u32 << (TREE_DEPTH - depth.min(TREE_DEPTH)))
    }

    /// `keyToCoord(key, depth)`: centre of the node at `depth` holding `key`.
    pub fn coord_from_key_at_depth(&self, key: u16, depth: u8) -> f64 {
        match depth {
            0 => 0.0,
            d if d >= TREE_DEPTH => self.coord_from_key(key),
            d => {
                let cells = f64::from(1u32 << (TREE_DEPTH - d));
                (((f64::from(key) - f64::from(KEY_OFFSET)) / cells).floor() + 0.5)
                    * self.node_size(d)
            }
        }
    }

    pub fn point_from_key(&self, key: VoxelKey) -> Point3<f64> {
        let [x, y, z] = key.0;
        Point3::new(
            self.coord_from_key(x),
            self.coord_from_key(y),
            self.coord_from_key(z),
        )
    }

    pub fn point_from_key_at_depth(&self, key: VoxelKey, depth: u8) -> Point3<f64> {
        let [x, y, z] = key.0;
        Point3::new(
            self.coord_from_key_at_depth(x, depth),
            self.coord_from_key_at_depth(y, depth),
            self.coord_from_key_at_depth(z, depth),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Printed by liboctomap 1.9.7 (`OcTree(res).coordToKey(point3d(x, y, z))`,
    /// so from `f32` coordinates) in a one-off C++ program.
    const OCTOMAP_KEYS: [(f64, [f32; 3], [u16; 3]); 10] = [
        (0.05, [0.0, 0.0, 0.0], [32768, 32768, 32768]),
        (0.05, [0.049, 0.05, -0.001], [32768, 32769, 32767]),
        (0.05, [-0.05, -0.050_000_1, 1.234], [32766, 32766, 32792]),
        (0.05, [-3.21, 2.5, -7.77], [32703, 32818, 32612]),
        (0.05, [100.0, -100.0, 0.025], [34768, 30768, 32768]),
        (0.02, [0.0, 0.0, 0.0], [32768, 32768, 32768]),
        (0.02, [0.049, 0.05, -0.001], [32770, 32770, 32767]),
        (0.02, [-0.05, -0.050_000_1, 1.234], [32765, 32765, 32829]),
        (0.02, [-3.21, 2.5, -7.77], [32607, 32893, 32379]),
        (0.02, [100.0, -100.0, 0.025], [37768, 27768, 32769]),
    ];

    #[test]
    fn keys_are_octomaps() {
        for (res, p, want) in OCTOMAP_KEYS {
            let coder = KeyCoder::new(res);
            assert_eq!(
                coder.key_from_f32(p),
                Some(VoxelKey(want)),
                "{p:?} at {res}"
            );
        }
    }

    #[test]
    fn keys_and_coordinates_round_trip_including_negatives() {
        let coder = KeyCoder::new(0.05);
        for k in [0u16, 1, 32767, 32768, 32769, 65534, 65535] {
            let c = coder.coord_from_key(k);
            assert_eq!(coder.coord_to_key(c), Some(k), "key {k} centre {c}");
        }
        // floor, not truncation, for negatives: (-0.01) is in cell -1.
        assert_eq!(coder.coord_to_key(-0.01), Some(32767));
        assert_eq!(coder.coord_to_key(-0.05), Some(32767));
        assert_eq!(coder.coord_to_key(-0.050_001), Some(32766));
        assert_eq!(coder.coord_to_key(0.0), Some(32768));
        assert_eq!(coder.coord_to_key(-1e-300), Some(32767));
        for x in [-7.77f64, -0.26, -0.025, 0.0, 0.024, 3.3, 1000.0] {
            let k = coder.coord_to_key(x).expect("in range");
            let c = coder.coord_from_key(k);
            assert!((c - x).abs() <= 0.025 + 1e-9, "{x} -> {k} -> {c}");
        }
        // The tree spans ±32768 cells.
        assert_eq!(coder.coord_to_key(32768.0 * 0.05), None);
        assert_eq!(coder.coord_to_key(-32768.0 * 0.05), Some(0));
        assert_eq!(coder.coord_to_key(-32768.0 * 0.05 - 0.001), None);
        assert_eq!(coder.coord_to_key(f64::NAN), None);
        let p = Point3::new(-1.23, 4.56, -0.001);
        let back = coder.point_from_key(coder.key_from_point(&p).expect("in range"));
        assert!((back - p).abs().max() <= 0.025);
    }

    #[test]
    fn morton_codes_order_children_as_the_tree_does() {
        let k = VoxelKey([0b1010_1100_0011_0101, 0xffff, 0x1234]);
        assert_eq!(VoxelKey::from_morton(k.morton()), k);
        for depth in 0..TREE_DEPTH {
            let shift = 3 * u32::from(TREE_DEPTH - 1 - depth);
            assert_eq!(((k.morton() >> shift) & 7) as usize, k.child_index(depth));
        }
        assert!(VoxelKey([1, 0, 0]).morton() < VoxelKey([0, 1, 0]).morton());
        assert!(VoxelKey([1, 1, 0]).morton() < VoxelKey([0, 0, 1]).morton());
    }

    #[test]
    fn node_centres_at_depth_are_octomaps() {
        let coder = KeyCoder::new(0.1);
        let k = VoxelKey([32768 + 5, 32768 - 3, 32768]);
        // Depth 15: pairs of cells; (5 >> 1) = 2 → centre (2 + 0.5) · 0.2.
        let at = k.at_depth(15);
        assert_eq!(at.0[0], 32768 + 5);
        assert!((coder.coord_from_key_at_depth(k.0[0], 15) - 0.5).abs() < 1e-12);
        assert!((coder.coord_from_key_at_depth(k.0[1], 15) + 0.3).abs() < 1e-12);
        assert!((coder.point_from_key_at_depth(at, 15).x - 0.5).abs() < 1e-12);
        assert_eq!(coder.coord_from_key_at_depth(k.0[0], 0), 0.0);
        assert!((coder.node_size(14) - 0.4).abs() < 1e-12);
        assert_eq!(k.at_depth(16), k);
    }
}
