//! The cumulative look-up table of the paper's section 3: C(θ) = ∫₀^θ
//! F11(θ′) sin θ′ dθ′ (per radian of azimuth), on a grid that is dense near
//! 0 and π where forward and backward peaks live. With it the probability of
//! scattering into a wedge θ ∈ [θ1, θ2], φ ∈ [φ1, φ2] is (φ2 − φ1)·(C(θ2) −
//! C(θ1)) (paper, eq. 2), and θ can be drawn inside the wedge by inverting C.
//!
//! C is piecewise linear between grid nodes; every quantity derived from it
//! (probabilities, the sampler's density) uses that same piecewise-linear C,
//! so the sampler's density is known exactly and estimates built on it stay
//! unbiased whatever the grid.

use crate::optics::phase::PhaseFunction;
use std::f64::consts::PI;

#[derive(Debug, Clone)]
pub struct PhaseLut {
    theta: Vec<f64>,
    cdf: Vec<f64>,
    /// `start[j]`: the segment holding θ = j·π/INDEX_CELLS, so a lookup is
    /// O(1) instead of a binary search.
    start: Vec<u32>,
}

const INDEX_CELLS: usize = 8192;

/// Grid nodes; 4096 resolve a 10 µm droplet's 0.5° diffraction lobe.
const NODES: usize = 4097;
/// Sub-steps of Simpson's rule between two nodes.
const SUBSTEPS: usize = 8;

impl PhaseLut {
    pub fn new(phase: &dyn PhaseFunction) -> Self {
        // θ(u) = π (u − sin 2πu / 2π): dθ/du vanishes at both ends, so the
        // nodes crowd toward 0 and π.
        let theta: Vec<f64> = (0..NODES)
            .map(|i| {
                let u = i as f64 / (NODES - 1) as f64;
                PI * (u - (2.0 * PI * u).sin() / (2.0 * PI))
            })
            .collect();
        let integrand = |t: f64| phase.matrix(t.cos()).f11 * t.sin();
        let mut cdf = Vec::with_capacity(NODES);
        cdf.push(0.0);
        for w in theta.windows(2) {
            let (a, b) = (w[0], w[1]);
            let h = (b - a) / SUBSTEPS as f64;
            let mut s = integrand(a) + integrand(b);
            for k in 1..SUBSTEPS {
                s += integrand(a + k as f64 * h) * if k % 2 == 1 { 4.0 } else { 2.0 };
            }
            let last = *cdf.last().expect("seeded");
            cdf.push(last + s * h / 3.0);
        }
        let start = (0..=INDEX_CELLS)
            .map(|j| {
                let t = PI * j as f64 / INDEX_CELLS as f64;
                theta.partition_point(|&x| x <= t).saturating_sub(1).min(NODES - 2) as u32
            })
            .collect();
        Self { theta, cdf, start }
    }

    /// ∫ over the whole sphere of F11, divided by 2π; 1/(2π) when F is normalized.
    pub fn total(&self) -> f64 {
        *self.cdf.last().expect("non-empty")
    }

    #[inline]
    fn segment(&self, theta: f64) -> usize {
        let t = theta.clamp(0.0, PI);
        let cell = ((t / PI) * INDEX_CELLS as f64) as usize;
        let cell = cell.min(INDEX_CELLS);
        // The segment lies between this cell's first and the next cell's
        // first; near 0 and π a cell holds many nodes, so bisect.
        let lo = self.start[cell] as usize;
        let hi = self.start[(cell + 1).min(INDEX_CELLS)] as usize;
        if hi <= lo + 1 {
            let mut i = lo;
            while i < NODES - 2 && self.theta[i + 1] <= t {
                i += 1;
            }
            return i;
        }
        // The last segment in [lo, hi] whose start is ≤ t.
        (lo + self.theta[lo + 1..=hi].partition_point(|&x| x <= t)).min(NODES - 2)
    }

    /// C(θ), piecewise linear.
    pub fn cdf(&self, theta: f64) -> f64 {
        let i = self.segment(theta);
        let t = theta.clamp(0.0, PI);
        let f = (t - self.theta[i]) / (self.theta[i + 1] - self.theta[i]);
        self.cdf[i] + f * (self.cdf[i + 1] - self.cdf[i])
    }

    /// dC/dθ of the piecewise-linear C at θ: the density (per radian of θ
    /// and of φ) with which `invert` draws θ, up to the wedge's normalization.
    pub fn slope(&self, theta: f64) -> f64 {
        let i = self.segment(theta);
        (self.cdf[i + 1] - self.cdf[i]) / (self.theta[i + 1] - self.theta[i])
    }

    /// θ with C(θ) = c.
    pub fn invert(&self, c: f64) -> f64 {
        let c = c.clamp(0.0, self.total());
        let i = match self.cdf.binary_search_by(|x| x.total_cmp(&c)) {
            Ok(i) => i.min(NODES - 2),
            Err(i) => i.saturating_sub(1).min(NODES - 2),
        };
        // Skip flat segments (F = 0) to the right.
        let mut i = i;
        while i < NODES - 2 && self.cdf[i + 1] <= c && self.cdf[i + 1] == self.cdf[i] {
            i += 1;
        }
        let dc = self.cdf[i + 1] - self.cdf[i];
        let f = if dc > 0.0 { (c - self.cdf[i]) / dc } else { 0.0 };
        self.theta[i] + f.clamp(0.0, 1.0) * (self.theta[i + 1] - self.theta[i])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optics::phase::build;
    use crate::scene::PhaseSpec;

    #[test]
    fn total_is_one_over_two_pi_and_inverse_round_trips() {
        for spec in [PhaseSpec::HenyeyGreenstein { g: 0.95 }, PhaseSpec::Rayleigh { depolarization: 0.0 }, PhaseSpec::Isotropic] {
            let lut = PhaseLut::new(build(&spec).as_ref());
            assert!((lut.total() * 2.0 * PI - 1.0).abs() < 1e-7, "{spec:?}: {}", lut.total() * 2.0 * PI);
            for &t in &[1e-4, 0.01, 0.3, 1.5, 3.0, 3.1] {
                let back = lut.invert(lut.cdf(t));
                assert!((back - t).abs() < 1e-9, "{spec:?} θ={t}: {back}");
            }
        }
    }
}
