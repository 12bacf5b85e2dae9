//! The class list a segmentation model predicts: names and display colours, in id order.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::{NnError, NnResult};

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SemanticClass {
    pub name: String,
    pub color: [u8; 3],
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct ClassList(Vec<SemanticClass>);

impl ClassList {
    pub fn new(classes: Vec<SemanticClass>) -> NnResult<Self> {
        if classes.is_empty() || classes.len() > 255 {
            return Err(NnError::Data(format!(
                "a class list needs 1..=255 classes, got {}",
                classes.len()
            )));
        }
        Ok(Self(classes))
    }

    /// A `classes.txt` as the simulator writes it (`<id> <name> <r> <g> <b>` per line).
    pub fn read(path: &Path) -> NnResult<Self> {
        let classes = semlink_rgbd::labels::read_classes(path)
            .map_err(|e| NnError::invalid(path, e.to_string()))?
            .into_iter()
            .map(|c| SemanticClass {
                name: c.name,
                color: c.rgb,
            })
            .collect();
        Self::new(classes)
    }

    pub fn len(&self) -> usize {
        self.0.len()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    pub fn get(&self, id: usize) -> Option<&SemanticClass> {
        self.0.get(id)
    }

    pub fn iter(&self) -> impl Iterator<Item = &SemanticClass> {
        self.0.iter()
    }

    pub fn names(&self) -> Vec<&str> {
        self.0.iter().map(|c| c.name.as_str()).collect()
    }

    pub fn colors(&self) -> Vec<[u8; 3]> {
        self.0.iter().map(|c| c.color).collect()
    }
}
