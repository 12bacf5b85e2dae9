//! Updating an [`Octree`]: OctoMap's `updateNode` / `updateNodeRecurs`,
//! `expandNode`, `pruneNode` and `prune`.
//!
//! Updates come in batches sorted by Morton code ([`Octree::update_sorted`]),
//! OctoMap's per-key `updateNode` loop turned inside out: each node on the
//! paths of the batch is visited once, children first, then pruned or given
//! its summary value. The result is the tree OctoMap builds from the same
//! key set, whatever the order (each key is updated once, pruning keeps the
//! tree canonical), which `bench-octree` checks against liboctomap.

use super::key::{VoxelKey, TREE_DEPTH};
use super::tree::{Node, Octree, Payload, ABSENT, LEAF, MAX_SLOTS};
use crate::{CloudError, CloudResult};

impl<P: Payload> Octree<P> {
    // -- Updates -----------------------------------------------------------

    /// Applies one update per key. `entries` are `(morton code, update)`,
    /// sorted by code, one per key. A missing node is created with the default
    /// payload, a pruned leaf is expanded first unless `noop` says no update
    /// would change it (OctoMap's early abort); on the way up every touched
    /// inner node is pruned if its children merge, else re-summarised.
    pub fn update_sorted<U, A, N>(
        &mut self,
        entries: &[(u64, U)],
        apply: &mut A,
        noop: &N,
    ) -> CloudResult<()>
    where
        A: FnMut(&mut P, &U),
        N: Fn(&P, &U) -> bool,
    {
        if entries.is_empty() {
            return Ok(());
        }
        debug_assert!(entries.windows(2).all(|w| w[0].0 < w[1].0));
        // Worst case: a new block per level per key.
        if self.nodes.len() + entries.len().saturating_mul(8 * TREE_DEPTH as usize) > MAX_SLOTS {
            return Err(CloudError::Internal("octree full (2^32 nodes)".into()));
        }
        let created = self.nodes[0].children == ABSENT;
        if created {
            self.nodes[0] = Node {
                payload: P::default(),
                children: LEAF,
            };
            self.num_nodes += 1;
        }
        self.update_recurs(0, 0, created, entries, apply, noop);
        Ok(())
    }

    /// One update at one key (OctoMap's `updateNode`).
    pub fn update<U, A, N>(
        &mut self,
        key: VoxelKey,
        update: U,
        apply: &mut A,
        noop: &N,
    ) -> CloudResult<()>
    where
        A: FnMut(&mut P, &U),
        N: Fn(&P, &U) -> bool,
    {
        self.update_sorted(&[(key.morton(), update)], apply, noop)
    }

    fn update_recurs<U, A, N>(
        &mut self,
        slot: u32,
        depth: u8,
        just_created: bool,
        entries: &[(u64, U)],
        apply: &mut A,
        noop: &N,
    ) where
        A: FnMut(&mut P, &U),
        N: Fn(&P, &U) -> bool,
    {
        if depth == TREE_DEPTH {
            let p = &mut self.nodes[slot as usize].payload;
            for (_, u) in entries {
                if just_created || !noop(p, u) {
                    apply(p, u);
                }
            }
            return;
        }
        let mut block = self.nodes[slot as usize].children;
        if block == LEAF {
            if just_created {
                block = self.alloc_block();
                self.nodes[slot as usize].children = block;
            } else {
                // A pruned leaf: nothing to do if no update changes it.
                let p = &self.nodes[slot as usize].payload;
                if entries.iter().all(|(_, u)| noop(p, u)) {
                    return;
                }
                block = self.expand(slot);
            }
        }
        let shift = 3 * u32::from(TREE_DEPTH - 1 - depth);
        let mut rest = entries;
        while let Some(&(code, _)) = rest.first() {
            let prefix = code >> shift;
            let n = rest.partition_point(|(c, _)| c >> shift == prefix);
            let (group, tail) = rest.split_at(n);
            let child = block + (prefix & 7) as u32;
            let created = self.nodes[child as usize].children == ABSENT;
            if created {
                self.nodes[child as usize] = Node {
                    payload: P::default(),
                    children: LEAF,
                };
                self.num_nodes += 1;
            }
            self.update_recurs(child, depth + 1, created, group, apply, noop);
            rest = tail;
        }
        if !self.prune_node(slot) {
            self.summarise(slot);
        }
    }

    pub(super) fn alloc_block(&mut self) -> u32 {
        if let Some(block) = self.free_blocks.pop() {
            for n in &mut self.nodes[block as usize..block as usize + 8] {
                n.children = ABSENT;
            }
            return block;
        }
        let block = self.nodes.len() as u32;
        self.nodes.extend((0..8).map(|_| Node {
            payload: P::default(),
            children: ABSENT,
        }));
        block
    }

    /// OctoMap's `expandNode`: eight children copying a pruned leaf.
    fn expand(&mut self, slot: u32) -> u32 {
        let block = self.alloc_block();
        let payload = self.nodes[slot as usize].payload.clone();
        for n in &mut self.nodes[block as usize..block as usize + 8] {
            n.payload = payload.clone();
            n.children = LEAF;
        }
        self.nodes[slot as usize].children = block;
        self.num_nodes += 8;
        block
    }

    /// OctoMap's `pruneNode`: merges eight leaf children that all merge with
    /// the first one.
    fn prune_node(&mut self, slot: u32) -> bool {
        let block = self.nodes[slot as usize].children;
        if block >= LEAF {
            return false;
        }
        let children = &self.nodes[block as usize..block as usize + 8];
        let first = &children[0];
        if first.children != LEAF
            || !children[1..]
                .iter()
                .all(|c| c.children == LEAF && c.payload.can_merge(&first.payload))
        {
            return false;
        }
        self.nodes[slot as usize].payload = first.payload.clone();
        self.nodes[slot as usize].children = LEAF;
        self.free_blocks.push(block);
        self.num_nodes -= 8;
        true
    }

    fn summarise(&mut self, slot: u32) {
        let block = self.nodes[slot as usize].children;
        if block >= LEAF {
            return;
        }
        let children = &self.nodes[block as usize..block as usize + 8];
        let value = P::from_children(
            children
                .iter()
                .filter(|c| c.children != ABSENT)
                .map(|c| &c.payload),
        );
        self.nodes[slot as usize].payload = value;
    }

    /// Prunes the whole tree bottom-up (OctoMap's `prune`); returns how many
    /// nodes were merged.
    pub fn prune(&mut self) -> usize {
        if self.is_empty() {
            return 0;
        }
        self.prune_recurs(0)
    }

    fn prune_recurs(&mut self, slot: u32) -> usize {
        let block = self.nodes[slot as usize].children;
        if block >= LEAF {
            return 0;
        }
        let mut pruned = 0;
        for i in 0..8 {
            if self.nodes[(block + i) as usize].children < LEAF {
                pruned += self.prune_recurs(block + i);
            }
        }
        if self.prune_node(slot) {
            pruned += 1;
        }
        pruned
    }
}

#[cfg(test)]
mod tests {
    use super::super::occupancy::{Occupancy, OccupancyModel};
    use super::*;
    use nalgebra::Point3;

    fn apply_tree(tree: &mut Octree<Occupancy>, updates: &[(VoxelKey, bool)]) {
        let m = OccupancyModel::default();
        let mut entries: Vec<(u64, bool)> = updates.iter().map(|(k, h)| (k.morton(), *h)).collect();
        entries.sort_unstable_by_key(|e| e.0);
        tree.update_sorted(
            &entries,
            &mut |p: &mut Occupancy, hit: &bool| m.apply(&mut p.log_odds, m.delta(*hit)),
            &|p: &Occupancy, hit: &bool| m.is_noop(p.log_odds, m.delta(*hit)),
        )
        .expect("update");
    }

    fn cube(base: [u16; 3], side: u16) -> Vec<VoxelKey> {
        let mut v = Vec::new();
        for z in 0..side {
            for y in 0..side {
                for x in 0..side {
                    v.push(VoxelKey([base[0] + x, base[1] + y, base[2] + z]));
                }
            }
        }
        v
    }

    #[test]
    fn updates_create_leaves_and_search_finds_them() {
        let mut t = Octree::<Occupancy>::new(0.1).expect("tree");
        assert!(t.is_empty() && t.search(VoxelKey([1, 2, 3])).is_none());
        let k = VoxelKey([32768, 32770, 32760]);
        apply_tree(&mut t, &[(k, true)]);
        let leaf = t.search(k).expect("leaf");
        assert_eq!(leaf.depth, 16);
        assert_eq!(leaf.key, k);
        assert_eq!(leaf.payload.log_odds, OccupancyModel::default().hit);
        // Root + one node per level.
        assert_eq!(t.num_nodes(), 17);
        assert_eq!(t.num_leaves(), 1);
        // Inner nodes hold the maximum of their children.
        let root = t.root().expect("root");
        assert_eq!(t.payload(root).log_odds, OccupancyModel::default().hit);
        assert!(t.search(VoxelKey([32769, 32770, 32760])).is_none());
    }

    #[test]
    fn uniform_children_are_pruned_and_queries_stay_the_same() {
        let mut t = Octree::<Occupancy>::new(0.05).expect("tree");
        // An aligned 4x4x4 block of misses collapses to one depth-14 leaf.
        let block = cube([32768, 32768, 32768], 4);
        let updates: Vec<_> = block.iter().map(|k| (*k, false)).collect();
        apply_tree(&mut t, &updates);
        let leaves: Vec<_> = t.leaves().collect();
        assert_eq!(leaves.len(), 1);
        assert_eq!(leaves[0].depth, 14);
        assert_eq!(t.num_nodes(), 15);
        for k in &block {
            let l = t.search(*k).expect("known");
            assert_eq!(l.depth, 14);
            assert_eq!(l.payload.log_odds, OccupancyModel::default().miss);
        }
        // One hit inside expands the pruned leaf again, the rest keep their value.
        let hit = VoxelKey([32769, 32770, 32771]);
        apply_tree(&mut t, &[(hit, true)]);
        assert_eq!(t.search(hit).map(|l| l.depth), Some(16));
        for k in &block {
            let want = if *k == hit {
                OccupancyModel::default().miss + OccupancyModel::default().hit
            } else {
                OccupancyModel::default().miss
            };
            assert_eq!(t.search(*k).map(|l| l.payload.log_odds), Some(want));
        }
        // 7 untouched depth-15 siblings merged, the hit's octant of 8 leaves.
        assert_eq!(t.num_leaves(), 7 + 8);
    }

    #[test]
    fn a_full_prune_matches_the_eager_one() {
        let m = OccupancyModel::default();
        let keys = cube([40000, 20000, 30000], 4);
        // Build without pruning by inserting leaves directly, then prune.
        let mut raw = Octree::<Occupancy>::new(0.1).expect("tree");
        let root = raw.set_root(Occupancy::default()).expect("root");
        for k in &keys {
            let mut id = root;
            for depth in 0..TREE_DEPTH {
                let i = k.child_index(depth);
                id = match raw.child(id, i) {
                    Some(c) => c,
                    None => raw.add_child(id, i, Occupancy::default()).expect("child"),
                };
            }
        }
        assert_eq!(raw.num_leaves(), 64);
        let mut eager = Octree::<Occupancy>::new(0.1).expect("tree");
        apply_tree(
            &mut eager,
            &keys.iter().map(|k| (*k, false)).collect::<Vec<_>>(),
        );
        assert!(raw.prune() > 0);
        assert_eq!(raw.num_leaves(), 1);
        assert_eq!(eager.num_leaves(), 1);
        assert_eq!(
            m.miss,
            eager.leaves().next().map_or(0.0, |l| l.payload.log_odds)
        );
    }

    #[test]
    fn batched_and_one_by_one_updates_build_the_same_tree() {
        let m = OccupancyModel::default();
        let mut next = super::super::test_rand::xorshift(0x1234_5678_9abc_def1);
        let mut batched = Octree::<Occupancy>::new(0.1).expect("tree");
        let mut single = Octree::<Occupancy>::new(0.1).expect("tree");
        for _round in 0..5 {
            let mut set = std::collections::HashMap::new();
            for _ in 0..400 {
                let r = next();
                let k = VoxelKey([
                    32760 + (r % 16) as u16,
                    32760 + ((r >> 8) % 16) as u16,
                    32760 + ((r >> 16) % 8) as u16,
                ]);
                set.insert(k, (r >> 40).is_multiple_of(3));
            }
            let updates: Vec<_> = set.into_iter().collect();
            apply_tree(&mut batched, &updates);
            for (k, hit) in &updates {
                single
                    .update(
                        *k,
                        *hit,
                        &mut |p: &mut Occupancy, h: &bool| m.apply(&mut p.log_odds, m.delta(*h)),
                        &|p: &Occupancy, h: &bool| m.is_noop(p.log_odds, m.delta(*h)),
                    )
                    .expect("update");
            }
            assert!(batched == single);
        }
        assert!(batched.memory_bytes() > std::mem::size_of::<Octree<Occupancy>>());
        let before = batched.allocated_bytes();
        batched.clear();
        assert!(batched.is_empty() && batched.num_leaves() == 0 && batched.num_nodes() == 0);
        assert!(
            batched.allocated_bytes() >= before / 2,
            "clear keeps the allocation"
        );
    }

    #[test]
    fn leaves_report_octomap_keys_and_centres() {
        let mut t = Octree::<Occupancy>::new(0.1).expect("tree");
        let k = VoxelKey([32768 - 1, 32768 + 2, 32768 + 3]);
        apply_tree(&mut t, &[(k, true)]);
        let l = t.leaves().next().expect("leaf");
        assert_eq!((l.key, l.depth), (k, 16));
        let c = t.point_from_key(l.key);
        assert!((c - Point3::new(-0.05, 0.25, 0.35)).abs().max() < 1e-9);
        assert_eq!(t.key_from_point(&c), Some(k));
    }
}
