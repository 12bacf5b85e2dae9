//! The simulator's semantic classes and their `classes.txt` (the format is
//! `semlink_rgbd::labels`).

pub use semlink_rgbd::labels::{read_classes, ClassInfo, UNLABELLED};

/// Semantic classes, in id order. The ceiling is labelled [`SimClass::Wall`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum SimClass {
    Floor = 0,
    Wall = 1,
    Chair = 2,
    Table = 3,
    Monitor = 4,
    Person = 5,
    /// Debris on the floor, boxes, bins, plants: "other".
    Clutter = 6,
}

impl SimClass {
    pub const ALL: [SimClass; 7] = [
        SimClass::Floor,
        SimClass::Wall,
        SimClass::Chair,
        SimClass::Table,
        SimClass::Monitor,
        SimClass::Person,
        SimClass::Clutter,
    ];
    pub const COUNT: usize = Self::ALL.len();

    pub fn id(self) -> u8 {
        self as u8
    }

    pub fn from_id(id: u8) -> Option<Self> {
        Self::ALL.get(usize::from(id)).copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            SimClass::Floor => "floor",
            SimClass::Wall => "wall",
            SimClass::Chair => "chair",
            SimClass::Table => "table",
            SimClass::Monitor => "monitor",
            SimClass::Person => "person",
            SimClass::Clutter => "clutter",
        }
    }

    /// Display colour for label visualisations (not the rendered colour).
    pub fn display_rgb(self) -> [u8; 3] {
        match self {
            SimClass::Floor => [128, 64, 128],
            SimClass::Wall => [102, 102, 156],
            SimClass::Chair => [220, 20, 60],
            SimClass::Table => [250, 170, 30],
            SimClass::Monitor => [0, 130, 180],
            SimClass::Person => [220, 220, 0],
            SimClass::Clutter => [107, 142, 35],
        }
    }

    pub fn info(self) -> ClassInfo {
        ClassInfo {
            id: self.id(),
            name: self.name().to_string(),
            rgb: self.display_rgb(),
        }
    }
}

/// The text of `classes.txt` for [`SimClass::ALL`].
pub fn classes_file_text() -> String {
    let mut s =
        String::from("# semantic classes: id name r g b (display colour); label 255 = none\n");
    for c in SimClass::ALL {
        let [r, g, b] = c.display_rgb();
        s.push_str(&format!("{} {} {r} {g} {b}\n", c.id(), c.name()));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_round_trips_through_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("classes.txt");
        std::fs::write(&p, classes_file_text()).unwrap();
        let read = read_classes(&p).unwrap();
        let expected: Vec<ClassInfo> = SimClass::ALL.iter().map(|c| c.info()).collect();
        assert_eq!(read, expected);
        assert_eq!(read[6].name, "clutter");
        for (i, c) in SimClass::ALL.iter().enumerate() {
            assert_eq!(SimClass::from_id(i as u8), Some(*c));
        }
        assert_eq!(SimClass::from_id(7), None);
    }
}
