//! Exponential and normal deviates by the ziggurat method (Marsaglia &
//! Tsang 2000, "The ziggurat method for generating random variables", J.
//! Stat. Softw. 5(8)): the free path of every flight needs an exponential
//! and every pulse time a normal, and `−ln u` or Box–Muller cost libm
//! calls where the ziggurat's common case is a table look-up, a compare
//! and a multiply.
//!
//! 256 layers of equal area v under e^(−x): a base strip whose tail beyond
//! r is sampled exactly as r − ln u (the exponential is memoryless), and
//! 255 rectangles. One 64-bit word gives the layer (its low 8 bits) and the
//! abscissa (its high 53 bits), so the two are independent (Doornik 2005
//! warns against reusing the same bits). Draws that fall in a rectangle's
//! wedge outside the curve are decided by the exact test against e^(−x),
//! and rejected ones start over with a fresh word, so the deviates are
//! exactly exponential up to the 53-bit resolution of the abscissa.

use std::sync::OnceLock;

/// 2⁵³: the abscissa is a 53-bit integer.
const SCALE: f64 = 9_007_199_254_740_992.0;

/// The tables of a ziggurat of `L` layers of common area v under a
/// decreasing density f with f(0) = 1 (the normalization does not matter).
struct Ziggurat<const L: usize> {
    /// The base strip's right edge.
    r: f64,
    /// Accept at once when the 53-bit abscissa is below `k[i]`: the point
    /// then lies under the layer above, hence under the curve.
    k: [u64; L],
    /// Layer width / 2⁵³ (the base strip's virtual width v/f(r)).
    w: [f64; L],
    /// f at each layer's right edge (f[0] = 1 at x = 0).
    f: [f64; L],
}

impl<const L: usize> Ziggurat<L> {
    /// Builds the layers for density `f`, its inverse `f_inv` and its tail
    /// integral `tail(r)` = ∫_r^∞ f. Marsaglia & Tsang publish r to 13–16
    /// digits; it is refined here by bisection so that the layers close at
    /// x = 0 to round-off, so every layer has area v.
    fn new(r_published: f64, f: fn(f64) -> f64, f_inv: fn(f64) -> f64, tail: fn(f64) -> f64) -> Self {
        let area = |r: f64| r * f(r) + tail(r);
        // Stacking layers of area v(r) from the base up, how far the last
        // one misses the top (f = 1): > 0 when r is too small (v too big).
        let misses_top = |r: f64| {
            let v = area(r);
            let mut x = r;
            for _ in 1..L - 1 {
                let y = v / x + f(x);
                if y >= 1.0 {
                    return 1.0;
                }
                x = f_inv(y);
            }
            v / x + f(x) - 1.0
        };
        let (mut lo, mut hi) = (r_published * (1.0 - 1e-6), r_published * (1.0 + 1e-6));
        assert!(misses_top(lo) > 0.0 && misses_top(hi) < 0.0, "the ziggurat's r is not bracketed");
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if mid <= lo || mid >= hi {
                break;
            }
            if misses_top(mid) > 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let r = 0.5 * (lo + hi);
        let v = area(r);
        let mut k = [0u64; L];
        let mut w = [0.0; L];
        let mut fx = [0.0; L];
        let q = v / f(r);
        k[0] = ((r / q) * SCALE) as u64;
        w[0] = q / SCALE;
        w[L - 1] = r / SCALE;
        fx[0] = 1.0;
        fx[L - 1] = f(r);
        // Layer i spans [0, x_i] between heights f(x_i) and f(x_{i−1}):
        // f(x_{i−1}) = v/x_i + f(x_i).
        let mut below = r;
        for i in (1..L - 1).rev() {
            let x = f_inv(v / below + f(below));
            k[i + 1] = ((x / below) * SCALE) as u64;
            below = x;
            fx[i] = f(x);
            w[i] = x / SCALE;
        }
        Self { r, k, w, f: fx }
    }
}

/// A uniform in (0, 1] from a word: never 0, so that ln stays finite.
#[inline]
fn open_uniform(word: u64) -> f64 {
    ((word >> 11) + 1) as f64 / SCALE
}

fn exponential_tables() -> &'static Ziggurat<256> {
    static TABLES: OnceLock<Ziggurat<256>> = OnceLock::new();
    TABLES.get_or_init(|| Ziggurat::new(7.697_117_470_131_487, |x| (-x).exp(), |y| -y.ln(), |r| (-r).exp()))
}

/// e^(−x²/2) and its tail e^(−r²/2)·M(r), M the Mills ratio by Laplace's
/// continued fraction 1/(r + 1/(r + 2/(r + 3/(r + …)))), which converges
/// fast for r ≈ 3.4.
fn normal_tables() -> &'static Ziggurat<128> {
    static TABLES: OnceLock<Ziggurat<128>> = OnceLock::new();
    TABLES.get_or_init(|| {
        Ziggurat::new(
            3.442_619_855_899,
            |x| (-0.5 * x * x).exp(),
            |y| (-2.0 * y.ln()).sqrt(),
            |r| {
                let mut t = r;
                for k in (1..=400).rev() {
                    t = r + k as f64 / t;
                }
                (-0.5 * r * r).exp() / t
            },
        )
    })
}

/// An exponential deviate of mean 1 from the words of `next_u64`: the
/// layer from bits 0–7, the abscissa from the high 53 bits.
#[inline]
pub fn exponential(mut next_u64: impl FnMut() -> u64) -> f64 {
    let z = exponential_tables();
    let word = next_u64();
    let (i, j) = ((word & 0xff) as usize, word >> 11);
    if j < z.k[i] {
        return j as f64 * z.w[i];
    }
    exponential_slow(z, i, j, next_u64)
}

#[cold]
fn exponential_slow(z: &Ziggurat<256>, mut i: usize, mut j: u64, mut next_u64: impl FnMut() -> u64) -> f64 {
    loop {
        if i == 0 {
            // Beyond r the exponential is memoryless.
            return z.r - open_uniform(next_u64()).ln();
        }
        let x = j as f64 * z.w[i];
        if z.f[i] + open_uniform(next_u64()) * (z.f[i - 1] - z.f[i]) < (-x).exp() {
            return x;
        }
        let word = next_u64();
        (i, j) = ((word & 0xff) as usize, word >> 11);
        if j < z.k[i] {
            return j as f64 * z.w[i];
        }
    }
}

/// A standard normal deviate from the words of `next_u64`: the layer from
/// bits 0–6, the sign from bit 7, the magnitude from the high 53 bits.
#[inline]
pub fn normal(mut next_u64: impl FnMut() -> u64) -> f64 {
    let z = normal_tables();
    let word = next_u64();
    let (i, j) = ((word & 0x7f) as usize, word >> 11);
    let sign = if word & 0x80 == 0 { 1.0 } else { -1.0 };
    if j < z.k[i] {
        return sign * (j as f64 * z.w[i]);
    }
    sign * normal_slow(z, i, j, next_u64)
}

/// The magnitude, in the cases the fast path cannot decide.
#[cold]
fn normal_slow(z: &Ziggurat<128>, mut i: usize, mut j: u64, mut next_u64: impl FnMut() -> u64) -> f64 {
    loop {
        if i == 0 {
            // The tail beyond r (Marsaglia 1964): x = −ln(u₁)/r until
            // −2 ln u₂ ≥ x², then r + x.
            loop {
                let x = -open_uniform(next_u64()).ln() / z.r;
                let y = -open_uniform(next_u64()).ln();
                if y + y >= x * x {
                    return z.r + x;
                }
            }
        }
        let x = j as f64 * z.w[i];
        if z.f[i] + open_uniform(next_u64()) * (z.f[i - 1] - z.f[i]) < (-0.5 * x * x).exp() {
            return x;
        }
        let word = next_u64();
        (i, j) = ((word & 0x7f) as usize, word >> 11);
        if j < z.k[i] {
            return j as f64 * z.w[i];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// SplitMix64 words, a generator independent of the one the engine uses.
    fn words(seed: u64) -> impl FnMut() -> u64 {
        let mut state = seed;
        move || {
            state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
            crate::engine::source::splitmix64(state)
        }
    }

    /// Every layer of both ziggurats has the base strip's area v (the
    /// rectangle under f(r) plus the tail), the top one ending at x = 0,
    /// and r is the published one to its digits.
    fn check_areas<const L: usize>(z: &Ziggurat<L>, base_area: f64, r_published: f64) {
        assert!((z.r - r_published).abs() < 1e-10 * r_published, "r {} against {r_published}", z.r);
        for i in 1..L {
            let area = z.w[i] * SCALE * (z.f[i - 1] - z.f[i]);
            assert!((area / base_area - 1.0).abs() < 1e-12, "layer {i}: area {area} against {base_area}");
        }
    }

    #[test]
    fn layers_have_equal_areas() {
        let e = exponential_tables();
        check_areas(e, (e.r + 1.0) * (-e.r).exp(), 7.697_117_470_131_487);
        let n = normal_tables();
        let tail = (std::f64::consts::PI / 2.0).sqrt() * erfc_over_sqrt2(n.r);
        check_areas(n, n.r * (-0.5 * n.r * n.r).exp() + tail, 3.442_619_855_899);
    }

    /// erfc(r/√2) by Simpson's rule on [r, r + 14] (an independent route
    /// to the normal tail from the continued fraction the tables use).
    fn erfc_over_sqrt2(r: f64) -> f64 {
        let m = 20_000;
        let h = 14.0 / m as f64;
        let f = |x: f64| (-0.5 * x * x).exp();
        let s: f64 = (0..=m).map(|k| f(r + k as f64 * h) * if k == 0 || k == m { 1.0 } else if k % 2 == 1 { 4.0 } else { 2.0 }).sum();
        s * h / 3.0 * (2.0 / std::f64::consts::PI).sqrt()
    }

    /// A χ² test in 60 bins of equal probability (the last one is the tail
    /// beyond the base strip's edge r, where the slow path's r − ln u
    /// works alone) and the first two moments, 4·10⁶ draws.
    #[test]
    fn deviates_are_exponential() {
        let r = exponential_tables().r;
        let mut next = words(17);
        let n = 4_000_000usize;
        let bins = 60;
        let mut counts = vec![0u64; bins + 1];
        let (mut sum, mut sum2, mut tail_excess) = (0.0, 0.0, 0.0);
        for _ in 0..n {
            let x = exponential(&mut next);
            assert!(x >= 0.0 && x.is_finite());
            sum += x;
            sum2 += x * x;
            // Bin of equal probability: 1 − e^(−x) in [b/bins, (b+1)/bins).
            let b = ((-(-x).exp_m1()) * bins as f64) as usize;
            counts[b.min(bins - 1)] += 1;
            if x > r {
                counts[bins] += 1;
                tail_excess += x - r;
            }
        }
        let e = n as f64 / bins as f64;
        let chi2: f64 = counts[..bins].iter().map(|&c| (c as f64 - e).powi(2) / e).sum();
        // 59 dof: the 99.99 % point is 104.
        assert!(chi2 < 104.0, "χ² {chi2}");
        // The tail beyond r has probability e^(−r) ≈ 4.5·10⁻⁴.
        let tail_expected = n as f64 * (-r).exp();
        let tail = counts[bins] as f64;
        assert!((tail - tail_expected).abs() < 4.0 * tail_expected.sqrt(), "tail {tail} against {tail_expected}");
        // Memoryless: the excess beyond r is exponential of mean 1 (σ = 1).
        let excess = tail_excess / tail;
        assert!((excess - 1.0).abs() < 4.0 / tail.sqrt(), "mean excess in the tail {excess}");
        let mean = sum / n as f64;
        let var = sum2 / n as f64 - mean * mean;
        // Var(x) = 1 and Var(x²) = 20 for the exponential.
        assert!((mean - 1.0).abs() < 4.0 / (n as f64).sqrt(), "mean {mean}");
        assert!((sum2 / n as f64 - 2.0).abs() < 4.0 * (20.0 / n as f64).sqrt(), "E x² {} var {var}", sum2 / n as f64);
    }

    /// |x| in 80 bins of 0.05 up to the base strip's edge r ≈ 3.44 and
    /// beyond (probabilities by Simpson's rule on the density), a χ² test
    /// of 4·10⁶ draws, the sign, the tail's excess over r against its exact
    /// mean, and the moments E x² = 1, E x⁴ = 3.
    #[test]
    fn deviates_are_normal() {
        let r = normal_tables().r;
        let mut next = words(29);
        let n = 4_000_000usize;
        let (width, bins) = (0.05, 69);
        let mut counts = vec![0u64; bins + 1];
        let (mut positive, mut sum2, mut sum4, mut tail, mut tail_excess) = (0u64, 0.0, 0.0, 0u64, 0.0);
        for _ in 0..n {
            let x = normal(&mut next);
            assert!(x.is_finite());
            positive += (x > 0.0) as u64;
            sum2 += x * x;
            sum4 += x.powi(4);
            counts[((x.abs() / width) as usize).min(bins)] += 1;
            if x.abs() > r {
                tail += 1;
                tail_excess += x.abs() - r;
            }
        }
        let density = |x: f64| (2.0 / std::f64::consts::PI).sqrt() * (-0.5 * x * x).exp();
        let integral = |a: f64, b: f64| {
            let m = 200;
            let h = (b - a) / m as f64;
            (0..=m).map(|k| density(a + k as f64 * h) * if k == 0 || k == m { 1.0 } else if k % 2 == 1 { 4.0 } else { 2.0 }).sum::<f64>() * h / 3.0
        };
        let mut chi2 = 0.0;
        let mut below = 0.0;
        for (b, &c) in counts[..bins].iter().enumerate() {
            let p = integral(b as f64 * width, (b + 1) as f64 * width);
            below += p;
            chi2 += (c as f64 - n as f64 * p).powi(2) / (n as f64 * p);
        }
        let p_rest = 1.0 - below;
        chi2 += (counts[bins] as f64 - n as f64 * p_rest).powi(2) / (n as f64 * p_rest);
        // 69 dof: the 99.99 % point is 117.
        assert!(chi2 < 117.0, "χ² {chi2}");
        let half = n as f64 / 2.0;
        assert!((positive as f64 - half).abs() < 4.0 * (n as f64 / 4.0).sqrt(), "{positive} positive of {n}");
        // Beyond r: P = 2(1 − Φ(r)) ≈ 5.76·10⁻⁴, mean excess ≈ 0.2639 (the
        // Mills ratio minus r), standard deviation ≈ 0.24.
        let p_tail = 1.0 - integral(0.0, r);
        let expected = n as f64 * p_tail;
        assert!((tail as f64 - expected).abs() < 4.0 * expected.sqrt(), "tail {tail} against {expected}");
        let excess = tail_excess / tail as f64;
        let exact_excess = {
            // E[|x| − r | |x| > r] = φ(r)/(1 − Φ(r)) − r.
            let phi_r = (-0.5 * r * r).exp() / (2.0 * std::f64::consts::PI).sqrt();
            phi_r / (p_tail / 2.0) - r
        };
        assert!((excess - exact_excess).abs() < 4.0 * 0.25 / (tail as f64).sqrt(), "tail excess {excess} against {exact_excess}");
        assert!((sum2 / n as f64 - 1.0).abs() < 4.0 * (2.0 / n as f64).sqrt(), "E x² {}", sum2 / n as f64);
        assert!((sum4 / n as f64 - 3.0).abs() < 4.0 * (96.0 / n as f64).sqrt(), "E x⁴ {}", sum4 / n as f64);
    }
}
