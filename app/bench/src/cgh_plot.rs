//! The CGH benchmark's plot (plotters): one panel per workload, run time against error on log
//! axes, a marker per row (hollow where the time was extrapolated from a subset) and each
//! panel's Pareto front (the rows no other row beats in both time and error).

use crate::Result;
use plotters::prelude::*;
use std::path::Path;
use std::sync::OnceLock;

/// One row of the benchmark as the plot sees it.
pub struct PlotPoint {
    /// The curve it belongs to (a method family, or the fast method with a skip).
    pub series: String,
    /// Run time, seconds.
    pub time_s: f64,
    /// Relative error.
    pub error: f64,
    /// Timed on a subset and scaled up.
    pub hollow: bool,
}

/// Where Debian's DejaVu fonts (the package fonts-dejavu-core) put the sans-serif face.
const FONT_FILE: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

/// Registers the labels' font with plotters once per process.
fn font() -> Result<()> {
    static FONT: OnceLock<Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let bytes = std::fs::read(FONT_FILE).map_err(|e| {
            format!(
                "the plot's font {FONT_FILE}: {e} (install the Debian package fonts-dejavu-core)"
            )
        })?;
        // Plotters keeps the face for the whole process.
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| format!("{FONT_FILE} is not a font plotters can read"))
    })
    .clone()
    .map_err(crate::BenchError::Refused)
}

const COLOURS: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
    RGBColor(188, 189, 34),
    RGBColor(90, 90, 90),
];

/// The points of `pts` on the Pareto front (lower time and lower error are better), by time.
pub fn pareto_front(pts: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut sorted: Vec<(f64, f64)> = pts.to_vec();
    sorted.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let mut front: Vec<(f64, f64)> = Vec::new();
    for p in sorted {
        if front.last().is_none_or(|last| p.1 < last.1) {
            front.push(p);
        }
    }
    front
}

/// Lower and upper bounds of a log axis around `values`, a little beyond them.
fn log_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, 0.0f64), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    if !(lo.is_finite() && hi > 0.0) {
        return (1e-3, 1.0);
    }
    (lo / 2.0, hi * 2.0)
}

fn plot_error(e: impl std::fmt::Display) -> crate::BenchError {
    crate::BenchError::Refused(format!("drawing the plot: {e}"))
}

/// Draws `panels` (title, points) side by side into the PNG `path`; `error_label` names the
/// error axis.
pub fn plot_panels(
    path: &Path,
    error_label: &str,
    panels: &[(String, Vec<PlotPoint>)],
) -> Result<()> {
    font()?;
    let cols = panels.len().clamp(1, 2);
    let rows = panels.len().div_ceil(cols).max(1);
    let (pw, ph) = (720u32, 520u32);
    let root = BitMapBackend::new(path, (pw * cols as u32, ph * rows as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    // One colour per series across all panels.
    let mut names: Vec<&str> = Vec::new();
    for (_, pts) in panels {
        for p in pts {
            if !names.contains(&p.series.as_str()) {
                names.push(&p.series);
            }
        }
    }
    let colour = |s: &str| COLOURS[names.iter().position(|n| *n == s).unwrap_or(0) % COLOURS.len()];
    for (area, (title, pts)) in root.split_evenly((rows, cols)).iter().zip(panels) {
        // Zero errors (a method exact at f64) drawn at the axis floor.
        let err = |p: &PlotPoint| p.error.max(1e-16);
        let (x0, x1) = log_range(pts.iter().map(|p| p.time_s));
        let (y0, y1) = log_range(pts.iter().map(err));
        let mut chart = ChartBuilder::on(area)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(70)
            .build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())
            .map_err(plot_error)?;
        chart
            .configure_mesh()
            .x_desc("run time (s)")
            .y_desc(error_label)
            .x_label_formatter(&|v| format!("{v:.0e}"))
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .draw()
            .map_err(plot_error)?;
        for name in &names {
            let c = colour(name);
            let mine: Vec<&PlotPoint> = pts.iter().filter(|p| p.series == *name).collect();
            if mine.is_empty() {
                continue;
            }
            chart
                .draw_series(mine.iter().map(|p| {
                    let style = if p.hollow {
                        c.stroke_width(2)
                    } else {
                        c.filled()
                    };
                    Circle::new((p.time_s, err(p)), 5, style)
                }))
                .map_err(plot_error)?
                .label(*name)
                .legend(move |(x, y)| Circle::new((x, y), 5, c.filled()));
        }
        let front = pareto_front(&pts.iter().map(|p| (p.time_s, err(p))).collect::<Vec<_>>());
        chart
            .draw_series(LineSeries::new(front, BLACK.stroke_width(1)))
            .map_err(plot_error)?
            .label("Pareto front (hollow: extrapolated)")
            .legend(|(x, y)| PathElement::new(vec![(x - 8, y), (x + 8, y)], BLACK));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .draw()
            .map_err(plot_error)?;
    }
    root.present().map_err(plot_error)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_front_keeps_only_rows_nothing_beats_in_both() {
        let pts = [
            (1.0, 1e-3),
            (2.0, 1e-6),
            (3.0, 1e-4),
            (0.5, 1e-2),
            (2.5, 1e-7),
        ];
        assert_eq!(
            pareto_front(&pts),
            vec![(0.5, 1e-2), (1.0, 1e-3), (2.0, 1e-6), (2.5, 1e-7)]
        );
    }
}
