//! Prometheus metrics, served as text on `/metrics`.

use prometheus_client::encoding::text::encode;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{exponential_buckets, Histogram};
use prometheus_client::registry::Registry;

type Labels = Vec<(String, String)>;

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
        }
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
