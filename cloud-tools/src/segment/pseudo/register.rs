//! Depth-to-colour registration by a pixel shift. 7-Scenes publishes depth that is not
//! registered to colour and no extrinsics; at room distances the offset between the
//! two Kinect cameras is close to a constant image shift, so it is estimated from the
//! data: the shift that puts the depth discontinuities on the strongest colour edges.

use image::{GrayImage, RgbImage};
use semlink_rgbd::DepthImage;

/// Colour pixel (u, v) sees what depth pixel (u − dx, v − dy) sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct PixelShift {
    pub dx: i32,
    pub dy: i32,
}

const SEARCH_PX: i32 = 24;

/// Depth discontinuities: neighbours both valid and more than 5 % apart in depth.
fn depth_edges(depth: &DepthImage) -> Vec<(i32, i32)> {
    let (w, h) = depth.dimensions();
    let mut out = Vec::new();
    for v in 1..h - 1 {
        for u in 1..w - 1 {
            let z = depth.get_pixel(u, v)[0] as i32;
            if z == 0 {
                continue;
            }
            let r = depth.get_pixel(u + 1, v)[0] as i32;
            let b = depth.get_pixel(u, v + 1)[0] as i32;
            let jump = |o: i32| o > 0 && (o - z).abs() * 20 > z.min(o);
            if jump(r) || jump(b) {
                out.push((u as i32, v as i32));
            }
        }
    }
    out
}

fn gradient_magnitude(rgb: &RgbImage) -> GrayImage {
    let grey = semlink_rgbd::frame::luma(rgb);
    let (w, h) = grey.dimensions();
    let mut g = GrayImage::new(w, h);
    for v in 1..h - 1 {
        for u in 1..w - 1 {
            let p = |x: u32, y: u32| grey.get_pixel(x, y)[0] as i32;
            let gx = p(u + 1, v) - p(u - 1, v);
            let gy = p(u, v + 1) - p(u, v - 1);
            g.put_pixel(
                u,
                v,
                image::Luma([((gx.abs() + gy.abs()) / 2).min(255) as u8]),
            );
        }
    }
    g
}

/// Accumulates, over frames, the colour-edge strength at every candidate shift of the
/// depth edges.
#[derive(Debug, Clone)]
pub struct ShiftEstimator {
    scores: Vec<u64>,
    frames: usize,
}

impl Default for ShiftEstimator {
    fn default() -> Self {
        let side = (2 * SEARCH_PX + 1) as usize;
        Self {
            scores: vec![0; side * side],
            frames: 0,
        }
    }
}

impl ShiftEstimator {
    pub fn add(&mut self, rgb: &RgbImage, depth: &DepthImage) {
        if rgb.dimensions() != depth.dimensions() {
            return;
        }
        let grad = gradient_magnitude(rgb);
        let (w, h) = (grad.width() as i32, grad.height() as i32);
        let edges = depth_edges(depth);
        let side = 2 * SEARCH_PX + 1;
        for dy in -SEARCH_PX..=SEARCH_PX {
            for dx in -SEARCH_PX..=SEARCH_PX {
                let mut sum = 0u64;
                for &(u, v) in edges.iter().step_by(3) {
                    let (x, y) = (u + dx, v + dy);
                    if x >= 0 && y >= 0 && x < w && y < h {
                        sum += grad.get_pixel(x as u32, y as u32)[0] as u64;
                    }
                }
                self.scores[((dy + SEARCH_PX) * side + dx + SEARCH_PX) as usize] += sum;
            }
        }
        self.frames += 1;
    }

    /// The best shift; the identity when no frame was added.
    pub fn best(&self) -> PixelShift {
        if self.frames == 0 {
            return PixelShift::default();
        }
        let side = 2 * SEARCH_PX + 1;
        let (i, _) = self
            .scores
            .iter()
            .enumerate()
            .max_by_key(|&(i, s)| {
                // Ties (flat images) go to the smallest shift.
                let (dx, dy) = (i as i32 % side - SEARCH_PX, i as i32 / side - SEARCH_PX);
                (*s, std::cmp::Reverse(dx.abs() + dy.abs()))
            })
            .unwrap_or((0, &0));
        PixelShift {
            dx: i as i32 % side - SEARCH_PX,
            dy: i as i32 / side - SEARCH_PX,
        }
    }
}

/// `img` moved by `shift` (colour coordinates), `fill` where nothing maps.
pub fn shift_image<P: image::Pixel>(
    img: &image::ImageBuffer<P, Vec<P::Subpixel>>,
    shift: PixelShift,
    fill: P,
) -> image::ImageBuffer<P, Vec<P::Subpixel>> {
    let (w, h) = img.dimensions();
    image::ImageBuffer::from_fn(w, h, |u, v| {
        let (x, y) = (u as i32 - shift.dx, v as i32 - shift.dy);
        if x >= 0 && y >= 0 && x < w as i32 && y < h as i32 {
            *img.get_pixel(x as u32, y as u32)
        } else {
            fill
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_known_shift() {
        // A bright square on a dark background; depth has the square 5 px left, 3 px up.
        let rgb = RgbImage::from_fn(96, 80, |u, v| {
            if (30..60).contains(&u) && (20..50).contains(&v) {
                image::Rgb([220, 200, 180])
            } else {
                image::Rgb([20, 30, 40])
            }
        });
        let depth = DepthImage::from_fn(96, 80, |u, v| {
            if (25..55).contains(&u) && (17..47).contains(&v) {
                image::Luma([5000])
            } else {
                image::Luma([10000])
            }
        });
        let mut est = ShiftEstimator::default();
        est.add(&rgb, &depth);
        // An edge lies between two pixels: the shift is found to within one.
        let best = est.best();
        assert!(
            (best.dx - 5).abs() <= 1 && (best.dy - 3).abs() <= 1,
            "{best:?}"
        );
        let est_none = ShiftEstimator::default();
        assert_eq!(est_none.best(), PixelShift::default());
        let moved = shift_image(&depth, PixelShift { dx: 5, dy: 3 }, image::Luma([0]));
        assert_eq!(moved.get_pixel(30, 20)[0], 5000);
        assert_eq!(moved.get_pixel(29, 20)[0], 10000);
        assert_eq!(moved.get_pixel(2, 1)[0], 0);
    }
}
