//! Two-term Henyey–Greenstein phase function (Kattawar 1975; Irvine 1965):
//! F = w·HG(g_f) + (1 − w)·HG(g_b), a forward lobe g_f > 0 and a backward
//! lobe g_b < 0. Like HG it carries no polarization (non-polarizing matrix).
//! Sampling picks a lobe with probability w, then inverts that lobe's CDF,
//! which is exact for the mixture; g = w·g_f + (1 − w)·g_b.

use super::phase::{HenyeyGreenstein, PhaseFunction, PhaseMatrix};

#[derive(Clone, Copy, Debug)]
pub struct TwoTermHg {
    forward: HenyeyGreenstein,
    backward: HenyeyGreenstein,
    g_forward: f64,
    g_backward: f64,
    weight: f64,
}

impl TwoTermHg {
    /// `weight` in [0, 1] is the share of the forward lobe; |g| < 1.
    pub fn new(g_forward: f64, g_backward: f64, weight: f64) -> Self {
        Self {
            forward: HenyeyGreenstein::new(g_forward),
            backward: HenyeyGreenstein::new(g_backward),
            g_forward,
            g_backward,
            weight,
        }
    }

    pub fn f11(&self, cos_theta: f64) -> f64 {
        self.weight * self.forward.f11(cos_theta) + (1.0 - self.weight) * self.backward.f11(cos_theta)
    }
}

impl PhaseFunction for TwoTermHg {
    /// F12 ≡ 0.
    fn keeps_natural_light(&self) -> bool {
        true
    }
    fn matrix(&self, cos_theta: f64) -> PhaseMatrix {
        PhaseMatrix::non_polarizing(self.f11(cos_theta))
    }

    /// `u` < w selects the forward lobe and is rescaled to a fresh uniform
    /// u/w (likewise (u − w)/(1 − w) for the backward lobe): one uniform
    /// serves both choices.
    fn sample_cos_theta(&self, u: f64) -> f64 {
        let w = self.weight;
        if u < w {
            self.forward.sample_cos_theta(u / w)
        } else if w < 1.0 {
            self.backward.sample_cos_theta(((u - w) / (1.0 - w)).min(1.0))
        } else {
            self.forward.sample_cos_theta(u)
        }
    }

    fn asymmetry(&self) -> f64 {
        self.weight * self.g_forward + (1.0 - self.weight) * self.g_backward
    }

    fn name(&self) -> String {
        format!("two_term_hg(g_f={}, g_b={}, w={})", self.g_forward, self.g_backward, self.weight)
    }

    fn cumulative(&self, cos_theta: f64) -> f64 {
        self.weight * self.forward.cumulative(cos_theta) + (1.0 - self.weight) * self.backward.cumulative(cos_theta)
    }
}
