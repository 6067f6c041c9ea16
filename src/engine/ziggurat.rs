//! Exponential deviates by the ziggurat method (Marsaglia & Tsang 2000,
//! "The ziggurat method for generating random variables", J. Stat. Softw.
//! 5(8)): the free path of every flight needs one, and `−ln u` costs a
//! libm logarithm where the ziggurat's common case is a table look-up, a
//! compare and a multiply.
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

const LAYERS: usize = 256;
/// The base strip's right edge r and the common layer area v (Marsaglia &
/// Tsang's constants for 256 layers).
const R: f64 = 7.697_117_470_131_487;
const V: f64 = 3.949_659_822_581_572e-3;
/// 2⁵³: the abscissa is a 53-bit integer.
const SCALE: f64 = 9_007_199_254_740_992.0;

struct Tables {
    /// Accept at once when the 53-bit abscissa is below `k[i]`: the point
    /// then lies under the layer above, hence under the curve.
    k: [u64; LAYERS],
    /// Layer width / 2⁵³ (the base strip's virtual width v/e^(−r)).
    w: [f64; LAYERS],
    /// e^(−x) at each layer's right edge (f[0] = 1 at x = 0).
    f: [f64; LAYERS],
}

fn tables() -> &'static Tables {
    static TABLES: OnceLock<Tables> = OnceLock::new();
    TABLES.get_or_init(|| {
        let mut k = [0u64; LAYERS];
        let mut w = [0.0; LAYERS];
        let mut f = [0.0; LAYERS];
        let q = V / (-R).exp();
        k[0] = ((R / q) * SCALE) as u64;
        k[1] = 0;
        w[0] = q / SCALE;
        w[LAYERS - 1] = R / SCALE;
        f[0] = 1.0;
        f[LAYERS - 1] = (-R).exp();
        // Each layer's edge x_i from the one below: x_i e^(−x_i)... area v,
        // i.e. e^(−x_i) = v/x_{i+1} + e^(−x_{i+1}).
        let mut below = R;
        for i in (1..LAYERS - 1).rev() {
            let x = -(V / below + (-below).exp()).ln();
            k[i + 1] = ((x / below) * SCALE) as u64;
            below = x;
            f[i] = (-x).exp();
            w[i] = x / SCALE;
        }
        Tables { k, w, f }
    })
}

/// An exponential deviate of mean 1 from the words of `next_u64` (and, in
/// the rare slow cases, uniforms in (0, 1] built from them).
#[inline]
pub fn exponential(mut next_u64: impl FnMut() -> u64) -> f64 {
    let t = tables();
    let word = next_u64();
    let (i, j) = ((word & 0xff) as usize, word >> 11);
    if j < t.k[i] {
        return j as f64 * t.w[i];
    }
    slow(t, i, j, next_u64)
}

#[cold]
fn slow(t: &Tables, mut i: usize, mut j: u64, mut next_u64: impl FnMut() -> u64) -> f64 {
    // A uniform in (0, 1]: never 0, so that ln stays finite.
    let open_uniform = |word: u64| ((word >> 11) + 1) as f64 / SCALE;
    loop {
        if i == 0 {
            return R - open_uniform(next_u64()).ln();
        }
        let x = j as f64 * t.w[i];
        if t.f[i] + open_uniform(next_u64()) * (t.f[i - 1] - t.f[i]) < (-x).exp() {
            return x;
        }
        let word = next_u64();
        (i, j) = ((word & 0xff) as usize, word >> 11);
        if j < t.k[i] {
            return j as f64 * t.w[i];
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

    /// The layers tile the area under e^(−x) exactly: every layer has
    /// area v, and the top one ends at x = 0.
    #[test]
    fn layers_have_equal_areas() {
        let t = tables();
        for i in 1..LAYERS {
            let x = t.w[i] * SCALE;
            let area = x * (t.f[i - 1] - t.f[i]);
            assert!((area - V).abs() < 1e-12, "layer {i}: area {area}");
        }
        // Base strip: the rectangle under f(r) plus the tail.
        let base = R * (-R).exp() + (-R).exp();
        assert!((base - V).abs() < 1e-12, "base {base}");
    }

    /// A χ² test in 60 bins of equal probability (the last one is the tail
    /// beyond the base strip's edge r, where the slow path's r − ln u
    /// works alone) and the first two moments, 4·10⁶ draws.
    #[test]
    fn deviates_are_exponential() {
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
            if x > R {
                counts[bins] += 1;
                tail_excess += x - R;
            }
        }
        let e = n as f64 / bins as f64;
        let chi2: f64 = counts[..bins].iter().map(|&c| (c as f64 - e).powi(2) / e).sum();
        // 59 dof: the 99.99 % point is 104.
        assert!(chi2 < 104.0, "χ² {chi2}");
        // The tail beyond r has probability e^(−r) ≈ 4.5·10⁻⁴.
        let tail_expected = n as f64 * (-R).exp();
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
}
