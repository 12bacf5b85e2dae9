//! Matching by projection (ORB-SLAM's `SearchByProjection`): map points are
//! projected with a predicted pose (the motion model's, or a PnP pose) and
//! matched to the frame's keypoints within a window around the projection,
//! instead of against every keypoint of a keyframe. A fast rotation moves the
//! whole image, so a window around the prediction finds matches that a ratio
//! test over all keypoints rejects as ambiguous.

use nalgebra::{Isometry3, Point2};

use super::map_points::MapPoint;
use crate::localize::camera::Pinhole;
use crate::localize::descriptor_match::{with_popcnt, Descriptor};

/// ORB-SLAM's `TH_HIGH`: the largest descriptor distance accepted.
pub const MAX_DISTANCE: u32 = 100;
/// Best over second best within a window (ORB-SLAM's 0.8 for tracking).
const RATIO: f32 = 0.8;

/// Keypoints bucketed on a pixel grid, for window queries.
pub struct KeypointGrid {
    cell: f64,
    cols: usize,
    rows: usize,
    cells: Vec<Vec<u32>>,
}

impl KeypointGrid {
    pub fn new(keypoints: &[Point2<f64>], width: u32, height: u32) -> Self {
        let cell = 16.0;
        let cols = (f64::from(width) / cell).ceil().max(1.0) as usize;
        let rows = (f64::from(height) / cell).ceil().max(1.0) as usize;
        let mut cells = vec![Vec::new(); cols * rows];
        for (i, k) in keypoints.iter().enumerate() {
            if let Some(c) = Self::index(cell, cols, rows, k) {
                cells[c].push(i as u32);
            }
        }
        Self {
            cell,
            cols,
            rows,
            cells,
        }
    }

    fn index(cell: f64, cols: usize, rows: usize, p: &Point2<f64>) -> Option<usize> {
        let (cx, cy) = ((p.x / cell).floor(), (p.y / cell).floor());
        (cx >= 0.0 && cy >= 0.0 && (cx as usize) < cols && (cy as usize) < rows)
            .then(|| cy as usize * cols + cx as usize)
    }

    /// Keypoints in the square window of half-size `r` around `p`.
    pub fn within(&self, p: &Point2<f64>, r: f64) -> impl Iterator<Item = usize> + '_ {
        let clamp = |v: f64, n: usize| (v / self.cell).floor().clamp(0.0, (n - 1) as f64) as usize;
        let (x0, x1) = (clamp(p.x - r, self.cols), clamp(p.x + r, self.cols));
        let (y0, y1) = (clamp(p.y - r, self.rows), clamp(p.y + r, self.rows));
        (y0..=y1)
            .flat_map(move |y| (x0..=x1).map(move |x| y * self.cols + x))
            .flat_map(move |c| self.cells[c].iter().map(|&i| i as usize))
    }
}

/// The frame side of a match: undistorted keypoints, their descriptors and levels.
pub struct FrameKeypoints<'a> {
    pub undistorted: &'a [Point2<f64>],
    pub bits: &'a [Descriptor],
    pub levels: &'a [u8],
    pub grid: &'a KeypointGrid,
    pub width: u32,
    pub height: u32,
}

/// `(point id, keypoint)` matches of the points `ids` projected with
/// `camera_from_world`, each keypoint used once (its best point wins).
pub fn match_by_projection(
    cam: &Pinhole,
    camera_from_world: &Isometry3<f64>,
    points: &[MapPoint],
    ids: &[usize],
    frame: &FrameKeypoints,
    radius_px: f64,
) -> Vec<(usize, usize)> {
    with_popcnt(|| match_in_windows(cam, camera_from_world, (points, ids), frame, radius_px))
}

#[inline(always)]
fn match_in_windows(
    cam: &Pinhole,
    camera_from_world: &Isometry3<f64>,
    (points, ids): (&[MapPoint], &[usize]),
    frame: &FrameKeypoints,
    radius_px: f64,
) -> Vec<(usize, usize)> {
    // keypoint → (distance, point id)
    let mut best: Vec<Option<(u32, usize)>> = vec![None; frame.undistorted.len()];
    for &id in ids {
        let Some(point) = points.get(id) else {
            continue;
        };
        let p = camera_from_world * point.position;
        let Some(px) = cam.project(&p) else {
            continue;
        };
        if px.x < 0.0
            || px.y < 0.0
            || px.x >= f64::from(frame.width)
            || px.y >= f64::from(frame.height)
        {
            continue;
        }
        let r = radius_px * 1.2f64.powi(i32::from(point.level.min(8)));
        let (mut first, mut second, mut at) = (u32::MAX, u32::MAX, None);
        for k in frame.grid.within(&px, r) {
            let level = i32::from(frame.levels[k]);
            // A keypoint more than one pyramid level from the point's is another feature.
            if (level - i32::from(point.level)).abs() > 1 {
                continue;
            }
            let q = frame.undistorted[k];
            if (q.x - px.x).abs() > r || (q.y - px.y).abs() > r {
                continue;
            }
            let d = point.distance(&frame.bits[k]);
            if d < first {
                second = first;
                first = d;
                at = Some(k);
            } else if d < second {
                second = d;
            }
        }
        let Some(k) = at else {
            continue;
        };
        if first > MAX_DISTANCE || (second != u32::MAX && first as f32 > RATIO * second as f32) {
            continue;
        }
        if best[k].is_none_or(|(d, _)| first < d) {
            best[k] = Some((first, id));
        }
    }
    best.iter()
        .enumerate()
        .filter_map(|(k, b)| b.map(|(_, id)| (id, k)))
        .collect()
}

/// Fewer matches by projection than this: the motion changed more than the
/// window allows, and matching again in a window twice as wide is cheaper than
/// the keyframe's descriptor matches and PnP RANSAC that would follow
/// (ORB-SLAM doubles its window below 20 matches)...
pub const WIDEN_BELOW_MATCHES: usize = 100;
/// ...and the wider window's matches are taken when there are this many times
/// as many: on the shaken sim sequences, whose sparse texture gives few matches
/// anywhere, doubling adds a few percent (ambiguous ones), while on fr1/rpy at
/// stride 3 a turn the prediction missed gives 2.5-3x as many.
pub const WIDENED_GAIN: usize = 2;

/// Matches by projection (`match_in(radius)`, [`match_by_projection`]) in
/// `radius_px`, and again in a window twice as wide when that finds too few
/// ([`WIDEN_BELOW_MATCHES`], [`WIDENED_GAIN`]): the matches and whether they
/// are the wider window's.
pub fn widened_if_missed(
    radius_px: f64,
    match_in: impl Fn(f64) -> Vec<(usize, usize)>,
) -> (Vec<(usize, usize)>, bool) {
    let found = match_in(radius_px);
    if found.len() >= WIDEN_BELOW_MATCHES {
        return (found, false);
    }
    let wider = match_in(2.0 * radius_px);
    tracing::trace!(
        matches = found.len(),
        wider = wider.len(),
        "few matches by projection: window doubled"
    );
    if wider.len() >= WIDENED_GAIN * found.len().max(1) {
        (wider, true)
    } else {
        (found, false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::localize::camera::VIRTUAL_BASELINE_M;
    use crate::localize::features::OrbExtractor;
    use nalgebra::{Point3, Vector3};

    const W: u32 = 640;
    const H: u32 = 480;

    fn camera() -> Pinhole {
        Pinhole {
            fx: 525.0,
            fy: 525.0,
            cx: 319.5,
            cy: 239.5,
            bf: 525.0 * VIRTUAL_BASELINE_M,
        }
    }

    /// A textured wall at z = 2 m (world), seen from `world_from_camera`:
    /// the intensity and the world point of every pixel.
    fn render(world_from_camera: &Isometry3<f64>) -> (image::GrayImage, Vec<Option<Point3<f64>>>) {
        let cam = camera();
        let mut img = image::GrayImage::new(W, H);
        let mut points = vec![None; (W * H) as usize];
        for v in 0..H {
            for u in 0..W {
                let dir = Vector3::new(
                    (f64::from(u) - cam.cx) / cam.fx,
                    (f64::from(v) - cam.cy) / cam.fy,
                    1.0,
                );
                let o = world_from_camera.translation.vector;
                let d = world_from_camera.rotation * dir;
                let t = (2.0 - o.z) / d.z;
                let p = Point3::from(o + d * t);
                // Blobs of several sizes: corners at every scale for ORB.
                let (x, y) = (p.x * 40.0, p.y * 40.0);
                let f = (x.sin() * y.cos()
                    + (1.7 * x + 0.3).cos() * (2.3 * y).sin()
                    + (0.31 * x * y).sin())
                .tanh();
                let checker = if ((p.x * 6.0).floor() + (p.y * 6.0).floor()) as i64 % 2 == 0 {
                    40.0
                } else {
                    0.0
                };
                img.put_pixel(
                    u,
                    v,
                    image::Luma([(100.0 + 80.0 * f + checker).clamp(0.0, 255.0) as u8]),
                );
                points[(v * W + u) as usize] = Some(p);
            }
        }
        (img, points)
    }

    /// Two views of the wall ~3 degrees and 3 cm apart, as fr1/rpy moves in
    /// a frame: map points from the first view's keypoints, and the second
    /// view's keypoints with their grid.
    struct TwoViews {
        second: Isometry3<f64>,
        points: Vec<MapPoint>,
        keypoints: crate::localize::features::Features,
        grid: KeypointGrid,
    }

    impl TwoViews {
        fn new() -> Self {
            let mut orb = OrbExtractor::new(1000).expect("orb");
            let second = Isometry3::new(
                Vector3::new(0.03, -0.01, 0.0),
                Vector3::new(0.02, -0.045, 0.03),
            );
            let (img1, world1) = render(&Isometry3::identity());
            let (img2, _) = render(&second);
            let f1 = orb.extract(&img1).expect("orb");
            let f2 = orb.extract(&img2).expect("orb");
            let points = f1
                .keypoints
                .iter()
                .enumerate()
                .filter_map(|(k, p)| {
                    let position = world1[(p.y.round() as u32 * W + p.x.round() as u32) as usize]?;
                    Some(MapPoint {
                        position,
                        descriptors: vec![f1.bits[k]],
                        level: f1.levels[k],
                        anchor: 0,
                        observations: vec![(0, k)],
                    })
                })
                .collect();
            let grid = KeypointGrid::new(&f2.keypoints, W, H);
            Self {
                second,
                points,
                keypoints: f2,
                grid,
            }
        }

        fn frame(&self) -> FrameKeypoints<'_> {
            FrameKeypoints {
                undistorted: &self.keypoints.keypoints,
                bits: &self.keypoints.bits,
                levels: &self.keypoints.levels,
                grid: &self.grid,
                width: W,
                height: H,
            }
        }

        /// Matches whose keypoint is within 3 px of where the point truly projects.
        fn correct(&self, found: &[(usize, usize)]) -> usize {
            let cam = camera();
            found
                .iter()
                .filter(|&&(id, k)| {
                    let truth = cam.project(&(self.second.inverse() * self.points[id].position));
                    truth.is_some_and(|t| (t - self.keypoints.keypoints[k]).norm() < 3.0)
                })
                .count()
        }
    }

    #[test]
    fn points_projected_with_a_predicted_pose_find_their_keypoints() {
        let cam = camera();
        let views = TwoViews::new();
        let (second, points) = (views.second, &views.points);
        let ids: Vec<usize> = (0..points.len()).collect();
        let frame = views.frame();
        // The motion model's guess: right but for 1 cm and half a degree.
        let predicted =
            second * Isometry3::new(Vector3::new(0.01, 0.0, 0.0), Vector3::new(0.0, 0.008, 0.0));
        let matches = match_by_projection(&cam, &predicted.inverse(), points, &ids, &frame, 15.0);
        let correct = views.correct(&matches);
        assert!(
            matches.len() >= 150,
            "{} matches of {} points",
            matches.len(),
            points.len()
        );
        assert!(
            correct * 10 >= matches.len() * 9,
            "{correct} of {} correct",
            matches.len()
        );
        // Each keypoint is used once.
        let mut used: Vec<usize> = matches.iter().map(|m| m.1).collect();
        used.sort_unstable();
        used.dedup();
        assert_eq!(used.len(), matches.len());
        // Projected with a pose 10 degrees off, the windows miss.
        let wrong = second * Isometry3::new(Vector3::zeros(), Vector3::new(0.0, 0.17, 0.0));
        let lost = match_by_projection(&cam, &wrong.inverse(), points, &ids, &frame, 15.0);
        let wrong_correct = views.correct(&lost);
        assert!(wrong_correct * 5 < correct, "{wrong_correct} vs {correct}");
    }

    #[test]
    fn a_turn_the_prediction_missed_is_found_in_a_wider_window() {
        let cam = camera();
        let views = TwoViews::new();
        let frame = views.frame();
        // A third of the points: a local map a few keyframes old, as fr1/rpy's.
        let ids: Vec<usize> = (0..views.points.len()).step_by(3).collect();
        let at = |pose: Isometry3<f64>, ids: &[usize]| {
            widened_if_missed(15.0, |r| {
                match_by_projection(&cam, &pose.inverse(), &views.points, ids, &frame, r)
            })
        };
        // A good prediction keeps the usual window.
        let (good, widened) = at(views.second, &ids);
        assert!(
            !widened && good.len() >= WIDEN_BELOW_MATCHES,
            "{}",
            good.len()
        );
        // 4.6 degrees off (~40 px at this focal length): the usual windows
        // miss most points, the doubled ones find them.
        let off = views.second * Isometry3::new(Vector3::zeros(), Vector3::new(0.0, 0.08, 0.0));
        let narrow = match_by_projection(&cam, &off.inverse(), &views.points, &ids, &frame, 15.0);
        let (wide, widened) = at(off, &ids);
        assert!(widened, "{} then {}", narrow.len(), wide.len());
        assert!(
            views.correct(&wide) >= 3 * views.correct(&narrow),
            "{} correct of {} against {} of {}",
            views.correct(&wide),
            wide.len(),
            views.correct(&narrow),
            narrow.len()
        );
        // Too few points for the usual count anywhere (the sparse sim scenes):
        // a wider window adds little and the usual one's matches stay.
        let sparse: Vec<usize> = (0..views.points.len()).step_by(8).collect();
        let (few, widened) = at(views.second, &sparse);
        assert!(few.len() < WIDEN_BELOW_MATCHES, "{}", few.len());
        assert!(!widened, "{} matches", few.len());
    }
}
