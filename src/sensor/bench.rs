//! Gate-to-frame timing on a synthetic flash-ladar cube, one thread: the
//! time `Sensor::render_frame` takes from a gate command to the finished
//! pixel payload (no allocation, no I/O).

use super::synthetic::ladar_cube;
use super::{DetectorConfig, GateSpec, NoiseModel, OpticalParams, PixelFormat, Sensor};
use crate::scene::{Analyzer, Polarizer, Retarder, TimeBinning};
use serde::Serialize;
use std::time::Instant;

/// Per-frame render time, µs (wall clock, per frame).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct FrameTiming {
    pub mean_us: f64,
    pub median_us: f64,
    pub p99_us: f64,
    /// Mean CPU time of the rendering thread per frame (Linux
    /// `/proc/thread-self/schedstat`; `None` elsewhere): unlike the wall
    /// clock it does not count time the thread spent preempted on a busy machine.
    pub cpu_mean_us: Option<f64>,
}

/// CPU time of the calling thread, ns (Linux only).
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

/// Peak of the bright bench cube, J: like the default scene served (1 mJ
/// a few metres away; `serve` puts a neutral-density filter of OD ≈ 4 in
/// front of G = 1), every pixel then holds 10² to 10⁵ primary electrons in
/// the gate, where the synthetic cube of [`Bench::new`] holds ≈ 1 to 100 at
/// G = 200.
pub const BRIGHT_PEAK_J: f64 = 4e-11;

/// Bin width of the synthetic cube, ps.
pub const BENCH_BIN_PS: u64 = 100;

/// One timed configuration.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct BenchCase {
    pub frames: usize,
    #[serde(skip)]
    pub format: PixelFormat,
    /// Detector noise (Poisson, gain with excess noise, read noise) on.
    pub noise: bool,
    #[serde(skip)]
    pub noise_model: NoiseModel,
    /// Rise and fall of the gate, ps (0: rectangular gate).
    pub ramp_ps: u32,
    /// A retarder and a polarizer in front of the detector (all four Stokes planes read).
    pub analyzer: bool,
    /// A new gate every frame (delays off bin edges), as in a gate sweep;
    /// otherwise the same gate every frame.
    pub sweep: bool,
    /// The gain (and neutral-density filter) chosen as `serve` chooses
    /// them (`Sensor::choose_gain(0.7, 1..=10⁶)` on the case's first gate);
    /// otherwise the default detector's gain of 200.
    pub serve_gain: bool,
}

impl BenchCase {
    /// The full pipeline: noise, trapezoidal gate, analyzer, a new gate each frame.
    pub fn full(frames: usize, format: PixelFormat) -> Self {
        BenchCase { frames, format, noise: true, noise_model: NoiseModel::Exact, ramp_ps: 250, analyzer: true, sweep: true, serve_gain: false }
    }
}

/// A sensor on a synthetic cube, ready to be timed.
pub struct Bench {
    pub sensor: Sensor,
    pub pixels: usize,
    pub bins: usize,
}

/// The benchmark detector: the default ICCD model.
fn detector(noise: bool) -> DetectorConfig {
    DetectorConfig { noise, seed: 1, ..DetectorConfig::default() }
}

impl Bench {
    /// `pixels × pixels` detector, `bins` bins of 100 ps; returns of about
    /// 100 photoelectrons per pixel in a 1 ns gate.
    pub fn new(pixels: usize, bins: usize) -> Self {
        Self::with_peak(pixels, bins, 4e-17)
    }

    /// As [`Bench::new`], with the brightest bin of a return at `peak_j` J.
    pub fn with_peak(pixels: usize, bins: usize, peak_j: f64) -> Self {
        let tb = TimeBinning { start_s: 0.0, bin_width_s: BENCH_BIN_PS as f64 * 1e-12, bins };
        let cube = ladar_cube(pixels, bins, peak_j);
        let optics = OpticalParams { wavelength_m: 532e-9, refractive_index: 1.0, pulse_center_s: 0.0 };
        let sensor = Sensor::from_cube(&cube, pixels, pixels, tb, optics, detector(true)).expect("valid synthetic sensor");
        Bench { sensor, pixels, bins }
    }

    pub fn run(&mut self, case: &BenchCase) -> FrameTiming {
        self.sensor.set_detector(detector(case.noise)).expect("valid detector");
        self.sensor.set_noise_model(case.noise_model).expect("valid noise model");
        let analyzer = if case.analyzer {
            Analyzer {
                retarder: Some(Retarder { fast_axis_rad: 0.3, retardance_rad: std::f64::consts::FRAC_PI_2 }),
                polarizer: Some(Polarizer { axis_rad: 0.7 }),
            }
        } else {
            Analyzer::default()
        };
        let span_ps = self.bins as u64 * BENCH_BIN_PS;
        let width_ps = 1_037.min(span_ps);
        let gate_for = |i: usize| {
            let delay = if case.sweep { (i as u64 * 7_919 + 13) % (span_ps - width_ps + 1) } else { span_ps / 3 + 17 };
            GateSpec { delay_ps: delay, width_ps, rise_ps: case.ramp_ps, fall_ps: case.ramp_ps }
        };
        if case.serve_gain {
            self.sensor.set_default_gate(gate_for(0));
            self.sensor.choose_gain(0.7, 1.0..=1e6);
        }
        // What `serve` has done for the scene's analyzer when it loaded.
        self.sensor.prepare_analyzer(&analyzer);
        let mut out = vec![0u8; self.sensor.payload_len(case.format)];
        let warm = (case.frames / 10).clamp(3, 50);
        for i in 0..warm {
            self.sensor.render_frame(&gate_for(i), &analyzer, i as u64, case.format, &mut out).expect("frame");
        }
        let mut times = Vec::with_capacity(case.frames);
        let cpu0 = thread_cpu_ns();
        for i in 0..case.frames {
            let gate = gate_for(i + warm);
            let t = Instant::now();
            self.sensor.render_frame(&gate, &analyzer, (i + warm) as u64, case.format, &mut out).expect("frame");
            times.push(t.elapsed().as_secs_f64() * 1e6);
            std::hint::black_box(&out);
        }
        let cpu1 = thread_cpu_ns();
        let mut t = summarize(&mut times);
        if let (Some(a), Some(b)) = (cpu0, cpu1) {
            t.cpu_mean_us = Some((b - a) as f64 * 1e-3 / case.frames.max(1) as f64);
        }
        t
    }
}

fn summarize(times: &mut [f64]) -> FrameTiming {
    if times.is_empty() {
        return FrameTiming { mean_us: 0.0, median_us: 0.0, p99_us: 0.0, cpu_mean_us: None };
    }
    times.sort_by(|a, b| a.total_cmp(b));
    let n = times.len();
    let mean_us = times.iter().sum::<f64>() / n as f64;
    let median_us = if n % 2 == 1 { times[n / 2] } else { 0.5 * (times[n / 2 - 1] + times[n / 2]) };
    let p99_us = times[((0.99 * n as f64).ceil() as usize).clamp(1, n) - 1];
    FrameTiming { mean_us, median_us, p99_us, cpu_mean_us: None }
}

/// Time per frame for a `pixels × pixels` sensor with `bins` time bins, the
/// full pipeline ([`BenchCase::full`]: detector noise, trapezoidal gate,
/// retarder + polarizer, a different gate every frame), one thread.
pub fn frame_timing(pixels: usize, bins: usize, frames: usize, format: PixelFormat) -> FrameTiming {
    Bench::new(pixels, bins).run(&BenchCase::full(frames, format))
}

/// The `undique bench --sensor` report: 128² and 256² detectors, 160 bins,
/// Mono12 unless noted: first what `serve` does by default, then from the
/// cheapest case to the full pipeline. Returns the JSON report
/// and prints a table unless `json`.
pub fn run_cli(json: bool) -> serde_json::Value {
    let bins = 160;
    let cases = |frames: usize| -> [(&str, BenchCase); 9] {
        let f = PixelFormat::Mono12;
        let rect = |noise, noise_model, sweep| BenchCase { frames, format: f, noise, noise_model, ramp_ps: 0, analyzer: false, sweep, serve_gain: false };
        let exact = NoiseModel::Exact;
        [
            // What `serve` does by default: the default detector with exact
            // noise, a fixed rectangular gate (UndGateRise/Fall 0), the
            // scene's analyzer (none here), Mono16.
            ("serve default: rect, fixed, exact noise, Mono16", BenchCase { format: PixelFormat::Mono16, ..rect(true, exact, false) }),
            // The same on a cube as bright as the default scene's (see BRIGHT_PEAK_J).
            ("same, bright cube, gain chosen as serve does", BenchCase { format: PixelFormat::Mono16, serve_gain: true, ..rect(true, exact, false) }),
            ("rect, fixed gate, no noise", rect(false, exact, false)),
            ("rect, swept gate, no noise", rect(false, exact, true)),
            ("rect, swept gate, exact noise", rect(true, exact, true)),
            ("rect, swept gate, Gaussian noise >= 20 e", rect(true, NoiseModel::Gaussian { min_mean_e: 20.0 }, true)),
            ("trapezoid + analyzer, swept, no noise", BenchCase { noise: false, ..BenchCase::full(frames, f) }),
            ("trapezoid + analyzer, swept, exact noise", BenchCase::full(frames, f)),
            ("same, Float32", BenchCase::full(frames, PixelFormat::Float32)),
        ]
    };
    let mut rows = Vec::new();
    if !json {
        println!("sensor benchmark: gate-to-frame render time, one thread, {bins} bins of {BENCH_BIN_PS} ps, Mono12 unless noted");
        println!("{:>9} {:<48} {:>9} {:>9} {:>9} {:>9}", "pixels", "case", "mean µs", "median µs", "p99 µs", "CPU µs");
    }
    for (pixels, frames) in [(128usize, 3000usize), (256, 1000)] {
        let mut b = Bench::new(pixels, bins);
        let mut bright = Bench::with_peak(pixels, bins, BRIGHT_PEAK_J);
        for (name, case) in cases(frames) {
            let b = if case.serve_gain { &mut bright } else { &mut b };
            let t = b.run(&case);
            if !json {
                println!(
                    "{:>9} {:<48} {:>9.1} {:>9.1} {:>9.1} {:>9}",
                    format!("{pixels}x{pixels}"),
                    name,
                    t.mean_us,
                    t.median_us,
                    t.p99_us,
                    t.cpu_mean_us.map_or("-".to_string(), |c| format!("{c:.1}")),
                );
            }
            rows.push(serde_json::json!({
                "pixels": pixels, "bins": bins, "case": name, "frames": frames,
                "format": format!("{:?}", case.format), "noise_model": format!("{:?}", case.noise_model),
                "case_detail": case, "timing": t,
                "sensor_memory_bytes": b.sensor.memory_bytes(),
            }));
        }
    }
    let report = serde_json::json!({ "benchmark": "sensor gate-to-frame", "threads": 1, "runs": rows });
    if json {
        println!("{}", serde_json::to_string_pretty(&report).expect("json"));
    }
    report
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_statistics() {
        let mut t: Vec<f64> = (1..=100).map(|x| x as f64).collect();
        let s = summarize(&mut t);
        assert_eq!(s.median_us, 50.5);
        assert_eq!(s.p99_us, 99.0);
        assert!((s.mean_us - 50.5).abs() < 1e-12);
    }

    #[test]
    fn tiny_bench_runs() {
        let t = frame_timing(8, 20, 5, PixelFormat::Mono8);
        assert!(t.mean_us > 0.0 && t.p99_us >= t.median_us);
    }
}

#[cfg(test)]
mod profile {
    use super::*;

    /// A profiling aid: `PROFILE_CASE=<substring> cargo test --release --lib
    /// sensor::bench::profile -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn profile_128() {
        let mut b = Bench::new(128, 160);
        let only = std::env::var("PROFILE_CASE").unwrap_or_default();
        let frames = |n: usize| std::env::var("PROFILE_FRAMES").map_or(n, |f| f.parse().expect("PROFILE_FRAMES: a count"));
        let rect = |noise, noise_model, sweep| BenchCase { frames: frames(5000), format: PixelFormat::Mono12, noise, noise_model, ramp_ps: 0, analyzer: false, sweep, serve_gain: false };
        let exact = NoiseModel::Exact;
        for (name, case) in [
            ("rect fixed nonoise", rect(false, exact, false)),
            ("rect sweep nonoise", rect(false, exact, true)),
            ("rect sweep noise exact", rect(true, exact, true)),
            ("rect fixed noise exact", rect(true, exact, false)),
            ("rect sweep noise gauss>=0", rect(true, NoiseModel::Gaussian { min_mean_e: 0.0 }, true)),
            ("rect sweep noise gauss>=20", rect(true, NoiseModel::Gaussian { min_mean_e: 20.0 }, true)),
            ("full exact", BenchCase::full(frames(1000), PixelFormat::Mono12)),
            ("full nonoise", BenchCase { noise: false, ..BenchCase::full(frames(1000), PixelFormat::Mono12) }),
        ] {
            if name.contains(only.as_str()) {
                let t = b.run(&case);
                eprintln!("{name}: mean {:.1} median {:.1} p99 {:.1} cpu {:.1}", t.mean_us, t.median_us, t.p99_us, t.cpu_mean_us.unwrap_or(0.0));
            }
        }
    }
}
