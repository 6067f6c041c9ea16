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
//! * [`CubeSum`], an `i128` count of `2⁻ᶠ ×` the photon weight, for the image
//!   cube (one per cell, updated per detection). F = 118 − ⌈log₂ N⌉ for N
//!   photons leaves room for 256 times the energy of the whole run in one
//!   cell: F = 98 at 10⁶ photons (resolution 3·10⁻³⁰ photon weights), 88 at
//!   10⁹, 68 at 10¹⁵ (3·10⁻²¹);
//! * [`WideSum`], a 384-bit count of `2⁻¹⁹² ×` a reference value, for the
//!   tallies, their sums of squares and the energy budget (few cells, summed
//!   once per chunk): a double converts exactly from 2⁻¹⁴⁰ (7·10⁻⁴³) to
//!   2¹⁹⁰ reference values and is rounded to 2⁻¹⁹² (1.6·10⁻⁵⁸) below, which
//!   covers the squares of any history score a run can resolve.

/// Room, in bits, above the energy of the whole run in one cube cell.
const CUBE_HEADROOM_BITS: i32 = 9;

/// Converts energies (J) to and from the cube's fixed-point unit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CubeScale {
    /// Units per joule.
    per_j: f64,
    /// Joules per unit.
    unit_j: f64,
}

impl CubeScale {
    /// The scale of a run of `photons` photons that each start with
    /// `photon_weight_j` (every part of a run has the same).
    pub fn new(photon_weight_j: f64, photons: u64) -> Self {
        let w = if photon_weight_j.is_finite() && photon_weight_j > 0.0 { photon_weight_j } else { 1.0 };
        let photon_bits = 64 - photons.max(1).saturating_sub(1).leading_zeros() as i32;
        let fraction_bits = 127 - CUBE_HEADROOM_BITS - photon_bits;
        let unit_j = w * pow2(-fraction_bits);
        Self { per_j: 1.0 / unit_j, unit_j }
    }

    /// The nearest count of units to `x_j` (halves away from zero).
    #[inline]
    pub fn to_units(&self, x_j: f64) -> CubeSum {
        let x = x_j * self.per_j;
        // Below 2⁵² adding a half is exact, and the i64 conversion is one
        // instruction.
        if x.abs() < 4_503_599_627_370_496.0 {
            (x + 0.5f64.copysign(x)) as i64 as i128
        } else {
            x.round() as i128
        }
    }

    #[inline]
    pub fn to_j(&self, units: CubeSum) -> f64 {
        i128_to_f64(units) * self.unit_j
    }
}

/// `x as f64` (round to nearest, ties to even) through the one-instruction
/// i64 conversion instead of the i128 library call, which dominated the
/// conversion of a cube: the magnitude is cut to 63 bits with a sticky
/// bit standing for the bits dropped, which rounds the same way.
#[inline]
pub fn i128_to_f64(x: i128) -> f64 {
    let narrow = x as i64;
    if narrow as i128 == x {
        return narrow as f64;
    }
    let m = x.unsigned_abs();
    let shift = 65 - m.leading_zeros() as i32;
    let dropped = m & ((1u128 << shift) - 1);
    let v = (m >> shift) as u64 | (dropped != 0) as u64;
    let f = v as i64 as f64 * pow2(shift);
    if x < 0 { -f } else { f }
}

/// 2^k exactly, for −1022 ≤ k ≤ 1023.
fn pow2(k: i32) -> f64 {
    f64::from_bits(((k + 1023) as u64) << 52)
}

/// A cube cell: a count of [`CubeScale`] units, added with `wrapping_add`.
pub type CubeSum = i128;

/// 64-bit limbs of a [`WideSum`].
const LIMBS: usize = 6;
/// Fractional bits of a [`WideSum`].
const FRACTION_BITS: i32 = 192;
/// Bytes of a [`WideSum`] in a file or message.
pub const WIDE_BYTES: usize = LIMBS * 8;

/// A 384-bit two's-complement fixed-point number with 192 fractional bits,
/// in units of a reference value chosen by the caller (the photon weight for
/// energies, its square for sums of squares). Limbs are little-endian.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct WideSum {
    limbs: [u64; LIMBS],
}

impl WideSum {
    pub const ZERO: WideSum = WideSum { limbs: [0; LIMBS] };
    const MAX: WideSum = WideSum { limbs: [u64::MAX, u64::MAX, u64::MAX, u64::MAX, u64::MAX, u64::MAX >> 1] };

    /// `x / reference` as a fixed-point number: exact when the quotient is
    /// between 2⁻¹⁴⁰ and 2¹⁹⁰ in magnitude (bits below 2⁻¹⁹² are rounded
    /// off, halves away from zero; larger magnitudes and non-finite values
    /// saturate, NaN is zero).
    pub fn from_f64(x: f64, reference: f64) -> Self {
        let q = if reference != 0.0 { x / reference } else { x };
        if q == 0.0 || q.is_nan() {
            return Self::ZERO;
        }
        let bits = q.abs().to_bits();
        let exponent = ((bits >> 52) & 0x7ff) as i32;
        let fraction = bits & ((1u64 << 52) - 1);
        // |q| = mantissa · 2^power with an integer mantissa of 53 bits.
        let (mantissa, power) =
            if exponent == 0 { (fraction, -1074) } else { (fraction | (1u64 << 52), exponent - 1075) };
        // Position of the mantissa's lowest bit in the 384-bit number.
        let shift = power + FRACTION_BITS;
        let magnitude = if q.is_infinite() || shift + 53 > 383 {
            Self::MAX
        } else if shift >= 0 {
            Self::shifted(mantissa, shift as u32)
        } else if shift > -64 {
            let s = (-shift) as u32;
            Self::shifted((mantissa >> s) + ((mantissa >> (s - 1)) & 1), 0)
        } else {
            Self::ZERO
        };
        if q < 0.0 { magnitude.neg() } else { magnitude }
    }

    /// The value times `reference`: the top 64 significant bits rounded to
    /// a double (within one rounding of the nearest double).
    pub fn to_f64(self, reference: f64) -> f64 {
        let negative = (self.limbs[LIMBS - 1] >> 63) == 1;
        let m = if negative { self.neg() } else { self };
        let Some(top_limb) = (0..LIMBS).rev().find(|&i| m.limbs[i] != 0) else { return 0.0 };
        let top = top_limb as i32 * 64 + 63 - m.limbs[top_limb].leading_zeros() as i32;
        // The 64 bits from `top` down; what lies below is beyond a double's precision.
        let low = (top - 63).max(0);
        let head = m.bits_from(low as u32);
        let value = head as f64 * pow2(low - FRACTION_BITS) * reference;
        if negative { -value } else { value }
    }

    pub fn add_f64(&mut self, x: f64, reference: f64) {
        *self = *self + WideSum::from_f64(x, reference);
    }

    /// `m · 2^shift` (`shift + 64 ≤ 384`).
    fn shifted(m: u64, shift: u32) -> WideSum {
        let mut w = Self::ZERO;
        let (limb, bit) = ((shift / 64) as usize, shift % 64);
        w.limbs[limb] = m << bit;
        if bit > 0 && limb + 1 < LIMBS {
            w.limbs[limb + 1] = m >> (64 - bit);
        }
        w
    }

    /// The 64 bits from bit `low` up (of a magnitude).
    fn bits_from(&self, low: u32) -> u64 {
        let (limb, bit) = ((low / 64) as usize, low % 64);
        let lower = self.limbs[limb] >> bit;
        let upper = if bit > 0 && limb + 1 < LIMBS { self.limbs[limb + 1] << (64 - bit) } else { 0 };
        lower | upper
    }

    fn neg(self) -> WideSum {
        let mut inverted = self;
        for l in inverted.limbs.iter_mut() {
            *l = !*l;
        }
        inverted + WideSum::shifted(1, 0)
    }

    /// Little-endian bytes (the partial-result file format).
    pub fn to_le_bytes(self) -> [u8; WIDE_BYTES] {
        let mut b = [0u8; WIDE_BYTES];
        for (chunk, l) in b.chunks_exact_mut(8).zip(self.limbs) {
            chunk.copy_from_slice(&l.to_le_bytes());
        }
        b
    }

    pub fn from_le_bytes(b: [u8; WIDE_BYTES]) -> WideSum {
        let mut w = Self::ZERO;
        for (l, chunk) in w.limbs.iter_mut().zip(b.chunks_exact(8)) {
            *l = u64::from_le_bytes(chunk.try_into().expect("8 bytes"));
        }
        w
    }
}

/// Two's-complement addition, wrapping (associative, so only the final
/// total must be in range).
impl std::ops::Add for WideSum {
    type Output = WideSum;

    #[inline]
    fn add(self, o: WideSum) -> WideSum {
        let mut out = Self::ZERO;
        let mut carry = false;
        for i in 0..LIMBS {
            let (a, c1) = self.limbs[i].overflowing_add(o.limbs[i]);
            let (b, c2) = a.overflowing_add(carry as u64);
            out.limbs[i] = b;
            carry = c1 || c2;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_fast_i128_conversion_rounds_as_the_library_does() {
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let mut edge = vec![0i128, 1, -1, i128::MAX, i128::MIN, i128::MIN + 1, 1 << 63, -(1 << 63), (1 << 63) - 1, -(1 << 63) - 1];
        // Ties at every width: 2^53 + 1 shifted, with and without sticky bits.
        for k in 0..74 {
            edge.extend([((1i128 << 53) + 1) << k, (((1i128 << 53) + 1) << k) + 1, (((1i128 << 53) + 3) << k) - 1, -(((1i128 << 53) + 1) << k)]);
        }
        for &x in &edge {
            assert_eq!(super::i128_to_f64(x).to_bits(), (x as f64).to_bits(), "{x}");
        }
        for _ in 0..200_000 {
            let x = ((next() as u128) << 64 | next() as u128) as i128 >> (next() % 127);
            assert_eq!(super::i128_to_f64(x).to_bits(), (x as f64).to_bits(), "{x}");
        }
    }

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
        for &x in &[1.0, -1.0, 0.1, -3.5e-20, 7.25e20, -3.5e-30, 1e-38, 2.0f64.powi(-140), 2.0f64.powi(-192), 1.5e57] {
            assert_eq!(WideSum::from_f64(x, 1.0).to_f64(1.0), x, "{x:e}");
        }
        // Below 2⁻¹⁴⁰ the low bits go: within half a unit of 2⁻¹⁹².
        for &x in &[-3.5e-50, 1e-57, f64::MIN_POSITIVE] {
            let back = WideSum::from_f64(x, 1.0).to_f64(1.0);
            assert!((back - x).abs() <= 2.0f64.powi(-193), "{x:e} came back as {back:e}");
        }
        // Beyond 2¹⁹¹ it saturates instead of wrapping.
        assert!(WideSum::from_f64(1e60, 1.0).to_f64(1.0) > 3e57);
        assert!(WideSum::from_f64(f64::NEG_INFINITY, 1.0).to_f64(1.0) < -3e57);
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
        let scale = CubeScale::new(1e-12, 1 << 26);
        let v: Vec<f64> = values(5000).iter().map(|x| x * 1e-14).collect();
        let forward = v.iter().fold(0i128, |a, &x| a.wrapping_add(scale.to_units(x)));
        let backward = v.iter().rev().fold(0i128, |a, &x| a.wrapping_add(scale.to_units(x)));
        assert_eq!(forward, backward);
        // Within a rounding error per term of the float sum.
        let float_sum: f64 = v.iter().sum();
        let magnitude: f64 = v.iter().map(|x| x.abs()).sum();
        assert!((scale.to_j(forward) - float_sum).abs() < 1e-14 * magnitude, "{} vs {float_sum}", scale.to_j(forward));
        // 2²⁶ photons: 118 − 26 = 92 fractional bits.
        assert_eq!(scale.to_units(1e-12), 1i128 << 92);
        assert_eq!(scale.to_units(-1e-12), -(1i128 << 92));
        assert_eq!(CubeScale::new(1e-12, (1 << 26) + 1).to_units(1e-12), 1i128 << 91);
        // 256 times the whole run's energy still fits a cell, at any photon count.
        for photons in [1u64, 3, 4096, 1_000_000, 1_000_000_000_000_000] {
            let s = CubeScale::new(1e-12, photons);
            let most = s.to_units(256.0 * photons as f64 * 1e-12);
            assert!(most > 0 && most < i128::MAX, "{photons}: {most}");
        }
        // Large values take the slow path, same answer.
        assert!((scale.to_j(scale.to_units(1e-5)) / 1e-5 - 1.0).abs() < 1e-15);
    }
}
