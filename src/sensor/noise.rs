//! Deterministic per-frame random numbers and the scalar samplers of the
//! detector model (normal, Poisson, gamma), written here so that nothing
//! allocates and the stream of numbers is fixed by (seed, frame id, row)
//! alone.
//!
//! Generator: xoshiro256++ (Blackman & Vigna 2019). Each image row of each
//! frame has its own set of generators, seeded by SplitMix64 from a key
//! mixed from (seed, frame id, row) ([`row_words`]): four vector lanes for
//! the vectorized detector chain (`chain`) and one scalar [`RowRng`] for
//! its rare slow paths and for the Gaussian noise model. Rows can thus be
//! rendered in any order, or in parallel, without changing a single output
//! value.
//!
//! The uniforms are `k · 2⁻⁵²` from the top 52 bits of a draw (`lanes::unit`),
//! the same in the scalar and vector code.

use super::lanes::{floor, unit, unit_open};
use std::sync::OnceLock;

pub use crate::engine::source::splitmix64;

/// Words of the generators of one row: 16 for the four lanes of the
/// vector chain, then 4 for the row's scalar [`RowRng`].
pub const ROW_WORDS: usize = 20;

/// The SplitMix64 sequence of the row's key, (seed, frame id, row) mixed
/// (the frame id and the row enter through separate rounds, so that no two
/// (frame, row) pairs share a key by a simple collision of XORs).
pub fn row_words(seed: u64, frame_id: u64, row: u64) -> [u64; ROW_WORDS] {
    let h1 = splitmix64(seed ^ 0x5eed_0f5e_2503_a11c);
    let h2 = splitmix64(h1 ^ frame_id);
    let key = splitmix64(h2 ^ row.wrapping_mul(0xd6e8_feb8_6659_fd93));
    std::array::from_fn(|i| splitmix64(key.wrapping_add((i as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15))))
}

/// A scalar random number source: xoshiro256++ with the row's last four words.
pub struct RowRng {
    s: [u64; 4],
    z: &'static Ziggurat,
}

impl RowRng {
    /// The scalar generator of `row` of `frame_id`.
    pub fn new(seed: u64, frame_id: u64, row: u64) -> Self {
        Self::from_words(&row_words(seed, frame_id, row))
    }

    /// The scalar generator of a row whose words are `w`.
    pub fn from_words(w: &[u64; ROW_WORDS]) -> Self {
        RowRng { s: [w[16], w[17], w[18], w[19]], z: ziggurat() }
    }

    #[inline(always)]
    pub fn next_u64(&mut self) -> u64 {
        let [s0, s1, s2, s3] = self.s;
        let out = s0.wrapping_add(s3).rotate_left(23).wrapping_add(s0);
        let t = s1 << 17;
        let s2 = s2 ^ s0;
        let s3 = s3 ^ s1;
        let s1 = s1 ^ s2;
        let s0 = s0 ^ s3;
        self.s = [s0, s1, s2 ^ t, s3.rotate_left(45)];
        out
    }

    /// Uniform on [0, 1), 52 bits.
    #[inline(always)]
    pub fn uniform(&mut self) -> f64 {
        unit(self.next_u64())
    }

    /// Uniform on (0, 1): safe for `ln`.
    #[inline(always)]
    pub fn uniform_open(&mut self) -> f64 {
        unit_open(self.next_u64())
    }

    /// Standard normal deviate (ziggurat, 128 layers; Marsaglia & Tsang 2000,
    /// with the layer index (bits 0…6), the sign (bit 7) and the abscissa
    /// (bits 12…63) drawn from disjoint bits). The 98.8 % case is inline;
    /// wedges and the tail are out of line.
    #[inline(always)]
    pub fn normal(&mut self) -> f64 {
        let bits = self.next_u64();
        self.normal_from(bits)
    }

    /// The normal deviate whose first draw is `bits` (further draws, when the
    /// ziggurat needs them, come from this generator): how the vector chain
    /// finishes a lane that left its layer's core.
    #[inline(always)]
    pub fn normal_from(&mut self, bits: u64) -> f64 {
        let i = (bits & 0x7f) as usize;
        let x = unit(bits) * self.z.x[i];
        if x < self.z.x[i + 1] {
            return if bits & 0x80 != 0 { -x } else { x };
        }
        self.normal_slow(bits, x)
    }

    /// The rest of the ziggurat for a draw outside its layer's core.
    #[cold]
    #[inline(never)]
    fn normal_slow(&mut self, mut bits: u64, mut x: f64) -> f64 {
        let z = self.z;
        loop {
            let i = (bits & 0x7f) as usize;
            if x < z.x[i + 1] {
                return if bits & 0x80 != 0 { -x } else { x };
            }
            if i == 0 {
                // Tail beyond r (Marsaglia 1964).
                let t = loop {
                    let a = -self.uniform_open().ln() / ZIG_R;
                    let b = -self.uniform_open().ln();
                    if 2.0 * b >= a * a {
                        break ZIG_R + a;
                    }
                };
                return if bits & 0x80 != 0 { -t } else { t };
            }
            let y = z.f[i] + self.uniform() * (z.f[i + 1] - z.f[i]);
            if y < (-0.5 * x * x).exp() {
                return if bits & 0x80 != 0 { -x } else { x };
            }
            // Rejected: a new draw.
            bits = self.next_u64();
            let i = (bits & 0x7f) as usize;
            x = unit(bits) * z.x[i];
        }
    }

    /// Poisson deviate of mean `mu ≥ 0`: inversion by sequential search below
    /// 10, Hörmann's transformed rejection (PTRS, 1993) from 10 on. Exact
    /// (up to floating point) at every mean.
    #[inline]
    pub fn poisson(&mut self, mu: f64) -> f64 {
        if !(mu > 0.0) {
            return 0.0;
        }
        if mu < 10.0 {
            let u = self.uniform();
            // e^{−μ} ≥ 1 − μ: below that, k = 0 without computing the exponential.
            if u < 1.0 - mu {
                return 0.0;
            }
            let inv = inverse_table();
            let mut p = (-mu).exp();
            let mut s = p;
            let mut k = 0usize;
            while u > s && k < INV_TABLE - 1 {
                k += 1;
                p *= mu * inv[k];
                s += p;
            }
            return k as f64;
        }
        let slam = mu.sqrt();
        let b = 0.931 + 2.53 * slam;
        let a = -0.059 + 0.02483 * b;
        let vr = 0.9277 - 3.6224 / (b - 2.0);
        // Constants of the exact acceptance test, needed in ≈ 14 % of the draws only.
        let mut slow: Option<(f64, f64)> = None;
        loop {
            let u = self.uniform() - 0.5;
            let v = self.uniform();
            let us = 0.5 - u.abs();
            let k = floor((2.0 * a / us + b) * u + mu + 0.43);
            if us >= 0.07 && v <= vr {
                return k;
            }
            if !(k >= 0.0) || (us < 0.013 && v > us) {
                continue;
            }
            let (log_invalpha, loglam) = *slow.get_or_insert_with(|| ((1.1239 + 1.1328 / (b - 3.4)).ln(), mu.ln()));
            if v.ln() + log_invalpha - (a / (us * us) + b).ln() <= -mu + k * loglam - ln_factorial(k) {
                return k;
            }
        }
    }

    /// Gamma deviate of shape `a > 0` and unit scale (Marsaglia & Tsang
    /// 2000; for a < 1 the boost Γ(a) = Γ(a + 1)·U^{1/a}).
    #[inline]
    pub fn gamma(&mut self, a: f64) -> f64 {
        if !(a > 0.0) {
            return 0.0;
        }
        if a < 1.0 {
            let g = self.gamma(a + 1.0);
            return g * self.uniform_open().powf(1.0 / a);
        }
        let d = a - 1.0 / 3.0;
        let c = 1.0 / (9.0 * d).sqrt();
        loop {
            let x = self.normal();
            let t = 1.0 + c * x;
            if t <= 0.0 {
                continue;
            }
            let v = t * t * t;
            let u = self.uniform_open();
            let x2 = x * x;
            if u < 1.0 - 0.0331 * x2 * x2 {
                return d * v;
            }
            if u.ln() < 0.5 * x2 + d * (1.0 - v + v.ln()) {
                return d * v;
            }
        }
    }
}

/// ln k! for whole `k ≥ 0` (table below 256, Stirling series above).
pub fn ln_factorial(k: f64) -> f64 {
    if k < 256.0 {
        return ln_factorial_table()[k as usize];
    }
    let x = k + 1.0;
    let inv = 1.0 / x;
    let inv2 = inv * inv;
    (x - 0.5) * x.ln() - x + 0.918_938_533_204_672_8 + inv * (1.0 / 12.0 - inv2 * (1.0 / 360.0 - inv2 / 1260.0))
}

/// ln k! for k < 256.
pub(super) fn ln_factorial_table() -> &'static [f64; 256] {
    static T: OnceLock<[f64; 256]> = OnceLock::new();
    T.get_or_init(|| {
        let mut t = [0.0; 256];
        for k in 1..256 {
            t[k] = t[k - 1] + (k as f64).ln();
        }
        t
    })
}

const INV_TABLE: usize = 128;

/// 1/k for k < 128 (the Poisson inversion never needs more below a mean of 10).
fn inverse_table() -> &'static [f64; INV_TABLE] {
    static T: OnceLock<[f64; INV_TABLE]> = OnceLock::new();
    T.get_or_init(|| {
        let mut t = [0.0; INV_TABLE];
        for (k, v) in t.iter_mut().enumerate().skip(1) {
            *v = 1.0 / k as f64;
        }
        t
    })
}

/// Layers of the ziggurat.
pub(super) const ZIG_LAYERS: usize = 128;
const ZIG_R: f64 = 3.442_619_855_899;
const ZIG_V: f64 = 9.912_563_035_262_17e-3;

pub(super) struct Ziggurat {
    /// Layer right edges, x\[0\] = V/f(R) (base strip incl. tail), x\[1\] = R, …, x\[128\] = 0.
    pub(super) x: [f64; ZIG_LAYERS + 1],
    /// f(x\[i\]) with f(x) = exp(−x²/2).
    f: [f64; ZIG_LAYERS + 1],
}

pub(super) fn ziggurat() -> &'static Ziggurat {
    static Z: OnceLock<Ziggurat> = OnceLock::new();
    Z.get_or_init(|| {
        let f = |x: f64| (-0.5 * x * x).exp();
        let mut x = [0.0; ZIG_LAYERS + 1];
        x[0] = ZIG_V / f(ZIG_R);
        x[1] = ZIG_R;
        for i in 1..ZIG_LAYERS - 1 {
            x[i + 1] = (-2.0 * (ZIG_V / x[i] + f(x[i])).ln()).sqrt();
        }
        x[ZIG_LAYERS] = 0.0;
        let mut fx = [0.0; ZIG_LAYERS + 1];
        for i in 0..=ZIG_LAYERS {
            fx[i] = f(x[i]);
        }
        Ziggurat { x, f: fx }
    })
}

/// Forces the lazily built tables, so that the first frame does not pay for them.
pub fn warm_up() {
    let _ = ziggurat();
    let _ = ln_factorial_table();
    let _ = inverse_table();
}

#[cfg(test)]
mod tests {
    use super::*;

    fn moments(xs: &[f64]) -> (f64, f64, f64) {
        let n = xs.len() as f64;
        let m = xs.iter().sum::<f64>() / n;
        let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0);
        let s = xs.iter().map(|x| (x - m).powi(3)).sum::<f64>() / n / v.powf(1.5);
        (m, v, s)
    }

    #[test]
    fn ziggurat_table_closes() {
        let z = ziggurat();
        // The top layer must end at x ≈ 0 with the same area as the others.
        let top = z.x[ZIG_LAYERS - 1] * (1.0 - z.f[ZIG_LAYERS - 1]);
        assert!((top - ZIG_V).abs() < 1e-6 * ZIG_V, "{top}");
    }

    #[test]
    fn normal_moments_and_tail() {
        let mut r = RowRng::new(1, 2, 3);
        let xs: Vec<f64> = (0..400_000).map(|_| r.normal()).collect();
        let (m, v, s) = moments(&xs);
        let n = xs.len() as f64;
        assert!(m.abs() < 4.0 / n.sqrt(), "mean {m}");
        assert!((v - 1.0).abs() < 4.0 * (2.0 / n).sqrt(), "var {v}");
        assert!(s.abs() < 4.0 * (6.0 / n).sqrt(), "skew {s}");
        // P(|x| > 3) = 0.0026998
        let tail = xs.iter().filter(|x| x.abs() > 3.0).count() as f64 / n;
        let p = 0.002_699_796;
        assert!((tail - p).abs() < 4.0 * (p * (1.0 - p) / n).sqrt(), "tail {tail}");
        // Beyond the base layer's edge r = 3.44: P(|x| > 3.6) = 3.182e-4.
        let far = xs.iter().filter(|x| x.abs() > 3.6).count() as f64 / n;
        let p = 3.182e-4;
        assert!((far - p).abs() < 4.0 * (p / n).sqrt(), "far tail {far}");
        // P(x < 1) = 0.841345
        let below = xs.iter().filter(|&&x| x < 1.0).count() as f64 / n;
        assert!((below - 0.841_344_746).abs() < 4.0 * (0.134 / n).sqrt(), "cdf(1) {below}");
    }

    #[test]
    fn poisson_moments() {
        let mut r = RowRng::new(9, 0, 0);
        for &mu in &[0.3, 4.0, 9.99, 10.0, 37.5, 1234.0] {
            let xs: Vec<f64> = (0..200_000).map(|_| r.poisson(mu)).collect();
            let (m, v, _) = moments(&xs);
            let n = xs.len() as f64;
            assert!((m - mu).abs() < 4.5 * (mu / n).sqrt(), "mu {mu}: mean {m}");
            // Var of the sample variance of a Poisson: (μ + 2μ²)/n roughly.
            assert!((v - mu).abs() < 4.5 * ((mu + 2.0 * mu * mu) / n).sqrt(), "mu {mu}: var {v}");
        }
    }

    #[test]
    fn poisson_small_mean_probabilities() {
        let mut r = RowRng::new(3, 1, 4);
        let mu = 2.5;
        let n = 300_000;
        let mut hist = [0usize; 8];
        for _ in 0..n {
            let k = r.poisson(mu) as usize;
            if k < 8 {
                hist[k] += 1;
            }
        }
        for (k, &h) in hist.iter().enumerate() {
            let p = (-mu + k as f64 * mu.ln() - ln_factorial(k as f64)).exp();
            let got = h as f64 / n as f64;
            assert!((got - p).abs() < 4.5 * (p * (1.0 - p) / n as f64).sqrt(), "k {k}: {got} vs {p}");
        }
    }

    #[test]
    fn gamma_moments() {
        let mut r = RowRng::new(5, 6, 7);
        for &a in &[0.4, 1.0, 2.5, 40.0, 5000.0] {
            let xs: Vec<f64> = (0..200_000).map(|_| r.gamma(a)).collect();
            let (m, v, _) = moments(&xs);
            let n = xs.len() as f64;
            assert!((m - a).abs() < 4.5 * (a / n).sqrt(), "a {a}: mean {m}");
            // Var of sample variance of Gamma(a): (μ4 − σ⁴)/n, μ4 = 3a² + 6a.
            let sv = ((3.0 * a * a + 6.0 * a - a * a) / n).sqrt();
            assert!((v - a).abs() < 4.5 * sv, "a {a}: var {v}");
        }
    }

    #[test]
    fn ln_factorial_matches_sum() {
        let mut s = 0.0;
        for k in 1..1000u32 {
            s += (k as f64).ln();
            let e = ln_factorial(k as f64);
            assert!((e - s).abs() < 1e-12 * s.max(1.0), "{k}: {e} vs {s}");
        }
    }

    #[test]
    fn rows_and_frames_differ() {
        assert_eq!(row_words(1, 1, 0), row_words(1, 1, 0));
        assert_ne!(row_words(1, 1, 0)[0], row_words(1, 0, 1)[0]);
        let a = RowRng::new(1, 1, 0).next_u64();
        assert_ne!(a, RowRng::new(1, 2, 0).next_u64());
        assert_ne!(a, RowRng::new(1, 1, 1).next_u64());
        assert_ne!(a, RowRng::new(2, 1, 0).next_u64());
        assert_eq!(a, RowRng::new(1, 1, 0).next_u64());
    }
}
