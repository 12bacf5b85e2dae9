//! The agent's TOML configuration (`/etc/semlink/edge.toml`). The documented
//! file with every default is `deploy/edge.toml`; a test keeps the two equal.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::capture::Pace;
use crate::encode::ColorChoice;
use crate::{EdgeError, EdgeResult};

/// `source.rate`'s bounds: a hundredth of the recorded speed to a hundred times it.
pub const MIN_RATE: f64 = 0.01;
pub const MAX_RATE: f64 = 100.0;

/// The documented default configuration, as shipped in `deploy/edge.toml`.
pub const DEFAULT_TOML: &str = include_str!("../../deploy/edge.toml");

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EdgeConfig {
    pub robot_id: String,
    pub cloud: CloudConfig,
    pub source: SourceConfig,
    pub encode: EncodeConfig,
    pub uplink: UplinkSettings,
    pub model: ModelConfig,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CloudConfig {
    pub url: String,
    pub token_credential: String,
    pub token_file: PathBuf,
    pub ca_file: PathBuf,
    pub client_cert: PathBuf,
    pub client_key: PathBuf,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SourceKind {
    Dump,
    Openni2,
    V4l2,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SourceConfig {
    pub kind: SourceKind,
    pub dump: PathBuf,
    pub pace: Pace,
    /// A dump played this many times (0: until stopped), see `DumpSource`.
    pub loops: u32,
    /// A dump played at this speed (`pace = "recorded"`).
    pub rate: f64,
    pub device: String,
    pub depth_device: String,
    pub width: u32,
    pub height: u32,
    pub fps: u32,
    pub camera_file: PathBuf,
    pub max_diff_ms: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EncodeConfig {
    pub codec: ColorChoice,
    pub jpeg_quality: u8,
    /// H.264's quantizer, 0 (best) ..= 51 (smallest).
    pub h264_qp: u8,
    /// H.264 and the learned codec's grids: a keyframe every this many frames
    /// (0: only the first and when the cloud asks).
    pub keyframe_interval: u32,
    pub depth_codec: String,
    pub snr_db: f32,
    /// The learned codec: a cell takes a code its grid coder sends cheaply (the
    /// previous frame's, a neighbour's) when that code is within this many of
    /// the frame's mean quantization errors of its nearest; 0: the nearest.
    pub rate_tolerance: f32,
}

/// `encode.snr_db`'s default: the channel SNR the learned encoder encodes for.
pub const DEFAULT_SNR_DB: f32 = 20.0;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UplinkSettings {
    pub queue: usize,
    pub window: usize,
    pub max_retries: u32,
    pub backoff_initial_ms: u64,
    pub backoff_max_ms: u64,
    /// On-disk spool for what a live source's full queue would drop ("" = none).
    pub spool_dir: PathBuf,
    pub spool_max_mb: u64,
    pub spool_max_age_s: u64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelConfig {
    pub id: String,
    pub sha256: String,
    pub url: String,
    pub file: PathBuf,
    pub cache_dir: PathBuf,
}

impl Default for EdgeConfig {
    fn default() -> Self {
        Self {
            robot_id: "robot".into(),
            cloud: CloudConfig::default(),
            source: SourceConfig::default(),
            encode: EncodeConfig::default(),
            uplink: UplinkSettings::default(),
            model: ModelConfig::default(),
        }
    }
}

impl Default for CloudConfig {
    fn default() -> Self {
        Self {
            url: "http://127.0.0.1:50051".into(),
            token_credential: "cloud-token".into(),
            token_file: "/etc/semlink/edge.token".into(),
            ca_file: PathBuf::new(),
            client_cert: PathBuf::new(),
            client_key: PathBuf::new(),
        }
    }
}

impl Default for SourceConfig {
    fn default() -> Self {
        Self {
            kind: SourceKind::Dump,
            dump: PathBuf::new(),
            pace: Pace::Recorded,
            loops: 1,
            rate: 1.0,
            device: String::new(),
            depth_device: String::new(),
            width: 640,
            height: 480,
            fps: 30,
            camera_file: PathBuf::new(),
            max_diff_ms: 20.0,
        }
    }
}

impl Default for EncodeConfig {
    fn default() -> Self {
        Self {
            codec: ColorChoice::Jpeg,
            jpeg_quality: 90,
            h264_qp: semlink_rgbd::color::h264::DEFAULT_QP,
            keyframe_interval: semlink_rgbd::color::DEFAULT_KEYFRAME_INTERVAL,
            depth_codec: "palette-rc".into(),
            snr_db: DEFAULT_SNR_DB,
            rate_tolerance: semlink_rgbd::color::codeword_choice::DEFAULT_RATE_TOLERANCE,
        }
    }
}

impl Default for UplinkSettings {
    fn default() -> Self {
        Self {
            queue: 32,
            window: 8,
            max_retries: 10,
            backoff_initial_ms: 100,
            backoff_max_ms: 5000,
            spool_dir: PathBuf::new(),
            spool_max_mb: crate::spool::DEFAULT_SPOOL_MAX_MB,
            spool_max_age_s: crate::spool::DEFAULT_SPOOL_MAX_AGE_S,
        }
    }
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            id: String::new(),
            sha256: String::new(),
            url: String::new(),
            file: PathBuf::new(),
            cache_dir: "/var/lib/semlink-edge/models".into(),
        }
    }
}

impl EdgeConfig {
    pub fn load(path: &Path) -> EdgeResult<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| EdgeError::Config(format!("reading {}: {e}", path.display())))?;
        Self::parse(&text).map_err(|e| EdgeError::Config(format!("{}: {e}", path.display())))
    }

    pub fn parse(text: &str) -> Result<Self, String> {
        let cfg: Self = toml::from_str(text).map_err(|e| e.to_string())?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks what serde cannot: ranges and combinations.
    pub fn validate(&self) -> Result<(), String> {
        if self.robot_id.is_empty() {
            return Err("robot_id must not be empty".into());
        }
        let (cert, key) = (&self.cloud.client_cert, &self.cloud.client_key);
        if cert.as_os_str().is_empty() != key.as_os_str().is_empty() {
            return Err(
                "cloud.client_cert and cloud.client_key go together: give both or neither".into(),
            );
        }
        if !(1..=100).contains(&self.encode.jpeg_quality) {
            return Err(format!(
                "encode.jpeg_quality must be 1..=100, got {}",
                self.encode.jpeg_quality
            ));
        }
        if self.encode.h264_qp > semlink_rgbd::color::h264::MAX_QP {
            return Err(format!(
                "encode.h264_qp must be 0..={}, got {}",
                semlink_rgbd::color::h264::MAX_QP,
                self.encode.h264_qp
            ));
        }
        self.encode
            .depth_codec
            .parse::<semlink_rgbd::depth::DepthCodecKind>()
            .map_err(|e| format!("encode.depth_codec: {e}"))?;
        if !(MIN_RATE..=MAX_RATE).contains(&self.source.rate) {
            return Err(format!(
                "source.rate must be within {MIN_RATE}..={MAX_RATE}, got {}",
                self.source.rate
            ));
        }
        if !(0.0..=1000.0).contains(&self.source.max_diff_ms) {
            return Err("source.max_diff_ms must be within 0..1000".into());
        }
        if self.uplink.spool_max_mb == 0 || self.uplink.spool_max_age_s == 0 {
            return Err("uplink.spool_max_mb and uplink.spool_max_age_s must be at least 1".into());
        }
        if self.uplink.queue == 0 || self.uplink.window == 0 {
            return Err("uplink.queue and uplink.window must be at least 1".into());
        }
        if self.source.kind == SourceKind::Dump && self.source.dump.as_os_str().is_empty() {
            return Err("source.kind = \"dump\" needs source.dump (a TUM-layout directory)".into());
        }
        if self.model.id.is_empty()
            && (!self.model.file.as_os_str().is_empty() || !self.model.sha256.is_empty())
        {
            return Err("model.file and model.sha256 need model.id".into());
        }
        if self.encode.codec == ColorChoice::Learned && self.model.id.is_empty() {
            return Err(
                "encode.codec = \"learned\" runs the encoder model: it needs [model] id (--model on the command line)"
                    .into(),
            );
        }
        if !self.encode.snr_db.is_finite() {
            return Err("encode.snr_db must be a finite number of dB".into());
        }
        semlink_rgbd::color::codeword_choice::check_rate_tolerance(self.encode.rate_tolerance)
            .map_err(|e| format!("encode.rate_tolerance: {e}"))?;
        if !self.model.sha256.is_empty()
            && (self.model.sha256.len() != 64
                || !self.model.sha256.bytes().all(|b| b.is_ascii_hexdigit()))
        {
            return Err("model.sha256 must be 64 hex digits".into());
        }
        Ok(())
    }

    /// The bearer token: the systemd credential if there is one, else the file.
    pub fn read_token(&self) -> EdgeResult<String> {
        self.read_token_in(std::env::var_os("CREDENTIALS_DIRECTORY").map(PathBuf::from))
    }

    fn read_token_in(&self, credentials_dir: Option<PathBuf>) -> EdgeResult<String> {
        let from_credentials = credentials_dir
            .filter(|_| !self.cloud.token_credential.is_empty())
            .map(|dir| dir.join(&self.cloud.token_credential));
        let path = from_credentials.unwrap_or_else(|| self.cloud.token_file.clone());
        read_token_file(&path)
    }
}

pub fn read_token_file(path: &Path) -> EdgeResult<String> {
    let token = std::fs::read_to_string(path)
        .map_err(|e| EdgeError::Config(format!("reading token file {}: {e}", path.display())))?;
    let token = token.trim().to_string();
    if token.is_empty() {
        return Err(EdgeError::Config(format!(
            "token file {} is empty",
            path.display()
        )));
    }
    Ok(token)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_file_documents_exactly_the_defaults() {
        let cfg: EdgeConfig = toml::from_str(DEFAULT_TOML).expect("deploy/edge.toml parses");
        assert_eq!(cfg, EdgeConfig::default());
    }

    #[test]
    fn typos_and_bad_values_are_named() {
        let err = EdgeConfig::parse("[cloud]\nurll = \"x\"\n").expect_err("unknown key");
        assert!(err.contains("urll"), "{err}");
        let err = EdgeConfig::parse("[source]\ndump = \"/d\"\n[encode]\njpeg_quality = 0\n")
            .expect_err("range");
        assert!(err.contains("jpeg_quality"), "{err}");
        let err = EdgeConfig::parse("[source]\ndump = \"/d\"\n[encode]\ndepth_codec = \"lzw\"\n")
            .expect_err("codec");
        assert!(err.contains("depth_codec"), "{err}");
        let err = EdgeConfig::parse("").expect_err("dump without a path");
        assert!(err.contains("source.dump"), "{err}");
        let err = EdgeConfig::parse("[source]\nkind = \"kinect\"\n").expect_err("kind");
        assert!(err.contains("kinect"), "{err}");
    }

    #[test]
    fn the_learned_codec_needs_a_model() {
        let err = EdgeConfig::parse("[source]\ndump = \"/d\"\n[encode]\ncodec = \"learned\"\n")
            .expect_err("no model");
        assert!(err.contains("[model] id"), "{err}");
        let cfg = EdgeConfig::parse(
            "[source]\ndump = \"/d\"\n[encode]\ncodec = \"learned\"\n[model]\nid = \"enc1\"\n",
        )
        .expect("learned with a model");
        assert_eq!(cfg.encode.codec, ColorChoice::Learned);
    }

    #[test]
    fn token_comes_from_the_credentials_dir_first() {
        let dir = tempfile::tempdir().expect("tempdir");
        std::fs::write(dir.path().join("cloud-token"), "from-credential\n").expect("write");
        std::fs::write(dir.path().join("file"), "from-file").expect("write");
        let mut cfg = EdgeConfig::default();
        cfg.cloud.token_file = dir.path().join("file");
        let creds = Some(dir.path().to_path_buf());
        assert_eq!(
            cfg.read_token_in(creds.clone()).expect("token"),
            "from-credential"
        );
        assert_eq!(cfg.read_token_in(None).expect("token"), "from-file");
        cfg.cloud.token_credential = String::new();
        assert_eq!(cfg.read_token_in(creds).expect("token"), "from-file");
        std::fs::write(dir.path().join("empty"), "  \n").expect("write");
        cfg.cloud.token_file = dir.path().join("empty");
        let err = cfg.read_token_in(None).expect_err("empty");
        assert!(err.to_string().contains("empty"), "{err}");
    }
}
