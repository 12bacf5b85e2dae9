//! `SemanticOctree`: an `Octree<SemanticCell>` with OctoMap's occupancy model
//! and a fused class distribution per occupied leaf.
//!
//! [`SemanticOctree::insert_scan`] is OctoMap's two-phase insertion: (a) the
//! cells the scan updates, each once — the occupied ones with the class
//! probabilities of the scan's points in them averaged into one observation,
//! the free ones from ray casting (optional, [`InsertConfig::free_space`]),
//! minus the occupied; (b) one sorted pass over the tree updating them.
//!
//! Loop closure: the map holds no poses. When keyframes move, the mapping
//! stage calls [`SemanticOctree::clear`] and inserts its kept (downsampled)
//! scans again at the corrected poses; `clear` keeps the allocations, so the
//! rebuild does not grow them again.

use std::time::Instant;

use nalgebra::Point3;

use super::key::{KeyMap, VoxelKey};
use super::occupancy::{probability, OccupancyModel, OccupancyParams};
use super::palette::{Palette, UNLABELLED};
use super::scan::{InsertConfig, InsertStats, LabelledScan};
use super::semantic::{likelihood, ClassDistributions, FusionConfig, SemanticCell};
use super::tree::Octree;
use super::update::{compute_update, is_in_range, ScanKeys, ScanScratch};
use crate::{CloudError, CloudResult};

/// The map's fixed settings.
#[derive(Debug, Clone, PartialEq)]
pub struct SemanticMapConfig {
    pub resolution_m: f64,
    pub n_classes: usize,
    pub occupancy: OccupancyParams,
    pub fusion: FusionConfig,
    /// Class colours; `None`: the PASCAL VOC colour map.
    pub palette: Option<Palette>,
}

impl SemanticMapConfig {
    pub fn new(resolution_m: f64, n_classes: usize) -> Self {
        Self {
            resolution_m,
            n_classes,
            occupancy: OccupancyParams::default(),
            fusion: FusionConfig::default(),
            palette: None,
        }
    }
}

/// What the map knows about one leaf.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VoxelInfo {
    /// OctoMap's key of the leaf (its centre key at `depth`).
    pub key: VoxelKey,
    /// 16 for a resolution cell, less for a merged (pruned) one.
    pub depth: u8,
    pub center: Point3<f64>,
    pub size_m: f64,
    pub log_odds: f32,
    pub occupied: bool,
    /// Most probable class and its posterior, when the leaf was ever hit with labels.
    pub class: Option<(u16, f32)>,
    /// Class colour; grey for occupied cells without labels, `None` otherwise.
    pub color: Option<[u8; 3]>,
}

impl VoxelInfo {
    pub fn probability(&self) -> f64 {
        probability(self.log_odds)
    }
}

/// A cell's observation in one scan.
const FREE: u32 = u32::MAX;
const HIT_UNLABELLED: u32 = u32::MAX - 1;

/// A copy of a map's leaves and class distributions ([`SemanticOctree::checkpoint`]).
#[derive(Debug, Clone)]
pub struct MapCheckpoint {
    tree: Octree<SemanticCell>,
    classes: ClassDistributions,
}

impl MapCheckpoint {
    pub fn memory_bytes(&self) -> usize {
        self.tree.allocated_bytes() + self.classes.allocated_bytes()
    }
}

#[derive(Debug)]
pub struct SemanticOctree {
    tree: Octree<SemanticCell>,
    classes: ClassDistributions,
    model: OccupancyModel,
    fusion: FusionConfig,
    palette: Palette,
    // Per-scan buffers, not part of the map.
    scratch: ScanScratch,
    keys: ScanKeys,
    observations: Vec<f32>,
    entries: Vec<(u64, u32)>,
}

impl SemanticOctree {
    pub fn new(cfg: SemanticMapConfig) -> CloudResult<Self> {
        Self::from_parts(cfg, None, None)
    }

    /// A map from a tree and distributions read back (see `persist`).
    pub(crate) fn from_parts(
        cfg: SemanticMapConfig,
        tree: Option<Octree<SemanticCell>>,
        classes: Option<ClassDistributions>,
    ) -> CloudResult<Self> {
        if cfg.n_classes == 0 || cfg.n_classes > usize::from(u16::MAX) {
            return Err(CloudError::Unsupported(format!(
                "{} classes: a semantic map needs 1..=65535",
                cfg.n_classes
            )));
        }
        cfg.fusion.validate(cfg.n_classes)?;
        let tree = match tree {
            Some(t) => t,
            None => Octree::new(cfg.resolution_m)?,
        };
        Ok(Self {
            tree,
            classes: classes.unwrap_or_else(|| ClassDistributions::new(cfg.n_classes)),
            model: OccupancyModel::new(cfg.occupancy)?,
            fusion: cfg.fusion,
            palette: cfg
                .palette
                .unwrap_or_else(|| Palette::pascal(cfg.n_classes)),
            scratch: ScanScratch::default(),
            keys: ScanKeys::default(),
            observations: Vec::new(),
            entries: Vec::new(),
        })
    }

    pub fn config(&self) -> SemanticMapConfig {
        SemanticMapConfig {
            resolution_m: self.tree.resolution_m(),
            n_classes: self.classes.n_classes(),
            occupancy: self.model.params(),
            fusion: self.fusion,
            palette: Some(self.palette.clone()),
        }
    }

    pub fn resolution_m(&self) -> f64 {
        self.tree.resolution_m()
    }

    pub fn n_classes(&self) -> usize {
        self.classes.n_classes()
    }

    pub fn palette(&self) -> &Palette {
        &self.palette
    }

    pub fn model(&self) -> &OccupancyModel {
        &self.model
    }

    pub fn tree(&self) -> &Octree<SemanticCell> {
        &self.tree
    }

    pub fn classes(&self) -> &ClassDistributions {
        &self.classes
    }

    /// Empties the map (for a rebuild after loop closure); keeps allocations.
    pub fn clear(&mut self) {
        self.tree.clear();
        self.classes.clear();
    }

    /// The map's contents as they are now, for [`Self::restore`].
    pub fn checkpoint(&self) -> MapCheckpoint {
        MapCheckpoint {
            tree: self.tree.clone(),
            classes: self.classes.clone(),
        }
    }

    /// Back to a checkpoint of this map (its settings are unchanged; buffers kept).
    pub fn restore(&mut self, checkpoint: &MapCheckpoint) {
        self.tree.clone_from(&checkpoint.tree);
        self.classes.clone_from(&checkpoint.classes);
    }

    /// Inserts a labelled scan (see the module docs).
    pub fn insert_scan(
        &mut self,
        scan: &LabelledScan,
        cfg: &InsertConfig,
    ) -> CloudResult<InsertStats> {
        let n = self.n_classes();
        if scan.class_probs.len() != scan.points_in_world.len() * n {
            return Err(CloudError::MalformedFrame(format!(
                "labelled scan: {} class probabilities for {} points of {n} classes",
                scan.class_probs.len(),
                scan.points_in_world.len()
            )));
        }
        self.insert(
            scan.origin_in_world,
            &scan.points_in_world,
            Some(&scan.class_probs),
            cfg,
        )
    }

    /// Inserts points without labels: occupancy only, class distributions untouched.
    pub fn insert_points_occupancy_only(
        &mut self,
        origin_in_world: Point3<f64>,
        points_in_world: &[Point3<f32>],
        cfg: &InsertConfig,
    ) -> CloudResult<InsertStats> {
        self.insert(origin_in_world, points_in_world, None, cfg)
    }

    fn insert(
        &mut self,
        origin: Point3<f64>,
        points: &[Point3<f32>],
        class_probs: Option<&[f32]>,
        cfg: &InsertConfig,
    ) -> CloudResult<InsertStats> {
        let t0 = Instant::now();
        let origin = origin.cast::<f32>();
        let ucfg = cfg.update_config();
        compute_update(
            self.tree.coder(),
            origin,
            points,
            &ucfg,
            &mut self.scratch,
            &mut self.keys,
        );
        if let Some(probs) = class_probs {
            self.average_observations(origin, points, probs, ucfg.max_range_m);
        }
        self.entries.clear();
        self.entries
            .extend(self.keys.free.iter().map(|k| (k.morton(), FREE)));
        let labelled = class_probs.is_some();
        self.entries.extend(
            self.keys
                .occupied
                .iter()
                .enumerate()
                .map(|(i, k)| (k.morton(), if labelled { i as u32 } else { HIT_UNLABELLED })),
        );
        self.entries.sort_unstable_by_key(|e| e.0);
        let t1 = Instant::now();

        let (model, fusion, n) = (self.model, self.fusion, self.n_classes());
        let classes = &mut self.classes;
        let observations = &self.observations;
        let mut failed = None;
        let mut apply = |cell: &mut SemanticCell, obs: &u32| match *obs {
            FREE => model.apply(&mut cell.log_odds, model.miss),
            HIT_UNLABELLED => model.apply(&mut cell.log_odds, model.hit),
            i => {
                model.apply(&mut cell.log_odds, model.hit);
                if !cell.has_classes() {
                    match classes.push_uniform() {
                        Ok(c) => cell.classes = c,
                        Err(e) => {
                            failed = Some(e);
                            return;
                        }
                    }
                }
                let l = &observations[i as usize * n..(i as usize + 1) * n];
                classes.fuse(cell.classes, l, &fusion);
            }
        };
        // Only misses can be no-ops; hits carry class evidence even at the clamp.
        let noop = |cell: &SemanticCell, obs: &u32| {
            *obs == FREE && model.is_noop(cell.log_odds, model.miss)
        };
        self.tree.update_sorted(&self.entries, &mut apply, &noop)?;
        if let Some(e) = failed {
            return Err(e);
        }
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

    /// Per occupied cell of the scan, the likelihood of its points' summed
    /// (so averaged, once normalised) class probabilities.
    fn average_observations(
        &mut self,
        origin: Point3<f32>,
        points: &[Point3<f32>],
        probs: &[f32],
        max_range_m: Option<f64>,
    ) {
        let n = self.n_classes();
        let coder = *self.tree.coder();
        let mut index: KeyMap<u32> = KeyMap::default();
        index.reserve(self.keys.occupied.len());
        for (i, k) in self.keys.occupied.iter().enumerate() {
            index.insert(*k, i as u32);
        }
        self.observations.clear();
        self.observations.resize(self.keys.occupied.len() * n, 0.0);
        for (p, row) in points.iter().zip(probs.chunks_exact(n)) {
            if !is_in_range(origin, *p, max_range_m) {
                continue;
            }
            let Some(i) = coder
                .key_from_f32([p.x, p.y, p.z])
                .and_then(|k| index.get(&k))
            else {
                continue;
            };
            let acc = &mut self.observations[*i as usize * n..(*i as usize + 1) * n];
            for (a, v) in acc.iter_mut().zip(row) {
                if v.is_finite() {
                    *a += v.max(0.0);
                }
            }
        }
        let mut l = vec![0.0; n];
        for acc in self.observations.chunks_exact_mut(n) {
            likelihood(acc, self.fusion.likelihood_floor, &mut l);
            acc.copy_from_slice(&l);
        }
    }

    // -- Queries -----------------------------------------------------------

    fn info(&self, key: VoxelKey, depth: u8, cell: &SemanticCell) -> VoxelInfo {
        let occupied = self.model.is_occupied(cell.log_odds);
        let class = cell
            .has_classes()
            .then(|| self.classes.argmax(cell.classes));
        VoxelInfo {
            key,
            depth,
            center: self.tree.point_from_key_at_depth(key, depth),
            size_m: self.tree.node_size(depth),
            log_odds: cell.log_odds,
            occupied,
            class,
            color: match class {
                Some((c, _)) => Some(self.palette.color(c)),
                None => occupied.then_some(UNLABELLED),
            },
        }
    }

    /// The leaf at a point, `None` for unknown space or outside the tree.
    pub fn query(&self, p: &Point3<f64>) -> Option<VoxelInfo> {
        let leaf = self.tree.search(self.tree.key_from_point(p)?)?;
        Some(self.info(leaf.key, leaf.depth, leaf.payload))
    }

    /// The fused class distribution at a point.
    pub fn class_distribution(&self, p: &Point3<f64>) -> Option<&[f32]> {
        let leaf = self.tree.search(self.tree.key_from_point(p)?)?;
        leaf.payload
            .has_classes()
            .then(|| self.classes.get(leaf.payload.classes))
    }

    /// Every leaf, free ones included.
    pub fn leaves(&self) -> impl Iterator<Item = VoxelInfo> + '_ {
        self.tree
            .leaves()
            .map(|l| self.info(l.key, l.depth, l.payload))
    }

    pub fn occupied_leaves(&self) -> impl Iterator<Item = VoxelInfo> + '_ {
        self.tree
            .leaves()
            .filter(|l| self.model.is_occupied(l.payload.log_odds))
            .map(|l| self.info(l.key, l.depth, l.payload))
    }

    /// The tree's live nodes plus the class distributions.
    pub fn memory_bytes(&self) -> usize {
        self.tree.memory_bytes() + self.classes.len() * self.n_classes() * 4
    }

    /// Everything held, per-scan buffers and spare capacity included.
    pub fn allocated_bytes(&self) -> usize {
        self.tree.allocated_bytes()
            + self.classes.allocated_bytes()
            + self.scratch.allocated_bytes()
            + self.observations.capacity() * 4
            + self.entries.capacity() * 16
    }
}

/// Same settings and the same leaves: structure, log-odds and class
/// distributions (by value, not by arena index).
impl PartialEq for SemanticOctree {
    fn eq(&self, other: &Self) -> bool {
        self.config() == other.config()
            && self.tree.same_as(&other.tree, |a, b| {
                a.log_odds == b.log_odds
                    && match (a.has_classes(), b.has_classes()) {
                        (false, false) => true,
                        (true, true) => self.classes.get(a.classes) == other.classes.get(b.classes),
                        _ => false,
                    }
            })
    }
}

/// A small labelled scene for tests: a wall (z = 2.5, class 2) and a floor
/// (y = -1, class 5), with a confused segmenter.
#[cfg(test)]
pub(crate) fn test_scan(n_classes: usize, origin: Point3<f64>) -> LabelledScan {
    let mut scan = LabelledScan {
        origin_in_world: origin,
        ..LabelledScan::default()
    };
    for i in 0..40 {
        for j in 0..30 {
            let (x, t) = (i as f32 * 0.05 - 1.0, j as f32 * 0.05);
            for (p, class) in [
                (Point3::new(x, t - 0.8, 2.5), 2usize),
                (Point3::new(x, -1.0, t + 0.6), 5usize),
            ] {
                scan.points_in_world.push(p);
                let mut probs = vec![0.3 / (n_classes - 1) as f32; n_classes];
                probs[class] = 0.7;
                scan.class_probs.extend(probs);
            }
        }
    }
    scan
}

#[cfg(test)]
mod tests;
