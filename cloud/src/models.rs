//! The models the cloud hands to edges: `MODELS/<id>/manifest.json` and the
//! encoder file it names, served at `GET /models/<id>/<file>` behind the same
//! bearer token as the uplink. Only the files a valid manifest names are
//! served, and only if their hash still matches it: the edge checks too, but
//! a corrupt model should fail here, loudly, not on a robot.

use std::path::{Path, PathBuf};

use semlink_proto::manifest::{is_plain_name, ModelManifest};

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ModelFileError {
    #[error("no such model or file")]
    NotFound,
    #[error("model {0} on the server does not match its manifest")]
    Corrupt(String),
}

#[derive(Debug, Clone)]
pub struct ModelDir {
    root: PathBuf,
}

impl ModelDir {
    pub fn new(root: PathBuf) -> Self {
        Self { root }
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn manifest(&self, id: &str) -> Result<ModelManifest, ModelFileError> {
        if !is_plain_name(id) {
            return Err(ModelFileError::NotFound);
        }
        let m = ModelManifest::load(&self.root.join(id).join("manifest.json"))
            .map_err(|_| ModelFileError::NotFound)?;
        if m.model_id != id {
            return Err(ModelFileError::Corrupt(id.into()));
        }
        Ok(m)
    }

    /// The bytes of `file` of model `id`, with its content type.
    pub fn read(&self, id: &str, file: &str) -> Result<(Vec<u8>, &'static str), ModelFileError> {
        let manifest = self.manifest(id)?;
        let dir = self.root.join(id);
        if file == "manifest.json" {
            let bytes =
                std::fs::read(dir.join("manifest.json")).map_err(|_| ModelFileError::NotFound)?;
            return Ok((bytes, "application/json"));
        }
        if file != manifest.encoder_file {
            return Err(ModelFileError::NotFound);
        }
        let bytes = std::fs::read(dir.join(file)).map_err(|_| ModelFileError::NotFound)?;
        if !manifest.matches(&bytes) {
            tracing::error!(
                model = id,
                file,
                "model file does not match its manifest; not serving it"
            );
            return Err(ModelFileError::Corrupt(id.into()));
        }
        Ok((bytes, "application/octet-stream"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn serves_only_what_the_manifest_names_and_verifies() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path().join("m1");
        std::fs::create_dir_all(&dir).expect("mkdir");
        let m = ModelManifest::describe("m1", "encoder.onnx", b"weights");
        std::fs::write(
            dir.join("manifest.json"),
            serde_json::to_vec(&m).expect("json"),
        )
        .expect("write");
        std::fs::write(dir.join("encoder.onnx"), b"weights").expect("write");
        std::fs::write(dir.join("secret.txt"), b"no").expect("write");
        let models = ModelDir::new(tmp.path().to_path_buf());
        assert_eq!(
            models.read("m1", "encoder.onnx").expect("served").0,
            b"weights"
        );
        assert!(models.read("m1", "manifest.json").is_ok());
        assert_eq!(
            models.read("m1", "secret.txt"),
            Err(ModelFileError::NotFound)
        );
        assert_eq!(
            models.read("..", "manifest.json"),
            Err(ModelFileError::NotFound)
        );
        assert_eq!(
            models.read("m2", "manifest.json"),
            Err(ModelFileError::NotFound)
        );
        std::fs::write(dir.join("encoder.onnx"), b"weightz").expect("write");
        assert_eq!(
            models.read("m1", "encoder.onnx"),
            Err(ModelFileError::Corrupt("m1".into()))
        );
    }
}
