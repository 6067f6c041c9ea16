//! χ² tests of every sampler: scattering angles drawn by
//! `sample_cos_theta` against the F11 of the same phase function, with the
//! bin probabilities from an independent reference (closed-form CDFs,
//! checked against quadrature in `optics_closed_forms`; the exact Greek
//! expansion for Mie and spheroids; quadrature of the interpolant for a
//! tabulated file), including the forward peak of a 10 µm droplet; and the
//! joint (θ, φ) distribution of linearly polarized light, whose azimuth
//! density is 1 + (F12/F11)(Q cos 2φ + U sin 2φ).
//!
//! Seeds are fixed. With K bins the statistic has K − 1 degrees of freedom;
//! each test allows dof + 4·√(2·dof), about 4σ.

use num_complex::Complex;
use std::f64::consts::PI;
use std::sync::Arc;
use undique::optics::fournier_forand::FournierForand;
use undique::optics::mie::{self, ParticleOptics, ParticlePhase};
use undique::optics::phase::{build, sample_azimuth, PhaseFunction};
use undique::optics::tabulated::{self, TabulatedPhaseFunction};
use undique::optics::{greek, water_index};
use undique::scene::{ParticleShape, ParticleSpec, PhaseSpec};

/// SplitMix64 uniforms in [0, 1).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A reference C(θ) (fraction scattered within θ).
type Cdf = Box<dyn Fn(f64) -> f64 + Send + Sync>;

/// θ where the reference CDF reaches q, by bisection.
fn quantile(cdf: &Cdf, q: f64) -> f64 {
    let (mut lo, mut hi) = (0.0, PI);
    for _ in 0..80 {
        let mid = 0.5 * (lo + hi);
        if cdf(mid) < q {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// χ² of `n` sampled angles in bins with edges `edges` (θ, from 0 to π).
fn chi2_theta(p: &dyn PhaseFunction, cdf: &Cdf, edges: &[f64], n: usize, seed: u64) -> (f64, usize) {
    let mut counts = vec![0u64; edges.len() - 1];
    let mut rng = Rng(seed);
    for _ in 0..n {
        let theta = p.sample_cos_theta(rng.next()).clamp(-1.0, 1.0).acos();
        let k = edges.partition_point(|&e| e <= theta).clamp(1, edges.len() - 1) - 1;
        counts[k] += 1;
    }
    let mut chi2 = 0.0;
    for (k, &c) in counts.iter().enumerate() {
        let e = n as f64 * (cdf(edges[k + 1]) - cdf(edges[k]));
        chi2 += (c as f64 - e).powi(2) / e;
    }
    (chi2, counts.len() - 1)
}

fn equal_probability_edges(cdf: &Cdf, bins: usize) -> Vec<f64> {
    let mut e: Vec<f64> = (1..bins).map(|k| quantile(cdf, k as f64 / bins as f64)).collect();
    e.insert(0, 0.0);
    e.push(PI);
    e
}

#[track_caller]
fn assert_chi2(label: &str, chi2: f64, dof: usize) {
    let limit = dof as f64 + 4.0 * (2.0 * dof as f64).sqrt();
    eprintln!(
        "{label}: chi2 = {chi2:.1} for {dof} dof ({:+.2} sigma), limit {limit:.1}",
        (chi2 - dof as f64) / (2.0 * dof as f64).sqrt()
    );
    assert!(chi2 < limit, "{label}: chi2 = {chi2:.1} for {dof} dof exceeds {limit:.1}");
}

fn closed_form(p: Arc<dyn PhaseFunction>) -> Cdf {
    Box::new(move |t: f64| p.cumulative(t.cos()))
}

fn particles(spec: &ParticleSpec) -> (Arc<ParticleOptics>, Arc<dyn PhaseFunction>, Cdf) {
    let optics = mie::particle_optics(spec).expect("particle optics");
    let o = optics.clone();
    let cdf: Cdf = Box::new(move |t: f64| greek::cumulative(&o.greek, t.cos()));
    (optics.clone(), Arc::new(ParticlePhase { optics }), cdf)
}

fn droplet_10um() -> ParticleSpec {
    mie::monodisperse(10e-6, 532e-9, water_index::water(532e-9).unwrap())
}

fn dust_spheroid() -> ParticleSpec {
    ParticleSpec {
        shape: ParticleShape::Spheroid { aspect_ratio: 1.7 },
        ..mie::monodisperse(4.0 * 0.532e-6 / (2.0 * PI), 0.532e-6, Complex::new(1.53, 0.008))
    }
}

const CSV: &str = "# a forward-peaked table with polarization\nangle_deg,f11,f12,f33,f34\n0,80,0,80,0\n2,40,-0.5,39.9,1\n10,6,-0.6,5.9,0.5\n45,0.6,-0.2,0.5,0.1\n90,0.2,-0.1,0.1,0.05\n135,0.25,-0.05,-0.2,0.02\n180,0.3,0,-0.3,0\n";

fn tabulated_csv() -> (Arc<dyn PhaseFunction>, Cdf) {
    let spec = tabulated::parse(CSV, "inline.csv").unwrap();
    let f = Arc::new(TabulatedPhaseFunction::from_spec(&spec).unwrap());
    // Independent reference: Simpson quadrature of the interpolated F11 sin θ.
    let g = f.clone();
    let cdf: Cdf = Box::new(move |theta: f64| {
        let n = 4000;
        let h = theta / n as f64;
        let mut sum = 0.0;
        for i in 0..=n {
            let t = i as f64 * h;
            let w = if i == 0 || i == n {
                1.0
            } else if i % 2 == 1 {
                4.0
            } else {
                2.0
            };
            sum += w * g.matrix(t.cos()).f11 * t.sin();
        }
        2.0 * PI * sum * h / 3.0
    });
    (f, cdf)
}

#[test]
fn closed_form_samplers_follow_f11() {
    let specs = [
        PhaseSpec::Isotropic,
        PhaseSpec::HenyeyGreenstein { g: 0.85 },
        PhaseSpec::HenyeyGreenstein { g: -0.3 },
        PhaseSpec::TwoTermHenyeyGreenstein { g_forward: 0.9, g_backward: -0.5, forward_weight: 0.85 },
        PhaseSpec::Rayleigh { depolarization: 0.0 },
        PhaseSpec::Rayleigh { depolarization: 0.1 },
        PhaseSpec::PureWater,
        PhaseSpec::FournierForand { particle_index: 1.10, junge_slope: 3.5835 },
        PhaseSpec::FournierForand { particle_index: 1.20, junge_slope: 4.5 },
    ];
    for (i, s) in specs.iter().enumerate() {
        let p = build(s);
        let cdf = closed_form(p.clone());
        let edges = equal_probability_edges(&cdf, 50);
        let (chi2, dof) = chi2_theta(p.as_ref(), &cdf, &edges, 200_000, 100 + i as u64);
        assert_chi2(&p.name(), chi2, dof);
    }
}

/// Near μ = 3 Fournier–Forand is almost a delta at θ = 0: bins spaced in
/// log θ from 10⁻⁷ rad (cos θ resolves angles down to ~1.5·10⁻⁸ rad), with
/// the reference C evaluated in sin²(θ/2) so that it resolves them too.
#[test]
fn fournier_forand_sampler_near_slope_three() {
    let ff = FournierForand::new(1.05, 3.05);
    let p: Arc<dyn PhaseFunction> = Arc::new(ff);
    let cdf: Cdf = Box::new(move |t: f64| ff.cdf_s((0.5 * t).sin().powi(2)));
    let mut edges = vec![0.0];
    edges.extend((0..=14).map(|k| 1e-7 * 10f64.powf(k as f64 * 0.5)));
    edges.push(PI);
    eprintln!("FF(1.05, 3.05): C(1e-7 rad) = {:.4}", cdf(1e-7));
    let (chi2, dof) = chi2_theta(p.as_ref(), &cdf, &edges, 200_000, 7);
    assert_chi2("FF(1.05, 3.05) log-spaced bins", chi2, dof);
}

#[test]
fn mie_sampler_resolves_the_forward_peak_of_a_10_um_droplet() {
    let (o, p, cdf) = particles(&droplet_10um());
    // 30 bins of 0.1° over the diffraction lobe (first zero at 1.9°),
    // then equal-probability bins over the rest of the sphere.
    let mut edges: Vec<f64> = (0..=30).map(|k| (k as f64 * 0.1).to_radians()).collect();
    let c3 = cdf(edges[30]);
    for k in 1..20 {
        edges.push(quantile(&cdf, c3 + (1.0 - c3) * k as f64 / 20.0));
    }
    edges.push(PI);
    eprintln!("10 um droplet: {:.4} of the light within 3°, {} table nodes", c3, o.table.len());
    let (chi2, dof) = chi2_theta(p.as_ref(), &cdf, &edges, 400_000, 11);
    assert_chi2("10 um droplet, forward-peak bins", chi2, dof);
    let edges = equal_probability_edges(&cdf, 50);
    let (chi2, dof) = chi2_theta(p.as_ref(), &cdf, &edges, 200_000, 12);
    assert_chi2("10 um droplet, equal-probability bins", chi2, dof);
}

#[test]
fn spheroid_and_tabulated_samplers_follow_f11() {
    let (_, p, cdf) = particles(&dust_spheroid());
    let edges = equal_probability_edges(&cdf, 50);
    let (chi2, dof) = chi2_theta(p.as_ref(), &cdf, &edges, 200_000, 21);
    assert_chi2("spheroid x=4 a/c=1.7", chi2, dof);
    let (p, cdf) = tabulated_csv();
    let edges = equal_probability_edges(&cdf, 40);
    let (chi2, dof) = chi2_theta(p.as_ref(), &cdf, &edges, 200_000, 22);
    assert_chi2("tabulated CSV", chi2, dof);
}

/// χ² of the joint (θ bin, φ bin) histogram of photons with Stokes `s`
/// (in their reference frame) scattered once.
fn chi2_azimuth(p: &dyn PhaseFunction, cdf: &Cdf, s: [f64; 4], n: usize, seed: u64) -> (f64, usize) {
    let (kt, kp) = (8usize, 12usize);
    let edges = equal_probability_edges(cdf, kt);
    let mut counts = vec![0u64; kt * kp];
    let mut rng = Rng(seed);
    for _ in 0..n {
        let mu = p.sample_cos_theta(rng.next());
        let f = p.matrix(mu);
        let (c, sn) = sample_azimuth(&f, s, || rng.next());
        let phi = sn.atan2(c).rem_euclid(2.0 * PI);
        let theta = mu.clamp(-1.0, 1.0).acos();
        let j = edges.partition_point(|&e| e <= theta).clamp(1, kt) - 1;
        let k = ((phi / (2.0 * PI) * kp as f64) as usize).min(kp - 1);
        counts[j * kp + k] += 1;
    }
    let mut chi2 = 0.0;
    for j in 0..kt {
        let p_theta = cdf(edges[j + 1]) - cdf(edges[j]);
        // ∫ F12 dμ over the θ bin (Simpson in θ), and the Q, U weights.
        let m = 2000;
        let h = (edges[j + 1] - edges[j]) / m as f64;
        let mut f12 = 0.0;
        for i in 0..=m {
            let t = edges[j] + i as f64 * h;
            let w = if i == 0 || i == m {
                1.0
            } else if i % 2 == 1 {
                4.0
            } else {
                2.0
            };
            f12 += w * p.matrix(t.cos()).f12 * t.sin();
        }
        f12 *= h / 3.0;
        for k in 0..kp {
            let (a, b) = (2.0 * PI * k as f64 / kp as f64, 2.0 * PI * (k + 1) as f64 / kp as f64);
            let cos2 = ((2.0 * b).sin() - (2.0 * a).sin()) / 2.0;
            let sin2 = ((2.0 * a).cos() - (2.0 * b).cos()) / 2.0;
            let prob = p_theta / kp as f64 + f12 * (s[1] * cos2 + s[2] * sin2);
            let e = n as f64 * prob;
            chi2 += (counts[j * kp + k] as f64 - e).powi(2) / e;
        }
    }
    (chi2, kt * kp - 1)
}

#[test]
fn azimuth_of_linearly_polarized_light() {
    let mut cases: Vec<(String, Arc<dyn PhaseFunction>, Cdf)> = Vec::new();
    for s in [PhaseSpec::Rayleigh { depolarization: 0.0 }, PhaseSpec::PureWater] {
        let p = build(&s);
        cases.push((p.name(), p.clone(), closed_form(p)));
    }
    for (name, spec) in [("10 um droplet", droplet_10um()), ("spheroid", dust_spheroid())] {
        let (_, p, cdf) = particles(&spec);
        cases.push((name.to_string(), p, cdf));
    }
    let (p, cdf) = tabulated_csv();
    cases.push(("tabulated CSV".into(), p, cdf));
    for (i, (name, p, cdf)) in cases.iter().enumerate() {
        for (label, s) in [("Q", [1.0, 1.0, 0.0, 0.0]), ("U", [1.0, 0.0, -1.0, 0.0])] {
            let (chi2, dof) = chi2_azimuth(p.as_ref(), cdf, s, 300_000, 40 + i as u64);
            assert_chi2(&format!("{name}, {label}-polarized: (θ, φ)"), chi2, dof);
        }
    }
}
