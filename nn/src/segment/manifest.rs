//! The segmentation model's manifest: architecture, input, classes, training data, measured
//! accuracy and the weights' SHA-256 (a model whose weights differ is refused).

use std::path::{Path, PathBuf};

use semlink_proto::manifest::{is_plain_name, sha256_hex};
use serde::{Deserialize, Serialize};

use super::net::SctNetConfig;
use crate::classes::{ClassList, SemanticClass};
use crate::{NnError, NnResult};

pub const MANIFEST_FILE: &str = "manifest.json";

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegModelManifest {
    pub model_id: String,
    pub architecture: String,
    pub config: SctNetConfig,
    pub input_width: u32,
    pub input_height: u32,
    pub classes: Vec<SemanticClass>,
    pub weights_file: String,
    pub weights_sha256: String,
    pub weights_bytes: u64,
    /// What it was trained on, how long: free text and figures for the reader.
    #[serde(default)]
    pub training: serde_json::Value,
    /// Accuracy measured on held-out data when it was shipped.
    #[serde(default)]
    pub evaluation: serde_json::Value,
}

impl SegModelManifest {
    pub fn read(dir: &Path) -> NnResult<Self> {
        let path = dir.join(MANIFEST_FILE);
        let text = std::fs::read(&path).map_err(|e| NnError::io(&path, e))?;
        let m: Self =
            serde_json::from_slice(&text).map_err(|e| NnError::invalid(&path, e.to_string()))?;
        if m.architecture != "sctnet" {
            return Err(NnError::invalid(
                &path,
                format!("architecture `{}` is not `sctnet`", m.architecture),
            ));
        }
        if !is_plain_name(&m.weights_file) {
            return Err(NnError::invalid(
                &path,
                "weights_file must be a plain file name",
            ));
        }
        if m.classes.len() != m.config.num_classes as usize {
            return Err(NnError::invalid(
                &path,
                format!(
                    "{} classes listed for a net with {} outputs",
                    m.classes.len(),
                    m.config.num_classes
                ),
            ));
        }
        if !(32..=4096).contains(&m.input_width) || !(32..=4096).contains(&m.input_height) {
            return Err(NnError::invalid(
                &path,
                "input size must be within 32..=4096",
            ));
        }
        Ok(m)
    }

    /// The weights file, after checking its size and SHA-256 against the manifest.
    pub fn verified_weights(&self, dir: &Path) -> NnResult<PathBuf> {
        let path = dir.join(&self.weights_file);
        let bytes = std::fs::read(&path).map_err(|e| NnError::io(&path, e))?;
        let hash = sha256_hex(&bytes);
        if bytes.len() as u64 != self.weights_bytes || hash != self.weights_sha256 {
            return Err(NnError::invalid(
                &path,
                format!(
                    "weights do not match the manifest: {} bytes sha256 {hash}, manifest says {} bytes sha256 {}",
                    bytes.len(),
                    self.weights_bytes,
                    self.weights_sha256
                ),
            ));
        }
        Ok(path)
    }

    pub fn class_list(&self) -> NnResult<ClassList> {
        ClassList::new(self.classes.clone())
    }

    pub fn write(&self, dir: &Path) -> NnResult<()> {
        let path = dir.join(MANIFEST_FILE);
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| NnError::invalid(&path, e.to_string()))?;
        std::fs::write(&path, text + "\n").map_err(|e| NnError::io(&path, e))
    }
}
