//! The gRPC uplink: one bidirectional stream per session, a window of frames in
//! flight, per-frame acks, and reconnect with exponential backoff. Frames not
//! acknowledged when a session breaks go back to the queue and are re-sent.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use semlink_proto::pb::{self, downlink_message, uplink_client::UplinkClient, uplink_message};
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::metadata::MetadataValue;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint, Identity};
use tonic::Code;

use crate::queue::SendQueue;
use crate::{EdgeError, EdgeResult};

#[derive(Debug, Clone)]
pub struct UplinkConfig {
    pub url: String,
    pub token: String,
    pub hello: pb::SessionHello,
    /// Frames sent but not yet acknowledged, at most.
    pub window: usize,
    /// Consecutive failed connection attempts before giving up.
    pub max_retries: u32,
    pub backoff_initial: Duration,
    pub backoff_max: Duration,
    /// PEM CA bundle for an https:// cloud (the webpki roots otherwise).
    pub ca_file: Option<std::path::PathBuf>,
    /// PEM certificate chain and key for a cloud that asks for one (mutual TLS).
    pub client_identity: Option<ClientIdentity>,
}

/// The edge's TLS client certificate (`--client-cert`, `--client-key`).
#[derive(Debug, Clone, PartialEq)]
pub struct ClientIdentity {
    pub cert: std::path::PathBuf,
    pub key: std::path::PathBuf,
}

#[derive(Debug, Default)]
pub struct UplinkStats {
    pub sent: AtomicU64,
    pub acked: AtomicU64,
    pub duplicate: AtomicU64,
    pub rejected: AtomicU64,
    /// RETRY answers: frames the cloud could not store, kept and sent again.
    pub retried: AtomicU64,
    pub reconnects: AtomicU32,
    /// Sessions the cloud accepted (systemd READY=1 after the first).
    pub sessions: AtomicU32,
    /// Acks that asked for a keyframe (the cloud lost an H.264 reference): the
    /// encode thread makes its next colour frame one when this moves.
    pub keyframe_requests: AtomicU64,
    /// Bumped by every sign of life (frame read, ack, connection attempt,
    /// backoff step): the systemd watchdog is pinged only while it moves.
    pub heartbeat: AtomicU64,
    /// Send → ack of each frame the cloud stored (OK or DUPLICATE), this session's
    /// sends only (a re-sent frame counts from its last send).
    pub ack_latency: AckLatency,
}

impl UplinkStats {
    pub fn beat(&self) {
        self.heartbeat.fetch_add(1, Ordering::Relaxed);
    }
}

/// Ack latencies in microseconds, 1 µs to [`ACK_LATENCY_MAX_US`] at 2 significant
/// digits: a fixed few kB however long the agent runs.
#[derive(Debug)]
pub struct AckLatency(Mutex<hdrhistogram::Histogram<u64>>);

/// Longer acks are counted as this long.
pub const ACK_LATENCY_MAX_US: u64 = 600_000_000;

impl Default for AckLatency {
    fn default() -> Self {
        let h = hdrhistogram::Histogram::new_with_bounds(1, ACK_LATENCY_MAX_US, 2)
            .expect("constant bounds: 1 < max, 2 significant digits");
        Self(Mutex::new(h))
    }
}

impl AckLatency {
    pub fn record(&self, latency: Duration) {
        let us = u64::try_from(latency.as_micros()).unwrap_or(u64::MAX);
        self.lock()
            .saturating_record(us.clamp(1, ACK_LATENCY_MAX_US));
    }

    /// The latency at `quantile` (0..=1) in ms; `None` before the first ack.
    pub fn quantile_ms(&self, quantile: f64) -> Option<f64> {
        let h = self.lock();
        (!h.is_empty()).then(|| h.value_at_quantile(quantile) as f64 * 1e-3)
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, hdrhistogram::Histogram<u64>> {
        self.0.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

/// Frames sent and not yet acknowledged, by sequence, with when they were sent.
type InFlight = BTreeMap<u64, (Instant, pb::Frame)>;

/// Why a session ended early.
enum SessionEnd {
    /// Worth retrying: the link or the server went away.
    Broken(String),
    /// Retrying cannot help (bad token, refused codec).
    Refused(String),
}

pub async fn run(
    queue: Arc<SendQueue<pb::Frame>>,
    cfg: UplinkConfig,
    stats: Arc<UplinkStats>,
) -> EdgeResult<()> {
    let endpoint = Endpoint::from_shared(cfg.url.clone())
        .map_err(|e| EdgeError::Connect {
            url: cfg.url.clone(),
            why: e.to_string(),
        })?
        .connect_timeout(Duration::from_secs(5))
        .tcp_nodelay(true);
    let endpoint = if cfg.url.starts_with("https://") {
        endpoint
            .tls_config(tls_config(&cfg)?)
            .map_err(|e| EdgeError::Connect {
                url: cfg.url.clone(),
                why: format!("TLS: {e}"),
            })?
    } else {
        endpoint
    };
    let mut failures = 0u32;
    let mut backoff = cfg.backoff_initial;
    let mut first = true;
    loop {
        stats.beat();
        let outcome = match endpoint.connect().await {
            Ok(channel) => {
                if !first {
                    stats.reconnects.fetch_add(1, Ordering::Relaxed);
                }
                first = false;
                session(channel, &queue, &cfg, &stats, &mut failures).await
            }
            Err(e) => Err(SessionEnd::Broken(format!("connect: {e}"))),
        };
        match outcome {
            Ok(()) => return Ok(()),
            Err(SessionEnd::Refused(why)) => return Err(EdgeError::Refused(why)),
            Err(SessionEnd::Broken(why)) => {
                failures += 1;
                if failures > cfg.max_retries {
                    return Err(EdgeError::GaveUp {
                        attempts: failures,
                        last: why,
                    });
                }
                tracing::warn!(%why, retry_in_ms = backoff.as_millis() as u64, "uplink broken, reconnecting");
                // In steps, so that a long wait still shows the watchdog we are alive.
                let mut left = backoff;
                while !left.is_zero() {
                    let step = left.min(Duration::from_secs(1));
                    tokio::time::sleep(step).await;
                    left -= step;
                    stats.beat();
                }
                backoff = (backoff * 2).min(cfg.backoff_max);
            }
        }
    }
}

fn tls_config(cfg: &UplinkConfig) -> EdgeResult<ClientTlsConfig> {
    let read = |path: &std::path::Path, what: &str| {
        std::fs::read(path)
            .map_err(|e| EdgeError::Config(format!("reading {what} {}: {e}", path.display())))
    };
    let mut tls = ClientTlsConfig::new();
    if let Some(id) = &cfg.client_identity {
        let cert = read(&id.cert, "client certificate")?;
        let key = read(&id.key, "client key")?;
        tls = tls.identity(Identity::from_pem(cert, key));
    }
    Ok(match &cfg.ca_file {
        Some(path) => {
            let pem = std::fs::read(path).map_err(|e| {
                EdgeError::Config(format!("reading CA file {}: {e}", path.display()))
            })?;
            tls.ca_certificate(Certificate::from_pem(pem))
        }
        None => tls.with_webpki_roots(),
    })
}

async fn session(
    channel: Channel,
    queue: &SendQueue<pb::Frame>,
    cfg: &UplinkConfig,
    stats: &UplinkStats,
    failures: &mut u32,
) -> Result<(), SessionEnd> {
    let (tx, rx) = mpsc::channel::<pb::UplinkMessage>(cfg.window.max(1));
    let hello = pb::UplinkMessage {
        msg: Some(uplink_message::Msg::Hello(cfg.hello.clone())),
    };
    tx.send(hello)
        .await
        .map_err(|_| SessionEnd::Broken("stream closed".into()))?;
    let mut request = tonic::Request::new(ReceiverStream::new(rx));
    let bearer = MetadataValue::try_from(format!("Bearer {}", cfg.token)).map_err(|_| {
        SessionEnd::Refused("token contains characters not allowed in a header".into())
    })?;
    request.metadata_mut().insert("authorization", bearer);
    let mut inbound = UplinkClient::new(channel)
        .stream(request)
        .await
        .map_err(status_end)?
        .into_inner();
    let accepted = match inbound.message().await.map_err(status_end)? {
        Some(pb::DownlinkMessage {
            msg: Some(downlink_message::Msg::Accepted(a)),
        }) => a,
        other => {
            return Err(SessionEnd::Broken(format!(
                "expected SessionAccepted, got {other:?}"
            )))
        }
    };
    tracing::info!(session = %accepted.session_id, last_sequence = accepted.last_sequence, "session accepted");
    *failures = 0;
    stats.sessions.fetch_add(1, Ordering::Relaxed);
    stats.beat();

    let mut in_flight: InFlight = BTreeMap::new();
    let result = pump(
        queue,
        cfg,
        stats,
        &tx,
        &mut inbound,
        &mut in_flight,
        accepted.last_sequence,
    )
    .await;
    if result.is_err() && !in_flight.is_empty() {
        tracing::info!(
            frames = in_flight.len(),
            "re-queueing unacknowledged frames"
        );
        queue.requeue_front(std::mem::take(&mut in_flight).into_values().map(|(_, f)| f));
    }
    result
}

async fn pump(
    queue: &SendQueue<pb::Frame>,
    cfg: &UplinkConfig,
    stats: &UplinkStats,
    tx: &mpsc::Sender<pb::UplinkMessage>,
    inbound: &mut tonic::Streaming<pb::DownlinkMessage>,
    in_flight: &mut InFlight,
    cloud_last_sequence: u64,
) -> Result<(), SessionEnd> {
    let mut source_done = false;
    loop {
        if source_done && in_flight.is_empty() {
            return Ok(());
        }
        tokio::select! {
            frame = queue.pop(), if !source_done && in_flight.len() < cfg.window => {
                let Some(frame) = frame else {
                    source_done = true;
                    continue;
                };
                let seq = frame.header.as_ref().map_or(0, |h| h.sequence);
                if seq <= cloud_last_sequence {
                    // Arrived before the link broke; only its ack was lost.
                    stats.acked.fetch_add(1, Ordering::Relaxed);
                    stats.duplicate.fetch_add(1, Ordering::Relaxed);
                    continue;
                }
                let msg = pb::UplinkMessage { msg: Some(uplink_message::Msg::Frame(frame.clone())) };
                in_flight.insert(seq, (Instant::now(), frame));
                if tx.send(msg).await.is_err() {
                    return Err(SessionEnd::Broken("stream closed while sending".into()));
                }
                stats.sent.fetch_add(1, Ordering::Relaxed);
            }
            msg = inbound.message() => {
                match msg.map_err(status_end)? {
                    Some(pb::DownlinkMessage { msg: Some(downlink_message::Msg::Ack(ack)) }) => on_ack(&ack, stats, in_flight)?,
                    Some(other) => tracing::debug!(?other, "ignoring unexpected downlink message"),
                    None => return Err(SessionEnd::Broken("cloud closed the stream".into())),
                }
            }
        }
    }
}

/// Settles one in-flight frame. A RETRY ends the session as broken with the
/// frame still in flight: it is re-queued with the others and sent again after
/// reconnecting (with backoff), never counted as delivered or dropped.
fn on_ack(
    ack: &pb::FrameAck,
    stats: &UplinkStats,
    in_flight: &mut InFlight,
) -> Result<(), SessionEnd> {
    stats.beat();
    if ack.keyframe_request {
        tracing::info!(seq = ack.sequence, detail = %ack.detail, "the cloud asks for a keyframe");
        stats.keyframe_requests.fetch_add(1, Ordering::Relaxed);
    }
    if ack.status == pb::AckStatus::Retry as i32 && in_flight.contains_key(&ack.sequence) {
        stats.retried.fetch_add(1, Ordering::Relaxed);
        return Err(SessionEnd::Broken(format!(
            "the cloud could not store frame {}: {}",
            ack.sequence, ack.detail
        )));
    }
    let Some((sent, _)) = in_flight.remove(&ack.sequence) else {
        tracing::debug!(seq = ack.sequence, "ack for a frame not in flight");
        return Ok(());
    };
    match pb::AckStatus::try_from(ack.status) {
        Ok(pb::AckStatus::Ok) => {
            stats.ack_latency.record(sent.elapsed());
            stats.acked.fetch_add(1, Ordering::Relaxed);
        }
        Ok(pb::AckStatus::Duplicate) => {
            stats.ack_latency.record(sent.elapsed());
            stats.acked.fetch_add(1, Ordering::Relaxed);
            stats.duplicate.fetch_add(1, Ordering::Relaxed);
        }
        _ => {
            stats.rejected.fetch_add(1, Ordering::Relaxed);
            tracing::warn!(seq = ack.sequence, detail = %ack.detail, "cloud rejected frame");
        }
    }
    Ok(())
}

fn status_end(status: tonic::Status) -> SessionEnd {
    let why = format!("{:?}: {}", status.code(), status.message());
    match status.code() {
        Code::Unauthenticated
        | Code::PermissionDenied
        | Code::FailedPrecondition
        | Code::InvalidArgument => SessionEnd::Refused(why),
        _ => SessionEnd::Broken(why),
    }
}
