//! Gating and the analyzer: the O(1)-per-pixel prefix-sum gate against a
//! brute-force integration of the cube, and against `RenderResult::gated_image`.

use undique::engine::result::analyzer_mueller;
use undique::scene::{Analyzer, Polarizer, Retarder, TimeBinning};
use undique::sensor::synthetic;
use undique::sensor::{
    sweep, DetectorConfig, Float32Units, GateSpec, OpticalParams, PixelFormat, Sensor,
};

const W: usize = 4;
const H: usize = 3;
const BINS: usize = 40;
/// Deliberately not a round number of picoseconds.
const BIN_S: f64 = 73.3e-12;
const START_S: f64 = 2.5e-9;

fn tb() -> TimeBinning {
    TimeBinning { start_s: START_S, bin_width_s: BIN_S, bins: BINS }
}

fn optics() -> OpticalParams {
    OpticalParams { wavelength_m: 532e-9, refractive_index: 1.0, pulse_center_s: 0.0 }
}

/// Deterministic pseudo-random numbers in [0, 1).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn below(&mut self, n: u64) -> u64 {
        (self.next() * n as f64) as u64
    }
}

/// A random partially polarized cube with some empty bins.
fn random_cube(seed: u64, w: usize, h: usize, bins: usize) -> Vec<f64> {
    let mut r = Lcg(seed);
    let mut cube = vec![0.0; bins * w * h * 4];
    for px in cube.chunks_exact_mut(4) {
        if r.next() < 0.15 {
            continue;
        }
        let i = 1e-15 * (0.1 + r.next()) * if r.next() < 0.1 { 1000.0 } else { 1.0 };
        let (q, u, v) = (2.0 * r.next() - 1.0, 2.0 * r.next() - 1.0, 2.0 * r.next() - 1.0);
        let norm = (q * q + u * u + v * v).sqrt().max(1.0);
        px.copy_from_slice(&[i, i * q / norm, i * u / norm, i * v / norm]);
    }
    cube
}

/// Gate weight by its definition (independent of the sensor's own pieces).
fn weight(g: &GateSpec, t: f64) -> f64 {
    let d = g.delay_ps as f64 * 1e-12;
    let w = g.width_ps as f64 * 1e-12;
    let r = g.rise_ps as f64 * 1e-12;
    let f = g.fall_ps as f64 * 1e-12;
    let rise = if r > 0.0 {
        (t - (d - 0.5 * r)) / r
    } else if t >= d {
        f64::INFINITY
    } else {
        f64::NEG_INFINITY
    };
    let fall = if f > 0.0 {
        (d + w + 0.5 * f - t) / f
    } else if t < d + w {
        f64::INFINITY
    } else {
        f64::NEG_INFINITY
    };
    rise.min(fall).clamp(0.0, 1.0)
}

/// Brute force: Σ_bins c_k/Δ ∫_bin g dt, each bin split at every corner of
/// the gate so that g is linear on each piece (the midpoint rule is then exact).
fn brute(cube: &[f64], tb: &TimeBinning, pixels: usize, g: &GateSpec, m: [f64; 4]) -> Vec<f64> {
    let d = g.delay_ps as f64 * 1e-12;
    let w = g.width_ps as f64 * 1e-12;
    let r = g.rise_ps as f64 * 1e-12;
    let f = g.fall_ps as f64 * 1e-12;
    let (t0, t3) = (d - 0.5 * r, d + w + 0.5 * f);
    let mut corners = vec![t0, d + 0.5 * r, d + w - 0.5 * f, t3, d, d + w];
    if r > 0.0 && f > 0.0 {
        corners.push((t0 * f + t3 * r) / (r + f));
    }
    let mut out = vec![0.0; pixels];
    for k in 0..tb.bins {
        let (b0, b1) = (tb.start_s + k as f64 * tb.bin_width_s, tb.start_s + (k + 1) as f64 * tb.bin_width_s);
        let mut cuts = vec![b0, b1];
        cuts.extend(corners.iter().copied().filter(|&c| c > b0 && c < b1));
        cuts.sort_by(|a, b| a.total_cmp(b));
        let mut frac = 0.0;
        for p in cuts.windows(2) {
            frac += (p[1] - p[0]) * weight(g, 0.5 * (p[0] + p[1]));
        }
        frac /= tb.bin_width_s;
        if frac == 0.0 {
            continue;
        }
        for (p, o) in out.iter_mut().enumerate() {
            let i = (k * pixels + p) * 4;
            *o += frac * (m[0] * cube[i] + m[1] * cube[i + 1] + m[2] * cube[i + 2] + m[3] * cube[i + 3]);
        }
    }
    out
}

fn pixel_total(cube: &[f64], pixels: usize, p: usize) -> f64 {
    (0..cube.len() / (pixels * 4)).map(|k| cube[(k * pixels + p) * 4].abs()).sum()
}

/// Largest |got − want| / |want| seen (for the report), over nonzero wants.
#[track_caller]
fn assert_close(got: &[f64], want: &[f64], cube: &[f64], rel: f64, what: &str) -> f64 {
    let pixels = got.len();
    let mut worst = 0.0f64;
    for p in 0..pixels {
        // Worst relative difference where the result is not a rounding-level
        // remainder of the pixel's energy.
        if want[p].abs() > 1e-9 * pixel_total(cube, pixels, p) {
            let rel_p = (got[p] - want[p]).abs() / want[p].abs();
            worst = worst.max(rel_p);
        }
        // 1e-9 relative, plus 1e-15 of the pixel's total energy: differences of
        // cumulative sums carry the rounding of the sums themselves (≈ 1e-16 of
        // the total), which dominates only for results below ~1e-7 of the total
        // (slivers of bins, analyzers that nearly extinguish the light).
        let tol = rel * want[p].abs() + 1e-15 * pixel_total(cube, pixels, p);
        assert!(
            (got[p] - want[p]).abs() <= tol,
            "{what}: pixel {p}: got {:e}, brute force {:e}, |diff| {:e} > {:e}",
            got[p],
            want[p],
            (got[p] - want[p]).abs(),
            tol
        );
    }
    worst
}

fn analyzers() -> Vec<Analyzer> {
    vec![
        Analyzer::default(),
        Analyzer { retarder: None, polarizer: Some(Polarizer { axis_rad: 0.4 }) },
        Analyzer {
            retarder: Some(Retarder { fast_axis_rad: 1.1, retardance_rad: 0.7 }),
            polarizer: Some(Polarizer { axis_rad: -0.3 }),
        },
    ]
}

fn random_gate(r: &mut Lcg, ramps: bool) -> GateSpec {
    let start_ps = (START_S * 1e12) as u64;
    let span_ps = (BIN_S * BINS as f64 * 1e12) as u64;
    // From 1.5 ns before the window to 1.5 ns after it.
    let delay_ps = (start_ps - 1500) + r.below(span_ps + 3000);
    let width_ps = match r.below(5) {
        0 => r.below(80),  // shorter than a bin
        1 => 0,
        _ => r.below(2500),
    };
    let (rise_ps, fall_ps) = if ramps {
        match r.below(4) {
            0 => (r.below(30) as u32, r.below(700) as u32), // short ramps inside one bin
            1 => (0, r.below(900) as u32),
            2 => (r.below(900) as u32, 0),
            _ => (r.below(1500) as u32, r.below(1500) as u32),
        }
    } else {
        (0, 0)
    };
    GateSpec { delay_ps, width_ps, rise_ps, fall_ps }
}

fn check_random_gates(ramps: bool, n: usize) {
    let cube = random_cube(11, W, H, BINS);
    let s = Sensor::from_cube(&cube, W, H, tb(), optics(), DetectorConfig::ideal()).unwrap();
    let mut r = Lcg(if ramps { 99 } else { 7 });
    let mut out = vec![0.0; W * H];
    let mut worst = 0.0f64;
    for i in 0..n {
        let g = random_gate(&mut r, ramps);
        let a = analyzers()[i % 3];
        let m = analyzer_mueller(&a)[0];
        s.gated_energy(&g, &a, &mut out).unwrap();
        let want = brute(&cube, &tb(), W * H, &g, m);
        worst = worst.max(assert_close(&out, &want, &cube, 1e-9, &format!("gate {g:?}, analyzer {i}")));
    }
    eprintln!("{n} gates (ramps: {ramps}): worst relative difference {worst:.2e}");
}

#[test]
fn arbitrary_rect_gates_equal_brute_force() {
    check_random_gates(false, 20_000);
}

#[test]
fn arbitrary_trapezoid_gates_equal_brute_force() {
    check_random_gates(true, 20_000);
}

#[test]
fn special_gates() {
    let cube = random_cube(5, W, H, BINS);
    let s = Sensor::from_cube(&cube, W, H, tb(), optics(), DetectorConfig::ideal()).unwrap();
    let a = Analyzer::default();
    let mut out = vec![1.0; W * H];
    let start_ps = 2500;
    let end_ps = 2500 + (BIN_S * BINS as f64 * 1e12) as u64; // 5432 ps
    // Zero width, and ramps of zero width: nothing.
    for g in [GateSpec::rect(3000, 0), GateSpec::rect(0, 0), GateSpec::rect(start_ps + 73, 0)] {
        s.gated_energy(&g, &a, &mut out).unwrap();
        assert!(out.iter().all(|&v| v == 0.0), "{g:?}: {out:?}");
    }
    // Entirely before or after the window: exactly nothing.
    for g in [
        GateSpec::rect(0, 2400),
        GateSpec::trapezoid(1000, 1000, 400, 600),
        GateSpec::rect(end_ps + 1, 1000),
        GateSpec::trapezoid(end_ps + 300, 5000, 500, 500),
        GateSpec::rect(u64::MAX / 4, u64::MAX / 4),
    ] {
        s.gated_energy(&g, &a, &mut out).unwrap();
        assert!(out.iter().all(|&v| v == 0.0), "{g:?}: {out:?}");
    }
    // Covering the whole window (and more): the pixel totals.
    s.gated_energy(&GateSpec::rect(0, 1_000_000), &a, &mut out).unwrap();
    for (p, &v) in out.iter().enumerate() {
        let total: f64 = (0..BINS).map(|k| cube[(k * W * H + p) * 4]).sum();
        assert!((v - total).abs() <= 1e-12 * total, "pixel {p}: {v} vs {total}");
    }
    // A 1 ps gate inside one bin sees 1/73.3 of that bin.
    s.gated_energy(&GateSpec::rect(start_ps + 10 * 73 + 20, 1), &a, &mut out).unwrap();
    let bin = 10;
    for (p, &v) in out.iter().enumerate() {
        let want = cube[(bin * W * H + p) * 4] * 1e-12 / BIN_S;
        assert!((v - want).abs() <= 1e-9 * want.abs() + 1e-30, "pixel {p}: {v} vs {want}");
    }
    // Wrong buffer size.
    assert!(s.gated_energy(&GateSpec::rect(0, 1), &a, &mut [0.0; 3]).is_err());
}

/// Bin-aligned rectangular gates through analyzers equal the engine's own
/// `RenderResult::gated_image`.
#[test]
fn aligned_gates_equal_gated_image() {
    let n = 5;
    let bins = 30;
    // 100 ps bins from 1 ns: every edge is a whole number of picoseconds.
    let tb = TimeBinning { start_s: 1e-9, bin_width_s: 100e-12, bins };
    let scene = synthetic::scene(n, tb, 0.0);
    let result = synthetic::result(&scene, random_cube(3, n, n, bins));
    let s = Sensor::new(&scene, &result, DetectorConfig::ideal());
    let mut out = vec![0.0; n * n];
    let mut r = Lcg(5);
    for i in 0..300 {
        let k0 = r.below(bins as u64 + 4) as i64 - 2;
        let len = r.below(bins as u64);
        let delay_ps = (1000 + 100 * k0).max(0) as u64;
        let g = GateSpec::rect(delay_ps, 100 * len);
        let a = analyzers()[i % 3];
        s.gated_energy(&g, &a, &mut out).unwrap();
        let want = result.gated_image(g.to_gate(), &a);
        let worst = assert_close(&out, &want, &result.cube, 1e-9, &format!("aligned gate {g:?}"));
        assert!(worst < 1e-10, "aligned gate {g:?}: {worst:e}");
    }
}

/// Malus's law on a fully linearly polarized cube, through `gated_energy`
/// and through a Float32 frame in joules; a quarter-wave plate at 45°
/// before the polarizer makes the light circular (half passes any angle).
#[test]
fn malus_law() {
    let (w, h, bins) = (2, 2, 8);
    let tb = TimeBinning { start_s: 0.0, bin_width_s: 100e-12, bins };
    let theta0 = 0.35f64;
    let mut cube = vec![0.0; bins * w * h * 4];
    for (j, px) in cube.chunks_exact_mut(4).enumerate() {
        let i = 1e-15 * (1 + j % 5) as f64;
        px.copy_from_slice(&[i, i * (2.0 * theta0).cos(), i * (2.0 * theta0).sin(), 0.0]);
    }
    let mut s = Sensor::from_cube(&cube, w, h, tb, optics(), DetectorConfig::ideal()).unwrap();
    s.set_float32_units(Float32Units::Joules);
    let g = GateSpec::trapezoid(137, 411, 50, 90);
    let mut unpolarized = vec![0.0; w * h];
    s.gated_energy(&g, &Analyzer::default(), &mut unpolarized).unwrap();
    let mut out = vec![0.0; w * h];
    let mut bytes = vec![0u8; s.payload_len(PixelFormat::Float32)];
    for deg in (0..180).step_by(15) {
        let th = (deg as f64).to_radians();
        let a = Analyzer { retarder: None, polarizer: Some(Polarizer { axis_rad: th }) };
        s.gated_energy(&g, &a, &mut out).unwrap();
        s.render_frame(&g, &a, 0, PixelFormat::Float32, &mut bytes).unwrap();
        for p in 0..w * h {
            let want = unpolarized[p] * (th - theta0).cos().powi(2);
            assert!((out[p] - want).abs() <= 1e-12 * unpolarized[p], "{deg}°: {} vs {want}", out[p]);
            let f = f32::from_le_bytes(bytes[4 * p..4 * p + 4].try_into().unwrap()) as f64;
            assert!((f - want).abs() <= 1e-6 * unpolarized[p], "{deg}° Float32: {f} vs {want}");
        }
        let qwp = Analyzer {
            retarder: Some(Retarder { fast_axis_rad: theta0 + std::f64::consts::FRAC_PI_4, retardance_rad: std::f64::consts::FRAC_PI_2 }),
            polarizer: Some(Polarizer { axis_rad: th }),
        };
        s.gated_energy(&g, &qwp, &mut out).unwrap();
        for p in 0..w * h {
            assert!((out[p] - 0.5 * unpolarized[p]).abs() <= 1e-12 * unpolarized[p], "QWP {deg}°");
        }
    }
}

/// The noise-free detector chain: ideal detector counts photons.
#[test]
fn ideal_detector_counts_photons() {
    let cube = random_cube(21, W, H, BINS);
    let mut s = Sensor::from_cube(&cube, W, H, tb(), optics(), DetectorConfig::ideal()).unwrap();
    let g = GateSpec::trapezoid(3100, 900, 120, 240);
    let a = analyzers()[1];
    let mut e = vec![0.0; W * H];
    s.gated_energy(&g, &a, &mut e).unwrap();
    let mut bytes = vec![0u8; s.payload_len(PixelFormat::Float32)];
    s.render_frame(&g, &a, 0, PixelFormat::Float32, &mut bytes).unwrap();
    let ph = optics().photon_energy_j();
    for p in 0..W * H {
        let f = f32::from_le_bytes(bytes[4 * p..4 * p + 4].try_into().unwrap()) as f64;
        assert!((f - e[p] / ph).abs() <= 1e-6 * (e[p] / ph).abs() + 1e-9, "{f} vs {}", e[p] / ph);
    }
}

#[test]
fn sweep_frames_are_the_individual_gates() {
    let cube = random_cube(8, W, H, BINS);
    let mut s = Sensor::from_cube(&cube, W, H, tb(), optics(), DetectorConfig::ideal()).unwrap();
    let gates: Vec<GateSpec> = sweep(2400, 5600, 17, 333).unwrap().with_ramps(40, 80).collect();
    assert_eq!(gates.len(), 17);
    assert_eq!(gates[0].delay_ps, 2400);
    assert_eq!(gates[16].delay_ps, 5600);
    assert_eq!(gates[1].delay_ps, 2600);
    let mut a = vec![0u8; s.payload_len(PixelFormat::Mono16)];
    let mut b = a.clone();
    for (i, g) in gates.iter().enumerate() {
        s.render_frame(g, &Analyzer::default(), i as u64, PixelFormat::Mono16, &mut a).unwrap();
        s.render_frame(&GateSpec::trapezoid(g.delay_ps, 333, 40, 80), &Analyzer::default(), i as u64, PixelFormat::Mono16, &mut b)
            .unwrap();
        assert_eq!(a, b);
    }
}

#[test]
fn a_prepared_analyzer_gives_the_same_energies() {
    // The planes folded for one analyzer agree with the Stokes planes to rounding.
    let (n, bins) = (12, 40);
    let tb = TimeBinning { start_s: 0.0, bin_width_s: 100e-12, bins };
    let optics = OpticalParams { wavelength_m: 532e-9, refractive_index: 1.0, pulse_center_s: 0.0 };
    let cube = synthetic::ladar_cube(n, bins, 4e-17);
    let mut s = Sensor::from_cube(&cube, n, n, tb, optics, DetectorConfig::ideal()).unwrap();
    let a = Analyzer {
        retarder: Some(Retarder { fast_axis_rad: 0.3, retardance_rad: 1.2 }),
        polarizer: Some(Polarizer { axis_rad: 0.7 }),
    };
    let gate = GateSpec::trapezoid(1234, 1037, 250, 180);
    let (mut stokes, mut folded) = (vec![0.0; n * n], vec![0.0; n * n]);
    s.gated_energy(&gate, &a, &mut stokes).unwrap();
    let mut frame = vec![0u8; s.payload_len(PixelFormat::Float32)];
    s.set_float32_units(Float32Units::Joules);
    s.prepare_analyzer(&a);
    s.gated_energy(&gate, &a, &mut folded).unwrap();
    s.render_frame(&gate, &a, 0, PixelFormat::Float32, &mut frame).unwrap();
    for p in 0..n * n {
        assert!((stokes[p] - folded[p]).abs() <= 1e-13 * stokes[p].abs() + 1e-30, "pixel {p}: {} vs {}", stokes[p], folded[p]);
        let f = f32::from_le_bytes(frame[4 * p..4 * p + 4].try_into().unwrap()) as f64;
        assert!((f - folded[p]).abs() <= 1e-6 * folded[p].abs() + 1e-30, "pixel {p} Float32");
    }
    // Another analyzer still reads the Stokes planes.
    let b = Analyzer { retarder: None, polarizer: Some(Polarizer { axis_rad: 0.2 }) };
    let mut again = vec![0.0; n * n];
    s.gated_energy(&gate, &b, &mut again).unwrap();
    assert!(again.iter().zip(&stokes).any(|(x, y)| x != y));
}
