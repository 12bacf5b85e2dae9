//! Conservative culling for tiles of pixels: which primitives a tile's camera
//! rays may hit (a pyramid through the corner rays), and which may shadow the
//! tile's surface points from a light (a cone from the light around them).
//! Both only ever keep too many, never too few, so the image is exactly the one
//! a full search would give.

use crate::bvh::Bvh;
use crate::geometry::{Aabb, P3, V3};

/// The pyramid of rays from `apex` between four corner directions.
#[derive(Debug, Clone, Copy)]
pub struct Frustum {
    apex: P3,
    /// Inward side normals: a point x is inside iff `n · (x − apex) ≥ 0` for all.
    normals: [V3; 4],
}

impl Frustum {
    /// Through corner directions given in order around the pyramid.
    pub fn through(apex: P3, corners: [V3; 4]) -> Self {
        let center = corners.iter().fold(V3::zeros(), |acc, d| acc + d);
        let normals = std::array::from_fn(|i| {
            let n = corners[i].cross(&corners[(i + 1) % 4]);
            if n.dot(&center) < 0.0 {
                -n
            } else {
                n
            }
        });
        Self { apex, normals }
    }

    /// False only when the box lies wholly outside one side plane.
    pub fn may_touch(&self, b: &Aabb) -> bool {
        self.normals.iter().all(|n| {
            // The box corner farthest along n.
            let p = P3::new(
                if n.x >= 0.0 { b.max.x } else { b.min.x },
                if n.y >= 0.0 { b.max.y } else { b.min.y },
                if n.z >= 0.0 { b.max.z } else { b.min.z },
            );
            n.dot(&(p - self.apex)) >= -1e-9
        })
    }
}

/// The cone from `apex` that holds a ball, cut off behind the ball.
#[derive(Debug, Clone, Copy)]
pub struct Cone {
    apex: P3,
    axis: V3,
    sin: f64,
    cos: f64,
    length: f64,
}

impl Cone {
    /// The cone from `apex` around the bounding ball of `b`; `None` when the
    /// apex lies in that ball (then everything may be in the way).
    pub fn around(apex: P3, b: &Aabb) -> Option<Self> {
        let (c, r) = ball(b);
        let to = c - apex;
        let dist = to.norm();
        if dist <= r * 1.0001 {
            return None;
        }
        let sin = r / dist;
        Some(Self {
            apex,
            axis: to / dist,
            sin,
            cos: (1.0 - sin * sin).sqrt(),
            length: dist + r,
        })
    }

    /// False only when the box's ball is clear of the cone or beyond its end.
    pub fn may_touch(&self, b: &Aabb) -> bool {
        let (c, s) = ball(b);
        let v = c - self.apex;
        let x = v.dot(&self.axis);
        if x - s > self.length {
            return false;
        }
        let y = (v - self.axis * x).norm();
        // Distance to the cone's side (an underestimate behind the apex).
        y * self.cos - x * self.sin <= s
    }
}

fn ball(b: &Aabb) -> (P3, f64) {
    (b.center(), 0.5 * (b.max - b.min).norm())
}

/// Indices of the primitives whose bounding boxes pass `keep`, pruning the BVH.
pub fn collect(bvh: &Bvh, keep: impl Fn(&Aabb) -> bool, out: &mut Vec<u32>) {
    out.clear();
    bvh.visit_boxes(&keep, |prim| {
        if keep(&bvh.prims()[prim].aabb()) {
            out.push(prim as u32);
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube(c: [f64; 3], h: f64) -> Aabb {
        Aabb::around(P3::from(c), V3::repeat(h))
    }

    #[test]
    fn frustum_keeps_boxes_on_its_rays_only() {
        let corners = [
            V3::new(-0.1, -0.1, 1.0),
            V3::new(0.1, -0.1, 1.0),
            V3::new(0.1, 0.1, 1.0),
            V3::new(-0.1, 0.1, 1.0),
        ];
        let f = Frustum::through(P3::origin(), corners);
        assert!(f.may_touch(&cube([0.0, 0.0, 5.0], 0.1)));
        assert!(
            f.may_touch(&cube([0.55, 0.0, 5.0], 0.1)),
            "straddles the side"
        );
        assert!(!f.may_touch(&cube([1.0, 0.0, 5.0], 0.1)));
        assert!(
            !f.may_touch(&cube([0.0, 0.0, -5.0], 0.1)),
            "behind the apex"
        );
    }

    #[test]
    fn cone_keeps_what_lies_between_apex_and_ball() {
        let target = cube([0.0, 0.0, 4.0], 0.2);
        let c = Cone::around(P3::origin(), &target).unwrap();
        assert!(c.may_touch(&cube([0.0, 0.0, 2.0], 0.05)));
        assert!(
            c.may_touch(&cube([0.0, 0.0, 4.3], 0.05)),
            "behind but touching the ball"
        );
        assert!(!c.may_touch(&cube([1.0, 0.0, 2.0], 0.05)));
        assert!(!c.may_touch(&cube([0.0, 0.0, 6.0], 0.05)), "past the end");
        assert!(Cone::around(P3::new(0.0, 0.0, 4.1), &target).is_none());
    }
}
