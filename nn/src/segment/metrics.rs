//! Segmentation accuracy: confusion matrix, per-class IoU, mIoU, pixel accuracy.

use serde::Serialize;

use crate::classes::ClassList;

/// Label value meaning "not labelled" in ground truth (skipped).
pub const IGNORE_LABEL: u8 = 255;

#[derive(Debug, Clone)]
pub struct ConfusionMatrix {
    classes: usize,
    /// `counts[truth * classes + predicted]`
    counts: Vec<u64>,
}

impl ConfusionMatrix {
    pub fn new(classes: usize) -> Self {
        Self {
            classes,
            counts: vec![0; classes * classes],
        }
    }

    /// Adds one labelled frame; ground-truth pixels equal to [`IGNORE_LABEL`] (or out of
    /// range) are skipped.
    pub fn add(&mut self, truth: &[u8], predicted: &[u8]) {
        for (&t, &p) in truth.iter().zip(predicted) {
            let (t, p) = (t as usize, p as usize);
            if t < self.classes && p < self.classes {
                self.counts[t * self.classes + p] += 1;
            }
        }
    }

    pub fn merge(&mut self, other: &ConfusionMatrix) {
        for (a, b) in self.counts.iter_mut().zip(&other.counts) {
            *a += b;
        }
    }

    /// IoU of each class; `None` for a class that is neither in the truth nor predicted.
    pub fn iou(&self) -> Vec<Option<f64>> {
        (0..self.classes)
            .map(|c| {
                let tp = self.counts[c * self.classes + c];
                let truth: u64 = (0..self.classes)
                    .map(|p| self.counts[c * self.classes + p])
                    .sum();
                let pred: u64 = (0..self.classes)
                    .map(|t| self.counts[t * self.classes + c])
                    .sum();
                let union = truth + pred - tp;
                (truth > 0).then(|| tp as f64 / union as f64)
            })
            .collect()
    }

    /// Mean IoU over the classes present in the ground truth.
    pub fn mean_iou(&self) -> f64 {
        let ious: Vec<f64> = self.iou().into_iter().flatten().collect();
        if ious.is_empty() {
            0.0
        } else {
            ious.iter().sum::<f64>() / ious.len() as f64
        }
    }

    pub fn pixel_accuracy(&self) -> f64 {
        let total: u64 = self.counts.iter().sum();
        let right: u64 = (0..self.classes)
            .map(|c| self.counts[c * self.classes + c])
            .sum();
        if total == 0 {
            0.0
        } else {
            right as f64 / total as f64
        }
    }

    pub fn report(&self, classes: &ClassList) -> SegmentationReport {
        SegmentationReport {
            miou: self.mean_iou(),
            pixel_accuracy: self.pixel_accuracy(),
            iou_per_class: classes
                .names()
                .into_iter()
                .zip(self.iou())
                .map(|(n, iou)| (n.to_string(), iou))
                .collect(),
            labelled_pixels: self.counts.iter().sum(),
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct SegmentationReport {
    pub miou: f64,
    pub pixel_accuracy: f64,
    /// In class order; `null` where the class never occurs in the ground truth.
    pub iou_per_class: Vec<(String, Option<f64>)>,
    pub labelled_pixels: u64,
}

impl SegmentationReport {
    pub fn table(&self) -> String {
        let mut s = String::from("class              IoU\n");
        for (name, iou) in &self.iou_per_class {
            match iou {
                Some(v) => s += &format!("{name:<16} {:>6.1} %\n", v * 100.0),
                None => s += &format!("{name:<16}      –  (not in ground truth)\n"),
            }
        }
        s += &format!(
            "mIoU             {:>6.1} %\npixel accuracy   {:>6.1} %  ({} labelled pixels)\n",
            self.miou * 100.0,
            self.pixel_accuracy * 100.0,
            self.labelled_pixels
        );
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iou_of_a_known_confusion() {
        let mut m = ConfusionMatrix::new(3);
        // truth 0 0 0 1 1 2 255 ; predicted 0 0 1 1 1 0 2
        m.add(&[0, 0, 0, 1, 1, 2, 255], &[0, 0, 1, 1, 1, 0, 2]);
        let iou = m.iou();
        assert_eq!(iou[0], Some(2.0 / 4.0)); // tp 2, truth 3, pred 3
        assert_eq!(iou[1], Some(2.0 / 3.0)); // tp 2, truth 2, pred 3
        assert_eq!(iou[2], Some(0.0));
        assert!((m.mean_iou() - (0.5 + 2.0 / 3.0) / 3.0).abs() < 1e-12);
        assert!((m.pixel_accuracy() - 4.0 / 6.0).abs() < 1e-12);
    }
}
