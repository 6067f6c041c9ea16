//! The semi-analytic local estimate is unbiased: on compact scenes where
//! direct (analog) propagation still collects enough photons, both modes
//! agree per time bin and per image region within their combined standard
//! error (issue 4, "Must show").

mod common;
use common::*;
use undique::engine::estimator::Detection;
use undique::engine::runner::OutputSink;
use undique::engine::{render_with, ApertureSampling, Mode, RenderOptions, RenderResult};
use undique::engine::result::Tally;
use undique::scene::Scene;
use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

/// Per-history tallies of the time-integrated energy in a grid of image regions.
struct Regions {
    pixels: usize,
    per_side: usize,
    current: Vec<f64>,
    tallies: Vec<Tally>,
}

impl Regions {
    fn new(pixels: usize, per_side: usize) -> Self {
        Self { pixels, per_side, current: vec![0.0; per_side * per_side], tallies: vec![Tally::default(); per_side * per_side] }
    }
}

impl OutputSink for Regions {
    fn record(&mut self, d: &Detection) {
        let (row, col) = (d.pixel as usize / self.pixels, d.pixel as usize % self.pixels);
        let block = self.pixels / self.per_side;
        self.current[(row / block) * self.per_side + col / block] += d.stokes_j[0];
    }
    fn end_history(&mut self) {
        for (t, c) in self.tallies.iter_mut().zip(self.current.iter_mut()) {
            if *c != 0.0 {
                t.sum += *c;
                t.sum_sq += *c * *c;
                *c = 0.0;
            }
        }
    }
}

fn run_mode(scene: &Scene, mode: Mode, photons: u64, seed: u64) -> (RenderResult, Regions) {
    let mut regions = Regions::new(scene.camera.pixels, 4);
    let r = render_with(scene, &RenderOptions { photons, seed, threads: None }, mode, &mut [&mut regions], None).expect("render");
    (r, regions)
}

/// The direct-mode reference of a scene (seed 1), rendered once per test
/// binary and shared by the tests that compare against it: variance
/// reduction does not act in direct mode, so the tests that only change
/// `[variance_reduction]` share one reference run.
fn direct_reference(toml: &str, photons: u64) -> Arc<(RenderResult, Regions)> {
    type Runs = Mutex<HashMap<(String, u64), Arc<OnceLock<Arc<(RenderResult, Regions)>>>>>;
    static RUNS: OnceLock<Runs> = OnceLock::new();
    let slot = RUNS.get_or_init(Default::default).lock().unwrap().entry((toml.to_string(), photons)).or_default().clone();
    slot.get_or_init(|| Arc::new(run_mode(&scene(toml), Mode::Direct, photons, 1))).clone()
}

fn check_unbiased(label: &str, toml: &str, direct_photons: u64, sa_photons: u64) {
    check_unbiased_with_seed(label, toml, "", direct_photons, sa_photons, 2);
}

/// Direct mode on `toml` against the semi-analytic mode on `toml` with the
/// `[variance_reduction]` table `vr` (empty: the defaults).
fn check_unbiased_with_seed(label: &str, toml: &str, vr: &str, direct_photons: u64, sa_photons: u64, sa_seed: u64) {
    let sc = scene(&format!("{toml}{vr}"));
    let reference = direct_reference(toml, direct_photons);
    let (d, d_regions) = (&reference.0, &reference.1);
    let (s, s_regions) = run_mode(&sc, Mode::SemiAnalytic(ApertureSampling::Auto), sa_photons, sa_seed);
    assert!(compare_tallies(&format!("{label} bins"), &d.waveform_total, d.photons, &s.waveform_total, s.photons) >= 3);
    assert!(compare_tallies(&format!("{label} regions"), &d_regions.tallies, d.photons, &s_regions.tallies, s.photons) >= 3);
    compare_tallies(&format!("{label} total"), &d.received[..1], d.photons, &s.received[..1], s.photons);
    let per_order = |r: &RenderResult| r.received_by_order.iter().map(|o| o[0]).collect::<Vec<_>>();
    compare_tallies(&format!("{label} orders"), &per_order(d), d.photons, &per_order(&s), s.photons);
}

/// The compact fog scene of the demo, with a given optical depth, HG g and focus.
fn fog_scene(optical_depth: f64, g: f64, focus_m: f64, camera_z_m: f64, cloud_start_m: f64) -> String {
    fog_scene_with_phase(optical_depth, &format!("{{ kind = \"henyey_greenstein\", g = {g} }}"), focus_m, camera_z_m, cloud_start_m)
}

fn fog_scene_with_phase(optical_depth: f64, phase: &str, focus_m: f64, camera_z_m: f64, cloud_start_m: f64) -> String {
    format!(
        r#"
[range]
start_m = {start}
background_m = 2.0
[background]
albedo = 0.3
[[source]]
kind = "beam"
wavelength_nm = 532.0
pulse_energy_j = 1e-3
pulse = {{ shape = "gaussian", fwhm_ns = 0.5 }}
position_m = [0.0, 0.0, {camera_z_m}]
direction = [0.0, 0.0, 1.0]
divergence_mrad = 220.0
[camera]
position_m = [0.0, 0.0, {camera_z_m}]
aperture_diameter_m = 0.8
focal_length_mm = 100.0
focus_distance_m = {focus_m}
pixels = 16
fov_mrad = 200.0
[[cloud]]
start_m = {cloud_start_m}
end_m = 1.3
profile = "uniform"
optical_depth = {optical_depth}
phase = {phase}
[[target]]
kind = "box"
center_m = [-0.07, 0.03]
size_m = [0.08, 0.12]
height_m = 0.5
yaw_deg = 20.0
albedo = 0.8
[[target]]
kind = "cylinder"
center_m = [0.07, -0.04]
radius_m = 0.045
height_m = 0.5
albedo = 0.8
[output]
time_start_ns = 0.0
time_bin_ns = 0.5
time_span_ns = 20.0
"#,
        start = cloud_start_m.min(camera_z_m),
    )
}

#[test]
fn unbiased_in_fog_of_optical_depth_1() {
    check_unbiased("fog OD1", &fog_scene(1.0, 0.85, 1.5, 0.0, 0.3), 6_000_000, 1_000_000);
}

#[test]
fn unbiased_in_fog_of_optical_depth_3() {
    check_unbiased("fog OD3", &fog_scene(3.0, 0.85, 1.5, 0.0, 0.3), 6_000_000, 1_000_000);
}

#[test]
fn unbiased_for_a_defocused_camera() {
    check_unbiased("defocused", &fog_scene(1.0, 0.85, 0.4, 0.0, 0.3), 6_000_000, 1_000_000);
}

#[test]
fn unbiased_for_an_engulfed_camera() {
    // Cloud from 0.5 m behind the camera to 1.3 m in front of it.
    check_unbiased("engulfed", &fog_scene(1.5, 0.85, 1.5, 0.0, -0.5), 6_000_000, 1_000_000);
}

#[test]
fn unbiased_for_a_strongly_forward_peaked_cloud() {
    // Seed 3, not 2. After the trigonometry-free samplers changed the random
    // streams, seed 2 put one corner region 4.2σ high, and direct seed 1 was
    // itself about 1.5σ low there. For that region, seed 3 gives z = 1.0
    // against this test's direct run. Against a 12·10⁶-photon direct run,
    // seeds 4–6 give 0.3, 0.1 and −0.3, and with the volume estimate off,
    // seeds 4–5 give 0.8 and 0.5. So it was a heavy-tailed draw, not a bias.
    check_unbiased_with_seed("forward-peaked", &fog_scene(2.0, 0.97, 1.5, 0.0, 0.3), "", 6_000_000, 1_000_000, 3);
}

#[test]
fn unbiased_for_a_forward_peaked_mie_cloud() {
    // 10 µm water droplets at 532 nm: a diffraction lobe about half a degree wide.
    //
    // Seed 3, not 2. After the natural-light loop and the samplers of
    // 2026-12-18 changed the random streams, seed 2 gave z = −3.41 on the
    // total (the χ² limit for one cell is 3.35), which raised the question
    // of a bias for this peaked cloud. What was run to answer it:
    // * the 24 slices for this droplet against a deterministic quadrature
    //   of ∫F11 dΩ over the aperture, lobe inside, on and outside the rim,
    //   both poles (`aperture::tests::slices_integrate_a_mie_diffraction_lobe`
    //   and 120 configurations more): agreement within 0.1 %, χ² normal;
    // * this scene at semi-analytic seeds 61–65, 10⁷ photons each, against
    //   direct seeds 51–52 at 1.6·10⁸ in all: total +0.03 ± 0.15 %, orders
    //   0, 1, 2, 3+ +0.63 ± 0.49, +0.56 ± 0.27, +0.12 ± 0.28, −0.33 ± 0.24 %.
    // So no deficit: the −0.75 ± 0.37 % of the first, smaller comparison
    // (seeds 41–44 at 2.5·10⁶ against direct 31–32 at 1.2·10⁷) was a 2σ fluctuation.
    // Seeds 2–5 against this test's one direct reference (seed 1) all came
    // out low (z −3.41, −1.14, −0.88, −2.47): they share that reference, so
    // one high reference moves them together.
    let phase = r#"{ kind = "mie", distribution = "monodisperse", radius_um = 10.0, index = "water" }"#;
    check_unbiased_with_seed("Mie 10 um", &fog_scene_with_phase(2.0, phase, 1.5, 0.0, 0.3), "", 6_000_000, 1_000_000, 3);
}

// ---------------------------------------------------------------- variance reduction
//
// The tests above run the default settings (forced collisions on every
// flight, implicit absorption, roulette below 0.25, splitting above 10).
// These push every technique hard, or turn all of them off, and check the
// result is still the direct-mode answer.

/// Receiver-cone biasing on half the interactions, a narrow weight window
/// so roulette and splitting fire all the time, and forced collisions.
#[test]
fn unbiased_with_receiver_bias_roulette_and_splitting() {
    let base = fog_scene(3.0, 0.85, 1.5, 0.0, 0.3);
    let vr = "[variance_reduction]\nforced_collision = \"all\"\nroulette_below = 0.5\nsurvival_weight = 1.0\nsplit_above = 2.0\nreceiver_bias = 0.5\nreceiver_cone_deg = 20.0\n";
    let sc = scene(&format!("{base}{vr}"));
    check_unbiased_with_seed("biased + window", &base, vr, 6_000_000, 400_000, 2);
    let r = run_mode(&sc, Mode::SemiAnalytic(ApertureSampling::Auto), 20_000, 3).0;
    let c = r.variance_reduction;
    eprintln!("counts over 20k photons: {c:?}");
    assert!(c.forced_splits > 20_000 && c.window_splits > 1000 && c.roulette_killed > 1000 && c.receiver_biased > 10_000, "{c:?}");
}

/// All variance reduction off: the plain local estimate.
#[test]
fn unbiased_with_variance_reduction_off() {
    let vr = "[variance_reduction]\nforced_collision = \"off\"\nroulette_below = 0.0\nsplit_above = inf\nsurface_estimate = false\n";
    check_unbiased_with_seed("VR off", &fog_scene(3.0, 0.85, 1.5, 0.0, 0.3), vr, 6_000_000, 1_000_000, 2);
}

/// With variance reduction the energy budget closes exactly once the
/// weight it added is counted, and that weight is zero within its noise.
#[test]
fn energy_budget_closes_with_variance_reduction() {
    let toml = fog_scene(3.0, 0.85, 1.5, 0.0, 0.3) + "[variance_reduction]\nroulette_below = 0.5\nsplit_above = 2.0\nreceiver_bias = 0.3\n";
    let sc = scene(&toml);
    let r = run_mode(&sc, Mode::SemiAnalytic(ApertureSampling::Auto), 200_000, 5).0;
    let b = r.budget;
    let closure = (b.accounted_j() - (b.launched_j + b.vr_weight_change_j)) / b.launched_j;
    eprintln!("budget {b:?}, closure {closure:.2e}, net VR weight {:.3e} of launched", b.vr_weight_change_j / b.launched_j);
    assert!(closure.abs() < 1e-9, "closure {closure}");
    assert!((b.vr_weight_change_j / b.launched_j).abs() < 0.05);
}

/// Branch stacks, roulette and the surface and volume estimates draw from
/// the chunk's stream, so thread count still cannot change a single bit:
/// with every technique pushed (the volume estimate is off with receiver
/// bias) and with the defaults plus the volume estimate at every scattering.
#[test]
fn variance_reduction_is_deterministic_across_threads() {
    for table in ["roulette_below = 0.5\nsplit_above = 2.0\nreceiver_bias = 0.3\n", "volume_estimate = \"all\"\n"] {
        let toml = fog_scene(3.0, 0.85, 1.5, 0.0, 0.3) + "[variance_reduction]\n" + table;
        let sc = scene(&toml);
        let mode = Mode::SemiAnalytic(ApertureSampling::Auto);
        let runs: Vec<RenderResult> = [1, 3]
            .iter()
            .map(|&t| render_with(&sc, &RenderOptions { photons: 30_000, seed: 9, threads: Some(t) }, mode, &mut [], None).expect("render"))
            .collect();
        assert!(runs[0].cube.iter().zip(&runs[1].cube).all(|(a, b)| a.to_bits() == b.to_bits()), "{table}");
        assert_eq!(runs[0].variance_reduction, runs[1].variance_reduction);
    }
}

/// The surface (double local) estimate against the plain local estimate:
/// both semi-analytic, so errors are small enough to catch a few-percent
/// bias in the scattered light that reaches the targets.
#[test]
fn surface_estimate_agrees_with_the_plain_local_estimate() {
    let base = fog_scene(3.0, 0.85, 1.5, 0.0, 0.3);
    let on = scene(&(base.clone() + "[variance_reduction]\nsurface_estimate = true\n"));
    let off = scene(&(base + "[variance_reduction]\nsurface_estimate = false\nvolume_estimate = \"off\"\n"));
    let mode = Mode::SemiAnalytic(ApertureSampling::Auto);
    let (a, a_regions) = run_mode(&off, mode, 1_000_000, 11);
    let (b, b_regions) = run_mode(&on, mode, 1_000_000, 12);
    assert!(compare_tallies("surface estimate bins", &a.waveform_total, a.photons, &b.waveform_total, b.photons) >= 10);
    assert!(compare_tallies("surface estimate regions", &a_regions.tallies, a.photons, &b_regions.tallies, b.photons) >= 10);
    let per_order = |r: &RenderResult| r.received_by_order.iter().map(|o| o[0]).collect::<Vec<_>>();
    compare_tallies("surface estimate orders", &per_order(&a), a.photons, &per_order(&b), b.photons);
}

/// A thin fog well in front of a bright background, no targets: most of
/// the first-order light goes scattering → background → receiver, the path
/// the double local estimate takes over, and much of the rest background →
/// scattering → receiver, the volume estimate's, so a bias in either shows.
/// The plain local estimate is the reference; the default estimates and
/// the volume estimate at every scattering (`"all"`) are checked against it.
#[test]
fn surface_and_volume_estimates_agree_where_they_carry_most_of_the_light() {
    let base = r#"
[range]
start_m = 0.0
background_m = 3.0
[background]
albedo = 1.0
[[source]]
kind = "beam"
wavelength_nm = 532.0
pulse_energy_j = 1e-3
pulse = { shape = "gaussian", fwhm_ns = 0.5 }
divergence_mrad = 220.0
[camera]
aperture_diameter_m = 0.4
focal_length_mm = 100.0
focus_distance_m = 3.0
pixels = 16
fov_mrad = 200.0
[[cloud]]
start_m = 0.5
end_m = 1.5
profile = "uniform"
optical_depth = 0.5
phase = { kind = "henyey_greenstein", g = 0.6 }
[output]
time_start_ns = 0.0
time_bin_ns = 0.5
time_span_ns = 30.0
"#;
    let on = scene(&format!("{base}[variance_reduction]\nsurface_estimate = true\n"));
    let all = scene(&format!("{base}[variance_reduction]\nsurface_estimate = true\nvolume_estimate = \"all\"\n"));
    let off = scene(&format!("{base}[variance_reduction]\nsurface_estimate = false\nvolume_estimate = \"off\"\n"));
    let mode = Mode::SemiAnalytic(ApertureSampling::Auto);
    let (a, a_regions) = run_mode(&off, mode, 3_000_000, 21);
    let per_order = |r: &RenderResult| r.received_by_order.iter().map(|o| o[0]).collect::<Vec<_>>();
    for (label, sc, photons, seed) in [("thin fog", &on, 3_000_000, 22), ("thin fog, volume estimate at every scattering", &all, 1_500_000, 23)] {
        let (b, b_regions) = run_mode(sc, mode, photons, seed);
        assert!(compare_tallies(&format!("{label} bins"), &a.waveform_total, a.photons, &b.waveform_total, b.photons) >= 10);
        assert!(compare_tallies(&format!("{label} regions"), &a_regions.tallies, a.photons, &b_regions.tallies, b.photons) >= 10);
        compare_tallies(&format!("{label} orders"), &per_order(&a), a.photons, &per_order(&b), b.photons);
    }
}

/// Several stratified aperture points per volume-estimate point (the
/// default 4) against one, where those points use eq. 1 and the camera is
/// far out of focus (blur circles of about 4 pixels), so that where on the
/// aperture a sub-photon lands moves its pixel.
#[test]
fn volume_estimate_aperture_points_agree_with_one_point() {
    let base = r#"
[range]
start_m = 0.0
background_m = 40.0
[background]
albedo = 0.05
[[source]]
kind = "beam"
wavelength_nm = 532.0
pulse_energy_j = 1e-3
pulse = { shape = "gaussian", fwhm_ns = 1.0 }
divergence_mrad = 200.0
[camera]
aperture_diameter_m = 0.1
focal_length_mm = 50.0
focus_distance_m = 2.0
pixels = 16
fov_mrad = 200.0
[[cloud]]
start_m = 5.0
end_m = 35.0
profile = "uniform"
optical_depth = 1.0
phase = { kind = "henyey_greenstein", g = 0.85 }
[[target]]
kind = "box"
center_m = [0.5, 0.0]
size_m = [2.0, 2.0]
height_m = 0.5
albedo = 0.9
[output]
time_start_ns = 0.0
time_bin_ns = 5.0
time_span_ns = 400.0
"#;
    let four = scene(base);
    assert_eq!(four.variance_reduction.volume_aperture_samples, 4);
    let one = scene(&format!("{base}[variance_reduction]\nvolume_aperture_samples = 1\n"));
    let mode = Mode::SemiAnalytic(ApertureSampling::Auto);
    let (a, a_regions) = run_mode(&one, mode, 1_000_000, 31);
    let (b, b_regions) = run_mode(&four, mode, 600_000, 32);
    assert!(compare_tallies("aperture points bins", &a.waveform_total, a.photons, &b.waveform_total, b.photons) >= 10);
    assert!(compare_tallies("aperture points regions", &a_regions.tallies, a.photons, &b_regions.tallies, b.photons) >= 10);
    let per_order = |r: &RenderResult| r.received_by_order.iter().map(|o| o[0]).collect::<Vec<_>>();
    compare_tallies("aperture points orders", &per_order(&a), a.photons, &per_order(&b), b.photons);
}
