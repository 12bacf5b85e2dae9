//! The octree `Octree<P: Payload>`: OctoMap's `OcTreeBaseImpl` structure
//! (depth 16, children created on demand, identical leaf siblings pruned)
//! with the payload as a type parameter, as `OcTreeDataNode<T>` layers it.
//!
//! Storage is an arena, not pointers: nodes live in one `Vec`, children in
//! blocks of eight consecutive slots, and a node names its block by a `u32`
//! slot index. A slot says itself whether it exists, is a leaf or has
//! children, so one node is `size_of::<P>() + 4` bytes and a block of eight
//! leaves sits in one or two cache lines. Blocks freed by pruning are reused.
//!
//! Updates and pruning are in [`super::tree_update`].

use super::key::{KeyCoder, VoxelKey, TREE_DEPTH};
use crate::{CloudError, CloudResult};
use nalgebra::Point3;

/// What a node carries. Leaves hold measurements; inner nodes a summary of
/// their children.
pub trait Payload: Clone + Default + PartialEq + std::fmt::Debug {
    /// OctoMap's `isNodeCollapsible` test between a child and the first child:
    /// eight leaf siblings that all pass are replaced by one leaf.
    fn can_merge(&self, first: &Self) -> bool;

    /// The value of an inner node from its existing children (OctoMap's
    /// `updateOccupancyChildren`: the maximum log-odds).
    fn from_children<'a>(children: impl Iterator<Item = &'a Self>) -> Self
    where
        Self: 'a;
}

/// Slot states besides "has children at block index".
pub(super) const ABSENT: u32 = u32::MAX;
pub(super) const LEAF: u32 = u32::MAX - 1;
/// Slots stay below this so that no block index collides with the states.
pub(super) const MAX_SLOTS: usize = (u32::MAX - 16) as usize;

#[derive(Debug, Clone)]
pub(super) struct Node<P> {
    pub(super) payload: P,
    /// `ABSENT`, `LEAF`, or the first slot of the child block.
    pub(super) children: u32,
}

/// A node handle, valid until the tree is next modified.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct NodeId(u32);

impl NodeId {
    /// Index for side tables of [`Octree::slot_count`] entries.
    pub fn index(self) -> usize {
        self.0 as usize
    }
}

/// A leaf: OctoMap's convention for its key (the centre key at `depth`, see
/// [`VoxelKey::at_depth`]), its depth (16 = one resolution cell; less when
/// pruned) and payload.
#[derive(Debug, Clone, Copy)]
pub struct Leaf<'a, P> {
    pub key: VoxelKey,
    pub depth: u8,
    pub payload: &'a P,
}

#[derive(Debug, Clone)]
pub struct Octree<P> {
    coder: KeyCoder,
    /// Block 0 holds the root in slot 0 (its other slots are unused).
    pub(super) nodes: Vec<Node<P>>,
    pub(super) free_blocks: Vec<u32>,
    /// Existing nodes, OctoMap's `tree_size`.
    pub(super) num_nodes: usize,
}

impl<P: Payload> Octree<P> {
    pub fn new(resolution_m: f64) -> CloudResult<Self> {
        if !(resolution_m.is_finite() && resolution_m > 0.0) {
            return Err(CloudError::Unsupported(format!(
                "octree resolution {resolution_m} m: must be finite and > 0"
            )));
        }
        Ok(Self {
            coder: KeyCoder::new(resolution_m),
            nodes: Self::empty_block(),
            free_blocks: Vec::new(),
            num_nodes: 0,
        })
    }

    fn empty_block() -> Vec<Node<P>> {
        (0..8)
            .map(|_| Node {
                payload: P::default(),
                children: ABSENT,
            })
            .collect()
    }

    pub fn resolution_m(&self) -> f64 {
        self.coder.resolution_m()
    }

    pub fn coder(&self) -> &KeyCoder {
        &self.coder
    }

    /// OctoMap's `coordToKeyChecked`; `None` outside the tree's ±32768 cells.
    pub fn key_from_point(&self, p: &Point3<f64>) -> Option<VoxelKey> {
        self.coder.key_from_point(p)
    }

    /// Centre of the leaf cell (`keyToCoord`).
    pub fn point_from_key(&self, key: VoxelKey) -> Point3<f64> {
        self.coder.point_from_key(key)
    }

    /// Centre of the node at `depth` holding `key`.
    pub fn point_from_key_at_depth(&self, key: VoxelKey, depth: u8) -> Point3<f64> {
        self.coder.point_from_key_at_depth(key, depth)
    }

    /// Edge length of a node at `depth`.
    pub fn node_size(&self, depth: u8) -> f64 {
        self.coder.node_size(depth)
    }

    pub fn is_empty(&self) -> bool {
        self.nodes[0].children == ABSENT
    }

    /// Existing nodes, inner and leaves (OctoMap's `size()`).
    pub fn num_nodes(&self) -> usize {
        self.num_nodes
    }

    /// Leaves (OctoMap's `getNumLeafNodes`); walks the tree.
    pub fn num_leaves(&self) -> usize {
        self.leaves().count()
    }

    /// Bytes of the live node blocks plus the tree itself, the accounting of
    /// OctoMap's `memoryUsage` (live nodes, not allocator slack).
    pub fn memory_bytes(&self) -> usize {
        let live_blocks = self.nodes.len() / 8 - self.free_blocks.len();
        std::mem::size_of::<Self>() + live_blocks * 8 * std::mem::size_of::<Node<P>>()
    }

    /// Bytes allocated: node capacity (free blocks and spare capacity included).
    pub fn allocated_bytes(&self) -> usize {
        std::mem::size_of::<Self>()
            + self.nodes.capacity() * std::mem::size_of::<Node<P>>()
            + self.free_blocks.capacity() * 4
    }

    /// Removes every node; keeps the allocation, so a rebuild does not grow it again.
    pub fn clear(&mut self) {
        self.nodes.truncate(8);
        self.nodes[0] = Node {
            payload: P::default(),
            children: ABSENT,
        };
        self.free_blocks.clear();
        self.num_nodes = 0;
    }

    // -- Node handles ------------------------------------------------------

    /// Upper bound (exclusive) of [`NodeId::index`].
    pub fn slot_count(&self) -> usize {
        self.nodes.len()
    }

    pub fn root(&self) -> Option<NodeId> {
        (!self.is_empty()).then_some(NodeId(0))
    }

    pub fn payload(&self, id: NodeId) -> &P {
        &self.nodes[id.0 as usize].payload
    }

    pub fn has_children(&self, id: NodeId) -> bool {
        self.nodes[id.0 as usize].children < LEAF
    }

    /// Bit `i` set when child `i` exists (OctoMap's `.ot` children byte).
    pub fn child_mask(&self, id: NodeId) -> u8 {
        let block = self.nodes[id.0 as usize].children;
        if block >= LEAF {
            return 0;
        }
        (0..8u32).fold(0u8, |m, i| {
            if self.nodes[(block + i) as usize].children == ABSENT {
                m
            } else {
                m | (1 << i)
            }
        })
    }

    pub fn child(&self, id: NodeId, i: usize) -> Option<NodeId> {
        let block = self.nodes[id.0 as usize].children;
        if block >= LEAF || i >= 8 {
            return None;
        }
        let slot = block + i as u32;
        (self.nodes[slot as usize].children != ABSENT).then_some(NodeId(slot))
    }

    /// Starts a tree being read from a file: the tree must be empty.
    pub fn set_root(&mut self, payload: P) -> CloudResult<NodeId> {
        if !self.is_empty() {
            return Err(CloudError::Internal(
                "set_root on a non-empty octree".into(),
            ));
        }
        self.nodes[0] = Node {
            payload,
            children: LEAF,
        };
        self.num_nodes = 1;
        Ok(NodeId(0))
    }

    /// Adds child `i` of `parent` (reading a tree from a file).
    pub fn add_child(&mut self, parent: NodeId, i: usize, payload: P) -> CloudResult<NodeId> {
        if i >= 8 {
            return Err(CloudError::Internal(format!("child index {i} >= 8")));
        }
        if self.nodes.len() + 8 > MAX_SLOTS {
            return Err(CloudError::Internal("octree full (2^32 nodes)".into()));
        }
        let mut block = self.nodes[parent.0 as usize].children;
        if block == ABSENT {
            return Err(CloudError::Internal("add_child to a missing node".into()));
        }
        if block == LEAF {
            block = self.alloc_block();
            self.nodes[parent.0 as usize].children = block;
        }
        let slot = block + i as u32;
        if self.nodes[slot as usize].children != ABSENT {
            return Err(CloudError::Internal(format!("child {i} already exists")));
        }
        self.nodes[slot as usize] = Node {
            payload,
            children: LEAF,
        };
        self.num_nodes += 1;
        Ok(NodeId(slot))
    }

    // -- Queries -----------------------------------------------------------

    /// The leaf holding `key` (a pruned ancestor when the cell was merged),
    /// `None` for unknown space (OctoMap's `search`).
    pub fn search(&self, key: VoxelKey) -> Option<Leaf<'_, P>> {
        let mut slot = 0usize;
        if self.nodes[0].children == ABSENT {
            return None;
        }
        for depth in 0..TREE_DEPTH {
            let block = self.nodes[slot].children;
            if block == LEAF {
                return Some(Leaf {
                    key: key.at_depth(depth),
                    depth,
                    payload: &self.nodes[slot].payload,
                });
            }
            slot = (block as usize) + key.child_index(depth);
            if self.nodes[slot].children == ABSENT {
                return None;
            }
        }
        Some(Leaf {
            key,
            depth: TREE_DEPTH,
            payload: &self.nodes[slot].payload,
        })
    }

    /// Every leaf, depth first in child order.
    pub fn leaves(&self) -> Leaves<'_, P> {
        let stack = if self.is_empty() {
            Vec::new()
        } else {
            vec![(0u32, 0u8, [0u16; 3])]
        };
        Leaves { tree: self, stack }
    }

    /// Every node in pre-order (node, then its children in index order): the
    /// order of OctoMap's `.ot` stream.
    pub fn preorder(&self) -> Preorder<'_, P> {
        Preorder {
            tree: self,
            stack: self.root().map(|r| (r, 0u8)).into_iter().collect(),
        }
    }

    /// Same resolution and the same nodes (by structure, not arena layout),
    /// payloads compared by `eq`.
    pub fn same_as(&self, other: &Self, mut eq: impl FnMut(&P, &P) -> bool) -> bool {
        if self.resolution_m() != other.resolution_m() || self.num_nodes != other.num_nodes {
            return false;
        }
        let mut a = self.preorder();
        let mut b = other.preorder();
        loop {
            match (a.next(), b.next()) {
                (None, None) => return true,
                (Some((na, da)), Some((nb, db))) => {
                    if da != db
                        || self.child_mask(na) != other.child_mask(nb)
                        || !eq(self.payload(na), other.payload(nb))
                    {
                        return false;
                    }
                }
                _ => return false,
            }
        }
    }
}

impl<P: Payload> PartialEq for Octree<P> {
    fn eq(&self, other: &Self) -> bool {
        self.same_as(other, |a, b| a == b)
    }
}

/// Iterator over leaves, see [`Octree::leaves`].
pub struct Leaves<'a, P> {
    tree: &'a Octree<P>,
    /// (slot, depth, key bits above depth)
    stack: Vec<(u32, u8, [u16; 3])>,
}

impl<'a, P> Iterator for Leaves<'a, P> {
    type Item = Leaf<'a, P>;

    fn next(&mut self) -> Option<Self::Item> {
        while let Some((slot, depth, key)) = self.stack.pop() {
            let node = &self.tree.nodes[slot as usize];
            if node.children >= LEAF {
                return Some(Leaf {
                    key: VoxelKey(key).at_depth(depth),
                    depth,
                    payload: &node.payload,
                });
            }
            let bit = TREE_DEPTH - 1 - depth;
            for i in (0..8u32).rev() {
                let child = node.children + i;
                if self.tree.nodes[child as usize].children == ABSENT {
                    continue;
                }
                let mut k = key;
                for (axis, kk) in k.iter_mut().enumerate() {
                    *kk |= (((i >> axis) & 1) as u16) << bit;
                }
                self.stack.push((child, depth + 1, k));
            }
        }
        None
    }
}

/// Iterator over `(node, depth)` in pre-order, see [`Octree::preorder`].
pub struct Preorder<'a, P> {
    tree: &'a Octree<P>,
    stack: Vec<(NodeId, u8)>,
}

impl<P: Payload> Iterator for Preorder<'_, P> {
    type Item = (NodeId, u8);

    fn next(&mut self) -> Option<Self::Item> {
        let (id, depth) = self.stack.pop()?;
        for i in (0..8).rev() {
            if let Some(c) = self.tree.child(id, i) {
                self.stack.push((c, depth + 1));
            }
        }
        Some((id, depth))
    }
}
