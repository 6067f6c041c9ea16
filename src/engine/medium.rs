//! The stratified obscurant: up to three clouds between planes of constant z,
//! each with a polynomial extinction profile σ(z). Free paths are sampled
//! exactly against that profile: the optical depth of a straight segment is
//! integrated in closed form and inverted, with no fixed step.

use crate::optics::phase::{self, PhaseFunction};
use crate::scene::{Cloud, ExtinctionProfile, PhaseSpec, ProfileShape};
use glam::DVec3;
use std::sync::Arc;

/// A cloud ready for transport.
#[derive(Debug, Clone)]
pub struct Layer {
    pub z_start_m: f64,
    pub z_end_m: f64,
    pub profile: ExtinctionProfile,
    pub single_scattering_albedo: f64,
    pub phase: Arc<dyn PhaseFunction>,
    /// The coefficients of T(s) = s·(a₀ + s·(a₁ + s·a₂)), the profile's
    /// integral (a₀ = c₀, a₁ = c₁/2, a₂ = c₂/3), and 1/c₀ (0 when c₀ = 0),
    /// so that free paths divide once.
    tau_coeffs: [f64; 3],
    inv_c0: f64,
    /// σ constant (c₁ = c₂ = 0, c₀ > 0), whatever the declared shape.
    uniform: bool,
    /// The phase function's cos θ sampler without the dynamic call, for
    /// Henyey–Greenstein clouds (the common fog model).
    hg: Option<HgSampler>,
}

impl Layer {
    fn new(cloud: &Cloud) -> Self {
        let [c0, c1, c2] = cloud.profile.coeffs_per_m;
        Self {
            z_start_m: cloud.z_start_m,
            z_end_m: cloud.z_end_m,
            profile: cloud.profile,
            single_scattering_albedo: cloud.single_scattering_albedo,
            phase: phase::build(&cloud.phase),
            tau_coeffs: [c0, 0.5 * c1, c2 / 3.0],
            inv_c0: if c0 > 0.0 { 1.0 / c0 } else { 0.0 },
            uniform: c0 > 0.0 && c1 == 0.0 && c2 == 0.0,
            hg: match cloud.phase {
                PhaseSpec::HenyeyGreenstein { g } => HgSampler::new(g),
                _ => None,
            },
        }
    }

    /// cos θ of a scattering in this cloud from a uniform `u` in [0, 1):
    /// `phase.sample_cos_theta(u)`, with Henyey–Greenstein's done here.
    #[inline]
    pub fn sample_cos_theta(&self, u: f64) -> f64 {
        match &self.hg {
            Some(hg) => hg.sample_cos_theta(u),
            None => self.phase.sample_cos_theta(u),
        }
    }

    fn thickness_m(&self) -> f64 {
        self.z_end_m - self.z_start_m
    }

    /// Cumulative optical depth along +z from the cloud start to `z`.
    #[inline]
    fn tau_z(&self, z: f64) -> f64 {
        let [a0, a1, a2] = self.tau_coeffs;
        let s = (z - self.z_start_m).clamp(0.0, self.thickness_m());
        s * (a0 + s * (a1 + s * a2))
    }

    /// The z where the cumulative optical depth T(z) reaches `tau`
    /// (0 ≤ tau ≤ T(z_end)). T is the integral of a non-negative polynomial,
    /// hence non-decreasing.
    fn z_at_tau(&self, tau: f64) -> f64 {
        let [c0, c1, c2] = self.profile.coeffs_per_m;
        let thickness = self.thickness_m();
        let depth = match self.profile.shape {
            ProfileShape::Uniform => tau * self.inv_c0,
            // c0 s + c1 s²/2 = τ, root in the cancellation-free form.
            ProfileShape::Linear => {
                let disc = (c0 * c0 + 2.0 * c1 * tau).max(0.0);
                2.0 * tau / (c0 + disc.sqrt())
            }
            ProfileShape::Parabolic if c2 == 0.0 && c1 == 0.0 => tau * self.inv_c0,
            // A cubic c0 s + c1 s²/2 + c2 s³/3 = τ: bracketed Newton on the
            // closed-form T, which converges to machine precision.
            ProfileShape::Parabolic => invert_monotone(|s| self.profile.optical_depth(s), |s| self.profile.sigma_per_m(s), tau, thickness),
        };
        self.z_start_m + depth.clamp(0.0, thickness)
    }
}

/// Henyey–Greenstein's inverse cumulative distribution (Henyey & Greenstein
/// 1941; Witt 1977): μ = [1 + g² − ((1 − g²)/(1 − g + 2gu))²]/(2g), with
/// its constants and 1/(2g) computed once, so that a draw divides once
/// (`optics::phase::HenyeyGreenstein` divides twice, through a dynamic call).
#[derive(Debug, Clone, Copy)]
struct HgSampler {
    one_plus_g2: f64,
    one_minus_g2: f64,
    one_minus_g: f64,
    two_g: f64,
    inv_two_g: f64,
}

impl HgSampler {
    /// None for |g| < 10⁻⁶, which `HenyeyGreenstein` samples as isotropic.
    fn new(g: f64) -> Option<Self> {
        (g.abs() >= 1e-6).then(|| Self { one_plus_g2: 1.0 + g * g, one_minus_g2: 1.0 - g * g, one_minus_g: 1.0 - g, two_g: 2.0 * g, inv_two_g: 0.5 / g })
    }

    #[inline]
    fn sample_cos_theta(&self, u: f64) -> f64 {
        let k = self.one_minus_g2 / (self.one_minus_g + self.two_g * u);
        ((self.one_plus_g2 - k * k) * self.inv_two_g).clamp(-1.0, 1.0)
    }
}

/// Solves f(s) = target for a non-decreasing f on [0, hi] with derivative df.
fn invert_monotone(f: impl Fn(f64) -> f64, df: impl Fn(f64) -> f64, target: f64, hi: f64) -> f64 {
    let (mut lo, mut hi) = (0.0f64, hi);
    let mut s = 0.5 * (lo + hi);
    for _ in 0..100 {
        let value = f(s) - target;
        if value > 0.0 {
            hi = s;
        } else {
            lo = s;
        }
        let slope = df(s);
        let newton = if slope > 0.0 { s - value / slope } else { f64::NAN };
        let next = if newton > lo && newton < hi { newton } else { 0.5 * (lo + hi) };
        if (next - s).abs() <= 1e-15 * (1.0 + s.abs()) {
            return next;
        }
        s = next;
    }
    s
}

/// Outcome of a free-path draw along a ray.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FreePath {
    /// The photon interacts with cloud `layer` after travelling `distance_m`.
    Interaction { distance_m: f64, layer: usize },
    /// No interaction before `max_distance_m`.
    Beyond,
}

#[derive(Debug, Clone, Default)]
pub struct StratifiedMedium {
    /// Sorted by z, non-overlapping.
    pub layers: Vec<Layer>,
}

impl StratifiedMedium {
    pub fn new(clouds: &[Cloud]) -> Self {
        let mut layers: Vec<Layer> = clouds.iter().map(Layer::new).collect();
        layers.sort_by(|a, b| a.z_start_m.total_cmp(&b.z_start_m));
        Self { layers }
    }

    /// Extinction coefficient at height z, m⁻¹.
    pub fn sigma_at(&self, z: f64) -> f64 {
        self.layer_at(z).map_or(0.0, |i| {
            let l = &self.layers[i];
            l.profile.sigma_per_m(z - l.z_start_m)
        })
    }

    pub fn layer_at(&self, z: f64) -> Option<usize> {
        self.layers.iter().position(|l| z >= l.z_start_m && z < l.z_end_m)
    }

    /// Whether a photon at height `z` moving with direction cosine `dz`
    /// can still meet a cloud.
    pub fn any_cloud_ahead(&self, z: f64, dz: f64) -> bool {
        self.layers.iter().any(|l| {
            if dz > 0.0 {
                l.z_end_m > z
            } else if dz < 0.0 {
                l.z_start_m < z
            } else {
                z >= l.z_start_m && z < l.z_end_m
            }
        })
    }

    /// Optical depth along the straight segment from `p` in unit direction
    /// `d` over `length_m`: Σ over clouds of |ΔT|/|d_z| (T integrated along z).
    pub fn optical_depth(&self, p: DVec3, d: DVec3, length_m: f64) -> f64 {
        let z0 = p.z;
        let z1 = p.z + d.z * length_m;
        if d.z.abs() < 1e-12 {
            return self.sigma_at(z0) * length_m;
        }
        let (lo, hi) = if z0 < z1 { (z0, z1) } else { (z1, z0) };
        let dz_abs = d.z.abs();
        self.layers
            .iter()
            .filter(|l| l.z_end_m > lo && l.z_start_m < hi)
            .map(|l| (l.tau_z(hi) - l.tau_z(lo)) / dz_abs)
            .sum()
    }

    /// Draws the distance to the next interaction for a photon at `p` moving
    /// along unit `d`, given the optical depth `tau` it may still travel
    /// (τ = −ln ξ), looking no farther than `max_distance_m`.
    #[inline]
    pub fn free_path(&self, p: DVec3, d: DVec3, tau: f64, max_distance_m: f64) -> FreePath {
        // The common case, most flights of a fog: inside a uniform cloud the
        // interaction is τ/σ away, and it stands when that point is still in
        // the cloud and within reach. Otherwise the general walk below
        // decides (the same distribution: this is its first step, taken in
        // distance instead of in T-units).
        if let Some((i, l)) = self.layers.iter().enumerate().find(|(_, l)| p.z >= l.z_start_m && p.z < l.z_end_m) {
            if l.uniform {
                let s = tau * l.inv_c0;
                let z = p.z + d.z * s;
                if s < max_distance_m && z >= l.z_start_m && z < l.z_end_m {
                    return FreePath::Interaction { distance_m: s, layer: i };
                }
            }
        }
        self.free_path_walk(p, d, tau, max_distance_m)
    }

    /// [`Self::free_path`] through every cloud on the way, in T-units.
    fn free_path_walk(&self, p: DVec3, d: DVec3, tau: f64, max_distance_m: f64) -> FreePath {
        if d.z.abs() < 1e-12 {
            // Horizontal: σ is constant along the ray.
            return match self.layer_at(p.z) {
                Some(i) => {
                    let sigma = self.sigma_at(p.z);
                    let s = if sigma > 0.0 { tau / sigma } else { f64::INFINITY };
                    if s < max_distance_m {
                        FreePath::Interaction { distance_m: s, layer: i }
                    } else {
                        FreePath::Beyond
                    }
                }
                None => FreePath::Beyond,
            };
        }
        let z_limit = p.z + d.z * max_distance_m;
        let dz_abs = d.z.abs();
        // The optical depth still to travel, as an increment of T along z
        // (τ·|d_z|): the comparisons then need no division.
        let mut remaining_z = tau * dz_abs;
        let upward = d.z > 0.0;
        let n = self.layers.len();
        for k in 0..n {
            let i = if upward { k } else { n - 1 - k };
            let l = &self.layers[i];
            // Portion of this cloud between the photon and the distance limit.
            let (a, b) = if upward {
                (p.z.max(l.z_start_m), z_limit.min(l.z_end_m))
            } else {
                (p.z.min(l.z_end_m), z_limit.max(l.z_start_m))
            };
            if (upward && b <= a) || (!upward && b >= a) {
                continue;
            }
            if l.uniform {
                // σ constant: the T-increment is σ·Δz, and the interaction
                // lies remaining/σ beyond `a` along z (no polynomial, no
                // inversion).
                let segment_z = (b - a).abs() * l.tau_coeffs[0];
                if segment_z > remaining_z {
                    let dz_hit = remaining_z * l.inv_c0;
                    let z_hit = if upward { a + dz_hit } else { a - dz_hit };
                    return FreePath::Interaction { distance_m: ((z_hit - p.z) / d.z).max(0.0), layer: i };
                }
                remaining_z -= segment_z;
                continue;
            }
            let ta = l.tau_z(a);
            let tb = l.tau_z(b);
            let segment_z = (tb - ta).abs();
            if segment_z > remaining_z {
                // T(z_hit) = T(a) ± remaining·|d_z|.
                let t_hit = if upward { ta + remaining_z } else { ta - remaining_z };
                let z_hit = l.z_at_tau(t_hit.max(0.0));
                let distance_m = ((z_hit - p.z) / d.z).max(0.0);
                return FreePath::Interaction { distance_m, layer: i };
            }
            remaining_z -= segment_z;
        }
        FreePath::Beyond
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::PhaseSpec;
    use rand::{RngExt, SeedableRng};

    fn cloud(profile: ExtinctionProfile, z0: f64, z1: f64) -> Cloud {
        Cloud {
            z_start_m: z0,
            z_end_m: z1,
            profile,
            single_scattering_albedo: 1.0,
            phase: PhaseSpec::Isotropic,
        }
    }

    /// The first-interaction depth of a normally incident photon has CDF
    /// 1 − exp(−T(z)). A χ² test over 20 bins of equal probability checks the
    /// profile inversion itself, not only the total optical depth.
    #[test]
    fn first_interaction_depth_follows_the_profile() {
        let l = 10.0;
        for profile in [
            ExtinctionProfile::uniform(0.2),
            ExtinctionProfile::linear(0.05, 0.4, l),
            ExtinctionProfile::linear(0.4, 0.0, l),
            ExtinctionProfile::parabolic(0.0, 0.3, l),
            ExtinctionProfile::parabolic(0.3, 0.05, l),
        ] {
            let medium = StratifiedMedium::new(&[cloud(profile, 5.0, 5.0 + l)]);
            let layer = &medium.layers[0];
            let total = layer.tau_z(5.0 + l);
            let transmitted = (-total).exp();
            let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
            let bins = 20;
            let mut counts = vec![0u64; bins + 1];
            let n = 200_000;
            for _ in 0..n {
                let tau = -(1.0 - rng.random::<f64>()).ln();
                match medium.free_path(DVec3::ZERO, DVec3::Z, tau, 1e3) {
                    FreePath::Interaction { distance_m, .. } => {
                        let cdf = 1.0 - (-layer.tau_z(distance_m)).exp();
                        let k = ((cdf / (1.0 - transmitted)) * bins as f64) as usize;
                        counts[k.min(bins - 1)] += 1;
                    }
                    FreePath::Beyond => counts[bins] += 1,
                }
            }
            let expected_in_bin = n as f64 * (1.0 - transmitted) / bins as f64;
            let chi2: f64 = counts[..bins]
                .iter()
                .map(|&c| (c as f64 - expected_in_bin).powi(2) / expected_in_bin)
                .sum();
            // χ² with 19 degrees of freedom: p = 1e-4 at 48.
            assert!(chi2 < 48.0, "{profile:?}: chi2 = {chi2}");
            let t = counts[bins] as f64 / n as f64;
            let se = (transmitted * (1.0 - transmitted) / n as f64).sqrt();
            assert!((t - transmitted).abs() < 4.0 * se, "{profile:?}: T = {t} vs {transmitted}");
        }
    }

    /// For any start, direction and τ, the free path is where the optical
    /// depth of the segment (by `optical_depth`, the closed-form integral,
    /// an independent route) reaches τ, inside the layer it names; and
    /// `Beyond` only when the segment up to the limit holds less than τ.
    /// Starts inside and outside clouds, uniform ones (the shortcut and the
    /// walk's uniform step) beside linear and parabolic ones, up and down.
    #[test]
    fn free_paths_travel_exactly_their_optical_depth() {
        let medium = StratifiedMedium::new(&[
            cloud(ExtinctionProfile::uniform(0.3), 5.0, 20.0),
            cloud(ExtinctionProfile::linear(0.05, 0.4, 10.0), 25.0, 35.0),
            cloud(ExtinctionProfile::uniform(0.1), 35.0, 60.0),
        ]);
        let mut rng = rand_pcg::Pcg64::seed_from_u64(11);
        let (mut interactions, mut beyond, mut shortcut) = (0, 0, 0);
        for _ in 0..200_000 {
            let p = DVec3::new(0.0, 0.0, 70.0 * rng.random::<f64>() - 5.0);
            let mu: f64 = 2.0 * rng.random::<f64>() - 1.0;
            let d = DVec3::new((1.0 - mu * mu).sqrt(), 0.0, mu);
            let tau = -(1.0 - rng.random::<f64>()).ln();
            let max_m = 200.0 * rng.random::<f64>();
            match medium.free_path(p, d, tau, max_m) {
                FreePath::Interaction { distance_m, layer } => {
                    interactions += 1;
                    assert!(distance_m >= 0.0 && distance_m < max_m, "{p} {d} {tau}: {distance_m} beyond {max_m}");
                    let reached = medium.optical_depth(p, d, distance_m);
                    assert!((reached - tau).abs() <= 1e-9 * (1.0 + tau), "{p} {d}: {reached} against τ {tau}");
                    let z = p.z + d.z * distance_m;
                    let l = &medium.layers[layer];
                    assert!(z >= l.z_start_m - 1e-9 && z <= l.z_end_m + 1e-9, "{p} {d} {tau}: z {z} outside layer {layer}");
                    shortcut += (medium.layer_at(p.z) == Some(layer) && l.uniform) as u32;
                }
                FreePath::Beyond => {
                    beyond += 1;
                    assert!(medium.optical_depth(p, d, max_m) <= tau * (1.0 + 1e-12) + 1e-12, "{p} {d} {tau} {max_m}");
                }
            }
        }
        assert!(interactions > 100_000 && beyond > 20_000 && shortcut > 50_000, "{interactions} {beyond} {shortcut}");
    }

    /// The layer's own Henyey–Greenstein sampler gives the phase
    /// function's cos θ to round-off, for g of either sign and tiny |g|.
    #[test]
    fn the_hg_shortcut_samples_as_the_phase_function() {
        for g in [0.85, 0.3, -0.6, 0.999, 1e-7, 2e-6] {
            let c = Cloud { phase: PhaseSpec::HenyeyGreenstein { g }, ..cloud(ExtinctionProfile::uniform(1.0), 0.0, 1.0) };
            let layer = &StratifiedMedium::new(&[c]).layers[0];
            assert_eq!(layer.hg.is_some(), g.abs() >= 1e-6, "g {g}");
            for k in 0..=10_000 {
                let u = k as f64 / 10_000.0 * (1.0 - f64::EPSILON);
                let (mine, theirs) = (layer.sample_cos_theta(u), layer.phase.sample_cos_theta(u));
                // (1 − μ) carries the forward peak: compare it relatively,
                // down to a few ulps of μ.
                assert!((mine - theirs).abs() <= 1e-12 * (1.0 - theirs) + 4.0 * f64::EPSILON, "g {g}, u {u}: {mine} against {theirs}");
            }
        }
    }

    #[test]
    fn optical_depth_of_an_oblique_segment_scales_with_secant() {
        let medium = StratifiedMedium::new(&[cloud(ExtinctionProfile::linear(0.1, 0.3, 10.0), 0.0, 10.0)]);
        let d = DVec3::new(0.6, 0.0, 0.8);
        let tau = medium.optical_depth(DVec3::new(0.0, 0.0, -1.0), d, 100.0);
        assert!((tau - 2.0 / 0.8).abs() < 1e-12, "{tau}");
    }

    #[test]
    fn downward_rays_cross_clouds_in_reverse_order() {
        let medium = StratifiedMedium::new(&[
            cloud(ExtinctionProfile::uniform(1.0), 0.0, 1.0),
            cloud(ExtinctionProfile::uniform(1.0), 2.0, 3.0),
        ]);
        // Starting at z = 5 moving down, τ = 1.5 lands half-way into the lower cloud.
        match medium.free_path(DVec3::new(0.0, 0.0, 5.0), -DVec3::Z, 1.5, 100.0) {
            FreePath::Interaction { distance_m, layer } => {
                assert_eq!(layer, 0);
                assert!((distance_m - 4.5).abs() < 1e-12);
            }
            other => panic!("{other:?}"),
        }
    }
}
