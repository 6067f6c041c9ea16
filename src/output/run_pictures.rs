//! The pictures of one run beyond `image.png`: `waveform.png` (the energy
//! per time bin of waveform.csv against range, per scattering order, log
//! scale with ±1σ bands) and, for a gate sweep, `contact_sheet.png` (the
//! gated frames of the cube at a series of delays, on one common scale).

use super::csv::range_of_time_m;
use super::picture::{draw_sheet_png, fmt_num, ImageSpec};
use super::plot::{draw_plot_png, LinePlot, Series};
use super::tone::{Scale, Tone, DEFAULT_PERCENTILE};
use super::OutputError;
use crate::engine::result::RenderResult;
use crate::scene::{Gate, Scene};
use std::path::Path;

/// Gate delays `start_ns, …, end_ns` in `steps` equal steps, each gate as
/// wide as the scene's (`render --gate-sweep START_NS:END_NS:STEPS`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GateSweep {
    pub start_s: f64,
    pub end_s: f64,
    pub steps: usize,
}

/// More frames than this make a sheet nobody can read.
pub const MAX_SWEEP_STEPS: usize = 64;

impl GateSweep {
    /// Parses `START_NS:END_NS:STEPS` (start ≤ end, 1 ≤ steps ≤ 64; one step
    /// needs start = end).
    pub fn parse(s: &str) -> Result<GateSweep, String> {
        let parts: Vec<&str> = s.split(':').map(str::trim).collect();
        let [a, b, n] = parts[..] else {
            return Err(format!("`{s}` is not START_NS:END_NS:STEPS (e.g. 100:400:12)"));
        };
        let ns = |x: &str, what: &str| match x.parse::<f64>() {
            Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
            _ => Err(format!("`{s}`: {what} `{x}` is not a finite delay ≥ 0 in ns")),
        };
        let (start_ns, end_ns) = (ns(a, "start")?, ns(b, "end")?);
        let steps: usize = n.parse().map_err(|_| format!("`{s}`: STEPS `{n}` is not a whole number"))?;
        let sweep = GateSweep { start_s: start_ns * 1e-9, end_s: end_ns * 1e-9, steps };
        sweep.check().map_err(|e| format!("`{s}`: {e}"))?;
        Ok(sweep)
    }

    pub(super) fn check(&self) -> Result<(), OutputError> {
        let bad = |m: String| Err(OutputError::Inconsistent(format!("gate sweep: {m}")));
        if !(self.start_s.is_finite() && self.end_s.is_finite() && self.start_s >= 0.0) {
            return bad("delays must be finite and ≥ 0".into());
        }
        if self.end_s < self.start_s {
            return bad(format!("end {} ns is before start {} ns", self.end_s * 1e9, self.start_s * 1e9));
        }
        if self.steps == 0 || self.steps > MAX_SWEEP_STEPS {
            return bad(format!("{} steps (expected 1 to {MAX_SWEEP_STEPS})", self.steps));
        }
        if self.steps == 1 && self.end_s != self.start_s {
            return bad("one step needs START = END".into());
        }
        Ok(())
    }

    /// The gate delays, s.
    pub fn delays_s(&self) -> Vec<f64> {
        if self.steps == 1 {
            return vec![self.start_s];
        }
        (0..self.steps).map(|i| self.start_s + (self.end_s - self.start_s) * i as f64 / (self.steps - 1) as f64).collect()
    }
}

/// Writes `waveform.png`: total and per-order energy per time bin against range.
pub(super) fn write_waveform_png(path: &Path, scene: &Scene, r: &RenderResult) -> Result<(), OutputError> {
    let n = r.photons;
    let x: Vec<f64> = (0..r.time_bins.bins).map(|b| range_of_time_m(r.time_bins.bin_center_s(b), r.refractive_index)).collect();
    let series_of = |label: &str, tallies: &[crate::engine::result::Tally]| Series {
        label: label.into(),
        x: x.clone(),
        y: tallies.iter().map(|t| t.sum).collect(),
        y_err: Some(tallies.iter().map(|t| t.stderr(n)).collect()),
    };
    let mut series = vec![series_of("total", &r.waveform_total)];
    for (k, label) in ["order 0 (unscattered)", "order 1", "order 2", "order 3+"].iter().enumerate() {
        series.push(series_of(label, &r.waveform[k]));
    }
    let g = scene.camera.gate;
    let gate_m = |t: f64| range_of_time_m(t, r.refractive_index);
    let plot = LinePlot {
        title: format!("{}: received energy per {} ns bin ({} photons, {})", scene.name, fmt_num(r.time_bins.bin_width_s * 1e9), r.photons, r.mode),
        x_label: "range c·t / (2n), m".into(),
        y_label: "energy per bin, J (band: ±1σ)".into(),
        log_y: true,
        y_from_zero: false,
        series,
        markers: vec![(gate_m(g.delay_s), "gate opens".into()), (gate_m(g.delay_s + g.width_s), "gate closes".into())],
    };
    draw_plot_png(path, &plot)
}

/// Writes `contact_sheet.png`: the gated, analyzed frame at each delay of
/// `sweep` (gate width from the scene), on one percentile scale.
pub(super) fn write_contact_sheet(path: &Path, scene: &Scene, r: &RenderResult, sweep: &GateSweep) -> Result<(), OutputError> {
    let width_s = scene.camera.gate.width_s;
    let frames: Vec<(f64, Vec<f64>)> = sweep
        .delays_s()
        .into_iter()
        .map(|d| (d, r.gated_image(Gate { delay_s: d, width_s }, &scene.camera.analyzer)))
        .collect();
    let range = |t: f64| range_of_time_m(t, r.refractive_index);
    let target_px = if r.width.max(r.height) >= 96 { r.width.max(r.height) } else { 128 };
    let cells: Vec<ImageSpec> = frames
        .iter()
        .map(|(d, values)| ImageSpec {
            tone: Tone::Intensity,
            scale: Scale::Percentile(DEFAULT_PERCENTILE),
            title: format!("{} ns", fmt_num(d * 1e9)),
            caption: vec![format!("{}–{} m", fmt_num(range(*d)), fmt_num(range(d + width_s)))],
            target_px,
            ..ImageSpec::new(values, r.width, r.height)
        })
        .collect();
    let columns = (cells.len() as f64).sqrt().ceil().max(1.0) as usize;
    let columns = columns.max(cells.len().div_ceil(4)).min(cells.len()).max(1);
    let title = format!(
        "{}: gate sweep {}–{} ns, gate {} ns wide, {} photons, {}",
        scene.name,
        fmt_num(sweep.start_s * 1e9),
        fmt_num(sweep.end_s * 1e9),
        fmt_num(width_s * 1e9),
        r.photons,
        r.mode
    );
    draw_sheet_png(path, &title, &cells, columns, true).map(|_| ())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sweep_specs_parse_or_say_why_not() {
        let s = GateSweep::parse("100:400:4").unwrap();
        assert_eq!(s.steps, 4);
        let d = s.delays_s();
        assert!((d[1] - 200e-9).abs() < 1e-18 && (d[3] - 400e-9).abs() < 1e-18);
        assert_eq!(GateSweep::parse("5:5:1").unwrap().delays_s(), vec![5e-9]);
        for (bad, says) in [
            ("100:400", "START_NS:END_NS:STEPS"),
            ("a:400:3", "start `a`"),
            ("100:400:0", "0 steps"),
            ("100:400:1000", "1000 steps"),
            ("400:100:3", "before start"),
            ("100:400:2.5", "whole number"),
            ("-1:4:3", "start `-1`"),
            ("1:4:1", "START = END"),
        ] {
            let e = GateSweep::parse(bad).unwrap_err();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }
}
