//! Accuracy of a mapping run on a labelled dump (the simulator's): the segmentation of
//! every mapped frame, and the map's voxel classes against ground-truth voxels.

use std::path::Path;

use nalgebra::Isometry3;
use serde::Serialize;

use semlink_nn::segment::dataset::{label_index, load_label};
use semlink_nn::segment::{ConfusionMatrix, SegmentationReport};
use semlink_rgbd::tum::TumDump;

use super::mapping::MappingResult;
use crate::fuse::{GroundTruthVoxels, MapAccuracy};
use crate::localize::camera::Camera;
use crate::localize::camera::{UndistortGrid, STEP};
use crate::localize::trajectory::StampedPose;
use crate::{CloudError, CloudResult};

#[derive(Debug, Serialize)]
pub struct LabelEvaluation {
    /// Per-pixel, on the mapper's sampling grid of every mapped frame.
    pub segmentation: SegmentationReport,
    pub map: MapAccuracy,
}

impl LabelEvaluation {
    pub fn table(&self) -> String {
        let mut s = String::from("segmentation of the mapped frames:\n");
        s += &self.segmentation.table();
        s += &format!(
            "map: voxel class accuracy {:.1} % over {} voxels ({:.1} % of {} ground-truth voxels occupied in the map)\n",
            self.map.voxel_class_accuracy * 100.0,
            self.map.compared_voxels,
            self.map.coverage * 100.0,
            self.map.ground_truth_voxels
        );
        s
    }
}

pub fn evaluate_labels(
    dir: &Path,
    result: &MappingResult,
    intrinsics: &semlink_proto::Intrinsics,
    groundtruth: Option<&[StampedPose]>,
    classes_list: &semlink_nn::classes::ClassList,
    max_depth_m: f64,
) -> CloudResult<LabelEvaluation> {
    let gt = groundtruth.ok_or_else(|| {
        CloudError::Internal(format!(
            "{}: labelled but without groundtruth.txt",
            dir.display()
        ))
    })?;
    let gt_at = |stamp: u64| {
        gt.iter()
            .find(|p| p.stamp_ns == stamp)
            .map(|p| p.world_from_camera)
    };
    let dump = TumDump::open(dir)?;
    let labels = label_index(dir)?;
    let map = result.mapper.tree();
    let classes = map.n_classes();
    // The map's world is the first mapped camera's (tracking) or the ground truth's.
    let map_from_gt: Isometry3<f64> = result
        .run
        .frames
        .iter()
        .find_map(|f| Some(f.world_from_camera? * gt_at(f.stamp_ns)?.inverse()))
        .unwrap_or_else(Isometry3::identity);
    let mut confusion = ConfusionMatrix::new(classes);
    let mut voxels = GroundTruthVoxels::new(map.resolution_m(), classes);
    let by_stamp: std::collections::HashMap<u64, usize> = dump
        .associated_stamps()
        .iter()
        .enumerate()
        .map(|(i, s)| (s.0, i))
        .collect();
    let mut camera: Option<(Camera, UndistortGrid)> = None;
    for f in result
        .run
        .frames
        .iter()
        .filter(|f| f.world_from_camera.is_some())
    {
        let (Some(&i), Some(file), Some(pose)) = (
            by_stamp.get(&f.stamp_ns),
            labels.get(&f.stamp_ns),
            gt_at(f.stamp_ns),
        ) else {
            continue;
        };
        let frame = dump.load(i)?;
        let truth = load_label(&dir.join(file), frame.width(), frame.height())?;
        let (cam, grid) = camera.get_or_insert_with(|| {
            let c = Camera::new(intrinsics, frame.width(), frame.height());
            let g = UndistortGrid::new(&c);
            (c, g)
        });
        let (cols, rows) = f.grid;
        let grid_truth: Vec<u8> = (0..rows)
            .flat_map(|r| (0..cols).map(move |c| (c, r)))
            .map(|(c, r)| {
                truth
                    .get_pixel(
                        (c * STEP).min(frame.width() - 1),
                        (r * STEP).min(frame.height() - 1),
                    )
                    .0[0]
            })
            .collect();
        confusion.add(&grid_truth, &f.labels);
        voxels.add_frame(
            cam,
            grid,
            &frame.depth,
            &truth,
            &(map_from_gt * pose),
            max_depth_m,
        );
    }
    let coder = *map.tree().coder();
    let accuracy = voxels.compare(|key| {
        let info = map.query(&coder.point_from_key(key))?;
        if !info.occupied {
            return None;
        }
        info.class.map(|(c, _)| c as usize)
    });
    Ok(LabelEvaluation {
        segmentation: confusion.report(classes_list),
        map: accuracy,
    })
}
