//! Hand-made scenes and render results for tests and the sensor benchmark:
//! a cube with known content, without running the Monte Carlo engine.

use crate::engine::result::{EnergyBudget, RenderResult, Tally, ORDER_CLASSES};
use crate::scene::*;
use glam::DVec3;

/// A minimal valid scene: `pixels × pixels` camera, one 532 nm Gaussian
/// beam (pulse centre at `pulse_delay_s`), the given binning, in air.
pub fn scene(pixels: usize, time_bins: TimeBinning, pulse_delay_s: f64) -> Scene {
    let mut scene = Scene {
        name: format!("synthetic {pixels}x{pixels}"),
        medium: Medium { name: "air".into(), refractive_index: 1.0 },
        sources: vec![Source {
            wavelength_m: 532e-9,
            energy_j: 1e-3,
            emitter: Emitter::Beam {
                position: DVec3::ZERO,
                direction: DVec3::Z,
                diameter_m: 0.0,
                divergence_rad: 0.1,
                profile: BeamProfile::TopHat,
            },
            pulse: PulseShape::Gaussian { fwhm_s: 0.5e-9 },
            delay_s: pulse_delay_s,
            stokes: [1.0, 1.0, 0.0, 0.0],
            polarization_axis: DVec3::X,
        }],
        camera: Camera {
            position: DVec3::ZERO,
            forward: DVec3::Z,
            up: DVec3::Y,
            right: DVec3::Y.cross(DVec3::Z),
            aperture_diameter_m: 0.05,
            focal_length_m: 0.1,
            focus_distance_m: f64::INFINITY,
            pixels,
            pixel_pitch_m: 20e-6,
            analyzer: Analyzer::default(),
            gate: Gate { delay_s: time_bins.start_s, width_s: time_bins.bin_width_s * time_bins.bins as f64 },
        },
        clouds: Vec::new(),
        targets: Vec::new(),
        background: Background { z_m: 50.0, surface: Surface { albedo: 0.3, brdf: Brdf::Lambertian } },
        time_bins,
        variance_reduction: Default::default(),
        hash: String::new(),
    };
    scene.hash = scene.compute_hash();
    scene
}

/// A render result around `cube` (`[bin][row][col][stokes]`, J) with
/// consistent totals and no Monte Carlo statistics.
pub fn result(scene: &Scene, cube: Vec<f64>) -> RenderResult {
    let tb = scene.time_bins;
    let n = scene.camera.pixels;
    assert_eq!(cube.len(), tb.bins * n * n * 4, "cube size");
    let plane = n * n * 4;
    let waveform_total: Vec<Tally> = (0..tb.bins)
        .map(|b| Tally { sum: cube[b * plane..(b + 1) * plane].iter().step_by(4).sum(), sum_sq: 0.0 })
        .collect();
    let mut waveform = vec![vec![Tally::default(); tb.bins]; ORDER_CLASSES];
    waveform[0] = waveform_total.clone();
    let mut received = [Tally::default(); 4];
    for (i, v) in cube.iter().enumerate() {
        received[i % 4].sum += v;
    }
    let mut received_by_order = [[Tally::default(); 4]; ORDER_CLASSES];
    received_by_order[0] = received;
    RenderResult {
        scene_name: scene.name.clone(),
        scene_hash: scene.hash.clone(),
        seed: 0,
        photons: 1,
        interactions: 0,
        scatterings: 0,
        mode: "synthetic".into(),
        wall_s: 0.0,
        threads: 1,
        time_bins: tb,
        width: n,
        height: n,
        pixel_pitch_m: scene.camera.pixel_pitch_m,
        cube,
        waveform,
        waveform_total,
        received,
        received_by_order,
        budget: EnergyBudget { launched_j: received[0].sum, captured_j: received[0].sum, ..Default::default() },
        statistics: None,
        refractive_index: scene.medium.refractive_index,
        variance_reduction: Default::default(),
    }
}

/// A flash-ladar-like cube: per pixel, an exponentially decaying
/// backscatter from bin 0 plus a Gaussian target return whose bin depends
/// on the pixel, partially linearly polarized; `peak_j` sets the scale
/// (energy of the brightest bin of a return). Deterministic, no RNG.
pub fn ladar_cube(pixels: usize, bins: usize, peak_j: f64) -> Vec<f64> {
    let mut cube = vec![0.0; bins * pixels * pixels * 4];
    for row in 0..pixels {
        for col in 0..pixels {
            let centre = bins as f64 * (0.3 + 0.4 * ((row * 7 + col * 3) % 97) as f64 / 97.0);
            let sigma = 1.5;
            let dolp = 0.2 + 0.6 * (col as f64 / pixels as f64);
            let angle = row as f64 / pixels as f64 * std::f64::consts::PI;
            for b in 0..bins {
                let x = b as f64 + 0.5;
                let target = (-0.5 * ((x - centre) / sigma).powi(2)).exp();
                let back = 0.3 * (-x / (0.1 * bins as f64)).exp();
                let i = peak_j * (target + back);
                let k = ((b * pixels + row) * pixels + col) * 4;
                cube[k] = i;
                cube[k + 1] = i * dolp * (2.0 * angle).cos();
                cube[k + 2] = i * dolp * (2.0 * angle).sin();
                cube[k + 3] = 0.05 * i;
            }
        }
    }
    cube
}
