//! The flash-ladar range image on synthetic cubes with a known return per pixel.

use undique::scene::{Analyzer, TimeBinning, C_VACUUM_M_PER_S};
use undique::sensor::synthetic;
use undique::sensor::{
    DetectorConfig, GateSpec, OpticalParams, PixelFormat, RangeConfig, RangeMethod, Sensor, RANGE_INVALID_MM,
};

const BIN_S: f64 = 100e-12;

fn optics(n: f64, pulse_center_s: f64) -> OpticalParams {
    OpticalParams { wavelength_m: 532e-9, refractive_index: n, pulse_center_s }
}

/// Sets Stokes I of `pixel` in `bin`.
fn put(cube: &mut [f64], pixels: usize, bin: usize, pixel: usize, i: f64) {
    cube[(bin * pixels + pixel) * 4] = i;
    cube[(bin * pixels + pixel) * 4 + 1] = 0.3 * i;
}

/// Range of a centroid at `u` bins after the window start.
fn range_m(start_s: f64, u: f64, n: f64, pulse_s: f64) -> f64 {
    0.5 * C_VACUUM_M_PER_S / n * (start_s + u * BIN_S - pulse_s)
}

#[test]
fn known_peaks_and_invalid_pixels() {
    let (w, h, bins) = (8, 6, 60);
    let pixels = w * h;
    let start_s = 3e-9;
    let (n, pulse) = (1.33, 0.4e-9);
    let tb = TimeBinning { start_s, bin_width_s: BIN_S, bins };
    let e = 1e-15;
    let mut cube = vec![0.0; bins * pixels * 4];
    let mut expected = vec![None; pixels];
    for (p, expected) in expected.iter_mut().enumerate() {
        match p % 12 {
            // Nothing received.
            0 => {}
            // Below the default threshold (one detected photon: hν / QE = 1.5 hν here).
            1 => put(&mut cube, pixels, 20, p, 1.2 * optics(1.0, 0.0).photon_energy_j()),
            _ => {
                let k = 3 + (p * 7) % (bins - 6);
                let (a, b) = (0.1 + 0.05 * (p % 5) as f64, 0.4 - 0.03 * (p % 7) as f64);
                put(&mut cube, pixels, k - 1, p, a * e);
                put(&mut cube, pixels, k, p, e);
                put(&mut cube, pixels, k + 1, p, b * e);
                // A weak tail that must not move the centroid.
                put(&mut cube, pixels, k + 2, p, 0.05 * e);
                let u = ((k as f64 - 0.5) * a + (k as f64 + 0.5) + (k as f64 + 1.5) * b) / (a + 1.0 + b);
                *expected = Some((range_m(start_s, u, n, pulse), (a + 1.0 + b) * e));
            }
        }
    }
    let det = DetectorConfig { quantum_efficiency: 1.0 / 1.5, ..DetectorConfig::ideal() };
    let mut s = Sensor::from_cube(&cube, w, h, tb, optics(n, pulse), det).unwrap();
    for (p, expected) in expected.iter().enumerate() {
        match *expected {
            None => {
                assert_eq!(s.range_mm()[p], RANGE_INVALID_MM, "pixel {p}");
                assert!(s.range_m()[p].is_nan());
                assert_eq!(s.range_intensity_j()[p], 0.0);
            }
            Some((r, i)) => {
                assert!((s.range_m()[p] - r).abs() <= 1e-9 * r, "pixel {p}: {} vs {r}", s.range_m()[p]);
                assert_eq!(s.range_mm()[p], (r * 1000.0).round() as u16, "pixel {p}");
                assert!((s.range_intensity_j()[p] - i).abs() <= 1e-12 * i, "pixel {p}");
            }
        }
    }
    // The Coord3D_C16 frame is the range image, little-endian, whatever the gate.
    let mut bytes = vec![0u8; s.payload_len(PixelFormat::Coord3dC16)];
    s.render_frame(&GateSpec::rect(1, 1), &Analyzer::default(), 3, PixelFormat::Coord3dC16, &mut bytes).unwrap();
    let decoded: Vec<u16> = bytes.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]])).collect();
    assert_eq!(decoded, s.range_mm());
    let mut again = vec![0u8; bytes.len()];
    s.render_range(&mut again).unwrap();
    assert_eq!(again, bytes);
    // An explicit threshold of 0 validates the dim pixel.
    s.set_range_config(RangeConfig { min_energy_j: Some(0.0), ..RangeConfig::default() }).unwrap();
    assert_ne!(s.range_mm()[1], RANGE_INVALID_MM);
    assert_eq!(s.range_mm()[0], RANGE_INVALID_MM);
    // The intensity image through the ideal detector: photons.
    let mut f = vec![0u8; s.payload_len(PixelFormat::Float32)];
    s.render_range_intensity(PixelFormat::Float32, &mut f).unwrap();
    let v = f32::from_le_bytes(f[8..12].try_into().unwrap()) as f64;
    let want = s.range_intensity_j()[2] / optics(1.0, 0.0).photon_energy_j() / 1.5;
    assert!((v - want).abs() <= 1e-5 * want, "{v} vs {want}");
}

#[test]
fn first_return_versus_peak() {
    let (w, h, bins) = (2, 1, 50);
    let tb = TimeBinning { start_s: 0.0, bin_width_s: BIN_S, bins };
    let mut cube = vec![0.0; bins * 2 * 4];
    // Pixel 0: a weak return (0.5) rising over two bins at 9–10, the strong one at 30.
    for (bin, v) in [(9, 0.3), (10, 0.5), (11, 0.2), (29, 0.2), (30, 1.0), (31, 0.2)] {
        put(&mut cube, 2, bin, 0, v * 1e-15);
    }
    // Pixel 1: a single return.
    for (bin, v) in [(19, 0.5), (20, 1.0), (21, 0.5)] {
        put(&mut cube, 2, bin, 1, v * 1e-15);
    }
    let mut s = Sensor::from_cube(&cube, w, h, tb, optics(1.0, 0.0), DetectorConfig::ideal()).unwrap();
    let r = |u: f64| range_m(0.0, u, 1.0, 0.0);
    assert!((s.range_m()[0] - r(30.5)).abs() < 1e-9);
    assert!((s.range_m()[1] - r(20.5)).abs() < 1e-9);
    // 0.25 of the peak: the first bin over it is 9 (0.3), then uphill to 10.
    s.set_range_config(RangeConfig { method: RangeMethod::FirstReturn { fraction: 0.25 }, ..RangeConfig::default() }).unwrap();
    let u = (9.5 * 0.3 + 10.5 * 0.5 + 11.5 * 0.2) / 1.0;
    assert!((s.range_m()[0] - r(u)).abs() < 1e-9, "{} vs {}", s.range_m()[0], r(u));
    assert!((s.range_m()[1] - r(20.5)).abs() < 1e-9);
    // 0.6 of the peak: the weak return does not count.
    s.set_range_config(RangeConfig { method: RangeMethod::FirstReturn { fraction: 0.6 }, ..RangeConfig::default() }).unwrap();
    assert!((s.range_m()[0] - r(30.5)).abs() < 1e-9);
    assert!(s.set_range_config(RangeConfig { method: RangeMethod::FirstReturn { fraction: 0.0 }, ..RangeConfig::default() }).is_err());
}

#[test]
fn ranges_beyond_the_code_range_and_scale() {
    // 1 ns bins over 600 ns: up to 90 m, beyond 65.534 m at 1 mm per code.
    let (w, h, bins) = (3, 1, 600);
    let tb = TimeBinning { start_s: 0.0, bin_width_s: 1e-9, bins };
    let mut cube = vec![0.0; bins * 3 * 4];
    for (p, k) in [(0usize, 100usize), (1, 500), (2, 2)] {
        put(&mut cube, 3, k, p, 1e-15);
    }
    let mut s = Sensor::from_cube(&cube, w, h, tb, optics(1.0, 20e-9), DetectorConfig::ideal()).unwrap();
    let r = |k: f64| 0.5 * C_VACUUM_M_PER_S * ((k + 0.5) * 1e-9 - 20e-9);
    // The window reaches 87 m: the default scale is 2 mm, so 75 m fits.
    assert_eq!(s.range_config().scale_mm, 2.0);
    assert_eq!(s.range_mm()[0], (r(100.0) * 1000.0 / 2.0).round() as u16);
    assert_eq!(s.range_mm()[1], (r(500.0) * 1000.0 / 2.0).round() as u16);
    // At 1 mm per code it does not.
    s.set_range_config(RangeConfig { scale_mm: 1.0, ..RangeConfig::default() }).unwrap();
    assert_eq!(s.range_mm()[0], (r(100.0) * 1000.0).round() as u16);
    assert_eq!(s.range_mm()[1], RANGE_INVALID_MM, "75 m does not fit in 1 mm codes");
    assert_eq!(s.range_mm()[2], RANGE_INVALID_MM, "before the pulse: negative range");
    assert!((s.range_m()[1] - r(500.0)).abs() < 1e-6);
    // 2 mm per code from 10 m on.
    s.set_range_config(RangeConfig { scale_mm: 2.0, offset_mm: 10_000.0, ..RangeConfig::default() }).unwrap();
    assert_eq!(s.range_mm()[1], ((r(500.0) * 1000.0 - 10_000.0) / 2.0).round() as u16);
}

/// Through `Sensor::new`: the scene's medium and the first source's pulse centre.
#[test]
fn range_from_scene_optics() {
    let n = 4;
    let tb = TimeBinning { start_s: 10e-9, bin_width_s: BIN_S, bins: 40 };
    let scene = synthetic::scene(n, tb, 1.5e-9);
    let mut cube = vec![0.0; 40 * n * n * 4];
    for p in 0..n * n {
        put(&mut cube, n * n, 5 + p, p, 1e-15);
    }
    let result = synthetic::result(&scene, cube);
    let s = Sensor::new(&scene, &result, DetectorConfig::default());
    assert_eq!(s.optics().pulse_center_s, 1.5e-9);
    for p in 0..n * n {
        let want = range_m(10e-9, 5.5 + p as f64, 1.0, 1.5e-9);
        assert!((s.range_m()[p] - want).abs() < 1e-9, "pixel {p}");
    }
}
