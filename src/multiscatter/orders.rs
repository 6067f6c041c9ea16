//! The small-angle multiple-scattering model with every order written out:
//! the formulation that Hogan's `multiscatter` code (option `-explicit n`,
//! file `explicit.c`, described there as "equivalent to Eloranta's
//! formulation", E. W. Eloranta, Appl. Opt. 37, 2464–2472, 1998) evaluates
//! order by order, here for a homogeneous cloud. It shares the physics of
//! [`super::PvcModel`] (Gaussian forward lobe of width Θ, rate σ on the way
//! out by the equivalent-medium theorem, straight return, point receiver,
//! flat phase function near 180°) but sums the orders instead of carrying
//! moments, so it checks the PVC method's treatment of the non-Gaussian
//! photon distribution.
//!
//! A photon forward-scattered at depths z₁ … zₙ and backscattered at z has,
//! for given zᵢ, a Gaussian lateral offset of mean square
//! W = R²ρ_t² + Θ² Σ (z − zᵢ)² (each kick moves it by θᵢ(z − zᵢ)), so a
//! top-hat field of view ρ_r takes 1 − exp(−ρ_r²R²/W) of it. Its energy
//! relative to the single-scattering return is σⁿ dz₁…dzₙ (the
//! equivalent medium attenuates every order like the unscattered beam), so
//! the (n+1)-th order is, with zᵢ = z(1 − uᵢ) for uᵢ uniform on [0, 1],
//!
//! ```text
//! Pₙ₊₁/P₁ = (σz)ⁿ/n! · E[1 − exp(−ρ_r²R²/(R²ρ_t² + Θ²z² Σ uᵢ²))] / (1 − exp(−ρ_r²/ρ_t²)).
//! ```
//!
//! With [`GaussianOrders::droplet_shape`] the phase function near 180° is
//! Hogan's (2008) droplet fit s(γ) = 0.2 + 0.3 exp(−16γ²/Θ²) +
//! 0.5 exp(−0.16γ²/Θ²) instead of flat. For given zᵢ the lateral offset r
//! and the co-angle γ = θ − r/R are jointly Gaussian, with ⟨r²⟩ = W,
//! ⟨r·θ⟩ = Rρ_t² + Θ² Σ (z − zᵢ), ⟨θ²⟩ = ρ_t² + nΘ², so each Gaussian term
//! exp(−βγ²) of s averages in closed form over the photons inside the
//! footprint (a = ρ_r²R²): with k = ⟨r·γ⟩/W, V = ⟨γ²⟩ − ⟨r·γ⟩²/W (the
//! spread of γ at given r) and q = 1 + βV,
//!
//! ```text
//! E[1{|r|² < a} exp(−β|γ|²)] = (1/q)(W′/W)(1 − exp(−a/W′)),   1/W′ = 1/W + βk²/q.
//! ```
//!
//! The expectation is a Monte Carlo average over a fixed set of uniform
//! samples (deterministic; about 0.3 % statistical error at 8192 samples),
//! all orders from one set of partial sums.

use super::PvcProfile;

/// Gaussian-lobe orders for a homogeneous cloud seen from below.
#[derive(Clone, Debug)]
pub struct GaussianOrders {
    /// Extinction σ, m⁻¹.
    pub extinction_per_m: f64,
    /// Range R₀ of the cloud base, m.
    pub base_range_m: f64,
    /// Laser rms divergence ρ_t, rad.
    pub divergence_rad: f64,
    /// Forward-lobe width Θ, rad.
    pub lobe_rad: f64,
    /// Uniform samples per expectation.
    pub samples: usize,
    /// Hogan's droplet fit near 180° instead of a flat phase function.
    pub droplet_shape: bool,
}

/// Terms (weight, β Θ²) of Hogan's droplet fit s(γ) = Σ weight·exp(−β γ²).
const DROPLET_FIT: [(f64, f64); 3] = [(0.2, 0.0), (0.3, 16.0), (0.5, 0.16)];

/// Highest order of forward scattering summed.
const MAX_FORWARD: usize = 60;

impl GaussianOrders {
    pub fn new(extinction_per_m: f64, base_range_m: f64, divergence_rad: f64, lobe_rad: f64) -> Self {
        Self { extinction_per_m, base_range_m, divergence_rad, lobe_rad, samples: 8192, droplet_shape: false }
    }

    /// Pₙ₊₁/P₁ for n = 1, 2, … forward scatterings (element n − 1) at
    /// penetration depth `depth_m`, field of view half-angle `fov_rad`;
    /// the orders stop when the next would add under 10⁻⁶ of the sum.
    pub fn orders(&self, fov_rad: f64, depth_m: f64) -> Vec<f64> {
        if depth_m <= 0.0 {
            return Vec::new();
        }
        let range = self.base_range_m + depth_m;
        let rt2 = self.divergence_rad * self.divergence_rad;
        let a = fov_rad * fov_rad * range * range;
        let b = range * range * rt2;
        let spread = self.lobe_rad * self.lobe_rad * depth_m * depth_m;
        let tau = self.extinction_per_m * depth_m;
        let norm = 1.0 - (-fov_rad * fov_rad / rt2).exp();
        // Count of orders worth summing: the Poisson weights τⁿ/n! fall below
        // 1e-7 of their sum (e^τ) and n is past τ.
        let mut n_max = 1;
        let mut wn = tau;
        while n_max < MAX_FORWARD && (wn > 1e-7 * tau.exp() || (n_max as f64) < tau) {
            n_max += 1;
            wn *= tau / n_max as f64;
        }
        let mut seen = vec![0.0; n_max];
        let theta2 = self.lobe_rad * self.lobe_rad;
        let flat: &[(f64, f64)] = &[(1.0, 0.0)];
        let fit = if self.droplet_shape { &DROPLET_FIT[..] } else { flat };
        let mut rng = SplitMix(0x5eed_0f07_de5a);
        for _ in 0..self.samples {
            let (mut s1, mut s2) = (0.0, 0.0);
            for (i, slot) in seen.iter_mut().enumerate() {
                let u = rng.uniform();
                s1 += u;
                s2 += u * u;
                let w = b + spread * s2;
                if !self.droplet_shape {
                    *slot += 1.0 - (-a / w).exp();
                    continue;
                }
                // Moments of r and γ = θ − r/R for these scattering depths.
                let c = range * rt2 + theta2 * depth_m * s1;
                let z2 = rt2 + (i + 1) as f64 * theta2;
                let cov = c - w / range;
                let v = (z2 + w / (range * range) - 2.0 * c / range - cov * cov / w).max(0.0);
                let k = cov / w;
                *slot += fit
                    .iter()
                    .map(|&(weight, beta_theta2)| {
                        let beta = beta_theta2 / theta2;
                        let q = 1.0 + beta * v;
                        let w_prime = 1.0 / (1.0 / w + beta * k * k / q);
                        weight / q * (w_prime / w) * (1.0 - (-a / w_prime).exp())
                    })
                    .sum::<f64>();
            }
        }
        let mut weight = 1.0;
        seen.iter()
            .enumerate()
            .map(|(i, &acc)| {
                weight *= tau / (i + 1) as f64;
                weight * acc / self.samples as f64 / norm
            })
            .collect()
    }

    /// Total over single scattering: 1 + the sum of the orders.
    pub fn ratio(&self, fov_rad: f64, depth_m: f64) -> f64 {
        1.0 + self.orders(fov_rad, depth_m).iter().sum::<f64>()
    }

    /// The ratio at depths 0, h, 2h, … down to `depth_m` (h about `step_m`),
    /// for interpolation and cell averages.
    pub fn profile(&self, fov_rad: f64, depth_m: f64, step_m: f64) -> PvcProfile {
        let steps = (depth_m / step_m).ceil().max(1.0) as usize;
        let h = depth_m / steps as f64;
        PvcProfile { step_m: h, ratio: (0..=steps).map(|k| self.ratio(fov_rad, k as f64 * h)).collect() }
    }

    /// The ratio over the range cell [`from_m`, `to_m`], weighted by the
    /// single-scattering return exp(−2σz)/R² (`points` depths).
    pub fn cell_ratio(&self, fov_rad: f64, from_m: f64, to_m: f64, points: usize) -> f64 {
        let (mut num, mut den) = (0.0, 0.0);
        for k in 0..points {
            let z = from_m + (k as f64 + 0.5) / points as f64 * (to_m - from_m);
            let w = (-2.0 * self.extinction_per_m * z).exp() / (self.base_range_m + z).powi(2);
            num += w * self.ratio(fov_rad, z);
            den += w;
        }
        num / den
    }
}

/// SplitMix64: a small fixed-seed generator for the quadrature samples.
struct SplitMix(u64);

impl SplitMix {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_order_matches_a_direct_quadrature() {
        // One forward scattering: σ ∫₀ᶻ acceptance(u) du by the midpoint rule.
        let m = GaussianOrders { samples: 200_000, ..GaussianOrders::new(0.0175, 1000.0, 3.5e-5, 0.0564) };
        let (fov, z) = (1e-3, 60.0);
        let r = 1000.0 + z;
        let norm = 1.0 - (-(fov / m.divergence_rad).powi(2)).exp();
        let n = 100_000;
        let direct: f64 = (0..n)
            .map(|i| {
                let u = (i as f64 + 0.5) / n as f64 * z;
                1.0 - (-(fov * r).powi(2) / ((r * m.divergence_rad).powi(2) + (m.lobe_rad * u).powi(2))).exp()
            })
            .sum::<f64>()
            * z
            / n as f64
            * m.extinction_per_m
            / norm;
        let first = m.orders(fov, z)[0];
        assert!((first - direct).abs() < 0.01 * direct, "{first} vs {direct}");
    }

    #[test]
    fn droplet_shape_matches_a_sampled_average() {
        // One forward scattering at 20 m above the backscatter, 1 km: the
        // closed form against photons drawn from the Gaussian lobe.
        let m = GaussianOrders { droplet_shape: true, ..GaussianOrders::new(0.0175, 1000.0, 3.5e-5, 0.0564) };
        let (fov, z) = (2.5e-3, 20.0);
        let r = 1000.0 + z;
        let mut rng = SplitMix(7);
        let normal = |rng: &mut SplitMix| {
            let (u1, u2) = (rng.uniform().max(1e-300), rng.uniform());
            (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
        };
        let mut sampled = 0.0;
        let n = 400_000;
        let shape = |g2: f64| DROPLET_FIT.iter().map(|&(w, b)| w * (-b * g2 / m.lobe_rad.powi(2)).exp()).sum::<f64>();
        for _ in 0..n {
            let u = rng.uniform() * z;
            // Per transverse component: laser angle, then the kick at depth z − u.
            let mut g2 = 0.0;
            let mut r2 = 0.0;
            for _ in 0..2 {
                let t0 = normal(&mut rng) * m.divergence_rad / 2f64.sqrt();
                let kick = normal(&mut rng) * m.lobe_rad / 2f64.sqrt();
                let x = t0 * r + kick * u;
                let gamma = t0 + kick - x / r;
                g2 += gamma * gamma;
                r2 += x * x;
            }
            if r2 < (fov * r).powi(2) {
                sampled += shape(g2);
            }
        }
        sampled *= m.extinction_per_m * z / n as f64;
        let closed = m.orders(fov, z)[0];
        assert!((closed - sampled).abs() < 0.02 * sampled, "{closed} vs {sampled}");
    }

    #[test]
    fn a_wide_field_of_view_sees_every_order() {
        // With the whole distribution inside the footprint the orders are the
        // Poisson weights: the ratio is e^{σz}.
        let m = GaussianOrders::new(0.0175, 1000.0, 3.5e-5, 1e-4);
        let r = m.ratio(0.1, 100.0);
        assert!((r - (1.75f64).exp()).abs() < 1e-4 * r, "{r}");
    }
}
