//! The cloud's learned-codec models by `model_id`: `ROOT/<model_id>/` (the layout
//! `--models DIR` serves to edges), each loaded once and shared by every session.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use super::{hex, LearnedModel};
use crate::models::{ModelDir, ModelFileError};
use crate::{CloudError, CloudResult};

pub struct CodecCache {
    models: ModelDir,
    loaded: Mutex<HashMap<String, Arc<LearnedModel>>>,
}

impl CodecCache {
    pub fn new(root: PathBuf) -> Self {
        Self {
            models: ModelDir::new(root),
            loaded: Mutex::new(HashMap::new()),
        }
    }

    /// Models loaded so far.
    pub fn loaded(&self) -> usize {
        self.lock().len()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<String, Arc<LearnedModel>>> {
        self.loaded.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The model an edge announced (`model_id` and the raw SHA-256 of its edge half),
    /// loaded on first use. Refuses an id this cloud does not have and a hash that is
    /// not the one its manifest records. Blocking (file reads, libtorch).
    pub fn resolve(&self, model_id: &str, sha256: &[u8]) -> CloudResult<Arc<LearnedModel>> {
        let cached = self.lock().get(model_id).cloned();
        let model = match cached {
            Some(m) => m,
            None => {
                let manifest = self.models.manifest(model_id).map_err(|e| match e {
                    ModelFileError::NotFound => CloudError::Unsupported(format!(
                        "model `{model_id}` (sha256 {}) is not known to this cloud (no {}/{model_id}/manifest.json)",
                        hex(sha256),
                        self.models.root().display()
                    )),
                    ModelFileError::Corrupt(_) => CloudError::Unsupported(format!(
                        "model `{model_id}` on this cloud does not match its manifest"
                    )),
                })?;
                // A mismatch is refused before loading any weights.
                mismatch(model_id, sha256, &manifest.encoder_sha256)?;
                let model = Arc::new(LearnedModel::load(&self.models.root().join(model_id))?);
                tracing::info!(model = %model_id, dir = %model.dir.display(), "learned codec loaded");
                Arc::clone(self.lock().entry(model_id.to_string()).or_insert(model))
            }
        };
        mismatch(model_id, sha256, &model.encoder_sha256)?;
        Ok(model)
    }
}

fn mismatch(model_id: &str, sha256: &[u8], manifest_hex: &str) -> CloudResult<()> {
    if hex(sha256).eq_ignore_ascii_case(manifest_hex) {
        return Ok(());
    }
    Err(CloudError::Unsupported(format!(
        "model `{model_id}`: the edge's encoder has sha256 {}, this cloud's manifest says {manifest_hex}: \
         refusing a mismatched model (fetch it again from this cloud)",
        if sha256.is_empty() { "(none)".to_string() } else { hex(sha256) }
    )))
}
