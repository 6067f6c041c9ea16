//! Hogan's small-angle multiple-scattering model for a coaxial lidar, by the
//! photon variance–covariance (PVC) method, evaluated independently for a
//! homogeneous cloud: the analytic all-orders reference that the Monte Carlo
//! ratio of total to single scattering is compared with
//! (docs/multiple-scattering.md, "Comparison with Hogan's model").
//!
//! Sources. R. J. Hogan, "Fast lidar and radar multiple-scattering models.
//! Part I: Small-angle scattering using the photon variance-covariance
//! method", J. Atmos. Sci. 65, 3621–3635 (2008), is the method; R. J. Hogan,
//! "Fast approximate calculation of multiply scattered lidar returns",
//! Appl. Opt. 45, 5984–5992 (2006), its O(N²) precursor. Neither paper's text
//! could be read for this work, so equation numbers are not cited: the
//! physics below was re-derived, and the structure of the method (what is
//! carried, when the distribution is split, how the near-180° shape enters)
//! was read in the `fast_small_angle.c` and `anisotropic.c` files of Hogan's
//! `multiscatter` 1.2.10 (GitHub `mgrecu35/gmp_combined`,
//! `Code/multiscatter-1.2.10/src`). No code was copied.
//!
//! **Physics.** Half of a droplet's extinction is diffraction into a narrow
//! forward lobe, taken as Gaussian, F ∝ exp(−θ²/Θ²), so that one scattering
//! adds Θ² to the photon's mean square angle ⟨θ²⟩ (two transverse
//! components); Θ = λ/(π a) for spheres of radius a, from the curvature of
//! the Airy pattern at 0. The other half is lost (wide-angle). By the
//! equivalent-medium theorem (Katsev et al.), forward scattering on the way
//! back acts like forward scattering on the way out, so the return is
//! straight and the outward medium has the forward-lobe rate doubled: σ per
//! metre (σ the extinction), with total extinction 2σ. Then
//!
//! ```text
//! all photons:   E(z) = exp(−σz)          unscattered: E_u(z) = exp(−2σz)
//! moments:       d⟨r²⟩/dz = 2⟨r·θ⟩,  d⟨r·θ⟩/dz = ⟨θ²⟩,  d⟨θ²⟩/dz = σΘ²     (1)
//! ```
//!
//! for the energy-weighted second moments of the lateral position r (m) and
//! direction θ (rad) of the outgoing photons. Over a step h at constant σ (1)
//! integrates exactly to
//!
//! ```text
//! ⟨r²⟩ += 2⟨r·θ⟩h + ⟨θ²⟩h² + σΘ²h³/3,  ⟨r·θ⟩ += ⟨θ²⟩h + σΘ²h²/2,  ⟨θ²⟩ += σΘ²h.  (2)
//! ```
//!
//! The laser (mean square divergence ρ_t²) starts them at range R₀ of the
//! base as ⟨r²⟩ = R₀²ρ_t², ⟨r·θ⟩ = R₀ρ_t², ⟨θ²⟩ = ρ_t². A photon
//! backscattered at lateral offset r from range R reaches a point receiver
//! inside a top-hat field of view of half-angle ρ_r if |r| < ρ_r R; a Gaussian
//! of mean square W puts 1 − exp(−W_max/W) of its energy there, W_max = ρ_r²R².
//!
//! **Two Gaussians.** The scattered distribution is far from Gaussian: a
//! core that stays in the footprint and a broad halo. As in Hogan's method a
//! "core" population is stepped with (2) like the whole one, but whenever
//! its scattered part a is wider than the footprint (W_a > W_max) it is cut
//! to the photons inside: energy × f, f = W_max/W_a (the small-footprint
//! share of a Gaussian); ⟨r²⟩ → W_max; and, regressing θ on r for a joint
//! Gaussian, ⟨r·θ⟩ × f and ⟨θ²⟩ × (1 − c² + c² f), c² = ⟨r·θ⟩²/(⟨r²⟩⟨θ²⟩).
//! The rest, b = all − core, is the second Gaussian. The enhancement is
//!
//! ```text
//! M = [E_a (1 − e^{−W_max/W_a}) + E_b (1 − e^{−W_max/W_b})] / [E_u (1 − e^{−ρ_r²/ρ_t²})]   (3)
//! ```
//!
//! and the ratio total/single is 1 + A·M.
//!
//! **Near-180° shape.** A forward-scattered photon must be backscattered by
//! the co-angle γ = θ − r/R (vectors) to reach the receiver, so it sees the
//! phase function at π − γ, not at π. Over the scattered photons γ has the
//! mean square ⟨γ²⟩ = ⟨θ²⟩ + ⟨r²⟩/R² − 2⟨r·θ⟩/R; when they spread past the
//! footprint it is cut like the core, regressing γ on r (Hogan's code divides
//! the squared covariance by ⟨θ²⟩ there; the regression has ⟨γ²⟩). A is the
//! average of F11(π − γ)/F11(π) over a Gaussian of that mean square (Hogan
//! 2008, Part I, section on the phase function near backscatter):
//! [`NearBackscatter::Phase`] uses the cloud's own phase function,
//! [`NearBackscatter::HoganDroplets`] the published two-Gaussian fit for
//! droplets, 0.2 + 0.3 exp(−16γ²/Θ²) + 0.5 exp(−0.16γ²/Θ²), whose Gaussian
//! average is 0.2 + 0.3/(1 + 16⟨γ²⟩/Θ²) + 0.5/(1 + 0.16⟨γ²⟩/Θ²).
//!
//! Not in the model: wide-angle multiple scattering (Hogan & Battaglia 2008's
//! time-dependent two-stream part), the extra path of the scattered photons
//! (their delay), the receiver's aperture, and refraction through droplets
//! (the non-diffracted half of the extinction counts as lost).

use crate::optics::distribution;
use crate::optics::phase::{self, PhaseFunction};
use crate::scene::{Emitter, PhaseSpec, ProfileShape, Scene};
use std::f64::consts::PI;

/// Co-angle grid of [`NearBackscatter::Phase`], rad.
const GAMMA_STEP: f64 = 2e-4;
const GAMMA_MAX: f64 = 1.0;

/// How the phase function behaves within a few degrees of 180°.
#[derive(Clone, Debug)]
pub enum NearBackscatter {
    /// Flat: F11(π − γ) = F11(π), A = 1.
    Isotropic,
    /// Hogan's (2008) two-Gaussian fit for droplets, scaled by the forward
    /// lobe width Θ.
    HoganDroplets,
    /// F11(π − γ)/F11(π) tabulated from a phase function every `GAMMA_STEP`.
    Phase(Vec<f64>),
}

impl NearBackscatter {
    /// The shape of `phase` near 180°.
    pub fn from_phase(phase: &dyn PhaseFunction) -> Self {
        let back = phase.matrix(-1.0).f11;
        let n = (GAMMA_MAX / GAMMA_STEP).round() as usize + 1;
        Self::Phase((0..n).map(|i| phase.matrix(-(i as f64 * GAMMA_STEP).cos()).f11 / back).collect())
    }

    /// A: the mean of F11(π − γ)/F11(π) over a circular Gaussian of mean square
    /// co-angle `gamma2` (rad²), forward lobe width `theta2` = Θ².
    pub fn factor(&self, gamma2: f64, theta2: f64) -> f64 {
        match self {
            Self::Isotropic => 1.0,
            Self::HoganDroplets => 0.2 + 0.3 / (1.0 + 16.0 * gamma2 / theta2) + 0.5 / (1.0 + 0.16 * gamma2 / theta2),
            Self::Phase(shape) => {
                if gamma2 <= 0.0 {
                    return 1.0;
                }
                // ∫ s(γ) exp(−γ²/⟨γ²⟩) 2γ/⟨γ²⟩ dγ by the trapezoid rule on the table;
                // the weight is negligible beyond 6 rms.
                let top = ((6.0 * gamma2.sqrt()) / GAMMA_STEP).ceil() as usize;
                if top < 8 {
                    return shape[0];
                }
                let last = top.min(shape.len() - 1);
                let (mut num, mut den) = (0.0, 0.0);
                for (i, &s) in shape.iter().enumerate().take(last + 1) {
                    let g = i as f64 * GAMMA_STEP;
                    let w = g * (-g * g / gamma2).exp() * if i == 0 || i == last { 0.5 } else { 1.0 };
                    num += w * s;
                    den += w;
                }
                num / den
            }
        }
    }
}

/// Energy E and energy-weighted second moments of a photon population.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Moments {
    e: f64,
    /// ⟨r²⟩, m².
    w: f64,
    /// ⟨θ²⟩, rad².
    z: f64,
    /// ⟨r·θ⟩, m rad.
    c: f64,
}

impl Moments {
    /// The population left when `part` is taken out of `self`.
    fn minus(&self, part: &Moments) -> Moments {
        let e = self.e - part.e;
        if e <= 0.0 {
            return Moments::default();
        }
        Moments {
            e,
            w: (self.e * self.w - part.e * part.w) / e,
            z: (self.e * self.z - part.e * part.z) / e,
            c: (self.e * self.c - part.e * part.c) / e,
        }
    }

    fn plus(&self, part: &Moments) -> Moments {
        let e = self.e + part.e;
        Moments {
            e,
            w: (self.e * self.w + part.e * part.w) / e,
            z: (self.e * self.z + part.e * part.z) / e,
            c: (self.e * self.c + part.e * part.c) / e,
        }
    }

    /// Eq. (2) over `h` metres with forward-lobe rate × Θ² = `kick` (rad²/m),
    /// energy × `transmission`.
    fn step(&mut self, h: f64, kick: f64, transmission: f64) {
        self.w += 2.0 * self.c * h + self.z * h * h + kick * h * h * h / 3.0;
        self.c += self.z * h + 0.5 * kick * h * h;
        self.z += kick * h;
        self.e *= transmission;
    }
}

/// Hogan's PVC model for a homogeneous cloud seen from below.
#[derive(Clone, Debug)]
pub struct PvcModel {
    /// Extinction σ, m⁻¹.
    pub extinction_per_m: f64,
    /// Range R₀ of the cloud base, m.
    pub base_range_m: f64,
    /// Laser rms divergence ρ_t (1/e half-width of a Gaussian beam), rad.
    pub divergence_rad: f64,
    /// Forward-lobe width Θ (1/e half-width), rad.
    pub lobe_rad: f64,
    /// Integration step, m.
    pub step_m: f64,
    pub backscatter: NearBackscatter,
}

/// The model's ratio total/single at depths 0, h, 2h, ... past the base.
#[derive(Clone, Debug, PartialEq)]
pub struct PvcProfile {
    pub step_m: f64,
    pub ratio: Vec<f64>,
}

impl PvcModel {
    /// The model with a 0.5 m step and a flat near-180° phase function.
    pub fn new(extinction_per_m: f64, base_range_m: f64, divergence_rad: f64, lobe_rad: f64) -> Self {
        Self { extinction_per_m, base_range_m, divergence_rad, lobe_rad, step_m: 0.5, backscatter: NearBackscatter::Isotropic }
    }

    /// The model for a scene like `scenes/lidar_c1_cloud.toml`: the nearest
    /// cloud uniform and made of particles, the first source a beam. The
    /// lobe width uses the droplets' effective radius ⟨r³⟩/⟨r²⟩ (the
    /// "equivalent-area radius" that Hogan's code takes is the volume-to-area
    /// radius, which for spheres is this); the laser's mean square divergence
    /// is (D/2)²/2 for a top hat of full angle D and for a Gaussian of 1/e²
    /// full angle D alike; the near-180° shape is the cloud's phase function.
    /// `None` when the scene is not of that kind.
    pub fn for_scene(scene: &Scene) -> Option<Self> {
        let cloud = scene.clouds.iter().min_by(|a, b| a.z_start_m.total_cmp(&b.z_start_m))?;
        let PhaseSpec::Particles(particles) = &cloud.phase else { return None };
        let Emitter::Beam { divergence_rad, .. } = scene.sources.first()?.emitter else { return None };
        if cloud.profile.shape != ProfileShape::Uniform {
            return None;
        }
        let nodes = distribution::quadrature(&particles.distribution, 96);
        let moment = |k: i32| nodes.iter().map(|&(r, w)| w * r.powi(k)).sum::<f64>();
        let r_eff = moment(3) / moment(2);
        let lobe = lobe_width_rad(particles.wavelength_m, particles.medium_index, r_eff);
        let base = cloud.z_start_m - scene.camera.position.z;
        let rho_t = 0.5 * divergence_rad / 2f64.sqrt();
        let shape = NearBackscatter::from_phase(phase::build(&cloud.phase).as_ref());
        Some(Self::new(cloud.profile.coeffs_per_m[0], base, rho_t, lobe).with_backscatter(shape))
    }

    pub fn with_backscatter(mut self, backscatter: NearBackscatter) -> Self {
        self.backscatter = backscatter;
        self
    }

    /// The ratio from the base down to `depth_m`, for a top-hat field of view
    /// of half-angle `fov_rad`.
    pub fn profile(&self, fov_rad: f64, depth_m: f64) -> PvcProfile {
        let sigma = self.extinction_per_m;
        let theta2 = self.lobe_rad * self.lobe_rad;
        let rt2 = self.divergence_rad * self.divergence_rad;
        let rr2 = fov_rad * fov_rad;
        let unscattered_seen = 1.0 - (-rr2 / rt2).exp();
        let laser = |range: f64, e: f64| Moments { e, w: range * range * rt2, z: rt2, c: range * rt2 };
        let r0 = self.base_range_m;
        let mut all = laser(r0, 1.0);
        let mut core = all;
        let steps = (depth_m / self.step_m).ceil().max(1.0) as usize;
        let h = depth_m / steps as f64;
        let mut ratio = vec![1.0];
        for k in 1..=steps {
            let range = r0 + k as f64 * h;
            let w_max = rr2 * range * range;
            all.step(h, sigma * theta2, (-sigma * h).exp());
            core.step(h, sigma * theta2, (-sigma * h).exp());
            let unscattered = laser(range, (-2.0 * sigma * (k as f64 * h)).exp());
            let mut a = core.minus(&unscattered);
            if a.e <= 1e-12 * core.e {
                ratio.push(1.0);
                continue;
            }
            if a.w > w_max {
                // Cut the core to the photons inside the footprint.
                let f = w_max / a.w;
                let c2 = (a.c * a.c / (a.w * a.z)).min(1.0);
                a = Moments { e: a.e * f, w: w_max, z: a.z * (1.0 - c2 + c2 * f), c: a.c * f };
                core = unscattered.plus(&a);
            }
            let b = all.minus(&core);
            let seen = |m: &Moments| if m.e > 0.0 { m.e * (1.0 - (-w_max / m.w.max(a.w)).exp()) } else { 0.0 };
            let m = (a.e * (1.0 - (-w_max / a.w).exp()) + seen(&b)) / (unscattered.e * unscattered_seen);
            ratio.push(1.0 + self.shape_factor(&all.minus(&unscattered), range, w_max, theta2) * m);
        }
        PvcProfile { step_m: h, ratio }
    }

    /// A for the forward-scattered photons `g` at `range`.
    fn shape_factor(&self, g: &Moments, range: f64, w_max: f64, theta2: f64) -> f64 {
        if matches!(self.backscatter, NearBackscatter::Isotropic) || g.e <= 0.0 {
            return 1.0;
        }
        let mut gamma2 = g.z + g.w / (range * range) - 2.0 * g.c / range;
        if g.w > w_max && gamma2 > 0.0 {
            // Only the photons inside the footprint are seen: regress γ on r.
            let cov = g.c - g.w / range;
            let c2 = (cov * cov / (g.w * gamma2)).min(1.0);
            gamma2 *= 1.0 - c2 + c2 * w_max / g.w;
        }
        self.backscatter.factor(gamma2.max(0.0), theta2)
    }

    /// The ratio over the range cell [`from_m`, `to_m`] of penetration depth:
    /// the model weighted by the single-scattering return exp(−2σz)/R², as
    /// the Monte Carlo cell totals are.
    pub fn cell_ratio(&self, fov_rad: f64, from_m: f64, to_m: f64) -> f64 {
        self.profile(fov_rad, to_m).cell_average(self.extinction_per_m, self.base_range_m, from_m, to_m)
    }

    /// The model's double-scattering part over the same cell: the slope of
    /// the ratio in σ at σ → 0 (the first order in forward scatterings,
    /// geometry and near-180° shape unchanged), weighted as in `cell_ratio`.
    pub fn second_order_cell_ratio(&self, fov_rad: f64, from_m: f64, to_m: f64) -> f64 {
        let eps = 1e-6;
        let thin = Self { extinction_per_m: eps * self.extinction_per_m, ..self.clone() };
        let mut p = thin.profile(fov_rad, to_m);
        for r in &mut p.ratio {
            *r = (*r - 1.0) / eps;
        }
        p.cell_average(self.extinction_per_m, self.base_range_m, from_m, to_m)
    }
}

impl PvcProfile {
    /// The ratio at `depth_m`, linearly interpolated.
    pub fn at(&self, depth_m: f64) -> f64 {
        let x = (depth_m / self.step_m).max(0.0);
        let i = (x.floor() as usize).min(self.ratio.len().saturating_sub(2));
        let f = (x - i as f64).min(1.0);
        self.ratio[i] * (1.0 - f) + self.ratio[(i + 1).min(self.ratio.len() - 1)] * f
    }

    /// The single-scattering-weighted mean over [`from_m`, `to_m`] (inside the
    /// profile), extinction `sigma`, base range `r0`.
    pub fn cell_average(&self, sigma: f64, r0: f64, from_m: f64, to_m: f64) -> f64 {
        let points = 32;
        let (mut num, mut den) = (0.0, 0.0);
        for k in 0..points {
            let z = from_m + (k as f64 + 0.5) / points as f64 * (to_m - from_m);
            let w = (-2.0 * sigma * z).exp() / (r0 + z).powi(2);
            num += w * self.at(z);
            den += w;
        }
        num / den
    }
}

/// Forward-lobe width Θ = λ/(π n a) for droplets of radius a in a medium of
/// index n (the 1/e half-width of the Gaussian fitted to the Airy pattern's
/// curvature at 0).
pub fn lobe_width_rad(wavelength_m: f64, medium_index: f64, radius_m: f64) -> f64 {
    wavelength_m / (PI * medium_index * radius_m)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A case like the lidar scene: 17.5 km⁻¹, base at 1 km.
    fn model() -> PvcModel {
        PvcModel::new(0.0175, 1000.0, 0.05e-3 / 2f64.sqrt(), lobe_width_rad(1.064e-6, 1.0, 6e-6))
    }

    #[test]
    fn step_integrates_the_moment_equations() {
        // Eq. (2) in one step against 1000 small ones: the equations are
        // polynomial in z, so both must agree to rounding.
        let start = Moments { e: 1.0, w: 2.0, z: 1e-6, c: 1e-3 };
        let (mut one, mut many) = (start, start);
        one.step(10.0, 3e-5, 1.0);
        for _ in 0..1000 {
            many.step(0.01, 3e-5, 1.0);
        }
        for (a, b) in [(one.w, many.w), (one.z, many.z), (one.c, many.c)] {
            assert!((a - b).abs() < 1e-9 * a.abs(), "{a} vs {b}");
        }
    }

    #[test]
    fn moments_split_and_rejoin() {
        let a = Moments { e: 0.3, w: 2.0, z: 3.0, c: 0.5 };
        let b = Moments { e: 0.5, w: 7.0, z: 1.0, c: -0.2 };
        let back = a.plus(&b).minus(&b);
        for (x, y) in [(a.e, back.e), (a.w, back.w), (a.z, back.z), (a.c, back.c)] {
            assert!((x - y).abs() < 1e-12, "{x} vs {y}");
        }
    }

    #[test]
    fn ratio_starts_at_one_and_grows_with_depth_and_fov() {
        let m = model();
        let mut prev_fov: Option<PvcProfile> = None;
        for fov in [0.5e-3, 1e-3, 2.5e-3, 5e-3] {
            let p = m.profile(fov, 300.0);
            assert_eq!(p.ratio[0], 1.0);
            assert!(p.at(1.0) < 1.02, "{}", p.at(1.0));
            // The core's first cut (where it fills the footprint) may lower
            // the ratio by a few 1e-4 over one step; it grows otherwise.
            for w in p.ratio.windows(2) {
                assert!(w[1] >= w[0] - 1e-3, "not growing with depth at {fov}");
            }
            if let Some(q) = &prev_fov {
                assert!(p.at(150.0) > q.at(150.0));
            }
            prev_fov = Some(p);
        }
    }

    #[test]
    fn a_wide_field_of_view_sees_every_order() {
        // Everything inside the footprint: M = (E − E_u)/E_u, ratio e^{σz}.
        let m = PvcModel { lobe_rad: 1e-4, ..model() };
        let r = m.profile(0.1, 100.0).at(100.0);
        assert!((r - 1.75f64.exp()).abs() < 1e-6 * r, "{r}");
    }

    #[test]
    fn pvc_follows_the_explicit_orders_until_the_core_fills_the_footprint() {
        // Same physics: while no cut is made the moments describe the whole
        // distribution and (3) is the sum of the orders up to the Gaussian
        // shape of the once-scattered part. Later the single halo Gaussian
        // underrates the far wings, 1/⟨W⟩ < ⟨1/W⟩ (Jensen), so PVC stays below.
        let m = model();
        let orders = crate::multiscatter::GaussianOrders::new(m.extinction_per_m, m.base_range_m, m.divergence_rad, m.lobe_rad);
        for fov in [0.5e-3, 1e-3, 2.5e-3, 5e-3] {
            let p = m.profile(fov, 150.0);
            let (near, exact) = (p.at(8.0), orders.ratio(fov, 8.0));
            assert!((near - exact).abs() < 0.01 * exact, "{fov}: {near} vs {exact} at 8 m");
            let (deep, exact) = (p.at(150.0), orders.ratio(fov, 150.0));
            assert!(deep < exact && deep - 1.0 > 0.5 * (exact - 1.0), "{fov}: {deep} vs {exact} at 150 m");
        }
    }

    #[test]
    fn step_size_hardly_matters() {
        let mut m = model();
        let fine = m.profile(2.5e-3, 150.0).at(150.0);
        m.step_m = 3.0;
        let coarse = m.profile(2.5e-3, 150.0).at(150.0);
        assert!((fine - coarse).abs() < 0.01 * fine, "{fine} vs {coarse}");
    }

    #[test]
    fn droplet_fit_is_its_own_gaussian_average() {
        // The closed form of HoganDroplets against the tabulated average of
        // the same shape.
        let theta2: f64 = 0.0564f64.powi(2);
        let n = (GAMMA_MAX / GAMMA_STEP).round() as usize + 1;
        let table = NearBackscatter::Phase(
            (0..n)
                .map(|i| {
                    let g2 = (i as f64 * GAMMA_STEP).powi(2) / theta2;
                    0.2 + 0.3 * (-16.0 * g2).exp() + 0.5 * (-0.16 * g2).exp()
                })
                .collect(),
        );
        for gamma2 in [1e-5, 1e-4, 1e-3, 1e-2] {
            let (a, b) = (NearBackscatter::HoganDroplets.factor(gamma2, theta2), table.factor(gamma2, theta2));
            assert!((a - b).abs() < 2e-3, "{gamma2}: {a} vs {b}");
        }
    }
}
