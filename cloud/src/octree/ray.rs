//! Ray traversal: OctoMap's `computeRayKeys` (Amanatides & Woo's 3D DDA),
//! reproduced operation for operation (the same `f32`/`f64` mix) so that a
//! ray visits exactly the cells liboctomap's does.

use super::key::{KeyCoder, VoxelKey};

/// The cells a ray passes through, reused between rays (OctoMap's `KeyRay`).
#[derive(Debug, Clone, Default)]
pub struct KeyRay {
    keys: Vec<VoxelKey>,
}

impl KeyRay {
    pub fn new() -> Self {
        Self::default()
    }

    /// `computeRayKeys(origin, end, ray)`: the cells from the origin's (included)
    /// to the end's (excluded). `false` when either end is outside the tree.
    pub fn compute(&mut self, coder: &KeyCoder, origin: [f32; 3], end: [f32; 3]) -> bool {
        self.keys.clear();
        for_each_ray_key(coder, origin, end, |k| self.keys.push(k))
    }

    pub fn keys(&self) -> &[VoxelKey] {
        &self.keys
    }

    pub fn len(&self) -> usize {
        self.keys.len()
    }

    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }
}

/// `|v|` as OctoMap's `Vector3::norm`: squares summed in `f32`, root in `f64`.
#[inline]
pub fn norm_f32(v: [f32; 3]) -> f64 {
    f64::from(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

#[inline]
pub fn sub_f32(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// The DDA of `computeRayKeys`, calling `visit` for each free cell in order.
#[inline]
pub fn for_each_ray_key(
    coder: &KeyCoder,
    origin: [f32; 3],
    end: [f32; 3],
    mut visit: impl FnMut(VoxelKey),
) -> bool {
    let (Some(key_origin), Some(key_end)) = (coder.key_from_f32(origin), coder.key_from_f32(end))
    else {
        return false;
    };
    if key_origin == key_end {
        return true;
    }
    visit(key_origin);
    let mut direction = sub_f32(end, origin);
    let length = norm_f32(direction) as f32;
    for d in &mut direction {
        *d /= length;
    }
    let resolution = coder.resolution_m();
    let mut step = [0i32; 3];
    let mut t_max = [f64::MAX; 3];
    let mut t_delta = [f64::MAX; 3];
    let mut current = key_origin.0;
    for i in 0..3 {
        step[i] = if direction[i] > 0.0 {
            1
        } else if direction[i] < 0.0 {
            -1
        } else {
            0
        };
        if step[i] != 0 {
            // Corner of the voxel in the ray's direction.
            let border = coder.coord_from_key(current[i])
                + f64::from((f64::from(step[i]) * resolution * 0.5) as f32);
            t_max[i] = (border - f64::from(origin[i])) / f64::from(direction[i]);
            t_delta[i] = resolution / f64::from(direction[i].abs());
        }
    }
    let length = f64::from(length);
    loop {
        let dim = if t_max[0] < t_max[1] {
            if t_max[0] < t_max[2] {
                0
            } else {
                2
            }
        } else if t_max[1] < t_max[2] {
            1
        } else {
            2
        };
        current[dim] = current[dim].wrapping_add_signed(step[dim] as i16);
        t_max[dim] += t_delta[dim];
        if current == key_end.0 {
            return true;
        }
        // Past the end point without reaching its cell (discretisation error):
        // OctoMap stops here too.
        if t_max[0].min(t_max[1]).min(t_max[2]) > length {
            return true;
        }
        visit(VoxelKey(current));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Printed by liboctomap 1.9.7 (`OcTree(0.05).computeRayKeys` from
    /// (0.01, 0.02, 0.03) to (0.33, -0.21, 0.12)) in a one-off C++ program.
    const OCTOMAP_RAY: [[u16; 3]; 13] = [
        [32768, 32768, 32768],
        [32768, 32767, 32768],
        [32769, 32767, 32768],
        [32769, 32767, 32769],
        [32770, 32767, 32769],
        [32770, 32766, 32769],
        [32771, 32766, 32769],
        [32771, 32765, 32769],
        [32772, 32765, 32769],
        [32772, 32764, 32769],
        [32773, 32764, 32769],
        [32773, 32764, 32770],
        [32774, 32764, 32770],
    ];

    #[test]
    fn matches_liboctomaps_ray() {
        let coder = KeyCoder::new(0.05);
        let mut ray = KeyRay::new();
        assert!(ray.compute(&coder, [0.01, 0.02, 0.03], [0.33, -0.21, 0.12]));
        let got: Vec<[u16; 3]> = ray.keys().iter().map(|k| k.0).collect();
        assert_eq!(got, OCTOMAP_RAY);
    }

    /// Brute force: sample the segment densely; every sampled cell except the
    /// end cell must be on the ray, and the ray must be a 6-connected path of
    /// cells the segment passes through (or grazes).
    #[test]
    fn ray_keys_are_the_cells_the_segment_crosses() {
        let coder = KeyCoder::new(0.05);
        let mut rand = super::super::test_rand::uniform(0x2545_f491_4f6c_dd1d);
        let mut ray = KeyRay::new();
        for _ in 0..500 {
            let o = [0, 1, 2].map(|_| (rand() * 4.0 - 2.0) as f32);
            let e = [0, 1, 2].map(|_| (rand() * 4.0 - 2.0) as f32);
            assert!(ray.compute(&coder, o, e));
            let keys = ray.keys();
            let end_key = coder.key_from_f32(e).expect("in range");
            let origin_key = coder.key_from_f32(o).expect("in range");
            if origin_key == end_key {
                assert!(keys.is_empty());
                continue;
            }
            assert_eq!(keys[0], origin_key);
            assert!(!keys.contains(&end_key));
            for w in keys.windows(2) {
                let d: i32 = (0..3)
                    .map(|i| (i32::from(w[0].0[i]) - i32::from(w[1].0[i])).abs())
                    .sum();
                assert_eq!(d, 1, "not 6-connected: {:?}", w);
            }
            let set: std::collections::HashSet<VoxelKey> = keys.iter().copied().collect();
            assert_eq!(set.len(), keys.len(), "a cell visited twice");
            let n = 2000;
            let mut missed = 0;
            for s in 0..n {
                let t = f64::from(s) / f64::from(n);
                let p = [0, 1, 2].map(|i| f64::from(o[i]) + t * f64::from(e[i] - o[i]));
                let k = coder.key_from_xyz(p[0], p[1], p[2]).expect("in range");
                if k != end_key && !set.contains(&k) {
                    missed += 1;
                }
            }
            // Samples within float noise of a cell corner may land in a
            // neighbour the exact segment only touches.
            assert!(missed <= 2, "{missed} samples off the ray {o:?} -> {e:?}");
        }
    }

    #[test]
    fn out_of_range_rays_are_refused() {
        let coder = KeyCoder::new(0.01);
        let mut ray = KeyRay::new();
        assert!(!ray.compute(&coder, [0.0; 3], [400.0, 0.0, 0.0]));
        assert!(ray.is_empty());
    }
}
