//! The small-angle double-scattering approximation for a coaxial lidar in a
//! homogeneous cloud: the analytic reference that the Monte Carlo order-2
//! return is compared with (docs/multiple-scattering.md).
//!
//! A photon scattered forward by θ at depth z′ and backscattered at depth z
//! (or backscattered at z and scattered forward by θ on its way down at z′)
//! returns at almost the time of a single backscatter from z and is
//! attenuated along almost the same path. It is seen when its lateral
//! offset (z − z′)·tan θ stays inside the receiver's footprint ρ·R at the
//! scattering point that the receiver must see: R the range of z for the
//! outbound case, of z′ for the return case. So, per unit single-scattering
//! return,
//!
//! ```text
//! P2/P1(z) = σ_s ∫₀ᶻ [C(θ_out(z′)) + C(θ_ret(z′))] dz′,
//! θ_out = atan(ρ R(z) / (z − z′)),   θ_ret = atan(ρ R(z′) / (z − z′)),
//! C(θ)  = 2π ∫₀^θ F11(t) · F11(π − t)/F11(π) · sin t dt,
//! ```
//!
//! the form of the second-order term of the small-angle models (Eloranta
//! 1998), with the near-backscatter shape of the phase function kept
//! (Hogan 2008 shows how to include it; `flat_backscatter` drops it). Beam
//! divergence and aperture size are neglected against the footprint, and
//! angles are capped at 90°, where the approximation has long failed anyway.

use crate::optics::phase::PhaseFunction;
use std::f64::consts::{FRAC_PI_2, PI};

/// Smallest tabulated angle, rad; C is ∝ θ² below it and taken as 0.
const THETA_MIN: f64 = 1e-6;
const NODES: usize = 2400;

/// C(θ) tabulated on a logarithmic grid from `THETA_MIN` to π/2.
#[derive(Clone, Debug)]
pub struct SmallAngleDouble {
    log_theta_min: f64,
    log_step: f64,
    captured: Vec<f64>,
}

impl SmallAngleDouble {
    /// Tabulates C for `phase`; with `flat_backscatter` the factor
    /// F11(π − t)/F11(π) is replaced by 1.
    pub fn new(phase: &dyn PhaseFunction, flat_backscatter: bool) -> Self {
        let f_back = phase.matrix(-1.0).f11;
        let integrand = |t: f64| {
            let shape = if flat_backscatter || f_back <= 0.0 { 1.0 } else { phase.matrix((PI - t).cos()).f11 / f_back };
            2.0 * PI * phase.matrix(t.cos()).f11 * shape * t.sin()
        };
        let log_theta_min = THETA_MIN.ln();
        let log_step = (FRAC_PI_2.ln() - log_theta_min) / (NODES - 1) as f64;
        let mut captured = Vec::with_capacity(NODES);
        let mut acc = 0.0;
        let mut prev = THETA_MIN;
        captured.push(0.0);
        for i in 1..NODES {
            let theta = (log_theta_min + i as f64 * log_step).exp();
            // Simpson on each interval; the grid is fine against the peak.
            let mid = 0.5 * (prev + theta);
            acc += (theta - prev) / 6.0 * (integrand(prev) + 4.0 * integrand(mid) + integrand(theta));
            captured.push(acc);
            prev = theta;
        }
        Self { log_theta_min, log_step, captured }
    }

    /// C(θ): the weighted share of scattering within θ of forward.
    pub fn captured(&self, theta: f64) -> f64 {
        if theta <= THETA_MIN {
            return 0.0;
        }
        let x = ((theta.min(FRAC_PI_2).ln() - self.log_theta_min) / self.log_step).min((NODES - 1) as f64);
        let i = (x.floor() as usize).min(NODES - 2);
        let f = x - i as f64;
        self.captured[i] * (1.0 - f) + self.captured[i + 1] * f
    }

    /// P2/P1 at penetration depth `depth_m` for a field of view of half-angle
    /// `fov_rad`, a cloud base at range `base_range_m` and scattering
    /// coefficient `sigma_s_per_m`.
    pub fn ratio_at(&self, sigma_s_per_m: f64, base_range_m: f64, fov_rad: f64, depth_m: f64) -> f64 {
        if depth_m <= 0.0 {
            return 0.0;
        }
        let steps = 2000;
        let du = depth_m / steps as f64;
        // u = z − z′, Simpson's rule; the integrand is bounded (C(π/2) at u → 0).
        let g = |u: f64| {
            let out = self.captured(((fov_rad * (base_range_m + depth_m)) / u).atan());
            let ret = self.captured(((fov_rad * (base_range_m + depth_m - u)) / u).atan());
            out + ret
        };
        let mut sum = g(1e-9 * du) + g(depth_m);
        for i in 1..steps {
            let u = i as f64 * du;
            sum += if i % 2 == 1 { 4.0 } else { 2.0 } * g(u);
        }
        sigma_s_per_m * sum * du / 3.0
    }

    /// P2/P1 over a range cell [`from_m`, `to_m`] of penetration depth: both
    /// returns integrated over the cell, weighted by the single-scattering
    /// return exp(−2σz)/R² (extinction `sigma_per_m`).
    pub fn cell_ratio(&self, sigma_per_m: f64, sigma_s_per_m: f64, base_range_m: f64, fov_rad: f64, from_m: f64, to_m: f64) -> f64 {
        let points = 8;
        let (mut num, mut den) = (0.0, 0.0);
        for k in 0..points {
            let z = from_m + (k as f64 + 0.5) / points as f64 * (to_m - from_m);
            let w = (-2.0 * sigma_per_m * z).exp() / (base_range_m + z).powi(2);
            num += w * self.ratio_at(sigma_s_per_m, base_range_m, fov_rad, z);
            den += w;
        }
        if den > 0.0 { num / den } else { 0.0 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optics::phase::build;
    use crate::scene::PhaseSpec;

    #[test]
    fn isotropic_capture_is_the_cone_share() {
        let p = build(&PhaseSpec::Isotropic);
        let c = SmallAngleDouble::new(p.as_ref(), false);
        for theta in [0.01, 0.3, 1.2] {
            let exact = 0.5 * (1.0 - f64::cos(theta));
            // Linear interpolation on the log grid: ~2e-5 relative.
            assert!((c.captured(theta) - exact).abs() < 1e-4 * exact, "{theta}: {} vs {exact}", c.captured(theta));
        }
        assert!((c.captured(2.0) - 0.5).abs() < 1e-9);
    }

    #[test]
    fn isotropic_ratio_matches_an_independent_quadrature() {
        // Isotropic scattering has C(θ) = (1 − cos θ)/2 and cos(atan(a/u)) =
        // u/√(a² + u²): P2/P1 by a plain midpoint rule, angles from 0.04 rad to π/2.
        let p = build(&PhaseSpec::Isotropic);
        let c = SmallAngleDouble::new(p.as_ref(), true);
        let (sigma_s, r0, rho, z) = (0.01, 1000.0, 0.002, 50.0);
        let steps = 200_000;
        let du = z / steps as f64;
        let expected: f64 = (0..steps)
            .map(|i| {
                let u = (i as f64 + 0.5) * du;
                let (a_out, a_ret) = (rho * (r0 + z), rho * (r0 + z - u));
                0.5 * (1.0 - u / a_out.hypot(u)) + 0.5 * (1.0 - u / a_ret.hypot(u))
            })
            .sum::<f64>()
            * sigma_s
            * du;
        let r = c.ratio_at(sigma_s, r0, rho, z);
        assert!((r - expected).abs() < 1e-4 * expected, "{r} vs {expected}");
    }
}
