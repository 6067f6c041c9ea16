//! Where the volume estimate puts its scattering point along a camera ray.
//! The light it carries flies from the photon at x to the point y at
//! distance t on the ray, so it falls as 1/r(t)², r the distance from x:
//! strongly peaked where the ray passes closest to x. Equiangular sampling
//! (Kulla and Fajardo 2012) draws t with density ∝ 1/r², uniform in the
//! angle that y subtends at x, which cancels that factor. The phase
//! function at y can favour other parts of the ray (a ray passing a few
//! metres from x sees forward scattering far from x), so the sampler is a
//! one-sample mixture of equiangular and uniform distances: its weight is
//! never more than twice either one's.

/// Share of the equiangular component of the mixture.
const EQUIANGULAR_SHARE: f64 = 0.5;

/// Distances [t₀, t₁] along the ray `origin + t·omega`, sampled about the
/// point `x` off the ray.
#[derive(Debug, Clone, Copy)]
pub struct RayDistance {
    t0: f64,
    t1: f64,
    /// Distance along the ray of its closest approach to x, and that
    /// closest distance (m).
    t_closest: f64,
    miss_m: f64,
    /// Angles atan((t − t_closest)/miss) at t₀ and t₁; None when x lies on
    /// the ray, where only the uniform part is used.
    angles: Option<(f64, f64)>,
}

impl RayDistance {
    pub fn new(origin: glam::DVec3, omega: glam::DVec3, x: glam::DVec3, t0: f64, t1: f64) -> Self {
        let rel = x - origin;
        let t_closest = rel.dot(omega);
        let miss_m = (rel - omega * t_closest).length();
        let angles = (miss_m > 1e-9 * (t1 - t0).max(1.0)).then(|| (((t0 - t_closest) / miss_m).atan(), ((t1 - t_closest) / miss_m).atan()));
        let angles = angles.filter(|(a, b)| b > a);
        Self { t0, t1, t_closest, miss_m, angles }
    }

    /// A distance from two uniforms.
    pub fn sample(&self, pick: f64, u: f64) -> f64 {
        match self.angles {
            Some((a, b)) if pick < EQUIANGULAR_SHARE => (self.t_closest + self.miss_m * (a + u * (b - a)).tan()).clamp(self.t0, self.t1),
            _ => self.t0 + u * (self.t1 - self.t0),
        }
    }

    /// Density of `sample` at distance `t` (m⁻¹), 0 outside [t₀, t₁].
    pub fn density(&self, t: f64) -> f64 {
        if t < self.t0 || t > self.t1 {
            return 0.0;
        }
        let uniform = 1.0 / (self.t1 - self.t0);
        match self.angles {
            Some((a, b)) => {
                let d = t - self.t_closest;
                let equiangular = self.miss_m / ((b - a) * (self.miss_m * self.miss_m + d * d));
                EQUIANGULAR_SHARE * equiangular + (1.0 - EQUIANGULAR_SHARE) * uniform
            }
            None => uniform,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::source::test_rng::Lcg;
    use crate::engine::source::Uniform;
    use glam::DVec3;

    fn sampler() -> RayDistance {
        RayDistance::new(DVec3::ZERO, DVec3::new(0.0, 0.01, 1.0).normalize(), DVec3::new(0.7, 0.0, 100.0), 5.0, 95.0)
    }

    /// The density integrates to one over [t₀, t₁] (midpoint rule).
    #[test]
    fn density_is_normalized() {
        let s = sampler();
        let n = 200_000;
        let h = 90.0 / n as f64;
        let total: f64 = (0..n).map(|i| s.density(5.0 + (i as f64 + 0.5) * h) * h).sum();
        assert!((total - 1.0).abs() < 1e-6, "{total}");
        assert_eq!(s.density(4.9), 0.0);
        assert_eq!(s.density(95.1), 0.0);
    }

    /// Samples fall in 30 bins as the density says (χ², 29 dof, 99.9 % limit 58.3).
    #[test]
    fn samples_follow_the_density() {
        let s = sampler();
        let mut rng = Lcg(17);
        let n = 300_000;
        let edges: Vec<f64> = (0..=30).map(|k| 5.0 + 3.0 * k as f64).collect();
        let mut counts = [0u32; 30];
        for _ in 0..n {
            let t = s.sample(rng.uniform(), rng.uniform());
            counts[(((t - 5.0) / 3.0) as usize).min(29)] += 1;
        }
        let mut chi2 = 0.0;
        for k in 0..30 {
            let m = 2000;
            let h = (edges[k + 1] - edges[k]) / m as f64;
            let p: f64 = (0..m).map(|i| s.density(edges[k] + (i as f64 + 0.5) * h) * h).sum();
            let e = p * n as f64;
            chi2 += (counts[k] as f64 - e).powi(2) / e;
        }
        assert!(chi2 < 58.3, "χ² {chi2}");
    }

    /// A point on the ray itself leaves only the uniform part.
    #[test]
    fn point_on_the_ray_uses_uniform_distances() {
        let s = RayDistance::new(DVec3::ZERO, DVec3::Z, DVec3::new(0.0, 0.0, 50.0), 5.0, 95.0);
        assert!((s.density(20.0) - 1.0 / 90.0).abs() < 1e-15);
    }
}
