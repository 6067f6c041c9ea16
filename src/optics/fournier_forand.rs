//! The Fournier–Forand phase function of oceanic particles, in the form of
//! Fournier & Jonasz (1999) used by Mobley, Sundman & Boss (2002):
//!
//! 4π F(ψ) = [ν(1 − δ) − (1 − δ^ν) + (δ(1 − δ^ν) − ν(1 − δ))/sin²(ψ/2)] / ((1 − δ)² δ^ν)
//!          + (1 − δ₁₈₀^ν)/(4 (δ₁₈₀ − 1) δ₁₈₀^ν) · (3cos²ψ − 1),
//!
//! with ν = (3 − μ)/2, δ = 4 sin²(ψ/2)/(3(n − 1)²), δ₁₈₀ = δ(180°), n the
//! particles' real index relative to water and μ the slope of their Junge
//! (hyperbolic) size distribution, 3 < μ ≤ 5. Its cumulative distribution
//! from the forward direction is closed-form,
//!
//! C(ψ) = [1 − δ^{ν+1} − (1 − δ^ν) sin²(ψ/2)] / ((1 − δ) δ^ν)
//!        + (1 − δ₁₈₀^ν)/(8 (δ₁₈₀ − 1) δ₁₈₀^ν) · cos ψ sin²ψ,
//!
//! (C(0) = 0, C(π) = 1), and the backscatter fraction is B = 1 − C(90°).
//! Both are evaluated as they stand, not integrated: the peak at ψ = 0
//! becomes a near-singularity ∝ ψ^{−(5−μ)} as μ → 3 that defeats quadrature.
//! Sampling inverts C by safeguarded Newton steps in ln sin²(ψ/2).
//!
//! A backscatter fraction alone fixes (n, μ) on Mobley et al.'s line
//! n = 1.01 + 0.1542 (μ − 3) (Petzold's average, B = 0.0183, is n = 1.10,
//! μ = 3.5835). FF carries no polarization (non-polarizing matrix).

use super::phase::{PhaseFunction, PhaseMatrix};
use std::f64::consts::PI;

/// |1 − δ| below which the removable singularity at δ = 1 is bridged by
/// interpolation from its two sides.
const NEAR_ONE_DENSITY: f64 = 1e-4;
const NEAR_ONE_CDF: f64 = 1e-6;
/// Smallest sin²(ψ/2) the sampler returns (ψ ≈ 2·10⁻¹⁵⁰ rad).
const MIN_S: f64 = 1e-300;
/// Smallest sin²(ψ/2) `matrix` evaluates at: below the resolution of cos ψ.
const MATRIX_MIN_S: f64 = 8.673617379884035e-19; // 2⁻⁶⁰

#[derive(Clone, Copy, Debug)]
pub struct FournierForand {
    n: f64,
    slope: f64,
    nu: f64,
    /// δ = k sin²(ψ/2), k = 4/(3(n − 1)²) = δ₁₈₀.
    k: f64,
    /// (1 − δ₁₈₀^ν)/((δ₁₈₀ − 1) δ₁₈₀^ν).
    c180: f64,
}

impl FournierForand {
    /// `particle_index` n > 1 (relative to water), `junge_slope` μ in (3, 5].
    pub fn new(particle_index: f64, junge_slope: f64) -> Self {
        let nu = (3.0 - junge_slope) / 2.0;
        let k = 4.0 / (3.0 * (particle_index - 1.0).powi(2));
        let dnu = k.powf(nu);
        Self { n: particle_index, slope: junge_slope, nu, k, c180: (1.0 - dnu) / ((k - 1.0) * dnu) }
    }

    /// Mobley et al. (2002): n on the line n = 1.01 + 0.1542 (μ − 3).
    pub fn mobley_index(junge_slope: f64) -> f64 {
        1.01 + 0.1542 * (junge_slope - 3.0)
    }

    /// The (n, μ) on Mobley's line with backscatter fraction `b`, or `None`
    /// when `b` is outside what 3 < μ ≤ 5 reaches on it.
    pub fn from_backscatter_fraction(b: f64) -> Option<(f64, f64)> {
        let at = |mu: f64| Self::new(Self::mobley_index(mu), mu).backscatter_fraction();
        let (mut lo, mut hi) = (3.0 + 1e-9, 5.0);
        if !(b > at(lo) && b <= at(hi)) {
            return None;
        }
        // B grows with μ along the line: bisection to machine precision.
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if at(mid) < b {
                lo = mid;
            } else {
                hi = mid;
            }
            if hi - lo < 1e-15 {
                break;
            }
        }
        let mu = 0.5 * (lo + hi);
        Some((Self::mobley_index(mu), mu))
    }

    /// The FF term of 4πF at s = sin²(ψ/2), δ = ks, away from δ = 1.
    fn main_term(&self, s: f64) -> f64 {
        let (nu, d) = (self.nu, self.k * s);
        let dnu = d.powf(nu);
        let bracket = nu * (1.0 - d) - (1.0 - dnu) + (d * (1.0 - dnu) - nu * (1.0 - d)) / s;
        bracket / ((1.0 - d).powi(2) * dnu)
    }

    /// F11 at s = sin²(ψ/2), sr⁻¹, also at angles too small for cos ψ to
    /// resolve (down to s = 10⁻³⁰⁰).
    pub fn f11_s(&self, s: f64) -> f64 {
        let s = s.max(MIN_S);
        let d = self.k * s;
        let main = if (d - 1.0).abs() < NEAR_ONE_DENSITY {
            let (s0, s1) = ((1.0 - NEAR_ONE_DENSITY) / self.k, (1.0 + NEAR_ONE_DENSITY) / self.k);
            let t = (s - s0) / (s1 - s0);
            self.main_term(s0) * (1.0 - t) + self.main_term(s1) * t
        } else {
            self.main_term(s)
        };
        let mu = 1.0 - 2.0 * s;
        (main + 0.25 * self.c180 * (3.0 * mu * mu - 1.0)) / (4.0 * PI)
    }

    fn cdf_main(&self, s: f64) -> f64 {
        let (nu, d) = (self.nu, self.k * s);
        let dnu = d.powf(nu);
        (1.0 - d * dnu - (1.0 - dnu) * s) / ((1.0 - d) * dnu)
    }

    /// C at s = sin²(ψ/2).
    pub fn cdf_s(&self, s: f64) -> f64 {
        if s <= 0.0 {
            return 0.0;
        }
        let d = self.k * s;
        let main = if (d - 1.0).abs() < NEAR_ONE_CDF {
            let (s0, s1) = ((1.0 - NEAR_ONE_CDF) / self.k, (1.0 + NEAR_ONE_CDF) / self.k);
            let t = (s - s0) / (s1 - s0);
            self.cdf_main(s0) * (1.0 - t) + self.cdf_main(s1) * t
        } else {
            self.cdf_main(s)
        };
        // cos ψ sin²ψ = (1 − 2s)·4s(1 − s).
        let extra = 0.125 * self.c180 * (1.0 - 2.0 * s) * 4.0 * s * (1.0 - s);
        (main + extra).clamp(0.0, 1.0)
    }

    /// B = 1 − C(90°).
    pub fn backscatter_fraction(&self) -> f64 {
        1.0 - self.cdf_s(0.5)
    }

    /// n and μ.
    pub fn parameters(&self) -> (f64, f64) {
        (self.n, self.slope)
    }
}

impl PhaseFunction for FournierForand {
    /// F12 ≡ 0.
    fn keeps_natural_light(&self) -> bool {
        true
    }
    /// F11 diverges at θ = 0; cos θ = 1 stands for every angle below its
    /// resolution, and gets the density at s = 2⁻⁶⁰ (θ ≈ 2·10⁻⁹ rad).
    fn matrix(&self, cos_theta: f64) -> PhaseMatrix {
        let s = (0.5 * (1.0 - cos_theta.clamp(-1.0, 1.0))).max(MATRIX_MIN_S);
        PhaseMatrix::non_polarizing(self.f11_s(s))
    }

    /// Solves C(s) = u for t = ln s by Newton steps (dC/dt = 4π F11·s)
    /// kept inside a shrinking bisection bracket.
    fn sample_cos_theta(&self, u: f64) -> f64 {
        let u = u.clamp(0.0, 1.0);
        let (mut lo, mut hi) = (MIN_S.ln(), 0.0f64);
        if self.cdf_s(MIN_S) >= u {
            return 1.0;
        }
        let mut t = (-1.0f64).max(lo);
        for _ in 0..100 {
            let s = t.exp();
            let c = self.cdf_s(s) - u;
            if c > 0.0 {
                hi = t;
            } else {
                lo = t;
            }
            let slope = 4.0 * PI * self.f11_s(s) * s;
            let newton = if slope > 0.0 { t - c / slope } else { f64::NAN };
            let next = if newton > lo && newton < hi { newton } else { 0.5 * (lo + hi) };
            if (next - t).abs() < 1e-14 || hi - lo < 1e-14 {
                t = next;
                break;
            }
            t = next;
        }
        (1.0 - 2.0 * t.exp()).clamp(-1.0, 1.0)
    }

    /// ∫ μ F dΩ by Simpson's rule in ln s, where the integrand is smooth.
    fn asymmetry(&self) -> f64 {
        // g = ∫ (1 − 2s) dC = 1 − 2∫ s dC = 1 − 2∫₀¹ (1 − C(s)) ds.
        let n = 20_000;
        let (a, b) = (MIN_S.ln().max(-200.0), 0.0);
        let h = (b - a) / n as f64;
        let mut sum = 0.0;
        for i in 0..=n {
            let t = a + i as f64 * h;
            let s = t.exp();
            let w = if i == 0 || i == n {
                1.0
            } else if i % 2 == 1 {
                4.0
            } else {
                2.0
            };
            sum += w * (1.0 - self.cdf_s(s)) * s;
        }
        1.0 - 2.0 * sum * h / 3.0
    }

    fn name(&self) -> String {
        format!("fournier_forand(n={}, mu={})", self.n, self.slope)
    }

    fn cumulative(&self, cos_theta: f64) -> f64 {
        self.cdf_s(0.5 * (1.0 - cos_theta.clamp(-1.0, 1.0)))
    }
}
