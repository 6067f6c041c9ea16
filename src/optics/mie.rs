//! Scattering by particles: Lorenz–Mie spheres over size distributions
//! (scatrs ensembles) and, through `optics::spheroid`, randomly oriented
//! spheroids; their cross sections, single-scattering albedo, asymmetry
//! parameter, backscatter and lidar ratio, and the tabulated phase matrix
//! the engine samples.
//!
//! Conventions. The particle index m = n + ik is absolute; with a host of
//! real index n_h the relative index is m/n_h and the size parameter
//! x = 2π n_h r/λ (λ in vacuum). Cross sections are per particle (for a
//! distribution, averaged over the number distribution). The backscatter
//! cross section is Bohren & Huffman's, C_back = 4π dC_sca/dΩ at 180°, so that
//! the volume backscatter coefficient is β_π = N·C_back/(4π) and the lidar
//! ratio S = σ_ext/β_π = 4π C_ext/C_back (sr). The phase matrix follows
//! `optics::greek` (signs as they stand in our Stokes frame).
//!
//! Size averages are scatrs' adaptive integration to a relative tolerance of
//! 10⁻⁴ (the narrow resonances of weakly absorbing droplets make tighter
//! tolerances cost minutes), with every Greek coefficient, which gives the
//! averaged phase matrix exactly at any angle. The table nodes are exact
//! values of that expansion on a grid refined until its interpolation
//! resolves the diffraction peak and the ripples (`greek::refined_table`):
//! for a 10 µm droplet at 532 nm, 11 000 nodes, and a cumulative F11·sin θ
//! within 5·10⁻⁶ of the exact one.

use super::distribution;
use super::greek;
use super::phase::{PhaseFunction, PhaseMatrix};
use super::table::PhaseTable;
use crate::numbers::fmt_num;
use crate::scene::{ParticleShape, ParticleSpec, SizeDistribution};
use num_complex::Complex;
use scatrs::ensemble::{self, EnsembleOptions, GreekOrder};
use scatrs::mie::{GreekCoefficients, Mie, MieOptions, Normalization, PhaseBuffers};
use std::f64::consts::PI;
use std::sync::{Arc, Mutex};

/// Relative tolerance of scatrs' size integration.
pub const ENSEMBLE_RTOL: f64 = 1e-4;
/// The largest size parameter a phase table is built for (at the upper end
/// of the size distribution, where 10⁻⁶ of the projected area remains). The
/// Greek expansion of such a sphere takes seconds.
pub const MAX_TABLE_SIZE_PARAMETER: f64 = 1e4;
/// Tail of the projected area beyond the size checked against that limit.
const AREA_TAIL: f64 = 1e-6;
/// Built optics kept for reuse (validation builds them, the engine reuses).
const CACHE_SIZE: usize = 8;
/// Probe angles for the table's interpolation error, degrees.
const PROBE_DEG: [f64; 12] = [0.05, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 30.0, 60.0, 90.0, 140.0, 179.0];

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OpticsError {
    #[error("{0}")]
    Invalid(String),
    #[error("scatrs: {0}")]
    Scatrs(#[from] scatrs::Error),
}

/// A scatrs error about a scene's particles in the scene's terms. scatrs
/// works in µm inside the medium and prints its numbers in full
/// (`at wavelength 5.318441696582901e-1, radius ...`); the user gave a
/// vacuum wavelength in nm and radii in µm.
pub(crate) fn in_scene_terms(e: scatrs::Error, spec: &ParticleSpec) -> OpticsError {
    let (what, detail) = match &e {
        scatrs::Error::OutsideValidatedDomain(s) => ("are outside the domain where scatrs' solution is validated", s.clone()),
        scatrs::Error::InvalidInput(s) => ("cannot be computed", s.clone()),
        scatrs::Error::NotConverged { achieved, requested } => (
            "did not converge",
            format!("relative error {} for {} asked", fmt_num(*achieved), fmt_num(*requested)),
        ),
        _ => ("cannot be computed", e.to_string()),
    };
    let vacuum_nm = fmt_num(spec.wavelength_m * 1e9);
    let detail = match at_wavelength_radius(&detail) {
        Some((medium_um, radius_um, rest)) => format!(
            "radius {} µm at {vacuum_nm} nm ({} nm in the medium): {}",
            fmt_num(radius_um),
            fmt_num(medium_um * 1e3),
            tidy_numbers(rest)
        ),
        None => format!("at {vacuum_nm} nm: {}", tidy_numbers(&detail)),
    };
    OpticsError::Invalid(format!("the particles {what}: {detail}"))
}

/// Splits scatrs' "at wavelength W, radius R: rest" (W, R in µm).
fn at_wavelength_radius(s: &str) -> Option<(f64, f64, &str)> {
    let s = s.strip_prefix("at wavelength ")?;
    let (w, s) = s.split_once(", radius ")?;
    let (r, rest) = s.split_once(": ")?;
    Some((w.trim().parse().ok()?, r.trim().parse().ok()?, rest))
}

/// `s` with every plain number in it printed by [`fmt_num`].
fn tidy_numbers(s: &str) -> String {
    s.split(' ')
        .map(|word| {
            let core = word.trim_start_matches('(').trim_end_matches([',', ';', ':', ')']);
            match core.parse::<f64>() {
                Ok(x) if core.bytes().any(|b| b.is_ascii_digit()) => word.replacen(core, &fmt_num(x), 1),
                _ => word.to_string(),
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// Efficiencies of one sphere (cross sections over πr²).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Efficiencies {
    pub q_ext: f64,
    pub q_sca: f64,
    pub q_abs: f64,
    pub q_back: f64,
    pub g: f64,
}

/// Efficiencies of a sphere of size parameter `x` and relative index `m`.
pub fn efficiencies(x: f64, m: Complex<f64>) -> Result<Efficiencies, OpticsError> {
    let mut mie = Mie::<f64>::new();
    let s = mie.compute(x, m, &MieOptions::new())?;
    let q = s.efficiencies();
    Ok(Efficiencies { q_ext: q.q_ext, q_sca: q.q_sca, q_abs: q.q_abs, q_back: q.q_back, g: q.g })
}

/// The normalized phase matrix (∫F11 dΩ = 1, sr⁻¹) of one sphere at the
/// cosines `mu`, directly from its amplitudes.
pub fn sphere_phase(x: f64, m: Complex<f64>, mu: &[f64]) -> Result<Vec<PhaseMatrix>, OpticsError> {
    let mut mie = Mie::<f64>::new();
    let s = mie.compute(x, m, &MieOptions::new())?;
    let n = mu.len();
    let mut f = vec![vec![0.0; n]; 4];
    let [f11, f12, f33, f34] = f.as_mut_slice() else { unreachable!() };
    s.phase_matrix(mu, Normalization::Normalized, PhaseBuffers { f11, f12, f33, f34 })?;
    let c = 1.0 / (4.0 * PI);
    Ok((0..n)
        .map(|j| PhaseMatrix {
            f11: c * f[0][j],
            f12: c * f[1][j],
            f22: c * f[0][j],
            f33: c * f[2][j],
            f34: c * f[3][j],
            f44: c * f[2][j],
        })
        .collect())
}

/// The size-averaged scalars of a sphere ensemble, per particle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnsembleSummary {
    pub c_ext_m2: f64,
    pub c_sca_m2: f64,
    pub c_abs_m2: f64,
    pub c_back_m2: f64,
    pub g: f64,
    pub ssa: f64,
    pub lidar_ratio_sr: f64,
    pub effective_radius_m: f64,
    pub mean_area_m2: f64,
    pub converged: bool,
}

/// Averages spheres over `spec`'s distribution with the phase matrix at the
/// cosines `mu` only (exact there, no table): for `undique mie`.
pub fn ensemble_at(spec: &ParticleSpec, mu: &[f64]) -> Result<(EnsembleSummary, Vec<PhaseMatrix>), OpticsError> {
    let m = relative(spec);
    let wavelength_um = spec.wavelength_m * 1e6 / spec.medium_index;
    let dist = distribution::to_scatrs(&spec.distribution);
    let options = EnsembleOptions::new().with_rtol(ENSEMBLE_RTOL).with_mu(mu.to_vec());
    let results = ensemble::compute(&dist, &[wavelength_um], &[m], &options).map_err(|e| in_scene_terms(e, spec))?;
    let r = results.into_iter().next().ok_or_else(|| OpticsError::Invalid("no ensemble result".into()))?;
    let v = &r.values;
    let um2 = 1e-12;
    let summary = EnsembleSummary {
        c_ext_m2: v.c_ext * um2,
        c_sca_m2: v.c_sca * um2,
        c_abs_m2: v.c_abs * um2,
        c_back_m2: v.c_back * um2,
        g: v.g,
        ssa: v.ssa,
        lidar_ratio_sr: v.lidar_ratio,
        effective_radius_m: v.effective_radius * 1e-6,
        mean_area_m2: v.mean_area * um2,
        converged: r.converged,
    };
    let c = 1.0 / (4.0 * PI);
    let phase = match &v.phase {
        Some(f) => (0..mu.len())
            .map(|j| PhaseMatrix {
                f11: c * f.f11[j],
                f12: c * f.f12[j],
                f22: c * f.f11[j],
                f33: c * f.f33[j],
                f34: c * f.f34[j],
                f44: c * f.f33[j],
            })
            .collect(),
        None => Vec::new(),
    };
    Ok((summary, phase))
}

/// Everything a cloud of particles delivers.
#[derive(Clone, Debug)]
pub struct ParticleOptics {
    pub description: String,
    /// Per-particle cross sections, m².
    pub c_ext_m2: f64,
    pub c_sca_m2: f64,
    pub c_abs_m2: f64,
    pub c_back_m2: f64,
    pub ssa: f64,
    /// Asymmetry parameter of the exact (expanded) phase function.
    pub g: f64,
    /// 4π C_ext/C_back, sr.
    pub lidar_ratio_sr: f64,
    /// Linear depolarization ratio (F11 − F22)/(F11 + F22) at 180°.
    pub depolarization_180: f64,
    /// ⟨r³⟩/⟨r²⟩, ⟨πr²⟩, ⟨4πr³/3⟩.
    pub effective_radius_m: f64,
    pub mean_area_m2: f64,
    pub mean_volume_m3: f64,
    pub relative_index: Complex<f64>,
    /// Size parameter at the upper end of the distribution.
    pub size_parameter_max: f64,
    /// Whether the size integration met its tolerance.
    pub converged: bool,
    pub greek: GreekCoefficients<f64>,
    pub table: PhaseTable,
    /// max |C_table − C_exact| at the probe angles.
    pub table_cumulative_error: f64,
}

impl ParticleOptics {
    /// Extinction coefficient of `number_density_per_m3` particles, m⁻¹.
    pub fn extinction_per_m(&self, number_density_per_m3: f64) -> f64 {
        number_density_per_m3 * self.c_ext_m2
    }

    /// β_π = N·C_back/(4π), m⁻¹ sr⁻¹.
    pub fn backscatter_per_m_sr(&self, number_density_per_m3: f64) -> f64 {
        number_density_per_m3 * self.c_back_m2 / (4.0 * PI)
    }
}

/// Host-relative index and size parameter of radius `r_m`.
pub fn relative(spec: &ParticleSpec) -> Complex<f64> {
    Complex::new(spec.index_re, spec.index_im) / spec.medium_index
}

pub fn size_parameter(spec: &ParticleSpec, r_m: f64) -> f64 {
    2.0 * PI * spec.medium_index * r_m / spec.wavelength_m
}

/// Checks that a spec can be built at a reasonable cost, before computing.
pub fn check(spec: &ParticleSpec) -> Result<(), OpticsError> {
    let (_, hi) = distribution::area_range(&spec.distribution, AREA_TAIL);
    let x = size_parameter(spec, hi);
    if x.is_nan() || x > MAX_TABLE_SIZE_PARAMETER {
        return Err(OpticsError::Invalid(format!(
            "the particles reach size parameter {} (radius {} µm at {} nm); phase tables are built up to {MAX_TABLE_SIZE_PARAMETER:e}",
            fmt_num(x),
            fmt_num(hi * 1e6),
            fmt_num(spec.wavelength_m * 1e9)
        )));
    }
    Ok(())
}

static CACHE: Mutex<Vec<(ParticleSpec, Arc<ParticleOptics>)>> = Mutex::new(Vec::new());

/// The optics of `spec`, computed once and cached (the scene validation and
/// every render of the scene share them).
pub fn particle_optics(spec: &ParticleSpec) -> Result<Arc<ParticleOptics>, OpticsError> {
    if let Some(hit) = lock_cache().iter().find(|e| &e.0 == spec).map(|e| e.1.clone()) {
        return Ok(hit);
    }
    check(spec)?;
    let optics = Arc::new(match spec.shape {
        ParticleShape::Sphere => spheres(spec)?,
        ParticleShape::Spheroid { aspect_ratio } => super::spheroid::spheroids(spec, aspect_ratio)?,
    });
    let mut cache = lock_cache();
    if cache.len() >= CACHE_SIZE {
        cache.remove(0);
    }
    cache.push((spec.clone(), optics.clone()));
    Ok(optics)
}

fn lock_cache() -> std::sync::MutexGuard<'static, Vec<(ParticleSpec, Arc<ParticleOptics>)>> {
    CACHE.lock().unwrap_or_else(|e| e.into_inner())
}

fn spheres(spec: &ParticleSpec) -> Result<ParticleOptics, OpticsError> {
    let m = relative(spec);
    // scatrs works in any common length unit: µm, in the host medium.
    let wavelength_um = spec.wavelength_m * 1e6 / spec.medium_index;
    let dist = distribution::to_scatrs(&spec.distribution);
    let options = EnsembleOptions::new()
        .with_rtol(ENSEMBLE_RTOL)
        .with_greek(GreekOrder::All)
        .with_normalization(Normalization::Normalized);
    let results = ensemble::compute(&dist, &[wavelength_um], &[m], &options).map_err(|e| in_scene_terms(e, spec))?;
    let r = results.into_iter().next().ok_or_else(|| OpticsError::Invalid("no ensemble result".into()))?;
    let v = &r.values;
    let greek = v.greek.clone().ok_or_else(|| OpticsError::Invalid("no Greek coefficients".into()))?;
    let upper = r.ranges.iter().map(|p| p.1).fold(0.0, f64::max) * 1e-6;
    let um2 = 1e-12;
    let parts = Parts {
        c_ext_m2: v.c_ext * um2,
        c_sca_m2: v.c_sca * um2,
        c_back_m2: v.c_back * um2,
        effective_radius_m: v.effective_radius * 1e-6,
        mean_area_m2: v.mean_area * um2,
        mean_volume_m3: v.mean_volume * 1e-18,
        size_parameter_max: size_parameter(spec, upper),
        converged: r.converged,
    };
    let description = format!("mie({}, m={})", distribution::describe(&spec.distribution), index_text(spec));
    finish(description, spec, parts, greek)
}

/// The scalar outputs of an average, before the table is built.
pub(crate) struct Parts {
    pub c_ext_m2: f64,
    pub c_sca_m2: f64,
    pub c_back_m2: f64,
    pub effective_radius_m: f64,
    pub mean_area_m2: f64,
    pub mean_volume_m3: f64,
    pub size_parameter_max: f64,
    pub converged: bool,
}

pub(crate) fn index_text(spec: &ParticleSpec) -> String {
    let m = format!("{:.6}+{:.4e}i", spec.index_re, spec.index_im);
    if spec.index_source == "user" {
        m
    } else {
        format!("{m} {}", spec.index_source)
    }
}

/// Builds the table from normalized Greek coefficients and assembles the optics.
pub(crate) fn finish(
    description: String,
    spec: &ParticleSpec,
    p: Parts,
    greek: GreekCoefficients<f64>,
) -> Result<ParticleOptics, OpticsError> {
    let (theta, matrices) = greek::refined_table(&greek);
    let table = PhaseTable::new(&theta, &matrices).map_err(|e| OpticsError::Invalid(format!("phase table: {e}")))?;
    let table_cumulative_error = PROBE_DEG
        .iter()
        .map(|d| {
            let mu = d.to_radians().cos();
            (table.cumulative(mu) - greek::cumulative(&greek, mu)).abs()
        })
        .fold(0.0, f64::max);
    let back = greek::Evaluator::new(&greek).matrix(-1.0);
    let depolarization_180 = if back.f11 > 0.0 { (back.f11 - back.f22) / (back.f11 + back.f22) } else { 0.0 };
    let g = greek.alpha1.get(1).copied().unwrap_or(0.0) / 3.0;
    let c_abs_m2 = (p.c_ext_m2 - p.c_sca_m2).max(0.0);
    Ok(ParticleOptics {
        description,
        c_ext_m2: p.c_ext_m2,
        c_sca_m2: p.c_sca_m2,
        c_abs_m2,
        c_back_m2: p.c_back_m2,
        ssa: if p.c_ext_m2 > 0.0 { (p.c_sca_m2 / p.c_ext_m2).min(1.0) } else { 1.0 },
        g,
        lidar_ratio_sr: if p.c_back_m2 > 0.0 { 4.0 * PI * p.c_ext_m2 / p.c_back_m2 } else { f64::INFINITY },
        depolarization_180,
        effective_radius_m: p.effective_radius_m,
        mean_area_m2: p.mean_area_m2,
        mean_volume_m3: p.mean_volume_m3,
        relative_index: relative(spec),
        size_parameter_max: p.size_parameter_max,
        converged: p.converged,
        greek,
        table,
        table_cumulative_error,
    })
}

/// The engine's view of a particle cloud: its table.
#[derive(Debug, Clone)]
pub struct ParticlePhase {
    pub optics: Arc<ParticleOptics>,
}

impl PhaseFunction for ParticlePhase {
    fn matrix(&self, cos_theta: f64) -> PhaseMatrix {
        self.optics.table.matrix(cos_theta)
    }
    fn sample_cos_theta(&self, u: f64) -> f64 {
        self.optics.table.cos_theta_at(u)
    }
    fn asymmetry(&self) -> f64 {
        self.optics.table.asymmetry()
    }
    fn name(&self) -> String {
        self.optics.description.clone()
    }
    fn table(&self) -> Option<&PhaseTable> {
        Some(&self.optics.table)
    }
    fn cumulative(&self, cos_theta: f64) -> f64 {
        self.optics.table.cumulative(cos_theta)
    }
}

/// A sphere spec for tests and tools: monodisperse, in vacuum.
pub fn monodisperse(radius_m: f64, wavelength_m: f64, index: Complex<f64>) -> ParticleSpec {
    ParticleSpec {
        shape: ParticleShape::Sphere,
        distribution: SizeDistribution::Monodisperse { radius_m },
        wavelength_m,
        medium_index: 1.0,
        index_re: index.re,
        index_im: index.im,
        index_source: "user".into(),
    }
}
