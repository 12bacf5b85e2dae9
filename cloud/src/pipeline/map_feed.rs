//! The live map as the viewer receives it: the occupied voxels (centre and size in
//! millimetres, class) at a version, and the changes between versions. The mapping
//! thread publishes at most every [`PUBLISH_EVERY`]; each viewer connection catches up
//! from the delta log, or from the whole map when it is too far behind.

use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::octree::SemanticOctree;

/// How often the mapping thread publishes the map's changes (at most).
pub const PUBLISH_EVERY: Duration = Duration::from_millis(250);
/// Deltas kept for viewers that are behind; further behind, they get the whole map.
pub const DELTA_LOG: usize = 32;
/// Class of an occupied voxel no frame labelled.
pub const UNLABELLED: i32 = -1;

/// A voxel's identity: centre x, y, z and edge length, in whole millimetres.
type VoxelId = [i32; 4];

/// One change set, as JSON: `set` holds `x, y, z, size, class` per voxel (mm), flat;
/// `clear` holds `x, y, z, size` of voxels no longer occupied.
#[derive(Debug, Clone, Serialize)]
pub struct MapDelta {
    pub version: u64,
    /// The whole map (the viewer drops what it has first).
    pub full: bool,
    pub set: Vec<i32>,
    pub clear: Vec<i32>,
}

#[derive(Default)]
struct FeedState {
    version: u64,
    voxels: HashMap<VoxelId, i32>,
    log: VecDeque<Arc<MapDelta>>,
}

/// Shared between the mapping thread (writer) and the viewer connections (readers).
#[derive(Default)]
pub struct MapFeed {
    state: Mutex<FeedState>,
}

fn voxel_id(center: [f64; 3], size_m: f64) -> VoxelId {
    let mm = |v: f64| (v * 1000.0).round() as i32;
    [mm(center[0]), mm(center[1]), mm(center[2]), mm(size_m)]
}

impl MapFeed {
    pub fn version(&self) -> u64 {
        self.lock().version
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, FeedState> {
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Takes the map's occupied voxels as the new version; returns the voxel count.
    pub fn publish(&self, map: &SemanticOctree) -> usize {
        let now: HashMap<VoxelId, i32> = map
            .occupied_leaves()
            .map(|v| {
                let class = v.class.map_or(UNLABELLED, |(c, _)| i32::from(c));
                (
                    voxel_id([v.center.x, v.center.y, v.center.z], v.size_m),
                    class,
                )
            })
            .collect();
        let mut state = self.lock();
        let mut delta = MapDelta {
            version: state.version + 1,
            full: false,
            set: Vec::new(),
            clear: Vec::new(),
        };
        for (id, class) in &now {
            if state.voxels.get(id) != Some(class) {
                delta.set.extend_from_slice(id);
                delta.set.push(*class);
            }
        }
        for id in state.voxels.keys() {
            if !now.contains_key(id) {
                delta.clear.extend_from_slice(id);
            }
        }
        let n = now.len();
        if delta.set.is_empty() && delta.clear.is_empty() {
            return n;
        }
        state.version = delta.version;
        state.voxels = now;
        state.log.push_back(Arc::new(delta));
        while state.log.len() > DELTA_LOG {
            state.log.pop_front();
        }
        n
    }

    /// What a viewer at `have` needs to reach the current version: nothing, the
    /// deltas after it, or (too far behind, or new) the whole map.
    pub fn since(&self, have: u64) -> Vec<Arc<MapDelta>> {
        let state = self.lock();
        if have == state.version {
            return Vec::new();
        }
        let oldest = state.log.front().map_or(u64::MAX, |d| d.version);
        if have > 0 && have + 1 >= oldest && have < state.version {
            return state
                .log
                .iter()
                .filter(|d| d.version > have)
                .cloned()
                .collect();
        }
        let mut set = Vec::with_capacity(state.voxels.len() * 5);
        for (id, class) in &state.voxels {
            set.extend_from_slice(id);
            set.push(*class);
        }
        vec![Arc::new(MapDelta {
            version: state.version,
            full: true,
            set,
            clear: Vec::new(),
        })]
    }
}

/// Publishes at most every [`PUBLISH_EVERY`], and whatever is pending when asked.
pub struct Publisher {
    pub feed: Arc<MapFeed>,
    last: Option<Instant>,
    pending: bool,
}

impl Publisher {
    pub fn new(feed: Arc<MapFeed>) -> Self {
        Self {
            feed,
            last: None,
            pending: false,
        }
    }

    /// The map changed; publish if it is time. Returns the voxel count when published.
    pub fn changed(&mut self, map: &SemanticOctree) -> Option<usize> {
        self.pending = true;
        if self.last.is_some_and(|t| t.elapsed() < PUBLISH_EVERY) {
            return None;
        }
        self.flush(map)
    }

    /// Publishes what is pending now.
    pub fn flush(&mut self, map: &SemanticOctree) -> Option<usize> {
        if !self.pending {
            return None;
        }
        self.pending = false;
        self.last = Some(Instant::now());
        Some(self.feed.publish(map))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::octree::{InsertConfig, SemanticMapConfig};
    use nalgebra::Point3;

    fn hit(map: &mut SemanticOctree, x: f32) {
        let cfg = InsertConfig {
            free_space: false,
            max_range_m: None,
            threads: 1,
        };
        let points = [Point3::new(x, 0.05, 1.05)];
        for _ in 0..2 {
            map.insert_points_occupancy_only(Point3::origin(), &points, &cfg)
                .unwrap();
        }
    }

    #[test]
    fn a_viewer_catches_up_by_deltas_or_by_the_whole_map() {
        let mut map = SemanticOctree::new(SemanticMapConfig::new(0.1, 3)).unwrap();
        let feed = MapFeed::default();
        assert!(feed.since(0).is_empty(), "nothing published yet");
        hit(&mut map, 0.05);
        feed.publish(&map);
        assert_eq!(feed.version(), 1);
        let full = feed.since(0);
        assert_eq!(full.len(), 1);
        assert!(full[0].full);
        assert_eq!(full[0].set, vec![50, 50, 1050, 100, UNLABELLED]);
        assert!(feed.since(1).is_empty(), "up to date");
        // Publishing an unchanged map makes no version.
        feed.publish(&map);
        assert_eq!(feed.version(), 1);
        hit(&mut map, 0.35);
        feed.publish(&map);
        let delta = feed.since(1);
        assert_eq!(delta.len(), 1);
        assert!(!delta[0].full);
        assert_eq!(delta[0].set, vec![350, 50, 1050, 100, UNLABELLED]);
        map.clear();
        feed.publish(&map);
        let cleared = feed.since(2);
        assert_eq!(cleared[0].clear.len(), 8, "two voxels cleared");
        for _ in 0..DELTA_LOG + 2 {
            hit(&mut map, 0.05);
            feed.publish(&map);
            map.clear();
            feed.publish(&map);
        }
        assert!(feed.since(1)[0].full, "too far behind: the whole map");
    }
}
