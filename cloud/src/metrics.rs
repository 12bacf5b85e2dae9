//! Prometheus metrics, served as text on `/metrics`.

use prometheus_client::encoding::text::encode;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{exponential_buckets, Histogram};
use prometheus_client::registry::Registry;

type Labels = Vec<(String, String)>;
type HistogramFamily = Family<Labels, Histogram, fn() -> Histogram>;

fn stage_histogram() -> Histogram {
    // 1 ms .. ~16 s: tracking takes tens of ms, mapping lag up to seconds.
    Histogram::new(exponential_buckets(0.001, 2.0, 15))
}

pub struct Metrics {
    registry: Registry,
    pub frames: Family<Labels, Counter>,
    pub bytes: Family<Labels, Counter>,
    pub decode_seconds: Histogram,
    pub edge_dropped: Counter,
    pub unpaired: Counter,
    /// Set from the session registry when `/metrics` is read.
    pub sessions_active: Gauge,
    pub sessions: Family<Labels, Counter>,
    /// Per-stage time per frame (track, segment) and mapping lag (`map_lag`).
    pub stage_seconds: HistogramFamily,
    pub stage_skipped: Family<Labels, Counter>,
    /// Frames waiting in each stage over all live runs; set when `/metrics` is read.
    pub stage_queue: Family<Labels, Gauge>,
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    pub fn new() -> Self {
        let mut registry = Registry::with_prefix("semlink");
        let frames = Family::<Labels, Counter>::default();
        let bytes = Family::<Labels, Counter>::default();
        let decode_seconds = Histogram::new(exponential_buckets(0.0005, 2.0, 12));
        let edge_dropped = Counter::default();
        let unpaired = Counter::default();
        let sessions_active = Gauge::default();
        let sessions = Family::<Labels, Counter>::default();
        let stage_seconds: HistogramFamily = Family::new_with_constructor(stage_histogram);
        let stage_skipped = Family::<Labels, Counter>::default();
        let stage_queue = Family::<Labels, Gauge>::default();
        registry.register(
            "stage_seconds",
            "Per frame: tracking and segmentation time, and mapping lag (received to in the map), by stage",
            stage_seconds.clone(),
        );
        registry.register(
            "stage_skipped_frames",
            "Frames a stage left out to keep up (segmentation: a newer frame replaced it)",
            stage_skipped.clone(),
        );
        registry.register(
            "stage_queue_frames",
            "Frames waiting in a stage, over all live runs",
            stage_queue.clone(),
        );
        registry.register(
            "frames",
            "Frames received, by outcome (ok, duplicate, rejected)",
            frames.clone(),
        );
        registry.register(
            "bytes",
            "Payload bytes received, by kind (color, depth)",
            bytes.clone(),
        );
        registry.register(
            "decode_seconds",
            "Time to decode one frame",
            decode_seconds.clone(),
        );
        registry.register(
            "edge_dropped_frames",
            "Frames the edges dropped from full send queues",
            edge_dropped.clone(),
        );
        registry.register(
            "unpaired_frames",
            "Colour or depth halves that found no partner",
            unpaired.clone(),
        );
        registry.register(
            "sessions_active",
            "Sessions streaming now",
            sessions_active.clone(),
        );
        registry.register(
            "sessions",
            "Sessions opened, by outcome (accepted, refused)",
            sessions.clone(),
        );
        Self {
            registry,
            frames,
            bytes,
            decode_seconds,
            edge_dropped,
            unpaired,
            sessions_active,
            sessions,
            stage_seconds,
            stage_skipped,
            stage_queue,
        }
    }

    fn stage(stage: &str) -> Labels {
        vec![("stage".into(), stage.into())]
    }

    pub fn stage_time(&self, stage: &str, seconds: f64) {
        self.stage_seconds
            .get_or_create(&Self::stage(stage))
            .observe(seconds);
    }

    pub fn stage_skip(&self, stage: &str, frames: u64) {
        self.stage_skipped
            .get_or_create(&Self::stage(stage))
            .inc_by(frames);
    }

    pub fn stage_queue(&self, stage: &str, frames: u64) {
        self.stage_queue
            .get_or_create(&Self::stage(stage))
            .set(i64::try_from(frames).unwrap_or(i64::MAX));
    }

    pub fn frame(&self, outcome: &str) {
        self.frames
            .get_or_create(&vec![("outcome".into(), outcome.into())])
            .inc();
    }

    pub fn add_bytes(&self, kind: &str, n: u64) {
        self.bytes
            .get_or_create(&vec![("kind".into(), kind.into())])
            .inc_by(n);
    }

    pub fn session(&self, outcome: &str) {
        self.sessions
            .get_or_create(&vec![("outcome".into(), outcome.into())])
            .inc();
    }

    pub fn render(&self) -> String {
        let mut s = String::new();
        // Encoding into a String cannot fail.
        let _ = encode(&mut s, &self.registry);
        s
    }
}
