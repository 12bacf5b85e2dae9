//! `track --plot`: the error against ground truth over time, with loop closures,
//! relocalizations, frames tracked by depth alone and lost frames marked, so that the cause of a jump is shown.

use std::io::Write;
use std::path::Path;

use semlink_nn::plot::{line_plot_with_markers, Markers, Series};

use crate::localize::evaluate::FrameError;
use crate::localize::tracker::{TrackOutput, TrackState};
use crate::{CloudError, CloudResult};

/// Stamps of the frames where something happened that can explain a jump.
#[derive(Default)]
pub struct PlotEvents {
    pub loop_closed: Vec<u64>,
    pub relocalized: Vec<u64>,
    /// Tracked by ICP alone: where colour gave too little, and drift along
    /// what the surfaces leave free starts.
    pub depth_only: Vec<u64>,
    pub lost: Vec<u64>,
}

impl PlotEvents {
    pub(super) fn note(&mut self, p: &TrackOutput) {
        if p.loop_closed {
            self.loop_closed.push(p.stamp_ns);
        }
        match p.state {
            TrackState::Relocalized => self.relocalized.push(p.stamp_ns),
            TrackState::TrackedDepthOnly => self.depth_only.push(p.stamp_ns),
            TrackState::Lost => self.lost.push(p.stamp_ns),
            _ => {}
        }
    }
}

/// Writes the PNG at `path` and the numbers beside it (`.csv`).
pub fn write(
    path: &Path,
    title: &str,
    errors: &[FrameError],
    events: &PlotEvents,
) -> CloudResult<()> {
    let t0 = errors.first().map_or(0, |e| e.stamp_ns);
    let seconds = |t: u64| t.saturating_sub(t0) as f64 * 1e-9;
    let cm = |f: fn(&FrameError) -> f64| -> Vec<(f64, f64)> {
        errors
            .iter()
            .map(|e| (seconds(e.stamp_ns), 100.0 * f(e)))
            .collect()
    };
    let series = [
        Series::new("ATE (cm)", cm(|e| e.ate_m)),
        Series::new("frame-to-frame error (cm)", cm(|e| e.step_m)),
    ];
    let marks = |name: &str, stamps: &[u64]| Markers {
        name: name.into(),
        xs: stamps.iter().map(|&t| seconds(t)).collect(),
    };
    let markers = [
        marks("loop closed", &events.loop_closed),
        marks("relocalized", &events.relocalized),
        marks("depth only", &events.depth_only),
        marks("lost", &events.lost),
    ];
    line_plot_with_markers(path, title, "time (s)", "error (cm)", &series, &markers)
        .map_err(|e| CloudError::Internal(e.to_string()))?;
    let csv = path.with_extension("csv");
    let io = |e: std::io::Error| CloudError::Internal(format!("{}: {e}", csv.display()));
    let mut f = std::io::BufWriter::new(std::fs::File::create(&csv).map_err(io)?);
    writeln!(f, "stamp_s,ate_m,step_m").map_err(io)?;
    for e in errors {
        writeln!(
            f,
            "{:.6},{:.5},{:.5}",
            e.stamp_ns as f64 * 1e-9,
            e.ate_m,
            e.step_m
        )
        .map_err(io)?;
    }
    f.flush().map_err(io)
}
