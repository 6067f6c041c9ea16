//! Trigonometry-free sampling of the unit disk and the unit circle by
//! rejection from the enclosing square (acceptance π/4). Every scattering,
//! reflection and aperture point draws an azimuth, and a libm sincos costs
//! more than the two extra uniforms rejection needs on average.

/// A point uniform in the unit disk.
#[inline]
pub fn unit_disk(mut uniform: impl FnMut() -> f64) -> (f64, f64) {
    loop {
        let x = 2.0 * uniform() - 1.0;
        let y = 2.0 * uniform() - 1.0;
        if x * x + y * y <= 1.0 {
            return (x, y);
        }
    }
}

/// (cos φ, sin φ) for φ uniform on [0, 2π), without a square root: for a
/// disk point at angle α, ((x² − y²)/r², 2xy/r²) is the point at 2α, and
/// 2α mod 2π is as uniform as α (von Neumann 1951). Points very near the
/// centre are redrawn so that the quotients keep full precision.
#[inline]
pub fn unit_circle(mut uniform: impl FnMut() -> f64) -> (f64, f64) {
    loop {
        let x = 2.0 * uniform() - 1.0;
        let y = 2.0 * uniform() - 1.0;
        let r2 = x * x + y * y;
        if r2 <= 1.0 && r2 > 1e-12 {
            let inv = 1.0 / r2;
            return ((x * x - y * y) * inv, 2.0 * x * y * inv);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// Angles fall evenly in 16 sectors and radii² evenly in 8 rings
    /// (χ² with 15 and 7 dof, 99.9 % limits), and circle points are unit.
    #[test]
    fn disk_and_circle_points_are_uniform() {
        let mut rng = Lcg(3);
        let n = 160_000;
        let (mut sectors, mut rings, mut circle) = ([0u32; 16], [0u32; 8], [0u32; 16]);
        let sector = |x: f64, y: f64| (((y.atan2(x) + std::f64::consts::PI) / std::f64::consts::TAU * 16.0) as usize).min(15);
        for _ in 0..n {
            let (x, y) = unit_disk(|| rng.next());
            sectors[sector(x, y)] += 1;
            rings[((x * x + y * y) * 8.0).min(7.0) as usize] += 1;
            let (c, s) = unit_circle(|| rng.next());
            assert!((c * c + s * s - 1.0).abs() < 1e-14, "{c} {s}");
            circle[sector(c, s)] += 1;
        }
        let chi2 = |counts: &[u32]| {
            let e = n as f64 / counts.len() as f64;
            counts.iter().map(|&c| (c as f64 - e).powi(2) / e).sum::<f64>()
        };
        assert!(chi2(&sectors) < 37.7, "sectors χ² {}", chi2(&sectors));
        assert!(chi2(&circle) < 37.7, "circle χ² {}", chi2(&circle));
        assert!(chi2(&rings) < 24.3, "rings χ² {}", chi2(&rings));
    }
}
