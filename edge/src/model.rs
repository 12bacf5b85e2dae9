//! The encoder model on the robot: fetched from the cloud's HTTP endpoint at
//! start (`GET <url>/models/<id>/manifest.json`, then the file it names),
//! checked against the manifest's SHA-256 and the config's pin, and kept in a
//! cache directory. When the cloud cannot be reached, or offers a model that
//! fails a check, the last good cached model is used; if there is none, the
//! agent refuses to start, saying why.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use semlink_proto::manifest::{is_plain_name, sha256_hex, ModelManifest};

use crate::{EdgeError, EdgeResult};

/// Largest model file accepted (the encoder is a few MB).
const MAX_MODEL_BYTES: u64 = 256 << 20;

#[derive(Debug, Clone)]
pub struct ModelSpec {
    pub id: String,
    /// Lower-case hex, or empty to trust the cloud's manifest.
    pub pin_sha256: String,
    /// HTTP base, e.g. `http://cloud:50051`.
    pub base_url: String,
    pub cache_dir: PathBuf,
    pub token: String,
    pub ca_file: Option<PathBuf>,
    /// For a cloud that asks for a client certificate (mutual TLS).
    pub client_identity: Option<crate::uplink::ClientIdentity>,
    /// A local `manifest.json` (beside its encoder file) instead of the cloud.
    pub local_manifest: Option<PathBuf>,
}

/// A verified model on local disk.
#[derive(Debug, Clone)]
pub struct LocalModel {
    pub manifest: ModelManifest,
    pub encoder_path: PathBuf,
    /// Where it came from this time: `"cloud"`, `"cache"` or `"file"`.
    pub origin: &'static str,
}

impl LocalModel {
    pub fn sha256_bytes(&self) -> Vec<u8> {
        semlink_proto::manifest::hex_to_bytes(&self.manifest.encoder_sha256).unwrap_or_default()
    }
}

fn model_err(msg: impl Into<String>) -> EdgeError {
    EdgeError::Model(msg.into())
}

/// Fetches (or falls back to the cache) and verifies.
pub fn obtain(spec: &ModelSpec) -> EdgeResult<LocalModel> {
    if !is_plain_name(&spec.id) {
        return Err(model_err(format!(
            "model id {:?} is not a plain name",
            spec.id
        )));
    }
    if let Some(manifest) = &spec.local_manifest {
        return local(spec, manifest).map_err(|why| model_err(format!("model {}: {why}", spec.id)));
    }
    let dir = spec.cache_dir.join(&spec.id);
    match fetch(spec, &dir) {
        Ok(model) => Ok(model),
        Err(why) => {
            tracing::warn!(model = %spec.id, %why, "cannot take the model from the cloud; trying the last good one on disk");
            cached(spec, &dir).map_err(|cache_why| {
                model_err(format!(
                    "model {}: from the cloud: {why}; from the cache {}: {cache_why}",
                    spec.id,
                    dir.display()
                ))
            })
        }
    }
}

/// A model directory's `manifest.json` and the encoder file it names, checked
/// against each other; no pin (benchmarks, tests).
pub fn from_manifest(manifest_path: &Path) -> EdgeResult<LocalModel> {
    let manifest = ModelManifest::load(manifest_path)
        .map_err(|e| model_err(format!("{}: {e}", manifest_path.display())))?;
    let dir = manifest_path.parent().unwrap_or(Path::new("."));
    with_encoder_file(manifest, dir, "file")
        .map_err(|why| model_err(format!("{}: {why}", manifest_path.display())))
}

fn check_pin(spec: &ModelSpec, manifest: &ModelManifest) -> Result<(), String> {
    if manifest.model_id != spec.id {
        return Err(format!(
            "the manifest is for model {:?}, not {:?}",
            manifest.model_id, spec.id
        ));
    }
    if !spec.pin_sha256.is_empty()
        && !manifest
            .encoder_sha256
            .eq_ignore_ascii_case(&spec.pin_sha256)
    {
        return Err(format!(
            "refusing model {}: its SHA-256 is {}, the config pins {}",
            spec.id, manifest.encoder_sha256, spec.pin_sha256
        ));
    }
    Ok(())
}

/// A model installed by hand: the manifest and the encoder file beside it.
fn local(spec: &ModelSpec, manifest_path: &Path) -> Result<LocalModel, String> {
    let dir = manifest_path.parent().unwrap_or(Path::new("."));
    verified(
        spec,
        ModelManifest::load(manifest_path).map_err(|e| e.to_string())?,
        dir,
        "file",
    )
}

fn cached(spec: &ModelSpec, dir: &Path) -> Result<LocalModel, String> {
    let manifest = ModelManifest::load(&dir.join("manifest.json")).map_err(|e| e.to_string())?;
    verified(spec, manifest, dir, "cache")
}

fn verified(
    spec: &ModelSpec,
    manifest: ModelManifest,
    dir: &Path,
    origin: &'static str,
) -> Result<LocalModel, String> {
    check_pin(spec, &manifest)?;
    with_encoder_file(manifest, dir, origin)
}

/// The manifest with its encoder file in `dir`, if the file's SHA-256 is the manifest's.
fn with_encoder_file(
    manifest: ModelManifest,
    dir: &Path,
    origin: &'static str,
) -> Result<LocalModel, String> {
    let path = dir.join(&manifest.encoder_file);
    let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    if !manifest.matches(&bytes) {
        return Err(format!(
            "{} does not match its manifest (SHA-256 {}, expected {})",
            path.display(),
            sha256_hex(&bytes),
            manifest.encoder_sha256
        ));
    }
    Ok(LocalModel {
        manifest,
        encoder_path: path,
        origin,
    })
}

fn agent(spec: &ModelSpec) -> Result<ureq::Agent, String> {
    use ureq::tls::{Certificate, RootCerts, TlsConfig, TlsProvider};
    // ring, not aws-lc (rustls' default): aws-lc does not cross-build for the
    // static aarch64 agent without cmake and clang for the target. ring has no
    // post-quantum key exchange, hence the deprecation.
    #[allow(deprecated)]
    let ring = rustls::crypto::ring::default_provider();
    let mut tls = TlsConfig::builder()
        .provider(TlsProvider::Rustls)
        .unversioned_rustls_crypto_provider(Arc::new(ring));
    if let Some(ca) = &spec.ca_file {
        let pem = std::fs::read(ca).map_err(|e| format!("{}: {e}", ca.display()))?;
        let certs: Vec<Certificate<'static>> = ureq::tls::parse_pem(&pem)
            .filter_map(|item| match item {
                Ok(ureq::tls::PemItem::Certificate(c)) => Some(c),
                _ => None,
            })
            .collect();
        if certs.is_empty() {
            return Err(format!("{}: no PEM certificates", ca.display()));
        }
        tls = tls.root_certs(RootCerts::new_with_certs(&certs));
    }
    if let Some(id) = &spec.client_identity {
        let read = |p: &PathBuf| std::fs::read(p).map_err(|e| format!("{}: {e}", p.display()));
        let chain: Vec<Certificate<'static>> = ureq::tls::parse_pem(&read(&id.cert)?)
            .filter_map(|item| match item {
                Ok(ureq::tls::PemItem::Certificate(c)) => Some(c),
                _ => None,
            })
            .collect();
        if chain.is_empty() {
            return Err(format!("{}: no PEM certificates", id.cert.display()));
        }
        let key = ureq::tls::PrivateKey::from_pem(&read(&id.key)?)
            .map_err(|e| format!("{}: {e}", id.key.display()))?;
        tls = tls.client_cert(Some(ureq::tls::ClientCert::new_with_certs(&chain, key)));
    }
    Ok(ureq::Agent::config_builder()
        .timeout_global(Some(Duration::from_secs(60)))
        .timeout_connect(Some(Duration::from_secs(5)))
        .http_status_as_error(false)
        .tls_config(tls.build())
        .build()
        .into())
}

fn get(agent: &ureq::Agent, url: &str, token: &str, limit: u64) -> Result<Vec<u8>, String> {
    let mut res = agent
        .get(url)
        .header("authorization", &format!("Bearer {token}"))
        .call()
        .map_err(|e| format!("GET {url}: {e}"))?;
    let status = res.status();
    if !status.is_success() {
        let body = res.body_mut().read_to_string().unwrap_or_default();
        return Err(format!("GET {url}: HTTP {status}: {}", body.trim()));
    }
    res.body_mut()
        .with_config()
        .limit(limit)
        .read_to_vec()
        .map_err(|e| format!("GET {url}: {e}"))
}

fn fetch(spec: &ModelSpec, dir: &Path) -> Result<LocalModel, String> {
    let agent = agent(spec)?;
    let base = format!("{}/models/{}", spec.base_url.trim_end_matches('/'), spec.id);
    let manifest_bytes = get(
        &agent,
        &format!("{base}/manifest.json"),
        &spec.token,
        1 << 20,
    )?;
    let manifest = ModelManifest::from_json(&manifest_bytes).map_err(|e| e.to_string())?;
    check_pin(spec, &manifest)?;
    // Already have it: no need to download the same bytes again.
    if let Ok(model) = cached(spec, dir) {
        if model.manifest.encoder_sha256 == manifest.encoder_sha256 {
            return Ok(LocalModel {
                origin: "cloud",
                ..model
            });
        }
    }
    let url = format!("{base}/{}", manifest.encoder_file);
    let bytes = get(&agent, &url, &spec.token, MAX_MODEL_BYTES)?;
    if !manifest.matches(&bytes) {
        return Err(format!(
            "refusing {url}: SHA-256 {} ({} B) does not match the manifest's {} ({} B)",
            sha256_hex(&bytes),
            bytes.len(),
            manifest.encoder_sha256,
            manifest.encoder_bytes
        ));
    }
    store(dir, &manifest, &manifest_bytes, &bytes)
        .map_err(|e| format!("cannot keep the model in {}: {e}", dir.display()))?;
    tracing::info!(model = %manifest.model_id, sha256 = %manifest.encoder_sha256, dir = %dir.display(), "model fetched and verified");
    Ok(LocalModel {
        encoder_path: dir.join(&manifest.encoder_file),
        manifest,
        origin: "cloud",
    })
}

/// Writes the model, then the manifest, each by rename, so that a crash
/// leaves either the old good pair or the new one (a stale manifest with a new
/// file fails its hash check and is not used).
fn store(
    dir: &Path,
    manifest: &ModelManifest,
    manifest_bytes: &[u8],
    model: &[u8],
) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let write = |name: &str, bytes: &[u8]| -> std::io::Result<()> {
        let tmp = dir.join(format!(".{name}.partial"));
        std::fs::write(&tmp, bytes)?;
        std::fs::rename(&tmp, dir.join(name))
    };
    write(&manifest.encoder_file, model)?;
    write("manifest.json", manifest_bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(dir: &Path, pin: &str) -> ModelSpec {
        ModelSpec {
            id: "m1".into(),
            pin_sha256: pin.into(),
            // Nothing listens on port 9: the cloud is unreachable.
            base_url: "http://127.0.0.1:9".into(),
            cache_dir: dir.to_path_buf(),
            token: "t".into(),
            ca_file: None,
            client_identity: None,
            local_manifest: None,
        }
    }

    fn seed(dir: &Path, bytes: &[u8]) -> ModelManifest {
        let m = ModelManifest::describe("m1", "encoder.onnx", bytes);
        let json = serde_json::to_vec(&m).expect("json");
        store(&dir.join("m1"), &m, &json, bytes).expect("store");
        m
    }

    #[test]
    fn unreachable_cloud_falls_back_to_the_verified_cache() {
        let dir = tempfile::tempdir().expect("tempdir");
        let m = seed(dir.path(), b"weights");
        let model = obtain(&spec(dir.path(), "")).expect("cached model");
        assert_eq!(model.origin, "cache");
        assert_eq!(model.manifest, m);
        // Pinned to the same hash: fine; to another: refused, naming both.
        assert!(obtain(&spec(dir.path(), &m.encoder_sha256)).is_ok());
        let other = "0".repeat(64);
        let err = obtain(&spec(dir.path(), &other)).expect_err("pin mismatch");
        assert!(err.to_string().contains(&other), "{err}");
    }

    #[test]
    fn a_local_model_file_is_checked_like_a_fetched_one() {
        let dir = tempfile::tempdir().expect("tempdir");
        let m = seed(dir.path(), b"weights");
        let mut s = spec(dir.path(), "");
        s.local_manifest = Some(dir.path().join("m1/manifest.json"));
        let model = obtain(&s).expect("local model");
        assert_eq!((model.origin, &model.manifest), ("file", &m));
        let direct = from_manifest(&dir.path().join("m1/manifest.json")).expect("unpinned");
        assert_eq!(direct.manifest, m);
        s.pin_sha256 = "1".repeat(64);
        assert!(obtain(&s).is_err());
        s.pin_sha256 = String::new();
        std::fs::write(dir.path().join("m1/encoder.onnx"), b"other").expect("write");
        let err = obtain(&s).expect_err("mismatch");
        assert!(err.to_string().contains("does not match"), "{err}");
        let err = from_manifest(&dir.path().join("m1/manifest.json")).expect_err("mismatch");
        assert!(err.to_string().contains("does not match"), "{err}");
    }

    #[test]
    fn a_corrupt_cache_is_not_used() {
        let dir = tempfile::tempdir().expect("tempdir");
        seed(dir.path(), b"weights");
        std::fs::write(dir.path().join("m1/encoder.onnx"), b"weightz").expect("corrupt");
        let err = obtain(&spec(dir.path(), "")).expect_err("corrupt");
        assert!(err.to_string().contains("does not match"), "{err}");
        let empty = tempfile::tempdir().expect("tempdir");
        let err = obtain(&spec(empty.path(), "")).expect_err("nothing anywhere");
        assert!(err.to_string().contains("127.0.0.1:9"), "{err}");
    }
}
