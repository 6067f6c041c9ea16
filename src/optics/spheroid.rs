//! Randomly oriented spheroids by scatrs' T-matrix method: dust and
//! ice-like particles, whose six-element phase matrix has F22 ≠ F11, so that
//! unlike spheres they depolarize in single backscatter.
//!
//! A spheroid has semi-axes a, a, c and aspect ratio ε = a/c (oblate above
//! 1); its radius is that of the sphere of equal volume (r³ = a²c). A size
//! distribution is averaged over a 16-point Gauss–Legendre rule in ln r
//! spanning the distribution's projected area to 10⁻⁴ in each tail
//! (`distribution::quadrature`): per-particle cross sections and the
//! unnormalized Greek coefficients (∝ C_sca) are summed with the number
//! weights. Each node is one T-matrix solution converged to 10⁻⁶; every
//! node must lie in scatrs' validated domain (aspect ratio 1/5 to 5,
//! equal-volume x ≥ 0.3, |m|·x_max ≤ 60, 1.3 ≤ Re m ≤ 3, Im m ≤ 0.5).

use super::distribution;
use super::mie::{finish, in_scene_terms, index_text, relative, size_parameter, OpticsError, ParticleOptics, Parts};
use crate::numbers::fmt_num;
use crate::scene::{ParticleSpec, SizeDistribution};
use scatrs::mie::{GreekCoefficients, Normalization};
use scatrs::tmatrix::{Shape, TMatrix, TMatrixOptions, VALIDATED_DOMAIN};
use std::f64::consts::PI;

/// Quadrature nodes of a size distribution.
pub const SPHEROID_NODES: usize = 16;
/// Convergence tolerance of each T-matrix.
const TMATRIX_RTOL: f64 = 1e-6;

/// Whether one spheroid lies in the validated T-matrix domain, with the
/// reason when it does not.
pub fn check_node(aspect_ratio: f64, x: f64, m: num_complex::Complex<f64>) -> Result<(), OpticsError> {
    if VALIDATED_DOMAIN.contains(aspect_ratio, x, m) {
        return Ok(());
    }
    Err(OpticsError::Invalid(format!(
        "spheroid of aspect ratio {}, equal-volume size parameter {}, relative index {}+{}i is outside \
         the validated T-matrix domain (aspect ratio 0.2..5, x >= 0.3, |m|*x_max <= 60, 1.3 <= Re m <= 3, Im m <= 0.5)",
        fmt_num(aspect_ratio),
        fmt_num(x),
        fmt_num(m.re),
        fmt_num(m.im)
    )))
}

pub(crate) fn spheroids(spec: &ParticleSpec, aspect_ratio: f64) -> Result<ParticleOptics, OpticsError> {
    let m = relative(spec);
    let nodes = distribution::quadrature(&spec.distribution, SPHEROID_NODES);
    for &(r, _) in &nodes {
        check_node(aspect_ratio, size_parameter(spec, r), m)?;
    }
    let k = 2.0 * PI * spec.medium_index / spec.wavelength_m;
    let mut tm = TMatrix::new();
    let options = TMatrixOptions::new().with_rtol(TMATRIX_RTOL);
    let (mut c_ext, mut c_sca, mut c_back) = (0.0, 0.0, 0.0);
    let (mut m2, mut m3) = (0.0, 0.0);
    let mut sum: Option<GreekCoefficients<f64>> = None;
    let mut x_max: f64 = 0.0;
    for &(r, w) in &nodes {
        let x = k * r;
        x_max = x_max.max(x);
        let s = tm.compute(Shape::Spheroid { aspect_ratio }, x, m, &options).map_err(|e| in_scene_terms(e, spec))?;
        let q = s.efficiencies();
        let area = PI * r * r;
        c_ext += w * q.q_ext * area;
        c_sca += w * q.q_sca * area;
        c_back += w * q.q_back * area;
        m2 += w * r * r;
        m3 += w * r * r * r;
        // Unnormalized coefficients are ×Q_sca; ×πr² makes them per particle.
        let mut g = s.greek(None, Normalization::Unnormalized)?;
        scale(&mut g, w * area);
        sum = Some(match sum {
            None => g,
            Some(acc) => add(acc, g),
        });
    }
    let mut greek = sum.ok_or_else(|| OpticsError::Invalid("empty size quadrature".into()))?;
    let norm = greek.alpha1[0];
    if norm.is_nan() || norm <= 0.0 {
        return Err(OpticsError::Invalid("the spheroids do not scatter".into()));
    }
    scale(&mut greek, 1.0 / norm);
    let parts = Parts {
        c_ext_m2: c_ext,
        c_sca_m2: c_sca,
        c_back_m2: c_back,
        effective_radius_m: if m2 > 0.0 { m3 / m2 } else { 0.0 },
        mean_area_m2: PI * m2,
        mean_volume_m3: 4.0 / 3.0 * PI * m3,
        size_parameter_max: x_max,
        converged: true,
    };
    let quadrature = if matches!(spec.distribution, SizeDistribution::Monodisperse { .. }) {
        String::new()
    } else {
        format!(", {SPHEROID_NODES}-node size quadrature")
    };
    let description = format!(
        "spheroid(aspect={aspect_ratio}, {}, m={}{quadrature})",
        distribution::describe(&spec.distribution),
        index_text(spec)
    );
    finish(description, spec, parts, greek)
}

fn arrays(g: &mut GreekCoefficients<f64>) -> [&mut Vec<f64>; 6] {
    [&mut g.alpha1, &mut g.alpha2, &mut g.alpha3, &mut g.alpha4, &mut g.beta1, &mut g.beta2]
}

fn scale(g: &mut GreekCoefficients<f64>, c: f64) {
    for v in arrays(g) {
        v.iter_mut().for_each(|x| *x *= c);
    }
}

/// Sum of two expansions of possibly different orders.
fn add(mut a: GreekCoefficients<f64>, mut b: GreekCoefficients<f64>) -> GreekCoefficients<f64> {
    let len = a.alpha1.len().max(b.alpha1.len());
    for (va, vb) in arrays(&mut a).into_iter().zip(arrays(&mut b)) {
        va.resize(len, 0.0);
        for (x, y) in va.iter_mut().zip(vb.iter()) {
            *x += y;
        }
    }
    a
}
