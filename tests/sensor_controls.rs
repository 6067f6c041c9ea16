//! The detector settings a host changes on the wire (Gain, BlackLevel,
//! UndIntensifierGain, UndNeutralDensity, UndAdcBitDepth,
//! UndFullWellCapacity, UndNoiseEnable), the range image's encoding
//! (Scan3dCoordinateScale/Offset, ComponentSelector), and the power-up gain
//! chosen per scene: on synthetic cubes whose counts are known exactly, then
//! end to end over the loopback link.

use std::time::Duration;
use undique::client::{Client, OwnedValue};
use undique::protocol::ErrorCode;
use undique::scene::{Analyzer, TimeBinning};
use undique::sensor::{
    range, DetectorConfig, GateSpec, LoadedScene, OpticalParams, Percentile, PixelFormat, Sensor, RANGE_INVALID_MM,
};
use undique::server::harness::spawn_loopback;
use undique::server::{FrameSource, SensorSource, ServerConfig};

const OPTICS: OpticalParams = OpticalParams { wavelength_m: 532e-9, refractive_index: 1.0, pulse_center_s: 0.0 };
const BIN_S: f64 = 1e-9;
/// The whole 4 ns window.
const GATE: GateSpec = GateSpec { delay_ps: 0, width_ps: 4000, rise_ps: 0, fall_ps: 0 };

/// 10 × 10 pixels; pixel p receives `photons(p)` photons in bin 1 (range 0.3 m).
fn cube(photons: impl Fn(usize) -> f64) -> Vec<f64> {
    let e = OPTICS.photon_energy_j();
    let mut c = vec![0.0; 4 * 100 * 4];
    for p in 0..100 {
        c[(100 + p) * 4] = photons(p) * e;
    }
    c
}

fn sensor(photons: impl Fn(usize) -> f64, det: DetectorConfig) -> Sensor {
    let tb = TimeBinning { start_s: 0.0, bin_width_s: BIN_S, bins: 4 };
    Sensor::from_cube(&cube(photons), 10, 10, tb, OPTICS, det).unwrap()
}

fn float_counts(s: &mut Sensor) -> Vec<f64> {
    let mut b = vec![0u8; s.payload_len(PixelFormat::Float32)];
    s.render_frame(&GATE, &Analyzer::default(), 0, PixelFormat::Float32, &mut b).unwrap();
    b.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap()) as f64).collect()
}

fn quiet() -> DetectorConfig {
    DetectorConfig { noise: false, dark_current_e_per_s: 0.0, ..DetectorConfig::default() }
}

/// Sensor::from_cube sets no default gate; choose_gain uses it.
fn with_gate(mut s: Sensor) -> Sensor {
    s.set_default_gate(GATE);
    s
}

#[test]
fn analog_gain_black_level_and_filter_act_as_documented() {
    // 1000 photons, QE 0.25, gain 200, 25 e⁻/count: 2000 counts at 0 dB.
    let mut s = sensor(|_| 1000.0, quiet());
    assert_eq!(float_counts(&mut s)[0], 2000.0);
    let mut c = s.controls();
    c.detector.gain_db = 6.0;
    c.detector.black_level_counts = 64.0;
    s.set_controls(&c).unwrap();
    let want = 2000.0 * 10f64.powf(0.3) + 64.0;
    assert!((float_counts(&mut s)[0] - want).abs() < 1e-3 * want, "{} vs {want}", float_counts(&mut s)[0]);
    // ND 1: a tenth of the light; gain 20 instead of 200: another tenth.
    c.detector.gain_db = 0.0;
    c.detector.black_level_counts = 0.0;
    c.detector.neutral_density_od = 1.0;
    c.detector.intensifier_gain = 20.0;
    s.set_controls(&c).unwrap();
    assert!((float_counts(&mut s)[0] - 20.0).abs() < 1e-4);
    // Full well 400 e⁻ after the gain: 16 counts.
    c.detector.full_well_e = 400.0;
    s.set_controls(&c).unwrap();
    assert!((float_counts(&mut s)[0] - 16.0).abs() < 1e-4);
    // 8-bit converter: codes clip at 255.
    c.detector.full_well_e = 1e9;
    c.detector.neutral_density_od = 0.0;
    c.detector.intensifier_gain = 200.0;
    c.detector.adc_bits = 8;
    s.set_controls(&c).unwrap();
    let mut b = vec![0u8; 200];
    s.render_frame(&GATE, &Analyzer::default(), 0, PixelFormat::Mono16, &mut b).unwrap();
    assert_eq!(u16::from_le_bytes([b[0], b[1]]), 255);
    // A refused setting changes nothing.
    let before = s.controls();
    c.detector.black_level_counts = 300.0;
    assert!(s.set_controls(&c).is_err());
    assert_eq!(s.controls(), before);
}

#[test]
fn chosen_gain_puts_the_99th_percentile_at_the_target() {
    // Pixel p receives 10·(p + 1) photons: the 99th percentile is pixel 98.
    let mut s = with_gate(sensor(|p| 10.0 * (p + 1) as f64, quiet()));
    let choice = s.choose_gain(0.7, 1.0..=1e6);
    assert_eq!(choice.by, Percentile::P99);
    assert!(!choice.clamped);
    assert_eq!(choice.neutral_density_od, 0.0);
    let counts = float_counts(&mut s);
    // Full scale: the full well (100 000 e⁻ = 4000 counts) comes before the 4095 codes.
    assert!((counts[98] - 0.7 * 4000.0).abs() < 1e-3, "p99 pixel at {} counts", counts[98]);
    assert_eq!(s.controls().detector.intensifier_gain, choice.gain);

    // A very bright scene: gain 1 is not low enough, a filter takes the rest.
    let mut s = with_gate(sensor(|_| 1e9, quiet()));
    let choice = s.choose_gain(0.7, 1.0..=1e6);
    assert_eq!(choice.gain, 1.0);
    assert!(choice.neutral_density_od > 3.0, "{choice:?}");
    assert!((float_counts(&mut s)[50] - 2800.0).abs() < 1e-2, "{}", float_counts(&mut s)[50]);

    // Fewer than 1 % of the pixels lit: the brightest sets the gain.
    let mut s = with_gate(sensor(|p| if p == 7 { 50.0 } else { 0.0 }, quiet()));
    let choice = s.choose_gain(0.7, 1.0..=1e6);
    assert_eq!(choice.by, Percentile::Brightest);
    assert!((float_counts(&mut s)[7] - 2800.0).abs() < 1e-3);

    // No light: nothing to go by, the gain stays.
    let mut s = with_gate(sensor(|_| 0.0, quiet()));
    let choice = s.choose_gain(0.7, 1.0..=1e6);
    assert_eq!((choice.by, choice.gain), (Percentile::NoLight, 200.0));
}

#[test]
fn default_scene_frames_are_not_saturated() {
    // The embedded default scene saturated 3573 of 4096 Mono8 pixels at the
    // fixed ICCD gain; with the chosen gain its default gate sits at 70 %.
    let scene = undique::scene::default_scene();
    let opts = undique::engine::RenderOptions { photons: 20_000, seed: 3, threads: None };
    let mode = undique::engine::Mode::SemiAnalytic(undique::engine::ApertureSampling::Auto);
    let result = undique::engine::render_with(&scene, &opts, mode, &mut [], None).unwrap();
    let mut s = Sensor::try_new(&scene, &result, quiet()).unwrap();
    let gate = s.default_gate();
    let mono8 = |s: &mut Sensor| {
        let mut b = vec![0u8; s.payload_len(PixelFormat::Mono8)];
        s.render_frame(&gate, &scene.camera.analyzer, 0, PixelFormat::Mono8, &mut b).unwrap();
        b
    };
    // The full well (4000 counts) comes before the converter's 4095: Mono8 250.
    let full = |b: &[u8]| b.iter().filter(|&&v| v >= 250).count();
    let saturated_before = full(&mono8(&mut s));
    let choice = s.choose_gain(0.7, 1.0..=1e6);
    let mut b = mono8(&mut s);
    let saturated = full(&b);
    b.sort_unstable();
    let p99 = b[((b.len() - 1) as f64 * 0.99).round() as usize];
    eprintln!("{choice:?}: saturated {saturated_before} → {saturated} of {}, p99 code {p99}", b.len());
    assert!(saturated_before > b.len() / 2);
    // 70 % of 4000 counts of full well is 2800 of 4095 codes: Mono8 code 2800 >> 4 = 175.
    assert!((174..=176).contains(&p99), "p99 Mono8 code {p99}");
    assert!(saturated <= b.len() / 100, "{saturated} saturated pixels");
}

#[test]
fn range_encoding_scale_and_default() {
    assert_eq!(range::scale_for_max_range(60.0), 1.0);
    assert_eq!(range::scale_for_max_range(65.5), 1.0);
    assert_eq!(range::scale_for_max_range(65.6), 2.0);
    assert_eq!(range::scale_for_max_range(300.0), 5.0);
    assert_eq!(range::scale_for_max_range(1500.0), 50.0);
    // A 2 µs window reaches 300 m: the default scale is 5 mm, so a return at
    // 150 m (t = 1 µs) is encoded, not invalid.
    let tb = TimeBinning { start_s: 0.0, bin_width_s: 1e-9, bins: 2000 };
    let mut c = vec![0.0; 2000 * 4];
    c[1000 * 4] = 1e-12;
    let mut s = Sensor::from_cube(&c, 1, 1, tb, OPTICS, quiet()).unwrap();
    let r = s.range_m()[0];
    assert!((r - 0.5 * undique::scene::C_VACUUM_M_PER_S * 1000.5e-9).abs() < 1e-6);
    assert_eq!(s.controls().range_scale_mm, 5.0);
    assert_eq!(s.range_mm()[0], (r * 1000.0 / 5.0).round() as u16);
    // A host's scale and offset re-encode the codes.
    let mut k = s.controls();
    k.range_scale_mm = 2.0;
    k.range_offset_mm = 100_000.0;
    s.set_controls(&k).unwrap();
    assert_eq!(s.range_mm()[0], ((r * 1000.0 - 100_000.0) / 2.0).round() as u16);
    k.range_offset_mm = 200_000.0;
    s.set_controls(&k).unwrap();
    assert_eq!(s.range_mm()[0], RANGE_INVALID_MM, "a range below the offset has no code");
}

fn client_of(s: Sensor) -> (undique::server::harness::ServerThread, Client<undique::link::Loopback>) {
    let loaded = LoadedScene { name: "synthetic".into(), hash: String::new(), photons: 0, seed: 0, sensor: s, cache: None };
    let sources: Vec<Box<dyn FrameSource>> = vec![Box::new(SensorSource::from_loaded(loaded))];
    let (server, mut end) = spawn_loopback(sources, ServerConfig::default()).unwrap();
    end.io_timeout = Duration::from_millis(5);
    let mut c = Client::new(end);
    c.timeout = Duration::from_secs(5);
    (server, c)
}

#[test]
fn detector_features_on_the_wire() {
    let (_server, mut c) = client_of(sensor(|_| 1000.0, quiet()));
    assert_eq!(c.get("UndIntensifierGain").unwrap(), OwnedValue::Float(200.0));
    assert_eq!(c.get("Gain").unwrap(), OwnedValue::Float(0.0));
    assert_eq!(c.get("UndAdcBitDepth").unwrap(), OwnedValue::Integer(12));
    assert_eq!(c.get("UndNoiseEnable").unwrap(), OwnedValue::Boolean(false));
    assert_eq!(c.set("Gain", "6").unwrap(), OwnedValue::Float(6.0));
    assert_eq!(c.set("BlackLevel", "10").unwrap(), OwnedValue::Float(10.0));
    c.set("UndIntensifierGain", "100").unwrap();
    c.set("UndNeutralDensity", "0.5").unwrap();
    c.set("PixelFormat", "Mono16").unwrap();
    c.arm_triggered("Mono16").unwrap();
    let f = c.trigger_and_wait(1, GATE, Duration::from_secs(5)).unwrap();
    // 1000 photons · 0.25 · 10^−0.5 · 100 / 25 · 10^0.3 + 10.
    let want = (1000.0 * 0.25 * 10f64.powf(-0.5) * 100.0 / 25.0 * 10f64.powf(0.3) + 10.0f64).round() as u16;
    assert_eq!(u16::from_le_bytes([f.data[0], f.data[1]]), want);
    c.execute("AcquisitionStop").unwrap();
    // Refusals name the conflict and change nothing.
    let e = c.set("BlackLevel", "5000").unwrap_err();
    assert_eq!(undique_code(&e), Some(ErrorCode::OutOfRange), "{e}");
    assert!(e.to_string().contains("largest code 4095"), "{e}");
    c.set("BlackLevel", "300").unwrap();
    let e = c.set("UndAdcBitDepth", "8").unwrap_err();
    assert_eq!(undique_code(&e), Some(ErrorCode::OutOfRange), "{e}");
    assert!(e.to_string().contains("lower BlackLevel first"), "{e}");
    assert_eq!(c.get("UndAdcBitDepth").unwrap(), OwnedValue::Integer(12));
    // Outside the table's range: refused (by the client's check before the wire).
    let e = c.set("Gain", "49").unwrap_err();
    assert!(e.to_string().contains("48"), "{e}");
    assert!(c.set("UndIntensifierGain", "0.5").is_err());
    // The range image through the SFNC 3D features.
    assert_eq!(c.get_display("ComponentSelector").unwrap(), "Intensity");
    c.set("ComponentSelector", "Range").unwrap();
    assert_eq!(c.get_display("PixelFormat").unwrap(), "Coord3D_C16");
    c.set("PixelFormat", "Mono8").unwrap();
    assert_eq!(c.get_display("ComponentSelector").unwrap(), "Intensity");
    assert_eq!(c.get("Scan3dCoordinateScale").unwrap(), OwnedValue::Float(1.0));
    assert_eq!(c.get("Scan3dInvalidDataValue").unwrap(), OwnedValue::Float(65535.0));
    assert_eq!(c.get("Scan3dInvalidDataFlag").unwrap(), OwnedValue::Boolean(true));
    assert_eq!(c.get_display("Scan3dDistanceUnit").unwrap(), "Millimeter");
    c.set("Scan3dCoordinateScale", "0.5").unwrap();
    c.set("ComponentSelector", "Range").unwrap();
    c.arm_triggered("Coord3D_C16").unwrap();
    let f = c.trigger_and_wait(2, GATE, Duration::from_secs(5)).unwrap();
    // The return in bin 1 (centroid 1.5 ns): 224.8 mm at 0.5 mm per code.
    let want = (0.5 * undique::scene::C_VACUUM_M_PER_S * 1.5e-9 * 1000.0 / 0.5).round() as u16;
    assert_eq!(u16::from_le_bytes([f.data[0], f.data[1]]), want);
}

fn undique_code(e: &undique::client::ClientError) -> Option<ErrorCode> {
    match e {
        undique::client::ClientError::Device { code, .. } => ErrorCode::from_u16(*code),
        _ => None,
    }
}

#[test]
fn a_region_of_interest_is_the_crop_of_the_full_frame() {
    use undique::sensor::Roi;
    // Noise on, a distinct value in every pixel, and a range image.
    let det = DetectorConfig { seed: 9, ..DetectorConfig::default() };
    let (w, h) = (37, 23);
    let tb = TimeBinning { start_s: 0.0, bin_width_s: BIN_S, bins: 4 };
    let mut c = vec![0.0; 4 * w * h * 4];
    for p in 0..w * h {
        c[((1 + p % 3) * w * h + p) * 4] = (100.0 + p as f64) * OPTICS.photon_energy_j();
    }
    let mut s = Sensor::from_cube(&c, w, h, tb, OPTICS, det).unwrap();
    let roi = Roi { offset_x: 5, offset_y: 17, width: 30, height: 6 };
    for format in [PixelFormat::Mono8, PixelFormat::Mono12, PixelFormat::Mono16, PixelFormat::Float32, PixelFormat::Coord3dC16] {
        s.set_roi(Roi { offset_x: 0, offset_y: 0, width: w, height: h }).unwrap();
        let bpp = format.bytes_per_pixel();
        let mut full = vec![0u8; s.payload_len(format)];
        s.render_frame(&GATE, &Analyzer::default(), 4, format, &mut full).unwrap();
        s.set_roi(roi).unwrap();
        assert_eq!(s.payload_len(format), 30 * 6 * bpp);
        let mut part = vec![0u8; s.payload_len(format)];
        s.render_frame(&GATE, &Analyzer::default(), 4, format, &mut part).unwrap();
        for r in 0..roi.height {
            let src = &full[((roi.offset_y + r) * w + roi.offset_x) * bpp..][..roi.width * bpp];
            assert_eq!(&part[r * roi.width * bpp..][..roi.width * bpp], src, "{format:?} row {r}");
        }
    }
    // Regions that leave the sensor are refused and change nothing.
    for bad in [
        Roi { offset_x: 8, offset_y: 0, width: 30, height: 1 },
        Roi { offset_x: 0, offset_y: 23, width: 1, height: 1 },
        Roi { offset_x: 0, offset_y: 0, width: 0, height: 1 },
        Roi { offset_x: usize::MAX, offset_y: 0, width: 2, height: 1 },
    ] {
        assert!(s.set_roi(bad).is_err(), "{bad:?}");
        assert_eq!(s.roi(), roi);
    }
}

#[test]
fn region_of_interest_on_the_wire() {
    use undique::server::TestPattern;
    let sources: Vec<Box<dyn FrameSource>> = vec![Box::new(TestPattern::new(40, 30))];
    let (_server, mut end) = spawn_loopback(sources, ServerConfig::default()).unwrap();
    end.io_timeout = Duration::from_millis(5);
    let mut c = Client::new(end);
    c.timeout = Duration::from_secs(5);
    assert_eq!(c.get("WidthMax").unwrap(), OwnedValue::Integer(40));
    // As on a camera: an offset needs room, so the size shrinks first.
    let e = c.set("OffsetX", "10").unwrap_err();
    assert_eq!(undique_code(&e), Some(ErrorCode::OutOfRange), "{e}");
    assert!(e.to_string().contains("leaves the 40x30 sensor"), "{e}");
    c.set("Width", "16").unwrap();
    c.set("OffsetX", "10").unwrap();
    assert_eq!(c.get("WidthMax").unwrap(), OwnedValue::Integer(30));
    assert_eq!(undique_code(&c.set("Width", "31").unwrap_err()), Some(ErrorCode::OutOfRange));
    c.set("Height", "8").unwrap();
    c.set("OffsetY", "20").unwrap();
    assert_eq!(undique_code(&c.set("OffsetY", "23").unwrap_err()), Some(ErrorCode::OutOfRange));
    assert_eq!(c.get("SensorWidth").unwrap(), OwnedValue::Integer(40));
    assert_eq!(c.get("HeightMax").unwrap(), OwnedValue::Integer(10));
    c.arm_triggered("Mono16").unwrap();
    assert_eq!(c.get("PayloadSize").unwrap(), OwnedValue::Integer(16 * 8 * 2));
    let e = c.set("Width", "8").unwrap_err();
    assert_eq!(undique_code(&e), Some(ErrorCode::WrongState), "{e}");
    let gate = GateSpec { delay_ps: 5000, width_ps: 2000, ..Default::default() };
    let f = c.trigger_and_wait(3, gate, Duration::from_secs(5)).unwrap();
    assert_eq!((f.header.width, f.header.height), (16, 8));
    for y in 0..8 {
        for x in 0..16 {
            let v = u16::from_le_bytes([f.data[(y * 16 + x) * 2], f.data[(y * 16 + x) * 2 + 1]]);
            assert_eq!(v, TestPattern::value(&gate, 10 + x, 20 + y) as u16, "pixel ({x}, {y})");
        }
    }
    assert_eq!(c.identify().unwrap().width, 16);
}
