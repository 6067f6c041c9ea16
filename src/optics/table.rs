//! Tabulated phase matrices and their exact sampler.
//!
//! A [`PhaseTable`] holds the six phase-matrix elements at scattering angles
//! θ₀ = 0 < θ₁ < … < θₙ = π. Between two nodes F11 is interpolated
//! log-linearly in μ = cos θ (exponential in μ, which is the shape of a
//! diffraction peak, F11 ∝ exp(−x²(1 − μ)/2) near θ = 0) or linearly in μ
//! where a node value is 0, and the other elements through their ratios to
//! F11, linearly in μ, which keeps every interpolated matrix a convex
//! combination of the tabulated ones (no degree of polarization above 1).
//!
//! Everything else is exact for that interpolant: the normalization
//! (∫F11 dΩ = 1, sr⁻¹), the cumulative distribution
//! C(θ) = 2π ∫₀^θ F11 sin θ′ dθ′ (the look-up table of the paper's eq. 2,
//! which for unpolarized light gives the probability dφ/2π·[C(θ₁) − C(θ₀)]
//! of scattering into an azimuth slice dφ between θ₀ and θ₁), its inverse,
//! so that sampled angles have exactly the density `matrix(μ).f11`, and the
//! asymmetry parameter.

use super::phase::PhaseMatrix;
use std::f64::consts::PI;

const TWO_PI: f64 = 2.0 * PI;

/// Why a table cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TableError {
    #[error("a phase table needs at least 2 angles, got {0}")]
    TooFewAngles(usize),
    #[error("angle {index} ({value_deg}°): {problem}")]
    BadAngle { index: usize, value_deg: f64, problem: &'static str },
    #[error("angle {index} ({value_deg}°): {problem}")]
    BadElement { index: usize, value_deg: f64, problem: String },
    #[error("F11 is zero at every angle")]
    ZeroPhaseFunction,
}

/// A phase matrix tabulated in scattering angle, with the cumulative F11
/// look-up table and its exact inverse (see the module documentation).
#[derive(Clone, Debug)]
pub struct PhaseTable {
    theta_rad: Vec<f64>,
    mu: Vec<f64>,
    /// Normalized F11 at the nodes, sr⁻¹.
    f11: Vec<f64>,
    /// F12, F22, F33, F34, F44 over F11 at the nodes (0 where F11 = 0).
    ratio: Vec<[f64; 5]>,
    /// Per cell i (nodes i, i + 1): k of F11 = F11ᵢ·exp(−k·s), s = μᵢ − μ,
    /// or NaN where the cell is linear in μ.
    slope: Vec<f64>,
    /// C at the nodes: the fraction of scattered light with θ′ ≤ θᵢ.
    cumulative: Vec<f64>,
    g: f64,
    /// ∫F11 dΩ of the values given, before normalization.
    given_integral: f64,
}

impl PhaseTable {
    /// Builds a table from angles (radians, increasing from exactly 0 to
    /// π; values within 1e-9 rad of the ends are snapped to them) and the
    /// phase matrix at each, in any common scale: the result is normalized
    /// so that the interpolated F11 integrates to 1 over the sphere.
    pub fn new(theta_rad: &[f64], matrices: &[PhaseMatrix]) -> Result<Self, TableError> {
        let n = theta_rad.len();
        if n < 2 || matrices.len() != n {
            return Err(TableError::TooFewAngles(n.min(matrices.len())));
        }
        let mut theta = theta_rad.to_vec();
        check_angles(&mut theta)?;
        let mut f11 = Vec::with_capacity(n);
        let mut ratio = Vec::with_capacity(n);
        for (i, m) in matrices.iter().enumerate() {
            let bad = |problem: String| TableError::BadElement { index: i, value_deg: theta[i].to_degrees(), problem };
            let all = [m.f11, m.f12, m.f22, m.f33, m.f34, m.f44];
            if all.iter().any(|v| !v.is_finite()) {
                return Err(bad("elements must be finite".into()));
            }
            if m.f11 < 0.0 {
                return Err(bad(format!("F11 must be >= 0, got {}", m.f11)));
            }
            f11.push(m.f11);
            ratio.push(if m.f11 > 0.0 {
                [m.f12 / m.f11, m.f22 / m.f11, m.f33 / m.f11, m.f34 / m.f11, m.f44 / m.f11]
            } else {
                [0.0; 5]
            });
        }
        if f11.iter().all(|&f| f == 0.0) {
            return Err(TableError::ZeroPhaseFunction);
        }
        let mu: Vec<f64> = theta.iter().map(|t| t.cos()).collect();
        // Exact ends: μ(0) = 1, μ(π) = −1.
        let (first, last) = (0, n - 1);
        let mut mu = mu;
        mu[first] = 1.0;
        mu[last] = -1.0;
        let mut table = Self {
            theta_rad: theta,
            mu,
            f11,
            ratio,
            slope: Vec::new(),
            cumulative: Vec::new(),
            g: 0.0,
            given_integral: 0.0,
        };
        table.fit();
        let total = *table.cumulative.last().expect("n >= 2");
        table.given_integral = total;
        for f in &mut table.f11 {
            *f /= total;
        }
        table.fit();
        // Rounding leaves the total within an ulp or so of 1: make it exact.
        let end = *table.cumulative.last().expect("n >= 2");
        table.cumulative.iter_mut().for_each(|c| *c /= end);
        Ok(table)
    }

    /// Cell slopes, cumulative distribution and asymmetry parameter of the
    /// current node values.
    fn fit(&mut self) {
        let n = self.mu.len();
        self.slope = (0..n - 1)
            .map(|i| {
                let (a, b) = (self.f11[i], self.f11[i + 1]);
                let delta = self.mu[i] - self.mu[i + 1];
                if a > 0.0 && b > 0.0 && delta > 0.0 {
                    (a / b).ln() / delta
                } else {
                    f64::NAN
                }
            })
            .collect();
        let mut cumulative = Vec::with_capacity(n);
        cumulative.push(0.0);
        let mut moment = 0.0;
        for i in 0..n - 1 {
            let delta = self.mu[i] - self.mu[i + 1];
            let mass = self.mass(i, delta);
            cumulative.push(cumulative[i] + mass);
            moment += self.mu[i] * mass - TWO_PI * self.first_moment(i, delta);
        }
        let total = cumulative[n - 1];
        self.g = if total > 0.0 { moment / total } else { 0.0 };
        self.cumulative = cumulative;
    }

    /// 2π ∫₀ˢ F11 ds′ inside cell i (s = μᵢ − μ).
    fn mass(&self, i: usize, s: f64) -> f64 {
        let a = self.f11[i];
        let k = self.slope[i];
        if k.is_nan() {
            let delta = self.mu[i] - self.mu[i + 1];
            let b = if delta > 0.0 { (self.f11[i + 1] - a) / delta } else { 0.0 };
            TWO_PI * (a * s + 0.5 * b * s * s)
        } else {
            // ∫ a e^{−ks} = a·s·(1 − e^{−ks})/(ks).
            TWO_PI * a * s * exprel_neg(k * s)
        }
    }

    /// ∫₀^Δ s F11 ds over cell i.
    fn first_moment(&self, i: usize, delta: f64) -> f64 {
        let a = self.f11[i];
        let k = self.slope[i];
        if k.is_nan() {
            let b = if delta > 0.0 { (self.f11[i + 1] - a) / delta } else { 0.0 };
            a * delta * delta / 2.0 + b * delta.powi(3) / 3.0
        } else {
            // ∫₀^Δ s e^{−ks} ds = Δ²·[1 − e^{−z}(1 + z)]/z², z = kΔ.
            let z = k * delta;
            let shape = if z.abs() < 1e-3 {
                0.5 - z / 3.0 + z * z / 8.0 - z * z * z / 30.0
            } else {
                (-(-z).exp_m1() - z * (-z).exp()) / (z * z)
            };
            a * delta * delta * shape
        }
    }

    /// The s = μᵢ − μ inside cell i where the mass reaches `m`.
    fn invert(&self, i: usize, m: f64) -> f64 {
        let a = self.f11[i];
        let delta = self.mu[i] - self.mu[i + 1];
        let y = m / TWO_PI;
        if y <= 0.0 {
            return 0.0;
        }
        let s = if self.slope[i].is_nan() {
            let b = if delta > 0.0 { (self.f11[i + 1] - a) / delta } else { 0.0 };
            // b s²/2 + a s = y, the root that is 0 at y = 0.
            let disc = (a * a + 2.0 * b * y).max(0.0);
            let denom = a + disc.sqrt();
            if denom > 0.0 {
                2.0 * y / denom
            } else {
                delta * 0.5
            }
        } else {
            let k = self.slope[i];
            let ky = k * y / a;
            // a(1 − e^{−ks})/k = y  ⇒  s = −ln(1 − ky/a)/k.
            if ky.abs() < 1e-9 {
                (y / a) * (1.0 + 0.5 * ky)
            } else if ky >= 1.0 {
                delta
            } else {
                -(-ky).ln_1p() / k
            }
        };
        s.clamp(0.0, delta)
    }

    /// Cell i holding cosine `mu` (μᵢ ≥ μ ≥ μᵢ₊₁).
    fn cell_of(&self, mu: f64) -> usize {
        let j = self.mu.partition_point(|&m| m > mu);
        j.saturating_sub(1).min(self.mu.len() - 2)
    }

    /// The interpolated, normalized phase matrix at cos θ, sr⁻¹.
    pub fn matrix(&self, cos_theta: f64) -> PhaseMatrix {
        let mu = cos_theta.clamp(-1.0, 1.0);
        let i = self.cell_of(mu);
        let delta = self.mu[i] - self.mu[i + 1];
        let s = (self.mu[i] - mu).clamp(0.0, delta);
        let t = if delta > 0.0 { s / delta } else { 0.0 };
        let a = self.f11[i];
        let f11 = if self.slope[i].is_nan() { a + (self.f11[i + 1] - a) * t } else { a * (-self.slope[i] * s).exp() };
        let (r0, r1) = (self.ratio[i], self.ratio[i + 1]);
        let r = |k: usize| r0[k] + (r1[k] - r0[k]) * t;
        PhaseMatrix { f11, f12: f11 * r(0), f22: f11 * r(1), f33: f11 * r(2), f34: f11 * r(3), f44: f11 * r(4) }
    }

    /// C(θ): the fraction of scattered light with scattering angle at most
    /// θ = acos(`cos_theta`), 2π ∫_μ^1 F11 dμ′.
    pub fn cumulative(&self, cos_theta: f64) -> f64 {
        let mu = cos_theta.clamp(-1.0, 1.0);
        let i = self.cell_of(mu);
        let delta = self.mu[i] - self.mu[i + 1];
        let s = (self.mu[i] - mu).clamp(0.0, delta);
        (self.cumulative[i] + self.mass(i, s)).min(1.0)
    }

    /// The cos θ where C reaches `c` in [0, 1]: the exact inverse of
    /// [`cumulative`](Self::cumulative), used to sample θ from a uniform.
    pub fn cos_theta_at(&self, c: f64) -> f64 {
        let c = c.clamp(0.0, 1.0);
        let n = self.cumulative.len();
        let j = self.cumulative.partition_point(|&v| v <= c);
        let i = j.saturating_sub(1).min(n - 2);
        let s = self.invert(i, c - self.cumulative[i]);
        (self.mu[i] - s).clamp(self.mu[i + 1], self.mu[i])
    }

    /// ⟨cos θ⟩ of the interpolated F11.
    pub fn asymmetry(&self) -> f64 {
        self.g
    }

    /// Fraction scattered into the backward hemisphere, 1 − C(90°).
    pub fn backscatter_fraction(&self) -> f64 {
        1.0 - self.cumulative(0.0)
    }

    /// The paper's eq. 2 for unpolarized light: probability of scattering
    /// between θ₀ and θ₁ (radians) within an azimuth interval of `dphi_rad`.
    pub fn probability(&self, theta0_rad: f64, theta1_rad: f64, dphi_rad: f64) -> f64 {
        let (lo, hi) = if theta0_rad <= theta1_rad { (theta0_rad, theta1_rad) } else { (theta1_rad, theta0_rad) };
        dphi_rad / TWO_PI * (self.cumulative(hi.cos()) - self.cumulative(lo.cos()))
    }

    /// Whether F12 is 0 at every node, and so (interpolated through its
    /// ratio to F11) at every angle: natural light then stays natural.
    pub fn f12_vanishes(&self) -> bool {
        self.ratio.iter().all(|r| r[0] == 0.0)
    }

    /// The node angles, rad.
    pub fn theta_rad(&self) -> &[f64] {
        &self.theta_rad
    }

    /// The normalized phase matrix at node `i`.
    pub fn node_matrix(&self, i: usize) -> PhaseMatrix {
        let f = self.f11[i];
        let r = self.ratio[i];
        PhaseMatrix { f11: f, f12: f * r[0], f22: f * r[1], f33: f * r[2], f34: f * r[3], f44: f * r[4] }
    }

    /// C at the nodes (the cumulative F11·sin θ look-up table × 2π).
    pub fn node_cumulative(&self) -> &[f64] {
        &self.cumulative
    }

    pub fn len(&self) -> usize {
        self.mu.len()
    }

    pub fn is_empty(&self) -> bool {
        self.mu.is_empty()
    }

    /// ∫F11 dΩ of the values the table was built from (1 for input that was
    /// already normalized and is resolved by the grid).
    pub fn given_integral(&self) -> f64 {
        self.given_integral
    }
}

/// The interpolant between two nodes (cosines `mu_a` > `mu_b`) at `mu`,
/// by the rule of [`PhaseTable::matrix`] (before normalization): for
/// checking how well a grid resolves a phase matrix.
pub fn interpolate(mu_a: f64, a: &PhaseMatrix, mu_b: f64, b: &PhaseMatrix, mu: f64) -> PhaseMatrix {
    let delta = mu_a - mu_b;
    let s = (mu_a - mu).clamp(0.0, delta.max(0.0));
    let t = if delta > 0.0 { s / delta } else { 0.0 };
    let f11 = if a.f11 > 0.0 && b.f11 > 0.0 && delta > 0.0 {
        a.f11 * (-(a.f11 / b.f11).ln() / delta * s).exp()
    } else {
        a.f11 + (b.f11 - a.f11) * t
    };
    let ratio = |m: &PhaseMatrix, v: f64| if m.f11 > 0.0 { v / m.f11 } else { 0.0 };
    let r = |va: f64, vb: f64| f11 * (ratio(a, va) + (ratio(b, vb) - ratio(a, va)) * t);
    PhaseMatrix {
        f11,
        f12: r(a.f12, b.f12),
        f22: r(a.f22, b.f22),
        f33: r(a.f33, b.f33),
        f34: r(a.f34, b.f34),
        f44: r(a.f44, b.f44),
    }
}

/// (1 − e^{−z})/z, 1 at z = 0.
#[inline]
fn exprel_neg(z: f64) -> f64 {
    if z.abs() < 1e-8 {
        1.0 - 0.5 * z
    } else {
        -(-z).exp_m1() / z
    }
}

/// Angles must be finite, increasing, from 0 to π.
fn check_angles(theta: &mut [f64]) -> Result<(), TableError> {
    let n = theta.len();
    let bad =
        |index: usize, value: f64, problem| TableError::BadAngle { index, value_deg: value.to_degrees(), problem };
    for (i, &t) in theta.iter().enumerate() {
        if !t.is_finite() {
            return Err(bad(i, t, "must be finite"));
        }
    }
    if theta[0].abs() > 1e-9 {
        return Err(bad(0, theta[0], "the first angle must be 0"));
    }
    if (theta[n - 1] - PI).abs() > 1e-9 {
        return Err(bad(n - 1, theta[n - 1], "the last angle must be 180°"));
    }
    theta[0] = 0.0;
    theta[n - 1] = PI;
    for i in 1..n {
        if theta[i] <= theta[i - 1] {
            return Err(bad(i, theta[i], "angles must increase"));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hg(g: f64, mu: f64) -> f64 {
        (1.0 - g * g) / (4.0 * PI * (1.0 + g * g - 2.0 * g * mu).powf(1.5))
    }

    fn hg_table(g: f64, n: usize) -> PhaseTable {
        let theta: Vec<f64> = (0..n).map(|i| PI * i as f64 / (n - 1) as f64).collect();
        let m: Vec<PhaseMatrix> = theta.iter().map(|t| PhaseMatrix::non_polarizing(hg(g, t.cos()))).collect();
        PhaseTable::new(&theta, &m).unwrap()
    }

    #[test]
    fn cumulative_and_its_inverse_agree() {
        let t = hg_table(0.9, 721);
        for &c in &[0.0, 1e-6, 0.01, 0.3, 0.5, 0.77, 0.999, 1.0] {
            let mu = t.cos_theta_at(c);
            assert!((t.cumulative(mu) - c).abs() < 1e-12, "c={c}: {}", t.cumulative(mu));
        }
        assert!((t.cumulative(-1.0) - 1.0).abs() < 1e-15);
    }

    #[test]
    fn a_fine_table_reproduces_hg() {
        let g = 0.8;
        let t = hg_table(g, 1441);
        assert!((t.given_integral() - 1.0).abs() < 1e-4, "{}", t.given_integral());
        assert!((t.asymmetry() - g).abs() < 1e-4, "{}", t.asymmetry());
        // HG cumulative from the forward direction, in closed form.
        for &mu in &[0.99, 0.9, 0.5, 0.0, -0.7] {
            let exact = (1.0 - g * g) / (2.0 * g) * (1.0 / (1.0 - g) - 1.0 / (1.0 + g * g - 2.0 * g * mu).sqrt());
            assert!((t.cumulative(mu) - exact).abs() < 1e-4, "mu={mu}: {} vs {exact}", t.cumulative(mu));
        }
    }

    #[test]
    fn bad_tables_are_rejected() {
        let m = PhaseMatrix::non_polarizing(1.0);
        assert!(matches!(PhaseTable::new(&[0.0], &[m]), Err(TableError::TooFewAngles(1))));
        assert!(PhaseTable::new(&[0.1, PI], &[m, m]).is_err());
        assert!(PhaseTable::new(&[0.0, 2.0, 1.0, PI], &[m, m, m, m]).is_err());
        let neg = PhaseMatrix::non_polarizing(-1.0);
        assert!(PhaseTable::new(&[0.0, PI], &[m, neg]).is_err());
        let zero = PhaseMatrix::non_polarizing(0.0);
        assert_eq!(PhaseTable::new(&[0.0, PI], &[zero, zero]).unwrap_err(), TableError::ZeroPhaseFunction);
    }

    #[test]
    fn linear_cells_handle_zeros() {
        // F11 = 0 at the forward end: a linear cell, sampled exactly.
        let theta = [0.0, PI / 2.0, PI];
        let m = [PhaseMatrix::non_polarizing(0.0), PhaseMatrix::non_polarizing(1.0), PhaseMatrix::non_polarizing(1.0)];
        let t = PhaseTable::new(&theta, &m).unwrap();
        for &c in &[0.0, 0.1, 0.2, 0.6, 1.0] {
            let mu = t.cos_theta_at(c);
            assert!((t.cumulative(mu) - c).abs() < 1e-12);
        }
        assert!(t.matrix(1.0).f11 == 0.0);
    }
}
