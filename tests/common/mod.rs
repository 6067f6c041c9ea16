//! Shared helpers for the physics validation tests.
#![allow(dead_code)]

pub mod cli;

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
