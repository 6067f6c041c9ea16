//! The ratio plot of `undique multiscatter` as a hand-written SVG: total over
//! single scattering versus penetration depth, one curve per field of view,
//! with ±1σ error bars, on a log axis when the ratios span more than a
//! decade. Analytic models (`RatioTable::models`) are drawn as dashed or
//! dotted lines in the colour of their field of view. SVG is plain text, so
//! no plotting crate is needed.

use super::RatioTable;
use std::fmt::Write;

const WIDTH: f64 = 820.0;
const HEIGHT: f64 = 540.0;
const LEFT: f64 = 80.0;
const RIGHT: f64 = 180.0;
const TOP: f64 = 50.0;
const BOTTOM: f64 = 70.0;
/// Distinguishable on white and in grey-scale print (Okabe–Ito palette).
const COLOURS: [&str; 8] = ["#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000", "#F0E442"];
/// Dash patterns of the model curves, in the order of `RatioTable::models`.
const DASHES: [&str; 3] = ["7 4", "2 3", "10 3 2 3"];

/// Tick positions covering [lo, hi] with a 1-2-5 step, about `target` of them.
fn ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    let span = (hi - lo).max(1e-12);
    let raw = span / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0].iter().map(|m| m * mag).find(|s| *s >= raw).unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step + 1e-9).floor() as i64;
    (first..=last).map(|k| k as f64 * step).collect()
}

/// A tick label without trailing float noise.
fn label(x: f64) -> String {
    let s = format!("{:.6}", x);
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".to_string() } else { s.to_string() }
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// The plot for `table`, titled `title`.
pub fn ratio_plot_svg(table: &RatioTable, title: &str) -> String {
    let cells = table.cloud_cells();
    let layout = &table.layout;
    let base = layout.cloud_base_range_m;
    let x_lo = 0.0;
    let x_hi = cells.last().map_or(1.0, |&k| layout.cell_edges_range_m[k + 1] - base).max(1.0);
    // The y range follows the curves themselves, not their error bars: one
    // noisy cell must not flatten the others. Bars are clipped to the frame.
    let mut y_hi: f64 = 1.0;
    let mut y_lo: f64 = 1.0;
    for c in &table.fovs {
        for &k in &cells {
            let r = c.ratio[k].value;
            if r.is_finite() {
                y_hi = y_hi.max(r);
                y_lo = y_lo.min(r);
            }
        }
    }
    for m in &table.models {
        for curve in &m.ratio {
            for &k in &cells {
                if let Some(&r) = curve.get(k).filter(|r| r.is_finite()) {
                    y_hi = y_hi.max(r);
                    y_lo = y_lo.min(r);
                }
            }
        }
    }
    // Ratios spanning more than a decade read better on a log axis.
    let log_y = y_hi / y_lo.max(1e-12) > 8.0;
    let (y_lo, y_hi, y_ticks) = if log_y {
        let lo = 10f64.powf(y_lo.log10().floor());
        let hi = y_hi * 1.15;
        let mut t = Vec::new();
        let mut decade = lo;
        while decade <= hi {
            for m in [1.0, 2.0, 5.0] {
                let v = m * decade;
                if v >= lo && v <= hi {
                    t.push(v);
                }
            }
            decade *= 10.0;
        }
        (lo, hi, t)
    } else {
        let pad = 0.05 * (y_hi - y_lo).max(0.1);
        let t = ticks(y_lo - pad, y_hi + pad, 8);
        let lo = t.first().copied().unwrap_or(y_lo).min(y_lo - pad);
        let hi = t.last().copied().unwrap_or(y_hi).max(y_hi + pad);
        (lo, hi, t)
    };
    let x_ticks = ticks(x_lo, x_hi, 6);

    let plot_w = WIDTH - LEFT - RIGHT;
    let plot_h = HEIGHT - TOP - BOTTOM;
    let px = |x: f64| LEFT + (x - x_lo) / (x_hi - x_lo) * plot_w;
    let py = |y: f64| {
        let f = if log_y { (y.max(1e-3 * y_lo).ln() - y_lo.ln()) / (y_hi.ln() - y_lo.ln()) } else { (y - y_lo) / (y_hi - y_lo) };
        TOP + (1.0 - f) * plot_h
    };

    let mut s = String::new();
    let _ = writeln!(s, r#"<?xml version="1.0" encoding="UTF-8"?>"#);
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{HEIGHT}" viewBox="0 0 {WIDTH} {HEIGHT}" font-family="Helvetica, Arial, sans-serif" font-size="13">"#
    );
    let _ = writeln!(s, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let _ = writeln!(s, r#"<defs><clipPath id="frame"><rect x="{LEFT}" y="{TOP}" width="{plot_w}" height="{plot_h}"/></clipPath></defs>"#);
    let _ = writeln!(s, r#"<text x="{}" y="28" text-anchor="middle" font-size="15">{}</text>"#, LEFT + 0.5 * plot_w, escape(title));

    // Grid, ticks and labels.
    for &x in &x_ticks {
        let xp = px(x);
        let _ = writeln!(s, r##"<line x1="{xp:.2}" y1="{TOP}" x2="{xp:.2}" y2="{:.2}" stroke="#e0e0e0"/>"##, TOP + plot_h);
        let _ = writeln!(s, r##"<line x1="{xp:.2}" y1="{:.2}" x2="{xp:.2}" y2="{:.2}" stroke="black"/>"##, TOP + plot_h, TOP + plot_h + 5.0);
        let _ = writeln!(s, r#"<text x="{xp:.2}" y="{:.2}" text-anchor="middle">{}</text>"#, TOP + plot_h + 20.0, label(x));
    }
    for &y in &y_ticks {
        let yp = py(y);
        let _ = writeln!(s, r##"<line x1="{LEFT}" y1="{yp:.2}" x2="{:.2}" y2="{yp:.2}" stroke="#e0e0e0"/>"##, LEFT + plot_w);
        let _ = writeln!(s, r##"<line x1="{:.2}" y1="{yp:.2}" x2="{LEFT}" y2="{yp:.2}" stroke="black"/>"##, LEFT - 5.0);
        let _ = writeln!(s, r#"<text x="{:.2}" y="{:.2}" text-anchor="end">{}</text>"#, LEFT - 8.0, yp + 4.5, label(y));
    }
    if y_lo < 1.0 && y_hi > 1.0 {
        let yp = py(1.0);
        let _ = writeln!(s, r##"<line x1="{LEFT}" y1="{yp:.2}" x2="{:.2}" y2="{yp:.2}" stroke="#888" stroke-dasharray="4 3"/>"##, LEFT + plot_w);
    }
    let _ = writeln!(s, r#"<rect x="{LEFT}" y="{TOP}" width="{plot_w}" height="{plot_h}" fill="none" stroke="black"/>"#);
    let _ = writeln!(s, r#"<text x="{:.2}" y="{:.2}" text-anchor="middle">penetration depth into the cloud (m)</text>"#, LEFT + 0.5 * plot_w, HEIGHT - 22.0);
    let _ = writeln!(
        s,
        r#"<text x="22" y="{:.2}" text-anchor="middle" transform="rotate(-90 22 {:.2})">total / single-scattering return{}</text>"#,
        TOP + 0.5 * plot_h,
        TOP + 0.5 * plot_h,
        if log_y { " (log scale)" } else { "" }
    );

    // Curves with error bars, clipped to the frame.
    let _ = writeln!(s, r#"<g clip-path="url(#frame)">"#);
    for (i, c) in table.fovs.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let points: Vec<(f64, f64, f64)> = cells
            .iter()
            .filter(|&&k| c.ratio[k].value.is_finite())
            .map(|&k| (layout.cell_depth_m(k), c.ratio[k].value, c.ratio[k].stderr))
            .collect();
        for &(x, y, e) in &points {
            if e.is_finite() && e > 0.0 {
                let _ = writeln!(
                    s,
                    r#"<line x1="{xp:.2}" y1="{:.2}" x2="{xp:.2}" y2="{:.2}" stroke="{colour}" stroke-width="1" opacity="0.6"/>"#,
                    py(y - e),
                    py(y + e),
                    xp = px(x)
                );
            }
        }
        let path: Vec<String> = points.iter().map(|&(x, y, _)| format!("{:.2},{:.2}", px(x), py(y))).collect();
        if !path.is_empty() {
            let _ = writeln!(s, r#"<polyline fill="none" stroke="{colour}" stroke-width="1.8" points="{}"/>"#, path.join(" "));
        }
    }
    for (j, m) in table.models.iter().enumerate() {
        for (i, curve) in m.ratio.iter().enumerate() {
            let colour = COLOURS[i % COLOURS.len()];
            let path: Vec<String> = cells
                .iter()
                .filter_map(|&k| curve.get(k).filter(|r| r.is_finite()).map(|&r| format!("{:.2},{:.2}", px(layout.cell_depth_m(k)), py(r))))
                .collect();
            if !path.is_empty() {
                let _ = writeln!(
                    s,
                    r#"<path fill="none" stroke="{colour}" stroke-width="1.4" stroke-dasharray="{}" d="M{}"/>"#,
                    DASHES[j % DASHES.len()],
                    path.join(" L")
                );
            }
        }
    }
    let _ = writeln!(s, "</g>");

    // Legend.
    let lx = LEFT + plot_w + 20.0;
    let _ = writeln!(s, r#"<text x="{lx:.2}" y="{:.2}">receiver FOV</text>"#, TOP + 14.0);
    let _ = writeln!(s, r#"<text x="{lx:.2}" y="{:.2}">(half-angle)</text>"#, TOP + 30.0);
    for (i, f) in layout.fov_mrad.iter().enumerate() {
        let y = TOP + 55.0 + 22.0 * i as f64;
        let colour = COLOURS[i % COLOURS.len()];
        let _ = writeln!(s, r#"<line x1="{lx:.2}" y1="{y:.2}" x2="{:.2}" y2="{y:.2}" stroke="{colour}" stroke-width="2.5"/>"#, lx + 28.0);
        let _ = writeln!(s, r#"<text x="{:.2}" y="{:.2}">{} mrad</text>"#, lx + 36.0, y + 4.5, label(*f));
    }
    let note_y = TOP + 55.0 + 22.0 * layout.fov_mrad.len() as f64 + 10.0;
    let _ = writeln!(s, r#"<text x="{lx:.2}" y="{note_y:.2}" font-size="11">bars: ±1 standard error</text>"#);
    let _ = writeln!(s, r#"<text x="{lx:.2}" y="{:.2}" font-size="11">{} photons</text>"#, note_y + 15.0, table.histories);
    for (j, m) in table.models.iter().enumerate() {
        let y = note_y + 40.0 + 30.0 * j as f64;
        let _ = writeln!(
            s,
            r##"<line x1="{lx:.2}" y1="{y:.2}" x2="{:.2}" y2="{y:.2}" stroke="#333" stroke-width="1.4" stroke-dasharray="{}"/>"##,
            lx + 28.0,
            DASHES[j % DASHES.len()]
        );
        for (n, line) in m.label.split('\n').enumerate() {
            let _ = writeln!(s, r#"<text x="{:.2}" y="{:.2}" font-size="11">{}</text>"#, lx + 34.0, y + 4.0 + 13.0 * n as f64, escape(line));
        }
    }
    let _ = writeln!(s, "</svg>");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round() {
        assert_eq!(ticks(0.0, 300.0, 6), vec![0.0, 50.0, 100.0, 150.0, 200.0, 250.0, 300.0]);
        let t = ticks(0.93, 4.2, 8);
        assert_eq!(t.first().copied(), Some(1.0));
        assert_eq!(label(0.5), "0.5");
        assert_eq!(label(100.0), "100");
    }
}
