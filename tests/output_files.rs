//! The output writers on a small hand-made render result: every file is
//! read back and checked against the values that went in. `image.png` is
//! checked here in its exact form (`--image-scale linear`, 16-bit); the
//! default colour picture is checked in tests/output_pictures.rs.

use glam::DVec3;
use std::fs;
use std::io::BufReader;
use std::path::Path;
use undique::engine::result::{EnergyBudget, RenderResult, Tally, ORDER_CLASSES};
use undique::output::{gated_image_counts, read_npy_f32, write_outputs, write_outputs_with, ImageScale, OutputError, OutputOptions};
use undique::scene::*;

const BINS: usize = 3;
const WIDTH: usize = 3;
const HEIGHT: usize = 2;
const PHOTONS: u64 = 1000;
const N_WATER: f64 = 1.33;

fn test_scene(gate: Gate, analyzer: Analyzer) -> Scene {
    let mut scene = Scene {
        name: "synthetic test".into(),
        medium: Medium { name: "water".into(), refractive_index: N_WATER },
        sources: Vec::new(),
        camera: Camera {
            position: DVec3::ZERO,
            forward: DVec3::Z,
            up: DVec3::Y,
            right: DVec3::Y.cross(DVec3::Z),
            aperture_diameter_m: 0.05,
            focal_length_m: 0.1,
            focus_distance_m: f64::INFINITY,
            pixels: WIDTH,
            pixel_pitch_m: 20e-6,
            analyzer,
            gate,
        },
        clouds: Vec::new(),
        targets: Vec::new(),
        background: Background { z_m: 50.0, surface: Surface { albedo: 0.3, brdf: Brdf::Lambertian } },
        time_bins: TimeBinning { start_s: 10e-9, bin_width_s: 2e-9, bins: BINS },
        variance_reduction: Default::default(),
        hash: String::new(),
    };
    scene.hash = scene.compute_hash();
    scene
}

/// Stokes I of the cube at (bin, row, col), J; Q, U, V are fixed fractions of it.
fn intensity(bin: usize, row: usize, col: usize) -> f64 {
    (1.0 + 100.0 * bin as f64 + 10.0 * row as f64 + col as f64) * 1e-15
}

fn tally(sum: f64) -> Tally {
    Tally { sum, sum_sq: sum * sum / 50.0 }
}

fn test_result(scene: &Scene) -> RenderResult {
    let mut cube = Vec::with_capacity(BINS * HEIGHT * WIDTH * 4);
    for bin in 0..BINS {
        for row in 0..HEIGHT {
            for col in 0..WIDTH {
                let i = intensity(bin, row, col);
                cube.extend_from_slice(&[i, 0.5 * i, -0.25 * i, 0.125 * i]);
            }
        }
    }
    let waveform: Vec<Vec<Tally>> = (0..ORDER_CLASSES)
        .map(|k| (0..BINS).map(|b| tally((k + 1) as f64 * (b + 1) as f64 * 1e-13)).collect())
        .collect();
    let waveform_total = (0..BINS)
        .map(|b| {
            let sum: f64 = waveform.iter().map(|w| w[b].sum).sum();
            Tally { sum, sum_sq: sum * sum / 40.0 }
        })
        .collect();
    let by_order = |k: usize| [tally(k as f64 * 1e-12 + 1e-12), tally(1e-14), tally(-2e-14), tally(0.0)];
    RenderResult {
        scene_name: scene.name.clone(),
        scene_hash: scene.hash.clone(),
        seed: 7,
        photons: PHOTONS,
        interactions: 12345,
        scatterings: 12000,
        mode: "direct".to_string(),
        wall_s: 0.5,
        threads: 4,
        time_bins: scene.time_bins,
        width: WIDTH,
        height: HEIGHT,
        pixel_pitch_m: scene.camera.pixel_pitch_m,
        cube,
        waveform,
        waveform_total,
        received: [tally(1e-11), tally(2e-12), tally(-3e-13), tally(4e-14)],
        received_by_order: [by_order(0), by_order(1), by_order(2), by_order(3)],
        budget: EnergyBudget {
            launched_j: 1.0,
            captured_j: 0.1,
            absorbed_medium_j: 0.2,
            absorbed_background_j: 0.3,
            absorbed_targets_j: 0.15,
            escaped_j: 0.2,
            timed_out_j: 0.05,
            vr_weight_change_j: 0.0,
        },
        refractive_index: N_WATER,
        variance_reduction: Default::default(),
        statistics: None,
    }
}

/// Gate: all of bin 1 and the first half of bin 2.
fn test_gate() -> Gate {
    Gate { delay_s: 12e-9, width_s: 3e-9 }
}

/// The options that write the exact 16-bit linear `image.png`.
fn linear() -> OutputOptions {
    OutputOptions { image_scale: ImageScale::Linear16, gate_sweep: None }
}

fn read_json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&fs::read_to_string(path).unwrap()).unwrap()
}

fn read_png(path: &Path) -> (png::OutputInfo, Vec<u16>) {
    let decoder = png::Decoder::new(BufReader::new(fs::File::open(path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    let counts = buf[..info.buffer_size()].chunks_exact(2).map(|c| u16::from_be_bytes([c[0], c[1]])).collect();
    (info, counts)
}

/// The text of a PNG's tEXt/iTXt chunk `key`.
fn png_text(path: &Path, key: &str) -> String {
    let decoder = png::Decoder::new(BufReader::new(fs::File::open(path).unwrap()));
    let reader = decoder.read_info().unwrap();
    let info = reader.info();
    if let Some(t) = info.uncompressed_latin1_text.iter().find(|t| t.keyword == key) {
        return t.text.clone();
    }
    let t = info.utf8_text.iter().find(|t| t.keyword == key).unwrap_or_else(|| panic!("no {key} chunk"));
    t.get_text().unwrap()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * a.abs().max(b.abs())
}

#[test]
fn all_files_round_trip() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("nested").join("run");
    let scene = test_scene(test_gate(), Analyzer::default());
    let result = test_result(&scene);
    let files = write_outputs_with(&dir, &scene, &result, &linear()).unwrap();

    // Exactly the six files, no temporary leftovers.
    let mut names: Vec<String> =
        fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    names.sort();
    assert_eq!(names, ["cube.json", "cube.npy", "image.png", "summary.json", "waveform.csv", "waveform.png"]);
    for f in files.all() {
        assert!(f.is_file(), "{}", f.display());
    }

    // cube.npy
    let (shape, data) = read_npy_f32(&files.cube_npy).unwrap();
    assert_eq!(shape, vec![BINS, HEIGHT, WIDTH, 4]);
    assert_eq!(data.len(), result.cube.len());
    for (a, b) in data.iter().zip(&result.cube) {
        assert_eq!(*a, *b as f32);
    }
    let i = result.cube_index(2, 1, 0);
    assert_eq!(data[i], intensity(2, 1, 0) as f32);
    assert_eq!(data[i + 1], (0.5 * intensity(2, 1, 0)) as f32);
    assert_eq!(data[i + 2], (-0.25 * intensity(2, 1, 0)) as f32);
    let raw = fs::read(&files.cube_npy).unwrap();
    assert_eq!(&raw[..8], b"\x93NUMPY\x01\x00");
    let header_len = u16::from_le_bytes([raw[8], raw[9]]) as usize;
    assert_eq!((10 + header_len) % 64, 0);
    let header = std::str::from_utf8(&raw[10..10 + header_len]).unwrap();
    assert!(header.starts_with("{'descr': '<f4', 'fortran_order': False, 'shape': (3, 2, 3, 4), }"));
    assert!(header.ends_with(" \n"));
    assert_eq!(raw.len(), 10 + header_len + 4 * BINS * HEIGHT * WIDTH * 4);

    // image.png: gated energy = bin 1 + half of bin 2, max at (row 1, col 2).
    let gated = |row: usize, col: usize| intensity(1, row, col) + 0.5 * intensity(2, row, col);
    let max_j = gated(1, 2);
    let (info, counts) = read_png(&files.image_png);
    assert_eq!((info.width, info.height), (WIDTH as u32, HEIGHT as u32));
    assert_eq!(info.color_type, png::ColorType::Grayscale);
    assert_eq!(info.bit_depth, png::BitDepth::Sixteen);
    assert_eq!(counts.len(), WIDTH * HEIGHT);
    assert_eq!(*counts.iter().max().unwrap(), 65535);
    assert_eq!(counts[WIDTH + 2], 65535);
    for row in 0..HEIGHT {
        for col in 0..WIDTH {
            let expected = gated(row, col) / max_j * 65535.0;
            let got = counts[row * WIDTH + col] as f64;
            assert!((got - expected).abs() <= 1.0, "pixel ({row},{col}): {got} vs {expected}");
        }
    }
    assert!(close(files.image_j_per_count.unwrap(), max_j / 65535.0));
    // The linear option is the 16-bit image of before, count for count.
    assert_eq!(counts, gated_image_counts(&result, &scene).counts);
    let comment = png_text(&files.image_png, "Comment");
    assert_eq!(comment, format!("linear scale, {:e} J per count", files.image_j_per_count.unwrap()));

    // waveform.csv
    let csv = fs::read_to_string(&files.waveform_csv).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(
        lines[0],
        "bin,time_ns,range_m,total_j,total_stderr_j,order0_j,order0_stderr_j,order1_j,order1_stderr_j,\
         order2_j,order2_stderr_j,order3plus_j,order3plus_stderr_j"
    );
    assert_eq!(lines.len(), 1 + BINS);
    for (bin, line) in lines[1..].iter().enumerate() {
        let cols: Vec<f64> = line.split(',').map(|c| c.parse().unwrap()).collect();
        assert_eq!(cols.len(), 13);
        assert_eq!(cols[0], bin as f64);
        let t_ns = 10.0 + 2.0 * bin as f64 + 1.0;
        assert!(close(cols[1], t_ns));
        assert!(close(cols[2], C_VACUUM_M_PER_S * t_ns * 1e-9 / (2.0 * N_WATER)));
        assert!(close(cols[3], result.waveform_total[bin].sum));
        assert!(close(cols[4], result.waveform_total[bin].stderr(PHOTONS)));
        let order_sum: f64 = (0..ORDER_CLASSES).map(|k| cols[5 + 2 * k]).sum();
        assert!(close(cols[3], order_sum));
        for k in 0..ORDER_CLASSES {
            assert!(close(cols[5 + 2 * k], result.waveform[k][bin].sum));
            assert!(close(cols[6 + 2 * k], result.waveform[k][bin].stderr(PHOTONS)));
        }
    }

    // summary.json
    let s = read_json(&files.summary_json);
    for key in [
        "photons",
        "interactions",
        "wall_s",
        "photons_per_s",
        "peak_rss_bytes",
        "received_j",
        "received_stderr_j",
        "received_by_order_j",
        "energy_budget_j",
        "seed",
        "scene_hash",
        "scene_name",
        "threads",
        "version",
        "mode",
        "image_j_per_count",
        "files",
    ] {
        assert!(s.get(key).is_some(), "summary.json lacks {key}");
    }
    assert_eq!(s["photons"], PHOTONS);
    assert_eq!(s["interactions"], 12345);
    assert_eq!(s["seed"], 7);
    assert_eq!(s["threads"], 4);
    assert_eq!(s["mode"], "direct");
    assert_eq!(s["version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(s["scene_name"], "synthetic test");
    assert_eq!(s["scene_hash"], scene.hash.as_str());
    assert!(close(s["photons_per_s"].as_f64().unwrap(), 2000.0));
    let received: Vec<f64> = s["received_j"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert!(received.iter().zip(result.received_j()).all(|(a, b)| close(*a, b)));
    let stderr: Vec<f64> =
        s["received_stderr_j"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert!(stderr.iter().zip(result.received_stderr_j()).all(|(a, b)| close(*a, b)));
    for (k, key) in ["0", "1", "2", "3+"].iter().enumerate() {
        let v = &s["received_by_order_j"][key];
        assert_eq!(v.as_array().unwrap().len(), 4, "order {key}");
        assert!(close(v[0].as_f64().unwrap(), result.received_by_order[k][0].sum));
    }
    let budget = &s["energy_budget_j"];
    for key in [
        "launched_j",
        "captured_j",
        "absorbed_medium_j",
        "absorbed_background_j",
        "absorbed_targets_j",
        "escaped_j",
        "timed_out_j",
        "vr_weight_change_j",
    ] {
        assert!(budget[key].is_f64(), "energy_budget_j lacks {key}");
    }
    let vr = &s["variance_reduction"];
    for key in ["split_photons", "killed_photons", "forced_collision_splits", "weight_window_splits", "roulette_killed", "roulette_survived"] {
        assert!(vr[key].is_u64(), "variance_reduction lacks {key}: {vr}");
    }
    assert_eq!(budget["absorbed_medium_j"], 0.2);
    assert!(close(s["image_j_per_count"].as_f64().unwrap(), files.image_j_per_count.unwrap()));
    assert_eq!(s["image_scale"]["scale"], "linear");
    assert!(close(s["image_scale"]["top_j"].as_f64().unwrap(), max_j));
    let listed: Vec<&str> = s["files"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
    for name in ["cube.npy", "cube.json", "image.png", "waveform.csv", "waveform.png", "summary.json"] {
        assert!(listed.contains(&name), "files lacks {name}");
    }

    // cube.json
    let c = read_json(&files.cube_json);
    assert_eq!(c["bins"], BINS);
    assert_eq!(c["width"], WIDTH);
    assert_eq!(c["height"], HEIGHT);
    assert!(close(c["time_start_ns"].as_f64().unwrap(), 10.0));
    assert!(close(c["time_bin_ns"].as_f64().unwrap(), 2.0));
    assert!(close(c["pixel_pitch_um"].as_f64().unwrap(), 20.0));
    assert_eq!(c["layout"], "[time_bin][row][col][stokes]");
    assert_eq!(c["stokes"], serde_json::json!(["I", "Q", "U", "V"]));
    assert_eq!(c["units"], "J");
    assert_eq!(c["refractive_index"], N_WATER);
    assert_eq!(c["scene_hash"], scene.hash.as_str());
    assert_eq!(c["shape"], serde_json::json!([BINS, HEIGHT, WIDTH, 4]));
    let reference = c["stokes_reference"].as_str().unwrap();
    assert!(reference.contains("right") && reference.contains("before the analyzer"));
    assert!(c["range_of_time"].as_str().unwrap().contains("c t / (2 n)"));
    assert!(close(c["image_j_per_count"].as_f64().unwrap(), files.image_j_per_count.unwrap()));

    // Writing again over existing files works and leaves no temporaries.
    write_outputs(&dir, &scene, &result).unwrap();
    assert_eq!(fs::read_dir(&dir).unwrap().count(), 6);
}

#[test]
fn image_applies_the_scene_analyzer() {
    // A polarizer along the camera's right axis passes (I + Q) / 2 = 0.75 I:
    // the scale changes, the relative image does not.
    let tmp = tempfile::tempdir().unwrap();
    let analyzer = Analyzer { retarder: None, polarizer: Some(Polarizer { axis_rad: 0.0 }) };
    let scene = test_scene(test_gate(), analyzer);
    let result = test_result(&scene);
    let files = write_outputs_with(tmp.path(), &scene, &result, &linear()).unwrap();
    let max_j = 0.75 * (intensity(1, 1, 2) + 0.5 * intensity(2, 1, 2));
    assert!((files.image_j_per_count.unwrap() / (max_j / 65535.0) - 1.0).abs() < 1e-9);
}

#[test]
fn empty_gate_gives_a_black_image() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = test_scene(Gate { delay_s: 1e-6, width_s: 1e-9 }, Analyzer::default());
    let result = test_result(&scene);
    let files = write_outputs_with(tmp.path(), &scene, &result, &linear()).unwrap();
    let (info, counts) = read_png(&files.image_png);
    assert_eq!((info.width, info.height), (WIDTH as u32, HEIGHT as u32));
    assert!(counts.iter().all(|&c| c == 0));
    assert_eq!(files.image_j_per_count, Some(0.0));
    assert_eq!(read_json(&files.summary_json)["image_j_per_count"], 0.0);
}

#[test]
fn errors_name_the_path() {
    let tmp = tempfile::tempdir().unwrap();
    let blocker = tmp.path().join("not_a_dir");
    fs::write(&blocker, "x").unwrap();
    let scene = test_scene(test_gate(), Analyzer::default());
    let result = test_result(&scene);
    let err = write_outputs(&blocker.join("out"), &scene, &result).unwrap_err();
    assert!(matches!(err, OutputError::Io { .. }), "{err:?}");
    assert!(err.to_string().contains("not_a_dir"), "{err}");

    let mut broken = test_result(&scene);
    broken.cube.pop();
    let err = write_outputs(tmp.path(), &scene, &broken).unwrap_err();
    assert!(matches!(err, OutputError::Inconsistent(_)), "{err:?}");

    let err = read_npy_f32(tmp.path().join("missing.npy")).unwrap_err();
    assert!(err.to_string().contains("missing.npy"), "{err}");
    let err = read_npy_f32(&blocker).unwrap_err();
    assert!(matches!(err, OutputError::Npy { .. }), "{err:?}");
}

/// Values derived from the scene by unit conversion are written as the scene
/// gave them: 3.3 ns, not 3.3000000000000003 (3.3e-9 s × 1e9).
#[test]
fn derived_json_values_carry_no_float_noise() {
    let tmp = tempfile::tempdir().unwrap();
    let mut scene = test_scene(Gate { delay_s: 3.3e-9, width_s: 0.3e-9 }, Analyzer::default());
    scene.time_bins = TimeBinning { start_s: 3.3e-9, bin_width_s: 0.1e-9, bins: BINS };
    let result = test_result(&scene);
    let files = write_outputs(tmp.path(), &scene, &result).unwrap();
    let c = read_json(&files.cube_json);
    assert_eq!(c["time_start_ns"], 3.3);
    assert_eq!(c["time_bin_ns"], 0.1);
    assert_eq!(c["time_end_ns"], 3.6);
    assert_eq!(c["pixel_pitch_um"], 20.0);
    let s = read_json(&files.summary_json);
    assert_eq!(s["image_gate_ns"], serde_json::json!([3.3, 3.6]));
}
