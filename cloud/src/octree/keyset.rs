//! Scan-local key sets (OctoMap's `KeySet` role in `computeUpdate`): a bitset
//! over the scan's key bounding box, where a lookup is an index and a bit,
//! with a hash set for keys outside the box or when the box is too large.

use super::key::{KeySet, VoxelKey};

/// Bounding box of keys, inclusive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KeyBox {
    pub min: [u16; 3],
    pub max: [u16; 3],
}

impl KeyBox {
    pub fn around(k: VoxelKey) -> Self {
        Self { min: k.0, max: k.0 }
    }

    #[inline]
    pub fn include(&mut self, k: VoxelKey) {
        for i in 0..3 {
            self.min[i] = self.min[i].min(k.0[i]);
            self.max[i] = self.max[i].max(k.0[i]);
        }
    }

    /// Grown by `cells` on every side (within the key range).
    pub fn grown(self, cells: u16) -> Self {
        Self {
            min: self.min.map(|v| v.saturating_sub(cells)),
            max: self.max.map(|v| v.saturating_add(cells)),
        }
    }

    pub fn dims(&self) -> [u64; 3] {
        [0, 1, 2].map(|i| u64::from(self.max[i] - self.min[i]) + 1)
    }

    pub fn cells(&self) -> u64 {
        self.dims().iter().product()
    }
}

/// Boxes above this many cells (32 MiB of bits) use the hash set only (and
/// cell indices fit an `i32`).
const MAX_DENSE_CELLS: u64 = 1 << 28;

/// Where a key relative to a [`KeyBits`] box lies in its bits: cell index
/// `(dz · ny + dy) · nx + dx`, x fastest.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Grid {
    pub min: [i32; 3],
    pub n: [u32; 3],
    /// Index steps for +1 along x, y, z.
    pub stride: [i64; 3],
}

impl Grid {
    /// Cell index of `d` = key − `min`, `None` outside the box.
    #[inline(always)]
    pub fn index(&self, d: [i32; 3]) -> Option<u64> {
        let [dx, dy, dz] = d.map(|v| v as u32);
        if dx < self.n[0] && dy < self.n[1] && dz < self.n[2] {
            Some(
                (u64::from(dz) * u64::from(self.n[1]) + u64::from(dy)) * u64::from(self.n[0])
                    + u64::from(dx),
            )
        } else {
            None
        }
    }

    /// The key relative to `min` of a cell index.
    #[inline]
    pub fn rel_key(&self, idx: i32) -> [i32; 3] {
        let i = idx as u32;
        let (nx, ny) = (self.n[0].max(1), self.n[1].max(1));
        [
            (i % nx) as i32,
            ((i / nx) % ny) as i32,
            (i / (nx * ny)) as i32,
        ]
    }
}

/// A set of keys: a bit per cell of the box, a hash set for keys outside it.
/// Between scans every bit is zero again: [`KeyBits::clear`] resets only the
/// words of the keys it is given, so a sparse scan does not pay for zeroing a
/// large box.
#[derive(Debug, Clone, Default)]
pub struct KeyBits {
    min: [u16; 3],
    /// Cells per axis (0 when the box is too large: hash set only).
    n: [u32; 3],
    words: Vec<u64>,
    overflow: KeySet,
}

impl KeyBits {
    /// Prepares for keys mostly inside `bbox`. The set must be empty.
    pub fn reset(&mut self, bbox: KeyBox) {
        debug_assert!(self.overflow.is_empty());
        if bbox.cells() > MAX_DENSE_CELLS {
            self.n = [0; 3];
            return;
        }
        let [nx, ny, nz] = bbox.dims();
        self.min = bbox.min;
        self.n = [nx as u32, ny as u32, nz as u32];
        let words = bbox.cells().div_ceil(64) as usize;
        if self.words.len() < words {
            self.words.resize(words, 0);
        }
    }

    /// Whether the box has a bitset (else every key goes to the hash set).
    pub fn is_dense(&self) -> bool {
        self.n[0] > 0
    }

    /// The box's geometry, for callers that walk keys relative to it.
    pub fn grid(&self) -> Grid {
        let [nx, ny, _] = self.n.map(i64::from);
        Grid {
            min: self.min.map(i32::from),
            n: self.n,
            stride: [1, nx, nx * ny],
        }
    }

    /// The grid, its words and the hash set for keys outside it, borrowed apart.
    pub fn parts(&mut self) -> (Grid, &mut [u64], &mut KeySet) {
        (self.grid(), &mut self.words, &mut self.overflow)
    }

    /// Word and bit of a key inside the box.
    #[inline(always)]
    pub fn slot(&self, k: [i32; 3]) -> Option<(usize, u32)> {
        let g = self.grid();
        g.index([0, 1, 2].map(|i| k[i].wrapping_sub(g.min[i])))
            .map(|i| ((i >> 6) as usize, (i & 63) as u32))
    }

    /// Adds `k`; `true` if it was not there.
    #[inline(always)]
    pub fn insert(&mut self, k: VoxelKey) -> bool {
        let [x, y, z] = k.0;
        match self.slot([i32::from(x), i32::from(y), i32::from(z)]) {
            Some((w, b)) => {
                let word = self.words[w];
                self.words[w] = word | (1u64 << b);
                word & (1u64 << b) == 0
            }
            None => self.overflow.insert(k),
        }
    }

    #[inline]
    pub fn contains(&self, k: VoxelKey) -> bool {
        let [x, y, z] = k.0;
        match self.slot([i32::from(x), i32::from(y), i32::from(z)]) {
            Some((w, b)) => self.words[w] & (1u64 << b) != 0,
            None => self.overflow.contains(&k),
        }
    }

    /// Empties the set, given every key in it.
    pub fn clear(&mut self, keys: &[VoxelKey]) {
        for &k in keys {
            let [x, y, z] = k.0;
            if let Some((w, _)) = self.slot([i32::from(x), i32::from(y), i32::from(z)]) {
                self.words[w] = 0;
            }
        }
        self.overflow.clear();
    }

    /// Bytes held (bitset and hash set).
    pub fn allocated_bytes(&self) -> usize {
        self.words.capacity() * 8 + self.overflow.capacity() * 8
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dense_and_overflow_keys_behave_as_a_set() {
        let mut set = KeyBits::default();
        let bbox = KeyBox {
            min: [10, 20, 30],
            max: [19, 29, 39],
        };
        set.reset(bbox);
        let inside = VoxelKey([12, 25, 39]);
        let outside = VoxelKey([9, 25, 30]);
        assert!(set.insert(inside));
        assert!(!set.insert(inside));
        assert!(set.insert(outside));
        assert!(set.contains(inside) && set.contains(outside));
        assert!(!set.contains(VoxelKey([13, 25, 39])));
        set.clear(&[inside, outside]);
        assert!(!set.contains(inside) && !set.contains(outside));
        assert!(set.words.iter().all(|w| *w == 0));
        // A box too large for a bitset: all keys in the hash set.
        set.reset(KeyBox {
            min: [0; 3],
            max: [65535; 3],
        });
        assert!(set.insert(inside));
        assert!(set.contains(inside));
        set.clear(&[inside]);
        assert!(!set.contains(inside));
    }
}
