//! Line plots to PNG (plotters), for training curves and evaluation figures.

use std::path::Path;

use plotters::element::DashedPathElement;
use plotters::prelude::*;

use crate::{NnError, NnResult};

#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

impl Series {
    pub fn new(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            points,
        }
    }
}

fn bounds(series: &[Series]) -> ((f64, f64), (f64, f64)) {
    let pts = series.iter().flat_map(|s| s.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in pts.filter(|(x, y)| x.is_finite() && y.is_finite()) {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if x0 > x1 {
        return ((0.0, 1.0), (0.0, 1.0));
    }
    let pad = ((y1 - y0) * 0.05).max(1e-9);
    let xpad = if x1 > x0 { 0.0 } else { 1.0 };
    ((x0 - xpad, x1 + xpad), (y0 - pad, y1 + pad))
}

/// Vertical lines at the x of events of one kind (a loop closure, a relocalization).
#[derive(Debug, Clone)]
pub struct Markers {
    pub name: String,
    pub xs: Vec<f64>,
}

/// One chart with a line (and dots) per series and a legend.
pub fn line_plot(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> NnResult<()> {
    line_plot_with_markers(path, title, x_label, y_label, series, &[])
}

/// [`line_plot`] with each kind of event drawn as dashed vertical lines in a colour of its own.
pub fn line_plot_with_markers(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    markers: &[Markers],
) -> NnResult<()> {
    let err = |e: String| NnError::Plot(format!("{}: {e}", path.display()));
    let root = BitMapBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let ((x0, x1), (y0, y1)) = bounds(series);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(65)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| err(e.to_string()))?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .draw()
        .map_err(|e| err(e.to_string()))?;
    for (i, s) in series.iter().enumerate() {
        let color = Palette99::pick(i).stroke_width(2);
        chart
            .draw_series(LineSeries::new(s.points.iter().copied(), color))
            .map_err(|e| err(e.to_string()))?
            .label(s.name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
        if s.points.len() <= 40 {
            chart
                .draw_series(s.points.iter().map(|&p| Circle::new(p, 3, color.filled())))
                .map_err(|e| err(e.to_string()))?;
        }
    }
    for (i, m) in markers.iter().enumerate() {
        let color = Palette99::pick(series.len() + i).stroke_width(1);
        let lines =
            m.xs.iter()
                .filter(|x| x.is_finite())
                .map(|&x| DashedPathElement::new(vec![(x, y0), (x, y1)], 4, 4, color));
        chart
            .draw_series(lines)
            .map_err(|e| err(e.to_string()))?
            .label(format!("{} ({})", m.name, m.xs.len()))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(e.to_string()))?;
    root.present().map_err(|e| err(e.to_string()))
}
