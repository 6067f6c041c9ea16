//! The detector model: noise statistics against the model, determinism of
//! the noise in (seed, frame id), saturation, ADC clipping and the byte
//! layout of every pixel format.

use undique::scene::{Analyzer, TimeBinning};
use undique::sensor::{
    DetectorConfig, GateSpec, NoiseModel, OpticalParams, PixelFormat, Sensor, SensorError,
};

const OPTICS: OpticalParams = OpticalParams { wavelength_m: 800e-9, refractive_index: 1.0, pulse_center_s: 0.0 };

fn tb(bins: usize) -> TimeBinning {
    TimeBinning { start_s: 0.0, bin_width_s: 1e-9, bins }
}

/// `w × h` pixels, `bins` bins; every pixel receives `photons[p]` photons in bin 1.
fn cube(w: usize, h: usize, bins: usize, photons: impl Fn(usize) -> f64) -> Vec<f64> {
    let e = OPTICS.photon_energy_j();
    let mut c = vec![0.0; bins * w * h * 4];
    for p in 0..w * h {
        c[(w * h + p) * 4] = photons(p) * e;
    }
    c
}

/// Whole window, 0 … 3 ns.
const GATE: GateSpec = GateSpec { delay_ps: 0, width_ps: 3000, rise_ps: 0, fall_ps: 0 };

fn f32_frame(s: &mut Sensor, frame: u64) -> Vec<f64> {
    let mut b = vec![0u8; s.payload_len(PixelFormat::Float32)];
    s.render_frame(&GATE, &Analyzer::default(), frame, PixelFormat::Float32, &mut b).unwrap();
    b.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap()) as f64).collect()
}

fn u16_frame(s: &mut Sensor, gate: &GateSpec, frame: u64, format: PixelFormat) -> Vec<u16> {
    let mut b = vec![0u8; s.payload_len(format)];
    s.render_frame(gate, &Analyzer::default(), frame, format, &mut b).unwrap();
    b.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]])).collect()
}

/// Sample mean, variance, third central moment and their standard errors.
struct Moments {
    n: f64,
    mean: f64,
    m2: f64,
    m3: f64,
    se_mean: f64,
    se_m2: f64,
    se_m3: f64,
}

fn moments(xs: &[f64]) -> Moments {
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let c = |k: i32| xs.iter().map(|x| (x - mean).powi(k)).sum::<f64>() / n;
    let (m2, m3, m4, m6) = (c(2), c(3), c(4), c(6));
    Moments {
        n,
        mean,
        m2: m2 * n / (n - 1.0),
        m3,
        se_mean: (m2 / n).sqrt(),
        se_m2: ((m4 - m2 * m2) / n).sqrt(),
        // Var of the sample third central moment (Kendall & Stuart).
        se_m3: ((m6 - m3 * m3 - 6.0 * m4 * m2 + 9.0 * m2 * m2 * m2) / n).sqrt(),
    }
}

#[track_caller]
fn within(label: &str, got: f64, want: f64, se: f64, k: f64) {
    let z = (got - want) / se;
    eprintln!("{label}: got {got:.6e}, model {want:.6e}, {z:+.2} sigma");
    assert!(z.abs() <= k, "{label}: got {got:.6e}, model {want:.6e}: {z:+.2} sigma (σ = {se:.3e})");
}

/// Model moments in counts of primary mean `mu`: compound Poisson of gamma
/// gains (mean G, variance (F − 1)G²) plus Gaussian read noise.
fn model(d: &DetectorConfig, mu: f64) -> (f64, f64, f64) {
    // Counts per electron: 10^(dB/20) / conversion (the analog gain acts
    // on the read noise too); the black level only shifts the mean.
    let (g, f, k) = (d.gain, d.excess_noise_factor, 10f64.powf(d.analog_gain_db / 20.0) / d.conversion_e_per_count);
    let mean = g * mu * k + d.black_level_counts;
    let var = (f * g * g * mu + d.read_noise_e * d.read_noise_e) * k * k;
    // κ3 of a compound Poisson = μ E[Y³], E[Y³] = G³ F (2F − 1) for the gamma gain.
    let k3 = mu * g.powi(3) * f * (2.0 * f - 1.0) * k.powi(3);
    (mean, var, k3)
}

/// Renders `frames` frames of a constant input and checks the moments.
fn check_statistics(label: &str, det: DetectorConfig, photons: f64, noise_model: NoiseModel, check_skew: bool) {
    let (w, h) = (64, 64);
    let mut s = Sensor::from_cube(&cube(w, h, 3, |_| photons), w, h, tb(3), OPTICS, det.clone()).unwrap();
    s.set_noise_model(noise_model).unwrap();
    let frames = 120;
    let mut xs = Vec::with_capacity(frames * w * h);
    for f in 0..frames {
        xs.extend(f32_frame(&mut s, 1000 + f as u64));
    }
    let mu = photons * det.quantum_efficiency + det.dark_current_e_per_s * GATE.width_ps as f64 * 1e-12;
    let (mean, var, k3) = model(&det, mu);
    let m = moments(&xs);
    eprintln!("{label}: {} samples, μ = {mu} primary electrons", m.n);
    within(&format!("{label} mean"), m.mean, mean, m.se_mean, 4.0);
    within(&format!("{label} variance"), m.m2, var, m.se_m2, 4.0);
    if check_skew {
        within(&format!("{label} third moment"), m.m3, k3, m.se_m3, 4.0);
    }
}

fn iccd() -> DetectorConfig {
    DetectorConfig {
        quantum_efficiency: 0.5,
        neutral_density_od: 0.0,
        gain: 100.0,
        excess_noise_factor: 1.6,
        dark_current_e_per_s: 0.0,
        read_noise_e: 30.0,
        conversion_e_per_count: 5.0,
        analog_gain_db: 0.0,
        black_level_counts: 0.0,
        adc_bits: 16,
        full_well_e: f64::INFINITY,
        noise: true,
        seed: 42,
    }
}

#[test]
fn statistics_iccd_moderate_signal() {
    // μ = 50: Poisson by transformed rejection, gamma gain of shape ≈ 83.
    check_statistics("ICCD μ=50", iccd(), 100.0, NoiseModel::Exact, true);
}

#[test]
fn statistics_low_signal_high_excess_noise() {
    // μ = 3: Poisson by inversion; F = 3 makes the gamma shape n/2 < 1 for n = 1.
    let det = DetectorConfig { gain: 50.0, excess_noise_factor: 3.0, read_noise_e: 10.0, quantum_efficiency: 0.3, ..iccd() };
    check_statistics("F=3 μ=3", det, 10.0, NoiseModel::Exact, true);
}

#[test]
fn statistics_plain_sensor_without_excess_noise() {
    // F = 1: the gain is noiseless, counts are G·Poisson(μ)/conversion.
    let det = DetectorConfig { gain: 4.0, excess_noise_factor: 1.0, read_noise_e: 0.0, conversion_e_per_count: 2.0, quantum_efficiency: 0.8, ..iccd() };
    check_statistics("F=1 μ=400", det, 500.0, NoiseModel::Exact, true);
}

#[test]
fn statistics_read_noise_dominated() {
    // A plain sensor (G = 2, F = 1) at μ = 20: read noise (15 e⁻) is 3/4 of the variance.
    let det = DetectorConfig { gain: 2.0, excess_noise_factor: 1.0, read_noise_e: 15.0, conversion_e_per_count: 1.5, ..iccd() };
    check_statistics("read-noise μ=20", det, 40.0, NoiseModel::Exact, true);
}

#[test]
fn statistics_dark_current_only() {
    // No light: μ = 2e9 e/s × 3 ns = 6 dark electrons, amplified like photoelectrons.
    let det = DetectorConfig { dark_current_e_per_s: 2e9, ..iccd() };
    check_statistics("dark μ=6", det, 0.0, NoiseModel::Exact, true);
}

#[test]
fn statistics_with_analog_gain_and_black_level() {
    // +9.5 dB in front of the converter (×2.985 on signal and read noise),
    // 300 counts of black level; μ = 50 as in the ICCD case.
    let det = DetectorConfig { analog_gain_db: 9.5, black_level_counts: 300.0, ..iccd() };
    check_statistics("ICCD +9.5 dB, black 300", det, 100.0, NoiseModel::Exact, true);
    check_statistics("Gaussian +9.5 dB, black 300", det_gauss(), 800.0, NoiseModel::Gaussian { min_mean_e: 100.0 }, false);
}

fn det_gauss() -> DetectorConfig {
    DetectorConfig { analog_gain_db: 9.5, black_level_counts: 300.0, ..iccd() }
}

#[test]
fn statistics_gaussian_approximation() {
    // Mean and variance are the model's; the skewness is not (not checked).
    check_statistics("Gaussian μ=400", iccd(), 800.0, NoiseModel::Gaussian { min_mean_e: 100.0 }, false);
    // Below the threshold the pixels are the exact model's, skewness included.
    let det = DetectorConfig { gain: 50.0, excess_noise_factor: 3.0, read_noise_e: 10.0, quantum_efficiency: 0.3, ..iccd() };
    check_statistics("Gaussian model, F=3 μ=3 (exact below 100 e)", det, 10.0, NoiseModel::Gaussian { min_mean_e: 100.0 }, true);
}

fn small_sensor(det: DetectorConfig) -> Sensor {
    Sensor::from_cube(&cube(16, 8, 3, |p| 20.0 + p as f64), 16, 8, tb(3), OPTICS, det).unwrap()
}

#[test]
fn noise_is_a_function_of_seed_and_frame_id() {
    let mut a = small_sensor(iccd());
    let mut b = small_sensor(iccd());
    let mut c = small_sensor(DetectorConfig { seed: 43, ..iccd() });
    for format in [PixelFormat::Mono8, PixelFormat::Mono12, PixelFormat::Mono16, PixelFormat::Float32] {
        let n = a.payload_len(format);
        let (mut x, mut y, mut z) = (vec![0u8; n], vec![0u8; n], vec![0u8; n]);
        // b renders other frames first: no hidden state may leak between frames.
        b.render_frame(&GATE, &Analyzer::default(), 8, format, &mut y).unwrap();
        b.render_frame(&GATE, &Analyzer::default(), 9, format, &mut y).unwrap();
        a.render_frame(&GATE, &Analyzer::default(), 7, format, &mut x).unwrap();
        b.render_frame(&GATE, &Analyzer::default(), 7, format, &mut y).unwrap();
        assert_eq!(x, y, "{format:?}: same seed and frame id must give identical bytes");
        a.render_frame(&GATE, &Analyzer::default(), 7, format, &mut z).unwrap();
        assert_eq!(x, z, "{format:?}: re-rendering a frame must repeat it");
        a.render_frame(&GATE, &Analyzer::default(), 8, format, &mut z).unwrap();
        assert_ne!(x, z, "{format:?}: another frame id must give other noise");
        c.render_frame(&GATE, &Analyzer::default(), 7, format, &mut z).unwrap();
        assert_ne!(x, z, "{format:?}: another seed must give other noise");
    }
    // Noise off: every frame is the same.
    let mut q = small_sensor(DetectorConfig { noise: false, ..iccd() });
    assert_eq!(u16_frame(&mut q, &GATE, 1, PixelFormat::Mono16), u16_frame(&mut q, &GATE, 2, PixelFormat::Mono16));
}

#[test]
fn consecutive_frames_are_uncorrelated() {
    let (w, h) = (64, 64);
    let mut s = Sensor::from_cube(&cube(w, h, 3, |_| 100.0), w, h, tb(3), OPTICS, iccd()).unwrap();
    let a = f32_frame(&mut s, 500);
    let b = f32_frame(&mut s, 501);
    let (ma, mb) = (moments(&a), moments(&b));
    let cov = a.iter().zip(&b).map(|(x, y)| (x - ma.mean) * (y - mb.mean)).sum::<f64>() / a.len() as f64;
    let r = cov / (ma.m2 * mb.m2).sqrt();
    assert!(r.abs() < 4.0 / (a.len() as f64).sqrt(), "frame-to-frame correlation {r}");
    // Neighbouring rows of one frame too.
    let (r0, r1): (Vec<f64>, Vec<f64>) = (0..(h - 1) * w).map(|i| (a[i], a[i + w])).unzip();
    let (m0, m1) = (moments(&r0), moments(&r1));
    let cov = r0.iter().zip(&r1).map(|(x, y)| (x - m0.mean) * (y - m1.mean)).sum::<f64>() / r0.len() as f64;
    let r = cov / (m0.m2 * m1.m2).sqrt();
    assert!(r.abs() < 4.0 / (r0.len() as f64).sqrt(), "row-to-row correlation {r}");
}

/// A noise-free unit-gain detector: `photons` photons give `photons` counts.
fn counter(adc_bits: u32) -> DetectorConfig {
    DetectorConfig { adc_bits, ..DetectorConfig::ideal() }
}

#[test]
fn pixel_format_layouts() {
    // 3 × 2 pixels with distinct values, row-major, little-endian.
    let values = [0.0, 1.0, 255.0, 256.0, 4095.0, 40_000.0];
    let (w, h) = (3, 2);
    let mut s = Sensor::from_cube(&cube(w, h, 3, |p| values[p]), w, h, tb(3), OPTICS, counter(16)).unwrap();
    let a = Analyzer::default();
    let mut b16 = vec![0u8; 12];
    s.render_frame(&GATE, &a, 0, PixelFormat::Mono16, &mut b16).unwrap();
    assert_eq!(b16, [0, 0, 1, 0, 255, 0, 0, 1, 0xff, 0x0f, 0x40, 0x9c]);
    // 16-bit ADC into Mono12 and Mono8: the most significant bits.
    assert_eq!(u16_frame(&mut s, &GATE, 0, PixelFormat::Mono12), vec![0, 0, 15, 16, 255, 2500]);
    let mut b8 = vec![0u8; 6];
    s.render_frame(&GATE, &a, 0, PixelFormat::Mono8, &mut b8).unwrap();
    assert_eq!(b8, [0, 0, 0, 1, 15, 156]);
    let mut bf = vec![0u8; 24];
    s.render_frame(&GATE, &a, 0, PixelFormat::Float32, &mut bf).unwrap();
    for (p, c) in bf.chunks_exact(4).enumerate() {
        let v = f32::from_le_bytes(c.try_into().unwrap());
        assert!((v as f64 - values[p]).abs() <= 1e-3, "Float32 pixel {p}: {v}");
    }
    // A 12-bit ADC: Mono12 and Mono16 carry the codes as they are (LSB
    // aligned), clipped at 4095; Mono8 the top 8 bits.
    s.set_detector(counter(12)).unwrap();
    assert_eq!(u16_frame(&mut s, &GATE, 0, PixelFormat::Mono12), vec![0, 1, 255, 256, 4095, 4095]);
    assert_eq!(u16_frame(&mut s, &GATE, 0, PixelFormat::Mono16), vec![0, 1, 255, 256, 4095, 4095]);
    s.render_frame(&GATE, &a, 0, PixelFormat::Mono8, &mut b8).unwrap();
    assert_eq!(b8, [0, 0, 15, 16, 255, 255]);
    // An 8-bit ADC clips at 255 in every format.
    s.set_detector(counter(8)).unwrap();
    assert_eq!(u16_frame(&mut s, &GATE, 0, PixelFormat::Mono16), vec![0, 1, 255, 255, 255, 255]);
    // Buffers of the wrong size are refused.
    let err = s.render_frame(&GATE, &a, 0, PixelFormat::Mono16, &mut [0u8; 11]).unwrap_err();
    assert!(matches!(err, SensorError::BufferSize { got: 11, need: 12 }), "{err}");
    assert!(s.render_frame(&GATE, &a, 0, PixelFormat::Mono8, &mut [0u8; 7]).is_err());
}

#[test]
fn rounding_to_codes() {
    // Nearest code, halves up (values kept off the exact halves, which the
    // J → photon conversion could move by an ulp).
    let values = [2.4, 2.6, 3.5 + 1e-6, 0.4, 0.6];
    let mut s = Sensor::from_cube(&cube(5, 1, 3, |p| values[p]), 5, 1, tb(3), OPTICS, counter(16)).unwrap();
    assert_eq!(u16_frame(&mut s, &GATE, 0, PixelFormat::Mono16), vec![2, 3, 4, 0, 1]);
}

#[test]
fn full_well_saturation_and_adc_clipping() {
    // Gain 10, 1 e/count, full well 5000 e, 16-bit ADC: 100 photons → 1000
    // counts; 2000 photons → 20 000 e, saturated at 5000.
    let det = DetectorConfig { gain: 10.0, full_well_e: 5000.0, ..counter(16) };
    let values = [100.0, 2000.0, 1e9];
    let mut s = Sensor::from_cube(&cube(3, 1, 3, |p| values[p]), 3, 1, tb(3), OPTICS, det.clone()).unwrap();
    assert_eq!(u16_frame(&mut s, &GATE, 0, PixelFormat::Mono16), vec![1000, 5000, 5000]);
    // With noise the charge still never exceeds the full well (no read noise here).
    s.set_detector(DetectorConfig { noise: true, excess_noise_factor: 1.5, ..det.clone() }).unwrap();
    for f in 0..20 {
        let v = u16_frame(&mut s, &GATE, f, PixelFormat::Mono16);
        assert!(v[0] < 5000 && v[1] == 5000 && v[2] == 5000, "{v:?}");
    }
    // ADC clipping below the full well: 10-bit ADC.
    s.set_detector(DetectorConfig { adc_bits: 10, ..det }).unwrap();
    assert_eq!(u16_frame(&mut s, &GATE, 0, PixelFormat::Mono16), vec![1000, 1023, 1023]);
}

#[test]
fn read_noise_clips_at_zero_in_integer_formats() {
    let det = DetectorConfig { read_noise_e: 5.0, noise: true, seed: 3, ..counter(16) };
    let (w, h) = (32, 32);
    let mut s = Sensor::from_cube(&cube(w, h, 3, |_| 0.0), w, h, tb(3), OPTICS, det).unwrap();
    let f = f32_frame(&mut s, 0);
    let negative = f.iter().filter(|&&v| v < 0.0).count();
    assert!(negative > 400 && negative < 624, "{negative} of 1024 negative");
    let m = u16_frame(&mut s, &GATE, 0, PixelFormat::Mono16);
    let zeros = m.iter().filter(|&&v| v == 0).count();
    // Zero codes: every negative value plus those rounding to 0 (|x| < 0.5).
    assert!(zeros >= negative, "{zeros} zeros, {negative} negatives");
}

#[test]
fn invalid_detector_is_refused() {
    let c = cube(2, 2, 3, |_| 1.0);
    let bad = DetectorConfig { excess_noise_factor: 0.5, ..iccd() };
    assert!(Sensor::from_cube(&c, 2, 2, tb(3), OPTICS, bad.clone()).is_err());
    let mut s = Sensor::from_cube(&c, 2, 2, tb(3), OPTICS, iccd()).unwrap();
    assert!(s.set_detector(bad).is_err());
    assert_eq!(s.detector(), &iccd());
    assert!(s.set_noise_model(NoiseModel::Gaussian { min_mean_e: f64::NAN }).is_err());
    // A cube of the wrong size.
    assert!(Sensor::from_cube(&c[..8], 2, 2, tb(3), OPTICS, iccd()).is_err());
}
