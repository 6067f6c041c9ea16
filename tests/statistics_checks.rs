//! The statistical checks of a run (summary.json `statistics`, a warning on
//! stderr): fog starting 0.3 m in front of a 0.6 m aperture (optical depth
//! 2, HG g = 0.9) at 1.5·10⁵ photons, where the error bars are known to be
//! overconfident (its fog bins sat 25–35 % below direct mode with 3–4 %
//! errors), raises the warning for every seed tried; a converged run (the
//! default scene's fog at optical depth 0.3, 2·10⁵ photons) raises none.
//!
//! At optical depth 0.5 the converged case is not one: its second-order
//! tally (7 % of the light) has a high-score tail slope of 3.0 ± 0.2 over
//! seeds 1–6, at the check's limit of 3, with the engine of 2026-12-18 before
//! and after the natural-light loop alike (2.85–3.38 and 2.91–3.28). At 0.3
//! that tally carries 3 % and is not checked, and every checked tally has a
//! slope above 4.5.

use std::path::Path;
use std::process::Command;

const NEAR_LENS: &str = r#"
name = "fog at the lens"
[range]
background_m = 3.0
[background]
albedo = 0.3
[[source]]
kind = "beam"
wavelength_nm = 532.0
pulse_energy_j = 1e-3
divergence_mrad = 200.0
[camera]
aperture_diameter_m = 0.6
focal_length_mm = 100.0
focus_distance_m = 2.0
pixels = 32
fov_mrad = 200.0
[[cloud]]
start_m = 0.3
end_m = 1.3
optical_depth = 2.0
phase = { kind = "henyey_greenstein", g = 0.9 }
[output]
time_bin_ns = 0.2
time_span_ns = 25.0
"#;

fn render(dir: &Path, scene: &str, photons: &str, seed: &str) -> (String, serde_json::Value) {
    let out = Command::new(env!("CARGO_BIN_EXE_undique"))
        .current_dir(dir)
        .args(["render", scene, "-n", photons, "--seed", seed, "-t", "2", "-o", "out"])
        .output()
        .expect("run undique");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{stderr}");
    let summary: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("out/summary.json")).unwrap()).unwrap();
    (stderr, summary["statistics"].clone())
}

fn failed(stats: &serde_json::Value) -> Vec<String> {
    stats["tallies"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|t| t["failed"].as_array().unwrap().iter().map(move |f| format!("{}: {}", t["tally"], f.as_str().unwrap())))
        .collect()
}

#[test]
fn fog_at_the_lens_raises_the_warning_and_a_converged_run_does_not() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("near.toml"), NEAR_LENS).unwrap();
    for seed in ["1", "2"] {
        let (stderr, stats) = render(d, "near.toml", "1.5e5", seed);
        let f = failed(&stats);
        assert!(stderr.contains("statistical check(s) failed"), "seed {seed}: no warning:\n{stderr}");
        // The heavy tail of the local estimate near the lens is what it finds.
        assert!(f.iter().any(|x| x.contains("tail slope") || x.contains("variance of the variance")), "seed {seed}: {f:?}");
        assert_eq!(stats["batches"], 20);
        eprintln!("fog at the lens, seed {seed}: {} checks failed, e.g. {}", f.len(), f[0]);
    }
    let thin = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/default.toml"))
        .unwrap()
        .replace("optical_depth = 1.0", "optical_depth = 0.3");
    std::fs::write(d.join("thin.toml"), thin).unwrap();
    for seed in ["1", "2"] {
        let (stderr, stats) = render(d, "thin.toml", "2e5", seed);
        assert!(!stderr.contains("warning"), "seed {seed}: a converged run warned:\n{stderr}");
        assert!(failed(&stats).is_empty());
        // The batches and the histories agree on the error (stratified
        // emission makes the history error an upper bound).
        let received = &stats["tallies"][0];
        let ratio = received["batch_relative_error"].as_f64().unwrap() / received["relative_error"].as_f64().unwrap();
        assert!((0.4..1.5).contains(&ratio), "seed {seed}: batch / history error {ratio}");
        assert!(received["vov"].as_f64().unwrap() < 0.01, "{received}");
    }
}
