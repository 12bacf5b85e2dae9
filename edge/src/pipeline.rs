//! The edge's threads: a blocking capture+encode thread feeding the send queue,
//! and the async uplink task draining it. Shutdown: the producer closes the
//! queue at the end of the source; the uplink closes it if the link is refused.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};
use semlink_proto::pb;

use crate::capture::RgbdSource;
use crate::encode::FrameEncoder;
use crate::queue::{OverflowPolicy, SendQueue};
use crate::spool::Spool;
use crate::summary::StreamSummary;
use crate::uplink::{self, UplinkConfig, UplinkStats};
use crate::EdgeResult;

pub struct StreamConfig {
    pub uplink: UplinkConfig,
    pub queue_capacity: usize,
    /// On-disk spool for a live source's overflow: directory, max bytes, max age.
    pub spool: Option<(std::path::PathBuf, u64, std::time::Duration)>,
    pub progress: bool,
    /// Shared with whoever watches the stream (the systemd watchdog).
    pub stats: Arc<UplinkStats>,
    /// Once set, no more frames are read; those read are still sent.
    pub stop: Arc<AtomicBool>,
}

/// A source that fails this many frames in a row is taken to be gone.
const MAX_CONSECUTIVE_SOURCE_ERRORS: u32 = 30;

#[derive(Default)]
struct ProducerTotals {
    read: u64,
    skipped: u64,
    color_bytes: u64,
    depth_bytes: u64,
    color_ms: f64,
    depth_ms: f64,
    /// Why the source was given up on, if it was.
    failed: Option<String>,
    source_dropped: u64,
}

pub async fn stream(
    mut source: Box<dyn RgbdSource>,
    mut encoder: FrameEncoder,
    cfg: StreamConfig,
) -> EdgeResult<StreamSummary> {
    let started = Instant::now();
    let policy = if source.is_live() {
        OverflowPolicy::DropOldest
    } else {
        OverflowPolicy::Block
    };
    let mut queue = SendQueue::<pb::Frame>::new(cfg.queue_capacity, policy);
    if let Some((dir, max_bytes, max_age)) = &cfg.spool {
        let spool = Spool::new(dir, *max_bytes, *max_age)?;
        queue = queue.with_overflow(Box::new(spool), |f| {
            f.header.as_ref().map_or(0, |h| h.sequence)
        });
    }
    let queue = Arc::new(queue);
    let total = source.remaining();
    let stats = cfg.stats;
    let producer = {
        let queue = Arc::clone(&queue);
        let stats = Arc::clone(&stats);
        let stop = cfg.stop;
        std::thread::Builder::new()
            .name("capture-encode".into())
            .spawn(move || produce(source.as_mut(), &mut encoder, &queue, &stats, &stop))
            .map_err(|e| {
                crate::EdgeError::Config(format!("cannot start the capture thread: {e}"))
            })?
    };
    let progress = progress_bar(cfg.progress, total, Arc::clone(&stats));
    let run_id = cfg.uplink.hello.run_id;
    let result = uplink::run(Arc::clone(&queue), cfg.uplink, Arc::clone(&stats)).await;
    queue.close();
    if let Some((bar, ticker)) = progress {
        ticker.abort();
        bar.finish_and_clear();
    }
    let totals = tokio::task::spawn_blocking(move || producer.join())
        .await
        .ok()
        .and_then(Result::ok)
        .unwrap_or_default();
    result?;
    if let Some(why) = totals.failed {
        return Err(crate::EdgeError::Source(why));
    }
    let n = totals.read.saturating_sub(totals.skipped).max(1) as f64;
    Ok(StreamSummary {
        run_id,
        frames_read: totals.read,
        frames_skipped: totals.skipped,
        frames_sent: stats.sent.load(Ordering::Relaxed),
        frames_acked: stats.acked.load(Ordering::Relaxed),
        frames_duplicate: stats.duplicate.load(Ordering::Relaxed),
        frames_rejected: stats.rejected.load(Ordering::Relaxed),
        frames_retry_requested: stats.retried.load(Ordering::Relaxed),
        frames_dropped: queue.dropped(),
        frames_spooled: queue.overflowed(),
        frames_dropped_at_source: totals.source_dropped,
        reconnects: stats.reconnects.load(Ordering::Relaxed),
        color_bytes_per_frame: totals.color_bytes as f64 / n,
        depth_bytes_per_frame: totals.depth_bytes as f64 / n,
        color_encode_ms_per_frame: totals.color_ms / n,
        depth_encode_ms_per_frame: totals.depth_ms / n,
        ack_latency_ms_p50: stats.ack_latency.quantile_ms(0.5),
        ack_latency_ms_p99: stats.ack_latency.quantile_ms(0.99),
        ack_latency_ms_max: stats.ack_latency.quantile_ms(1.0),
        elapsed_s: started.elapsed().as_secs_f64(),
    })
}

fn produce(
    source: &mut dyn RgbdSource,
    encoder: &mut FrameEncoder,
    queue: &SendQueue<pb::Frame>,
    stats: &UplinkStats,
    stop: &AtomicBool,
) -> ProducerTotals {
    let mut t = ProducerTotals::default();
    let mut errors_in_a_row = 0;
    // What the encoder last saw of the cloud's keyframe requests and of the
    // queue's drops: a dropped frame breaks an inter-coded stream, so the next
    // frame is made a keyframe at once rather than a round trip later.
    let (mut requests_seen, mut dropped_seen) = (0, 0);
    while !queue.is_closed() && !stop.load(Ordering::Relaxed) {
        let frame = match source.next_frame() {
            Ok(Some(frame)) => frame,
            Ok(None) => break,
            Err(e) => {
                // A bad frame in the middle of a source is reported and skipped;
                // a source that only fails is gone, and the stream ends with why.
                t.read += 1;
                t.skipped += 1;
                errors_in_a_row += 1;
                tracing::error!(error = %e, "skipping frame");
                if errors_in_a_row >= MAX_CONSECUTIVE_SOURCE_ERRORS {
                    t.failed = Some(format!(
                        "{} failed {errors_in_a_row} frames in a row, last: {e}",
                        source.describe()
                    ));
                    break;
                }
                continue;
            }
        };
        errors_in_a_row = 0;
        stats.beat();
        t.read += 1;
        let (requests, dropped) = (
            stats.keyframe_requests.load(Ordering::Relaxed),
            queue.dropped(),
        );
        if requests != requests_seen || dropped != dropped_seen {
            encoder.request_keyframe();
            (requests_seen, dropped_seen) = (requests, dropped);
        }
        match encoder.encode(&frame) {
            Ok((mut wire, timing)) => {
                t.color_ms += timing.color_ms;
                t.depth_ms += timing.depth_ms;
                t.color_bytes += wire.color.as_ref().map_or(0, |c| c.data.len()) as u64;
                t.depth_bytes += wire.depth.as_ref().map_or(0, |d| d.data.len()) as u64;
                if let Some(h) = wire.header.as_mut() {
                    h.edge_dropped_total = queue.dropped();
                }
                queue.push(wire);
            }
            Err(e) => {
                t.skipped += 1;
                tracing::error!(error = %e, "cannot encode frame, skipping");
            }
        }
    }
    queue.close();
    t.source_dropped = source.dropped_at_source();
    t
}

fn progress_bar(
    enabled: bool,
    total: Option<usize>,
    stats: Arc<UplinkStats>,
) -> Option<(ProgressBar, tokio::task::JoinHandle<()>)> {
    if !enabled {
        return None;
    }
    let bar = ProgressBar::new(total.unwrap_or(0) as u64);
    let style = ProgressStyle::with_template(
        "{spinner} {msg} [{bar:30}] {pos}/{len} frames acked, {per_sec}, eta {eta}",
    )
    .unwrap_or_else(|_| ProgressStyle::default_bar());
    bar.set_style(style);
    bar.set_message("streaming");
    let b = bar.clone();
    let ticker = tokio::spawn(async move {
        loop {
            b.set_position(stats.acked.load(Ordering::Relaxed));
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    });
    Some((bar, ticker))
}
