//! Class colours.

use serde::{Deserialize, Serialize};

/// Colour of occupied cells that carry no class (occupancy-only insertion).
pub const UNLABELLED: [u8; 3] = [128, 128, 128];

/// One colour per class.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Palette {
    colors: Vec<[u8; 3]>,
}

impl Palette {
    pub fn new(colors: Vec<[u8; 3]>) -> Self {
        Self { colors }
    }

    /// The PASCAL VOC colour map (the one VOC, Cityscapes-style label PNGs and
    /// most segmentation tools use): class bits spread over the colour bits.
    /// Class 0 (background) is black; no class is pure white, which OctoMap's
    /// `ColorOcTree` reads as "no colour".
    pub fn pascal(n_classes: usize) -> Self {
        let colors = (0..n_classes)
            .map(|i| {
                let mut c = i;
                let mut rgb = [0u8; 3];
                for j in 0..8 {
                    for (k, v) in rgb.iter_mut().enumerate() {
                        *v |= (((c >> k) & 1) as u8) << (7 - j);
                    }
                    c >>= 3;
                }
                rgb
            })
            .collect();
        Self { colors }
    }

    pub fn len(&self) -> usize {
        self.colors.len()
    }

    pub fn is_empty(&self) -> bool {
        self.colors.is_empty()
    }

    pub fn colors(&self) -> &[[u8; 3]] {
        &self.colors
    }

    /// The class's colour; classes past the palette's end are grey.
    pub fn color(&self, class: u16) -> [u8; 3] {
        self.colors
            .get(usize::from(class))
            .copied()
            .unwrap_or(UNLABELLED)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pascal_colours_are_the_voc_ones() {
        let p = Palette::pascal(21);
        assert_eq!(p.color(0), [0, 0, 0]);
        assert_eq!(p.color(1), [128, 0, 0]);
        assert_eq!(p.color(2), [0, 128, 0]);
        assert_eq!(p.color(15), [192, 128, 128]); // person
        assert_eq!(p.color(20), [0, 64, 128]);
        assert_eq!(p.color(99), UNLABELLED);
    }
}
