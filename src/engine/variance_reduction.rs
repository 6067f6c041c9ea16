//! Variance reduction for the semi-analytic mode (paper, section 2.2): every
//! technique here changes how histories are sampled and corrects the photon
//! weight exactly, so expectations are unchanged; direct mode never uses it.
//!
//! * **Forced collision** (biased free paths): a flight that would end on a
//!   surface splits into an uncollided branch that reaches the surface with
//!   weight w·e^−τ, and a collided branch of weight w·(1 − e^−τ) whose free
//!   path is drawn from the exponential truncated before the surface. Every
//!   launched photon then lights the target, not only the e^−τ that get
//!   through unscattered.
//! * **Implicit absorption**: the weight is multiplied by the albedo at each
//!   interaction instead of killing the photon.
//! * **Directions biased toward the receiver**: with probability q, a new
//!   direction is drawn uniformly in a cone about the direction to the
//!   receiver instead of from the phase function or BRDF. The weight is
//!   multiplied by p/((1 − q)·p + q·p_cone) (the one-sample mixture
//!   estimator), which is at most 1/(1 − q).
//! * **Weight window**: Russian roulette below `roulette_below` (survivors
//!   get `survival_weight`), splitting into equal copies above `split_above`.
//!
//! The double local estimate through camera-visible surface points and the
//! volume estimate through camera-visible scattering points (with its
//! equiangular distances, `ray_distance`, and several stratified aperture
//! points) belong to the estimator (`local_estimate`). Stratified emission
//! belongs to the sources (`stratify`).

use super::source::Uniform;
use crate::scene::{ForcedCollision, VarianceReduction, VolumeEstimate};
use glam::DVec3;
use serde::Serialize;
use std::f64::consts::PI;

/// What variance reduction did in a render, summed over all photons.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
pub struct VrCounts {
    /// Forced-collision splits: uncollided branches created.
    pub forced_splits: u64,
    /// Copies created by the weight window above `split_above`.
    pub window_splits: u64,
    /// Photons killed by Russian roulette.
    pub roulette_killed: u64,
    /// Photons that survived Russian roulette (with a raised weight).
    pub roulette_survived: u64,
    /// Directions drawn from the receiver cone instead of the phase function or BRDF.
    pub receiver_biased: u64,
}

impl VrCounts {
    pub fn add(&mut self, o: &VrCounts) {
        self.forced_splits += o.forced_splits;
        self.window_splits += o.window_splits;
        self.roulette_killed += o.roulette_killed;
        self.roulette_survived += o.roulette_survived;
        self.receiver_biased += o.receiver_biased;
    }
}

/// The variance-reduction settings turned into absolute weights for one render.
#[derive(Clone, Copy, Debug)]
pub struct WeightWindow {
    pub forced_collision: ForcedCollision,
    pub roulette_below_j: f64,
    pub survival_j: f64,
    pub split_above_j: f64,
    pub receiver_bias: f64,
    pub cone_cos: f64,
    pub surface_estimate: bool,
    pub volume_estimate: VolumeEstimate,
    pub stratified_emission: bool,
    pub volume_aperture_samples: u32,
}

impl WeightWindow {
    pub fn new(vr: &VarianceReduction, launch_weight_j: f64) -> Self {
        Self {
            forced_collision: vr.forced_collision,
            roulette_below_j: vr.roulette_below * launch_weight_j,
            survival_j: vr.survival_weight * launch_weight_j,
            split_above_j: vr.split_above * launch_weight_j,
            receiver_bias: vr.receiver_bias,
            cone_cos: vr.receiver_cone_half_angle_rad.cos(),
            surface_estimate: vr.surface_estimate,
            // The natural density the estimate is balanced against assumes
            // unbiased directions.
            volume_estimate: if vr.receiver_bias > 0.0 { VolumeEstimate::Off } else { vr.volume_estimate },
            stratified_emission: vr.stratified_emission,
            volume_aperture_samples: vr.volume_aperture_samples,
        }
    }

    /// Whether a flight of a photon with `interactions` so far is forced.
    #[inline]
    pub fn forces(&self, interactions: u32) -> bool {
        match self.forced_collision {
            ForcedCollision::Off => false,
            ForcedCollision::First => interactions == 0,
            ForcedCollision::All => true,
        }
    }

    /// Russian roulette: returns the new weight (0 when killed). Unbiased:
    /// a photon of weight w < w_low survives with probability w / w_s and
    /// then carries w_s.
    #[inline]
    pub fn roulette(&self, weight_j: f64, rng: &mut impl Uniform, counts: &mut VrCounts) -> f64 {
        if weight_j >= self.roulette_below_j || weight_j <= 0.0 {
            return weight_j;
        }
        if rng.uniform() * self.survival_j < weight_j {
            counts.roulette_survived += 1;
            self.survival_j
        } else {
            counts.roulette_killed += 1;
            0.0
        }
    }

    /// Number of equal copies a photon of `weight_j` is split into (1: none).
    #[inline]
    pub fn copies(&self, weight_j: f64) -> u32 {
        if weight_j <= self.split_above_j {
            1
        } else {
            ((weight_j / self.split_above_j).ceil() as u32).min(MAX_COPIES)
        }
    }
}

/// Bounds the work one weight-window split can create.
const MAX_COPIES: u32 = 64;

/// Optical depth below which a flight is not worth forcing: the collided
/// branch would carry almost nothing and roulette would kill it anyway.
pub const MIN_FORCED_OPTICAL_DEPTH: f64 = 1e-3;

/// −ln(1 − u·(1 − e^−τ)): an optical depth drawn from the exponential
/// truncated to [0, τ), for `one_minus_t` = 1 − e^−τ.
#[inline]
pub fn truncated_optical_depth(u: f64, one_minus_t: f64) -> f64 {
    -(-u * one_minus_t).ln_1p()
}

/// The cone of directions toward the receiver seen from a point.
#[derive(Clone, Copy, Debug)]
pub struct ReceiverCone {
    pub axis: DVec3,
    pub cos_half_angle: f64,
}

impl ReceiverCone {
    pub fn toward(point: DVec3, receiver: DVec3, cos_half_angle: f64) -> Option<Self> {
        let axis = (receiver - point).try_normalize()?;
        Some(Self { axis, cos_half_angle })
    }

    /// Density of the uniform cone distribution, sr⁻¹ (0 outside).
    #[inline]
    pub fn pdf(&self, w: DVec3) -> f64 {
        if w.dot(self.axis) >= self.cos_half_angle {
            1.0 / (2.0 * PI * (1.0 - self.cos_half_angle))
        } else {
            0.0
        }
    }

    /// A direction drawn uniformly in the cone.
    pub fn sample(&self, u1: f64, u2: f64) -> DVec3 {
        let cos_t = 1.0 - u1 * (1.0 - self.cos_half_angle);
        let sin_t = (1.0 - cos_t * cos_t).max(0.0).sqrt();
        let phi = 2.0 * PI * u2;
        let (t1, t2) = super::geometry::orthonormal_basis(self.axis);
        (t1 * (sin_t * phi.cos()) + t2 * (sin_t * phi.sin()) + self.axis * cos_t).normalize()
    }
}

/// Weight factor of the one-sample mixture (1 − q)·p + q·p_cone for a
/// direction whose natural density is `p` (sr⁻¹).
#[inline]
pub fn mixture_weight(p: f64, p_cone: f64, q: f64) -> f64 {
    let mix = (1.0 - q) * p + q * p_cone;
    if mix > 0.0 {
        p / mix
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::engine::source::test_rng::Lcg;

    #[test]
    fn roulette_preserves_the_mean_weight() {
        let vr = VarianceReduction { roulette_below: 0.1, survival_weight: 0.5, ..Default::default() };
        let ww = WeightWindow::new(&vr, 1.0);
        let mut rng = Lcg(3);
        let mut counts = VrCounts::default();
        let n = 1_000_000;
        let w = 0.02;
        let sum: f64 = (0..n).map(|_| ww.roulette(w, &mut rng, &mut counts)).sum();
        // Binomial: survivors ~ n·p, p = w/w_s = 0.04.
        let p: f64 = w / 0.5;
        let sigma = (n as f64 * p * (1.0 - p)).sqrt() * 0.5;
        assert!((sum - n as f64 * w).abs() < 4.0 * sigma, "{sum}");
        assert_eq!(counts.roulette_killed + counts.roulette_survived, n);
        assert_eq!(ww.roulette(0.2, &mut rng, &mut counts), 0.2);
    }

    #[test]
    fn truncated_free_paths_stay_before_the_surface_and_have_the_right_mean() {
        let tau_max: f64 = 2.0;
        let one_minus_t = 1.0 - (-tau_max).exp();
        let mut rng = Lcg(9);
        let n = 200_000;
        let mut sum = 0.0;
        for _ in 0..n {
            let t = truncated_optical_depth(rng.uniform(), one_minus_t);
            assert!((0.0..tau_max).contains(&t));
            sum += t;
        }
        // Mean of the truncated exponential: 1 − τ e^−τ/(1 − e^−τ).
        let mean = 1.0 - tau_max * (-tau_max).exp() / one_minus_t;
        let sigma = 0.55 / (n as f64).sqrt();
        assert!((sum / n as f64 - mean).abs() < 4.0 * sigma);
    }

    #[test]
    fn cone_samples_are_inside_and_the_mixture_is_unbiased() {
        let cone = ReceiverCone::toward(DVec3::ZERO, DVec3::new(0.0, 3.0, 4.0), (0.3f64).cos()).unwrap();
        let mut rng = Lcg(5);
        // E_mix[f·p/mix] = ∫ f p dΩ for f = 1 and p = isotropic: must be 1.
        let q = 0.3;
        let p_iso = 1.0 / (4.0 * PI);
        let n = 400_000;
        let mut sum = 0.0;
        let mut sum_sq = 0.0;
        for _ in 0..n {
            let w = if rng.uniform() < q {
                let w = cone.sample(rng.uniform(), rng.uniform());
                assert!(w.dot(cone.axis) >= cone.cos_half_angle - 1e-12);
                w
            } else {
                let z = 1.0 - 2.0 * rng.uniform();
                let phi = 2.0 * PI * rng.uniform();
                let s = (1.0 - z * z).sqrt();
                DVec3::new(s * phi.cos(), s * phi.sin(), z)
            };
            let x = mixture_weight(p_iso, cone.pdf(w), q);
            sum += x;
            sum_sq += x * x;
        }
        let mean = sum / n as f64;
        let se = ((sum_sq / n as f64 - mean * mean) / n as f64).sqrt();
        assert!((mean - 1.0).abs() < 4.0 * se, "{mean} ± {se}");
        assert!(mixture_weight(1.0, 5.0, 0.2) <= 1.0 / 0.8);
    }
}
