//! Photon emission: laser beams (top-hat or Gaussian divergence, from a point
//! or a disk) and flat emitting patterns for passive imaging (uniform, bars,
//! Siemens star), with the pulse's time profile and its polarization.

use super::geometry::orthonormal_basis;
use super::stratify::{concentric_disk, Stratum};
use crate::optics::stokes::{self, Stokes};
use crate::scene::{BeamProfile, Emitter, PatternKind, PulseShape, Source};
use glam::DVec3;
use std::f64::consts::PI;

/// Full width at half maximum of a Gaussian over its standard deviation.
const FWHM_PER_SIGMA: f64 = 2.354_820_045_030_949;

/// A freshly emitted photon.
#[derive(Debug, Clone, Copy)]
pub struct Emission {
    pub position: DVec3,
    pub direction: DVec3,
    pub time_s: f64,
    pub stokes: Stokes,
    /// Stokes reference axis, ⊥ direction.
    pub reference: DVec3,
}

/// Sources of a scene, chosen per photon in proportion to their energy.
#[derive(Debug, Clone)]
pub struct SourceSet {
    sources: Vec<Source>,
    /// Per source, what its emission needs that does not change per photon.
    frames: Vec<EmitterFrame>,
    cumulative: Vec<f64>,
    pub total_energy_j: f64,
}

/// A beam's axis (normalized) completed to an orthonormal basis, and 1 − cos
/// of its half divergence (2 sin²(θ_half/2), without cancellation).
#[derive(Debug, Clone, Copy)]
struct EmitterFrame {
    axis: DVec3,
    e1: DVec3,
    e2: DVec3,
    one_minus_cos_half: f64,
}

impl EmitterFrame {
    fn new(source: &Source) -> Self {
        match &source.emitter {
            Emitter::Beam { direction, divergence_rad, .. } => {
                let axis = direction.normalize();
                let (e1, e2) = orthonormal_basis(axis);
                Self { axis, e1, e2, one_minus_cos_half: 2.0 * (0.25 * divergence_rad).sin().powi(2) }
            }
            Emitter::Pattern { .. } => Self { axis: DVec3::Z, e1: DVec3::X, e2: DVec3::Y, one_minus_cos_half: 0.0 },
        }
    }
}

/// SplitMix64 (Steele, Lea and Flood 2014): a bijective 64-bit mixer, for
/// deriving independent seeds and keys from one.
pub fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

/// A stream of uniform numbers in [0, 1).
pub trait Uniform {
    fn uniform(&mut self) -> f64;
    /// An exponential deviate of mean 1: the optical depth of a free path.
    #[inline]
    fn exponential(&mut self) -> f64 {
        -(1.0 - self.uniform()).ln()
    }
    /// A standard normal deviate (Box–Muller, one of the pair).
    fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
    }
    /// (cos φ, sin φ) for φ uniform on [0, 2π).
    #[inline]
    fn azimuth(&mut self) -> (f64, f64) {
        crate::optics::sampling::unit_circle(|| self.uniform())
    }
}

impl SourceSet {
    pub fn new(sources: &[Source]) -> Self {
        let total_energy_j: f64 = sources.iter().map(|s| s.energy_j).sum();
        let mut acc = 0.0;
        let cumulative = sources
            .iter()
            .map(|s| {
                acc += s.energy_j / total_energy_j;
                acc
            })
            .collect();
        Self { sources: sources.to_vec(), frames: sources.iter().map(EmitterFrame::new).collect(), cumulative, total_energy_j }
    }

    /// Whether every source emits natural (unpolarized) light.
    pub fn all_unpolarized(&self) -> bool {
        self.sources.iter().all(|s| s.stokes[1..] == [0.0; 3])
    }

    /// A photon from a source picked in proportion to its energy. With a
    /// `stratum`, a beam's direction is drawn within that stratum of the
    /// direction space (see `stratify`); pattern sources ignore it.
    pub fn emit(&self, rng: &mut impl Uniform, stratum: Option<Stratum>) -> Emission {
        let (index, ray) = self.emit_ray(rng, stratum);
        let source = &self.sources[index];
        Emission {
            position: ray.position,
            direction: ray.direction,
            time_s: ray.time_s,
            stokes: source.stokes,
            reference: stokes::perpendicular_part(source.polarization_axis, ray.direction),
        }
    }

    /// Where, whither and when a photon leaves, without its polarization
    /// (natural light needs no reference axis); also the source's index.
    #[inline]
    pub fn emit_ray(&self, rng: &mut impl Uniform, stratum: Option<Stratum>) -> (usize, Ray) {
        let index = if self.sources.len() == 1 {
            // One source: the pick would always give it, and draws nothing.
            0
        } else {
            let pick = rng.uniform();
            self.cumulative.iter().position(|&c| pick < c).unwrap_or(self.sources.len() - 1)
        };
        (index, emit_from(&self.sources[index], &self.frames[index], rng, stratum))
    }
}

/// An emitted photon's position, direction and time.
#[derive(Debug, Clone, Copy)]
pub struct Ray {
    pub position: DVec3,
    pub direction: DVec3,
    pub time_s: f64,
}

fn emit_from(source: &Source, frame: &EmitterFrame, rng: &mut impl Uniform, stratum: Option<Stratum>) -> Ray {
    let (position, direction) = match &source.emitter {
        Emitter::Beam { position, diameter_m, divergence_rad, profile, .. } => {
            let (direction, e1, e2) = (&frame.axis, frame.e1, frame.e2);
            let origin = if *diameter_m > 0.0 {
                let (x, y) = crate::optics::sampling::unit_disk(|| rng.uniform());
                *position + (e1 * x + e2 * y) * (0.5 * diameter_m)
            } else {
                *position
            };
            let dir = match stratum {
                Some(st) => {
                    let (u, v) = st.point(rng);
                    beam_direction_at(*direction, e1, e2, *divergence_rad, frame.one_minus_cos_half, *profile, concentric_disk(u, v))
                }
                None => beam_direction(*direction, e1, e2, *divergence_rad, frame.one_minus_cos_half, *profile, rng),
            };
            (origin, dir)
        }
        Emitter::Pattern { center, normal, axis_u, size_m, pattern, emission_half_angle_rad } => {
            let axis_v = normal.cross(*axis_u);
            let (x, y) = loop {
                let x = (rng.uniform() - 0.5) * size_m;
                let y = (rng.uniform() - 0.5) * size_m;
                if pattern_emits(pattern, x, y, *size_m) {
                    break (x, y);
                }
            };
            let origin = *center + *axis_u * x + axis_v * y;
            // Lambertian within the cone: cos²θ uniform on [cos²β, 1].
            let sin2_max = emission_half_angle_rad.sin().powi(2);
            let cos_t = (1.0 - rng.uniform() * sin2_max).sqrt();
            let sin_t = (1.0 - cos_t * cos_t).max(0.0).sqrt();
            let phi = 2.0 * PI * rng.uniform();
            let dir = *axis_u * (sin_t * phi.cos()) + axis_v * (sin_t * phi.sin()) + *normal * cos_t;
            (origin, dir.normalize())
        }
    };
    let time_s = source.delay_s
        + match source.pulse {
            PulseShape::Gaussian { fwhm_s } => rng.normal() * fwhm_s / FWHM_PER_SIGMA,
            PulseShape::Rectangular { width_s } => rng.uniform() * width_s,
        };
    Ray { position, direction, time_s }
}

/// Direction within a beam: uniform in solid angle inside the cone for a
/// top-hat, or a 2-D Gaussian in angle whose 1/e² half-width is half the
/// full divergence.
fn beam_direction(axis: DVec3, e1: DVec3, e2: DVec3, divergence_rad: f64, one_minus_cos_half: f64, profile: BeamProfile, rng: &mut impl Uniform) -> DVec3 {
    if divergence_rad == 0.0 {
        return axis;
    }
    let half = 0.5 * divergence_rad;
    match profile {
        BeamProfile::TopHat => {
            // sin θ from 1 − cos θ, without cancellation near the axis.
            let one_minus_cos = rng.uniform() * one_minus_cos_half;
            let sin_t = (one_minus_cos * (2.0 - one_minus_cos)).sqrt();
            let (c, s) = rng.azimuth();
            let w = axis * (1.0 - one_minus_cos) + e1 * (sin_t * c) + e2 * (sin_t * s);
            // Unit to round-off already (an orthonormal frame); one Newton
            // step towards |w| = 1 instead of a square root and a division.
            w * (1.5 - 0.5 * w.length_squared())
        }
        BeamProfile::Gaussian => {
            // I(θ) ∝ exp(−2θ²/w²) with w = half: per-axis σ = w/2.
            let tx = rng.normal() * 0.5 * half;
            let ty = rng.normal() * 0.5 * half;
            let theta = (tx * tx + ty * ty).sqrt();
            if theta == 0.0 {
                return axis;
            }
            let (st, ct) = theta.sin_cos();
            (axis * ct + (e1 * tx + e2 * ty) * (st / theta)).normalize()
        }
    }
}

/// The beam direction that the unit-disk point `(x, y)` stands for: the
/// same distributions as `beam_direction` when the point is uniform on the
/// disk. Top hat: 1 − cos θ = ρ²·(1 − cos θ_half), uniform in solid angle.
/// Gaussian: the angle radius sqrt(−2 ln(1 − ρ²))·σ is Rayleigh-distributed,
/// as the length of the two per-axis normals is. The azimuth is the point's.
fn beam_direction_at(axis: DVec3, e1: DVec3, e2: DVec3, divergence_rad: f64, one_minus_cos_half: f64, profile: BeamProfile, (x, y): (f64, f64)) -> DVec3 {
    let rho2 = x * x + y * y;
    if divergence_rad == 0.0 || rho2 == 0.0 {
        return axis;
    }
    let rho = rho2.sqrt();
    let (c, s) = (x / rho, y / rho);
    let half = 0.5 * divergence_rad;
    let (cos_t, sin_t) = match profile {
        BeamProfile::TopHat => {
            let cos_t = 1.0 - rho2 * one_minus_cos_half;
            (cos_t, (1.0 - cos_t * cos_t).max(0.0).sqrt())
        }
        BeamProfile::Gaussian => {
            // ρ² → 1 is the far tail; keep it finite.
            let theta = (-2.0 * (-rho2.min(1.0 - f64::EPSILON)).ln_1p()).sqrt() * 0.5 * half;
            let (st, ct) = theta.sin_cos();
            (ct, st)
        }
    };
    (axis * cos_t + (e1 * c + e2 * s) * sin_t).normalize()
}

/// Whether point (x, y) of a pattern of side `size` is bright.
fn pattern_emits(pattern: &PatternKind, x: f64, y: f64, size: f64) -> bool {
    match *pattern {
        PatternKind::Uniform => true,
        PatternKind::Bars { period_m } => ((x + 0.5 * size) / (0.5 * period_m)).floor() as i64 % 2 == 0,
        PatternKind::Radial { spokes } => {
            let r = (x * x + y * y).sqrt();
            if r > 0.5 * size {
                return false;
            }
            let sector = ((y.atan2(x) + PI) / (PI / spokes as f64)).floor() as i64;
            sector % 2 == 0
        }
    }
}

/// A tiny deterministic generator for unit tests of the samplers.
#[cfg(test)]
pub(crate) mod test_rng {
    pub struct Lcg(pub u64);

    impl super::Uniform for Lcg {
        fn uniform(&mut self) -> f64 {
            self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }
}
