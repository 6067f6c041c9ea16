//! Direct mode's loop for natural light (`engine::natural_light`) against
//! the polarized loop (`engine::transport`) on the same scene. Through
//! Henyey–Greenstein fog (F12 = 0) and Lambertian surfaces the intensity
//! does not depend on the source's polarization, so an unpolarized source
//! (which takes the natural-light loop) and a fully polarized one (which
//! takes the polarized loop) must give the same time-resolved intensity,
//! the same per-order light and the same energy budget, within their
//! standard errors.

mod common;
use common::*;
use undique::engine::RenderResult;

fn fog_and_box(stokes: &str) -> String {
    format!(
        r#"
[range]
start_m = 0.0
background_m = 3.0
[background]
albedo = 0.5
[[source]]
kind = "beam"
wavelength_nm = 532.0
pulse_energy_j = 1e-3
pulse = {{ shape = "gaussian", fwhm_ns = 0.5 }}
divergence_mrad = 150.0
{stokes}
[camera]
aperture_diameter_m = 0.4
focal_length_mm = 50.0
pixels = 16
fov_mrad = 300.0
[[cloud]]
start_m = 0.3
end_m = 2.7
profile = "linear"
optical_depth = 2.0
start_weight = 0.3
end_weight = 1.0
single_scattering_albedo = 0.9
phase = {{ kind = "henyey_greenstein", g = 0.8 }}
[[target]]
kind = "box"
center_m = [0.2, 0.0]
size_m = [0.6, 0.6]
height_m = 1.0
albedo = 0.8
[output]
time_start_ns = 0.0
time_bin_ns = 1.0
time_span_ns = 32.0
"#
    )
}

#[test]
fn natural_light_loop_agrees_with_the_polarized_loop() {
    let n = 3_000_000;
    let natural = run(&scene(&fog_and_box("")), n, 5);
    let polarized = run(&scene(&fog_and_box("stokes = [1.0, 1.0, 0.0, 0.0]")), n, 6);
    assert!(compare_tallies("time bins", &natural.waveform_total, n, &polarized.waveform_total, n) >= 10);
    let per_order = |r: &RenderResult| r.received_by_order.iter().map(|o| o[0]).collect::<Vec<_>>();
    assert!(compare_tallies("orders", &per_order(&natural), n, &per_order(&polarized), n) >= 3);
    compare_tallies("received", &natural.received[..1], n, &polarized.received[..1], n);
    // Every photon ends in one class with its whole weight: binomial.
    let classes = |r: &RenderResult| {
        let b = r.budget;
        [b.captured_j, b.absorbed_medium_j, b.absorbed_background_j, b.absorbed_targets_j, b.escaped_j, b.timed_out_j].map(|x| x / b.launched_j)
    };
    for (i, (p, q)) in classes(&natural).into_iter().zip(classes(&polarized)).enumerate() {
        let sigma = (binomial_sigma(p, n).powi(2) + binomial_sigma(q, n).powi(2)).sqrt();
        eprintln!("budget class {i}: {p:.5} against {q:.5}");
        if sigma > 0.0 {
            assert!((p - q).abs() < 4.0 * sigma, "budget class {i}: {p} against {q} ({:.1} sigma)", (p - q) / sigma);
        }
    }
    // The polarized run did carry polarization (it took the other loop).
    let q_total: f64 = polarized.cube.iter().skip(1).step_by(4).map(|x| x.abs()).sum();
    assert!(q_total > 0.0);
}
