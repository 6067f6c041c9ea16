//! The paper's Figure 6 (section 4): a Siemens star through an F/2 thin lens,
//! in focus and defocused. Defocus blurs each point of the star into a
//! uniform disk, whose transfer function changes sign: the spokes' contrast
//! inverts at the radii geometric optics predicts. This module renders both
//! scenes, measures the star's N-th azimuthal Fourier component versus
//! radius, and compares its first zero and its most negative point with the
//! prediction.

use crate::figure::{process_cpu_s, Check, FigureReport, ImagePanel, LinePlot, PlotPanel, Series, Tone};
use std::f64::consts::PI;
use std::path::PathBuf;
use std::time::Instant;
use undique::engine::{render, render_with, ApertureSampling, Mode, RenderOptions};
use undique::scene::{parse_scene_str, Emitter, PatternKind, Scene};

const FOCUSED_TOML: &str = include_str!("../../scenes/paper/fig6_focused.toml");
const DEFOCUSED_TOML: &str = include_str!("../../scenes/paper/fig6_defocused.toml");
const FOCUSED_PATH: &str = "scenes/paper/fig6_focused.toml";
const DEFOCUSED_PATH: &str = "scenes/paper/fig6_defocused.toml";

/// First zero of J1 (j₁,₁) and of J2 (j₂,₁): where 2J1(x)/x first changes
/// sign and where it is most negative (d/dx [J1(x)/x] = −J2(x)/x,
/// Abramowitz & Stegun 9.1.30). Abramowitz & Stegun table 9.5.
pub const J1_ZERO: f64 = 3.831_705_970_207_512;
pub const J2_ZERO: f64 = 5.135_622_301_840_683;


/// How much to simulate.
#[derive(Clone, Debug)]
pub struct Size {
    /// Photons launched per batch and per scene.
    pub photons_per_batch: u64,
    /// Independent batches (seeds) per scene; their spread gives the noise
    /// error of the measured radii (jackknife).
    pub batches: usize,
    /// Photons of each render of the direct / semi-analytic comparison.
    pub mode_photons: u64,
    /// Worker threads; `None` uses all cores (the result does not depend on it).
    pub threads: Option<usize>,
    /// Batch k of both scenes uses seed `seed + k`. The two scenes then image
    /// the same photons through two lenses (common random numbers), so much
    /// of the noise of their ratio cancels; the jackknife leaves a batch out
    /// of both at once, which keeps its error honest.
    pub seed: u64,
}

/// Small runs for `cargo test`: 2 × 32 M photons, about 25 s on one core.
pub fn test() -> Size {
    Size { photons_per_batch: 2_000_000, batches: 16, mode_photons: 300_000, threads: None, seed: 6_000 }
}

/// The gallery's run: 2 × 240 M photons, about 2 minutes on 2 cores.
pub fn gallery() -> Size {
    Size { photons_per_batch: 15_000_000, batches: 16, mode_photons: 1_000_000, threads: None, seed: 6_000 }
}

/// J_n(x) from Bessel's integral J_n(x) = (1/2π) ∫₀^{2π} cos(nτ − x sin τ) dτ
/// (Abramowitz & Stegun 9.1.21). The integrand is periodic and smooth, so
/// the trapezoidal rule converges geometrically: 96 points give 1e-15 for
/// x below about 40, far more than the radii here need.
pub fn bessel_j(n: u32, x: f64) -> f64 {
    const POINTS: usize = 96;
    let mut sum = 0.0;
    for k in 0..POINTS {
        let tau = 2.0 * PI * k as f64 / POINTS as f64;
        sum += (n as f64 * tau - x * tau.sin()).cos();
    }
    sum / POINTS as f64
}

/// Transfer function of a uniform disk: 2·J1(x)/x, 1 at x = 0.
pub fn disk_mtf(x: f64) -> f64 {
    if x.abs() < 1e-8 {
        1.0
    } else {
        2.0 * bessel_j(1, x) / x
    }
}

/// What the analysis needs to know about the two scenes.
struct Setup {
    /// Cycles of the star (its bright sectors).
    spokes: u32,
    /// Star radius, m.
    star_radius_m: f64,
    /// Source (star) distance s_o along the optical axis, m.
    source_distance_m: f64,
    /// Focus distance s_f of the defocused scene, m.
    defocus_distance_m: f64,
    aperture_m: f64,
    pixels: usize,
    /// One pixel projected into the star's plane, m (both scenes).
    pixel_in_star_plane_m: f64,
    /// Blur-disk diameter in the star's plane, m.
    blur_m: f64,
}

fn star_of(scene: &Scene) -> Result<(f64, f64, u32), String> {
    let [source] = scene.sources.as_slice() else {
        return Err(format!("scene {}: expected one source, found {}", scene.name, scene.sources.len()));
    };
    match &source.emitter {
        Emitter::Pattern { center, size_m, pattern: PatternKind::Radial { spokes }, .. } => {
            let rel = *center - scene.camera.position;
            let distance_m = rel.dot(scene.camera.forward);
            // The rings are drawn about the image centre.
            let off_axis_m = (rel - scene.camera.forward * distance_m).length();
            if off_axis_m > 1e-3 * size_m {
                return Err(format!("scene {}: the star must be centred on the optical axis ({off_axis_m:.3e} m off)", scene.name));
            }
            Ok((distance_m, 0.5 * size_m, *spokes))
        }
        _ => Err(format!("scene {}: the source must be a radial pattern", scene.name)),
    }
}

/// One pixel of the camera, seen in the plane of the star at `s_o`. A point
/// at lateral X in that plane images (blur-disk centre) at s_i·X/s_o, so a
/// pitch p covers p·s_o/s_i of the star.
fn pixel_in_star_plane_m(scene: &Scene, s_o: f64) -> f64 {
    scene.camera.pixel_pitch_m * s_o / scene.camera.image_distance_m()
}

impl Setup {
    fn new(focused: &Scene, defocused: &Scene) -> Result<Self, String> {
        let (s_o, star_radius_m, spokes) = star_of(defocused)?;
        let (s_o_f, radius_f, spokes_f) = star_of(focused)?;
        let (cf, cd) = (&focused.camera, &defocused.camera);
        if (s_o_f - s_o).abs() > 1e-12 || radius_f != star_radius_m || spokes_f != spokes {
            return Err("the focused and defocused scenes must show the same star".into());
        }
        if cf.pixels != cd.pixels || cf.aperture_diameter_m != cd.aperture_diameter_m || cf.focal_length_m != cd.focal_length_m {
            return Err("the focused and defocused scenes must use the same lens and detector".into());
        }
        if (cf.focus_distance_m - s_o).abs() > 1e-9 * s_o {
            return Err(format!("{FOCUSED_PATH}: focus at {} m, the star is at {s_o} m", cf.focus_distance_m));
        }
        let p_f = pixel_in_star_plane_m(focused, s_o);
        let p_d = pixel_in_star_plane_m(defocused, s_o);
        if (p_f - p_d).abs() > 1e-9 * p_f {
            return Err("the two scenes must have the same field of view (pixel in the star's plane)".into());
        }
        // Thin lens focused at s_f, aperture D: the ray from a star point X
        // through the aperture point P meets the detector at
        // s_i·[P/s_f + (X − P)/s_o] (camera.rs), i.e. at s_i·X/s_o shifted by
        // s_i·P·(1/s_f − 1/s_o). Back in the star's plane (÷ s_i/s_o) the shift
        // is P·(s_o − s_f)/s_f: P uniform on the disk of diameter D gives a
        // uniform disk of diameter b = D·|s_o − s_f|/s_f.
        let s_f = cd.focus_distance_m;
        let blur_m = cd.aperture_diameter_m * (s_o - s_f).abs() / s_f;
        Ok(Self {
            spokes,
            star_radius_m,
            source_distance_m: s_o,
            defocus_distance_m: s_f,
            aperture_m: cd.aperture_diameter_m,
            pixels: cd.pixels,
            pixel_in_star_plane_m: p_d,
            blur_m,
        })
    }

    /// Geometric-optics radius (m) where the disk MTF argument x = N·b/(2r)
    /// equals `x`: at radius r the N cycles have ν = N/(2πr), and the disk's
    /// transfer 2J1(πbν)/(πbν) has argument πbν = N·b/(2r).
    fn radius_at(&self, x: f64) -> f64 {
        self.spokes as f64 * self.blur_m / (2.0 * x)
    }

    /// Radius inside which the in-focus spokes are closer than two pixels
    /// (Nyquist): the "central few pixels" where sampling, not optics, rules.
    fn nyquist_radius_m(&self) -> f64 {
        self.spokes as f64 * self.pixel_in_star_plane_m / PI
    }
}

/// Per-ring sums of an image (rings one pixel wide about the image centre):
/// Σ I, Σ I·cos Nθ, Σ I·sin Nθ, and the pixel count and radius sum.
#[derive(Clone)]
struct Rings {
    sum: Vec<f64>,
    cos: Vec<f64>,
    sin: Vec<f64>,
    count: Vec<f64>,
    radius_px: Vec<f64>,
}

impl Rings {
    fn new(image: &[f64], pixels: usize, spokes: u32, rings: usize) -> Self {
        let mut r = Rings { sum: vec![0.0; rings], cos: vec![0.0; rings], sin: vec![0.0; rings], count: vec![0.0; rings], radius_px: vec![0.0; rings] };
        let half = 0.5 * pixels as f64;
        for row in 0..pixels {
            for col in 0..pixels {
                // Pixel centre, upright image axes, in pixels (camera.rs: col = x/p + half, row = half − y/p).
                let x = col as f64 + 0.5 - half;
                let y = half - row as f64 - 0.5;
                let rho = x.hypot(y);
                let k = rho as usize;
                if k >= rings {
                    continue;
                }
                let v = image[row * pixels + col];
                let (s, c) = (spokes as f64 * y.atan2(x)).sin_cos();
                r.sum[k] += v;
                r.cos[k] += v * c;
                r.sin[k] += v * s;
                r.count[k] += 1.0;
                r.radius_px[k] += rho;
            }
        }
        r
    }

    fn add(&mut self, o: &Rings, sign: f64) {
        for (a, b) in [(&mut self.sum, &o.sum), (&mut self.cos, &o.cos), (&mut self.sin, &o.sin)] {
            for (x, y) in a.iter_mut().zip(b) {
                *x += sign * y;
            }
        }
    }

    /// Phase of the star's N-th component summed over rings `lo..hi`.
    fn phase(&self, lo: usize, hi: usize) -> f64 {
        let (c, s): (f64, f64) = (lo..hi).fold((0.0, 0.0), |(c, s), k| (c + self.cos[k], s + self.sin[k]));
        s.atan2(c)
    }

    /// Ring-mean-normalised modulation along the phase `phi`:
    /// A = 2·Σ I cos(Nθ − φ) / Σ I, which is 4/π for an ideal 0/1 square-wave star.
    fn modulation(&self, k: usize, phi: f64) -> f64 {
        2.0 * (self.cos[k] * phi.cos() + self.sin[k] * phi.sin()) / self.sum[k]
    }
}

/// The profiles of one (full or leave-one-out) pair of images.
struct Profile {
    /// In-focus modulation A_f(r) (ring-mean normalised).
    focused: Vec<f64>,
    /// Defocused over in-focus N-th component, A_d(r)/A_f(r): the measured
    /// transfer function of the defocus.
    ratio: Vec<f64>,
}

fn profile(focused: &Rings, defocused: &Rings, lo: usize, hi: usize) -> Profile {
    // The in-focus image fixes the phase of the spokes; inversion is the
    // defocused component pointing the other way.
    let phi = focused.phase(lo, hi);
    let f: Vec<f64> = (0..hi).map(|k| if k < lo { f64::NAN } else { focused.modulation(k, phi) }).collect();
    let ratio = (0..hi).map(|k| if k < lo { f64::NAN } else { defocused.modulation(k, phi) / f[k] }).collect();
    Profile { focused: f, ratio }
}

/// Least-squares polynomial of degree `deg` (1 or 2) in t = r − r0; returns
/// the coefficients [a0, a1, (a2)].
fn poly_fit(r: &[f64], y: &[f64], r0: f64, deg: usize) -> Option<Vec<f64>> {
    let n = deg + 1;
    let mut m = vec![vec![0.0; n + 1]; n];
    for (&ri, &yi) in r.iter().zip(y) {
        let t = ri - r0;
        let pw: Vec<f64> = (0..n).map(|j| t.powi(j as i32)).collect();
        for i in 0..n {
            for j in 0..n {
                m[i][j] += pw[i] * pw[j];
            }
            m[i][n] += pw[i] * yi;
        }
    }
    // Gauss–Jordan with partial pivoting on the (n × n+1) normal equations.
    for c in 0..n {
        let p = (c..n).max_by(|&a, &b| m[a][c].abs().total_cmp(&m[b][c].abs()))?;
        m.swap(c, p);
        if m[c][c].abs() < 1e-300 {
            return None;
        }
        let pivot = m[c].clone();
        for (i, row) in m.iter_mut().enumerate() {
            if i != c {
                let f = row[c] / pivot[c];
                for (x, p) in row.iter_mut().zip(&pivot).skip(c) {
                    *x -= f * p;
                }
            }
        }
    }
    Some((0..n).map(|i| m[i][n] / m[i][i]).collect())
}

/// What is measured on one profile, in pixels of radius.
#[derive(Clone, Copy, Debug)]
struct Measured {
    first_zero_px: f64,
    inversion_px: f64,
    /// Fitted value of the ratio at the inversion (the parabola's vertex).
    depth: f64,
}

/// Half-width of the local fits, as a fraction of the radius: narrow enough
/// that a line (zero) and a parabola (minimum) describe 2J1(x)/x there (the
/// bias this leaves is measured on the ideal curve and reported), wide
/// enough to average the noise of 7 and 13 rings at the radii here.
const ZERO_WINDOW: f64 = 0.06;
const MIN_WINDOW: f64 = 0.15;
/// Fits per feature: the first about the rough place, the others about the
/// previous fit's result.
const FIT_PASSES: usize = 3;

/// Finds, from the outside in, where the ratio first turns negative and
/// where it is most negative before turning positive again; both rough
/// places (running mean over 7 rings) are then refined by a local fit.
/// Uses nothing of the prediction.
fn measure(radius_px: &[f64], ratio: &[f64], lo: usize, hi: usize) -> Result<Measured, String> {
    let smooth = |k: usize| {
        let (a, b) = (k.saturating_sub(3).max(lo), (k + 4).min(hi));
        ratio[a..b].iter().sum::<f64>() / (b - a) as f64
    };
    let mut k = hi - 1;
    while k > lo && smooth(k) >= 0.0 {
        k -= 1;
    }
    if k == lo {
        return Err("the defocused spokes never invert (no negative contrast found)".into());
    }
    let zero_rough = radius_px[k];
    let (mut k_min, mut v_min) = (k, smooth(k));
    while k > lo && smooth(k) < 0.0 {
        if smooth(k) < v_min {
            (k_min, v_min) = (k, smooth(k));
        }
        k -= 1;
    }
    let min_rough = radius_px[k_min];
    let window = |r0: f64, w: f64| -> (Vec<f64>, Vec<f64>) {
        (lo..hi).filter(|&i| (radius_px[i] - r0).abs() <= w * r0).map(|i| (radius_px[i], ratio[i])).unzip()
    };
    // Each fit is centred again on what the previous one found, so that the
    // window sits symmetric about the feature rather than about a noisy
    // first guess (the curve is not symmetric about its minimum, so an
    // off-centre window would pull the vertex).
    let mut zero = zero_rough;
    for _ in 0..FIT_PASSES {
        let (rz, yz) = window(zero, ZERO_WINDOW);
        let line = poly_fit(&rz, &yz, zero, 1).ok_or("zero-crossing fit failed")?;
        if line[1] <= 0.0 {
            return Err(format!("the contrast does not rise through zero near r = {zero:.1} px"));
        }
        let t = -line[0] / line[1];
        if t.abs() > ZERO_WINDOW * zero {
            return Err(format!("no clear zero of the contrast near r = {zero:.1} px (the fit's zero lies {t:+.1} px away, outside its window)"));
        }
        zero += t;
    }
    let (mut vertex, mut depth) = (min_rough, f64::NAN);
    for _ in 0..FIT_PASSES {
        let (rm, ym) = window(vertex, MIN_WINDOW);
        let par = poly_fit(&rm, &ym, vertex, 2).ok_or("inversion fit failed")?;
        if par[2] <= 0.0 {
            return Err(format!("no minimum of the contrast near r = {vertex:.1} px (parabola opens downward)"));
        }
        let t = -par[1] / (2.0 * par[2]);
        if t.abs() > MIN_WINDOW * vertex {
            return Err(format!("no clear minimum of the contrast near r = {vertex:.1} px (the fit's vertex lies {t:+.1} px away, outside its window)"));
        }
        (vertex, depth) = (vertex + t, par[0] + par[1] * t + par[2] * t * t);
    }
    Ok(Measured { first_zero_px: zero, inversion_px: vertex, depth })
}

fn parse(text: &str, path: &str) -> Result<Scene, String> {
    parse_scene_str(text, path).map_err(|e| format!("{path}: {e}"))
}

fn image_of(scene: &Scene, photons: u64, seed: u64, threads: Option<usize>) -> Result<Vec<f64>, String> {
    let r = render(scene, &RenderOptions { photons, seed, threads }, None).map_err(|e| format!("{}: {e}", scene.name))?;
    Ok(r.gated_image(scene.camera.gate, &scene.camera.analyzer))
}

/// Jackknife standard error from leave-one-out estimates (Efron & Tibshirani
/// 1993, eq. 11.5): sqrt((K − 1)/K · Σ (θ₋ₖ − θ̄)²).
fn jackknife(values: &[f64]) -> f64 {
    let k = values.len() as f64;
    let mean = values.iter().sum::<f64>() / k;
    ((k - 1.0) / k * values.iter().map(|v| (v - mean).powi(2)).sum::<f64>()).sqrt()
}

/// Renders the example at `size` and compares it with geometric optics.
pub fn run(size: &Size) -> Result<FigureReport, String> {
    let (cpu0, wall0) = (process_cpu_s(), Instant::now());
    if size.batches < 2 || size.photons_per_batch == 0 || size.mode_photons == 0 {
        return Err("fig6 needs at least 2 batches and photons in each".into());
    }
    let focused = parse(FOCUSED_TOML, FOCUSED_PATH)?;
    let defocused = parse(DEFOCUSED_TOML, DEFOCUSED_PATH)?;
    let setup = Setup::new(&focused, &defocused)?;
    let px = setup.pixel_in_star_plane_m;
    let n = setup.pixels;
    // Rings from the Nyquist radius out to where the blur disk starts to
    // reach past the star's edge.
    let lo = (setup.nyquist_radius_m() / px).ceil() as usize;
    let hi = ((setup.star_radius_m - setup.blur_m) / px).floor() as usize;
    let in_focus_hi = ((0.95 * setup.star_radius_m) / px).floor() as usize;
    let rings_total = hi.max(in_focus_hi);
    if lo + 10 >= hi {
        return Err(format!("rings {lo}..{hi}: the star is too small for its blur and pixels"));
    }

    // Batches: images summed (as one run of K·photons would be, up to the
    // 1/K of each batch's photon weight) and their ring sums kept apart.
    let mut sum_f = vec![0.0; n * n];
    let mut sum_d = vec![0.0; n * n];
    let mut rings_f = Vec::new();
    let mut rings_d = Vec::new();
    let mut moments = Vec::new();
    for b in 0..size.batches {
        let seed = size.seed + b as u64;
        let f = image_of(&focused, size.photons_per_batch, seed, size.threads)?;
        let d = image_of(&defocused, size.photons_per_batch, seed, size.threads)?;
        rings_f.push(Rings::new(&f, n, setup.spokes, rings_total));
        rings_d.push(Rings::new(&d, n, setup.spokes, rings_total));
        moments.push((Moments::of(&f, n), Moments::of(&d, n)));
        sum_f.iter_mut().zip(&f).for_each(|(s, v)| *s += v / size.batches as f64);
        sum_d.iter_mut().zip(&d).for_each(|(s, v)| *s += v / size.batches as f64);
    }
    let all_f = Rings::new(&sum_f, n, setup.spokes, rings_total);
    let all_d = Rings::new(&sum_d, n, setup.spokes, rings_total);
    let radius_px: Vec<f64> = (0..rings_total).map(|k| all_f.radius_px[k] / all_f.count[k].max(1.0)).collect();

    let full = profile(&all_f, &all_d, lo, rings_total);
    let measured = measure(&radius_px, &full.ratio, lo, hi)?;
    // Leave-one-batch-out (the same batch from both scenes).
    let mut loo = Vec::new();
    let mut loo_profiles = Vec::new();
    for b in 0..size.batches {
        let (mut f, mut d) = (all_f.clone(), all_d.clone());
        let w = 1.0 / size.batches as f64; // batch images enter the sum with weight 1/K
        f.add(&scaled(&rings_f[b], w), -1.0);
        d.add(&scaled(&rings_d[b], w), -1.0);
        let p = profile(&f, &d, lo, rings_total);
        loo.push(measure(&radius_px, &p.ratio, lo, hi).map_err(|e| format!("batch {b} left out: {e}"))?);
        loo_profiles.push(p);
    }
    let err_zero_px = jackknife(&loo.iter().map(|m| m.first_zero_px).collect::<Vec<_>>());
    let err_inv_px = jackknife(&loo.iter().map(|m| m.inversion_px).collect::<Vec<_>>());
    let err_depth = jackknife(&loo.iter().map(|m| m.depth).collect::<Vec<_>>());
    let ring_err = |pick: &dyn Fn(&Profile) -> f64| jackknife(&loo_profiles.iter().map(pick).collect::<Vec<_>>());

    // The prediction, and what the same local fits give on the ideal curve
    // 2J1(x)/x sampled at the same rings (their bias, added to the tolerance).
    let pred_zero_px = setup.radius_at(J1_ZERO) / px;
    let pred_inv_px = setup.radius_at(J2_ZERO) / px;
    let x_at = |r_px: f64| setup.spokes as f64 * setup.blur_m / (2.0 * r_px * px);
    let ideal: Vec<f64> = radius_px.iter().map(|&r| disk_mtf(x_at(r))).collect();
    let on_ideal = measure(&radius_px, &ideal, lo, hi)?;
    let bias_zero_px = on_ideal.first_zero_px - pred_zero_px;
    let bias_inv_px = on_ideal.inversion_px - pred_inv_px;
    let depth_pred = disk_mtf(J2_ZERO);

    let mut checks = Vec::new();
    // Tolerance: 3 jackknife sigma of the noise, half a pixel (where in its
    // pixel a ring's signal sits; this also covers the exact disk average's
    // departure from 2J1(x)/x at b/r ≈ 0.3, +0.13 px at the minimum and
    // +0.02 px at the zero), and the fit's bias on the ideal curve.
    let radius_check = |what: &str, x: f64, pred: f64, got: f64, err: f64, bias: f64| {
        let tol = 3.0 * err + 0.5 + bias.abs();
        Check {
            what: what.to_string(),
            expected: format!("N·b/(2·{x:.4}) = {:.2} mm ({pred:.2} px), within 3σ + ½ px + fit bias = ±{:.2} px", pred * px * 1e3, tol),
            measured: format!("{:.2} mm ({got:.2} ± {err:.2} px; fit bias on 2J1(x)/x {bias:+.2} px)", got * px * 1e3),
            holds: (got - pred).abs() <= tol,
        }
    };
    checks.push(radius_check("first zero of the spokes' contrast (defocused / in focus)", J1_ZERO, pred_zero_px, measured.first_zero_px, err_zero_px, bias_zero_px));
    checks.push(radius_check("strongest contrast inversion", J2_ZERO, pred_inv_px, measured.inversion_px, err_inv_px, bias_inv_px));
    // The depth: a uniform disk goes to 2J1(x)/x = −0.1323 at x = j₂,₁; a
    // blur that is not uniform over the aperture would not.
    let depth_tol = 3.0 * err_depth + (on_ideal.depth - depth_pred).abs();
    checks.push(Check {
        what: "contrast at the strongest inversion".into(),
        expected: format!("2J1(x)/x at x = {J2_ZERO:.4}: {depth_pred:.4}, within 3σ + fit bias = ±{depth_tol:.4}"),
        measured: format!("{:.4} ± {err_depth:.4}", measured.depth),
        holds: (measured.depth - depth_pred).abs() <= depth_tol,
    });
    // In focus: the modulation stays positive from the Nyquist radius out.
    let (mut worst_k, mut worst) = (lo, f64::INFINITY);
    for k in lo..in_focus_hi {
        if full.focused[k] < worst {
            (worst_k, worst) = (k, full.focused[k]);
        }
    }
    let worst_err = ring_err(&|p: &Profile| p.focused[worst_k]);
    checks.push(Check {
        what: "no inversion in focus (ring-mean-normalised N-th component > 0)".into(),
        expected: format!("> 0 on every ring from the Nyquist radius {:.1} mm ({lo} px, spokes 2 px apart) to 0.95 R = {:.1} mm", lo as f64 * px * 1e3, 0.95 * setup.star_radius_m * 1e3),
        measured: format!("smallest {worst:.3} ± {worst_err:.3} at {:.1} mm (ideal square wave 4/π = 1.273)", radius_px[worst_k] * px * 1e3),
        holds: worst > 0.0,
    });
    checks.push(centroid_check(&moments));
    checks.push(modes_check(&defocused, size)?);

    // The plot: measured transfer with jackknife errors, the prediction, and
    // the in-focus modulation relative to an ideal square wave.
    let ks: Vec<usize> = (lo..hi).collect();
    let r_mm: Vec<f64> = ks.iter().map(|&k| radius_px[k] * px * 1e3).collect();
    let plot = PlotPanel {
        name: "fig6_contrast_vs_radius".into(),
        plot: LinePlot {
            title: format!("Siemens star, N = {} cycles, blur b = {:.1} mm: N-th azimuthal component vs radius", setup.spokes, setup.blur_m * 1e3),
            x_label: "radius in the star's plane (mm)".into(),
            y_label: "normalised N-th azimuthal component".into(),
            log_y: false,
            y_from_zero: false,
            series: vec![
                Series {
                    label: "defocused / in focus (simulated, 1σ jackknife)".into(),
                    x: r_mm.clone(),
                    y: ks.iter().map(|&k| full.ratio[k]).collect(),
                    y_err: Some(ks.iter().map(|&k| ring_err(&|p: &Profile| p.ratio[k])).collect()),
                },
                Series {
                    label: "geometric optics 2J1(x)/x, x = N·b/(2r)".into(),
                    x: r_mm.clone(),
                    y: ks.iter().map(|&k| ideal[k]).collect(),
                    y_err: None,
                },
                Series {
                    label: "in focus, modulation / (4/π)".into(),
                    x: r_mm,
                    y: ks.iter().map(|&k| full.focused[k] * PI / 4.0).collect(),
                    y_err: Some(ks.iter().map(|&k| ring_err(&|p: &Profile| p.focused[k]) * PI / 4.0).collect()),
                },
            ],
            markers: vec![
                (pred_zero_px * px * 1e3, format!("first zero N·b/(2·{J1_ZERO:.4})")),
                (pred_inv_px * px * 1e3, format!("strongest inversion N·b/(2·{J2_ZERO:.4})")),
            ],
        },
    };
    let photons_each = size.photons_per_batch * size.batches as u64;
    let panel = |name: &str, caption: String, values: Vec<f64>| ImagePanel {
        name: name.into(),
        caption,
        width: n,
        height: n,
        values,
        unit: "J".into(),
        tone: Tone::Intensity,
        fov_mrad: focused.camera.fov_rad() * 1e3,
    };
    let images = vec![
        panel("fig6_focused", format!("in focus (s_f = s_o = {} m), {:.3e} photons", setup.source_distance_m, photons_each as f64), sum_f),
        panel(
            "fig6_defocused",
            format!("focused at {} m: blur b = {:.1} mm in the star's plane, {:.3e} photons", setup.defocus_distance_m, setup.blur_m * 1e3, photons_each as f64),
            sum_d,
        ),
    ];
    let notes = format!(
        "A Siemens star of {} cycles, {:.0} mm across, {} m from an F/2 lens (D = {:.0} mm, {} aperture diameters), field of view 50 mrad. \
         Left: in focus. Right: focused at {} m, so every point of the star spreads into a uniform disk b = D·|s_o − s_f|/s_f = {:.1} mm wide. \
         Where the disk spans more than about 1.2 spoke periods the disk's transfer function 2J1(x)/x (x = N·b/(2r)) is negative and the spokes invert: \
         the contrast vanishes at r₁ = N·b/(2·3.8317) and is most inverted at N·b/(2·5.1356), inside which further rings alternate. \
         The plot is the star's N-th azimuthal Fourier component on each one-pixel ring of the defocused image, over the in-focus image's. \
         The lens is the engine's thin lens: each photon that crosses the aperture is imaged from where it crosses it, so the inversion shows that the photons from a star point cover the aperture uniformly. \
         A pattern source in vacuum is seen only by photons flying straight into the aperture: every estimator scores that light by direct capture, so direct and semi-analytic modes (and the 24-slice sampling, which serves scattered light) give the same image here.",
        setup.spokes,
        2e3 * setup.star_radius_m,
        setup.source_distance_m,
        setup.aperture_m * 1e3,
        setup.source_distance_m / setup.aperture_m,
        setup.defocus_distance_m,
        setup.blur_m * 1e3,
    );
    Ok(FigureReport {
        id: "fig6",
        title: "Figure 6: contrast inversion of a Siemens star by defocus".into(),
        scenes: vec![PathBuf::from(FOCUSED_PATH), PathBuf::from(DEFOCUSED_PATH)],
        photons: 2 * photons_each + 4 * size.mode_photons,
        cpu_s: process_cpu_s() - cpu0,
        wall_s: wall0.elapsed().as_secs_f64(),
        images,
        plots: vec![plot],
        checks,
        notes,
    })
}

/// Zeroth and first moments of an image about its centre, in pixels.
#[derive(Clone, Copy, Default)]
struct Moments {
    sum: f64,
    x: f64,
    y: f64,
}

impl Moments {
    fn of(image: &[f64], pixels: usize) -> Self {
        let half = 0.5 * pixels as f64;
        let mut m = Moments::default();
        for (i, &v) in image.iter().enumerate() {
            let (row, col) = (i / pixels, i % pixels);
            m.sum += v;
            m.x += v * (col as f64 + 0.5 - half);
            m.y += v * (half - row as f64 - 0.5);
        }
        m
    }

    fn add(self, o: Moments, sign: f64) -> Moments {
        Moments { sum: self.sum + sign * o.sum, x: self.x + sign * o.x, y: self.y + sign * o.y }
    }

    fn centroid(&self) -> (f64, f64) {
        (self.x / self.sum, self.y / self.sum)
    }
}

/// The ring average of the N-th component sees only the even part of the
/// blur (its odd part turns the spokes' phase one way on one side of the
/// star and the other way on the other): a blur from half of the aperture
/// inverts the spokes at the same radii. What the odd part does is move
/// the image: a blur disk centred on the geometric image, as photons spread
/// evenly over a round aperture give, keeps the star's centroid where the
/// in-focus image has it. Tolerance: 4 jackknife sigma per axis, plus
/// 0.02 px for what binning into pixels may leave (a half aperture moves
/// the centroid by 4·(b/2)/(3π) = 2.7 px here).
const CENTROID_FLOOR_PX: f64 = 0.02;

fn centroid_check(batches: &[(Moments, Moments)]) -> Check {
    let total = batches.iter().fold((Moments::default(), Moments::default()), |(f, d), (bf, bd)| (f.add(*bf, 1.0), d.add(*bd, 1.0)));
    let shift = |f: &Moments, d: &Moments| {
        let ((fx, fy), (dx, dy)) = (f.centroid(), d.centroid());
        (dx - fx, dy - fy)
    };
    let (sx, sy) = shift(&total.0, &total.1);
    let loo: Vec<(f64, f64)> = batches.iter().map(|(bf, bd)| shift(&total.0.add(*bf, -1.0), &total.1.add(*bd, -1.0))).collect();
    let ex = jackknife(&loo.iter().map(|v| v.0).collect::<Vec<_>>());
    let ey = jackknife(&loo.iter().map(|v| v.1).collect::<Vec<_>>());
    Check {
        what: "defocused star's centroid relative to the in-focus one (blur centred on the geometric image)".into(),
        expected: format!("(0, 0) px within 4σ + 0.02 px = (±{:.3}, ±{:.3}) px", 4.0 * ex + CENTROID_FLOOR_PX, 4.0 * ey + CENTROID_FLOOR_PX),
        measured: format!("({sx:+.3} ± {ex:.3}, {sy:+.3} ± {ey:.3}) px"),
        holds: sx.abs() <= 4.0 * ex + CENTROID_FLOOR_PX && sy.abs() <= 4.0 * ey + CENTROID_FLOOR_PX,
    }
}

fn scaled(r: &Rings, w: f64) -> Rings {
    let mut out = r.clone();
    for v in [&mut out.sum, &mut out.cos, &mut out.sin] {
        v.iter_mut().for_each(|x| *x *= w);
    }
    out
}

/// Direct mode against the three semi-analytic samplings on the defocused
/// scene. With no medium and no surface in the light's way, the only light
/// is uncollided, which the semi-analytic estimator scores by direct
/// capture (local_estimate.rs, `on_flight`), drawing the same random
/// numbers: the cubes must be equal bit for bit.
fn modes_check(scene: &Scene, size: &Size) -> Result<Check, String> {
    let opts = RenderOptions { photons: size.mode_photons, seed: size.seed + 999, threads: size.threads };
    let direct = render(scene, &opts, None).map_err(|e| e.to_string())?;
    let mut differing = Vec::new();
    for sampling in [ApertureSampling::Auto, ApertureSampling::Slices, ApertureSampling::UniformArea] {
        let mode = Mode::SemiAnalytic(sampling);
        let semi = render_with(scene, &opts, mode, &mut [], None).map_err(|e| e.to_string())?;
        let max_diff = direct.cube.iter().zip(&semi.cube).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        if max_diff != 0.0 || direct.cube.len() != semi.cube.len() {
            differing.push(format!("{}: max |Δ| = {max_diff:.3e} J", mode.name()));
        }
    }
    let total: f64 = direct.received_j()[0];
    Ok(Check {
        what: "direct and semi-analytic modes (auto, 24 slices, exact) on the defocused star".into(),
        expected: "the same cube bit for bit (uncollided light is scored by direct capture in every mode)".into(),
        measured: if differing.is_empty() {
            format!("identical, {:.1e} photons each, {total:.4e} J received", size.mode_photons as f64)
        } else {
            differing.join("; ")
        },
        holds: differing.is_empty(),
    })
}
