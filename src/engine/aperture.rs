//! Where a sub-photon sent toward the receiver lands on the aperture.
//!
//! Each sampler draws a direction ω from an interaction point A to a real
//! point X of the aperture disk and returns 1/p_Ω(ω), the inverse of its
//! density per steradian. An estimate integrand(ω)/p_Ω is then unbiased for
//! ∫_aperture integrand dΩ, whatever the sampler, as long as its density
//! covers the whole aperture. Two samplers:
//!
//! * `uniform_area`: X uniform on the disk, p_Ω = d²/(πr² cos α). For a small
//!   aperture this is the paper's eq. 1, P_Ω = F·πr²/d².
//! * `sample_slices`: the paper's section 3.1–3.2. The aperture is cut into 24
//!   slices seen from B, the point where the photon's line of flight meets
//!   the aperture plane. Each slice's probability comes from eq. 2 through
//!   the cumulative look-up table, one random number picks the slice, a second
//!   the elevation θ from the table, a third the azimuth φ. Slices are drawn
//!   slightly larger than the aperture, and points that fall outside it are
//!   rejected (weight 0), so the slice approximation costs variance, never
//!   bias.

use super::camera::CameraModel;
use super::geometry::orthonormal_basis;
use super::phase_lut::PhaseLut;
use super::source::Uniform;
use super::stratify::{concentric_disk, Stratum};
use glam::DVec3;
use std::f64::consts::{PI, TAU};

/// Slices of the paper's aperture sampling.
pub const SLICES: usize = 24;
/// Relative widening of each slice's elevation range so that the slice
/// covers the aperture between its sampled edges.
const THETA_MARGIN: f64 = 0.03;

/// A sub-photon's landing point on the aperture.
#[derive(Debug, Clone, Copy)]
pub struct ApertureSample {
    pub point: DVec3,
    /// Unit direction from the interaction point to `point`.
    pub direction: DVec3,
    pub distance_m: f64,
    /// 1 / p_Ω(direction), sr.
    pub inv_pdf_sr: f64,
    /// Scattering angle between the photon's direction and `direction`.
    pub cos_theta: f64,
}

/// Uniform point on the aperture disk: exact, with p_Ω = d²/(πr² cos α).
pub fn uniform_area(camera: &CameraModel, a: DVec3, rng: &mut impl Uniform) -> Option<ApertureSample> {
    area_point(camera, a, crate::optics::sampling::unit_disk(|| rng.uniform()))
}

/// Point `k` of `count` aperture points stratified over the disk (strata of
/// equal area, see `stratify`), with the density of `uniform_area`: the
/// mean of the `count` estimates is unbiased, and less noisy than as many
/// independent points.
pub fn stratified_area(camera: &CameraModel, a: DVec3, k: u32, count: u32, rng: &mut impl Uniform) -> Option<ApertureSample> {
    let (u, v) = Stratum { index: k as u64, count: count as u64 }.point(rng);
    area_point(camera, a, concentric_disk(u, v))
}

/// The aperture point at `(dx, dy)` of the unit disk, with the density of
/// `uniform_area` (the point must be uniform on the disk for that density).
pub fn area_point(camera: &CameraModel, a: DVec3, (dx, dy): (f64, f64)) -> Option<ApertureSample> {
    let r = camera.aperture_radius_m;
    let x = camera.position + camera.right * (r * dx) + camera.up * (r * dy);
    let to = x - a;
    let distance_m = to.length();
    let direction = to / distance_m;
    let cos_alpha = -direction.dot(camera.forward);
    if cos_alpha <= 0.0 {
        return None; // behind the aperture plane
    }
    let area = PI * camera.aperture_radius_m * camera.aperture_radius_m;
    Some(ApertureSample { point: x, direction, distance_m, inv_pdf_sr: area * cos_alpha / (distance_m * distance_m), cos_theta: f64::NAN })
}

/// Prepared slices for one interaction (kept on the stack).
pub struct Slices {
    axis: DVec3,
    e1: DVec3,
    e2: DVec3,
    /// The axis is the photon direction (true) or its reverse (false, for
    /// backscatter toward a receiver behind the photon).
    forward_axis: bool,
    phi: [(f64, f64); SLICES],
    theta: [(f64, f64); SLICES],
    /// Cumulative slice probabilities (eq. 2), the last one is P_total.
    cumulative: [f64; SLICES],
    pub pointing_inside: bool,
}

impl Slices {
    pub fn total(&self) -> f64 {
        self.cumulative[SLICES - 1]
    }
}

/// The aperture rim at every 7.5°: the paper's 24 rim points E_k (even
/// indices) and the arc midpoints between them (odd indices). Fixed for a
/// camera, so computed once.
#[derive(Debug, Clone)]
pub struct Rim {
    points: [DVec3; 2 * SLICES],
}

impl Rim {
    pub fn new(camera: &CameraModel) -> Self {
        let mut points = [DVec3::ZERO; 2 * SLICES];
        for (k, p) in points.iter_mut().enumerate() {
            let ang = k as f64 * PI / SLICES as f64;
            *p = camera.position + (camera.right * ang.cos() + camera.up * ang.sin()) * camera.aperture_radius_m;
        }
        Self { points }
    }
}

/// Builds the 24 slices for a photon at `a` moving along `d`, or `None` when
/// its line of flight is parallel to the aperture plane (no point B).
pub fn build_slices(camera: &CameraModel, rim: &Rim, lut: &PhaseLut, a: DVec3, d: DVec3) -> Option<Slices> {
    let f = camera.forward;
    let height = (camera.position - a).dot(f);
    let df = d.dot(f);
    if df.abs() < 1e-9 || height.abs() < 1e-12 {
        return None;
    }
    let forward_axis = df * height > 0.0;
    let axis = if forward_axis { d } else { -d };
    let b = a + axis * (height / axis.dot(f));
    let (e1, e2) = orthonormal_basis(axis);
    let azimuth = |x: DVec3| {
        let w = x - a;
        w.dot(e2).atan2(w.dot(e1))
    };
    // Elevations are compared through their cosines (acos is decreasing),
    // and only the extremes that bound a slice pay for the acos.
    let elevation_cos = |x: DVec3| ((x - a).normalize().dot(axis)).clamp(-1.0, 1.0);
    let r = camera.aperture_radius_m;
    let ob = b - camera.position;
    let pointing_inside = ob.length_squared() < r * r;
    let mut phi = [(0.0, 0.0); SLICES];
    let mut theta = [(0.0, 0.0); SLICES];
    if pointing_inside {
        // Section 3.1: slices between consecutive 15° rim points E_k, with
        // elevations from 0 (point B) to the farthest of E_k, E_k+1 and the
        // arc between them.
        let mut elev_cos = [0.0; 2 * SLICES];
        for (e, p) in elev_cos.iter_mut().zip(&rim.points) {
            *e = elevation_cos(*p);
        }
        let mut p0 = azimuth(rim.points[0]);
        for k in 0..SLICES {
            let next = rim.points[(2 * k + 2) % (2 * SLICES)];
            let p1 = p0 + wrap(azimuth(next) - p0);
            phi[k] = if p1 >= p0 { (p0, p1) } else { (p1, p0) };
            let far = elev_cos[2 * k].min(elev_cos[2 * k + 1]).min(elev_cos[(2 * k + 2) % (2 * SLICES)]).acos();
            theta[k] = (0.0, (far * (1.0 + THETA_MARGIN)).min(PI));
            p0 = p1;
        }
    } else {
        // Section 3.2: the aperture's azimuth extent seen from B (bounded by
        // the two tangents from B to the rim), in 24 equal slices; each
        // slice's elevations run from the near chord point D to the far E.
        let dist = ob.length();
        let half = (r / dist).clamp(-1.0, 1.0).asin();
        let toward = -ob / dist;
        let side = f.cross(toward);
        // Every point of a ray from B has the same azimuth about the axis, so
        // any point along each tangent will do (and B itself would not).
        let tangent = |s: f64| b + (toward * half.cos() + side * (s * half.sin())) * dist.max(r);
        let centre = azimuth(camera.position);
        let t0 = wrap(azimuth(tangent(1.0)) - centre);
        let t1 = wrap(azimuth(tangent(-1.0)) - centre);
        let (lo, hi) = (t0.min(t1), t0.max(t1));
        let pad = 0.01 * (hi - lo) + 1e-9;
        let (lo, width) = (centre + lo - pad, (hi - lo + 2.0 * pad) / SLICES as f64);
        // Cosines of the chord elevations at the slice edges and middles,
        // shared between slices (−∞ and 1: no chord there).
        let mut near_cos = [f64::NEG_INFINITY; 2 * SLICES + 1];
        let mut far_cos = [1.0f64; 2 * SLICES + 1];
        // The probe azimuths lo + j·width/2 by rotation, one sincos for all
        // (the probes only bound the elevations, which carry a margin).
        let (mut s_phi, mut c_phi) = lo.sin_cos();
        let (s_step, c_step) = (0.5 * width).sin_cos();
        for j in 0..=2 * SLICES {
            let w = e1 * c_phi + e2 * s_phi;
            (c_phi, s_phi) = (c_phi * c_step - s_phi * s_step, s_phi * c_step + c_phi * s_step);
            if let Some((dn, de)) = chord(camera, b, axis, w) {
                near_cos[j] = elevation_cos(dn);
                far_cos[j] = elevation_cos(de);
            }
        }
        // The near chord point is closest to the axis toward the rim point
        // nearest B; its slice must reach down to it, not only to its probes.
        let nearest = camera.position + (-toward) * r;
        let nearest_phi = centre + wrap(azimuth(nearest) - centre);
        let nearest_cos = elevation_cos(nearest);
        for k in 0..SLICES {
            phi[k] = (lo + k as f64 * width, lo + (k + 1) as f64 * width);
            let mut n_cos = near_cos[2 * k].max(near_cos[2 * k + 1]).max(near_cos[2 * k + 2]);
            if nearest_phi >= phi[k].0 && nearest_phi <= phi[k].1 {
                n_cos = n_cos.max(nearest_cos);
            }
            let e_cos = far_cos[2 * k].min(far_cos[2 * k + 1]).min(far_cos[2 * k + 2]);
            if e_cos < 1.0 {
                let e = e_cos.acos();
                let n = if n_cos > f64::NEG_INFINITY { n_cos.acos() * (1.0 - THETA_MARGIN) } else { 0.0 };
                theta[k] = (n, (e * (1.0 + THETA_MARGIN)).min(PI));
            }
        }
    }
    let mut cumulative = [0.0; SLICES];
    let mut acc = 0.0;
    // C at the axis, where every slice of section 3.1 starts: looked up once.
    let c_axis = if forward_axis { lut.cdf(0.0) } else { lut.cdf(PI) };
    for k in 0..SLICES {
        let (t0, t1) = theta[k];
        if t1 > t0 {
            let c = if t0 == 0.0 {
                if forward_axis { lut.cdf(t1) - c_axis } else { c_axis - lut.cdf(PI - t1) }
            } else {
                wedge_c(lut, forward_axis, t0, t1)
            };
            acc += (phi[k].1 - phi[k].0) * c;
        }
        cumulative[k] = acc;
    }
    if acc <= 0.0 {
        return None;
    }
    Some(Slices { axis, e1, e2, forward_axis, phi, theta, cumulative, pointing_inside })
}

/// Draws a landing point with the slices (three random numbers), or `None`
/// when the drawn direction misses the aperture (rejected: weight 0).
pub fn sample_slices(camera: &CameraModel, lut: &PhaseLut, s: &Slices, a: DVec3, rng: &mut impl Uniform) -> Option<ApertureSample> {
    let total = s.total();
    let pick = rng.uniform() * total;
    let k = s.cumulative.iter().position(|&c| pick < c).unwrap_or(SLICES - 1);
    let (t0, t1) = s.theta[k];
    // Elevation from the table, in scattering-angle terms.
    let (lo_s, hi_s) = if s.forward_axis { (t0, t1) } else { (PI - t1, PI - t0) };
    let c = lut.cdf(lo_s) + rng.uniform() * (lut.cdf(hi_s) - lut.cdf(lo_s));
    let theta_s = lut.invert(c);
    let theta_axis = if s.forward_axis { theta_s } else { PI - theta_s };
    let (p0, p1) = s.phi[k];
    let phi = p0 + rng.uniform() * (p1 - p0);
    let (st, ct) = theta_axis.sin_cos();
    let direction = s.axis * ct + (s.e1 * phi.cos() + s.e2 * phi.sin()) * st;
    let approach = direction.dot(camera.forward);
    if approach >= 0.0 {
        return None;
    }
    let distance_m = (camera.position - a).dot(camera.forward) / approach;
    let point = a + direction * distance_m;
    if distance_m <= 0.0 || (point - camera.position).length_squared() > camera.aperture_radius_m.powi(2) {
        return None;
    }
    // p_Ω = ρ(θ) / (P_total sin θ), ρ the table's dC/dθ.
    let slope = lut.slope(theta_s);
    if slope <= 0.0 {
        return None;
    }
    let inv_pdf_sr = total * theta_s.sin() / slope;
    let cos_theta = if s.forward_axis { ct } else { -ct };
    Some(ApertureSample { point, direction, distance_m, inv_pdf_sr, cos_theta })
}

/// C-range of a wedge of axis elevations [lo, hi].
fn wedge_c(lut: &PhaseLut, forward_axis: bool, lo: f64, hi: f64) -> f64 {
    if forward_axis {
        lut.cdf(hi) - lut.cdf(lo)
    } else {
        lut.cdf(PI - lo) - lut.cdf(PI - hi)
    }
}

/// Points where the half-plane about `axis` toward unit `w` (⊥ axis) cuts
/// the aperture rim: the ray from B in that half-plane, intersected with
/// the circle.
fn chord(camera: &CameraModel, b: DVec3, axis: DVec3, w: DVec3) -> Option<(DVec3, DVec3)> {
    let f = camera.forward;
    let t = w - axis * (w.dot(f) / axis.dot(f));
    let o = b - camera.position;
    let (qa, qb, qc) = (t.dot(t), o.dot(t), o.dot(o) - camera.aperture_radius_m.powi(2));
    let disc = qb * qb - qa * qc;
    if disc < 0.0 || qa == 0.0 {
        return None;
    }
    let root = disc.sqrt();
    let (m0, m1) = ((-qb - root) / qa, (-qb + root) / qa);
    if m1 <= 0.0 {
        return None;
    }
    Some((b + t * m0.max(0.0), b + t * m1))
}

fn wrap(x: f64) -> f64 {
    let mut y = x % TAU;
    if y > PI {
        y -= TAU;
    } else if y <= -PI {
        y += TAU;
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optics::phase::{build, PhaseFunction};
    use crate::scene::{Analyzer, Camera, Gate, PhaseSpec};

    use crate::engine::source::test_rng::Lcg;

    fn camera(radius: f64) -> CameraModel {
        CameraModel::new(&Camera {
            position: DVec3::ZERO,
            forward: DVec3::Z,
            up: DVec3::Y,
            right: DVec3::X,
            aperture_diameter_m: 2.0 * radius,
            focal_length_m: 0.1,
            focus_distance_m: f64::INFINITY,
            pixels: 16,
            pixel_pitch_m: 1e-5,
            analyzer: Analyzer::default(),
            gate: Gate { delay_s: 0.0, width_s: 1.0 },
        })
    }

    /// Mean and standard error of F11(θ)/p_Ω over n draws.
    fn estimate(n: usize, mut draw: impl FnMut() -> Option<ApertureSample>, phase: &dyn PhaseFunction, d: DVec3) -> (f64, f64) {
        let (mut s, mut s2) = (0.0, 0.0);
        for _ in 0..n {
            if let Some(x) = draw() {
                let v = phase.matrix(d.dot(x.direction)).f11 * x.inv_pdf_sr;
                s += v;
                s2 += v * v;
            }
        }
        let mean = s / n as f64;
        (mean, ((s2 / n as f64 - mean * mean) / n as f64).sqrt())
    }

    /// The 24-slice sampler and the exact uniform-area mapping estimate the
    /// same probability ∫_aperture F dΩ (eq. 2) for photons pointing inside
    /// and outside the aperture, toward it and away from it.
    #[test]
    fn slices_agree_with_exact_mapping() {
        let cam = camera(0.05);
        let rim = Rim::new(&cam);
        let phase = build(&PhaseSpec::HenyeyGreenstein { g: 0.9 });
        let lut = PhaseLut::new(phase.as_ref());
        let cases = [
            // (interaction point, photon direction): inside, oblique inside,
            // outside, backscatter toward the receiver, engulfed (very close).
            (DVec3::new(0.0, 0.0, 0.5), -DVec3::Z),
            (DVec3::new(0.03, -0.02, 0.3), DVec3::new(-0.05, 0.08, -1.0).normalize()),
            (DVec3::new(0.1, 0.05, 0.6), DVec3::new(-0.05, 0.2, -1.0).normalize()),
            (DVec3::new(0.0, 0.01, 0.4), DVec3::new(0.1, 0.0, 1.0).normalize()),
            (DVec3::new(0.02, 0.0, 0.04), DVec3::new(0.3, 0.1, -1.0).normalize()),
            // Far away, heading almost at the receiver (forward peak across it).
            (DVec3::new(0.3, 0.0, 20.0), DVec3::new(-0.3, 0.05, -20.0).normalize()),
            (DVec3::new(0.3, 0.0, 20.0), DVec3::new(-0.2, 0.5, -20.0).normalize()),
            (DVec3::new(0.0, 0.0, 30.0), DVec3::new(0.001, 0.0, -1.0).normalize()),
        ];
        let mut rng = Lcg(3);
        for (a, d) in cases {
            let slices = build_slices(&cam, &rim, &lut, a, d).expect("slices");
            let n = 400_000;
            let (m_slice, e_slice) = estimate(n, || sample_slices(&cam, &lut, &slices, a, &mut rng), phase.as_ref(), d);
            let mut rng2 = Lcg(99);
            let (m_exact, e_exact) = estimate(n, || uniform_area(&cam, a, &mut rng2), phase.as_ref(), d);
            let sigma = (e_slice * e_slice + e_exact * e_exact).sqrt();
            let dev = (m_slice - m_exact).abs() / sigma;
            eprintln!("A={a:?} inside={}: slices {m_slice:.6e}±{e_slice:.1e}, exact {m_exact:.6e}±{e_exact:.1e}, {dev:.2}σ", slices.pointing_inside);
            assert!(dev < 4.0, "slices {m_slice} vs exact {m_exact} ({dev} sigma)");
        }
    }

    /// Four stratified aperture points estimate the same ∫ F dΩ as
    /// independent ones, with less spread (means of groups of four).
    #[test]
    fn stratified_points_agree_with_independent_ones() {
        let cam = camera(0.05);
        let phase = build(&PhaseSpec::HenyeyGreenstein { g: 0.9 });
        let (a, d) = (DVec3::new(0.03, -0.02, 0.3), DVec3::new(-0.05, 0.08, -1.0).normalize());
        let value = |x: ApertureSample| phase.matrix(d.dot(x.direction)).f11 * x.inv_pdf_sr;
        let groups = 50_000;
        let mut rng = Lcg(8);
        let (mut st, mut st2, mut ind, mut ind2) = (0.0, 0.0, 0.0, 0.0);
        for _ in 0..groups {
            let g: f64 = (0..4).filter_map(|k| stratified_area(&cam, a, k, 4, &mut rng)).map(value).sum::<f64>() / 4.0;
            let h: f64 = (0..4).filter_map(|_| uniform_area(&cam, a, &mut rng)).map(value).sum::<f64>() / 4.0;
            (st, st2, ind, ind2) = (st + g, st2 + g * g, ind + h, ind2 + h * h);
        }
        let n = groups as f64;
        let (m_st, m_ind) = (st / n, ind / n);
        let (v_st, v_ind) = (st2 / n - m_st * m_st, ind2 / n - m_ind * m_ind);
        let sigma = ((v_st + v_ind) / n).sqrt();
        assert!((m_st - m_ind).abs() < 4.0 * sigma, "stratified {m_st} vs independent {m_ind} ± {sigma}");
        assert!(v_st < 0.8 * v_ind, "stratified variance {v_st} vs independent {v_ind}");
    }

    /// Random configurations around the receiver: the slices stay unbiased.
    #[test]
    fn slices_agree_with_exact_mapping_on_random_geometry() {
        let cam = camera(0.1);
        let rim = Rim::new(&cam);
        let phase = build(&PhaseSpec::HenyeyGreenstein { g: 0.7 });
        let lut = PhaseLut::new(phase.as_ref());
        let mut rng = Lcg(12345);
        let mut worst: f64 = 0.0;
        for case in 0..40 {
            let z = 0.02 + 2.0 * rng.uniform();
            let a = DVec3::new(0.4 * (rng.uniform() - 0.5), 0.4 * (rng.uniform() - 0.5), z);
            let d = DVec3::new(rng.uniform() - 0.5, rng.uniform() - 0.5, rng.uniform() - 0.5).normalize();
            let Some(slices) = build_slices(&cam, &rim, &lut, a, d) else { continue };
            let n = 40_000;
            let (m_slice, e_slice) = estimate(n, || sample_slices(&cam, &lut, &slices, a, &mut rng), phase.as_ref(), d);
            let mut rng2 = Lcg(case);
            let (m_exact, e_exact) = estimate(n, || uniform_area(&cam, a, &mut rng2), phase.as_ref(), d);
            let dev = (m_slice - m_exact).abs() / (e_slice * e_slice + e_exact * e_exact).sqrt();
            worst = worst.max(dev);
            assert!(dev < 4.5, "case {case}: A={a:?} d={d:?}: slices {m_slice} vs exact {m_exact} ({dev} sigma)");
        }
        eprintln!("worst of 40 random configurations: {worst:.2} sigma");
    }
}
