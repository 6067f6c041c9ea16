//! Line plots for people: several series with optional 1-sigma error bands,
//! a linear or logarithmic y axis, labelled vertical markers. `waveform.png`
//! and the gallery's plots are drawn here, to PNG (8-bit palette) or SVG.

use super::picture::{register_fonts, write_rgb_png, Rgb};
use super::{write_bytes_atomic, OutputError};
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use std::path::Path;

/// One curve, with optional 1-sigma errors drawn as a band.
#[derive(Clone, Debug, Default)]
pub struct Series {
    pub label: String,
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    pub y_err: Option<Vec<f64>>,
}

/// A line plot.
#[derive(Clone, Debug, Default)]
pub struct LinePlot {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub log_y: bool,
    /// A linear y axis that starts at 0 (a fraction, a count): a small change
    /// then looks small, not like a fall to nothing.
    pub y_from_zero: bool,
    pub series: Vec<Series>,
    /// Vertical markers: (x, label).
    pub markers: Vec<(f64, String)>,
}

/// Picture size of a plot, pixels.
pub const PLOT_SIZE: (u32, u32) = (760, 440);

const COLOURS: [RGBColor; 6] = [
    RGBColor(20, 20, 20),
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
];

fn drawing_error<E: std::fmt::Display>(e: E) -> OutputError {
    OutputError::Inconsistent(format!("drawing failed: {e}"))
}

/// The x range and (positive, for log) y range that hold every point. On a
/// log axis the bottom is set by the points, not by their error bands (a
/// band reaching zero would stretch the axis without end): bands are cut at
/// the axis; the top leaves room for the legend.
fn ranges(plot: &LinePlot) -> ((f64, f64), (f64, f64)) {
    let mut x = (f64::INFINITY, f64::NEG_INFINITY);
    let mut y = (f64::INFINITY, f64::NEG_INFINITY);
    for s in &plot.series {
        for (i, (&xi, &yi)) in s.x.iter().zip(&s.y).enumerate() {
            if !xi.is_finite() || !yi.is_finite() {
                continue;
            }
            x = (x.0.min(xi), x.1.max(xi));
            let e = s.y_err.as_ref().and_then(|e| e.get(i)).copied().filter(|e| e.is_finite()).unwrap_or(0.0).abs();
            let candidates = if plot.log_y { [yi, yi + e, yi] } else { [yi, yi + e, yi - e] };
            for v in candidates {
                if !plot.log_y || v > 0.0 {
                    y = (y.0.min(v), y.1.max(v));
                }
            }
        }
    }
    for (m, _) in &plot.markers {
        if m.is_finite() {
            x = (x.0.min(*m), x.1.max(*m));
        }
    }
    if !x.0.is_finite() {
        x = (0.0, 1.0);
    }
    if x.1 <= x.0 {
        x = (x.0 - 0.5, x.0 + 0.5);
    }
    if plot.log_y {
        if !y.0.is_finite() {
            y = (1e-30, 1e-29);
        }
        // More than 12 decades would show rounding noise, not signal.
        y.0 = y.0.max(y.1 * 1e-12);
        (x, (y.0 / 3.0, y.1 * 30.0))
    } else {
        if !y.0.is_finite() {
            y = (0.0, 1.0);
        }
        if plot.y_from_zero {
            y.0 = y.0.min(0.0);
        }
        let span = if y.1 > y.0 { y.1 - y.0 } else { 1.0 };
        (x, (y.0 - 0.05 * span, y.1 + 0.25 * span))
    }
}

/// Runs of consecutive points that can be drawn (finite; positive for log).
fn runs(s: &Series, log_y: bool, y_floor: f64) -> Vec<Vec<(f64, f64, f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64, f64, f64)>> = vec![Vec::new()];
    for (i, (&x, &y)) in s.x.iter().zip(&s.y).enumerate() {
        let e = s.y_err.as_ref().and_then(|e| e.get(i)).copied().filter(|e| e.is_finite()).unwrap_or(0.0).abs();
        let ok = x.is_finite() && y.is_finite() && (!log_y || y > 0.0);
        if ok {
            let lo = if log_y { (y - e).max(y_floor) } else { y - e };
            out.last_mut().expect("never empty").push((x, y, lo, y + e));
        } else if !out.last().expect("never empty").is_empty() {
            out.push(Vec::new());
        }
    }
    out.retain(|r| !r.is_empty());
    out
}

fn draw_on<DB, Y>(root: &DrawingArea<DB, plotters::coord::Shift>, plot: &LinePlot, x: (f64, f64), y: Y, y_floor: f64) -> Result<(), Box<dyn std::error::Error>>
where
    DB: DrawingBackend,
    DB::ErrorType: 'static,
    Y: AsRangedCoord<Value = f64>,
    Y::CoordDescType: ValueFormatter<f64>,
{
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(root)
        .caption(&plot.title, ("sans-serif", 16))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(72)
        .build_cartesian_2d::<RangedCoordf64, Y>((x.0..x.1).into(), y)?;
    chart
        .configure_mesh()
        .x_desc(plot.x_label.as_str())
        .y_desc(plot.y_label.as_str())
        .label_style(("sans-serif", 12))
        .axis_desc_style(("sans-serif", 13))
        .y_label_formatter(&|v| super::picture::fmt_num(*v))
        .x_label_formatter(&|v| super::picture::fmt_num(*v))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    for (k, s) in plot.series.iter().enumerate() {
        let colour = COLOURS[k % COLOURS.len()];
        let segments = runs(s, plot.log_y, y_floor);
        for run in &segments {
            if s.y_err.is_some() {
                let band: Vec<(f64, f64)> = run.iter().map(|p| (p.0, p.3)).chain(run.iter().rev().map(|p| (p.0, p.2))).collect();
                chart.draw_series(std::iter::once(Polygon::new(band, colour.mix(0.15).filled())))?;
            }
        }
        let mut first = true;
        for run in &segments {
            let line = LineSeries::new(run.iter().map(|p| (p.0, p.1)), colour.stroke_width(if k == 0 { 2 } else { 1 }));
            let drawn = chart.draw_series(line)?;
            if first {
                drawn.label(s.label.as_str()).legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2)));
                first = false;
            }
            if run.len() == 1 {
                chart.draw_series(std::iter::once(Circle::new((run[0].0, run[0].1), 2, colour.filled())))?;
            }
        }
    }
    let y_range = chart.y_range();
    for (m, (mx, label)) in plot.markers.iter().enumerate() {
        if !mx.is_finite() {
            continue;
        }
        let grey = RGBColor(110, 110, 110);
        chart.draw_series(DashedLineSeries::new(vec![(*mx, y_range.start), (*mx, y_range.end)], 6, 4, grey.stroke_width(1)))?;
        // Labels at the foot of the line, clear of the legend at the top.
        let pos = chart.backend_coord(&(*mx, y_range.start));
        // Staggered, so that two close markers (a gate's edges) both read.
        root.draw_text(label, &("sans-serif", 11).into_font().color(&grey), (pos.0 + 3, pos.1 - 15 - 13 * (m as i32 % 2)))?;
    }
    if plot.series.iter().any(|s| !s.label.is_empty()) {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(180, 180, 180))
            .label_font(("sans-serif", 12))
            .draw()?;
    }
    root.present()?;
    Ok(())
}

fn draw_any<DB: DrawingBackend>(root: DrawingArea<DB, plotters::coord::Shift>, plot: &LinePlot) -> Result<(), OutputError>
where
    DB::ErrorType: 'static,
{
    register_fonts();
    let (x, y) = ranges(plot);
    let r = if plot.log_y { draw_on(&root, plot, x, (y.0..y.1).log_scale(), y.0) } else { draw_on(&root, plot, x, y.0..y.1, y.0) };
    r.map_err(drawing_error)
}

/// Draws `plot` into an RGB raster of `size` pixels.
pub fn render_plot(plot: &LinePlot, size: (u32, u32)) -> Result<Rgb, OutputError> {
    let mut pic = Rgb { width: size.0 as usize, height: size.1 as usize, data: vec![255; size.0 as usize * size.1 as usize * 3] };
    draw_any(BitMapBackend::with_buffer(&mut pic.data, size).into_drawing_area(), plot)?;
    Ok(pic)
}

/// Draws `plot` to an 8-bit RGB PNG of [`PLOT_SIZE`].
pub fn draw_plot_png(path: &Path, plot: &LinePlot) -> Result<(), OutputError> {
    let pic = render_plot(plot, PLOT_SIZE)?;
    write_rgb_png(path, &pic, &[("Title".into(), plot.title.clone())])
}

/// Draws `plot` to an SVG file of [`PLOT_SIZE`].
pub fn draw_plot_svg(path: &Path, plot: &LinePlot) -> Result<(), OutputError> {
    let mut text = String::new();
    draw_any(SVGBackend::with_string(&mut text, PLOT_SIZE).into_drawing_area(), plot)?;
    write_bytes_atomic(path, text.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_plot_skips_non_positive_points_and_draws() {
        let s = Series {
            label: "a".into(),
            x: vec![0.0, 1.0, 2.0, 3.0, 4.0],
            y: vec![1e-15, 0.0, 2e-15, f64::NAN, 3e-15],
            y_err: Some(vec![5e-16, 0.0, 3e-15, 0.0, 1e-16]),
        };
        let r = runs(&s, true, 1e-20);
        assert_eq!(r.len(), 3);
        assert_eq!(r[1][0].2, 1e-20, "a band below zero stops at the axis floor");
        let plot = LinePlot { log_y: true, series: vec![s, Series::default()], markers: vec![(2.5, "gate".into())], ..Default::default() };
        let pic = render_plot(&plot, (300, 200)).unwrap();
        assert!(pic.data.iter().any(|&b| b != 255));
        let empty = LinePlot { log_y: true, ..Default::default() };
        render_plot(&empty, (300, 200)).unwrap();
    }
}
