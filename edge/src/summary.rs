//! What a stream run did, printed at the end as a table or one JSON object.

use serde::Serialize;

#[derive(Debug, Clone, Default, Serialize)]
pub struct StreamSummary {
    pub run_id: u64,
    pub frames_read: u64,
    pub frames_skipped: u64,
    pub frames_sent: u64,
    pub frames_acked: u64,
    pub frames_duplicate: u64,
    pub frames_rejected: u64,
    /// Times the cloud could not store a frame and asked for it again (RETRY).
    pub frames_retry_requested: u64,
    pub frames_dropped: u64,
    /// Kept in the on-disk spool while the link could not take them, sent late.
    pub frames_spooled: u64,
    /// Dropped before the queue: device buffer full, colour with no depth.
    pub frames_dropped_at_source: u64,
    pub reconnects: u32,
    pub color_bytes_per_frame: f64,
    pub depth_bytes_per_frame: f64,
    pub color_encode_ms_per_frame: f64,
    pub depth_encode_ms_per_frame: f64,
    /// Send → ack of the frames the cloud stored, over the run; `None` without acks.
    pub ack_latency_ms_p50: Option<f64>,
    pub ack_latency_ms_p99: Option<f64>,
    pub ack_latency_ms_max: Option<f64>,
    pub elapsed_s: f64,
}

impl StreamSummary {
    pub fn table(&self) -> String {
        let rows = [
            ("run id", self.run_id.to_string()),
            ("frames read", self.frames_read.to_string()),
            (
                "frames skipped (bad input)",
                self.frames_skipped.to_string(),
            ),
            ("frames sent", self.frames_sent.to_string()),
            ("frames acknowledged", self.frames_acked.to_string()),
            ("  of which duplicates", self.frames_duplicate.to_string()),
            ("frames rejected by cloud", self.frames_rejected.to_string()),
            (
                "re-sends the cloud asked for",
                self.frames_retry_requested.to_string(),
            ),
            (
                "frames dropped (queue full)",
                self.frames_dropped.to_string(),
            ),
            ("frames spooled to disk", self.frames_spooled.to_string()),
            (
                "frames dropped at the source",
                self.frames_dropped_at_source.to_string(),
            ),
            ("reconnects", self.reconnects.to_string()),
            (
                "colour bytes/frame",
                format!("{:.0}", self.color_bytes_per_frame),
            ),
            (
                "depth bytes/frame",
                format!("{:.0}", self.depth_bytes_per_frame),
            ),
            (
                "colour encode ms/frame",
                format!("{:.2}", self.color_encode_ms_per_frame),
            ),
            (
                "depth encode ms/frame",
                format!("{:.2}", self.depth_encode_ms_per_frame),
            ),
            (
                "ack latency ms p50/p99/max",
                match (
                    self.ack_latency_ms_p50,
                    self.ack_latency_ms_p99,
                    self.ack_latency_ms_max,
                ) {
                    (Some(a), Some(b), Some(c)) => format!("{a:.1}/{b:.1}/{c:.1}"),
                    _ => "-".into(),
                },
            ),
            ("elapsed s", format!("{:.2}", self.elapsed_s)),
        ];
        let mut s = String::from("semlink-edge stream summary\n");
        for (k, v) in rows {
            s.push_str(&format!("  {k:<28} {v:>12}\n"));
        }
        s
    }
}
