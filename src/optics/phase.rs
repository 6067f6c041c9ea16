//! Phase functions: the interface the engine scatters photons with, the
//! basic implementations (isotropic, Henyey–Greenstein, Rayleigh), and
//! `build`, which turns a cloud's `PhaseSpec` into one.
//!
//! A phase function supplies its normalized phase matrix (∫F11 dΩ = 1, sr⁻¹)
//! for a scattering angle, and draws cos θ from the F11 marginal. Azimuth
//! sampling for polarized light is generic (`sample_azimuth`) because it only
//! needs F12/F11. Mie spheres, spheroids, two-term HG, Fournier–Forand, pure
//! water and tabulated scatterers implement the same trait in their own
//! modules; `docs/phase-functions.md` describes them all.

use super::table::PhaseTable;
use super::{fournier_forand, mie, pure_water, tabulated, two_term_hg};
use crate::scene::PhaseSpec;
use std::f64::consts::PI;
use std::fmt::Debug;
use std::sync::Arc;

const INV_4PI: f64 = 1.0 / (4.0 * PI);

/// The six independent elements of the phase matrix of randomly oriented,
/// mirror-symmetric scatterers, in sr⁻¹ (Hovenier & van der Mee 1983):
/// ```text
/// | F11 F12  0    0  |
/// | F12 F22  0    0  |
/// |  0   0  F33  F34 |
/// |  0   0 −F34  F44 |
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PhaseMatrix {
    pub f11: f64,
    pub f12: f64,
    pub f22: f64,
    pub f33: f64,
    pub f34: f64,
    pub f44: f64,
}

impl PhaseMatrix {
    /// Phase matrix applied to a Stokes vector already expressed in the
    /// scattering plane.
    #[inline]
    pub fn apply(&self, s: [f64; 4]) -> [f64; 4] {
        [
            self.f11 * s[0] + self.f12 * s[1],
            self.f12 * s[0] + self.f22 * s[1],
            self.f33 * s[2] + self.f34 * s[3],
            -self.f34 * s[2] + self.f44 * s[3],
        ]
    }

    /// A scalar phase function that keeps the polarization state in the
    /// scattering frame (F22 = F33 = F44 = F11, F12 = F34 = 0).
    #[inline]
    pub fn non_polarizing(f11: f64) -> Self {
        Self { f11, f12: 0.0, f22: f11, f33: f11, f34: 0.0, f44: f11 }
    }
}

pub trait PhaseFunction: Send + Sync + Debug {
    /// Normalized phase matrix at cos θ.
    fn matrix(&self, cos_theta: f64) -> PhaseMatrix;

    /// cos θ distributed as F11(θ)·2π sin θ, from a uniform `u` in [0, 1).
    fn sample_cos_theta(&self, u: f64) -> f64;

    /// Asymmetry parameter g = ⟨cos θ⟩.
    fn asymmetry(&self) -> f64;

    fn name(&self) -> String;

    /// Whether natural light stays natural after scattering: F12 ≡ 0, so
    /// that S′ = F·(1, 0, 0, 0) has no Q, U or V. Only a phase function
    /// that knows this says so; the default is the safe answer.
    fn keeps_natural_light(&self) -> bool {
        false
    }

    /// The tabulated phase matrix and its cumulative F11·sin θ look-up
    /// table, for phase functions that sample from one (Mie, spheroids,
    /// tabulated files); `None` for closed forms.
    fn table(&self) -> Option<&PhaseTable> {
        None
    }

    /// C(θ) = 2π ∫₀^θ F11 sin θ′ dθ′, the fraction of scattered light with a
    /// scattering angle at most θ = acos(`cos_theta`): the look-up table of
    /// the paper's eq. 2 (for unpolarized light the probability of
    /// scattering between θ₀ and θ₁ within an azimuth slice dφ is
    /// dφ/2π·[C(θ₁) − C(θ₀)]). Closed forms override this numerical default.
    fn cumulative(&self, cos_theta: f64) -> f64 {
        numerical_cumulative(self, cos_theta)
    }
}

/// 2π ∫_μ^1 F11 dμ′ by 4096-panel Simpson's rule in θ (F11 sin θ is
/// smooth in θ even for peaked phase functions).
fn numerical_cumulative<P: PhaseFunction + ?Sized>(p: &P, cos_theta: f64) -> f64 {
    let theta = cos_theta.clamp(-1.0, 1.0).acos();
    let n = 4096;
    let h = theta / n as f64;
    let mut sum = 0.0;
    for i in 0..=n {
        let t = i as f64 * h;
        let w = if i == 0 || i == n { 1.0 } else if i % 2 == 1 { 4.0 } else { 2.0 };
        sum += w * p.matrix(t.cos()).f11 * t.sin();
    }
    (2.0 * PI * sum * h / 3.0).clamp(0.0, 1.0)
}

/// Builds the phase function a cloud's spec asks for. Specs come validated
/// from the scene layer, which has already built every scatterer once (the
/// particle optics are cached), so this cannot fail for them; a spec made
/// by hand that cannot be built is a programming error and panics with the
/// reason.
pub fn build(spec: &PhaseSpec) -> Arc<dyn PhaseFunction> {
    match spec {
        PhaseSpec::Isotropic => Arc::new(Isotropic),
        PhaseSpec::HenyeyGreenstein { g } => Arc::new(HenyeyGreenstein::new(*g)),
        PhaseSpec::TwoTermHenyeyGreenstein { g_forward, g_backward, forward_weight } => {
            Arc::new(two_term_hg::TwoTermHg::new(*g_forward, *g_backward, *forward_weight))
        }
        PhaseSpec::Rayleigh { depolarization } => Arc::new(Rayleigh::new(*depolarization)),
        PhaseSpec::FournierForand { particle_index, junge_slope } => {
            Arc::new(fournier_forand::FournierForand::new(*particle_index, *junge_slope))
        }
        PhaseSpec::PureWater => Arc::new(pure_water::PureWater::new()),
        PhaseSpec::Particles(p) => match mie::particle_optics(p) {
            Ok(optics) => Arc::new(mie::ParticlePhase { optics }),
            Err(e) => panic!("phase function {p:?} cannot be built: {e}"),
        },
        PhaseSpec::Tabulated(t) => match tabulated::TabulatedPhaseFunction::from_spec(t) {
            Ok(f) => Arc::new(f),
            Err(e) => panic!("tabulated phase function {} cannot be built: {e}", t.file),
        },
    }
}

/// Azimuth φ of the scattering plane, measured from the photon's reference
/// axis `m` toward `d × m`, for a photon with normalized Stokes `s` scattered
/// at an angle where the matrix is `f`. The joint density of (θ, φ) is
/// ∝ F11 + F12 (Q cos 2φ + U sin 2φ); θ was drawn from its F11 marginal, so φ
/// follows 1 + (F12/F11)(Q cos 2φ + U sin 2φ), drawn here by rejection
/// against a flat envelope (acceptance ≥ 1/2). Returns (cos φ, sin φ).
pub fn sample_azimuth(f: &PhaseMatrix, s: [f64; 4], mut uniform: impl FnMut() -> f64) -> (f64, f64) {
    let ratio = if f.f11 > 0.0 { f.f12 / f.f11 } else { 0.0 };
    let linear = (s[1] * s[1] + s[2] * s[2]).sqrt();
    let amplitude = ratio.abs() * linear;
    if amplitude < 1e-12 {
        return super::sampling::unit_circle(uniform);
    }
    loop {
        let (c, sn) = super::sampling::unit_circle(&mut uniform);
        let (c2, s2) = (c * c - sn * sn, 2.0 * c * sn);
        let density = 1.0 + ratio * (s[1] * c2 + s[2] * s2);
        if uniform() * (1.0 + amplitude) <= density {
            return (c, sn);
        }
    }
}

/// Isotropic scattering; fully depolarizing (only F11 ≠ 0).
#[derive(Clone, Copy, Debug)]
pub struct Isotropic;

impl PhaseFunction for Isotropic {
    /// F12 ≡ 0.
    fn keeps_natural_light(&self) -> bool {
        true
    }
    fn matrix(&self, _cos_theta: f64) -> PhaseMatrix {
        PhaseMatrix { f11: INV_4PI, f12: 0.0, f22: 0.0, f33: 0.0, f34: 0.0, f44: 0.0 }
    }
    fn sample_cos_theta(&self, u: f64) -> f64 {
        2.0 * u - 1.0
    }
    fn asymmetry(&self) -> f64 {
        0.0
    }
    fn name(&self) -> String {
        "isotropic".into()
    }
    fn cumulative(&self, cos_theta: f64) -> f64 {
        0.5 * (1.0 - cos_theta.clamp(-1.0, 1.0))
    }
}

/// Henyey–Greenstein (1941): F11 = (1 − g²) / [4π (1 + g² − 2g cos θ)^{3/2}].
/// It carries no polarization information, so it is used as a
/// non-polarizing matrix (the state is kept in the scattering frame).
#[derive(Clone, Copy, Debug)]
pub struct HenyeyGreenstein {
    g: f64,
}

impl HenyeyGreenstein {
    pub fn new(g: f64) -> Self {
        Self { g }
    }

    pub fn f11(&self, cos_theta: f64) -> f64 {
        let g = self.g;
        {
            let x = 1.0 + g * g - 2.0 * g * cos_theta;
            (1.0 - g * g) * INV_4PI / (x * x.sqrt())
        }
    }
}

impl PhaseFunction for HenyeyGreenstein {
    /// F12 ≡ 0.
    fn keeps_natural_light(&self) -> bool {
        true
    }
    fn matrix(&self, cos_theta: f64) -> PhaseMatrix {
        PhaseMatrix::non_polarizing(self.f11(cos_theta))
    }

    fn sample_cos_theta(&self, u: f64) -> f64 {
        let g = self.g;
        if g.abs() < 1e-6 {
            return 2.0 * u - 1.0;
        }
        // Inverse of the HG cumulative distribution.
        let k = (1.0 - g * g) / (1.0 - g + 2.0 * g * u);
        ((1.0 + g * g - k * k) / (2.0 * g)).clamp(-1.0, 1.0)
    }

    fn asymmetry(&self) -> f64 {
        self.g
    }

    fn name(&self) -> String {
        format!("henyey_greenstein(g={})", self.g)
    }

    /// (1 − g²)/(2g)·[1/(1 − g) − 1/√(1 + g² − 2gμ)].
    fn cumulative(&self, cos_theta: f64) -> f64 {
        let (g, mu) = (self.g, cos_theta.clamp(-1.0, 1.0));
        if g.abs() < 1e-6 {
            return 0.5 * (1.0 - mu);
        }
        ((1.0 - g * g) / (2.0 * g) * (1.0 / (1.0 - g) - 1.0 / (1.0 + g * g - 2.0 * g * mu).sqrt())).clamp(0.0, 1.0)
    }
}

/// Rayleigh scattering with molecular anisotropy (depolarization factor ρ),
/// after Chandrasekhar (1950) and Hansen & Travis (1974, eq. 2.15):
/// Δ = (1 − ρ)/(1 + ρ/2), Δ′ = (1 − 2ρ)/(1 − ρ),
/// 4π F11 = ¾Δ(1 + cos²θ) + 1 − Δ, 4π F12 = −¾Δ sin²θ,
/// 4π F22 = ¾Δ(1 + cos²θ), 4π F33 = (3/2)Δ cos θ, 4π F44 = (3/2)ΔΔ′ cos θ.
#[derive(Clone, Copy, Debug)]
pub struct Rayleigh {
    delta: f64,
    delta_prime: f64,
}

impl Rayleigh {
    pub fn new(depolarization: f64) -> Self {
        let rho = depolarization;
        Self { delta: (1.0 - rho) / (1.0 + 0.5 * rho), delta_prime: (1.0 - 2.0 * rho) / (1.0 - rho) }
    }
}

impl PhaseFunction for Rayleigh {
    fn matrix(&self, mu: f64) -> PhaseMatrix {
        let d = self.delta;
        let mu2 = mu * mu;
        PhaseMatrix {
            f11: INV_4PI * (0.75 * d * (1.0 + mu2) + 1.0 - d),
            f12: -INV_4PI * 0.75 * d * (1.0 - mu2),
            f22: INV_4PI * 0.75 * d * (1.0 + mu2),
            f33: INV_4PI * 1.5 * d * mu,
            f34: 0.0,
            f44: INV_4PI * 1.5 * d * self.delta_prime * mu,
        }
    }

    /// The F11 cumulative distribution is the cubic
    /// (Δ/4) μ³ + (1 − Δ/4) μ + 1 = 2u, solved by Cardano's formula (one
    /// real root since the cubic is increasing) and polished by Newton.
    fn sample_cos_theta(&self, u: f64) -> f64 {
        let d = self.delta;
        if d < 1e-9 {
            return 2.0 * u - 1.0;
        }
        let p = (4.0 - d) / d;
        let q = 4.0 * (1.0 - 2.0 * u) / d;
        let root = (0.25 * q * q + p * p * p / 27.0).sqrt();
        let mut mu = (-0.5 * q + root).cbrt() + (-0.5 * q - root).cbrt();
        let f = mu * mu * mu + p * mu + q;
        mu -= f / (3.0 * mu * mu + p);
        mu.clamp(-1.0, 1.0)
    }

    fn asymmetry(&self) -> f64 {
        0.0
    }

    fn name(&self) -> String {
        format!("rayleigh(delta={})", self.delta)
    }

    /// 1 − [(Δ/4)μ³ + (1 − Δ/4)μ + 1]/2, from the cubic CDF above.
    fn cumulative(&self, cos_theta: f64) -> f64 {
        let (d, mu) = (self.delta, cos_theta.clamp(-1.0, 1.0));
        1.0 - 0.5 * (0.25 * d * mu * mu * mu + (1.0 - 0.25 * d) * mu + 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// ∫ F11 dΩ by Simpson's rule in cos θ.
    fn normalization(p: &dyn PhaseFunction) -> f64 {
        let n = 20_000;
        let h = 2.0 / n as f64;
        let mut sum = 0.0;
        for i in 0..=n {
            let mu = -1.0 + i as f64 * h;
            let w = if i == 0 || i == n { 1.0 } else if i % 2 == 1 { 4.0 } else { 2.0 };
            sum += w * p.matrix(mu).f11;
        }
        2.0 * PI * sum * h / 3.0
    }

    #[test]
    fn phase_functions_are_normalized() {
        for p in [
            build(&PhaseSpec::Isotropic),
            build(&PhaseSpec::HenyeyGreenstein { g: 0.5 }),
            build(&PhaseSpec::HenyeyGreenstein { g: -0.3 }),
            build(&PhaseSpec::Rayleigh { depolarization: 0.0 }),
            build(&PhaseSpec::Rayleigh { depolarization: 0.03 }),
        ] {
            let norm = normalization(p.as_ref());
            assert!((norm - 1.0).abs() < 1e-6, "{}: {norm}", p.name());
        }
    }

    /// The inverse CDF must invert the CDF of F11: check the quantiles by
    /// integrating F11 up to the sampled cos θ.
    #[test]
    fn inverse_cdfs_match_f11() {
        for p in [
            build(&PhaseSpec::HenyeyGreenstein { g: 0.85 }),
            build(&PhaseSpec::Rayleigh { depolarization: 0.0 }),
            build(&PhaseSpec::Rayleigh { depolarization: 0.1 }),
        ] {
            for &u in &[0.01, 0.2, 0.5, 0.8, 0.99] {
                let mu_u = p.sample_cos_theta(u);
                let n = 200_000;
                let h = (mu_u + 1.0) / n as f64;
                let mut cdf = 0.0;
                for i in 0..n {
                    let mu = -1.0 + (i as f64 + 0.5) * h;
                    cdf += 2.0 * PI * p.matrix(mu).f11 * h;
                }
                assert!((cdf - u).abs() < 1e-5, "{} u={u}: cdf={cdf}", p.name());
            }
        }
    }

    #[test]
    fn rayleigh_at_90_degrees_is_fully_polarized_for_ideal_dipoles() {
        let m = Rayleigh::new(0.0).matrix(0.0);
        assert!((m.f12 / m.f11 + 1.0).abs() < 1e-12);
    }
}
