//! Sums whose result does not depend on the order of the additions, so that
//! a render split into shards (processes, MPI ranks, batch jobs) and merged
//! gives the same bits as one process.
//!
//! Floating-point addition is not associative: (a + b) + c and a + (b + c)
//! differ in the last bits, so summing shard cubes would not reproduce a
//! single run. Here every value is turned into an integer count of a fixed
//! unit once, deterministically (the conversion depends on the value alone),
//! and integers add associatively (two's-complement wrapping included: only
//! the final total must be in range). Two widths:
//!
//! * [`CubeSum`], an `i128` count of `2⁻⁷² ×` the photon weight, for the image
//!   cube (one per cell, updated per detection): resolution 2·10⁻²² photon
//!   weights, range ±3.6·10¹⁶ photon weights per cell;
//! * [`WideSum`], a 256-bit count of `2⁻¹²⁸ ×` a reference value, for the
//!   tallies, their sums of squares and the energy budget (few cells, summed
//!   once per chunk): the conversion of a double is exact from 1.3·10⁻²³
//!   to 1.7·10³⁸ reference values and rounded to 2.9·10⁻³⁹ below, which
//!   covers the squares of history scores.

/// Fractional bits of a [`CubeSum`].
const CUBE_FRACTION_BITS: i32 = 72;

/// Converts energies (J) to and from the cube's fixed-point unit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CubeScale {
    /// Units per joule.
    per_j: f64,
    /// Joules per unit.
    unit_j: f64,
}

impl CubeScale {
    /// The scale of a run whose photons each start with `photon_weight_j`.
    pub fn new(photon_weight_j: f64) -> Self {
        let w = if photon_weight_j.is_finite() && photon_weight_j > 0.0 { photon_weight_j } else { 1.0 };
        let unit_j = w * pow2(-CUBE_FRACTION_BITS);
        Self { per_j: 1.0 / unit_j, unit_j }
    }

    /// The nearest count of units to `x_j` (halves away from zero).
    #[inline]
    pub fn to_units(&self, x_j: f64) -> CubeSum {
        let x = x_j * self.per_j;
        // The common case fits an i64, whose conversion is one instruction.
        if x.abs() < 4.0e18 {
            (x + 0.5f64.copysign(x)) as i64 as i128
        } else {
            x.round() as i128
        }
    }

    #[inline]
    pub fn to_j(&self, units: CubeSum) -> f64 {
        units as f64 * self.unit_j
    }
}

/// 2^k exactly, for −1022 ≤ k ≤ 1023.
fn pow2(k: i32) -> f64 {
    f64::from_bits(((k + 1023) as u64) << 52)
}

/// A cube cell: a count of [`CubeScale`] units, added with `wrapping_add`.
pub type CubeSum = i128;

/// A 256-bit two's-complement fixed-point number with 128 fractional bits,
/// in units of a reference value chosen by the caller (the photon weight for
/// energies, its square for sums of squares).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct WideSum {
    /// Low 128 bits.
    pub lo: u128,
    /// High 128 bits (sign included).
    pub hi: u128,
}

impl WideSum {
    pub const ZERO: WideSum = WideSum { lo: 0, hi: 0 };

    /// `x / reference` as a fixed-point number: exact when the quotient is
    /// between 2⁻⁷⁶ and 2¹²⁷ in magnitude (bits below 2⁻¹²⁸ are rounded off;
    /// larger magnitudes and non-finite values saturate).
    pub fn from_f64(x: f64, reference: f64) -> Self {
        let q = if reference != 0.0 { x / reference } else { x };
        if q == 0.0 || q.is_nan() {
            return Self::ZERO;
        }
        let bits = q.abs().to_bits();
        let exponent = ((bits >> 52) & 0x7ff) as i32;
        let fraction = bits & ((1u64 << 52) - 1);
        // |q| = mantissa · 2^(power) with an integer mantissa of 53 bits.
        let (mantissa, power) =
            if exponent == 0 { (fraction, -1074) } else { (fraction | (1u64 << 52), exponent - 1075) };
        // Position of the mantissa's lowest bit in the 256-bit number.
        let shift = power + 128;
        let magnitude = if q.is_infinite() || shift + 53 > 255 {
            WideSum { lo: u128::MAX, hi: u128::MAX >> 1 }
        } else if shift >= 0 {
            WideSum::from_u64(mantissa).shl(shift as u32)
        } else if shift > -64 {
            // Round to nearest, halves away from zero.
            let s = (-shift) as u32;
            WideSum::from_u64((mantissa >> s) + ((mantissa >> (s - 1)) & 1))
        } else {
            Self::ZERO
        };
        if q < 0.0 { magnitude.neg() } else { magnitude }
    }

    /// The value times `reference`, as the double nearest to it (the top
    /// 64 significant bits rounded once).
    pub fn to_f64(self, reference: f64) -> f64 {
        let negative = (self.hi >> 127) == 1;
        let m = if negative { self.neg() } else { self };
        if m == Self::ZERO {
            return 0.0;
        }
        let top = if m.hi != 0 { 255 - m.hi.leading_zeros() as i32 } else { 127 - m.lo.leading_zeros() as i32 };
        // Keep the 64 bits from `top` down; what lies below is far beyond a double's precision.
        let drop = (top - 63).max(0);
        let head = m.shr(drop as u32).lo as u64;
        let value = head as f64 * pow2(drop - 128) * reference;
        if negative { -value } else { value }
    }

    pub fn add_f64(&mut self, x: f64, reference: f64) {
        *self = *self + WideSum::from_f64(x, reference);
    }

    fn from_u64(x: u64) -> WideSum {
        WideSum { lo: x as u128, hi: 0 }
    }

    fn neg(self) -> WideSum {
        WideSum { lo: !self.lo, hi: !self.hi } + WideSum::from_u64(1)
    }

    fn shl(self, s: u32) -> WideSum {
        match s {
            0 => self,
            1..=127 => WideSum { lo: self.lo << s, hi: (self.hi << s) | (self.lo >> (128 - s)) },
            128..=255 => WideSum { lo: 0, hi: self.lo << (s - 128) },
            _ => Self::ZERO,
        }
    }

    /// Logical shift right (used on magnitudes only).
    fn shr(self, s: u32) -> WideSum {
        match s {
            0 => self,
            1..=127 => WideSum { lo: (self.lo >> s) | (self.hi << (128 - s)), hi: self.hi >> s },
            128..=255 => WideSum { lo: self.hi >> (s - 128), hi: 0 },
            _ => Self::ZERO,
        }
    }

    /// Little-endian bytes, low half first (the partial-result file format).
    pub fn to_le_bytes(self) -> [u8; 32] {
        let mut b = [0u8; 32];
        b[..16].copy_from_slice(&self.lo.to_le_bytes());
        b[16..].copy_from_slice(&self.hi.to_le_bytes());
        b
    }

    pub fn from_le_bytes(b: [u8; 32]) -> WideSum {
        let (lo, hi) = b.split_at(16);
        WideSum { lo: u128::from_le_bytes(lo.try_into().expect("16 bytes")), hi: u128::from_le_bytes(hi.try_into().expect("16 bytes")) }
    }
}

/// Two's-complement addition, wrapping (associative, so only the final
/// total must be in range).
impl std::ops::Add for WideSum {
    type Output = WideSum;

    #[inline]
    fn add(self, o: WideSum) -> WideSum {
        let (lo, carry) = self.lo.overflowing_add(o.lo);
        WideSum { lo, hi: self.hi.wrapping_add(o.hi).wrapping_add(carry as u128) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic values over many decades, both signs.
    fn values(n: usize) -> Vec<f64> {
        let mut s = 0x2545_f491_4f6c_dd1du64;
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                let mantissa = (s >> 11) as f64 / (1u64 << 53) as f64;
                let decade = ((s >> 3) % 40) as i32 - 30;
                let sign = if s & 1 == 0 { 1.0 } else { -1.0 };
                sign * mantissa * 10f64.powi(decade)
            })
            .collect()
    }

    #[test]
    fn wide_sums_do_not_depend_on_the_grouping() {
        let v = values(10_000);
        let whole = v.iter().fold(WideSum::ZERO, |a, &x| a + WideSum::from_f64(x, 1e-3));
        for parts in [2, 3, 7, 64] {
            let size = v.len().div_ceil(parts);
            let sums: Vec<WideSum> =
                v.chunks(size).map(|c| c.iter().fold(WideSum::ZERO, |a, &x| a + WideSum::from_f64(x, 1e-3))).collect();
            // Merged back to front, to be sure the order does not matter either.
            let merged = sums.iter().rev().fold(WideSum::ZERO, |a, &s| a + s);
            assert_eq!(merged, whole, "{parts} parts");
        }
        // The float sum of the same values does depend on the grouping (which is why this exists).
        let forward: f64 = v.iter().sum();
        let backward: f64 = v.iter().rev().sum();
        assert_ne!(forward.to_bits(), backward.to_bits());
    }

    #[test]
    fn wide_conversion_is_exact_and_round_trips() {
        for &x in &[1.0, -1.0, 0.1, -3.5e-20, 7.25e20, 2.0f64.powi(-76), 2.0f64.powi(-128), 1.5e38] {
            assert_eq!(WideSum::from_f64(x, 1.0).to_f64(1.0), x, "{x:e}");
        }
        // Below 2⁻⁷⁶ the low bits go: within half a unit of 2⁻¹²⁸.
        for &x in &[-3.5e-30, 1e-38, f64::MIN_POSITIVE] {
            let back = WideSum::from_f64(x, 1.0).to_f64(1.0);
            assert!((back - x).abs() <= 2.0f64.powi(-129), "{x:e} came back as {back:e}");
        }
        // A sum that floats get wrong: 1e20 + 1 − 1e20 is exactly 1 here.
        let s = WideSum::from_f64(1e20, 1.0) + WideSum::from_f64(1.0, 1.0) + WideSum::from_f64(-1e20, 1.0);
        assert_eq!(s.to_f64(1.0), 1.0);
        // The reference scales in and out.
        assert_eq!(WideSum::from_f64(3e-12, 1e-12).to_f64(1e-12), 3e-12);
        assert_eq!(WideSum::from_f64(0.0, 1.0), WideSum::ZERO);
        assert_eq!(WideSum::from_le_bytes(WideSum::from_f64(-2.5, 1.0).to_le_bytes()).to_f64(1.0), -2.5);
    }

    #[test]
    fn wide_sums_of_many_values_are_those_of_exact_arithmetic() {
        // Sum of k·2⁻¹⁰ for k = 1 … 10⁵, exactly representable term by term.
        let mut s = WideSum::ZERO;
        for k in 1..=100_000u64 {
            s.add_f64(k as f64 / 1024.0, 1.0);
        }
        assert_eq!(s.to_f64(1.0), (100_000.0 * 100_001.0 / 2.0) / 1024.0);
    }

    #[test]
    fn cube_units_round_to_nearest_and_sum_in_any_order() {
        let scale = CubeScale::new(1e-12);
        let v: Vec<f64> = values(5000).iter().map(|x| x * 1e-14).collect();
        let forward = v.iter().fold(0i128, |a, &x| a.wrapping_add(scale.to_units(x)));
        let backward = v.iter().rev().fold(0i128, |a, &x| a.wrapping_add(scale.to_units(x)));
        assert_eq!(forward, backward);
        // Within a rounding error per term of the float sum.
        let float_sum: f64 = v.iter().sum();
        let magnitude: f64 = v.iter().map(|x| x.abs()).sum();
        assert!((scale.to_j(forward) - float_sum).abs() < 1e-14 * magnitude, "{} vs {float_sum}", scale.to_j(forward));
        assert_eq!(scale.to_units(1e-12), 1i128 << 72);
        assert_eq!(scale.to_units(-1e-12), -(1i128 << 72));
        // Large values take the slow path, same answer.
        assert!((scale.to_j(scale.to_units(1e-5)) / 1e-5 - 1.0).abs() < 1e-15);
    }
}
