//! The phase kinds in scene files: every kind parses into the optics the
//! engine uses, a Mie cloud takes its extinction from a number density and
//! its albedo from the droplets, every bad input is a SceneError with the
//! field and line:column, and the `undique mie` / `undique phase`
//! subcommands print what they promise (and exit with 2 on bad input).

use std::path::Path;
use std::process::Command;
use undique::optics::mie;
use undique::optics::phase::build;
use undique::scene::{load_scene_file, parse_scene_str, PhaseSpec, Scene, SceneError, SizeDistribution};

const FILE: &str = "scenes/optics.toml";

/// A scene whose cloud's phase line is `{phase}` and whose cloud has the
/// extra keys `{extra}`.
fn scene_text(extra: &str, phase: &str) -> String {
    format!(
        r#"[range]
background_m = 20.0
[[source]]
kind = "beam"
wavelength_nm = 532.0
pulse_energy_j = 1e-3
[camera]
aperture_diameter_m = 0.05
focal_length_mm = 50.0
pixels = 4
fov_mrad = 100.0
[[cloud]]
start_m = 5.0
end_m = 10.0
{extra}
phase = {phase}
"#
    )
}

fn parse(extra: &str, phase: &str) -> Result<Scene, SceneError> {
    parse_scene_str(&scene_text(extra, phase), FILE)
}

/// 1-based (line, column) of the first `needle` in `text`.
fn position_of(text: &str, needle: &str) -> (usize, usize) {
    let offset = text.find(needle).unwrap_or_else(|| panic!("`{needle}` not in the scene"));
    let before = &text[..offset];
    (before.matches('\n').count() + 1, before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1)
}

#[track_caller]
fn assert_invalid(extra: &str, phase: &str, field: &str, needle: &str, message: &str) {
    let text = scene_text(extra, phase);
    let e = parse_scene_str(&text, FILE).expect_err("the scene must be rejected");
    assert!(matches!(e, SceneError::Invalid { .. }), "{e}");
    assert_eq!(e.field(), Some(field), "{e}");
    assert_eq!(e.location(), Some(position_of(&text, needle)), "{e}");
    assert!(e.to_string().contains(message), "`{e}` should mention `{message}`");
    eprintln!("{e}");
}

#[test]
fn every_phase_kind_parses() {
    let ok = |extra: &str, phase: &str| parse(extra, phase).unwrap_or_else(|e| panic!("{phase}: {e}"));
    let kinds = [
        ("extinction_per_m = 0.1", r#"{ kind = "isotropic" }"#),
        ("extinction_per_m = 0.1", r#"{ kind = "henyey_greenstein", g = 0.8 }"#),
        (
            "extinction_per_m = 0.1",
            r#"{ kind = "two_term_henyey_greenstein", g_forward = 0.9, g_backward = -0.4, forward_weight = 0.95 }"#,
        ),
        ("extinction_per_m = 0.1", r#"{ kind = "rayleigh", depolarization = 0.03 }"#),
        ("extinction_per_m = 0.1", r#"{ kind = "pure_water" }"#),
        ("extinction_per_m = 0.1", r#"{ kind = "fournier_forand", particle_index = 1.1, junge_slope = 3.5835 }"#),
        ("extinction_per_m = 0.1", r#"{ kind = "fournier_forand", backscatter_fraction = 0.0183 }"#),
        ("optical_depth = 1.0", r#"{ kind = "mie", radius_um = 2.0, index = "water" }"#),
        (
            "optical_depth = 1.0",
            r#"{ kind = "mie", distribution = "normal", mean_radius_um = 1.0, std_dev_um = 0.2, index = "1.5+0.01i" }"#,
        ),
        (
            "optical_depth = 1.0",
            r#"{ kind = "mie", distribution = "gamma", effective_radius_um = 1.0, effective_variance = 0.1 }"#,
        ),
        (
            "optical_depth = 1.0",
            r#"{ kind = "mie", distribution = "modified_gamma", mode_radius_um = 0.5, alpha = 6, gamma = 1, index = "1.45" }"#,
        ),
        (
            "optical_depth = 1.0",
            r#"{ kind = "mie", distribution = "bilognormal", modes = [{ weight = 0.9, median_radius_um = 0.1, sigma = 1.5 }, { weight = 0.1, median_radius_um = 1.0, sigma = 1.8 }], index = "1.5+0.001i" }"#,
        ),
        ("optical_depth = 1.0", r#"{ kind = "spheroid", aspect_ratio = 2.0, radius_um = 0.3, index = "1.53+0.008i" }"#),
    ];
    for (extra, phase) in kinds {
        let s = ok(extra, phase);
        let p = build(&s.clouds[0].phase);
        let norm = 1.0 - p.cumulative(-1.0);
        assert!(norm.abs() < 1e-9, "{phase}: {norm}");
        eprintln!(
            "{phase} -> {} (g = {:.4}, albedo {:.6})",
            p.name(),
            p.asymmetry(),
            s.clouds[0].single_scattering_albedo
        );
    }
}

/// The issue's example, a log-normal fog of 5 µm droplets at the source
/// wavelength, with the extinction from a number density: σ = N·C_ext, and
/// ω from the droplets.
#[test]
fn the_documented_mie_example_and_number_density() {
    let phase = r#"{ kind = "mie", distribution = "lognormal", median_radius_um = 5, sigma = 1.5, index = "water" }"#;
    let s = parse("number_density_per_m3 = 1e8", phase).unwrap();
    let c = &s.clouds[0];
    let PhaseSpec::Particles(spec) = &c.phase else { panic!("not particles: {:?}", c.phase) };
    assert_eq!(spec.distribution, SizeDistribution::LogNormal { median_radius_m: 5e-6, sigma: 1.5 });
    assert!((spec.wavelength_m - 532e-9).abs() < 1e-18 && spec.index_source.contains("Hale"));
    let o = mie::particle_optics(spec).unwrap();
    let sigma = c.profile.sigma_per_m(0.0);
    assert!((sigma - 1e8 * o.c_ext_m2).abs() < 1e-12 * sigma, "{sigma} vs {}", 1e8 * o.c_ext_m2);
    assert_eq!(c.single_scattering_albedo, o.ssa);
    assert!(o.ssa < 1.0 && o.ssa > 0.999);
    eprintln!(
        "lognormal 5 um fog: C_ext = {:.4e} m2 -> sigma = {sigma:.4} /m, ssa = {:.8}, g = {:.5}",
        o.c_ext_m2, o.ssa, o.g
    );
    // A linear profile keeps the mean: τ = N C_ext L.
    let s = parse("profile = \"linear\"\nstart_weight = 1.0\nend_weight = 3.0\nnumber_density_per_m3 = 1e8", phase)
        .unwrap();
    let tau = s.clouds[0].profile.optical_depth(5.0);
    assert!((tau - 5e8 * o.c_ext_m2).abs() < 1e-12 * tau);
}

#[test]
fn phase_errors_name_field_and_position() {
    let hg = r#"{ kind = "henyey_greenstein", g = 0.8 }"#;
    let drop = r#"{ kind = "mie", radius_um = 2.0 }"#;
    assert_invalid(
        "number_density_per_m3 = 1e8",
        hg,
        "cloud[0].number_density_per_m3",
        "1e8",
        "Mie and spheroid clouds only",
    );
    assert_invalid(
        "extinction_per_m = 0.1\nnumber_density_per_m3 = 1e8",
        drop,
        "cloud[0].number_density_per_m3",
        "1e8",
        "only one of",
    );
    assert_invalid(
        "number_density_per_m3 = 1e8\noptical_depth = 1.0",
        drop,
        "cloud[0].optical_depth",
        "1.0\n",
        "only one of",
    );
    assert_invalid(
        "optical_depth = 1.0\nsingle_scattering_albedo = 0.9",
        drop,
        "cloud[0].single_scattering_albedo",
        "0.9",
        "from the particles",
    );
    assert_invalid(
        "optical_depth = 1.0",
        r#"{ kind = "mie", radius_um = 2.0, sigma = 1.5 }"#,
        "cloud[0].phase.sigma",
        "1.5 }",
        "does not apply to monodisperse",
    );
    assert_invalid(
        "optical_depth = 1.0",
        r#"{ kind = "mie", distribution = "lognormal", sigma = 1.5 }"#,
        "cloud[0].phase.median_radius_um",
        "{ kind",
        "need `median_radius_um`",
    );
    assert_invalid(
        "optical_depth = 1.0",
        r#"{ kind = "mie", distribution = "lognormal", median_radius_um = 1, sigma = 0.9 }"#,
        "cloud[0].phase.sigma",
        "0.9",
        "in (1, 10]",
    );
    assert_invalid(
        "optical_depth = 1.0",
        r#"{ kind = "mie", radius_um = 2.0, index = "1.5-0.1i" }"#,
        "cloud[0].phase.index",
        "\"1.5-0.1i\"",
        ">= 0",
    );
    assert_invalid(
        "optical_depth = 1.0",
        r#"{ kind = "mie", radius_um = 2.0, wavelength_nm = 5000 }"#,
        "cloud[0].phase.index",
        "{ kind",
        "Hale & Querry",
    );
    assert_invalid(
        "optical_depth = 1.0",
        r#"{ kind = "mie", radius_um = 3000.0 }"#,
        "cloud[0].phase",
        "{ kind",
        "size parameter",
    );
    assert_invalid(
        "optical_depth = 1.0",
        r#"{ kind = "mie", radius_um = 2.0, g = 0.5 }"#,
        "cloud[0].phase.g",
        "0.5 }",
        "does not apply to Mie",
    );
    assert_invalid(
        "optical_depth = 1.0",
        r#"{ kind = "mie", distribution = "bilognormal", modes = [{ weight = 1, median_radius_um = 1, sigma = 1.5 }] }"#,
        "cloud[0].phase.modes",
        "[{",
        "exactly 2",
    );
    assert_invalid(
        "optical_depth = 1.0",
        r#"{ kind = "spheroid", radius_um = 0.3, index = "1.5" }"#,
        "cloud[0].phase.aspect_ratio",
        "{ kind",
        "need `aspect_ratio`",
    );
    assert_invalid(
        "optical_depth = 1.0",
        r#"{ kind = "spheroid", radius_um = 0.3, aspect_ratio = 2, index = "1.1" }"#,
        "cloud[0].phase",
        "{ kind",
        "validated T-matrix domain",
    );
    assert_invalid(
        "optical_depth = 1.0",
        r#"{ kind = "fournier_forand", backscatter_fraction = 0.9 }"#,
        "cloud[0].phase.backscatter_fraction",
        "0.9",
        "junge_slope 3..5",
    );
    assert_invalid(
        "optical_depth = 1.0",
        r#"{ kind = "fournier_forand", junge_slope = 3.5, backscatter_fraction = 0.01 }"#,
        "cloud[0].phase.junge_slope",
        "3.5",
        "not both",
    );
    assert_invalid(
        "optical_depth = 1.0",
        r#"{ kind = "fournier_forand", particle_index = 1.1 }"#,
        "cloud[0].phase.junge_slope",
        "{ kind",
        "need `junge_slope`",
    );
    assert_invalid(
        "optical_depth = 1.0",
        r#"{ kind = "fournier_forand", particle_index = 1.1, junge_slope = 3.0 }"#,
        "cloud[0].phase.junge_slope",
        "3.0 }",
        "(3, 5]",
    );
    assert_invalid(
        "optical_depth = 1.0",
        r#"{ kind = "two_term_henyey_greenstein", g_forward = 0.9, forward_weight = 0.9 }"#,
        "cloud[0].phase.g_backward",
        "{ kind",
        "need `g_backward`",
    );
    assert_invalid(
        "optical_depth = 1.0",
        r#"{ kind = "tabulated", file = "does-not-exist.csv" }"#,
        "cloud[0].phase.file",
        "\"does-not-exist.csv\"",
        "cannot read",
    );
    assert_invalid(
        "optical_depth = 1.0",
        r#"{ kind = "pure_water", g = 0.1 }"#,
        "cloud[0].phase.g",
        "0.1 }",
        "does not apply",
    );
    // Two wavelengths and no `wavelength_nm` for the particles.
    let text = scene_text("optical_depth = 1.0", drop)
        + "[[source]]\nkind = \"beam\"\nwavelength_nm = 1064.0\npulse_energy_j = 1e-3\n";
    let e = parse_scene_str(&text, FILE).unwrap_err();
    assert_eq!(e.field(), Some("cloud[0].phase"), "{e}");
    assert!(e.to_string().contains("different wavelengths"), "{e}");
    let text = text.replace("radius_um = 2.0", "radius_um = 2.0, wavelength_nm = 1064");
    assert!(parse_scene_str(&text, FILE).is_ok());
    // An unknown kind is a syntax error from the schema.
    let e = parse("optical_depth = 1.0", r#"{ kind = "junge" }"#).unwrap_err();
    assert!(matches!(e, SceneError::Syntax { .. }) && e.to_string().contains("unknown variant"), "{e}");
}

/// A tabulated phase function read from a CSV next to the scene file, and
/// a CSV error reported with its line.
#[test]
fn tabulated_csv_next_to_the_scene() {
    let dir = tempfile::tempdir().unwrap();
    let csv = "angle_deg,f11,f12,f33\n0,10,0,10\n30,2,-0.3,1.9\n90,0.5,-0.4,0.1\n180,0.7,0,-0.7\n";
    std::fs::write(dir.path().join("haze.csv"), csv).unwrap();
    std::fs::write(dir.path().join("bad.csv"), "angle_deg,f11\n0,1\n90,oops\n180,1\n").unwrap();
    let text = scene_text("optical_depth = 1.0", r#"{ kind = "tabulated", file = "haze.csv" }"#);
    let path = dir.path().join("scene.toml");
    std::fs::write(&path, &text).unwrap();
    let s = load_scene_file(&path).unwrap();
    let PhaseSpec::Tabulated(t) = &s.clouds[0].phase else { panic!() };
    assert_eq!(t.angles_deg, vec![0.0, 30.0, 90.0, 180.0]);
    let p = build(&s.clouds[0].phase);
    let m = p.matrix(0.0);
    assert!((m.f12 / m.f11 + 0.8).abs() < 1e-12 && (m.f22 / m.f11 - 1.0).abs() < 1e-12);
    std::fs::write(&path, text.replace("haze.csv", "bad.csv")).unwrap();
    let e = load_scene_file(&path).unwrap_err();
    assert_eq!(e.field(), Some("cloud[0].phase.file"));
    assert!(e.to_string().contains("bad.csv: line 3: `oops` is not a number"), "{e}");
}

fn undique(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_undique")).args(args).output().expect("run undique");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn undique_mie_prints_the_promised_json() {
    let (code, out, err) = undique(&[
        "mie",
        "--wavelength-nm",
        "532",
        "--radius-um",
        "5",
        "--index",
        "1.334+1.5e-9i",
        "--angles-deg",
        "0,90,180",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    for key in [
        "qext",
        "qsca",
        "qback",
        "g",
        "ssa",
        "angles_deg",
        "p11",
        "p12_over_p11",
        "p33_over_p11",
        "p34_over_p11",
        "c_ext_m2",
    ] {
        assert!(v.get(key).is_some(), "missing {key}: {out}");
    }
    // The same sphere through the library.
    let x = 2.0 * std::f64::consts::PI * 5.0 / 0.532;
    let q = mie::efficiencies(x, num_complex::Complex::new(1.334, 1.5e-9)).unwrap();
    assert!((v["qext"].as_f64().unwrap() - q.q_ext).abs() < 1e-12);
    // p11 normalized over 4π: its forward value is large, its ratios bounded.
    let p11: Vec<f64> = serde_json::from_value(v["p11"].clone()).unwrap();
    assert_eq!(p11.len(), 3);
    assert!(p11[0] > 10.0 && v["p12_over_p11"][1].as_f64().unwrap() < 0.0);
    assert_eq!(v["p33_over_p11"][2].as_f64().unwrap(), -1.0);
    eprintln!("undique mie: Qext {} Qsca {} Qback {} g {}", v["qext"], v["qsca"], v["qback"], v["g"]);

    // A size distribution prints cross sections per particle too.
    let (code, out, err) = undique(&[
        "mie",
        "--wavelength-nm",
        "1064",
        "--distribution",
        "lognormal",
        "--median-radius-um",
        "0.5",
        "--sigma",
        "1.6",
        "--index",
        "1.45+0.001i",
        "--angles-deg",
        "0,180",
        "--number-density-per-m3",
        "1e9",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let c_ext = v["c_ext_m2"].as_f64().unwrap();
    assert!(c_ext > 0.0 && (v["extinction_per_m"].as_f64().unwrap() - 1e9 * c_ext).abs() < 1e-9 * 1e9 * c_ext);
    assert!(v["effective_radius_um"].as_f64().unwrap() > 0.5);

    // Bad input: exit code 2 and a message.
    for bad in [
        vec!["mie", "--wavelength-nm", "532", "--radius-um", "5", "--index", "1.5-0.1i"],
        vec!["mie", "--wavelength-nm", "-1", "--radius-um", "5", "--index", "1.5"],
        vec!["mie", "--wavelength-nm", "532", "--index", "1.5"],
        vec!["mie", "--wavelength-nm", "532", "--radius-um", "5", "--index", "1.5", "--angles-deg", "200"],
        vec!["mie", "--wavelength-nm", "532", "--radius-um", "5", "--index", "water", "--sigma", "2"],
        vec!["mie", "--wavelength-nm", "532", "--radius-um", "1e9", "--index", "1.5"],
    ] {
        let (code, _, err) = undique(&bad);
        assert_eq!(code, 2, "{bad:?}: {err}");
        assert!(err.starts_with("error: "), "{err}");
    }
}

#[test]
fn undique_phase_prints_the_table_and_properties_of_a_cloud() {
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/fog_mie.toml");
    let s = scene.to_str().unwrap();
    let (code, out, err) = undique(&["phase", s, "--cloud", "0", "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let table = &v["table"];
    let n = table["angles_deg"].as_array().unwrap().len();
    assert!(
        n > 1000 && table["f11"].as_array().unwrap().len() == n && table["cumulative"][n - 1].as_f64().unwrap() == 1.0
    );
    let part = &v["particles"];
    assert!((part["number_density_per_m3"].as_f64().unwrap() / 1.6e9 - 1.0).abs() < 1e-9, "{part}");
    assert!(v["lidar_ratio_sr"].as_f64().unwrap() > 1.0 && v["g"].as_f64().unwrap() > 0.8);
    let (code, _, err) = undique(&["phase", s, "--cloud", "3"]);
    assert_eq!(code, 2);
    assert!(err.contains("does not exist"), "{err}");
    let (code, _, err) = undique(&["phase", "no/such/scene.toml"]);
    assert_eq!(code, 2, "{err}");
    let ocean = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/ocean_ff.toml");
    let (code, out, err) = undique(&["phase", ocean.to_str().unwrap(), "--cloud", "1", "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!((v["backscatter_fraction"].as_f64().unwrap() - 0.0183).abs() < 1e-9, "{}", v["backscatter_fraction"]);
}
