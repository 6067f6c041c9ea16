//! Scene-file loading: every example scene parses, and every class of
//! invalid input is reported with the right field path and line:column.

use std::path::Path;
use undique::scene::{load_scene_file, parse_scene_str, SceneError};

const FILE: &str = "scenes/bad.toml";

/// A small valid scene; tests break it one line at a time.
const BASE: &str = r#"name = "base"
[range]
start_m = 0.0
background_m = 20.0
[background]
albedo = 0.2
[[source]]
kind = "beam"
wavelength_nm = 532.0
pulse_energy_j = 1e-3
stokes = [1.0, 0.0, 0.0, 0.0]
direction = [0.0, 0.0, 1.0]
divergence_mrad = 100.0
[camera]
direction = [0.0, 0.0, 1.0]
up = [0.0, 1.0, 0.0]
aperture_diameter_m = 0.05
focal_length_mm = 50.0
pixels = 16
fov_mrad = 100.0
[[cloud]]
start_m = 5.0
end_m = 10.0
extinction_per_m = 0.1
phase = { kind = "henyey_greenstein", g = 0.85 }
[[target]]
kind = "cylinder"
center_m = [0.0, 0.0]
radius_m = 0.5
height_m = 2.0
albedo = 0.5
"#;

/// 1-based (line, column) of the `nth` (0-based) occurrence of `needle`;
/// for a `key = value` needle, the position of its value.
fn position_of(text: &str, needle: &str, nth: usize) -> (usize, usize) {
    let mut offset = text.match_indices(needle).nth(nth).map(|(i, _)| i).expect("needle in text");
    if let Some(eq) = needle.find(" = ") {
        offset += eq + 3;
    }
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let column = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
    (line, column)
}

fn parse_err(text: &str) -> SceneError {
    match parse_scene_str(text, FILE) {
        Ok(_) => panic!("scene should be rejected:\n{text}"),
        Err(e) => e,
    }
}

/// Replaces the unique line `old` of BASE by `new`.
fn with(old: &str, new: &str) -> String {
    assert_eq!(BASE.matches(old).count(), 1, "`{old}` must be unique in BASE");
    BASE.replacen(old, new, 1)
}

/// Asserts a validation error on `field` pointing at the `nth` `needle`.
fn assert_invalid(text: &str, field: &str, needle: &str, nth: usize) -> SceneError {
    let e = parse_err(text);
    let (line, column) = position_of(text, needle, nth);
    assert!(matches!(e, SceneError::Invalid { .. }), "expected a validation error, got {e}");
    assert_eq!(e.field(), Some(field), "{e}");
    assert_eq!(e.location(), Some((line, column)), "{e}");
    let shown = e.to_string();
    assert!(shown.contains(&format!("{FILE}:{line}:{column}")), "{shown}");
    assert!(shown.contains(field), "{shown}");
    e
}

fn assert_syntax(text: &str, needle: &str) -> SceneError {
    let e = parse_err(text);
    let (line, column) = position_of(text, needle, 0);
    assert!(matches!(e, SceneError::Syntax { .. }), "expected a syntax error, got {e}");
    assert_eq!(e.field(), None);
    assert_eq!(e.location(), Some((line, column)), "{e}");
    assert!(e.to_string().contains(&format!("{FILE}:{line}:{column}")), "{e}");
    e
}

const CLOUD: &str = "[[cloud]]\nstart_m = 5.0\nend_m = 10.0\nextinction_per_m = 0.1\nphase = { kind = \"henyey_greenstein\", g = 0.85 }\n";

fn scene_with_clouds(clouds: &[(f64, f64)]) -> String {
    assert_eq!(BASE.matches(CLOUD).count(), 1);
    let mut text = BASE.replace(CLOUD, "");
    for (a, b) in clouds {
        text.push_str(&format!("[[cloud]]\nstart_m = {a:?}\nend_m = {b:?}\noptical_depth = 0.5\n"));
    }
    text
}

#[test]
fn every_example_scene_parses() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes");
    let mut parsed = Vec::new();
    for entry in std::fs::read_dir(&dir).expect("scenes/ directory") {
        let path = entry.expect("directory entry").path();
        if path.extension().is_some_and(|x| x == "toml") {
            let scene = load_scene_file(&path).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(scene.hash, scene.compute_hash());
            parsed.push(path.file_stem().unwrap().to_string_lossy().into_owned());
        }
    }
    for name in [
        "default",
        "classical_lidar",
        "passive_imager",
        "active_imager",
        "range_gated_3d",
        "engulfed",
        "bench_fog",
    ] {
        assert!(parsed.iter().any(|p| p == name), "scenes/{name}.toml missing");
    }
}

#[test]
fn the_base_scene_is_valid() {
    let s = parse_scene_str(BASE, FILE).expect("valid");
    assert_eq!(s.clouds.len(), 1);
    assert_eq!(s.targets.len(), 1);
}

#[test]
fn default_scene_is_embedded_and_valid() {
    let s = undique::scene::default_scene();
    assert!(!s.targets.is_empty() && !s.clouds.is_empty());
    assert!(s.camera.gate.width_s < s.time_bins.end_s() - s.time_bins.start_s, "gated");
}

#[test]
fn io_error_names_the_file() {
    let e = load_scene_file(Path::new("no/such/scene.toml")).unwrap_err();
    assert!(matches!(e, SceneError::Io { .. }));
    assert_eq!(e.location(), None);
    assert!(e.to_string().contains("no/such/scene.toml"));
}

#[test]
fn load_uses_the_file_stem_as_default_name() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("my_scene.toml");
    std::fs::write(&path, BASE.replace("name = \"base\"\n", "")).unwrap();
    assert_eq!(load_scene_file(&path).unwrap().name, "my_scene");
}

#[test]
fn negative_extinction() {
    let text = with("extinction_per_m = 0.1", "extinction_per_m = -0.1");
    assert_invalid(&text, "cloud[0].extinction_per_m", "-0.1", 0);
}

#[test]
fn negative_optical_depth() {
    let text = with("extinction_per_m = 0.1", "optical_depth = -2.0");
    assert_invalid(&text, "cloud[0].optical_depth", "-2.0", 0);
}

#[test]
fn fourth_cloud() {
    let text = scene_with_clouds(&[(1.0, 2.0), (3.0, 4.0), (5.0, 6.0), (7.0, 8.0)]);
    assert_invalid(&text, "cloud[3]", "[[cloud]]", 3);
}

#[test]
fn twenty_first_target() {
    let mut text = BASE.to_string();
    for _ in 0..20 {
        text.push_str("[[target]]\nkind = \"box\"\nsize_m = [1.0, 1.0]\nheight_m = 1.0\n");
    }
    assert_invalid(&text, "target[20]", "[[target]]", 20);
}

#[test]
fn cloud_before_the_range() {
    let text = with("start_m = 5.0", "start_m = -1.0");
    assert_invalid(&text, "cloud[0].start_m", "-1.0", 0);
}

#[test]
fn cloud_beyond_the_background() {
    let text = with("end_m = 10.0", "end_m = 25.0");
    assert_invalid(&text, "cloud[0].end_m", "25.0", 0);
}

#[test]
fn reversed_cloud() {
    let text = with("end_m = 10.0", "end_m = 4.0");
    assert_invalid(&text, "cloud[0].end_m", "4.0", 0);
}

#[test]
fn overlapping_clouds() {
    let text = scene_with_clouds(&[(2.0, 6.0), (5.0, 9.0)]);
    assert_invalid(&text, "cloud[1].start_m", "5.0", 0);
    // Touching clouds do not overlap.
    assert!(parse_scene_str(&scene_with_clouds(&[(2.0, 6.0), (6.0, 9.0)]), FILE).is_ok());
}

#[test]
fn unknown_key() {
    let text = with("pixels = 16", "pixels = 16\npixles = 16");
    let e = assert_syntax(&text, "pixles");
    assert!(e.to_string().contains("pixles"));
}

#[test]
fn unknown_key_in_inline_table() {
    let text = with("g = 0.85 }", "g = 0.85, asymmetry = 1 }");
    assert_syntax(&text, "asymmetry");
}

#[test]
fn malformed_toml() {
    let text = with("pixels = 16", "pixels = = 16");
    let e = parse_err(&text);
    assert!(matches!(e, SceneError::Syntax { .. }));
    let (line, _) = position_of(&text, "pixels = =", 0);
    assert_eq!(e.location().map(|l| l.0), Some(line));
}

#[test]
fn wrong_type() {
    let text = with("pixels = 16", "pixels = \"sixteen\"");
    let e = assert_invalid(&text, "camera.pixels", "\"sixteen\"", 0);
    assert!(e.to_string().ends_with("expected a whole number, got the text \"sixteen\""), "{e}");
}

#[test]
fn non_normalisable_stokes() {
    let text = with("stokes = [1.0, 0.0, 0.0, 0.0]", "stokes = [1.0, 0.8, 0.8, 0.0]");
    let e = assert_invalid(&text, "source[0].stokes", "[1.0, 0.8", 0);
    assert!(e.to_string().contains("non-normalisable Stokes vector"));
    let text = with("stokes = [1.0, 0.0, 0.0, 0.0]", "stokes = [0.0, 0.0, 0.0, 0.0]");
    assert_invalid(&text, "source[0].stokes", "[0.0, 0.0", 0);
}

#[test]
fn stokes_is_normalized_by_intensity() {
    let text = with("stokes = [1.0, 0.0, 0.0, 0.0]", "stokes = [2.0, 0.0, 0.0, 2.0]");
    let s = parse_scene_str(&text, FILE).expect("valid");
    assert_eq!(s.sources[0].stokes, [1.0, 0.0, 0.0, 1.0]);
}

#[test]
fn albedo_outside_unit_interval() {
    assert_invalid(&with("albedo = 0.2", "albedo = 1.5"), "background.albedo", "1.5", 0);
    assert_invalid(&with("albedo = 0.5", "albedo = -0.1"), "target[0].albedo", "-0.1", 0);
}

#[test]
fn zero_direction_vectors() {
    let cam = "direction = [0.0, 0.0, 1.0]\nup";
    let text = with(cam, "direction = [0.0, 0.0, 0.0]\nup");
    assert_invalid(&text, "camera.direction", "[0.0, 0.0, 0.0]", 0);
    let src = "direction = [0.0, 0.0, 1.0]\ndivergence_mrad";
    let text = with(src, "direction = [0.0, 0.0, 0.0]\ndivergence_mrad");
    assert_invalid(&text, "source[0].direction", "[0.0, 0.0, 0.0]", 0);
}

#[test]
fn camera_up_parallel_to_direction() {
    let text = with("up = [0.0, 1.0, 0.0]", "up = [0.0, 0.0, -2.0]");
    assert_invalid(&text, "camera.up", "[0.0, 0.0, -2.0]", 0);
}

#[test]
fn no_source() {
    let start = BASE.find("[[source]]").unwrap();
    let end = BASE.find("[camera]").unwrap();
    let text = format!("{}{}", &BASE[..start], &BASE[end..]);
    let e = parse_err(&text);
    assert_eq!(e.field(), Some("source"));
    assert_eq!(e.location(), Some((1, 1)));
    assert!(e.to_string().contains(&format!("{FILE}:1:1")));
}

#[test]
fn both_energy_and_power() {
    let text = with("pulse_energy_j = 1e-3", "pulse_energy_j = 1e-3\npower_w = 2.0");
    assert_invalid(&text, "source[0].power_w", "power_w = 2.0", 0);
}

#[test]
fn neither_energy_nor_power() {
    let text = with("pulse_energy_j = 1e-3\n", "");
    assert_invalid(&text, "source[0]", "[[source]]", 0);
}

#[test]
fn power_needs_continuous_emission() {
    let text = with("pulse_energy_j = 1e-3", "power_w = 2.0");
    assert_invalid(&text, "source[0].power_w", "power_w = 2.0", 0);
    let text = with("pulse_energy_j = 1e-3", "power_w = 2.0\npulse = { shape = \"continuous\" }");
    let s = parse_scene_str(&text, FILE).expect("valid");
    let window = s.time_bins.end_s() - s.time_bins.start_s;
    assert!((s.sources[0].energy_j - 2.0 * window).abs() < 1e-15);
}

#[test]
fn both_extinction_and_optical_depth() {
    let text = with("extinction_per_m = 0.1", "extinction_per_m = 0.1\noptical_depth = 1.0");
    assert_invalid(&text, "cloud[0].optical_depth", "optical_depth = 1.0", 0);
}

#[test]
fn neither_extinction_nor_optical_depth() {
    let text = with("extinction_per_m = 0.1\n", "");
    assert_invalid(&text, "cloud[0]", "[[cloud]]", 0);
}

#[test]
fn both_pixel_pitch_and_fov() {
    let text = with("fov_mrad = 100.0", "pixel_pitch_um = 10.0\nfov_mrad = 100.0");
    assert_invalid(&text, "camera.fov_mrad", "fov_mrad = 100.0", 0);
    let text = with("fov_mrad = 100.0\n", "");
    assert_invalid(&text, "camera", "[camera]", 0);
}

#[test]
fn target_taller_than_the_camera_distance() {
    let text = with("height_m = 2.0", "height_m = 20.0");
    assert_invalid(&text, "target[0].height_m", "height_m = 20.0", 0);
}

#[test]
fn too_many_expanded_primitives() {
    let mut text = BASE.to_string();
    for _ in 0..2 {
        text.push_str("[[target]]\nkind = \"concentric_cylinders\"\nrings = 200\nradius_step_m = 0.01\nheight_step_m = 0.01\n");
    }
    // target[0] is a cylinder, target[1] brings 201, target[2] goes over.
    assert_invalid(&text, "target[2].rings", "rings = 200", 1);
    let mut text = BASE.to_string();
    text.push_str("[[target]]\nkind = \"bars\"\ncount = 300\nwidth_m = 0.1\nperiod_m = 0.2\nlength_m = 1.0\nheight_m = 0.5\n");
    assert_invalid(&text, "target[1].count", "300", 0);
}

#[test]
fn field_of_the_wrong_target_kind() {
    let text = with("radius_m = 0.5", "radius_m = 0.5\nrings = 3");
    assert_invalid(&text, "target[0].rings", "rings = 3", 0);
}

#[test]
fn missing_required_target_field() {
    let text = with("radius_m = 0.5\n", "");
    assert_invalid(&text, "target[0].radius_m", "[[target]]", 0);
}

#[test]
fn time_binning_limits() {
    let out = "[output]\ntime_bin_ns = 0.0001\ntime_span_ns = 800.0\n";
    let text = format!("{BASE}{out}");
    assert_invalid(&text, "output.time_bin_ns", "0.0001", 0);
    let text = format!("{BASE}[output]\ntime_bin_ns = 0.0\n");
    assert_invalid(&text, "output.time_bin_ns", "time_bin_ns = 0.0", 0);
    let text = format!("{BASE}[output]\ntime_span_ns = -5.0\n");
    assert_invalid(&text, "output.time_span_ns", "-5.0", 0);
    let text = format!("{BASE}[output]\ntime_bin_ns = 0.1\ntime_span_ns = 800.0\n");
    let s = parse_scene_str(&text, FILE).expect("valid");
    assert_eq!(s.time_bins.bins, 8000);
}

#[test]
fn nan_and_infinity_are_rejected_where_numbers_must_be_finite() {
    let text = with("wavelength_nm = 532.0", "wavelength_nm = nan");
    assert_invalid(&text, "source[0].wavelength_nm", "nan", 0);
    let text = with("background_m = 20.0", "background_m = inf");
    assert_invalid(&text, "range.background_m", "inf", 0);
}

#[test]
fn focus_at_infinity_is_legal() {
    let text = with("pixels = 16", "pixels = 16\nfocus_distance_m = inf");
    let s = parse_scene_str(&text, FILE).expect("valid");
    assert!(s.camera.focus_distance_m.is_infinite());
    let text = with("pixels = 16", "pixels = 16\nfocus_distance_m = 0.01");
    assert_invalid(&text, "camera.focus_distance_m", "0.01", 0);
}

#[test]
fn phase_function_parameters() {
    let text = with("g = 0.85", "g = 1.0");
    assert_invalid(&text, "cloud[0].phase.g", "1.0 }", 0);
    let text =
        with("kind = \"henyey_greenstein\", g = 0.85", "kind = \"rayleigh\", depolarization = 0.5");
    assert_invalid(&text, "cloud[0].phase.depolarization", "0.5 }", 0);
}

#[test]
fn camera_outside_the_range() {
    // The camera has no position_m (default origin): the range start the
    // user wrote is blamed, and the default camera position named.
    let text = with("start_m = 0.0", "start_m = 1.0");
    let e = assert_invalid(&text, "range.start_m", "1.0", 0);
    assert!(e.to_string().contains("beyond the camera at z = 0 m (camera.position_m, by default)"), "{e}");
    // A written position is blamed itself.
    let text = with("up = [0.0, 1.0, 0.0]", "up = [0.0, 1.0, 0.0]\nposition_m = [0.0, 0.0, -2.5]");
    let e = assert_invalid(&text, "camera.position_m", "[0.0, 0.0, -2.5]", 0);
    assert!(e.to_string().contains("before the range start at 0 m (range.start_m)"), "{e}");
}

#[test]
fn the_documented_example_parses() {
    let doc =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/scene-format.md"))
            .expect("docs/scene-format.md");
    let start = doc.rfind("```toml\n").expect("a toml example") + "```toml\n".len();
    let end = start + doc[start..].find("```").expect("closed block");
    let scene =
        parse_scene_str(&doc[start..end], "docs/scene-format.md").unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(scene.targets.len(), 1);
}

#[test]
fn variance_reduction_settings_are_checked() {
    let table = |body: &str| format!("{BASE}\n[variance_reduction]\n{body}\n");
    assert_invalid(&table("receiver_bias = 1.25"), "variance_reduction.receiver_bias", "1.25", 0);
    assert_invalid(&table("roulette_below = -0.125"), "variance_reduction.roulette_below", "-0.125", 0);
    assert_invalid(&table("roulette_below = 0.5\nsurvival_weight = 0.0625"), "variance_reduction.survival_weight", "0.0625", 0);
    assert_invalid(&table("split_above = 1.375"), "variance_reduction.split_above", "1.375", 0);
    assert_invalid(&table("receiver_cone_deg = 120.5"), "variance_reduction.receiver_cone_deg", "120.5", 0);
    let e = parse_err(&table("forced_collision = \"sometimes\""));
    assert!(e.to_string().contains("sometimes") || e.to_string().contains("unknown variant"), "{e}");
    let e = parse_err(&table("volume_estimate = \"everywhere\""));
    assert!(e.to_string().contains("everywhere") || e.to_string().contains("unknown variant"), "{e}");
    let e = parse_err(&table("roulete_below = 0.1"));
    assert!(e.to_string().contains("roulete_below"), "{e}");
    let ok = parse_scene_str(&table("forced_collision = \"first\"\nsplit_above = inf\nreceiver_bias = 0.2"), FILE).expect("valid");
    assert!(ok.variance_reduction.split_above.is_infinite());
    let all = parse_scene_str(&table("volume_estimate = \"all\""), FILE).expect("valid");
    assert_eq!(all.variance_reduction.volume_estimate, undique::scene::VolumeEstimate::All);
    let e = parse_err(&table("stratified_emission = \"yes\""));
    assert!(e.to_string().contains("stratified_emission") || e.to_string().contains("boolean"), "{e}");
    let plain = parse_scene_str(&table("stratified_emission = false"), FILE).expect("valid");
    assert!(!plain.variance_reduction.stratified_emission);
    assert_invalid(&table("volume_aperture_samples = 65"), "variance_reduction.volume_aperture_samples", "65", 0);
    assert_invalid(&table("volume_aperture_samples = -99"), "variance_reduction.volume_aperture_samples", "-99", 0);
}

// ------------------------------------------------------------ no bad input accepted

/// Asserts an error on `field` at the `nth` `needle` whose message says `says`.
fn assert_says(text: &str, field: &str, needle: &str, nth: usize, says: &str) -> SceneError {
    let e = assert_invalid(text, field, needle, nth);
    assert!(e.to_string().contains(says), "`{e}` should say `{says}`");
    e
}

#[test]
fn lists_of_the_wrong_length() {
    // serde's fixed-size arrays would silently drop the z of a footprint.
    let text = with("center_m = [0.0, 0.0]", "center_m = [0.0, 0.0, 5.0]");
    assert_says(&text, "target[0].center_m", "[0.0, 0.0, 5.0]", 0, "needs 2 numbers [x, y], got 3");
    let text = with("up = [0.0, 1.0, 0.0]", "up = [0.0, 1.0]");
    assert_says(&text, "camera.up", "[0.0, 1.0]", 0, "needs 3 numbers [x, y, z], got 2");
    let text = with("stokes = [1.0, 0.0, 0.0, 0.0]", "stokes = [1.0, 0.0, 0.0, 0.0, 0.0]");
    assert_says(&text, "source[0].stokes", "[1.0, 0.0, 0.0, 0.0, 0.0]", 0, "needs 4 numbers [I, Q, U, V], got 5");
}

/// Every value the engine cannot use is refused with the field's interval.
#[test]
fn values_out_of_physical_bounds() {
    let cases: &[(&str, &str, &str, &str, &str)] = &[
        // (line of BASE, its replacement, field, value, interval in the message)
        ("extinction_per_m = 0.1", "optical_depth = 1e300", "cloud[0].optical_depth", "1e300", "must be in [0, 1000] (optical depth at most 1000 over the cloud's 5 m), got 1e300"),
        ("extinction_per_m = 0.1", "extinction_per_m = 250.0", "cloud[0].extinction_per_m", "250.0", "must be in [0, 200] m⁻¹"),
        ("wavelength_nm = 532.0", "wavelength_nm = 1e308", "source[0].wavelength_nm", "1e308", "must be in [200, 20000] nm, got 1e308"),
        ("wavelength_nm = 532.0", "wavelength_nm = 100.0", "source[0].wavelength_nm", "100.0", "must be in [200, 20000] nm, got 100"),
        ("background_m = 20.0", "background_m = 1e30", "range.background_m", "1e30", "must be in [-100000, 100000] m, got 1e30"),
        ("aperture_diameter_m = 0.05", "aperture_diameter_m = 50.0", "camera.aperture_diameter_m", "50.0", "must be in [5e-6, 0.5] m (f-number 0.1 to 10000 for the focal length of 50 mm"),
        ("focal_length_mm = 50.0", "focal_length_mm = 1e9", "camera.focal_length_mm", "1e9", "must be in [1, 10000] mm"),
        ("pulse_energy_j = 1e-3", "pulse_energy_j = 1e200", "source[0].pulse_energy_j", "1e200", "must be in (0, 1000] J"),
        ("divergence_mrad = 100.0", "divergence_mrad = 100.0\ndelay_ns = 1e12", "source[0].delay_ns", "1e12", "must be in [-10000000, 10000000] ns"),
        ("radius_m = 0.5", "radius_m = 1e6", "target[0].radius_m", "1e6", "must be in (0, 100000] m"),
        ("center_m = [0.0, 0.0]", "center_m = [0.0, -1e9]", "target[0].center_m", "[0.0, -1e9]", "y must be in [-100000, 100000] m, got -1e9"),
        ("up = [0.0, 1.0, 0.0]", "up = [0.0, 1.0, 0.0]\nposition_m = [1e20, 0.0, 0.0]", "camera.position_m", "[1e20", "x must be in [-100000, 100000] m, got 1e20"),
        ("pixels = 16", "pixels = 16\npolarizer_axis_deg = 1e5", "camera.polarizer_axis_deg", "1e5", "must be in [-360, 360] deg"),
        ("fov_mrad = 100.0", "pixel_pitch_um = 1e9", "camera.pixel_pitch_um", "1e9", "must be in [0.1, 1000] µm"),
    ];
    for (old, new, field, value, says) in cases {
        let text = with(old, new);
        assert_says(&text, field, value, 0, says);
    }
    let text = format!("{BASE}[medium]\nrefractive_index = 40.0\n");
    assert_says(&text, "medium.refractive_index", "40.0", 0, "must be in [1, 3], got 40");
    let text = format!("{BASE}[output]\ntime_span_ns = 1e20\n");
    assert_says(&text, "output.time_span_ns", "1e20", 0, "must be in (0, 10000000] ns");
    // Directions may be scaled at will, even hugely.
    let text = with("direction = [0.0, 0.0, 1.0]\nup", "direction = [0.0, 0.0, 1e300]\nup");
    assert!(parse_scene_str(&text, FILE).is_ok());
    let text = with("stokes = [1.0, 0.0, 0.0, 0.0]", "stokes = [1e300, 1e300, 0.0, 0.0]");
    assert_eq!(parse_scene_str(&text, FILE).expect("valid").sources[0].stokes, [1.0, 1.0, 0.0, 0.0]);
}

#[test]
fn messages_speak_of_numbers_and_text_not_rust_types() {
    let text = with("background_m = 20.0", "background_m = \"0.8\"");
    let e = assert_says(&text, "range.background_m", "\"0.8\"", 0, "expected a number in metres, got the text \"0.8\"");
    assert!(!e.to_string().contains("f64"), "{e}");
    let text = with("g = 0.85", "g = true");
    assert_says(&text, "cloud[0].phase.g", "true", 0, "expected a number, got true");
    let text = with("center_m = [0.0, 0.0]", "center_m = [0.0, \"a\"]");
    assert_says(&text, "target[0].center_m[1]", "\"a\"", 0, "expected a number in metres, got the text \"a\"");
    let text = with("pixels = 16", "pixels = 99999999999999999999");
    let e = assert_says(&text, "camera.pixels", "99999999999999999999", 0, "expected a whole number up to 9223372036854775807, got 99999999999999999999");
    assert!(!e.to_string().contains("i128") && !e.to_string().contains("i64"), "{e}");
    let text = with("pixels = 16", "pixels = 16.5");
    assert_says(&text, "camera.pixels", "16.5", 0, "expected a whole number, got the number 16.5");
    let text = with("height_m = 2.0", "height_m = 99999999999999999999");
    assert_says(&text, "target[0].height_m", "9999", 0, "expected a number in metres, got the whole number 99999999999999999999");
}

#[test]
fn a_key_given_twice_names_both_places() {
    let text = with("albedo = 0.5\n", "albedo = 0.5\nname = \"post\"\nalbedo = 0.7\n");
    let e = parse_err(&text);
    // The background's albedo comes first; the target's two follow.
    let (line, column) = position_of(&text, "albedo", 2);
    let (first_line, first_column) = position_of(&text, "albedo", 1);
    assert_eq!(e.location(), Some((line, column)), "{e}");
    assert_eq!(e.field(), Some("target[0].albedo"), "{e}");
    let says = format!("key `albedo` given twice (first at {first_line}:{first_column})");
    assert!(e.to_string().contains(&says), "`{e}` should say `{says}`");
    // In an inline table, and a table header given twice.
    let text = with("g = 0.85 }", "g = 0.85, g = 0.5 }");
    let e = parse_err(&text);
    assert_eq!(e.field(), Some("cloud[0].phase.g"), "{e}");
    assert!(e.to_string().contains("key `g` given twice (first at"), "{e}");
    let text = format!("{BASE}[camera]\npixels = 8\n");
    let e = parse_err(&text);
    assert!(e.to_string().contains("key `camera` given twice (first at 14:2)"), "{e}");
}

#[test]
fn scene_files_are_read_with_a_limit() {
    let dir = tempfile::tempdir().unwrap();
    let big = dir.path().join("big.toml");
    let mut text = BASE.to_string();
    while text.len() <= 1 << 20 {
        text.push_str("# padding padding padding padding padding padding padding padding\n");
    }
    std::fs::write(&big, &text).unwrap();
    let e = load_scene_file(&big).unwrap_err();
    assert!(matches!(e, SceneError::Io { .. }), "{e}");
    assert!(e.to_string().contains("big.toml: scene file is larger than the 1 MiB limit for a scene; "), "{e}");
    // Just under the limit it loads.
    std::fs::write(&big, &text[..text.len() - 100]).unwrap();
    assert!(load_scene_file(&big).is_ok());

    let e = load_scene_file(Path::new("/dev/zero")).unwrap_err();
    assert!(e.to_string().contains("/dev/zero: a character device, not a scene file"), "{e}");
    let e = load_scene_file(dir.path()).unwrap_err();
    assert!(e.to_string().contains("a directory, not a scene file"), "{e}");
    // A FIFO would block the open: it is refused from its metadata.
    let fifo = dir.path().join("fifo.toml");
    nix::unistd::mkfifo(&fifo, nix::sys::stat::Mode::S_IRWXU).unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || tx.send(load_scene_file(&fifo).map(|_| ()).unwrap_err().to_string()));
    let shown = rx.recv_timeout(std::time::Duration::from_secs(20)).expect("a FIFO must not block the loader");
    assert!(shown.contains("a FIFO (named pipe), not a scene file"), "{shown}");
}

#[test]
fn a_binary_file_is_not_text() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("binary.toml");
    std::fs::write(&path, b"name = \"x\"\n[range]\x00\xff\xfe").unwrap();
    let e = load_scene_file(&path).unwrap_err();
    assert!(e.to_string().ends_with("binary.toml: not a text file (invalid UTF-8 at byte 19, line 2); a scene file is UTF-8 text"), "{e}");
}

#[test]
fn a_device_as_phase_table_is_refused() {
    let text = with("phase = { kind = \"henyey_greenstein\", g = 0.85 }", "phase = { kind = \"tabulated\", file = \"/dev/zero\" }");
    assert_says(&text, "cloud[0].phase.file", "\"/dev/zero\"", 0, "a character device, not a phase table");
}

#[test]
fn errors_blame_the_field_the_user_wrote() {
    // No range.start_m: the camera at z = 5 sets it, beyond the background.
    let text = with("start_m = 0.0\nbackground_m = 20.0", "background_m = 4.0")
        .replace("up = [0.0, 1.0, 0.0]", "up = [0.0, 1.0, 0.0]\nposition_m = [0.0, 0.0, 5.0]");
    let e = assert_says(&text, "camera.position_m", "[0.0, 0.0, 5.0]", 0, "the camera at z = 5 m is beyond the background at 4 m (range.background_m)");
    assert!(!e.to_string().contains("range.start_m"), "{e}");
    // A camera inside the target, with fog present: the target is named, not the fog.
    let text = with("start_m = 0.0\n", "")
        .replace("up = [0.0, 1.0, 0.0]", "up = [0.0, 1.0, 0.0]\nposition_m = [0.0, 0.0, 19.0]");
    assert_says(&text, "target[0].height_m", "height_m = 2.0", 0, "up to the camera at z = 19 m (camera.position_m)");
    // Without a camera in the way, fog behind the camera names who set the range start.
    let text = with("start_m = 0.0\n", "")
        .replace("height_m = 2.0", "height_m = 0.5")
        .replace("up = [0.0, 1.0, 0.0]", "up = [0.0, 1.0, 0.0]\nposition_m = [0.0, 0.0, 7.0]");
    assert_says(&text, "cloud[0].start_m", "5.0", 0, "behind the camera at z = 7 m (camera.position_m), where the range starts; give range.start_m");
    // A range start that is written and wrong is itself to blame.
    let text = with("start_m = 0.0", "start_m = 30.0");
    assert_says(&text, "range.start_m", "30.0", 0, "the range start at 30 m must lie in front of the background at 20 m (range.background_m)");
}

#[test]
fn numbers_in_messages_have_no_float_noise() {
    let text = with("fov_mrad = 100.0", "fov_mrad = 100.0\ngate = { delay_ns = 903.5, width_ns = 0.1 }");
    let e = assert_says(&text, "camera.gate", "{ delay_ns", 0, "the gate [903.5 ns, 903.6 ns) does not overlap");
    assert!(!e.to_string().contains("0000000") && !e.to_string().contains("9999999"), "{e}");
    let text = scene_with_clouds(&[(0.1, 0.7), (0.3, 0.9)]);
    assert_says(&text, "cloud[1].start_m", "0.3", 0, "overlaps cloud[0] (0.1 m .. 0.7 m)");
}

#[test]
fn particle_errors_carry_units() {
    // Re m = 12 is outside the validated Mie domain.
    let text = with("phase = { kind = \"henyey_greenstein\", g = 0.85 }", "phase = { kind = \"mie\", radius_um = 2.0, index = \"12\" }");
    let e = parse_err(&text);
    assert_eq!(e.field(), Some("cloud[0].phase"), "{e}");
    let shown = e.to_string();
    assert!(shown.contains("532 nm") && !shown.contains("scatrs:") && !shown.contains("e-1,"), "{shown}");
    // Outside the water table: 2900 nm, not 2900.0000000000005 nm.
    let text = with("phase = { kind = \"henyey_greenstein\", g = 0.85 }", "phase = { kind = \"mie\", radius_um = 2.0, wavelength_nm = 2900 }");
    assert_says(&text, "cloud[0].phase.index", "{ kind", 0, "covers 200 to 2600 nm, not 2900 nm");
}
