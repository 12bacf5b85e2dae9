//! The agent as a whole: configuration → source, model, encoder, uplink.
//! Shared by `semlink-edge run --config` (the service) and `stream` (flags).

use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use semlink_proto::pb;
use semlink_proto::Intrinsics;
use semlink_rgbd::depth::DepthCodecKind;

use crate::capture::{DumpSource, RgbdSource};
use crate::config::{EdgeConfig, SourceConfig, SourceKind};
use crate::encode::{make_color_codec, ColorSettings, FrameEncoder};
use crate::model::{self, LocalModel, ModelSpec};
use crate::pipeline::{self, StreamConfig};
use crate::summary::StreamSummary;
use crate::uplink::{ClientIdentity, UplinkConfig, UplinkStats};
use crate::{EdgeError, EdgeResult};

pub struct RunOptions {
    pub progress: bool,
    pub run_id: Option<u64>,
    /// Set to stop reading the source; frames already read are still sent.
    pub stop: Arc<AtomicBool>,
    pub stats: Arc<UplinkStats>,
}

fn max_diff_ns(src: &SourceConfig) -> u64 {
    (src.max_diff_ms * 1e6) as u64
}

pub fn open_source(src: &SourceConfig) -> EdgeResult<Box<dyn RgbdSource>> {
    match src.kind {
        SourceKind::Dump => {
            let s = DumpSource::open(&src.dump, max_diff_ns(src), src.pace)?
                .looped(src.loops, src.rate);
            if s.dump().is_empty() {
                return Err(EdgeError::Source(format!(
                    "{}: no associated colour/depth pairs",
                    src.dump.display()
                )));
            }
            Ok(Box::new(s))
        }
        SourceKind::Openni2 => open_openni2(src),
        SourceKind::V4l2 => open_v4l2(src),
    }
}

#[cfg(feature = "openni2")]
fn openni_config(src: &SourceConfig, uri: &str) -> crate::capture::openni2::OpenNiConfig {
    crate::capture::openni2::OpenNiConfig {
        uri: (!uri.is_empty()).then(|| uri.to_string()),
        width: src.width,
        height: src.height,
        fps: src.fps,
        max_diff_ns: max_diff_ns(src),
    }
}

#[cfg(feature = "openni2")]
fn open_openni2(src: &SourceConfig) -> EdgeResult<Box<dyn RgbdSource>> {
    let cfg = openni_config(src, &src.device);
    Ok(Box::new(crate::capture::openni2::OpenNiSource::open(cfg)?))
}

#[cfg(not(feature = "openni2"))]
fn open_openni2(_: &SourceConfig) -> EdgeResult<Box<dyn RgbdSource>> {
    Err(EdgeError::Config(
        "source.kind = \"openni2\" needs a build with the `openni2` feature (the glibc build: cross/build-edge.sh --openni2)".into(),
    ))
}

#[cfg(all(feature = "v4l2", feature = "openni2"))]
fn open_v4l2(src: &SourceConfig) -> EdgeResult<Box<dyn RgbdSource>> {
    use crate::capture::openni2::OpenNiDepthStream;
    use crate::capture::v4l2::{V4l2ColorStream, V4l2Config};
    use crate::capture::PairedSource;
    if src.camera_file.as_os_str().is_empty() {
        return Err(EdgeError::Config(
            "source.kind = \"v4l2\" needs source.camera_file: a UVC camera does not report its intrinsics".into(),
        ));
    }
    let device = if src.device.is_empty() {
        "/dev/video0".to_string()
    } else {
        src.device.clone()
    };
    let color = V4l2ColorStream::open(&V4l2Config {
        device,
        width: src.width,
        height: src.height,
        fps: src.fps,
    })?;
    let depth = OpenNiDepthStream::open(openni_config(src, &src.depth_device))?;
    Ok(Box::new(PairedSource::new(
        color,
        depth,
        None,
        max_diff_ns(src),
    )))
}

#[cfg(not(all(feature = "v4l2", feature = "openni2")))]
fn open_v4l2(_: &SourceConfig) -> EdgeResult<Box<dyn RgbdSource>> {
    Err(EdgeError::Config(
        "source.kind = \"v4l2\" gives colour only and is paired with an OpenNI2 depth camera: it needs a build with the `v4l2` and `openni2` features".into(),
    ))
}

/// The model to fetch, if the config names one.
pub fn model_spec(cfg: &EdgeConfig, token: &str) -> Option<ModelSpec> {
    (!cfg.model.id.is_empty()).then(|| ModelSpec {
        id: cfg.model.id.clone(),
        pin_sha256: cfg.model.sha256.to_lowercase(),
        base_url: if cfg.model.url.is_empty() {
            cfg.cloud.url.clone()
        } else {
            cfg.model.url.clone()
        },
        cache_dir: cfg.model.cache_dir.clone(),
        token: token.to_string(),
        ca_file: non_empty(&cfg.cloud.ca_file),
        client_identity: client_identity(cfg),
        local_manifest: non_empty(&cfg.model.file),
    })
}

/// The client certificate and key, when configured (validated as a pair).
fn client_identity(cfg: &EdgeConfig) -> Option<ClientIdentity> {
    Some(ClientIdentity {
        cert: non_empty(&cfg.cloud.client_cert)?,
        key: non_empty(&cfg.cloud.client_key)?,
    })
}

fn non_empty(p: &std::path::Path) -> Option<std::path::PathBuf> {
    (!p.as_os_str().is_empty()).then(|| p.to_path_buf())
}

fn intrinsics_for(cfg: &EdgeConfig, source: &dyn RgbdSource) -> EdgeResult<Intrinsics> {
    if let Some(path) = non_empty(&cfg.source.camera_file) {
        let file = semlink_rgbd::tum::read_camera_file(&path)?;
        if file.colour.is_some() {
            // The edge streams frames as its source gives them; only a dump
            // registers its frames, by its own camera.txt, as they load.
            return Err(EdgeError::Config(format!(
                "{}: declares a colour camera (depth not registered to colour); the edge \
                 registers only a dump's frames, by the dump's own camera.txt",
                path.display()
            )));
        }
        return Ok(file.intrinsics);
    }
    source
        .intrinsics()
        .ok_or_else(|| EdgeError::NoIntrinsics(source.describe()))
}

pub async fn run(cfg: EdgeConfig, token: String, opts: RunOptions) -> EdgeResult<StreamSummary> {
    let depth_codec: DepthCodecKind = cfg
        .encode
        .depth_codec
        .parse()
        .map_err(|e| EdgeError::Config(format!("encode.depth_codec: {e}")))?;
    // The model first: a robot with a bad model must not start streaming.
    let model: Option<LocalModel> = match model_spec(&cfg, &token) {
        Some(spec) => Some(
            tokio::task::spawn_blocking(move || model::obtain(&spec))
                .await
                .map_err(|e| EdgeError::Model(e.to_string()))??,
        ),
        None => None,
    };
    if let Some(m) = &model {
        tracing::info!(model = %m.manifest.model_id, sha256 = %m.manifest.encoder_sha256, origin = m.origin, path = %m.encoder_path.display(), "model verified");
    }
    let src_cfg = cfg.source.clone();
    let source = tokio::task::spawn_blocking(move || open_source(&src_cfg))
        .await
        .map_err(|e| EdgeError::Source(e.to_string()))??;
    let intrinsics = intrinsics_for(&cfg, source.as_ref())?;
    // A dump knows its frame size; a live source was set up for width x height.
    let (w, h) = source
        .frame_size()
        .unwrap_or((cfg.source.width, cfg.source.height));
    // Planning the learned codec's tract graph takes a while: off the async workers.
    let (encode_cfg, color_model) = (cfg.encode.clone(), model.clone());
    let color = tokio::task::spawn_blocking(move || {
        make_color_codec(&ColorSettings {
            choice: encode_cfg.codec,
            jpeg_quality: encode_cfg.jpeg_quality,
            h264_qp: encode_cfg.h264_qp,
            keyframe_interval: encode_cfg.keyframe_interval,
            width: w,
            height: h,
            snr_db: encode_cfg.snr_db,
            rate_tolerance: encode_cfg.rate_tolerance,
            model: color_model.as_ref(),
        })
    })
    .await
    .map_err(|e| EdgeError::Model(e.to_string()))??;
    let mut encoder = FrameEncoder::new(color, depth_codec, intrinsics, cfg.encode.snr_db);
    let run_id = opts.run_id.unwrap_or_else(|| {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(1, |d| d.as_millis() as u64)
    });
    // The cloud refuses a model announced beside a classical colour codec: the
    // model goes into the hello only when the colour codec runs it.
    let announced = model
        .as_ref()
        .filter(|_| encoder.color_codec() == pb::ColorCodec::LearnedVq);
    if let Some(m) = announced {
        encoder = encoder.with_model(m.manifest.model_id.clone(), m.sha256_bytes());
    }
    let hello = pb::SessionHello {
        robot_id: cfg.robot_id.clone(),
        auth_token: String::new(),
        capabilities: vec![
            format!("color:{:?}", cfg.encode.codec).to_lowercase(),
            format!("depth:{}", depth_codec.name()),
            format!("source:{}", source.describe()),
        ],
        color_codec: encoder.color_codec() as i32,
        depth_codec: encoder.depth_codec().id() as i32,
        model_id: announced
            .map(|m| m.manifest.model_id.clone())
            .unwrap_or_default(),
        model_sha256: announced.map(LocalModel::sha256_bytes).unwrap_or_default(),
        width: w,
        height: h,
        run_id,
    };
    let stream_cfg = StreamConfig {
        uplink: UplinkConfig {
            url: cfg.cloud.url.clone(),
            token,
            hello,
            window: cfg.uplink.window,
            max_retries: cfg.uplink.max_retries,
            backoff_initial: Duration::from_millis(cfg.uplink.backoff_initial_ms),
            backoff_max: Duration::from_millis(cfg.uplink.backoff_max_ms),
            ca_file: non_empty(&cfg.cloud.ca_file),
            client_identity: client_identity(&cfg),
        },
        queue_capacity: cfg.uplink.queue,
        spool: non_empty(&cfg.uplink.spool_dir).map(|dir| {
            (
                dir,
                cfg.uplink.spool_max_mb.saturating_mul(1 << 20),
                Duration::from_secs(cfg.uplink.spool_max_age_s),
            )
        }),
        progress: opts.progress,
        stats: opts.stats,
        stop: opts.stop,
    };
    pipeline::stream(source, encoder, stream_cfg).await
}
