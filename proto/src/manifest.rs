//! The model manifest: the shared "knowledge base" of edge and cloud. The
//! cloud serves it beside the edge half of the model; the edge checks the
//! file's SHA-256 against it (and against its own pin) before use, and sends
//! the hash in its session hello so that the cloud refuses a mismatch.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    #[error("{path}: {why}")]
    Io { path: String, why: String },
    #[error("manifest: {0}")]
    Invalid(String),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelManifest {
    pub model_id: String,
    /// The edge half (ONNX), relative to the manifest.
    pub encoder_file: String,
    /// Lower-case hex SHA-256 of `encoder_file`: the model's identity on the wire.
    pub encoder_sha256: String,
    pub encoder_bytes: u64,
    /// Architecture, codebook size, training data, test PSNR, ...
    #[serde(default, flatten)]
    pub details: BTreeMap<String, serde_json::Value>,
}

/// A file or id name safe to join to a directory (no separators, no `..`).
pub fn is_plain_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 128
        && name != "."
        && name != ".."
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The hex hash as bytes, for `SessionHello.model_sha256`.
pub fn hex_to_bytes(hex: &str) -> Option<Vec<u8>> {
    if !hex.len().is_multiple_of(2) {
        return None;
    }
    (0..hex.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(hex.get(i..i + 2)?, 16).ok())
        .collect()
}

impl ModelManifest {
    pub fn from_json(bytes: &[u8]) -> Result<Self, ManifestError> {
        let m: Self =
            serde_json::from_slice(bytes).map_err(|e| ManifestError::Invalid(e.to_string()))?;
        m.validate()?;
        Ok(m)
    }

    pub fn load(path: &Path) -> Result<Self, ManifestError> {
        let bytes = std::fs::read(path).map_err(|e| ManifestError::Io {
            path: path.display().to_string(),
            why: e.to_string(),
        })?;
        Self::from_json(&bytes)
            .map_err(|e| ManifestError::Invalid(format!("{}: {e}", path.display())))
    }

    pub fn validate(&self) -> Result<(), ManifestError> {
        if !is_plain_name(&self.model_id) {
            return Err(ManifestError::Invalid(format!(
                "model_id {:?} is not a plain name",
                self.model_id
            )));
        }
        if !is_plain_name(&self.encoder_file) {
            return Err(ManifestError::Invalid(format!(
                "encoder_file {:?} is not a plain file name",
                self.encoder_file
            )));
        }
        if self.encoder_sha256.len() != 64 || hex_to_bytes(&self.encoder_sha256).is_none() {
            return Err(ManifestError::Invalid(
                "encoder_sha256 must be 64 hex digits".into(),
            ));
        }
        Ok(())
    }

    /// Whether `bytes` are the encoder this manifest describes.
    pub fn matches(&self, bytes: &[u8]) -> bool {
        bytes.len() as u64 == self.encoder_bytes
            && sha256_hex(bytes).eq_ignore_ascii_case(&self.encoder_sha256)
    }

    /// A manifest for an encoder file (used when exporting a model).
    pub fn describe(model_id: &str, encoder_file: &str, bytes: &[u8]) -> Self {
        Self {
            model_id: model_id.into(),
            encoder_file: encoder_file.into(),
            encoder_sha256: sha256_hex(bytes),
            encoder_bytes: bytes.len() as u64,
            details: BTreeMap::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_hash_and_round_trip() {
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        let m = ModelManifest::describe("m1", "encoder.onnx", b"abc");
        let json = serde_json::to_vec(&m).expect("serialises");
        let back = ModelManifest::from_json(&json).expect("parses");
        assert_eq!(back, m);
        assert!(back.matches(b"abc"));
        assert!(!back.matches(b"abd"));
        assert_eq!(hex_to_bytes(&m.encoder_sha256).map(|b| b.len()), Some(32));
    }

    #[test]
    fn names_that_escape_a_directory_are_refused() {
        for bad in ["", "..", "a/b", "../x", "a\\b", "x y"] {
            assert!(!is_plain_name(bad), "{bad:?}");
        }
        assert!(is_plain_name("semvq-k512_v1.onnx"));
        let mut m = ModelManifest::describe("m1", "encoder.onnx", b"abc");
        m.encoder_file = "../../etc/passwd".into();
        assert!(m.validate().is_err());
    }
}
