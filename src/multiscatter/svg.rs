//! The ratio plot of `undique multiscatter`, drawn with plotters' SVG back
//! end: total over single scattering versus penetration depth, one curve per
//! field of view, with ±1σ error bars, on a log axis when the ratios span
//! more than a decade. Analytic models (`RatioTable::models`) are drawn as
//! dashed lines in the colour of their field of view, one dash pattern per
//! model. Text is measured with the embedded font of `output::picture`, so the
//! default build stays free of system libraries.

use super::RatioTable;
use plotters::coord::ranged1d::ValueFormatter;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

const WIDTH: u32 = 820;
const HEIGHT: u32 = 540;
/// Width of the legend column on the right.
const LEGEND_W: u32 = 180;
/// Distinguishable on white and in grey-scale print (Okabe–Ito palette).
const COLOURS: [RGBColor; 8] = [
    RGBColor(0x00, 0x72, 0xB2),
    RGBColor(0xD5, 0x5E, 0x00),
    RGBColor(0x00, 0x9E, 0x73),
    RGBColor(0xCC, 0x79, 0xA7),
    RGBColor(0xE6, 0x9F, 0x00),
    RGBColor(0x56, 0xB4, 0xE9),
    RGBColor(0x00, 0x00, 0x00),
    RGBColor(0xF0, 0xE4, 0x42),
];
/// (dash, gap) in pixels of the model curves, in the order of `RatioTable::models`.
const DASHES: [(u32, u32); 3] = [(7, 4), (2, 3), (10, 3)];
const FONT: &str = "sans-serif";

/// A tick label without trailing float noise.
fn label(x: f64) -> String {
    let s = format!("{:.6}", x);
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".to_string() } else { s.to_string() }
}

/// The y range the curves themselves span (not their error bars: one noisy
/// cell must not flatten the others; bars are clipped to the frame).
fn y_extent(table: &RatioTable, cells: &[usize]) -> (f64, f64) {
    let mut lo: f64 = 1.0;
    let mut hi: f64 = 1.0;
    let fov_values = table.fovs.iter().flat_map(|c| cells.iter().map(move |&k| c.ratio[k].value));
    let model_values = table.models.iter().flat_map(|m| m.ratio.iter()).flat_map(|curve| cells.iter().filter_map(move |&k| curve.get(k).copied()));
    for r in fov_values.chain(model_values).filter(|r| r.is_finite()) {
        lo = lo.min(r);
        hi = hi.max(r);
    }
    (lo, hi)
}

/// The plot for `table`, titled `title`, as SVG text.
pub fn ratio_plot_svg(table: &RatioTable, title: &str) -> String {
    // plotters measures text with the embedded font even for SVG.
    crate::output::picture::register_fonts();
    let mut svg = String::new();
    if let Err(e) = draw(&mut svg, table, title) {
        // Drawing fails only on a font or the writer; say so in the file
        // rather than leaving it empty.
        svg = format!("<?xml version=\"1.0\"?>\n<svg xmlns=\"http://www.w3.org/2000/svg\"><!-- plot failed: {e} --></svg>\n");
    }
    svg
}

fn draw(svg: &mut String, table: &RatioTable, title: &str) -> Result<(), String> {
    let cells = table.cloud_cells();
    let layout = &table.layout;
    let base = layout.cloud_base_range_m;
    let x_hi = cells.last().map_or(1.0, |&k| layout.cell_edges_range_m[k + 1] - base).max(1.0);
    let (y_min, y_max) = y_extent(table, &cells);
    // Ratios spanning more than a decade read better on a log axis.
    let log_y = y_max / y_min.max(1e-12) > 8.0;
    let root = SVGBackend::with_string(svg, (WIDTH, HEIGHT)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let (plot_area, legend_area) = root.split_horizontally(WIDTH - LEGEND_W);
    let y_label = format!("total / single-scattering return{}", if log_y { " (log scale)" } else { "" });
    let mut builder = ChartBuilder::on(&plot_area);
    builder.caption(title, (FONT, 15)).margin(12).x_label_area_size(45).y_label_area_size(70);
    if log_y {
        let y_lo = 10f64.powf(y_min.log10().floor());
        let chart = builder.build_cartesian_2d(0.0..x_hi, (y_lo..y_max * 1.15).log_scale()).map_err(|e| e.to_string())?;
        curves(chart, table, &cells, (y_lo, y_max * 1.15), &y_label)?;
    } else {
        let pad = 0.05 * (y_max - y_min).max(0.1);
        let chart = builder.build_cartesian_2d(0.0..x_hi, (y_min - pad)..(y_max + pad)).map_err(|e| e.to_string())?;
        curves(chart, table, &cells, (y_min - pad, y_max + pad), &y_label)?;
    }
    legend(&legend_area, table).map_err(|e| e.to_string())?;
    root.present().map_err(|e| e.to_string())
}

/// Grid, the Monte Carlo curves with their bars, and the model curves, on
/// either y axis (linear or log).
fn curves<DB, Y>(
    mut chart: ChartContext<'_, DB, Cartesian2d<RangedCoordf64, Y>>,
    table: &RatioTable,
    cells: &[usize],
    (y_lo, y_hi): (f64, f64),
    y_label: &str,
) -> Result<(), String>
where
    DB: DrawingBackend,
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let layout = &table.layout;
    chart
        .configure_mesh()
        .x_desc("penetration depth into the cloud (m)")
        .y_desc(y_label)
        .x_label_formatter(&|x| label(*x))
        .y_label_formatter(&|y| label(*y))
        .label_style((FONT, 13))
        .light_line_style(WHITE.mix(0.0))
        .bold_line_style(RGBColor(0xe0, 0xe0, 0xe0))
        .draw()
        .map_err(err)?;
    if y_lo < 1.0 && y_hi > 1.0 {
        let x_hi = chart.x_range().end;
        chart
            .draw_series(DashedLineSeries::new([(0.0, 1.0), (x_hi, 1.0)], 4, 3, RGBColor(0x88, 0x88, 0x88).into()))
            .map_err(err)?;
    }
    let clip = |y: f64| y.clamp(y_lo, y_hi);
    for (i, c) in table.fovs.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let points: Vec<(f64, f64, f64)> = cells
            .iter()
            .filter(|&&k| c.ratio[k].value.is_finite())
            .map(|&k| (layout.cell_depth_m(k), c.ratio[k].value, c.ratio[k].stderr))
            .collect();
        let bars = points
            .iter()
            .filter(|p| p.2.is_finite() && p.2 > 0.0)
            .map(|&(x, y, e)| PathElement::new(vec![(x, clip(y - e)), (x, clip(y + e))], colour.mix(0.6)));
        chart.draw_series(bars).map_err(err)?;
        chart.draw_series(LineSeries::new(points.iter().map(|&(x, y, _)| (x, y)), colour.stroke_width(2))).map_err(err)?;
    }
    for (j, m) in table.models.iter().enumerate() {
        let (dash, gap) = DASHES[j % DASHES.len()];
        for (i, curve) in m.ratio.iter().enumerate() {
            let colour = COLOURS[i % COLOURS.len()];
            let points: Vec<(f64, f64)> = cells
                .iter()
                .filter_map(|&k| curve.get(k).filter(|r| r.is_finite()).map(|&r| (layout.cell_depth_m(k), r)))
                .collect();
            chart.draw_series(DashedLineSeries::new(points, dash, gap, colour.stroke_width(2))).map_err(err)?;
        }
    }
    Ok(())
}

/// The legend column: the fields of view, what the bars are, the photon
/// count, and each model's dash pattern and label.
fn legend<DB: DrawingBackend>(area: &DrawingArea<DB, plotters::coord::Shift>, table: &RatioTable) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let text = |s: &str, x: i32, y: i32, size: u32| Text::new(s.to_string(), (x, y), (FONT, size).into_font());
    let x0 = 10;
    area.draw(&text("receiver FOV", x0, 50, 13))?;
    area.draw(&text("(half-angle)", x0, 66, 13))?;
    let fovs = &table.layout.fov_mrad;
    for (i, f) in fovs.iter().enumerate() {
        let y = 96 + 22 * i as i32;
        area.draw(&PathElement::new(vec![(x0, y), (x0 + 28, y)], COLOURS[i % COLOURS.len()].stroke_width(3)))?;
        area.draw(&text(&format!("{} mrad", label(*f)), x0 + 36, y - 7, 13))?;
    }
    let note_y = 96 + 22 * fovs.len() as i32;
    area.draw(&text("bars: ±1 standard error", x0, note_y, 11))?;
    area.draw(&text(&format!("{} photons", table.histories), x0, note_y + 15, 11))?;
    for (j, m) in table.models.iter().enumerate() {
        let y = note_y + 48 + 34 * j as i32;
        let (dash, gap) = DASHES[j % DASHES.len()];
        let mut x = x0;
        while x < x0 + 28 {
            let end = (x + dash as i32).min(x0 + 28);
            area.draw(&PathElement::new(vec![(x, y), (end, y)], RGBColor(0x33, 0x33, 0x33).stroke_width(2)))?;
            x = end + gap as i32;
        }
        for (n, line) in m.label.split('\n').enumerate() {
            area.draw(&text(line, x0 + 34, y - 6 + 13 * n as i32, 11))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_are_round() {
        assert_eq!(label(0.5), "0.5");
        assert_eq!(label(100.0), "100");
        assert_eq!(label(-0.0), "0");
    }
}
