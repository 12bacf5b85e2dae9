//! A bounding-volume hierarchy over the scene's primitives: nearest hit for
//! camera rays, any hit for shadow rays.

use crate::geometry::{Aabb, LocalHit, Primitive, Ray, V3};

const LEAF_SIZE: usize = 2;

#[derive(Debug, Clone)]
struct Node {
    aabb: Aabb,
    /// Leaf: first primitive index; inner: index of the right child (left is next).
    index: u32,
    /// Primitives in a leaf; 0 for an inner node.
    count: u32,
}

/// Primitives reordered so that each leaf holds a contiguous range.
#[derive(Debug, Clone)]
pub struct Bvh {
    nodes: Vec<Node>,
    prims: Vec<Primitive>,
}

/// A hit on the primitive `prims()[prim]`.
#[derive(Debug, Clone, Copy)]
pub struct BvhHit {
    pub prim: usize,
    pub hit: LocalHit,
}

impl Bvh {
    pub fn build(mut prims: Vec<Primitive>) -> Self {
        let mut nodes = Vec::with_capacity(2 * prims.len().max(1));
        if !prims.is_empty() {
            let n = prims.len();
            build_node(&mut prims, 0, n, &mut nodes);
        }
        Self { nodes, prims }
    }

    pub fn prims(&self) -> &[Primitive] {
        &self.prims
    }

    /// Nearest hit with `t_min < t < t_max`.
    pub fn nearest(&self, ray: &Ray, t_min: f64, t_max: f64) -> Option<BvhHit> {
        let inv = inv_dir(&ray.dir);
        let mut best: Option<BvhHit> = None;
        let mut limit = t_max;
        self.walk(ray, &inv, &mut limit, |prim, limit| {
            if let Some(hit) = self.prims[prim].intersect(ray, t_min, *limit) {
                *limit = hit.t;
                best = Some(BvhHit { prim, hit });
            }
            false
        });
        best
    }

    /// Whether anything lies on the ray with `t_min < t < t_max`.
    pub fn occluded(&self, ray: &Ray, t_min: f64, t_max: f64) -> bool {
        let inv = inv_dir(&ray.dir);
        let mut limit = t_max;
        let mut hit = false;
        self.walk(ray, &inv, &mut limit, |prim, limit| {
            hit = self.prims[prim].intersect(ray, t_min, *limit).is_some();
            hit
        });
        hit
    }

    /// Visits the primitives of every leaf the ray reaches before `limit`; the
    /// visitor may shrink `limit` and returns true to stop.
    fn walk(
        &self,
        ray: &Ray,
        inv: &V3,
        limit: &mut f64,
        mut visit: impl FnMut(usize, &mut f64) -> bool,
    ) {
        if self.nodes.is_empty() {
            return;
        }
        let mut stack = [0u32; 64];
        let mut top = 1usize;
        while top > 0 {
            top -= 1;
            let i = stack[top] as usize;
            let node = &self.nodes[i];
            if node.aabb.entry(&ray.origin, inv, *limit).is_none() {
                continue;
            }
            if node.count > 0 {
                let first = node.index as usize;
                for prim in first..first + node.count as usize {
                    if visit(prim, limit) {
                        return;
                    }
                }
            } else if top + 2 <= stack.len() {
                // Nearer child on top of the stack, visited first.
                let (left, right) = (i as u32 + 1, node.index);
                let dl = self.nodes[left as usize]
                    .aabb
                    .entry(&ray.origin, inv, *limit);
                let dr = self.nodes[right as usize]
                    .aabb
                    .entry(&ray.origin, inv, *limit);
                let (first, second) = match (dl, dr) {
                    (Some(a), Some(b)) if b < a => (right, left),
                    _ => (left, right),
                };
                stack[top] = second;
                stack[top + 1] = first;
                top += 2;
            }
        }
    }
}

impl Bvh {
    /// Calls `leaf_prim` for every primitive in a leaf whose node boxes, from
    /// the root down, all pass `keep`.
    pub fn visit_boxes(&self, keep: &impl Fn(&Aabb) -> bool, mut leaf_prim: impl FnMut(usize)) {
        if self.nodes.is_empty() {
            return;
        }
        let mut stack = [0u32; 64];
        let mut top = 1usize;
        while top > 0 {
            top -= 1;
            let i = stack[top] as usize;
            let node = &self.nodes[i];
            if !keep(&node.aabb) {
                continue;
            }
            if node.count > 0 {
                let first = node.index as usize;
                (first..first + node.count as usize).for_each(&mut leaf_prim);
            } else if top + 2 <= stack.len() {
                stack[top] = node.index;
                stack[top + 1] = i as u32 + 1;
                top += 2;
            }
        }
    }
}

fn inv_dir(d: &V3) -> V3 {
    d.map(|x| 1.0 / x)
}

fn build_node(prims: &mut [Primitive], start: usize, end: usize, nodes: &mut Vec<Node>) -> usize {
    let slice = &mut prims[start..end];
    let aabb = slice
        .iter()
        .fold(Aabb::EMPTY, |acc, p| acc.union(&p.aabb()));
    let me = nodes.len();
    nodes.push(Node {
        aabb,
        index: start as u32,
        count: (end - start) as u32,
    });
    if end - start <= LEAF_SIZE {
        return me;
    }
    let centers = slice.iter().fold(Aabb::EMPTY, |acc, p| {
        let c = p.aabb().center();
        acc.union(&Aabb { min: c, max: c })
    });
    let extent = centers.max - centers.min;
    let axis = extent.imax();
    slice.sort_by(|a, b| a.aabb().center()[axis].total_cmp(&b.aabb().center()[axis]));
    let mid = start + (end - start) / 2;
    build_node(prims, start, mid, nodes);
    let right = build_node(prims, mid, end, nodes);
    nodes[me].index = right as u32;
    nodes[me].count = 0;
    me
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::classes::SimClass;
    use crate::geometry::{Shape, P3};
    use nalgebra::{Isometry3, Vector3};

    fn spheres() -> Vec<Primitive> {
        (0..40)
            .map(|i| {
                let (x, y) = ((i % 8) as f64, (i / 8) as f64);
                Primitive::new(
                    Shape::Sphere { radius: 0.3 },
                    Isometry3::translation(x, y, 0.0),
                    SimClass::Clutter,
                    i,
                )
            })
            .collect()
    }

    #[test]
    fn matches_brute_force() {
        let brute = spheres();
        let bvh = Bvh::build(spheres());
        for k in 0..200 {
            let a = k as f64 * 0.37;
            let ray = Ray {
                origin: P3::new(
                    3.5 + 6.0 * a.cos(),
                    2.0 + 6.0 * a.sin(),
                    0.1 * (a * 3.0).sin(),
                ),
                dir: Vector3::new(-a.cos() + 0.1 * (a * 7.0).sin(), -a.sin(), 0.0).normalize(),
            };
            let expected = brute
                .iter()
                .filter_map(|p| p.intersect(&ray, 1e-6, 50.0).map(|h| (h.t, p.material)))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            let got = bvh
                .nearest(&ray, 1e-6, 50.0)
                .map(|h| (h.hit.t, bvh.prims()[h.prim].material));
            assert_eq!(got, expected, "ray {k}");
            assert_eq!(bvh.occluded(&ray, 1e-6, 50.0), expected.is_some());
        }
    }
}
