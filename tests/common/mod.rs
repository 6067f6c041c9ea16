//! Shared helpers for the physics validation tests.
#![allow(dead_code)]

pub mod cli;

use undique::engine::result::Tally;
use undique::engine::{render, RenderOptions, RenderResult};
use undique::scene::{parse_scene_str, Scene};

pub fn scene(toml: &str) -> Scene {
    match parse_scene_str(toml, "test.toml") {
        Ok(s) => s,
        Err(e) => panic!("test scene does not parse: {e}"),
    }
}

pub fn run(scene: &Scene, photons: u64, seed: u64) -> RenderResult {
    render(scene, &RenderOptions { photons, seed, threads: None }, None).expect("render")
}

pub fn run_threads(scene: &Scene, photons: u64, seed: u64, threads: usize) -> RenderResult {
    render(scene, &RenderOptions { photons, seed, threads: Some(threads) }, None).expect("render")
}

/// |x − expected| ≤ k·σ, with a readable failure.
#[track_caller]
pub fn assert_within(label: &str, x: f64, expected: f64, sigma: f64, k: f64) {
    let dev = (x - expected).abs();
    assert!(
        dev <= k * sigma,
        "{label}: got {x:.6e}, expected {expected:.6e}, |diff| = {dev:.3e} = {:.2} sigma (sigma {sigma:.3e}, allowed {k})",
        dev / sigma
    );
    eprintln!("{label}: got {x:.6e}, expected {expected:.6e}, {:.2} sigma", dev / sigma);
}

/// Binomial standard error of a fraction `p` estimated from `n` trials.
pub fn binomial_sigma(p: f64, n: u64) -> f64 {
    (p * (1.0 - p) / n as f64).sqrt()
}

/// Effective number of independent events behind an estimate, (mean/σ)².
pub fn effective_events(t: &Tally, n: u64) -> f64 {
    let se = t.stderr(n);
    if se > 0.0 { (t.sum / se).powi(2) } else { 0.0 }
}

/// Compares two independent estimates (sums over `n_direct` and `n_sa`
/// histories; "direct" and "semi-analytic" in the messages) cell by cell. Cells where either estimate rests
/// on fewer than 30 effective events are skipped: there the standard error
/// is itself too uncertain for a normal tolerance (rare large local-estimate
/// contributions near the receiver make that more common than in direct mode).
pub fn compare_tallies(label: &str, direct: &[Tally], n_direct: u64, sa: &[Tally], n_sa: u64) -> usize {
    let mut checked = 0;
    let mut chi2 = 0.0;
    for (i, (d, s)) in direct.iter().zip(sa).enumerate() {
        if effective_events(d, n_direct) < 30.0 || effective_events(s, n_sa) < 30.0 {
            continue;
        }
        let sigma = (d.stderr(n_direct).powi(2) + s.stderr(n_sa).powi(2)).sqrt();
        let z = (s.sum - d.sum) / sigma;
        chi2 += z * z;
        checked += 1;
        assert!(z.abs() < 4.0, "{label} cell {i}: {:.4e} (second) against {:.4e} (first), {z:.2} sigma", s.sum, d.sum);
    }
    eprintln!("{label}: {checked} cells, chi2/dof = {:.2}", chi2 / checked.max(1) as f64);
    // χ² over all cells below its 0.1 % quantile (Wilson–Hilferty).
    let k = checked as f64;
    let limit = k * (1.0 - 2.0 / (9.0 * k) + 3.09 * (2.0 / (9.0 * k)).sqrt()).powi(3);
    assert!(chi2 < limit, "{label}: chi2 = {chi2:.1} over {checked} cells exceeds {limit:.1}");
    checked
}
