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
//!   the elevation from the table, a third the azimuth. Slices are drawn
//!   slightly larger than the aperture, and points that fall outside it are
//!   rejected (weight 0), so the slice approximation costs variance, never
//!   bias. Elevations are handled as x = 1 − cos θ about the axis (the
//!   table's variable, see `phase_lut`), and the slices between rim points
//!   draw their azimuth along the chord between the two edges, so building
//!   and sampling a slice set needs no acos and, but for slices wider than
//!   60°, no atan2 or sin/cos: the density stays exact because each draw's
//!   weight uses the density that drew it.

use super::camera::CameraModel;
use super::geometry::orthonormal_basis;
use super::phase_lut::{PhaseLut, PoleTable, Pole};
use super::source::Uniform;
use super::stratify::{concentric_disk, Stratum};
use glam::DVec3;
use std::f64::consts::{PI, TAU};

/// Slices of the paper's aperture sampling.
pub const SLICES: usize = 24;
/// Relative widening of each slice's elevation range so that the slice
/// covers the aperture between its sampled edges: a far bound θ becomes
/// (1 + m)θ, a near one (1 − m)θ.
const THETA_MARGIN: f64 = 0.03;
/// The same widening applied to x = 1 − cos θ = 2 sin²(θ/2), where bounds
/// are kept: (1 ± m)²x. It is never narrower than the widening in θ, since
/// sin(cu) ≤ c sin u for c ≥ 1 (cu ≤ π; beyond, (1 + m)θ is capped at π and
/// x at 2) and sin(cu) ≥ c sin u for c ≤ 1; `margins_in_x_contain_those_in_theta`
/// checks it.
const FAR_WIDEN: f64 = (1.0 + THETA_MARGIN) * (1.0 + THETA_MARGIN);
const NEAR_NARROW: f64 = (1.0 - THETA_MARGIN) * (1.0 - THETA_MARGIN);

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

/// How a slice draws its azimuth, starting from its first edge (a unit
/// vector of the plane across the axis, in (e1, e2) components).
#[derive(Debug, Clone, Copy)]
enum Sweep {
    /// Uniform in angle over a signed turn (rad).
    Turn(f64),
    /// A uniform point v of the chord from the first edge to the unit `to`,
    /// pushed out onto the circle: no trigonometry. Its density per radian
    /// is |v|²/|sin Δφ|, which varies by less than 1 − cos²(Δφ/2) across the
    /// slice (0.4 % for 15°, 25 % at the 60° limit), and the slice's weight
    /// is |sin Δφ|·`scale` = 2 tan(Δφ/2) ≈ Δφ.
    Chord { to: (f64, f64), scale: f64 },
}

/// One slice: an azimuth sector about the axis and the C range of its
/// elevations (from the axis's pole of the table).
#[derive(Debug, Clone, Copy)]
struct Slice {
    from: (f64, f64),
    sweep: Sweep,
    c_near: f64,
    c_far: f64,
}

const EMPTY_SLICE: Slice = Slice { from: (1.0, 0.0), sweep: Sweep::Turn(0.0), c_near: 0.0, c_far: 0.0 };

/// Chord sweeps are used up to this cosine of the slice's azimuth width
/// (60°); wider slices, which only arise when B is near the rim, turn.
const CHORD_MIN_COS: f64 = 0.5;

/// Prepared slices for one interaction (kept on the stack).
pub struct Slices {
    axis: DVec3,
    e1: DVec3,
    e2: DVec3,
    /// The axis is the photon direction (forward pole) or its reverse
    /// (backward pole, for backscatter toward a receiver behind the photon);
    /// elevations about the axis are then the table's x from that pole.
    pole: Pole,
    slices: [Slice; SLICES],
    /// Cumulative slice weights (eq. 2), the last one is P_total.
    cumulative: [f64; SLICES],
    pub pointing_inside: bool,
}

impl Slices {
    pub fn total(&self) -> f64 {
        self.cumulative[SLICES - 1]
    }
}

/// The aperture rim at every 7.5°: the paper's 24 rim points E_k (even
/// indices) and the arc midpoints between them (odd indices), as the cosine
/// and sine of their angle on the rim. Fixed, so computed once.
#[derive(Debug, Clone)]
pub struct Rim {
    cos_sin: [(f64, f64); 2 * SLICES],
}

impl Rim {
    pub fn new(_camera: &CameraModel) -> Self {
        let mut cos_sin = [(0.0, 0.0); 2 * SLICES];
        for (k, cs) in cos_sin.iter_mut().enumerate() {
            let ang = k as f64 * PI / SLICES as f64;
            *cs = (ang.cos(), ang.sin());
        }
        Self { cos_sin }
    }
}

/// 1 − cos of the angle off the axis of a vector with axial component `z`
/// and squared transverse length `rho2`. Written as ρ²/(|w|(|w| + z)) on the
/// near side so that it keeps its relative precision close to the axis.
#[inline]
fn off_axis_x(z: f64, rho2: f64) -> f64 {
    let len = (rho2 + z * z).sqrt();
    if z > 0.0 {
        rho2 / (len * (len + z))
    } else {
        1.0 - z / len
    }
}

/// Builds the 24 slices for a photon at `a` moving along `d`, or `None` when
/// its line of flight is parallel to the aperture plane (no point B) or no
/// slice carries weight.
// Inlined into its caller, which saves a copy of the slices.
#[inline]
pub fn build_slices(camera: &CameraModel, rim: &Rim, lut: &PhaseLut, a: DVec3, d: DVec3) -> Option<Slices> {
    let f = camera.forward;
    let height = (camera.position - a).dot(f);
    let df = d.dot(f);
    if df.abs() < 1e-9 || height.abs() < 1e-12 {
        return None;
    }
    let forward_axis = df * height > 0.0;
    let (axis, pole) = if forward_axis { (d, Pole::Forward) } else { (-d, Pole::Backward) };
    // Distance from `a` along the axis to B.
    let to_b = height / axis.dot(f);
    let b = a + axis * to_b;
    let (e1, e2) = orthonormal_basis(axis);
    let table = lut.pole(pole);
    let r = camera.aperture_radius_m;
    let ob = b - camera.position;
    let pointing_inside = ob.length_squared() < r * r;
    let mut slices = [EMPTY_SLICE; SLICES];
    let mut cumulative = [0.0; SLICES];
    let geometry = Frame { a, axis, e1, e2, b, to_b, table };
    let acc = if pointing_inside {
        inside_slices(camera, rim, &geometry, &mut slices, &mut cumulative)
    } else {
        outside_slices(camera, &geometry, &mut slices, &mut cumulative)
    };
    (acc > 0.0).then_some(Slices { axis, e1, e2, pole, slices, cumulative, pointing_inside })
}

/// What both slice constructions need: the interaction point, the axis and
/// its transverse basis, B and its distance along the axis, and the table
/// from the axis's pole.
struct Frame<'a> {
    a: DVec3,
    axis: DVec3,
    e1: DVec3,
    e2: DVec3,
    b: DVec3,
    to_b: f64,
    table: &'a PoleTable,
}

/// Section 3.1 (B inside the aperture): fills the slices and their
/// cumulative weights, and returns the total.
fn inside_slices(camera: &CameraModel, rim: &Rim, g: &Frame, slices: &mut [Slice; SLICES], cumulative: &mut [f64; SLICES]) -> f64 {
    let Frame { a, axis, e1, e2, table, .. } = *g;
    let r = camera.aperture_radius_m;
    let mut acc = 0.0;
    // Section 3.1: slices between consecutive 15° rim points E_k, with
    // elevations from 0 (point B) to the farthest of E_k, E_k+1 and the
    // arc between them. A rim point at angle α is c + r(R cos α + U sin α),
    // so its (axis, e1, e2) components from `a` are two FMAs each.
    let frame = |v: DVec3| DVec3::new(v.dot(axis), v.dot(e1), v.dot(e2));
    let centre = frame(camera.position - a);
    let (along_right, along_up) = (frame(camera.right * r), frame(camera.up * r));
    let mut x = [0.0; 2 * SLICES];
    let mut edge = [(0.0, 0.0); SLICES];
    for (k, &(ca, sa)) in rim.cos_sin.iter().enumerate() {
        let w = centre + along_right * ca + along_up * sa;
        let rho2 = w.y * w.y + w.z * w.z;
        x[k] = off_axis_x(w.x, rho2);
        if k % 2 == 0 {
            let inv = 1.0 / rho2.sqrt();
            edge[k / 2] = (w.y * inv, w.z * inv);
        }
    }
    // The sense in which the rim turns about the axis, +1 or −1.
    let sense = (along_right.y * along_up.z - along_right.z * along_up.y).signum();
    for k in 0..SLICES {
        let (from, to) = (edge[k], edge[(k + 1) % SLICES]);
        // The slice turns from E_k to E_k+1 in the rim's sense. That is
        // the shorter turn unless B lies between the chord E_kE_k+1 and
        // its arc (outside the 24-gon): then the shorter turn would
        // cover the other slices again and leave the arc's side bare.
        let cos = from.0 * to.0 + from.1 * to.1;
        let sin = from.0 * to.1 - from.1 * to.0;
        let (sweep, width) = if cos >= CHORD_MIN_COS && sin * sense >= 0.0 {
            let scale = 2.0 / (1.0 + cos);
            (Sweep::Chord { to, scale }, sin.abs() * scale)
        } else {
            let mut turn = sin.atan2(cos);
            if turn * sense < 0.0 {
                turn += sense * TAU;
            }
            (Sweep::Turn(turn), turn.abs())
        };
        let far = (x[2 * k].max(x[2 * k + 1]).max(x[(2 * k + 2) % (2 * SLICES)]) * FAR_WIDEN).min(2.0);
        // C is 0 on the axis, where these slices start.
        let c_far = table.cdf(far);
        slices[k] = Slice { from, sweep, c_near: 0.0, c_far };
        acc += width * c_far;
        cumulative[k] = acc;
    }
    acc
}

/// Section 3.2 (B outside the aperture): fills the slices and their
/// cumulative weights, and returns the total.
fn outside_slices(camera: &CameraModel, g: &Frame, slices: &mut [Slice; SLICES], cumulative: &mut [f64; SLICES]) -> f64 {
    let Frame { a, axis, e1, e2, b, to_b, table } = *g;
    let (f, r) = (camera.forward, camera.aperture_radius_m);
    let ob = b - camera.position;
    let mut acc = 0.0;
    // Section 3.2: the aperture's azimuth extent seen from B (bounded by
    // the two tangents from B to the rim), in 24 equal slices; each
    // slice's elevations run from the near chord point D to the far E.
    let dist = ob.length();
    let toward = -ob / dist;
    let side = f.cross(toward);
    // The tangents leave B at asin(r/dist) on either side of `toward`.
    let (sin_half, cos_half) = (r / dist, ((dist - r) * (dist + r)).max(0.0).sqrt() / dist);
    // Azimuths are measured from the centre's (the centre is off the
    // axis, which meets the aperture plane only at B). Every point of a
    // ray from B has the same azimuth about the axis, so any point along
    // each tangent will do (and B itself would not).
    let transverse = |v: DVec3| (v.dot(e1), v.dot(e2));
    let (cx, cy) = transverse(camera.position - a);
    let norm = cx.hypot(cy);
    let (ux, uy) = (cx / norm, cy / norm);
    let azimuth = |x: DVec3| {
        let (wx, wy) = transverse(x - a);
        (ux * wy - uy * wx).atan2(ux * wx + uy * wy)
    };
    let tangent = |s: f64| b + (toward * cos_half + side * (s * sin_half)) * dist;
    let (t0, t1) = (azimuth(tangent(1.0)), azimuth(tangent(-1.0)));
    let (lo, hi) = (t0.min(t1), t0.max(t1));
    let pad = 0.01 * (hi - lo) + 1e-9;
    let (lo, width) = (lo - pad, (hi - lo + 2.0 * pad) / SLICES as f64);
    // Elevations (as x) of the chord points at the slice edges and
    // middles, shared between slices (∞ and 0: no chord there).
    let mut near_x = [f64::INFINITY; 2 * SLICES + 1];
    let mut far_x = [0.0f64; 2 * SLICES + 1];
    // The probe directions (e1, e2 components) at azimuths lo + j·width/2
    // by rotation, one sincos for all (the probes only bound the
    // elevations, which carry a margin).
    let (s_lo, c_lo) = lo.sin_cos();
    let (mut c_phi, mut s_phi) = (ux * c_lo - uy * s_lo, uy * c_lo + ux * s_lo);
    let (s_step, c_step) = (0.5 * width).sin_cos();
    // A probe w = e1 cos φ + e2 sin φ points along t = w + axis·t_axis
    // in the aperture plane, t_axis = −(w·f)/(axis·f). A chord point
    // B + m·t lies at axial distance to_b + m·t_axis from `a` and
    // transverse distance m, and |B + m·t − c|² = r² is a quadratic in m.
    let axis_f = axis.dot(f);
    let (f1, f2) = (e1.dot(f) / axis_f, e2.dot(f) / axis_f);
    let (o1, o2, o_axis) = (ob.dot(e1), ob.dot(e2), ob.dot(axis));
    let qc = ob.length_squared() - r * r;
    for j in 0..=2 * SLICES {
        if j % 2 == 0 && j < 2 * SLICES {
            slices[j / 2].from = (c_phi, s_phi);
        }
        let t_axis = -(f1 * c_phi + f2 * s_phi);
        let qa = c_phi * c_phi + s_phi * s_phi + t_axis * t_axis;
        let qb = o1 * c_phi + o2 * s_phi + o_axis * t_axis;
        (c_phi, s_phi) = (c_phi * c_step - s_phi * s_step, s_phi * c_step + c_phi * s_step);
        let disc = qb * qb - qa * qc;
        if disc < 0.0 {
            continue;
        }
        let root = disc.sqrt();
        let (m0, m1) = (((-qb - root) / qa).max(0.0), (-qb + root) / qa);
        if m1 > 0.0 {
            near_x[j] = off_axis_x(to_b + m0 * t_axis, m0 * m0);
            far_x[j] = off_axis_x(to_b + m1 * t_axis, m1 * m1);
        }
    }
    // The near chord point is closest to the axis toward the rim point
    // nearest B; its slice must reach down to it, not only to its probes.
    // That point lies between B and the centre: at azimuth 0.
    let w = camera.position - toward * r - a;
    let nearest_x = off_axis_x(w.dot(axis), w.dot(e1).powi(2) + w.dot(e2).powi(2));
    for (k, slice) in slices.iter_mut().enumerate() {
        let (p0, p1) = (lo + k as f64 * width, lo + (k + 1) as f64 * width);
        let mut n_x = near_x[2 * k].min(near_x[2 * k + 1]).min(near_x[2 * k + 2]);
        if p0 <= 0.0 && 0.0 <= p1 {
            n_x = n_x.min(nearest_x);
        }
        let e_x = far_x[2 * k].max(far_x[2 * k + 1]).max(far_x[2 * k + 2]);
        let near = if n_x < f64::INFINITY { n_x * NEAR_NARROW } else { 0.0 };
        let far = (e_x * FAR_WIDEN).min(2.0);
        let (c_near, c_far) = if e_x > 0.0 && far > near { (table.cdf(near), table.cdf(far)) } else { (0.0, 0.0) };
        (slice.sweep, slice.c_near, slice.c_far) = (Sweep::Turn(width), c_near, c_far);
        acc += width * (c_far - c_near);
        cumulative[k] = acc;
    }
    acc
}

/// Draws a landing point with the slices (three random numbers), or `None`
/// when the drawn direction misses the aperture (rejected: weight 0).
pub fn sample_slices(camera: &CameraModel, lut: &PhaseLut, s: &Slices, a: DVec3, rng: &mut impl Uniform) -> Option<ApertureSample> {
    let total = s.total();
    let pick = rng.uniform() * total;
    let k = s.cumulative.iter().position(|&c| pick < c).unwrap_or(SLICES - 1);
    let slice = &s.slices[k];
    // Elevation from the table: x = 1 − cos of the angle off the axis.
    let c = slice.c_near + rng.uniform() * (slice.c_far - slice.c_near);
    let (x, slope) = lut.pole(s.pole).invert(c);
    // Azimuth, and the slice's weight times its density per radian there
    // (1 for a uniform turn).
    let u = rng.uniform();
    let (from_1, from_2) = slice.from;
    let (c1, c2, azimuth_factor) = match slice.sweep {
        Sweep::Turn(turn) => {
            let (sn, cs) = (u * turn).sin_cos();
            (from_1 * cs - from_2 * sn, from_1 * sn + from_2 * cs, 1.0)
        }
        Sweep::Chord { to, scale } => {
            let (v1, v2) = (from_1 + u * (to.0 - from_1), from_2 + u * (to.1 - from_2));
            let len2 = v1 * v1 + v2 * v2;
            let inv = 1.0 / len2.sqrt();
            (v1 * inv, v2 * inv, len2 * scale)
        }
    };
    let ct = 1.0 - x;
    let st = (x * (2.0 - x)).max(0.0).sqrt();
    let direction = s.axis * ct + (s.e1 * c1 + s.e2 * c2) * st;
    let approach = direction.dot(camera.forward);
    if approach >= 0.0 {
        return None;
    }
    let distance_m = (camera.position - a).dot(camera.forward) / approach;
    let point = a + direction * distance_m;
    if distance_m <= 0.0 || (point - camera.position).length_squared() > camera.aperture_radius_m.powi(2) {
        return None;
    }
    // p_Ω = ρ(x)·g(φ) / P_total, ρ the table's dC/dx (per steradian, as
    // dΩ = dx dφ) and g the azimuth factor.
    if slope <= 0.0 {
        return None;
    }
    let inv_pdf_sr = total / (slope * azimuth_factor);
    let cos_theta = if s.pole == Pole::Forward { ct } else { -ct };
    Some(ApertureSample { point, direction, distance_m, inv_pdf_sr, cos_theta })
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
            // B inside the rim but outside the 24-gon of the E_k, between the
            // chord E_0E_1 and its arc (2.4 %, 22σ too high before slices
            // took the rim's sense of turn).
            (DVec3::new(0.04985 * (PI / 24.0).cos(), 0.04985 * (PI / 24.0).sin(), 0.5), -DVec3::Z),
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

    /// The slice bounds widened in x = 1 − cos θ contain those widened in θ
    /// (the margin the code carried in θ), over the whole range of θ.
    #[test]
    fn margins_in_x_contain_those_in_theta() {
        for i in 1..=100_000 {
            let theta = PI * i as f64 / 100_000.0;
            // 1 − cos θ as 2 sin²(θ/2), exact to rounding near θ = 0.
            let x_of = |t: f64| 2.0 * (0.5 * t).sin().powi(2);
            let x = x_of(theta);
            let far_theta = x_of((theta * (1.0 + THETA_MARGIN)).min(PI));
            let near_theta = x_of(theta * (1.0 - THETA_MARGIN));
            assert!((x * FAR_WIDEN).min(2.0) >= far_theta * (1.0 - 1e-12), "far bound at θ = {theta}");
            assert!(x * NEAR_NARROW <= near_theta * (1.0 + 1e-12), "near bound at θ = {theta}");
        }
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

    /// ∫_aperture F11 dΩ seen from `a` for a photon moving along `d`, by
    /// quadrature over the disk in polar coordinates about B (where the
    /// line of flight meets the aperture plane, z = 0): Gauss–Legendre
    /// panels in geometric progression along each ray from B, so that a
    /// peak about B of any width is resolved, and at most 2 mm wide, so
    /// that the Mie ripple (period ~π/x in θ, 2 cm across the disk) is too.
    fn aperture_integral(phase: &dyn PhaseFunction, r: f64, a: DVec3, d: DVec3, rays: usize) -> f64 {
        const GL: [(f64, f64); 8] = [
            (-0.960_289_856_497_536_3, 0.101_228_536_290_376_3),
            (-0.796_666_477_413_626_7, 0.222_381_034_453_374_5),
            (-0.525_532_409_916_329, 0.313_706_645_877_887_3),
            (-0.183_434_642_495_649_8, 0.362_683_783_378_362),
            (0.183_434_642_495_649_8, 0.362_683_783_378_362),
            (0.525_532_409_916_329, 0.313_706_645_877_887_3),
            (0.796_666_477_413_626_7, 0.222_381_034_453_374_5),
            (0.960_289_856_497_536_3, 0.101_228_536_290_376_3),
        ];
        const PANEL_GROWTH: f64 = 1.1;
        const PANEL_MAX_M: f64 = 0.002;
        let b = a - d * (a.z / d.z);
        let mut total = 0.0;
        for i in 0..rays {
            let (s, c) = (TAU * (i as f64 + 0.5) / rays as f64).sin_cos();
            // |B + ρu|² = r² along the ray u = (c, s).
            let bu = b.x * c + b.y * s;
            let disc = bu * bu - (b.x * b.x + b.y * b.y - r * r);
            if disc <= 0.0 || -bu + disc.sqrt() <= 0.0 {
                continue;
            }
            let (r0, r1) = ((-bu - disc.sqrt()).max(0.0), -bu + disc.sqrt());
            let lo = if r0 > 0.0 { r0 } else { 1e-9 * r1 };
            let mut p0 = lo;
            while p0 < r1 {
                let p1 = (p0 * PANEL_GROWTH).min(p0 + PANEL_MAX_M).min(r1);
                let (mid, half) = (0.5 * (p0 + p1), 0.5 * (p1 - p0));
                for (xg, wg) in GL {
                    let rho = mid + half * xg;
                    let to = DVec3::new(b.x + rho * c, b.y + rho * s, 0.0) - a;
                    let dist2 = to.length_squared();
                    let w = to / dist2.sqrt();
                    total += wg * half * rho * phase.matrix(d.dot(w)).f11 * (-w.z) / dist2 * TAU / rays as f64;
                }
                p0 = p1;
            }
        }
        total
    }

    /// A 10 µm water droplet at 532 nm has a diffraction lobe ~0.5° wide
    /// (F11 ≈ 2·10³ sr⁻¹ at θ = 0), far too narrow for the uniform-area
    /// check above. Against a deterministic quadrature, the slices stay
    /// unbiased with the lobe inside the aperture, on its rim and just
    /// outside it, and for the backward pole.
    #[test]
    fn slices_integrate_a_mie_diffraction_lobe() {
        use crate::scene::{ParticleShape, ParticleSpec, SizeDistribution};
        let phase = build(&PhaseSpec::Particles(ParticleSpec {
            shape: ParticleShape::Sphere,
            distribution: SizeDistribution::Monodisperse { radius_m: 10e-6 },
            wavelength_m: 532e-9,
            medium_index: 1.0,
            index_re: 1.3337,
            index_im: 0.0,
            index_source: "user".into(),
        }));
        let lut = PhaseLut::new(phase.as_ref());
        let r = 0.4;
        let cam = camera(r);
        let rim = Rim::new(&cam);
        let mut rng = Lcg(7);
        // The quadrature itself, on the axis: C(θ_max) in closed form.
        let on_axis = aperture_integral(phase.as_ref(), r, DVec3::new(0.0, 0.0, 0.8), -DVec3::Z, 1);
        let exact = phase.cumulative((0.8 / (0.8f64 * 0.8 + r * r).sqrt()).min(1.0));
        assert!((on_axis / exact - 1.0).abs() < 1e-5, "quadrature {on_axis} vs C(θ_max) {exact}");
        let mut chi2 = 0.0;
        let mut cases = 0;
        for (z, b_radius, toward) in [(0.3, 0.0, true), (0.3, 0.39, true), (0.3, 0.402, true), (0.8, 0.398, true), (0.8, 0.4, true), (0.8, 0.45, true), (1.3, 0.2, true), (1.3, 0.41, true), (0.3, 0.2, false), (0.8, 0.398, false), (1.3, 0.6, false)] {
            let a = DVec3::new(0.05, -0.03, z);
            let toward_b = (DVec3::new(b_radius, 0.0, 0.0) - a).normalize();
            let d = if toward { toward_b } else { -toward_b };
            let reference = aperture_integral(phase.as_ref(), r, a, d, 1000);
            let slices = build_slices(&cam, &rim, &lut, a, d).expect("slices");
            let (m, e) = estimate(100_000, || sample_slices(&cam, &lut, &slices, a, &mut rng), phase.as_ref(), d);
            let z_score = (m - reference) / e;
            eprintln!("z = {z}, |B| = {b_radius}, toward {toward}: quadrature {reference:.6e}, slices {m:.6e} ± {e:.1e} ({z_score:+.2}σ)");
            assert!(z_score.abs() < 4.0, "slices {m} vs quadrature {reference} ({z_score} sigma)");
            chi2 += z_score * z_score;
            cases += 1;
        }
        // χ² of 11 cells below its 0.1 % point (31.3).
        assert!(chi2 < 31.3, "chi2 {chi2} over {cases} cases");
    }
}
