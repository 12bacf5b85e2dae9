//! Label images: 8-bit grey PNGs whose pixel is a class id ([`UNLABELLED`] = none),
//! listed in `label.txt` with the same `timestamp path` lines as `rgb.txt` (the format
//! and its readers are `semlink_rgbd::labels`), and their class histogram.

pub use semlink_rgbd::labels::{
    read_label_index, read_label_png, write_label_png, LabelImage, LABEL_DIR, LABEL_LIST,
};

use crate::classes::{SimClass, UNLABELLED};

/// Pixels per class id in `SimClass` order, plus the unlabelled count last.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ClassCounts {
    pub per_class: [u64; SimClass::COUNT],
    pub unlabelled: u64,
}

impl ClassCounts {
    pub fn of(labels: &[u8]) -> Self {
        let mut hist = [0u64; 256];
        for &l in labels {
            hist[usize::from(l)] += 1;
        }
        let mut c = Self::default();
        c.per_class.copy_from_slice(&hist[..SimClass::COUNT]);
        c.unlabelled = hist[SimClass::COUNT..].iter().sum();
        debug_assert!(hist[usize::from(UNLABELLED)] <= c.unlabelled);
        c
    }

    pub fn add(&mut self, other: &Self) {
        for (a, b) in self.per_class.iter_mut().zip(&other.per_class) {
            *a += b;
        }
        self.unlabelled += other.unlabelled;
    }

    pub fn total(&self) -> u64 {
        self.per_class.iter().sum::<u64>() + self.unlabelled
    }

    /// Share of all pixels per class, in `SimClass::ALL` order.
    pub fn shares(&self) -> Vec<(SimClass, f64)> {
        let total = self.total().max(1) as f64;
        SimClass::ALL
            .iter()
            .zip(&self.per_class)
            .map(|(c, &n)| (*c, n as f64 / total))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_split_classes_and_unlabelled() {
        let c = ClassCounts::of(&[0, 0, 1, 6, 255, 200]);
        assert_eq!(c.per_class, [2, 1, 0, 0, 0, 0, 1]);
        assert_eq!(c.unlabelled, 2);
        assert_eq!(c.total(), 6);
    }
}
