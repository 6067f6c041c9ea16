//! Stokes vectors, their reference frames, and the Mueller matrices of the
//! analyzer optics (linear polarizer, linear retarder).
//!
//! Convention: a photon travelling along `d` carries a unit reference vector
//! `m ⊥ d`. With `n = d × m`, Q > 0 is light polarized along `m`, U > 0 along
//! (m + n)/√2, and V > 0 is a field rotating from `m` toward `n`. Rotating the
//! reference from `m` toward `n` by ψ is the matrix L(ψ) below (Chandrasekhar;
//! Hovenier & van der Mee 1983, eq. 4).

use glam::DVec3;

pub type Stokes = [f64; 4];
pub type Mueller = [[f64; 4]; 4];

/// Stokes vector re-expressed after turning the reference axis by `psi_rad`
/// from `m` toward `n = d × m`: Q′ = Q cos2ψ + U sin2ψ, U′ = −Q sin2ψ + U cos2ψ.
#[inline]
pub fn rotate_reference(s: Stokes, psi_rad: f64) -> Stokes {
    let (s2, c2) = (2.0 * psi_rad).sin_cos();
    [s[0], s[1] * c2 + s[2] * s2, -s[1] * s2 + s[2] * c2, s[3]]
}

/// `rotate_reference` for an angle given by its cosine and sine: the
/// double-angle terms need no trigonometric call.
#[inline]
pub fn rotate_reference_cs(s: Stokes, cos_psi: f64, sin_psi: f64) -> Stokes {
    let c2 = cos_psi * cos_psi - sin_psi * sin_psi;
    let s2 = 2.0 * sin_psi * cos_psi;
    [s[0], s[1] * c2 + s[2] * s2, -s[1] * s2 + s[2] * c2, s[3]]
}

/// (cos ψ, sin ψ) of the azimuth of `w` about `d`, measured from the
/// reference `m` toward `n = d × m`: the angle `atan2(w·n, w·m)` without
/// computing it. A `w` along `d` gives ψ = 0.
#[inline]
pub fn azimuth_cs(w: DVec3, m: DVec3, n: DVec3) -> (f64, f64) {
    let (x, y) = (w.dot(m), w.dot(n));
    let r = (x * x + y * y).sqrt();
    if r > 0.0 {
        (x / r, y / r)
    } else {
        (1.0, 0.0)
    }
}

/// Angle ψ by which the reference `m` of a photon moving along `d` must turn
/// (toward `d × m`) to coincide with `target ⊥ d` (up to sign, which Stokes
/// vectors do not see).
#[inline]
pub fn reference_angle(d: DVec3, m: DVec3, target: DVec3) -> f64 {
    let n = d.cross(m);
    target.dot(n).atan2(target.dot(m))
}

/// Any unit vector perpendicular to `d`, chosen stably.
#[inline]
pub fn any_perpendicular(d: DVec3) -> DVec3 {
    let helper = if d.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
    d.cross(helper).normalize()
}

/// `axis` made perpendicular to `d` and normalized; falls back to any
/// perpendicular vector when `axis` is parallel to `d`.
#[inline]
pub fn perpendicular_part(axis: DVec3, d: DVec3) -> DVec3 {
    let p = axis - d * axis.dot(d);
    let len = p.length();
    if len > 1e-9 {
        p / len
    } else {
        any_perpendicular(d)
    }
}

#[inline]
pub fn apply(m: &Mueller, s: Stokes) -> Stokes {
    let mut out = [0.0; 4];
    for (i, row) in m.iter().enumerate() {
        out[i] = row[0] * s[0] + row[1] * s[1] + row[2] * s[2] + row[3] * s[3];
    }
    out
}

pub fn multiply(a: &Mueller, b: &Mueller) -> Mueller {
    let mut out = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            out[i][j] = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    out
}

pub const IDENTITY: Mueller =
    [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];

/// Ideal linear polarizer with its transmission axis at `axis_rad` from the
/// reference axis (Q direction) toward the U = +45° direction.
pub fn linear_polarizer(axis_rad: f64) -> Mueller {
    let (s, c) = (2.0 * axis_rad).sin_cos();
    [
        [0.5, 0.5 * c, 0.5 * s, 0.0],
        [0.5 * c, 0.5 * c * c, 0.5 * c * s, 0.0],
        [0.5 * s, 0.5 * c * s, 0.5 * s * s, 0.0],
        [0.0, 0.0, 0.0, 0.0],
    ]
}

/// Linear retarder with its fast axis at `fast_axis_rad` and retardance δ.
/// A quarter-wave plate (δ = π/2) with its fast axis at +45° turns Q = +1
/// into V = +1.
pub fn linear_retarder(fast_axis_rad: f64, retardance_rad: f64) -> Mueller {
    let (s, c) = (2.0 * fast_axis_rad).sin_cos();
    let (sd, cd) = retardance_rad.sin_cos();
    [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, c * c + s * s * cd, c * s * (1.0 - cd), -s * sd],
        [0.0, c * s * (1.0 - cd), s * s + c * c * cd, c * sd],
        [0.0, s * sd, -c * sd, cd],
    ]
}

/// Degree of polarization √(Q²+U²+V²)/I (0 when I = 0).
pub fn degree_of_polarization(s: Stokes) -> f64 {
    if s[0] <= 0.0 {
        return 0.0;
    }
    (s[1] * s[1] + s[2] * s[2] + s[3] * s[3]).sqrt() / s[0]
}

#[cfg(test)]
mod tests {

    #[test]
    fn rotation_from_cosine_and_sine_matches_the_angle_form() {
        let d = DVec3::new(0.3, -0.2, 0.9).normalize();
        let m = perpendicular_part(DVec3::X, d);
        let n = d.cross(m);
        for k in 0..50 {
            let psi = -3.1 + 0.125 * k as f64;
            let w = (d * 0.4 + (m * psi.cos() + n * psi.sin()) * 0.9).normalize();
            let (c, s) = azimuth_cs(w, m, n);
            assert!((c - psi.cos()).abs() < 1e-12 && (s - psi.sin()).abs() < 1e-12, "{psi}");
            let st = [1.0, 0.3, -0.5, 0.2];
            let a = rotate_reference(st, psi);
            let b = rotate_reference_cs(st, c, s);
            assert!(a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-12));
        }
        assert_eq!(azimuth_cs(d, m, n), (1.0, 0.0));
    }

    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn rotation_by_90_degrees_flips_q() {
        let s = rotate_reference([1.0, 1.0, 0.0, 0.0], std::f64::consts::FRAC_PI_2);
        assert!(close(s[1], -1.0) && close(s[2], 0.0));
    }

    #[test]
    fn polarizer_transmits_malus_fraction() {
        for deg in [0.0f64, 30.0, 45.0, 60.0, 90.0] {
            let a = deg.to_radians();
            let out = apply(&linear_polarizer(a), [1.0, 1.0, 0.0, 0.0]);
            assert!(close(out[0], a.cos().powi(2)), "{deg}: {}", out[0]);
        }
    }

    #[test]
    fn quarter_wave_at_45_makes_circular() {
        let q = linear_retarder(std::f64::consts::FRAC_PI_4, std::f64::consts::FRAC_PI_2);
        let out = apply(&q, [1.0, 1.0, 0.0, 0.0]);
        assert!(close(out[0], 1.0) && close(out[1], 0.0) && close(out[2], 0.0));
        assert!(close(out[3].abs(), 1.0));
    }

    #[test]
    fn reference_angle_undoes_itself() {
        let d = DVec3::Z;
        let m = DVec3::X;
        let target = DVec3::new(0.6, 0.8, 0.0);
        let psi = reference_angle(d, m, target);
        let turned = m * psi.cos() + d.cross(m) * psi.sin();
        assert!((turned - target).length() < 1e-12);
    }
}
