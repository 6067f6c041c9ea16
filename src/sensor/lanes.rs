//! Four-lane f64 / u64 arithmetic for the detector noise: one trait,
//! [`Lanes`], with an AVX2 backend ([`Avx2`], `std::arch` intrinsics) and a
//! portable one ([`Portable`], plain arrays) that give bit-identical results.
//!
//! Only operations that IEEE 754 defines exactly are offered (+ − × ÷, √,
//! ⌊·⌋, comparisons, bit operations, table loads); there is no fused
//! multiply-add and no approximate reciprocal, so a frame does not depend
//! on which backend rendered it. `ln` is built from these operations
//! (musl's `log`, error < 1 ulp), for the same reason.

#![allow(clippy::neg_cmp_op_on_partial_ord)] // `!(x > 0.0)` is meant: it is true for NaN.

/// Lanes per vector.
pub(super) const LANES: usize = 4;

/// Four f64 and four u64 lanes. Lane masks are true/false per lane.
pub(super) trait Lanes: Copy {
    type F: Copy;
    type U: Copy;
    type M: Copy;

    fn splat(self, x: f64) -> Self::F;
    fn load(self, x: &[f64; LANES]) -> Self::F;
    fn store(self, v: Self::F, out: &mut [f64; LANES]);
    fn add(self, a: Self::F, b: Self::F) -> Self::F;
    fn sub(self, a: Self::F, b: Self::F) -> Self::F;
    fn mul(self, a: Self::F, b: Self::F) -> Self::F;
    fn div(self, a: Self::F, b: Self::F) -> Self::F;
    fn sqrt(self, a: Self::F) -> Self::F;
    /// ⌊a⌋, exact; −0 stays −0.
    fn floor(self, a: Self::F) -> Self::F;
    fn abs(self, a: Self::F) -> Self::F;
    /// `a < b` (false when either is NaN).
    fn lt(self, a: Self::F, b: Self::F) -> Self::M;
    /// `a <= b` (false when either is NaN).
    fn le(self, a: Self::F, b: Self::F) -> Self::M;
    fn and(self, a: Self::M, b: Self::M) -> Self::M;
    fn or(self, a: Self::M, b: Self::M) -> Self::M;
    /// `a && !b`.
    fn and_not(self, a: Self::M, b: Self::M) -> Self::M;
    /// Bit l set when lane l is true.
    fn bits(self, m: Self::M) -> u32;
    /// `m ? a : b` per lane.
    fn select(self, m: Self::M, a: Self::F, b: Self::F) -> Self::F;

    fn u_splat(self, x: u64) -> Self::U;
    fn u_store(self, v: Self::U, out: &mut [u64; LANES]);
    fn u_add(self, a: Self::U, b: Self::U) -> Self::U;
    fn u_xor(self, a: Self::U, b: Self::U) -> Self::U;
    fn u_or(self, a: Self::U, b: Self::U) -> Self::U;
    fn u_and(self, a: Self::U, b: Self::U) -> Self::U;
    fn u_shl<const K: i32>(self, a: Self::U) -> Self::U;
    fn u_shr<const K: i32>(self, a: Self::U) -> Self::U;
    fn bits_of_f(self, a: Self::F) -> Self::U;
    fn f_of_bits(self, a: Self::U) -> Self::F;

    /// `table[i]` for whole-number lanes `idx` (as f64); panics when a lane is
    /// not inside the table.
    fn gather(self, table: &[f64], idx: Self::F) -> Self::F;
    /// `table[i]` as [`Lanes::gather`], for a u64 table.
    fn gather_u(self, table: &[u64], idx: Self::F) -> Self::U;
    /// `table[(bits & 127) + OFFSET]` per lane, `OFFSET` 0 or 1: in bounds by
    /// construction (the ziggurat's layer tables).
    fn gather_7bit<const OFFSET: u64>(self, table: &[f64; 129], bits: Self::U) -> Self::F;

    /// `a < 2⁵²` as a whole f64 (exact).
    #[inline(always)]
    fn small_to_f(self, a: Self::U) -> Self::F {
        let two52 = self.splat(TWO_52);
        self.sub(self.f_of_bits(self.u_or(a, self.u_splat(TWO_52.to_bits()))), two52)
    }

    /// Uniform on [0, 1) from bits 12…63: `k · 2⁻⁵²`.
    #[inline(always)]
    fn unit(self, bits: Self::U) -> Self::F {
        let one = self.u_splat(1f64.to_bits());
        self.sub(self.f_of_bits(self.u_or(self.u_shr::<12>(bits), one)), self.splat(1.0))
    }

    /// Uniform on (0, 1) from bits 12…63: `(k + ½) · 2⁻⁵²` (never 0, safe for ln).
    #[inline(always)]
    fn unit_open(self, bits: Self::U) -> Self::F {
        let one = self.u_splat(1f64.to_bits());
        self.sub(self.f_of_bits(self.u_or(self.u_shr::<12>(bits), one)), self.splat(1.0 - HALF_ULP_1))
    }
}

const TWO_52: f64 = 4_503_599_627_370_496.0;
/// 2⁻⁵³: half the spacing of the uniforms.
pub(super) const HALF_ULP_1: f64 = 1.0 / 9_007_199_254_740_992.0;

/// Scalar twins of [`Lanes::unit`] and [`Lanes::unit_open`].
#[inline(always)]
pub(super) fn unit(bits: u64) -> f64 {
    f64::from_bits((bits >> 12) | 1f64.to_bits()) - 1.0
}

#[inline(always)]
pub(super) fn unit_open(bits: u64) -> f64 {
    f64::from_bits((bits >> 12) | 1f64.to_bits()) - (1.0 - HALF_ULP_1)
}

/// ⌊x⌋ without a libm call (baseline x86-64 has no rounding instruction),
/// equal to `roundpd` rounding down for every input (−0 stays −0, NaN and
/// values beyond 2⁵² pass through).
#[inline(always)]
pub(super) fn floor(x: f64) -> f64 {
    if !(x.abs() < TWO_52) {
        return x;
    }
    let t = x as i64 as f64;
    if t > x {
        t - 1.0
    } else if t == x {
        x
    } else {
        t
    }
}

/// Natural logarithm of a positive, finite, normal `x` in lanes (musl /
/// FreeBSD `log`, Sun Microsystems 1993: reduction to [√2/2, √2), then
/// `ln(1+f) = f − f²/2 + s(f²/2 + R(s²))` with `s = f/(2+f)`; error < 1 ulp).
#[inline(always)]
pub(super) fn ln<V: Lanes>(v: V, x: V::F) -> V::F {
    // musl's constants, bit for bit.
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    const LG1: f64 = f64::from_bits(0x3fe5_5555_5555_5593);
    const LG2: f64 = f64::from_bits(0x3fd9_9999_9997_fa04);
    const LG3: f64 = f64::from_bits(0x3fd2_4924_9422_9359);
    const LG4: f64 = f64::from_bits(0x3fcc_71c5_1d8e_78af);
    const LG5: f64 = f64::from_bits(0x3fc7_4664_96cb_03de);
    const LG6: f64 = f64::from_bits(0x3fc3_9a09_d078_c69f);
    const LG7: f64 = f64::from_bits(0x3fc2_f112_df3e_5244);
    // High word + (0x3ff00000 − 0x3fe6a09e): the exponent of x/√2, rounded.
    let ix = v.u_add(v.bits_of_f(x), v.u_splat((0x3ff0_0000u64 - 0x3fe6_a09e) << 32));
    let k = v.sub(v.small_to_f(v.u_shr::<52>(ix)), v.splat(1023.0));
    let m = v.f_of_bits(v.u_add(v.u_and(ix, v.u_splat(0x000f_ffff_ffff_ffff)), v.u_splat(0x3fe6_a09eu64 << 32)));
    let f = v.sub(m, v.splat(1.0));
    let hfsq = v.mul(v.mul(v.splat(0.5), f), f);
    let s = v.div(f, v.add(v.splat(2.0), f));
    let z = v.mul(s, s);
    let w = v.mul(z, z);
    let t1 = v.mul(w, v.add(v.splat(LG2), v.mul(w, v.add(v.splat(LG4), v.mul(w, v.splat(LG6))))));
    let t2 = v.mul(z, v.add(v.splat(LG1), v.mul(w, v.add(v.splat(LG3), v.mul(w, v.add(v.splat(LG5), v.mul(w, v.splat(LG7))))))));
    let r = v.add(t2, t1);
    let a = v.add(v.mul(s, v.add(hfsq, r)), v.mul(k, v.splat(LN2_LO)));
    v.add(v.add(v.sub(a, hfsq), f), v.mul(k, v.splat(LN2_HI)))
}

/// The portable backend: plain arrays, any CPU.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct Portable;

type Fa = [f64; LANES];
type Ua = [u64; LANES];
type Ma = [bool; LANES];

#[inline(always)]
fn map2(a: Fa, b: Fa, f: impl Fn(f64, f64) -> f64) -> Fa {
    [f(a[0], b[0]), f(a[1], b[1]), f(a[2], b[2]), f(a[3], b[3])]
}

#[inline(always)]
fn map_u2(a: Ua, b: Ua, f: impl Fn(u64, u64) -> u64) -> Ua {
    [f(a[0], b[0]), f(a[1], b[1]), f(a[2], b[2]), f(a[3], b[3])]
}

#[inline(always)]
fn whole_index(x: f64, len: usize) -> usize {
    assert!(x >= 0.0 && x < len as f64, "lane index {x} outside a table of {len}");
    x as usize
}

impl Lanes for Portable {
    type F = Fa;
    type U = Ua;
    type M = Ma;

    #[inline(always)]
    fn splat(self, x: f64) -> Fa {
        [x; LANES]
    }
    #[inline(always)]
    fn load(self, x: &Fa) -> Fa {
        *x
    }
    #[inline(always)]
    fn store(self, v: Fa, out: &mut Fa) {
        *out = v;
    }
    #[inline(always)]
    fn add(self, a: Fa, b: Fa) -> Fa {
        map2(a, b, |x, y| x + y)
    }
    #[inline(always)]
    fn sub(self, a: Fa, b: Fa) -> Fa {
        map2(a, b, |x, y| x - y)
    }
    #[inline(always)]
    fn mul(self, a: Fa, b: Fa) -> Fa {
        map2(a, b, |x, y| x * y)
    }
    #[inline(always)]
    fn div(self, a: Fa, b: Fa) -> Fa {
        map2(a, b, |x, y| x / y)
    }
    #[inline(always)]
    fn sqrt(self, a: Fa) -> Fa {
        a.map(f64::sqrt)
    }
    #[inline(always)]
    fn floor(self, a: Fa) -> Fa {
        a.map(floor)
    }
    #[inline(always)]
    fn abs(self, a: Fa) -> Fa {
        a.map(f64::abs)
    }
    #[inline(always)]
    fn lt(self, a: Fa, b: Fa) -> Ma {
        [a[0] < b[0], a[1] < b[1], a[2] < b[2], a[3] < b[3]]
    }
    #[inline(always)]
    fn le(self, a: Fa, b: Fa) -> Ma {
        [a[0] <= b[0], a[1] <= b[1], a[2] <= b[2], a[3] <= b[3]]
    }
    #[inline(always)]
    fn and(self, a: Ma, b: Ma) -> Ma {
        [a[0] && b[0], a[1] && b[1], a[2] && b[2], a[3] && b[3]]
    }
    #[inline(always)]
    fn or(self, a: Ma, b: Ma) -> Ma {
        [a[0] || b[0], a[1] || b[1], a[2] || b[2], a[3] || b[3]]
    }
    #[inline(always)]
    fn and_not(self, a: Ma, b: Ma) -> Ma {
        [a[0] && !b[0], a[1] && !b[1], a[2] && !b[2], a[3] && !b[3]]
    }
    #[inline(always)]
    fn bits(self, m: Ma) -> u32 {
        m.iter().enumerate().fold(0, |acc, (l, &b)| acc | (u32::from(b) << l))
    }
    #[inline(always)]
    fn select(self, m: Ma, a: Fa, b: Fa) -> Fa {
        [
            if m[0] { a[0] } else { b[0] },
            if m[1] { a[1] } else { b[1] },
            if m[2] { a[2] } else { b[2] },
            if m[3] { a[3] } else { b[3] },
        ]
    }
    #[inline(always)]
    fn u_splat(self, x: u64) -> Ua {
        [x; LANES]
    }
    #[inline(always)]
    fn u_store(self, v: Ua, out: &mut Ua) {
        *out = v;
    }
    #[inline(always)]
    fn u_add(self, a: Ua, b: Ua) -> Ua {
        map_u2(a, b, u64::wrapping_add)
    }
    #[inline(always)]
    fn u_xor(self, a: Ua, b: Ua) -> Ua {
        map_u2(a, b, |x, y| x ^ y)
    }
    #[inline(always)]
    fn u_or(self, a: Ua, b: Ua) -> Ua {
        map_u2(a, b, |x, y| x | y)
    }
    #[inline(always)]
    fn u_and(self, a: Ua, b: Ua) -> Ua {
        map_u2(a, b, |x, y| x & y)
    }
    #[inline(always)]
    fn u_shl<const K: i32>(self, a: Ua) -> Ua {
        a.map(|x| x << K)
    }
    #[inline(always)]
    fn u_shr<const K: i32>(self, a: Ua) -> Ua {
        a.map(|x| x >> K)
    }
    #[inline(always)]
    fn bits_of_f(self, a: Fa) -> Ua {
        a.map(f64::to_bits)
    }
    #[inline(always)]
    fn f_of_bits(self, a: Ua) -> Fa {
        a.map(f64::from_bits)
    }
    #[inline(always)]
    fn gather(self, table: &[f64], idx: Fa) -> Fa {
        idx.map(|i| table[whole_index(i, table.len())])
    }
    #[inline(always)]
    fn gather_u(self, table: &[u64], idx: Fa) -> Ua {
        idx.map(|i| table[whole_index(i, table.len())])
    }
    #[inline(always)]
    fn gather_7bit<const OFFSET: u64>(self, table: &[f64; 129], bits: Ua) -> Fa {
        const { assert!(OFFSET <= 1) };
        bits.map(|b| table[((b & 127) + OFFSET) as usize])
    }
}

#[cfg(target_arch = "x86_64")]
pub(super) use avx2::Avx2;

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{Lanes, LANES, TWO_52};
    use std::arch::x86_64::*;

    /// The AVX2 backend. Only [`Avx2::detect`] makes one, so holding an
    /// `Avx2` proves that the CPU has AVX2: that is what makes its safe
    /// methods sound. Call them from a `#[target_feature(enable = "avx2")]`
    /// function so that they inline into vector code.
    #[derive(Clone, Copy, Debug)]
    pub(in crate::sensor) struct Avx2(());

    impl Avx2 {
        pub(in crate::sensor) fn detect() -> Option<Avx2> {
            std::arch::is_x86_feature_detected!("avx2").then_some(Avx2(()))
        }
    }

    /// Checks that whole-number lanes lie in `0..len` and returns them as i64 lanes.
    #[inline(always)]
    fn checked_index(idx: __m256d, len: usize) -> __m256i {
        // SAFETY (all blocks in this module): an `Avx2` exists only when the
        // CPU supports AVX2 (see `Avx2::detect`); loads and stores are on
        // arrays of exactly four lanes, gathers on checked indices.
        unsafe {
            let inside = _mm256_and_pd(
                _mm256_cmp_pd::<_CMP_GE_OQ>(idx, _mm256_setzero_pd()),
                _mm256_cmp_pd::<_CMP_LT_OQ>(idx, _mm256_set1_pd(len as f64)),
            );
            assert!(_mm256_movemask_pd(inside) == 0xf, "lane index outside a table of {len}");
            let two52 = _mm256_set1_pd(TWO_52);
            _mm256_xor_si256(_mm256_castpd_si256(_mm256_add_pd(idx, two52)), _mm256_castpd_si256(two52))
        }
    }

    impl Lanes for Avx2 {
        type F = __m256d;
        type U = __m256i;
        type M = __m256d;

        #[inline(always)]
        fn splat(self, x: f64) -> __m256d {
            unsafe { _mm256_set1_pd(x) }
        }
        #[inline(always)]
        fn load(self, x: &[f64; LANES]) -> __m256d {
            unsafe { _mm256_loadu_pd(x.as_ptr()) }
        }
        #[inline(always)]
        fn store(self, v: __m256d, out: &mut [f64; LANES]) {
            unsafe { _mm256_storeu_pd(out.as_mut_ptr(), v) }
        }
        #[inline(always)]
        fn add(self, a: __m256d, b: __m256d) -> __m256d {
            unsafe { _mm256_add_pd(a, b) }
        }
        #[inline(always)]
        fn sub(self, a: __m256d, b: __m256d) -> __m256d {
            unsafe { _mm256_sub_pd(a, b) }
        }
        #[inline(always)]
        fn mul(self, a: __m256d, b: __m256d) -> __m256d {
            unsafe { _mm256_mul_pd(a, b) }
        }
        #[inline(always)]
        fn div(self, a: __m256d, b: __m256d) -> __m256d {
            unsafe { _mm256_div_pd(a, b) }
        }
        #[inline(always)]
        fn sqrt(self, a: __m256d) -> __m256d {
            unsafe { _mm256_sqrt_pd(a) }
        }
        #[inline(always)]
        fn floor(self, a: __m256d) -> __m256d {
            unsafe { _mm256_floor_pd(a) }
        }
        #[inline(always)]
        fn abs(self, a: __m256d) -> __m256d {
            unsafe { _mm256_andnot_pd(_mm256_set1_pd(-0.0), a) }
        }
        #[inline(always)]
        fn lt(self, a: __m256d, b: __m256d) -> __m256d {
            unsafe { _mm256_cmp_pd::<_CMP_LT_OQ>(a, b) }
        }
        #[inline(always)]
        fn le(self, a: __m256d, b: __m256d) -> __m256d {
            unsafe { _mm256_cmp_pd::<_CMP_LE_OQ>(a, b) }
        }
        #[inline(always)]
        fn and(self, a: __m256d, b: __m256d) -> __m256d {
            unsafe { _mm256_and_pd(a, b) }
        }
        #[inline(always)]
        fn or(self, a: __m256d, b: __m256d) -> __m256d {
            unsafe { _mm256_or_pd(a, b) }
        }
        #[inline(always)]
        fn and_not(self, a: __m256d, b: __m256d) -> __m256d {
            unsafe { _mm256_andnot_pd(b, a) }
        }
        #[inline(always)]
        fn bits(self, m: __m256d) -> u32 {
            unsafe { _mm256_movemask_pd(m) as u32 }
        }
        #[inline(always)]
        fn select(self, m: __m256d, a: __m256d, b: __m256d) -> __m256d {
            unsafe { _mm256_blendv_pd(b, a, m) }
        }
        #[inline(always)]
        fn u_splat(self, x: u64) -> __m256i {
            unsafe { _mm256_set1_epi64x(x as i64) }
        }
        #[inline(always)]
        fn u_store(self, v: __m256i, out: &mut [u64; LANES]) {
            unsafe { _mm256_storeu_si256(out.as_mut_ptr().cast(), v) }
        }
        #[inline(always)]
        fn u_add(self, a: __m256i, b: __m256i) -> __m256i {
            unsafe { _mm256_add_epi64(a, b) }
        }
        #[inline(always)]
        fn u_xor(self, a: __m256i, b: __m256i) -> __m256i {
            unsafe { _mm256_xor_si256(a, b) }
        }
        #[inline(always)]
        fn u_or(self, a: __m256i, b: __m256i) -> __m256i {
            unsafe { _mm256_or_si256(a, b) }
        }
        #[inline(always)]
        fn u_and(self, a: __m256i, b: __m256i) -> __m256i {
            unsafe { _mm256_and_si256(a, b) }
        }
        #[inline(always)]
        fn u_shl<const K: i32>(self, a: __m256i) -> __m256i {
            unsafe { _mm256_slli_epi64::<K>(a) }
        }
        #[inline(always)]
        fn u_shr<const K: i32>(self, a: __m256i) -> __m256i {
            unsafe { _mm256_srli_epi64::<K>(a) }
        }
        #[inline(always)]
        fn bits_of_f(self, a: __m256d) -> __m256i {
            unsafe { _mm256_castpd_si256(a) }
        }
        #[inline(always)]
        fn f_of_bits(self, a: __m256i) -> __m256d {
            unsafe { _mm256_castsi256_pd(a) }
        }
        #[inline(always)]
        fn gather(self, table: &[f64], idx: __m256d) -> __m256d {
            let i = checked_index(idx, table.len());
            unsafe { _mm256_i64gather_pd::<8>(table.as_ptr(), i) }
        }
        #[inline(always)]
        fn gather_u(self, table: &[u64], idx: __m256d) -> __m256i {
            let i = checked_index(idx, table.len());
            unsafe { _mm256_i64gather_epi64::<8>(table.as_ptr().cast(), i) }
        }
        #[inline(always)]
        fn gather_7bit<const OFFSET: u64>(self, table: &[f64; 129], bits: __m256i) -> __m256d {
            const { assert!(OFFSET <= 1) };
            // Indices (bits & 127) + OFFSET ≤ 128 < 129.
            unsafe {
                let i = _mm256_add_epi64(_mm256_and_si256(bits, _mm256_set1_epi64x(127)), _mm256_set1_epi64x(OFFSET as i64));
                _mm256_i64gather_pd::<8>(table.as_ptr(), i)
            }
        }
    }
}

/// xoshiro256++ (Blackman & Vigna 2019) in four independent lanes.
pub(super) struct LaneRng<V: Lanes> {
    s: [V::U; 4],
}

impl<V: Lanes> LaneRng<V> {
    /// Lane l starts from words `4l … 4l + 3` of `words`.
    #[inline(always)]
    pub(super) fn new(v: V, words: &[u64; 4 * LANES]) -> Self {
        let mut s = [v.u_splat(0); 4];
        for (w, sw) in s.iter_mut().enumerate() {
            let mut lanes = [0u64; LANES];
            for (l, x) in lanes.iter_mut().enumerate() {
                *x = words[4 * l + w];
            }
            *sw = load_u(v, &lanes);
        }
        LaneRng { s }
    }

    #[inline(always)]
    pub(super) fn next(&mut self, v: V) -> V::U {
        let [s0, s1, s2, s3] = self.s;
        let sum = v.u_add(s0, s3);
        let out = v.u_add(v.u_or(v.u_shl::<23>(sum), v.u_shr::<41>(sum)), s0);
        let t = v.u_shl::<17>(s1);
        let s2 = v.u_xor(s2, s0);
        let s3 = v.u_xor(s3, s1);
        let s1 = v.u_xor(s1, s2);
        let s0 = v.u_xor(s0, s3);
        let s2 = v.u_xor(s2, t);
        let s3 = v.u_or(v.u_shl::<45>(s3), v.u_shr::<19>(s3));
        self.s = [s0, s1, s2, s3];
        out
    }
}

/// Four u64 into lanes (through bit casts of f64 loads, which every backend has).
#[inline(always)]
fn load_u<V: Lanes>(v: V, x: &[u64; LANES]) -> V::U {
    v.bits_of_f(v.load(&x.map(f64::from_bits)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn xs() -> Vec<f64> {
        let mut x = vec![1.0, 2.0, 0.5, f64::MIN_POSITIVE, f64::MAX, 1.0 + f64::EPSILON, 1.0 - f64::EPSILON / 2.0, std::f64::consts::FRAC_1_SQRT_2, std::f64::consts::SQRT_2, 1e-300, 3e300];
        let mut s = 12345u64;
        for _ in 0..20_000 {
            s = crate::engine::source::splitmix64(s);
            // Wide exponents and fine mantissas.
            let e = (s >> 54) as i32 - 512;
            x.push(f64::from_bits((s & 0x000f_ffff_ffff_ffff) | 0x3ff0_0000_0000_0000) * 2f64.powi(e));
        }
        x
    }

    fn lanes_of(xs: &[f64]) -> impl Iterator<Item = [f64; LANES]> + '_ {
        xs.chunks_exact(LANES).map(|c| [c[0], c[1], c[2], c[3]])
    }

    #[test]
    fn ln_is_within_one_ulp() {
        let x = xs();
        for a in lanes_of(&x) {
            let got = ln(Portable, a);
            for l in 0..LANES {
                let want = a[l].ln();
                let ulp = (want.abs() * f64::EPSILON).max(f64::MIN_POSITIVE);
                assert!((got[l] - want).abs() <= ulp, "ln({:e}) = {:e}, libm {:e}", a[l], got[l], want);
            }
        }
        assert_eq!(ln(Portable, [1.0; 4]), [0.0; 4]);
    }

    #[test]
    fn floor_matches_std() {
        for &x in &[0.0, -0.0, 0.5, -0.5, 1.0, -1.0, 2.999, -2.999, 1e15 + 0.5, -1e15 - 0.5, 4503599627370495.5, 1e300, -1e300, f64::INFINITY] {
            assert_eq!(floor(x).to_bits(), x.floor().to_bits(), "{x}");
        }
        assert!(floor(f64::NAN).is_nan());
    }

    #[test]
    fn uniforms_stay_inside() {
        assert_eq!(unit(0), 0.0);
        assert_eq!(unit(u64::MAX), 1.0 - f64::EPSILON);
        assert_eq!(unit_open(0), HALF_ULP_1);
        assert_eq!(unit_open(u64::MAX), 1.0 - HALF_ULP_1);
        assert_eq!(Portable.unit([0, u64::MAX, 1 << 12, 5]), [0.0, 1.0 - f64::EPSILON, f64::EPSILON, 0.0]);
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx2_equals_portable() {
        let Some(a) = Avx2::detect() else { return };
        #[target_feature(enable = "avx2")]
        fn check(a: Avx2, xs: &[f64]) {
            let p = Portable;
            for c in lanes_of(xs) {
                let (va, vp) = (a.load(&c), p.load(&c));
                let mut out = [0.0; LANES];
                let mut cmp = |x: <Avx2 as Lanes>::F, y: [f64; LANES], what: &str| {
                    a.store(x, &mut out);
                    assert_eq!(out.map(f64::to_bits), y.map(f64::to_bits), "{what} of {c:?}");
                };
                cmp(ln(a, va), ln(p, vp), "ln");
                cmp(a.floor(a.mul(va, a.splat(-3.7))), p.floor(p.mul(vp, p.splat(-3.7))), "floor");
                cmp(a.sqrt(va), p.sqrt(vp), "sqrt");
                cmp(a.div(a.splat(1.0), va), p.div(p.splat(1.0), vp), "div");
                let bits = a.bits_of_f(va);
                cmp(a.unit(bits), p.unit(p.bits_of_f(vp)), "unit");
                cmp(a.unit_open(bits), p.unit_open(p.bits_of_f(vp)), "unit_open");
                cmp(a.small_to_f(a.u_shr::<20>(bits)), p.small_to_f(p.u_shr::<20>(p.bits_of_f(vp))), "small_to_f");
                let m = a.lt(va, a.splat(1.0));
                assert_eq!(a.bits(m), p.bits(p.lt(vp, p.splat(1.0))));
                cmp(a.select(m, va, a.splat(7.0)), p.select(p.lt(vp, p.splat(1.0)), vp, p.splat(7.0)), "select");
            }
            let table: Vec<f64> = (0..100).map(|i| i as f64 * 0.5).collect();
            let idx = [3.0, 0.0, 99.0, 42.0];
            let mut out = [0.0; LANES];
            a.store(a.gather(&table, a.load(&idx)), &mut out);
            assert_eq!(out, p.gather(&table, idx));
            let zig: [f64; 129] = std::array::from_fn(|i| i as f64);
            let b = [5u64, 127 + 1024, 0, 99];
            a.store(a.gather_7bit::<1>(&zig, load_u(a, &b)), &mut out);
            assert_eq!(out, [6.0, 128.0, 1.0, 100.0]);
            assert_eq!(p.gather_7bit::<0>(&zig, b), [5.0, 127.0, 0.0, 99.0]);
            let words: [u64; 16] = std::array::from_fn(|i| crate::engine::source::splitmix64(i as u64));
            let (mut ra, mut rp) = (LaneRng::new(a, &words), LaneRng::new(p, &words));
            for _ in 0..100 {
                let mut got = [0u64; LANES];
                a.u_store(ra.next(a), &mut got);
                assert_eq!(got, rp.next(p));
            }
        }
        // SAFETY: `a` proves AVX2.
        unsafe { check(a, &xs()) };
    }

    #[test]
    fn lane_rng_is_xoshiro256plusplus() {
        // Lane 0 from the reference's seed (1, 2, 3, 4): its first outputs.
        let mut words = [0u64; 16];
        words[..4].copy_from_slice(&[1, 2, 3, 4]);
        let mut r = LaneRng::new(Portable, &words);
        let first: Vec<u64> = (0..3).map(|_| r.next(Portable)[0]).collect();
        assert_eq!(first, [41943041, 58720359, 3588806011781223]);
    }
}
