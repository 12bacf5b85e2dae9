//! The gRPC `Uplink` service: checks the token and the session hello, then
//! hands each frame to its run's worker and streams the acks back.

use std::pin::Pin;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use semlink_proto::pb::{self, downlink_message, uplink_message, uplink_server::Uplink};
use semlink_rgbd::color::MAX_PIXELS;
use semlink_rgbd::depth::DepthCodecKind;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};

use crate::auth::TokenAuth;
use crate::codec::learned::{hex, CodecCache, LearnedModel};
use crate::decode::SessionFormat;
use crate::limits::Limits;
use crate::metrics::Metrics;
use crate::pipeline::{Job, Pipelines, RunHandle};
use crate::session::{Session, SessionRegistry, SessionStats};
use crate::{CloudError, CloudResult};

const HELLO_TIMEOUT: Duration = Duration::from_secs(10);

pub struct UplinkService {
    pub auth: TokenAuth,
    pub pipelines: Arc<Pipelines>,
    pub sessions: Arc<SessionRegistry>,
    pub metrics: Arc<Metrics>,
    /// The learned codec's models (`--models DIR`); `None`: this cloud decodes none.
    pub codecs: Option<Arc<CodecCache>>,
    pub limits: Limits,
}

type DownlinkStream = Pin<Box<dyn Stream<Item = Result<pb::DownlinkMessage, Status>> + Send>>;

#[tonic::async_trait]
impl Uplink for UplinkService {
    type StreamStream = DownlinkStream;

    async fn stream(
        &self,
        request: Request<Streaming<pb::UplinkMessage>>,
    ) -> Result<Response<DownlinkStream>, Status> {
        let peer = request
            .remote_addr()
            .map_or_else(|| "unknown".into(), |a| a.to_string());
        let metadata = request.metadata().clone();
        let mut inbound = request.into_inner();
        let hello = match tokio::time::timeout(HELLO_TIMEOUT, inbound.next()).await {
            Ok(Some(Ok(pb::UplinkMessage {
                msg: Some(uplink_message::Msg::Hello(h)),
            }))) => h,
            Ok(Some(Ok(_))) => {
                return Err(self.refuse(CloudError::BadHello(
                    "the first message must be a SessionHello".into(),
                )))
            }
            Ok(Some(Err(status))) => return Err(status),
            Ok(None) => {
                return Err(self.refuse(CloudError::BadHello(
                    "stream ended before the SessionHello".into(),
                )))
            }
            Err(_) => {
                return Err(self.refuse(CloudError::BadHello("no SessionHello within 10 s".into())))
            }
        };
        if let Err(e) = self
            .auth
            .authorize(&metadata, &hello.auth_token, &hello.robot_id)
        {
            tracing::warn!(%peer, robot = %hello.robot_id, error = %e, "refusing session");
            return Err(self.refuse(e));
        }
        let mut format = check_hello(&hello).map_err(|e| self.refuse(e))?;
        if format.color_codec == pb::ColorCodec::LearnedVq {
            let model = self.learned_model(&hello).await.map_err(|e| {
                tracing::warn!(%peer, robot = %hello.robot_id, model = %hello.model_id, error = %e, "refusing session");
                self.refuse(e)
            })?;
            format.learned = Some(model);
        }
        let format = Arc::new(format);
        let run = self
            .pipelines
            .run(&hello.robot_id, hello.run_id)
            .map_err(|e| {
                tracing::warn!(%peer, robot = %hello.robot_id, error = %e, "refusing session");
                self.refuse(e)
            })?;
        let session = match self.open_session(&hello, &peer, &run) {
            Ok(s) => s,
            Err(e) => {
                self.pipelines.detach(&hello.robot_id, hello.run_id);
                tracing::warn!(%peer, robot = %hello.robot_id, error = %e, "refusing session");
                return Err(self.refuse(e));
            }
        };
        tracing::info!(session = %session.session_id, robot = %hello.robot_id, run = hello.run_id, %peer, "session accepted");

        let (out_tx, out_rx) = mpsc::channel::<Result<pb::DownlinkMessage, Status>>(64);
        let accepted = pb::SessionAccepted {
            session_id: session.session_id.clone(),
            last_sequence: run.last_sequence.load(Ordering::Relaxed),
        };
        let _ = out_tx
            .send(Ok(downlink(downlink_message::Msg::Accepted(accepted))))
            .await;
        let pipelines = Arc::clone(&self.pipelines);
        let (robot_id, run_id) = (hello.robot_id.clone(), hello.run_id);
        tokio::spawn(async move {
            relay(inbound, run, format, &session, out_tx).await;
            session.stats.active.store(false, Ordering::Relaxed);
            pipelines.detach(&robot_id, run_id);
            tracing::info!(session = %session.session_id, "session ended");
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(out_rx))))
    }
}

impl UplinkService {
    fn refuse(&self, e: CloudError) -> Status {
        self.metrics.session("refused");
        Status::from(e)
    }

    /// The hello's model from `--models`, loaded once (off the async workers) and
    /// checked against the hello's hash.
    async fn learned_model(&self, hello: &pb::SessionHello) -> CloudResult<Arc<LearnedModel>> {
        let Some(codecs) = self.codecs.clone() else {
            return Err(CloudError::Unsupported(format!(
                "model `{}` (sha256 {}) is not known to this cloud: it serves no models (--models DIR)",
                hello.model_id,
                hex(&hello.model_sha256)
            )));
        };
        let (id, sha) = (hello.model_id.clone(), hello.model_sha256.clone());
        tokio::task::spawn_blocking(move || codecs.resolve(&id, &sha))
            .await
            .map_err(|e| CloudError::Internal(format!("loading the model: {e}")))?
    }

    fn open_session(
        &self,
        hello: &pb::SessionHello,
        peer: &str,
        run: &RunHandle,
    ) -> CloudResult<Arc<Session>> {
        let id = self.sessions.next_id();
        let stats = Arc::new(SessionStats::default());
        stats.active.store(true, Ordering::Relaxed);
        let session = Arc::new(Session {
            session_id: format!("s{id}"),
            robot_id: hello.robot_id.clone(),
            run_id: hello.run_id,
            peer: peer.to_string(),
            started_unix_ms: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_millis() as u64),
            dump_dir: run.dump_dir.display().to_string(),
            stats,
            last_error: Mutex::new(None),
        });
        self.sessions
            .try_insert(id, Arc::clone(&session), self.limits.max_sessions)?;
        self.metrics.session("accepted");
        Ok(session)
    }
}

/// Frames in, acks out, for one session. Ends when the edge closes its side,
/// the stream breaks (e.g. an undecodable protobuf message), or the edge hangs up.
async fn relay(
    mut inbound: Streaming<pb::UplinkMessage>,
    run: RunHandle,
    format: Arc<SessionFormat>,
    session: &Session,
    out: mpsc::Sender<Result<pb::DownlinkMessage, Status>>,
) {
    let (ack_tx, mut ack_rx) = mpsc::channel::<pb::FrameAck>(64);
    let forward = {
        let out = out.clone();
        tokio::spawn(async move {
            while let Some(ack) = ack_rx.recv().await {
                if out
                    .send(Ok(downlink(downlink_message::Msg::Ack(ack))))
                    .await
                    .is_err()
                {
                    break;
                }
            }
        })
    };
    while let Some(msg) = inbound.next().await {
        let frame = match msg {
            Ok(pb::UplinkMessage {
                msg: Some(uplink_message::Msg::Frame(f)),
            }) => f,
            Ok(_) => {
                let e = "a second SessionHello or an empty message in the stream";
                session.set_error(e.into());
                let _ = out.send(Err(Status::invalid_argument(e))).await;
                break;
            }
            Err(status) => {
                tracing::warn!(session = %session.session_id, %status, "stream broken");
                session.set_error(status.message().to_string());
                let _ = out
                    .send(Err(Status::invalid_argument(format!(
                        "malformed stream: {}",
                        status.message()
                    ))))
                    .await;
                break;
            }
        };
        let job = Job {
            frame,
            format: Arc::clone(&format),
            stats: Arc::clone(&session.stats),
            reply: ack_tx.clone(),
        };
        if run.jobs.send(job).await.is_err() {
            let _ = out.send(Err(Status::internal("run worker stopped"))).await;
            break;
        }
    }
    drop(ack_tx);
    // Acks for frames still in the worker arrive before the stream closes.
    let _ = forward.await;
}

fn downlink(msg: downlink_message::Msg) -> pb::DownlinkMessage {
    pb::DownlinkMessage { msg: Some(msg) }
}

fn check_hello(hello: &pb::SessionHello) -> CloudResult<SessionFormat> {
    let id_ok = !hello.robot_id.is_empty()
        && hello.robot_id.len() <= 64
        && hello
            .robot_id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
    if !id_ok {
        return Err(CloudError::BadHello(format!(
            "robot_id `{}` must be 1-64 characters of [A-Za-z0-9_-]",
            hello.robot_id
        )));
    }
    let (w, h) = (hello.width, hello.height);
    if w == 0 || h == 0 || u64::from(w) * u64::from(h) > MAX_PIXELS {
        return Err(CloudError::BadHello(format!(
            "frame size {w}x{h} out of range"
        )));
    }
    let color_codec = pb::ColorCodec::try_from(hello.color_codec).map_err(|_| {
        CloudError::Unsupported(format!("unknown colour codec id {}", hello.color_codec))
    })?;
    match color_codec {
        pb::ColorCodec::Jpeg | pb::ColorCodec::Raw | pb::ColorCodec::H264 => {
            if !hello.model_id.is_empty() || !hello.model_sha256.is_empty() {
                return Err(CloudError::Unsupported(format!(
                    "model `{}` announced with classical codec {}",
                    hello.model_id,
                    color_codec.as_str_name()
                )));
            }
        }
        // The model itself is looked up by the caller (it may load weights).
        pb::ColorCodec::LearnedVq => {
            if hello.model_id.is_empty() {
                return Err(CloudError::BadHello(
                    "a COLOR_CODEC_LEARNED_VQ hello must name its model (model_id)".into(),
                ));
            }
        }
        pb::ColorCodec::Unspecified => {
            return Err(CloudError::Unsupported("colour codec not specified".into()))
        }
    }
    if color_codec == pb::ColorCodec::H264 {
        // Refused here rather than on every frame: H.264's 4:2:0 planes need even sizes.
        semlink_rgbd::color::H264Decoder::new(w, h)
            .map_err(|e| CloudError::Unsupported(e.to_string()))?;
    }
    let depth_codec = DepthCodecKind::from_wire(hello.depth_codec)
        .map_err(|e| CloudError::Unsupported(e.to_string()))?;
    Ok(SessionFormat {
        color_codec,
        depth_codec,
        width: w,
        height: h,
        learned: None,
    })
}
