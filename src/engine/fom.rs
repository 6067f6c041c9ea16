//! Figure of merit of an estimator on a gated image: FOM = 1 / (relative
//! variance × CPU time), from per-history pixel tallies inside the gate.
//! Used by `undique bench --fom`; timing never goes into tests.

use super::estimator::Detection;
use super::runner::{render_with, Mode, OutputSink};
use super::{EngineError, RenderOptions, RenderResult};
use crate::scene::Scene;

/// Per-history tallies of the gated energy of every pixel.
pub struct GatedPixels {
    first_bin: u32,
    last_bin: u32,
    /// Only detections of this order class, or all of them.
    order: Option<u8>,
    current: Vec<f64>,
    touched: Vec<u32>,
    pub sum: Vec<f64>,
    pub sum_sq: Vec<f64>,
}

impl GatedPixels {
    /// Pixels of a `pixels`² detector, bins `[first_bin, last_bin]`.
    pub fn new(pixels: usize, first_bin: usize, last_bin: usize) -> Self {
        Self::of_order(pixels, first_bin, last_bin, None)
    }

    /// The same, counting only detections of order class `order`.
    pub fn of_order(pixels: usize, first_bin: usize, last_bin: usize, order: Option<u8>) -> Self {
        let n = pixels * pixels;
        Self {
            first_bin: first_bin as u32,
            last_bin: last_bin as u32,
            order,
            current: vec![0.0; n],
            touched: Vec::new(),
            sum: vec![0.0; n],
            sum_sq: vec![0.0; n],
        }
    }
}

impl OutputSink for GatedPixels {
    fn record(&mut self, d: &Detection) {
        if d.bin < self.first_bin || d.bin > self.last_bin || self.order.is_some_and(|o| o != d.order) {
            return;
        }
        let p = d.pixel as usize;
        if self.current[p] == 0.0 {
            self.touched.push(d.pixel);
        }
        self.current[p] += d.stokes_j[0];
    }

    fn end_history(&mut self) {
        for &p in &self.touched {
            let x = std::mem::take(&mut self.current[p as usize]);
            self.sum[p as usize] += x;
            self.sum_sq[p as usize] += x * x;
        }
        self.touched.clear();
    }
}

/// What one estimator achieved on the gated image.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FomReport {
    pub mode: String,
    pub photons: u64,
    pub cpu_s: f64,
    /// Pixels holding at least `signal_fraction` of the 90th-percentile pixel.
    pub target_pixels: usize,
    /// Mean over target pixels of the relative variance of their energy.
    pub relative_variance: f64,
    /// Median per-pixel relative standard error over target pixels.
    pub median_relative_error: f64,
    /// The 90th and 99th percentiles of the same.
    pub p90_relative_error: f64,
    pub p99_relative_error: f64,
    pub fom_per_s: f64,
    pub gated_energy_j: f64,
    /// For order classes 0, 1, 2 and 3+: the median over target pixels of
    /// that order's standard error relative to the pixel's whole energy
    /// (where the noise comes from), and its share of the gated energy.
    pub order_median_relative_error: [f64; 4],
    pub order_energy_share: [f64; 4],
}

/// A measured run: its report, the render, and the gated energy of every
/// pixel in each order class 0, 1, 2, 3+ (J).
pub struct Measurement {
    pub report: FomReport,
    pub result: RenderResult,
    pub order_images: [Vec<f64>; 4],
}

/// Runs `scene` with `mode` on one thread and measures the FOM of its gated
/// image over the pixels brighter than `signal_fraction` of the peak.
pub fn measure(scene: &Scene, mode: Mode, photons: u64, seed: u64, signal_fraction: f64) -> Result<Measurement, EngineError> {
    let tb = scene.time_bins;
    let gate = scene.camera.gate;
    let first = tb.bin_of(gate.delay_s.max(tb.start_s)).unwrap_or(0);
    let last = tb.bin_of((gate.delay_s + gate.width_s).min(tb.end_s() - 1e-15)).unwrap_or(tb.bins - 1);
    let mut pixels = GatedPixels::new(scene.camera.pixels, first, last);
    let mut by_order: [GatedPixels; 4] = std::array::from_fn(|o| GatedPixels::of_order(scene.camera.pixels, first, last, Some(o as u8)));
    let opts = RenderOptions { photons, seed, threads: Some(1) };
    let cpu_start = process_cpu_s();
    let r = {
        let mut sinks: Vec<&mut dyn OutputSink> = vec![&mut pixels];
        sinks.extend(by_order.iter_mut().map(|p| p as &mut dyn OutputSink));
        render_with(scene, &opts, mode, &mut sinks, None)?
    };
    // CPU time, not wall time: other work on the machine must not count.
    let cpu_s = process_cpu_s().zip(cpu_start).map_or(r.wall_s, |(end, start)| end - start);
    let n = photons as f64;
    // The reference level is the 90th percentile of the lit pixels, not the
    // brightest one, which may hold a single large local-estimate score.
    let mut lit: Vec<f64> = pixels.sum.iter().cloned().filter(|&e| e > 0.0).collect();
    lit.sort_by(f64::total_cmp);
    let peak = lit.get(lit.len() * 9 / 10).copied().unwrap_or(0.0);
    let variance = |s: f64, s2: f64| (s2 - s * s / n).max(0.0) * n / (n - 1.0);
    let is_target = |s: f64| peak > 0.0 && s >= signal_fraction * peak;
    let mut rel_var = Vec::new();
    for (s, s2) in pixels.sum.iter().zip(&pixels.sum_sq) {
        if is_target(*s) {
            rel_var.push(variance(*s, *s2) / (s * s));
        }
    }
    let total_j: f64 = pixels.sum.iter().sum();
    let mut order_median_relative_error = [0.0; 4];
    let mut order_energy_share = [0.0; 4];
    for (k, o) in by_order.iter().enumerate() {
        let mut errs: Vec<f64> = (0..pixels.sum.len())
            .filter(|&p| is_target(pixels.sum[p]))
            .map(|p| variance(o.sum[p], o.sum_sq[p]).sqrt() / pixels.sum[p])
            .collect();
        errs.sort_by(f64::total_cmp);
        order_median_relative_error[k] = errs.get(errs.len() / 2).copied().unwrap_or(0.0);
        order_energy_share[k] = if total_j > 0.0 { o.sum.iter().sum::<f64>() / total_j } else { 0.0 };
    }
    let mean_rel_var = if rel_var.is_empty() { f64::INFINITY } else { rel_var.iter().sum::<f64>() / rel_var.len() as f64 };
    let mut rel_err: Vec<f64> = rel_var.iter().map(|v| v.sqrt()).collect();
    rel_err.sort_by(f64::total_cmp);
    let quantile = |q: f64| rel_err.get(((rel_err.len() as f64 * q) as usize).min(rel_err.len().saturating_sub(1))).copied().unwrap_or(f64::INFINITY);
    let median = quantile(0.5);
    let report = FomReport {
        mode: mode.name().to_string(),
        photons,
        cpu_s,
        target_pixels: rel_var.len(),
        relative_variance: mean_rel_var,
        median_relative_error: median,
        p90_relative_error: quantile(0.9),
        p99_relative_error: quantile(0.99),
        fom_per_s: 1.0 / (mean_rel_var * cpu_s),
        gated_energy_j: total_j,
        order_median_relative_error,
        order_energy_share,
    };
    Ok(Measurement { report, result: r, order_images: by_order.map(|o| o.sum) })
}

/// User + system CPU time of this process, s.
pub fn process_cpu_s() -> Option<f64> {
    use nix::sys::resource::{getrusage, UsageWho};
    let u = getrusage(UsageWho::RUSAGE_SELF).ok()?;
    let secs = |t: nix::sys::time::TimeVal| t.tv_sec() as f64 + t.tv_usec() as f64 * 1e-6;
    Some(secs(u.user_time()) + secs(u.system_time()))
}

/// The direct-mode FOM implied by a reference image: an analog photon
/// scores the photon weight w or nothing, so a pixel of expected energy E
/// has relative variance (w·N/E − 1)/N after N photons. `seconds_per_photon`
/// comes from timing direct mode on the same scene.
pub fn analog_fom(pixel_energies: &[f64], photon_weight_j: f64, seconds_per_photon: f64, photons: u64) -> f64 {
    let n = photons as f64;
    let rel: Vec<f64> = pixel_energies.iter().filter(|&&e| e > 0.0).map(|&e| (photon_weight_j * n / e - 1.0).max(0.0) / n).collect();
    if rel.is_empty() {
        return 0.0;
    }
    let mean = rel.iter().sum::<f64>() / rel.len() as f64;
    1.0 / (mean * seconds_per_photon * n)
}
