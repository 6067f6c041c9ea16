//! The paper's Figure 7 (section 4; issue #13, example 3): a linearly
//! polarized pencil beam backscattered by a water aerosol, imaged by a
//! coaxial camera focused at infinity in four channels (total, principal
//! polarization, 45°, crossed). One render (scenes/paper/fig7_aerosol.toml)
//! gives both figures: its singly scattered part (order 1, kept apart by an
//! output sink) and everything it sees with multiple scattering.
//!
//! Checks: the single-scattering images against the lidar equation with the
//! cloud's Mie phase matrix, ring by ring and pixel by pixel in every
//! channel, and their total against the lidar equation; the
//! crossed channel at exact backscatter; the four-fold symmetry of the
//! multiply scattered crossed image from its azimuthal Fourier components.
//! Every error bar is the per-history standard error of the estimate
//! (histories are independent: the scene turns stratified emission off).

use crate::figure::{process_cpu_s, Check, FigureReport, ImagePanel, LinePlot, PlotPanel, Series, Tone};
use glam::DVec3;
use std::f64::consts::PI;
use std::path::PathBuf;
use std::time::Instant;
use undique::engine::estimator::Detection;
use undique::engine::runner::OutputSink;
use undique::engine::{render_with, ApertureSampling, Mode, RenderOptions};
use undique::optics::phase::{self, PhaseFunction};
use undique::optics::stokes::{self, Stokes};
use undique::scene::{Emitter, ExtinctionProfile, ProfileShape, PulseShape, Scene};

const SCENE_PATH: &str = "scenes/paper/fig7_aerosol.toml";
const SCENE_TOML: &str = include_str!("../../scenes/paper/fig7_aerosol.toml");

/// Photon counts and seed of one run.
pub struct Size {
    pub photons: u64,
    pub seed: u64,
}

impl Size {
    /// Small enough for `cargo test --release` (about 10 s on one core);
    /// the cos 4φ component is then about 7σ from zero.
    pub fn test() -> Size {
        Size { photons: 1_000_000, seed: 7 }
    }

    /// The gallery run: smooth pictures, a few minutes on two cores.
    pub fn gallery() -> Size {
        Size { photons: 20_000_000, seed: 7 }
    }
}

/// The four analyzer channels, polarizer angles relative to the beam's
/// polarization axis in the image (the total has no polarizer).
pub const CHANNELS: [(&str, Option<f64>); 4] =
    [("total", None), ("principal", Some(0.0)), ("45deg", Some(45.0)), ("crossed", Some(90.0))];
const CROSSED: usize = 3;

/// Rings of the single-scattering comparison, this many pixels wide.
const RING_WIDTH_PX: f64 = 2.0;
/// Azimuthal sectors of the crossed-channel profile plot.
const SECTORS: usize = 24;
/// Sub-samples per pixel side, for the annulus weights ...
const SUB: usize = 8;
/// ... and for the predicted single-scattering image.
const SUB_PREDICTED: usize = 16;

/// Pixel geometry: image-plane position of every pixel, the analyzer rows,
/// the rings and the annulus.
struct Layout {
    n: usize,
    pitch_m: f64,
    image_distance_m: f64,
    /// Row 0 of each channel's Mueller matrix in the detector frame.
    rows: [[f64; 4]; 4],
    /// Single-scattering ring of each pixel (by its centre), if inside.
    ring: Vec<Option<usize>>,
    rings: usize,
    centre_pixel: usize,
    /// Annulus radii, rad (tangent of the angle off axis).
    annulus: (f64, f64),
    /// (functional, weight) of the annulus Fourier sums and sectors.
    annulus_weights: Vec<Vec<(usize, f64)>>,
}

/// Indices of the per-history functionals.
struct Index {
    rings: usize,
}

impl Index {
    fn ring(&self, k: usize, c: usize) -> usize {
        4 * k + c
    }
    fn ss_total(&self) -> usize {
        4 * self.rings
    }
    fn centre(&self, c: usize) -> usize {
        4 * self.rings + 1 + c
    }
    fn fourier(&self, k: usize) -> usize {
        4 * self.rings + 5 + k
    }
    fn sector(&self, s: usize) -> usize {
        4 * self.rings + 10 + s
    }
    fn len(&self) -> usize {
        4 * self.rings + 10 + SECTORS
    }
}

impl Layout {
    fn new(scene: &Scene, ss_max_tan: f64) -> Result<Layout, String> {
        let cam = &scene.camera;
        let n = cam.pixels;
        let source = &scene.sources[0];
        let Emitter::Beam { direction, .. } = source.emitter else { return Err("the source must be a beam".into()) };
        let m = stokes::perpendicular_part(source.polarization_axis, direction);
        let chi_rad = m.dot(cam.up).atan2(m.dot(cam.right));
        let mut rows = [[1.0, 0.0, 0.0, 0.0]; 4];
        for (row, (_, angle)) in rows.iter_mut().zip(CHANNELS) {
            if let Some(deg) = angle {
                *row = stokes::linear_polarizer(chi_rad + deg.to_radians())[0];
            }
        }
        let pitch_m = cam.pixel_pitch_m;
        let image_distance_m = cam.image_distance_m();
        let px_tan = pitch_m / image_distance_m;
        let rings = (ss_max_tan / px_tan / RING_WIDTH_PX).ceil() as usize;
        // The multiply scattered annulus starts two pixels outside the
        // singly scattered disk and ends two pixels inside the detector edge.
        let half_tan = 0.5 * n as f64 * px_tan;
        let annulus = (ss_max_tan + 2.0 * px_tan, half_tan - 2.0 * px_tan);
        if annulus.0 >= annulus.1 {
            return Err(format!(
                "no room for the annulus: the singly scattered disk (tan {ss_max_tan:.3}) fills the field of view (tan {half_tan:.3})"
            ));
        }
        let idx = Index { rings };
        let mut ring = vec![None; n * n];
        let mut annulus_weights = vec![Vec::new(); n * n];
        for row in 0..n {
            for col in 0..n {
                let p = row * n + col;
                let (x, y) = Self::centre_tan(n, px_tan, row, col);
                let r_px = x.hypot(y) / px_tan;
                let k = (r_px / RING_WIDTH_PX) as usize;
                if k < rings {
                    ring[p] = Some(k);
                }
                // ∫ f(φ) dA / A_pixel over the pixel's part in the annulus.
                let mut w = [0.0; 5 + SECTORS];
                for i in 0..SUB {
                    for j in 0..SUB {
                        let sx = x + ((j as f64 + 0.5) / SUB as f64 - 0.5) * px_tan;
                        let sy = y - ((i as f64 + 0.5) / SUB as f64 - 0.5) * px_tan;
                        let r = sx.hypot(sy);
                        if r < annulus.0 || r >= annulus.1 {
                            continue;
                        }
                        let phi = sy.atan2(sx) - chi_rad;
                        let f = [1.0, (2.0 * phi).cos(), (2.0 * phi).sin(), (4.0 * phi).cos(), (4.0 * phi).sin()];
                        for (a, b) in w.iter_mut().zip(f) {
                            *a += b;
                        }
                        let s = (phi.rem_euclid(2.0 * PI) / (2.0 * PI) * SECTORS as f64) as usize;
                        w[5 + s.min(SECTORS - 1)] += 1.0;
                    }
                }
                let norm = 1.0 / (SUB * SUB) as f64;
                for (k, &v) in w.iter().enumerate() {
                    if v != 0.0 {
                        let f = if k < 5 { idx.fourier(k) } else { idx.sector(k - 5) };
                        annulus_weights[p].push((f, v * norm));
                    }
                }
            }
        }
        Ok(Layout {
            n,
            pitch_m,
            image_distance_m,
            rows,
            ring,
            rings,
            centre_pixel: (n / 2) * n + n / 2,
            annulus,
            annulus_weights,
        })
    }

    /// Image-plane position of a pixel centre as tangents (x right, y up).
    fn centre_tan(n: usize, px_tan: f64, row: usize, col: usize) -> (f64, f64) {
        let half = 0.5 * n as f64;
        ((col as f64 + 0.5 - half) * px_tan, (half - row as f64 - 0.5) * px_tan)
    }

    fn channel(&self, c: usize, s: &Stokes) -> f64 {
        self.rows[c].iter().zip(s).map(|(a, b)| a * b).sum()
    }
}

/// The output sink: gated Stokes images of order 1 and of all orders, and
/// per-history sums (with their squares) of every functional checked.
struct Fig7Sink<'a> {
    layout: &'a Layout,
    idx: Index,
    /// Fraction of each time bin inside the camera's gate.
    gate: Vec<f64>,
    single: Vec<Stokes>,
    all: Vec<Stokes>,
    /// Per pixel and channel, the sum of squares of each history's
    /// single-scattering energy, and this history's part so far.
    single_sq: Vec<[f64; 4]>,
    single_current: Vec<[f64; 4]>,
    touched: Vec<usize>,
    current: Vec<f64>,
    sum: Vec<f64>,
    sum_sq: Vec<f64>,
}

impl<'a> Fig7Sink<'a> {
    fn new(scene: &Scene, layout: &'a Layout) -> Self {
        let tb = scene.time_bins;
        let (g0, g1) = (scene.camera.gate.delay_s, scene.camera.gate.delay_s + scene.camera.gate.width_s);
        let gate = (0..tb.bins)
            .map(|b| {
                let b0 = tb.start_s + b as f64 * tb.bin_width_s;
                ((g1.min(b0 + tb.bin_width_s) - g0.max(b0)) / tb.bin_width_s).clamp(0.0, 1.0)
            })
            .collect();
        let idx = Index { rings: layout.rings };
        let k = idx.len();
        let pixels = layout.n * layout.n;
        Fig7Sink {
            layout,
            idx,
            gate,
            single: vec![[0.0; 4]; pixels],
            all: vec![[0.0; 4]; pixels],
            single_sq: vec![[0.0; 4]; pixels],
            single_current: vec![[0.0; 4]; pixels],
            touched: Vec::new(),
            current: vec![0.0; k],
            sum: vec![0.0; k],
            sum_sq: vec![0.0; k],
        }
    }

    /// Standard error of functional `k` over `photons` independent histories.
    fn stderr(&self, k: usize, photons: u64) -> f64 {
        tally_stderr(self.sum[k], self.sum_sq[k], photons)
    }
}

/// √(Σx² − (Σx)²/n) · √(n/(n−1)): the standard error of a sum over n
/// independent histories.
fn tally_stderr(sum: f64, sum_sq: f64, photons: u64) -> f64 {
    let n = photons as f64;
    ((sum_sq - sum * sum / n).max(0.0) * n / (n - 1.0)).sqrt()
}

impl OutputSink for Fig7Sink<'_> {
    fn record(&mut self, d: &Detection) {
        let g = self.gate[d.bin as usize];
        if g == 0.0 {
            return;
        }
        let p = d.pixel as usize;
        let s = d.stokes_j.map(|x| x * g);
        let l = self.layout;
        for (a, b) in self.all[p].iter_mut().zip(s) {
            *a += b;
        }
        if d.order == 1 {
            for (a, b) in self.single[p].iter_mut().zip(s) {
                *a += b;
            }
            if self.single_current[p] == [0.0; 4] {
                self.touched.push(p);
            }
            for c in 0..4 {
                let v = l.channel(c, &s);
                self.single_current[p][c] += v;
                if let Some(k) = l.ring[p] {
                    self.current[self.idx.ring(k, c)] += v;
                }
            }
            self.current[self.idx.ss_total()] += s[0];
            if p == l.centre_pixel {
                for c in 0..4 {
                    self.current[self.idx.centre(c)] += l.channel(c, &s);
                }
            }
        }
        if !l.annulus_weights[p].is_empty() {
            let crossed = l.channel(CROSSED, &s);
            for &(k, w) in &l.annulus_weights[p] {
                self.current[k] += w * crossed;
            }
        }
    }

    fn end_history(&mut self) {
        for p in self.touched.drain(..) {
            for (q, c) in self.single_sq[p].iter_mut().zip(&mut self.single_current[p]) {
                *q += *c * *c;
                *c = 0.0;
            }
        }
        for ((c, s), q) in self.current.iter_mut().zip(&mut self.sum).zip(&mut self.sum_sq) {
            if *c != 0.0 {
                *s += *c;
                *q += *c * *c;
                *c = 0.0;
            }
        }
    }
}

/// The analytic single-scattering image of each channel, J per pixel: the
/// lidar equation for a pencil beam of energy E along the axis, seen
/// through an aperture of radius a focused at infinity (paper, section 2;
/// e.g. Measures, "Laser remote sensing", eq. 7.5, for the form). A pixel
/// direction at angle α off axis sees the light scattered at θ = π − α by
/// the beam at ranges r with r·tan α ≤ a (the ray must pass the aperture),
///
///   E_c = E ∫_pixel dΩ ∫ σ_s e^{−σ(r − z₁)(1 + 1/cos α)} [R_c · F(θ) S₀](φ) dr,
///
/// with F the cloud's normalized Mie phase matrix (sr⁻¹), the Stokes vector
/// carried from the beam's frame into the scattering plane (azimuth φ) and
/// out into the detector frame, R_c the channel's analyzer row, and the
/// range integral done in closed form for the uniform cloud. Pixels are
/// integrated on SUB_PREDICTED² sub-directions (dΩ = cos³α dA / s_i²).
fn predicted_single(scene: &Scene, layout: &Layout) -> Result<Vec<[f64; 4]>, String> {
    let cloud = &scene.clouds[0];
    let ExtinctionProfile { shape: ProfileShape::Uniform, coeffs_per_m: [sigma, ..] } = cloud.profile else {
        return Err("the prediction needs a uniform cloud".into());
    };
    let (z1, z2) = (cloud.z_start_m, cloud.z_end_m);
    let phase = phase::build(&cloud.phase);
    let source = &scene.sources[0];
    let Emitter::Beam { position, direction: d0, .. } = source.emitter else { return Err("the source must be a beam".into()) };
    let cam = &scene.camera;
    if position.distance(cam.position) > 1e-9 || d0.dot(cam.forward) < 1.0 - 1e-12 || cam.focus_distance_m.is_finite() {
        return Err("the prediction needs a beam from the lens centre along the axis and focus at infinity".into());
    }
    let a = 0.5 * cam.aperture_diameter_m;
    let m0 = stokes::perpendicular_part(source.polarization_axis, d0);
    let n0 = d0.cross(m0);
    let s0 = source.stokes;
    let px_tan = layout.pitch_m / layout.image_distance_m;
    let n = layout.n;
    let mut out = vec![[0.0; 4]; n * n];
    for row in 0..n {
        for col in 0..n {
            let (x, y) = Layout::centre_tan(n, px_tan, row, col);
            let mut acc = [0.0; 4];
            for i in 0..SUB_PREDICTED {
                for j in 0..SUB_PREDICTED {
                    let tx = x + ((j as f64 + 0.5) / SUB_PREDICTED as f64 - 0.5) * px_tan;
                    let ty = y - ((i as f64 + 0.5) / SUB_PREDICTED as f64 - 0.5) * px_tan;
                    let tan_a = tx.hypot(ty);
                    let r_max = if tan_a > 0.0 { (a / tan_a).min(z2) } else { z2 };
                    if r_max <= z1 {
                        continue;
                    }
                    let cos_a = 1.0 / (1.0 + tan_a * tan_a).sqrt();
                    let k = 1.0 + 1.0 / cos_a;
                    let range_integral = cloud.single_scattering_albedo * -(-sigma * k * (r_max - z1)).exp_m1() / k;
                    let d_omega = cos_a.powi(3) * (px_tan / SUB_PREDICTED as f64).powi(2);
                    // The light travels back along d1 = −u, u the pixel direction.
                    let u = (cam.forward + cam.right * tx + cam.up * ty).normalize();
                    let s_det = scattered_stokes(phase.as_ref(), d0, m0, n0, s0, -u, cam.right, cam.up);
                    for (c, v) in acc.iter_mut().enumerate() {
                        *v += source.energy_j * range_integral * d_omega * layout.channel(c, &s_det);
                    }
                }
            }
            out[row * n + col] = acc;
        }
    }
    Ok(out)
}

/// Stokes vector (detector frame, sr⁻¹) of light of Stokes `s0` moving
/// along `d0` (reference `m0`, `n0 = d0 × m0`) scattered into `d1`: rotation
/// into the scattering plane, the phase matrix (Hovenier & van der Mee
/// 1983), the reference turned with the direction, then the detector frame
/// of docs/outputs.md (Q along `right`, U at 45° toward `up`).
#[allow(clippy::too_many_arguments)]
fn scattered_stokes(p: &dyn PhaseFunction, d0: DVec3, m0: DVec3, n0: DVec3, s0: Stokes, d1: DVec3, right: DVec3, up: DVec3) -> Stokes {
    let mu = d0.dot(d1).clamp(-1.0, 1.0);
    let in_plane = d1 - d0 * mu;
    let m_plane = if in_plane.length() > 1e-12 { in_plane.normalize() } else { m0 };
    let s1 = stokes::rotate_reference(s0, m_plane.dot(n0).atan2(m_plane.dot(m0)));
    // Written out from the elements rather than through `PhaseMatrix::apply`,
    // so that the prediction shares only the tabulated elements with the engine.
    let f = p.matrix(mu);
    let s2 = [
        f.f11 * s1[0] + f.f12 * s1[1],
        f.f12 * s1[0] + f.f22 * s1[1],
        f.f33 * s1[2] + f.f34 * s1[3],
        -f.f34 * s1[2] + f.f44 * s1[3],
    ];
    let sin_t = (1.0 - mu * mu).max(0.0).sqrt();
    let m2 = stokes::perpendicular_part(m_plane * mu - d0 * sin_t, d1);
    let a = stokes::perpendicular_part(right, d1);
    let mut s = stokes::rotate_reference(s2, stokes::reference_angle(d1, m2, a));
    if d1.cross(a).dot(up) < 0.0 {
        s[2] = -s[2];
        s[3] = -s[3];
    }
    s
}

/// Tangent of the largest angle off axis at which the camera sees singly
/// scattered light: a / z₁ (the near edge of the cloud).
fn single_scattering_tan(scene: &Scene) -> f64 {
    0.5 * scene.camera.aperture_diameter_m / scene.clouds[0].z_start_m
}

/// Checks that the gate and the time window hold every singly scattered
/// arrival, so that the prediction needs no gate edge.
fn check_gate_covers(scene: &Scene, ss_tan: f64) -> Result<(), String> {
    let source = &scene.sources[0];
    let width_s = match source.pulse {
        PulseShape::Rectangular { width_s } => width_s,
        _ => return Err("the prediction needs a rectangular pulse".into()),
    };
    let cloud = &scene.clouds[0];
    let v = scene.medium.speed_m_per_s();
    let cos_max = 1.0 / (1.0 + ss_tan * ss_tan).sqrt();
    let first_s = source.delay_s + 2.0 * cloud.z_start_m / v;
    let last_s = source.delay_s + width_s + cloud.z_end_m * (1.0 + 1.0 / cos_max) / v;
    let g = scene.camera.gate;
    if first_s < g.delay_s.max(scene.time_bins.start_s) || last_s > (g.delay_s + g.width_s).min(scene.time_bins.end_s()) {
        return Err(format!("the gate must hold the single-scattering returns, {:.2} to {:.2} ns", first_s * 1e9, last_s * 1e9));
    }
    Ok(())
}

/// Shell width (pixels) and sectors of the polar cells the anisotropy
/// picture averages over: per pixel the halo is too noisy to show a 13 %
/// modulation.
const CELL_SHELL_PX: f64 = 3.0;
const CELL_SECTORS: usize = 24;

/// The image averaged over polar cells about the beam (CELL_SHELL_PX wide,
/// 360°/CELL_SECTORS), each cell relative to the mean of its shell, minus 1:
/// what is left of the image after its radial profile, here the four-fold
/// pattern. Cell boundaries go by pixel centres.
fn relative_to_shell_mean(values: &[f64], n: usize) -> Vec<f64> {
    let cell = |p: usize| {
        let (x, y) = Layout::centre_tan(n, 1.0, p / n, p % n);
        let shell = (x.hypot(y) / CELL_SHELL_PX) as usize;
        let sector = (y.atan2(x).rem_euclid(2.0 * PI) / (2.0 * PI) * CELL_SECTORS as f64) as usize;
        (shell, sector.min(CELL_SECTORS - 1))
    };
    let shells = n; // radii stay below n/√2 pixels
    let mut cells = vec![(0.0, 0usize); shells * CELL_SECTORS];
    let mut shell_sum = vec![(0.0, 0usize); shells];
    for (p, v) in values.iter().enumerate() {
        let (sh, se) = cell(p);
        cells[sh * CELL_SECTORS + se].0 += v;
        cells[sh * CELL_SECTORS + se].1 += 1;
        shell_sum[sh].0 += v;
        shell_sum[sh].1 += 1;
    }
    (0..values.len())
        .map(|p| {
            let (sh, se) = cell(p);
            let (c, s) = (cells[sh * CELL_SECTORS + se], shell_sum[sh]);
            let shell_mean = s.0 / s.1 as f64;
            if shell_mean > 0.0 && c.1 > 0 { c.0 / c.1 as f64 / shell_mean - 1.0 } else { 0.0 }
        })
        .collect()
}

fn image(name: &str, caption: String, layout: &Layout, values: Vec<f64>, fov_mrad: f64) -> ImagePanel {
    ImagePanel {
        name: name.into(),
        caption,
        width: layout.n,
        height: layout.n,
        values,
        unit: "J".into(),
        tone: Tone::Intensity,
        fov_mrad,
    }
}

fn check(what: &str, expected: String, measured: String, holds: bool) -> Check {
    Check { what: what.into(), expected, measured, holds }
}

/// Renders the scene, separates single scattering, and compares.
pub fn run(size: &Size) -> Result<FigureReport, String> {
    let (wall0, cpu0) = (Instant::now(), process_cpu_s());
    let scene = undique::scene::parse_scene_str(SCENE_TOML, SCENE_PATH).map_err(|e| e.to_string())?;
    if scene.sources.len() != 1 || scene.clouds.len() != 1 {
        return Err("figure 7 wants one beam and one cloud".into());
    }
    let ss_tan = single_scattering_tan(&scene);
    check_gate_covers(&scene, ss_tan)?;
    let layout = Layout::new(&scene, ss_tan)?;
    let predicted = predicted_single(&scene, &layout)?;
    let mut sink = Fig7Sink::new(&scene, &layout);
    let opts = RenderOptions { photons: size.photons, seed: size.seed, threads: None };
    let result = render_with(&scene, &opts, Mode::SemiAnalytic(ApertureSampling::Auto), &mut [&mut sink], None).map_err(|e| e.to_string())?;
    let photons = result.photons;
    let idx = &sink.idx;
    let fov_mrad = scene.camera.fov_rad() * 1e3;
    let mut checks = Vec::new();

    // Single scattering, ring by ring and channel by channel: z-scores.
    let mut ring_pred = vec![[0.0; 4]; layout.rings];
    for (p, pr) in predicted.iter().enumerate() {
        if let Some(k) = layout.ring[p] {
            for c in 0..4 {
                ring_pred[k][c] += pr[c];
            }
        }
    }
    let (mut worst_z, mut chi2, mut dof) = (0.0f64, 0.0, 0);
    let mut worst_at = String::new();
    for (k, pred) in ring_pred.iter().enumerate() {
        for c in 0..4 {
            let (m, e) = (sink.sum[idx.ring(k, c)], sink.stderr(idx.ring(k, c), photons));
            if pred[c] == 0.0 && m == 0.0 {
                continue;
            }
            let z = (m - pred[c]) / e.max(1e-300);
            chi2 += z * z;
            dof += 1;
            if z.abs() > worst_z.abs() {
                worst_z = z;
                worst_at = format!("ring {k}, {}", CHANNELS[c].0);
            }
        }
    }
    checks.push(check(
        "single scattering: each channel's energy in each ring of the image vs the lidar equation with the Mie phase matrix",
        format!("every |z| < 4 over {dof} ring×channel sums"),
        format!("max |z| = {:.2} ({worst_at}), χ²/dof = {:.2}", worst_z.abs(), chi2 / dof.max(1) as f64),
        worst_z.abs() < 4.0,
    ));
    // Pixel by pixel: χ² over every pixel and channel of the disk. With
    // about 3 000 terms, max |z| < 5 fails by chance once in about 600 runs
    // and χ² stays within 4σ (4√(2 dof)) of dof.
    let (mut worst_z, mut chi2, mut dof) = (0.0f64, 0.0, 0usize);
    for (p, pred) in predicted.iter().enumerate() {
        if layout.ring[p].is_none() || pred[0] <= 0.0 {
            continue;
        }
        let measured = sink.single[p];
        for (c, (&expected, &sum_sq)) in pred.iter().zip(&sink.single_sq[p]).enumerate() {
            let m = layout.channel(c, &measured);
            let e = tally_stderr(m, sum_sq, photons);
            if e <= 0.0 {
                continue;
            }
            let z = (m - expected) / e;
            chi2 += z * z;
            dof += 1;
            worst_z = worst_z.max(z.abs());
        }
    }
    let chi2_sigma = (chi2 - dof as f64) / (2.0 * dof as f64).sqrt();
    checks.push(check(
        "single scattering: each channel pixel by pixel vs the lidar equation",
        format!("χ² within 4σ of its {dof} degrees of freedom, every |z| < 5"),
        format!("χ²/dof = {:.3} ({chi2_sigma:+.1}σ), max |z| = {worst_z:.2}", chi2 / dof.max(1) as f64),
        chi2_sigma.abs() < 4.0 && worst_z < 5.0 && dof > 0,
    ));
    let ss_pred: f64 = predicted.iter().map(|s| s[0]).sum();
    let (ss_m, ss_e) = (sink.sum[idx.ss_total()], sink.stderr(idx.ss_total(), photons));
    let z = (ss_m - ss_pred) / ss_e;
    checks.push(check(
        "single scattering: total energy in the gate vs the lidar equation",
        format!("{ss_pred:.4e} J (|z| < 4)"),
        format!("{ss_m:.4e} ± {ss_e:.1e} J (z = {z:.2})"),
        z.abs() < 4.0,
    ));
    let cp = layout.centre_pixel;
    let (cx_m, cx_e) = (sink.sum[idx.centre(CROSSED)], sink.stderr(idx.centre(CROSSED), photons));
    let ct_m = sink.sum[idx.centre(0)];
    let z = (cx_m - predicted[cp][CROSSED]) / cx_e.max(1e-300);
    checks.push(check(
        "single scattering: crossed channel at exact backscatter (the centre pixel), F33(180°) = −F11(180°)",
        format!("crossed/total = {:.2e} (pixel-averaged prediction; |z| < 4)", predicted[cp][CROSSED] / predicted[cp][0]),
        format!("{:.2e} ± {:.1e} (z = {z:.2} on the crossed energy itself)", cx_m / ct_m, cx_e / ct_m),
        z.abs() < 4.0 && cx_m / ct_m < 0.01,
    ));

    // Multiple scattering: the crossed image's azimuthal Fourier components.
    let f = |k: usize| (sink.sum[idx.fourier(k)], sink.stderr(idx.fourier(k), photons));
    let a0 = f(0).0;
    let zs: Vec<f64> = (1..5).map(|k| f(k).0 / f(k).1.max(1e-300)).collect();
    let (tan0, tan1) = layout.annulus;
    let annulus = format!("annulus {:.0}–{:.0} mrad", tan0.atan() * 1e3, tan1.atan() * 1e3);
    checks.push(check(
        &format!("multiple scattering, crossed channel, {annulus}: cos 4φ component (φ from the polarization axis), lobes at 45°"),
        "negative, |z| > 4".into(),
        format!("c4/a0 = {:.3} (z = {:.1})", f(3).0 / a0, zs[2]),
        zs[2] < -4.0,
    ));
    checks.push(check(
        &format!("multiple scattering, crossed channel, {annulus}: sin 4φ, cos 2φ, sin 2φ components"),
        "each |z| < 4".into(),
        format!(
            "s4/a0 = {:.4} (z = {:.2}), c2/a0 = {:.4} (z = {:.2}), s2/a0 = {:.4} (z = {:.2})",
            f(4).0 / a0,
            zs[3],
            f(1).0 / a0,
            zs[0],
            f(2).0 / a0,
            zs[1]
        ),
        zs[3].abs() < 4.0 && zs[0].abs() < 4.0 && zs[1].abs() < 4.0,
    ));

    // Images: the four channels of the singly scattered light and of all of it.
    let mut images = Vec::new();
    let channel_image = |v: &[Stokes], c: usize| v.iter().map(|s| layout.channel(c, s)).collect::<Vec<_>>();
    for (c, (name, _)) in CHANNELS.iter().enumerate() {
        images.push(image(
            &format!("fig7_single_{name}"),
            format!("single scattering, {name} channel, {photons} photons"),
            &layout,
            channel_image(&sink.single, c),
            fov_mrad,
        ));
    }
    for (c, (name, _)) in CHANNELS.iter().enumerate() {
        images.push(image(
            &format!("fig7_multiple_{name}"),
            format!("all orders of scattering, {name} channel, {photons} photons"),
            &layout,
            channel_image(&sink.all, c),
            fov_mrad,
        ));
    }
    let higher: Vec<f64> = sink.all.iter().zip(&sink.single).map(|(a, s)| layout.channel(CROSSED, a) - layout.channel(CROSSED, s)).collect();
    let anisotropy = relative_to_shell_mean(&higher, layout.n);
    images.push(image(
        "fig7_multiple_only_crossed",
        format!("orders 2 and up alone, crossed channel, {photons} photons"),
        &layout,
        higher,
        fov_mrad,
    ));
    images.push(ImagePanel {
        tone: Tone::Signed,
        unit: "".into(),
        ..image(
            "fig7_multiple_crossed_anisotropy",
            format!(
                "orders 2 and up, crossed channel in polar cells (15 mrad × {}°) relative to its mean at the same angle off the beam, minus 1, {photons} photons",
                360 / CELL_SECTORS
            ),
            &layout,
            anisotropy,
            fov_mrad,
        )
    });
    for (c, (name, _)) in CHANNELS.iter().enumerate() {
        images.push(image(
            &format!("fig7_predicted_single_{name}"),
            format!("single scattering, {name} channel: the lidar equation with the Mie phase matrix"),
            &layout,
            predicted.iter().map(|s| s[c]).collect(),
            fov_mrad,
        ));
    }

    // Plots: the crossed profile around the annulus, and the rings.
    let sector_deg: Vec<f64> = (0..SECTORS).map(|s| (s as f64 + 0.5) * 360.0 / SECTORS as f64).collect();
    let sectors: Vec<(f64, f64)> = (0..SECTORS).map(|s| (sink.sum[idx.sector(s)], sink.stderr(idx.sector(s), photons))).collect();
    let mean_sector = a0 / SECTORS as f64;
    let fit: Vec<f64> = sector_deg
        .iter()
        .map(|&deg| {
            let phi = deg.to_radians();
            let (c2, s2, c4, s4) = (f(1).0, f(2).0, f(3).0, f(4).0);
            mean_sector * (1.0 + 2.0 * (c2 * (2.0 * phi).cos() + s2 * (2.0 * phi).sin() + c4 * (4.0 * phi).cos() + s4 * (4.0 * phi).sin()) / a0)
        })
        .collect();
    let profile = PlotPanel {
        name: "fig7_crossed_azimuth".into(),
        plot: LinePlot {
            title: format!("Crossed channel with multiple scattering, {annulus}"),
            x_label: "azimuth from the polarization axis (deg)".into(),
            y_label: "energy per 15° sector (J)".into(),
            log_y: false,
            y_from_zero: false,
            series: vec![
                Series { label: "Monte Carlo".into(), x: sector_deg.clone(), y: sectors.iter().map(|s| s.0).collect(), y_err: Some(sectors.iter().map(|s| s.1).collect()) },
                Series { label: "Fourier terms up to 4φ".into(), x: sector_deg, y: fit, y_err: None },
            ],
            markers: vec![(45.0, "45°".into()), (135.0, "135°".into()), (225.0, "225°".into()), (315.0, "315°".into())],
        },
    };
    let ring_mrad: Vec<f64> = (0..layout.rings).map(|k| ((k as f64 + 0.5) * RING_WIDTH_PX * layout.pitch_m / layout.image_distance_m).atan() * 1e3).collect();
    let mut ring_series = Vec::new();
    for (c, (name, _)) in CHANNELS.iter().enumerate() {
        ring_series.push(Series {
            label: format!("{name} (Monte Carlo)"),
            x: ring_mrad.clone(),
            y: (0..layout.rings).map(|k| sink.sum[idx.ring(k, c)]).collect(),
            y_err: Some((0..layout.rings).map(|k| sink.stderr(idx.ring(k, c), photons)).collect()),
        });
        ring_series.push(Series { label: format!("{name} (lidar equation)"), x: ring_mrad.clone(), y: ring_pred.iter().map(|p| p[c]).collect(), y_err: None });
    }
    let rings = PlotPanel {
        name: "fig7_single_rings".into(),
        plot: LinePlot {
            title: "Single scattering by rings: Monte Carlo and the lidar equation".into(),
            x_label: "angle off the beam (mrad)".into(),
            y_label: "energy per ring (J)".into(),
            log_y: true,
            y_from_zero: false,
            series: ring_series,
            markers: vec![(ss_tan.atan() * 1e3, "a / z₁".into())],
        },
    };

    let notes = format!(
        "A pencil beam linearly polarized along x backscattered by a water aerosol, seen by a coaxial camera focused at \
         infinity through polarizers at 0° (principal), 45° and 90° (crossed) to the beam's polarization. Singly \
         scattered light only reaches the camera within a / z₁ = {:.0} mrad of the beam; at exact backscatter it keeps \
         the beam's polarization (F33 = −F11 at 180°: the crossed image is dark at the centre) and off axis its crossed \
         part grows as ½(F11 + F33) sin² 2φ, four lobes at 45° to the polarization. Multiple scattering fills the whole \
         field with a halo whose crossed part shows the same four-leaf pattern, weaker: its cos 4φ term is {:.0} % of its \
         mean in the {annulus}, which the polar-cell anisotropy picture brings out.",
        ss_tan.atan() * 1e3,
        -200.0 * f(3).0 / a0
    );
    Ok(FigureReport {
        id: "fig7",
        title: "Polarized source reflected by aerosols (paper, Fig. 7)".into(),
        scenes: vec![PathBuf::from(SCENE_PATH)],
        photons,
        cpu_s: process_cpu_s() - cpu0,
        wall_s: wall0.elapsed().as_secs_f64(),
        images,
        plots: vec![profile, rings],
        checks,
        notes,
    })
}
