//! A plain occupancy map, `Octree<Occupancy>` with OctoMap's sensor model:
//! `insert_point_cloud` is `OcTree::insertPointCloud(cloud, origin,
//! maxrange)` with `lazy_eval = false, discretize = false` (the benchmark's
//! reference), in two phases: collect the cells ([`compute_update`]), then
//! update them in one sorted pass ([`Octree::update_sorted`]).

use std::time::Instant;

use nalgebra::Point3;

use super::key::VoxelKey;
use super::occupancy::{Occupancy, OccupancyModel, OccupancyParams};
use super::scan::{InsertConfig, InsertStats};
use super::tree::Octree;
use super::update::{compute_update, ScanKeys, ScanScratch};
use crate::CloudResult;

/// Updates sorted by Morton code, hits and misses for each cell.
pub(crate) fn sorted_entries(keys: &ScanKeys, entries: &mut Vec<(u64, bool)>) {
    entries.clear();
    entries.reserve(keys.free.len() + keys.occupied.len());
    entries.extend(keys.free.iter().map(|k| (k.morton(), false)));
    entries.extend(keys.occupied.iter().map(|k| (k.morton(), true)));
    entries.sort_unstable_by_key(|e| e.0);
}

#[derive(Debug)]
pub struct OccupancyOctree {
    tree: Octree<Occupancy>,
    model: OccupancyModel,
    scratch: ScanScratch,
    keys: ScanKeys,
    entries: Vec<(u64, bool)>,
}

impl OccupancyOctree {
    pub fn new(resolution_m: f64, params: OccupancyParams) -> CloudResult<Self> {
        Ok(Self {
            tree: Octree::new(resolution_m)?,
            model: OccupancyModel::new(params)?,
            scratch: ScanScratch::default(),
            keys: ScanKeys::default(),
            entries: Vec::new(),
        })
    }

    pub fn tree(&self) -> &Octree<Occupancy> {
        &self.tree
    }

    pub fn model(&self) -> &OccupancyModel {
        &self.model
    }

    pub fn clear(&mut self) {
        self.tree.clear();
    }

    /// Inserts one scan: end points within range are hits, the cells on the
    /// rays to them (or to the range, for farther points) misses.
    pub fn insert_point_cloud(
        &mut self,
        origin: Point3<f32>,
        points: &[Point3<f32>],
        cfg: &InsertConfig,
    ) -> CloudResult<InsertStats> {
        let t0 = Instant::now();
        compute_update(
            self.tree.coder(),
            origin,
            points,
            &cfg.update_config(),
            &mut self.scratch,
            &mut self.keys,
        );
        sorted_entries(&self.keys, &mut self.entries);
        let t1 = Instant::now();
        let m = self.model;
        self.tree.update_sorted(
            &self.entries,
            &mut |p: &mut Occupancy, hit: &bool| m.apply(&mut p.log_odds, m.delta(*hit)),
            &|p: &Occupancy, hit: &bool| m.is_noop(p.log_odds, m.delta(*hit)),
        )?;
        Ok(InsertStats {
            points: points.len(),
            out_of_range: self.keys.out_of_range,
            out_of_tree: self.keys.out_of_tree,
            occupied_cells: self.keys.occupied.len(),
            free_cells: self.keys.free.len(),
            keys_s: (t1 - t0).as_secs_f64(),
            update_s: t1.elapsed().as_secs_f64(),
        })
    }

    /// Log-odds at a cell, `None` when unknown.
    pub fn log_odds(&self, key: VoxelKey) -> Option<f32> {
        self.tree.search(key).map(|l| l.payload.log_odds)
    }

    pub fn is_occupied(&self, key: VoxelKey) -> Option<bool> {
        self.log_odds(key).map(|l| self.model.is_occupied(l))
    }

    /// Leaves at or above the occupancy threshold.
    pub fn num_occupied_leaves(&self) -> usize {
        self.tree
            .leaves()
            .filter(|l| self.model.is_occupied(l.payload.log_odds))
            .count()
    }

    /// The tree's live nodes (see [`Octree::memory_bytes`]).
    pub fn memory_bytes(&self) -> usize {
        self.tree.memory_bytes()
    }

    /// Everything held, scan buffers and spare capacity included.
    pub fn allocated_bytes(&self) -> usize {
        self.tree.allocated_bytes() + self.scratch.allocated_bytes() + self.entries.capacity() * 16
    }
}

#[cfg(test)]
mod tests {
    use super::super::key::KeySet;
    use super::super::ray::KeyRay;
    use super::*;

    /// OctoMap's `insertPointCloud` literally: the key sets, then
    /// `updateNode` per key, free cells first.
    fn reference_insert(
        tree: &mut Octree<Occupancy>,
        m: &OccupancyModel,
        o: Point3<f32>,
        pts: &[Point3<f32>],
    ) {
        let (mut free, mut occupied) = (KeySet::default(), KeySet::default());
        let mut ray = KeyRay::new();
        for p in pts {
            if ray.compute(tree.coder(), [o.x, o.y, o.z], [p.x, p.y, p.z]) {
                free.extend(ray.keys().iter().copied());
            }
            if let Some(k) = tree.coder().key_from_f32([p.x, p.y, p.z]) {
                occupied.insert(k);
            }
        }
        free.retain(|k| !occupied.contains(k));
        let mut apply = |p: &mut Occupancy, hit: &bool| m.apply(&mut p.log_odds, m.delta(*hit));
        let noop = |p: &Occupancy, hit: &bool| m.is_noop(p.log_odds, m.delta(*hit));
        for (set, hit) in [(free, false), (occupied, true)] {
            for k in set {
                tree.update(k, hit, &mut apply, &noop).expect("update");
            }
        }
    }

    #[test]
    fn builds_the_tree_octomap_builds() {
        let mut ours = OccupancyOctree::new(0.1, OccupancyParams::default()).expect("map");
        let mut reference = Octree::<Occupancy>::new(0.1).expect("tree");
        let m = OccupancyModel::default();
        let cfg = InsertConfig {
            free_space: true,
            max_range_m: None,
            threads: 2,
        };
        // A floor and a wall seen from three poses, so that cells saturate,
        // flip and merge.
        let mut scene = Vec::new();
        for i in 0..60 {
            for j in 0..40 {
                scene.push(Point3::new(
                    i as f32 * 0.05 - 1.5,
                    -1.0,
                    j as f32 * 0.05 + 0.5,
                ));
                scene.push(Point3::new(
                    i as f32 * 0.05 - 1.5,
                    j as f32 * 0.05 - 1.0,
                    2.5,
                ));
            }
        }
        for o in [
            Point3::new(0.0f32, 0.0, 0.0),
            Point3::new(0.3, 0.1, 0.2),
            Point3::new(-0.2, 0.0, 0.4),
        ] {
            for _ in 0..3 {
                let stats = ours.insert_point_cloud(o, &scene, &cfg).expect("insert");
                assert_eq!(stats.points, scene.len());
                assert!(stats.free_cells > 0 && stats.occupied_cells > 0);
                reference_insert(&mut reference, &m, o, &scene);
            }
        }
        assert!(*ours.tree() == reference);
        assert!(ours.num_occupied_leaves() > 100);
        let wall = ours
            .tree()
            .key_from_point(&Point3::new(0.0, 0.0, 2.52))
            .expect("key");
        assert_eq!(ours.is_occupied(wall), Some(true));
        let air = ours
            .tree()
            .key_from_point(&Point3::new(0.0, 0.0, 1.2))
            .expect("key");
        assert_eq!(ours.is_occupied(air), Some(false));
        let mut a = Vec::new();
        ours.write_ot_to(&mut a).expect("write");
        assert!(a.starts_with(b"# Octomap OcTree file\n"));
        ours.clear();
        assert!(ours.tree().is_empty());
    }
}
