//! A codec model directory: `manifest.json` (the shared knowledge base, see
//! `semlink_proto::manifest`), the edge half it names (`encoder.onnx`) and the whole
//! model's libtorch weights (`weights.safetensors`, hashed in the manifest's details).
//! Loading checks both hashes: a model whose files differ from its manifest is refused.

use std::path::{Path, PathBuf};

use semlink_nn::codec::{CodecConfig, CodecNet};
use semlink_proto::manifest::{sha256_hex, ModelManifest};
use serde::{Deserialize, Serialize};

use crate::{CloudError, CloudResult};

pub const MANIFEST_FILE: &str = "manifest.json";
pub const WEIGHTS_FILE: &str = "weights.safetensors";
pub const ENCODER_FILE: &str = "encoder.onnx";

/// What the manifest's details say about the cloud half.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CodecDetails {
    pub architecture: String,
    pub config: CodecConfig,
    pub weights_file: String,
    pub weights_sha256: String,
    pub weights_bytes: u64,
}

fn err(path: &Path, why: impl std::fmt::Display) -> CloudError {
    CloudError::Internal(format!("{}: {why}", path.display()))
}

/// A loaded, verified codec.
#[derive(Debug)]
pub struct CodecModel {
    pub dir: PathBuf,
    pub manifest: ModelManifest,
    pub details: CodecDetails,
    pub net: CodecNet,
    _vs: tch::nn::VarStore,
}

impl CodecModel {
    pub fn load(dir: &Path) -> CloudResult<Self> {
        let manifest = ModelManifest::load(&dir.join(MANIFEST_FILE)).map_err(|e| err(dir, e))?;
        let details: CodecDetails = serde_json::to_value(&manifest.details)
            .and_then(serde_json::from_value)
            .map_err(|e| {
                err(
                    &dir.join(MANIFEST_FILE),
                    format!("not a codec manifest: {e}"),
                )
            })?;
        details
            .config
            .validate()
            .map_err(|e| err(&dir.join(MANIFEST_FILE), e))?;
        let weights = dir.join(&details.weights_file);
        let bytes = std::fs::read(&weights).map_err(|e| err(&weights, e))?;
        let hash = sha256_hex(&bytes);
        if bytes.len() as u64 != details.weights_bytes || hash != details.weights_sha256 {
            return Err(err(
                &weights,
                format!(
                    "weights do not match the manifest (sha256 {hash}, manifest says {}): refusing the model",
                    details.weights_sha256
                ),
            ));
        }
        let encoder = dir.join(&manifest.encoder_file);
        let enc_bytes = std::fs::read(&encoder).map_err(|e| err(&encoder, e))?;
        if !manifest.matches(&enc_bytes) {
            return Err(err(
                &encoder,
                "the edge half does not match the manifest's SHA-256: refusing the model",
            ));
        }
        let mut vs = tch::nn::VarStore::new(tch::Device::Cpu);
        let net = CodecNet::new(&vs.root(), details.config);
        vs.load(&weights).map_err(|e| err(&weights, e))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            manifest,
            details,
            net,
            _vs: vs,
        })
    }
}

/// Saves the model's libtorch weights into `dir`.
pub fn save_weights(dir: &Path, vs: &tch::nn::VarStore) -> CloudResult<()> {
    std::fs::create_dir_all(dir).map_err(|e| err(dir, e))?;
    let weights = dir.join(WEIGHTS_FILE);
    vs.save(&weights).map_err(|e| err(&weights, e))
}

/// Writes the manifest for the weights and the encoder file already in `dir`.
pub fn write_manifest(
    dir: &Path,
    config: CodecConfig,
    encoder_file: &str,
    architecture: &str,
    extra: serde_json::Map<String, serde_json::Value>,
) -> CloudResult<ModelManifest> {
    let weights = dir.join(WEIGHTS_FILE);
    let bytes = std::fs::read(&weights).map_err(|e| err(&weights, e))?;
    let enc_path = dir.join(encoder_file);
    let enc = std::fs::read(&enc_path).map_err(|e| err(&enc_path, e))?;
    // Both halves make the model: a decoder trained further is another model.
    let both = sha256_hex(format!("{}{}", sha256_hex(&enc), sha256_hex(&bytes)).as_bytes());
    let model_id = format!("{architecture}-{}", &both[..8]);
    let mut manifest = ModelManifest::describe(&model_id, encoder_file, &enc);
    let details = CodecDetails {
        architecture: architecture.into(),
        config,
        weights_file: WEIGHTS_FILE.into(),
        weights_sha256: sha256_hex(&bytes),
        weights_bytes: bytes.len() as u64,
    };
    let value = serde_json::to_value(&details).map_err(|e| err(dir, e))?;
    if let serde_json::Value::Object(map) = value {
        manifest.details.extend(map);
    }
    manifest.details.extend(extra);
    let path = dir.join(MANIFEST_FILE);
    let text = serde_json::to_string_pretty(&manifest).map_err(|e| err(&path, e))?;
    std::fs::write(&path, text).map_err(|e| err(&path, e))?;
    Ok(manifest)
}
