//! The paper's Figure 5 (section 4): concentric cylinders stepped in range,
//! seen through a cloud of 10 µm water droplets at optical depth 0, 1, 3 and
//! 5 by a coaxial range-gated flash imager. Per optical depth: a gated
//! intensity frame, a range image from a gate sweep of noisy frames, and the
//! fraction of pixels whose range is right within one range step (the "3-D
//! information content" of Tremblay, Cao & Roy, Proc. SPIE 7828, 2010).
//!
//! The scene and every number of its geometry are in
//! `scenes/paper/fig5.toml`; this module only changes the cloud's optical
//! depth and the pixel count, renders, and analyses.
// Included by both the test (which never calls `Size::gallery` outside its
// ignored test) and the gallery program (which never calls `Size::test`).
#![allow(dead_code)]

use crate::figure::{process_cpu_s, Check, FigureReport, ImagePanel, LinePlot, PlotPanel, Series, Tone};
use glam::DVec3;
use std::path::PathBuf;
use std::time::Instant;
use undique::engine::{render_with, ApertureSampling, Mode, RenderOptions};
use undique::scene::{parse_scene_str, ExtinctionProfile, Primitive, Scene};
use undique::sensor::{sweep, DetectorConfig, GateSpec, PixelFormat, Sensor};

const SCENE_PATH: &str = "scenes/paper/fig5.toml";
const SCENE_TEXT: &str = include_str!("../../scenes/paper/fig5.toml");

/// One-way optical depths of the cloud, camera to target (0: no cloud).
pub const OPTICAL_DEPTHS: [f64; 4] = [0.0, 1.0, 3.0, 5.0];

/// Monte Carlo seed of the render at optical depth index i is `RENDER_SEED + i`.
const RENDER_SEED: u64 = 5_000;
/// Seed of the detector noise (the same detector at every optical depth).
const DETECTOR_SEED: u64 = 55;
/// The automatic gain puts the 99th-percentile pixel of the target gate at
/// this fraction of full scale, as a gated imager's gain control does.
const GAIN_TARGET_FULL_SCALE: f64 = 0.5;
/// Intensifier gains the gain control may use (an MCP's usual span);
/// brighter scenes get a neutral-density filter on top.
const GAIN_MIN: f64 = 1.0;
const GAIN_MAX: f64 = 1000.0;
/// Gate steps of the sweep per range step: step = width = (2Δ/v) / 2.
const GATES_PER_RANGE_STEP: f64 = 2.0;
/// Extra gates before the nearest and after the farthest surface.
const SWEEP_MARGIN_GATES: f64 = 2.0;
/// Sub-rays per pixel side used to find pixels that straddle a tier edge.
const FOOTPRINT_RAYS: usize = 4;
/// Monotonicity margin: the fractions may rise by this many standard errors
/// of their difference before the check fails.
const MONOTONE_SIGMAS: f64 = 3.0;
/// The acceptance level of the fraction at OD 0.
const OD0_MIN_FRACTION: f64 = 0.99;
/// Tolerance of the ballistic-return check, in standard errors.
const BALLISTIC_SIGMAS: f64 = 4.0;

/// Photon count and image size of a run.
#[derive(Clone, Debug)]
pub struct Size {
    pub pixels: usize,
    /// Photons per optical depth.
    pub photons: u64,
}

impl Size {
    /// For `cargo test`: 48 × 48 pixels (tiers still 5 pixels wide).
    pub fn test() -> Size {
        Size { pixels: 48, photons: 60_000 }
    }

    /// The gallery's run: the scene's 128 × 128 pixels.
    pub fn gallery() -> Size {
        Size { pixels: 128, photons: 4_000_000 }
    }
}

/// What one optical depth gave.
#[derive(Clone, Debug)]
pub struct OdResult {
    pub optical_depth: f64,
    /// Pixels counted (not straddling a surface edge) and those right within Δ.
    pub counted: usize,
    pub right: usize,
    /// Counted pixels with a valid range (right or not).
    pub valid: usize,
    pub gain: f64,
    pub neutral_density_od: f64,
    /// Photoelectrons in the target gate, median over the tier pixels.
    pub median_tier_pe: f64,
    /// Unscattered energy received (the engine's order-0 tally), J, with its
    /// standard error, and what Beer–Lambert both ways predicts from OD 0.
    pub ballistic_j: f64,
    pub ballistic_stderr_j: f64,
    pub ballistic_expected_j: f64,
    pub ballistic_expected_stderr_j: f64,
}

impl OdResult {
    pub fn fraction(&self) -> f64 {
        self.right as f64 / self.counted.max(1) as f64
    }

    /// Binomial standard error of [`Self::fraction`], with p = (k + ½)/(n + 1)
    /// so that a fraction of exactly 0 or 1 keeps a non-zero error. Pixels
    /// are treated as independent trials: the blur of the cloud correlates
    /// neighbours, so this understates the error at high OD (and makes the
    /// monotonicity check stricter, not looser).
    pub fn fraction_stderr(&self) -> f64 {
        let n = self.counted.max(1) as f64;
        let p = (self.right as f64 + 0.5) / (n + 1.0);
        (p * (1.0 - p) / n).sqrt()
    }
}

/// The truth for each pixel, from the geometry alone: the surface the chief
/// ray (lens centre through the pixel centre) meets and its distance.
struct Truth {
    range_m: Vec<f64>,
    /// False for pixels whose footprint sees more than one surface.
    counted: Vec<bool>,
    /// True where the centre ray meets a target (not the background).
    on_target: Vec<bool>,
    /// Cosine of the chief ray's angle to the range axis.
    cos_theta: Vec<f64>,
    /// Range step Δ: the smallest gap between the z levels of the surfaces.
    step_m: f64,
    nearest_m: f64,
    farthest_m: f64,
}

/// A surface a ray can meet: (primitive, top or side) or the background.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Surface {
    Top(usize),
    Side(usize),
    Background,
}

/// First surface met by the ray `o + t·d` (t > 0): cylinder tops and walls
/// and the background plane; every primitive of every target.
fn first_hit(scene: &Scene, o: DVec3, d: DVec3) -> Result<(f64, Surface), String> {
    let bg_z = scene.background.z_m;
    let mut best = ((bg_z - o.z) / d.z, Surface::Background);
    for (i, p) in scene.targets.iter().flat_map(|t| t.primitives.iter()).enumerate() {
        let Primitive::Cylinder { center_x_m, center_y_m, radius_m, height_m } = *p else {
            return Err("fig5: the truth is computed for cylinder primitives only".into());
        };
        let top_z = bg_z - height_m;
        let (cx, cy) = (center_x_m, center_y_m);
        // Top disk.
        let t = (top_z - o.z) / d.z;
        if t > 0.0 && t < best.0 {
            let q = o + d * t;
            if (q.x - cx).powi(2) + (q.y - cy).powi(2) <= radius_m * radius_m {
                best = (t, Surface::Top(i));
            }
        }
        // Wall: |(o + t d − c)_xy| = r, entering from outside, with top_z ≤ z ≤ bg_z.
        let (ox, oy) = (o.x - cx, o.y - cy);
        let a = d.x * d.x + d.y * d.y;
        let b = 2.0 * (ox * d.x + oy * d.y);
        let c = ox * ox + oy * oy - radius_m * radius_m;
        let disc = b * b - 4.0 * a * c;
        if a > 0.0 && disc >= 0.0 && c > 0.0 {
            let t = (-b - disc.sqrt()) / (2.0 * a);
            let z = o.z + d.z * t;
            if t > 0.0 && t < best.0 && (top_z..=bg_z).contains(&z) {
                best = (t, Surface::Side(i));
            }
        }
    }
    Ok(best)
}

fn truth(scene: &Scene) -> Result<Truth, String> {
    let cam = &scene.camera;
    let n = cam.pixels;
    let (pitch, s_i) = (cam.pixel_pitch_m, cam.image_distance_m());
    // The engine's upright image (src/engine/camera.rs): a point seen along
    // forward + right·x/s_i + up·y/s_i lands at image coordinates (x, y),
    // column x/pitch + n/2, row n/2 − y/pitch.
    let ray = |col: f64, row: f64| {
        let (x, y) = ((col - 0.5 * n as f64) * pitch, (0.5 * n as f64 - row) * pitch);
        (cam.forward + cam.right * (x / s_i) + cam.up * (y / s_i)).normalize()
    };
    let mut t = Truth {
        range_m: vec![f64::NAN; n * n],
        counted: vec![false; n * n],
        on_target: vec![false; n * n],
        cos_theta: vec![1.0; n * n],
        step_m: f64::INFINITY,
        nearest_m: f64::INFINITY,
        farthest_m: 0.0,
    };
    for row in 0..n {
        for col in 0..n {
            let p = row * n + col;
            let chief = ray(col as f64 + 0.5, row as f64 + 0.5);
            t.cos_theta[p] = chief.dot(DVec3::Z);
            let (dist, centre) = first_hit(scene, cam.position, chief)?;
            t.range_m[p] = dist;
            t.on_target[p] = centre != Surface::Background;
            // A pixel counts when its whole footprint (a grid of sub-rays,
            // edges included) sees the same flat face as its centre.
            let k = FOOTPRINT_RAYS;
            let mut same = matches!(centre, Surface::Top(_) | Surface::Background);
            'grid: for i in 0..=k {
                for j in 0..=k {
                    let (c, r) = (col as f64 + i as f64 / k as f64, row as f64 + j as f64 / k as f64);
                    if first_hit(scene, cam.position, ray(c, r))?.1 != centre {
                        same = false;
                        break 'grid;
                    }
                }
            }
            t.counted[p] = same;
            t.nearest_m = t.nearest_m.min(dist);
            t.farthest_m = t.farthest_m.max(dist);
        }
    }
    let mut levels: Vec<f64> = scene.targets.iter().flat_map(|t| t.primitives.iter()).map(|p| scene.background.z_m - p.height_m()).collect();
    levels.push(scene.background.z_m);
    levels.sort_by(f64::total_cmp);
    levels.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
    t.step_m = levels.windows(2).map(|w| w[1] - w[0]).fold(f64::INFINITY, f64::min);
    if !t.step_m.is_finite() {
        return Err("fig5: the scene needs targets at two or more ranges".into());
    }
    Ok(t)
}

/// `base` with the cloud at one-way optical depth `od` (0: no cloud) and
/// `pixels` pixels across the same field of view.
fn scene_at(base: &Scene, od: f64, pixels: usize) -> Result<Scene, String> {
    let mut s = base.clone();
    if s.clouds.len() != 1 {
        return Err(format!("{SCENE_PATH}: expected one cloud, found {}", s.clouds.len()));
    }
    if od == 0.0 {
        s.clouds.clear();
    } else {
        let c = &mut s.clouds[0];
        c.profile = ExtinctionProfile::uniform(od / (c.z_end_m - c.z_start_m));
    }
    s.camera.pixel_pitch_m *= base.camera.pixels as f64 / pixels as f64;
    s.camera.pixels = pixels;
    s.hash = s.compute_hash();
    Ok(s)
}

/// Range per pixel (m, NaN: no valid return) from a sweep of contiguous
/// gates of width `width_s` at `delays_s`: the frame with the most counts,
/// refined by the counts-weighted centroid of it and its two neighbours
/// (gate centres), as src/sensor/range.rs does on time bins; invalid when
/// those three frames hold less than one photoelectron's counts.
fn sweep_range(frames: &[Vec<f64>], delays_s: &[f64], width_s: f64, one_pe_counts: f64, v_m_per_s: f64, pulse_s: f64) -> Vec<f64> {
    let pixels = frames[0].len();
    (0..pixels)
        .map(|p| {
            let k = (0..frames.len()).fold(0, |b, i| if frames[i][p] > frames[b][p] { i } else { b });
            let (lo, hi) = (k.saturating_sub(1), (k + 1).min(frames.len() - 1));
            let (mut sw, mut st) = (0.0, 0.0);
            for i in lo..=hi {
                let w = frames[i][p].max(0.0);
                sw += w;
                st += w * (delays_s[i] + 0.5 * width_s);
            }
            if sw.is_nan() || sw <= 0.0 || sw < one_pe_counts {
                return f64::NAN;
            }
            0.5 * v_m_per_s * (st / sw - pulse_s)
        })
        .collect()
}

fn float_frame(s: &mut Sensor, gate: &GateSpec, frame_id: u64) -> Result<Vec<f64>, String> {
    let mut bytes = vec![0u8; s.payload_len(PixelFormat::Float32)];
    let analyzer = s.default_analyzer();
    s.render_frame(gate, &analyzer, frame_id, PixelFormat::Float32, &mut bytes).map_err(|e| e.to_string())?;
    Ok(bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64).collect())
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub fn run(size: &Size) -> Result<FigureReport, String> {
    let (wall0, cpu0) = (Instant::now(), process_cpu_s());
    if !(8..=1024).contains(&size.pixels) || size.photons == 0 {
        return Err(format!("fig5: size {size:?} out of range (8 to 1024 pixels, photons ≥ 1)"));
    }
    let base = parse_scene_str(SCENE_TEXT, SCENE_PATH).map_err(|e| e.to_string())?;
    let geometry = scene_at(&base, 0.0, size.pixels)?;
    let truth = truth(&geometry)?;
    let n = size.pixels;
    let v = geometry.medium.speed_m_per_s();
    let pulse_s = geometry.sources.first().ok_or("fig5: the scene has no source")?.delay_s;
    // The sweep: contiguous gates, half a range step's round trip each, from
    // before the nearest surface to after the farthest.
    let step_s = 2.0 * truth.step_m / v / GATES_PER_RANGE_STEP;
    let first_s = pulse_s + 2.0 * truth.nearest_m / v - SWEEP_MARGIN_GATES * step_s;
    let last_s = pulse_s + 2.0 * truth.farthest_m / v + SWEEP_MARGIN_GATES * step_s;
    let steps = ((last_s - first_s) / step_s).ceil() as u32 + 1;
    let ps = |s: f64| (s * 1e12).round() as u64;
    let gates: Vec<GateSpec> =
        sweep(ps(first_s), ps(first_s + (steps - 1) as f64 * step_s), steps, ps(step_s)).map_err(|e| e.to_string())?.collect();
    let delays_s: Vec<f64> = gates.iter().map(|g| g.delay_ps as f64 * 1e-12).collect();
    let width_s = gates[0].width_ps as f64 * 1e-12;
    let tb = geometry.time_bins;
    if first_s < tb.start_s || last_s + step_s > tb.start_s + tb.bins as f64 * tb.bin_width_s {
        return Err(format!("{SCENE_PATH}: the output window does not hold the gate sweep {first_s:e} … {last_s:e} s"));
    }
    let range_tone = Tone::Range { min_m: truth.nearest_m - truth.step_m, max_m: truth.farthest_m + truth.step_m };
    let fov_mrad = 2e3 * (0.5 * n as f64 * geometry.camera.pixel_pitch_m / geometry.camera.image_distance_m()).atan();
    let mut images = vec![ImagePanel {
        name: "fig5_truth_range".into(),
        caption: "True range of the surface each pixel's chief ray meets (geometry only); NaN: pixels straddling an edge, not counted".into(),
        width: n,
        height: n,
        values: truth.range_m.iter().zip(&truth.counted).map(|(&r, &c)| if c { r } else { f64::NAN }).collect(),
        unit: "m".into(),
        tone: range_tone,
        fov_mrad,
    }];
    let mut results: Vec<OdResult> = Vec::new();
    // Time-integrated energy per pixel without the cloud: all of it unscattered.
    let mut od0_energy_j: Vec<f64> = Vec::new();
    for (i, &od) in OPTICAL_DEPTHS.iter().enumerate() {
        let scene = scene_at(&base, od, n)?;
        let opts = RenderOptions { photons: size.photons, seed: RENDER_SEED + i as u64, threads: None };
        let result = render_with(&scene, &opts, Mode::SemiAnalytic(ApertureSampling::Auto), &mut [], None).map_err(|e| e.to_string())?;
        let ballistic = result.received_by_order[0][0];
        let (ballistic_j, ballistic_stderr_j) = (ballistic.sum, ballistic.stderr(result.photons));
        if od == 0.0 {
            od0_energy_j = result.integrated_stokes().chunks_exact(4).map(|s| s[0]).collect();
        }
        // Beer–Lambert on the way out and back, along each pixel's chief ray
        // (coaxial flash: both legs at the same slant, τ = OD / cos θ), on the
        // energy each pixel received without the cloud. Its error: that of
        // the OD 0 tally, scaled.
        let (expected_j, od0_sum_j) = od0_energy_j
            .iter()
            .zip(&truth.cos_theta)
            .fold((0.0, 0.0), |(e, s), (&j, &c)| (e + j * (-2.0 * od / c).exp(), s + j));
        let od0_rel_err = results.first().map_or(0.0, |r| r.ballistic_stderr_j / r.ballistic_j);
        let ballistic_expected_j = if od0_sum_j > 0.0 { expected_j } else { f64::NAN };
        let ballistic_expected_stderr_j = ballistic_expected_j * od0_rel_err;
        // The default detector: a gated intensified camera with shot noise,
        // gain noise, dark current and read noise (src/sensor/detector.rs).
        let detector = DetectorConfig { seed: DETECTOR_SEED, ..DetectorConfig::default() };
        let mut sensor = Sensor::try_new(&scene, &result, detector).map_err(|e| e.to_string())?;
        let choice = sensor.choose_gain(GAIN_TARGET_FULL_SCALE, GAIN_MIN..=GAIN_MAX);
        let det = sensor.detector().clone();
        let one_pe_counts = det.gain * det.counts_per_e();
        let target_gate = sensor.default_gate();
        let gated = float_frame(&mut sensor, &target_gate, 0)?;
        let mut energy = vec![0.0; n * n];
        sensor.gated_energy(&target_gate, &sensor.default_analyzer(), &mut energy).map_err(|e| e.to_string())?;
        let pe_per_j = det.photoelectrons_per_j(sensor.optics());
        let median_tier_pe = median(energy.iter().zip(&truth.on_target).filter(|(_, &t)| t).map(|(e, _)| e * pe_per_j).collect());
        let frames: Vec<Vec<f64>> =
            gates.iter().enumerate().map(|(k, g)| float_frame(&mut sensor, g, 1 + k as u64)).collect::<Result<_, _>>()?;
        let range_m = sweep_range(&frames, &delays_s, width_s, one_pe_counts, v, pulse_s);
        let (mut counted, mut right, mut valid) = (0, 0, 0);
        for ((&r, &true_m), _) in range_m.iter().zip(&truth.range_m).zip(&truth.counted).filter(|(_, &c)| c) {
            counted += 1;
            if r.is_finite() {
                valid += 1;
                // |error| ≤ Δ, NaN (no valid range) counts as wrong.
                if (r - true_m).abs() <= truth.step_m {
                    right += 1;
                }
            }
        }
        let r = OdResult {
            optical_depth: od,
            counted,
            right,
            valid,
            gain: choice.gain,
            neutral_density_od: choice.neutral_density_od,
            median_tier_pe,
            ballistic_j,
            ballistic_stderr_j,
            ballistic_expected_j,
            ballistic_expected_stderr_j,
        };
        let tag = format!("od{od}");
        images.push(ImagePanel {
            name: format!("fig5_{tag}_gated"),
            caption: format!(
                "OD {od}: one noisy frame, gate {:.1}–{:.1} ns on the tiers; gain {:.3}, ND {:.2}; median {:.3e} photoelectrons per tier pixel; {} photons",
                target_gate.delay_ps as f64 * 1e-3,
                (target_gate.delay_ps + target_gate.width_ps) as f64 * 1e-3,
                r.gain,
                r.neutral_density_od,
                r.median_tier_pe,
                size.photons
            ),
            width: n,
            height: n,
            values: gated,
            unit: "counts".into(),
            tone: Tone::Intensity,
            fov_mrad,
        });
        images.push(ImagePanel {
            name: format!("fig5_{tag}_range"),
            caption: format!(
                "OD {od}: range from a sweep of {steps} gates of {:.3} ns; {:.1} % of the counted pixels right within Δ = {} m",
                width_s * 1e9,
                100.0 * r.fraction(),
                truth.step_m
            ),
            width: n,
            height: n,
            values: range_m,
            unit: "m".into(),
            tone: range_tone,
            fov_mrad,
        });
        results.push(r);
    }
    Ok(report(size, &truth, steps, width_s, &results, images, wall0, cpu0))
}

#[allow(clippy::too_many_arguments)]
fn report(
    size: &Size,
    truth: &Truth,
    steps: u32,
    width_s: f64,
    results: &[OdResult],
    images: Vec<ImagePanel>,
    wall0: Instant,
    cpu0: f64,
) -> FigureReport {
    let od: Vec<f64> = results.iter().map(|r| r.optical_depth).collect();
    let plots = vec![PlotPanel {
        name: "fig5_information".into(),
        plot: LinePlot {
            title: "3-D information content: pixels whose range is right within one range step".into(),
            x_label: "one-way optical depth of the cloud".into(),
            y_label: "fraction of pixels".into(),
            log_y: false,
            y_from_zero: true,
            series: vec![
                Series {
                    label: format!("range right within Δ = {} m", truth.step_m),
                    x: od.clone(),
                    y: results.iter().map(OdResult::fraction).collect(),
                    y_err: Some(results.iter().map(OdResult::fraction_stderr).collect()),
                },
                Series {
                    label: "range valid (right or not)".into(),
                    x: od.clone(),
                    y: results.iter().map(|r| r.valid as f64 / r.counted.max(1) as f64).collect(),
                    y_err: None,
                },
            ],
            markers: vec![],
        },
    }];
    let mut checks = Vec::new();
    let f0 = &results[0];
    checks.push(Check {
        what: "fraction right within Δ at OD 0".into(),
        expected: format!("≥ {:.0} %", 100.0 * OD0_MIN_FRACTION),
        measured: format!("{:.2} % ({} of {})", 100.0 * f0.fraction(), f0.right, f0.counted),
        holds: f0.fraction() >= OD0_MIN_FRACTION,
    });
    for w in results.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        let margin = MONOTONE_SIGMAS * (a.fraction_stderr().powi(2) + b.fraction_stderr().powi(2)).sqrt();
        checks.push(Check {
            what: format!("fraction does not rise from OD {} to OD {}", a.optical_depth, b.optical_depth),
            expected: format!("f(OD {}) ≤ f(OD {}) + {MONOTONE_SIGMAS}σ = {:.4}", b.optical_depth, a.optical_depth, a.fraction() + margin),
            measured: format!("{:.4} ≤ {:.4} + {:.4}", b.fraction(), a.fraction(), margin),
            holds: b.fraction() <= a.fraction() + margin,
        });
    }
    for r in &results[1..] {
        let sigma = (r.ballistic_stderr_j.powi(2) + r.ballistic_expected_stderr_j.powi(2)).sqrt();
        checks.push(Check {
            what: format!("unscattered return at OD {}: Beer–Lambert out and back", r.optical_depth),
            expected: format!(
                "{:.4e} J = OD 0 image × exp(−2·OD/cos θ) (ratio {:.4e}), within {BALLISTIC_SIGMAS}σ = {:.2e} J",
                r.ballistic_expected_j,
                r.ballistic_expected_j / results[0].ballistic_j,
                BALLISTIC_SIGMAS * sigma
            ),
            measured: format!("{:.4e} ± {:.2e} J ({:+.2}σ)", r.ballistic_j, r.ballistic_stderr_j, (r.ballistic_j - r.ballistic_expected_j) / sigma),
            holds: (r.ballistic_j - r.ballistic_expected_j).abs() <= BALLISTIC_SIGMAS * sigma,
        });
    }
    let measured: Vec<String> = results.iter().map(|r| format!("OD {}: {:.1} ± {:.1} %", r.optical_depth, 100.0 * r.fraction(), 100.0 * r.fraction_stderr())).collect();
    let notes = format!(
        "A wedding cake of four 0.35 m wide tiers stepped by Δ = {step} m in range (tops 28.0 to 29.5 m) on a \
         background at 30 m, seen by a coaxial flash imager (532 nm, 1 ns pulse, 120 mrad field) through \
         20 m of 10 µm (diameter) water droplets, Lorenz–Mie, ending 3 m before the target. The cloud's \
         backscatter arrives before the gates open; what it does to the range image is attenuate the \
         return by exp(−2·OD) and blur it with forward-scattered light. The automatic gain keeps the \
         frames at half scale, so what limits the range is the photoelectrons left and the light \
         scattered across tiers. Range: a sweep of {steps} contiguous gates of {gw:.3} ns (half a range \
         step) through the default intensified-camera detector (shot, gain, dark and read noise, fixed \
         seed); per pixel the brightest gate, refined by the centroid of it and its neighbours. A pixel \
         is right when |range − true range| ≤ Δ, the truth from the chief ray through the pixel centre; \
         pixels whose footprint straddles a tier edge are not counted, pixels with no valid range count \
         as wrong. {}. The unscattered part of the return follows Beer–Lambert out and back, \
         exp(−2·OD/cos θ), to within its Monte Carlo error; the rest is light the droplets scatter \
         forward, which still carries range but blurs it across tiers. The fractions at OD 3 and 5 \
         still rise slowly with the photon count (48 pixels, OD 5: 87.9 % at 6·10⁴ photons, 91.9 % at \
         6·10⁵): single heavy Monte Carlo samples of the scattered light win a pixel's peak search (the \
         isolated outliers in the range images), so there they are lower bounds by a few %.",
        measured.join(", "),
        step = truth.step_m,
        gw = width_s * 1e9,
    );
    FigureReport {
        id: "fig5",
        title: "A 3-D shape through aerosol: range images at optical depth 0, 1, 3 and 5".into(),
        scenes: vec![PathBuf::from(SCENE_PATH)],
        photons: size.photons * results.len() as u64,
        cpu_s: process_cpu_s() - cpu0,
        wall_s: wall0.elapsed().as_secs_f64(),
        images,
        plots,
        checks,
        notes,
    }
}
