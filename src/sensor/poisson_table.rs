//! Tabulated exact Poisson sampling for small means: Walker's alias method
//! (Walker 1977, built with Vose's 1991 algorithm) on a grid of means, plus
//! the superposition of Poisson variables for the rest of the mean.
//!
//! A mean `μ < MU_TABLE_MAX` is split as `μ = g/GRID + δ` with `0 ≤ δ <
//! 1/GRID`; then `Poisson(μ) = Poisson(g/GRID) + Poisson(δ)` (independent
//! parts). The first part is one alias-table draw: column `j` from 5 bits,
//! accepted against the column's threshold with 32 more (a tie of the 32
//! bits, probability 2⁻³², is settled with fresh bits, so the comparison is
//! that of a real uniform); the last column stands for the tail `k ≥
//! COLUMNS − 1`, sampled exactly when drawn (probability < 2·10⁻⁸). The
//! second part is 0 with probability `e^−δ > 1 − δ`: 27 bits decide that
//! in all but a fraction ≤ δ + 2⁻²⁷ ≤ 3.2 % of the draws, which finish by
//! inversion. The distribution is thus exact up to the f64 rounding of the
//! tabulated probabilities (≈ 10⁻¹⁶ each).
//!
//! Means up to `TABLE_MU_MAX` = 256 add a coarse part: `μ = 8c + r`, `r <
//! 8`, `Poisson(μ) = Poisson(8c) + Poisson(r)`, the first from an alias
//! table of 128 columns per coarse mean (127 counts around 8c and one
//! column for both tails beyond them, sampled exactly when drawn,
//! probability < 10⁻⁴), the second as above. No logarithm or exponential
//! is evaluated in the common case. The coarse probabilities are exact to
//! ≈ 3·10⁻¹⁴ relative (recurrences from the mode).

use super::noise::{ln_factorial, RowRng};
use std::sync::OnceLock;

/// Grid points per unit of mean (a power of two, so the split is exact).
pub(super) const GRID: f64 = 32.0;
/// Means below this use the tables.
pub(super) const MU_TABLE_MAX: f64 = 10.0;
/// Grid points.
pub(super) const MEANS: usize = (MU_TABLE_MAX * GRID) as usize;
/// Alias columns per mean (a power of two); the last one is the tail.
pub(super) const COLUMNS: usize = 32;
/// The tail's column: "k ≥ TAIL".
pub(super) const TAIL: usize = COLUMNS - 1;

/// Bits 0…4 of a draw: the column.
pub(super) const COLUMN_MASK: u64 = COLUMNS as u64 - 1;
/// Bits 5…31 of a draw: the uniform that decides Poisson(δ) = 0.
pub(super) const DELTA_BITS: u32 = 27;
/// Low 40 bits of an entry: the threshold's whole part, ⌊p · 2³²⌋ (up to 2³²).
pub(super) const THRESHOLD_MASK: u64 = (1 << 40) - 1;

/// Spacing of the coarse means (a power of two).
pub(super) const COARSE_STEP: f64 = 8.0;
/// Coarse means 8c, c < COARSE_MEANS (c = 0 has no table: its part is 0).
pub(super) const COARSE_MEANS: usize = 32;
/// Means below this are sampled from the tables.
pub(super) const TABLE_MU_MAX: f64 = COARSE_STEP * COARSE_MEANS as f64;
/// Columns per coarse mean (a power of two); the last one is both tails.
pub(super) const COARSE_COLUMNS: usize = 128;
pub(super) const OUTSIDE: usize = COARSE_COLUMNS - 1;
pub(super) const COARSE_COLUMN_MASK: u64 = COARSE_COLUMNS as u64 - 1;

/// The first count of coarse mean `c`'s columns.
#[inline(always)]
pub(super) fn coarse_low(c: f64) -> f64 {
    let lo = COARSE_STEP * c - 63.0;
    if lo > 0.0 {
        lo
    } else {
        0.0
    }
}

pub(super) struct PoissonTables {
    /// `[mean][column]`: threshold | alias << 40.
    pub(super) entries: Vec<u64>,
    /// `[mean][column]`: the column's own probability (for ties).
    prob: Vec<f64>,
    /// `[coarse mean][column]`, as `entries`.
    pub(super) coarse_entries: Vec<u64>,
    coarse_prob: Vec<f64>,
}

pub(super) fn tables() -> &'static PoissonTables {
    static T: OnceLock<PoissonTables> = OnceLock::new();
    T.get_or_init(build)
}

/// Poisson probabilities of 0…TAIL − 1 and the tail mass, for mean `mu`.
fn pmf_with_tail(mu: f64) -> [f64; COLUMNS] {
    let mut p = [0.0; COLUMNS];
    if mu == 0.0 {
        p[0] = 1.0;
        return p;
    }
    for (k, pk) in p.iter_mut().enumerate().take(TAIL) {
        *pk = (-mu + k as f64 * mu.ln() - ln_factorial(k as f64)).exp();
    }
    // The tail summed term by term (no cancellation in 1 − Σ).
    let mut term = (-mu + TAIL as f64 * mu.ln() - ln_factorial(TAIL as f64)).exp();
    let mut k = TAIL as f64;
    let mut tail = 0.0;
    while term > 1e-300 && term > tail * 1e-18 {
        tail += term;
        k += 1.0;
        term *= mu / k;
    }
    p[TAIL] = tail;
    p
}

/// ln of the Poisson probability of `k` at mean `mu > 0`.
fn ln_pmf(mu: f64, k: f64) -> f64 {
    -mu + k * mu.ln() - ln_factorial(k)
}

/// Poisson probabilities of the coarse mean 8c: the 127 counts from
/// `coarse_low(c)` on, then the mass of both tails. By the recurrences
/// p(k ± 1)/p(k) from the mode, normalized at the end, so that no large
/// logarithm cancels (relative error ≈ 3·10⁻¹⁴; terms below 10⁻³⁰ of the
/// mode's are dropped).
fn coarse_pmf(c: usize) -> [f64; COARSE_COLUMNS] {
    let mu = COARSE_STEP * c as f64;
    let lo = coarse_low(c as f64) as usize;
    let mode = mu as usize;
    // Unnormalized q(k), q(mode) = 1, from 0 up to where it vanishes.
    let mut q = vec![0.0; mode + 1];
    q[mode] = 1.0;
    for k in (0..mode).rev() {
        q[k] = q[k + 1] * (k + 1) as f64 / mu;
    }
    let mut k = mode;
    while q[k] > 1e-30 {
        q.push(q[k] * mu / (k + 1) as f64);
        k += 1;
    }
    let total: f64 = q.iter().sum();
    let mut p = [0.0; COARSE_COLUMNS];
    for (j, pj) in p.iter_mut().enumerate().take(OUTSIDE) {
        *pj = q.get(lo + j).copied().unwrap_or(0.0) / total;
    }
    let tails: f64 = q[..lo].iter().sum::<f64>() + q.iter().skip(lo + OUTSIDE).sum::<f64>();
    p[OUTSIDE] = tails / total;
    p
}

/// Packs an alias table: threshold ⌊p · 2³²⌋ | alias << 40.
fn pack(prob: &[f64], alias: &[u8], entries: &mut [u64], probs: &mut [f64]) {
    for j in 0..prob.len() {
        entries[j] = (prob[j] * 2f64.powi(32)).floor() as u64 | (alias[j] as u64) << 40;
        probs[j] = prob[j];
    }
}

fn build() -> PoissonTables {
    let mut entries = vec![0u64; MEANS * COLUMNS];
    let mut prob = vec![0.0; MEANS * COLUMNS];
    for g in 0..MEANS {
        let (pr, alias) = vose(&pmf_with_tail(g as f64 / GRID));
        let at = g * COLUMNS..(g + 1) * COLUMNS;
        pack(&pr, &alias, &mut entries[at.clone()], &mut prob[at]);
    }
    let mut coarse_entries = vec![0u64; COARSE_MEANS * COARSE_COLUMNS];
    let mut coarse_prob = vec![1.0; COARSE_MEANS * COARSE_COLUMNS];
    for c in 1..COARSE_MEANS {
        let (pr, alias) = vose(&coarse_pmf(c));
        let at = c * COARSE_COLUMNS..(c + 1) * COARSE_COLUMNS;
        pack(&pr, &alias, &mut coarse_entries[at.clone()], &mut coarse_prob[at]);
    }
    PoissonTables { entries, prob, coarse_entries, coarse_prob }
}

/// Alias table of `p` (sums to 1): column j gives j with probability
/// `prob[j]`, else `alias[j]` (Vose 1991).
fn vose<const N: usize>(p: &[f64; N]) -> ([f64; N], [u8; N]) {
    let n = N as f64;
    let total: f64 = p.iter().sum();
    let mut q: [f64; N] = std::array::from_fn(|k| p[k] * n / total);
    let mut prob = [1.0; N];
    let mut alias: [u8; N] = std::array::from_fn(|k| k as u8);
    let (mut small, mut large) = (Vec::new(), Vec::new());
    for (k, &qk) in q.iter().enumerate() {
        if qk < 1.0 {
            small.push(k);
        } else {
            large.push(k);
        }
    }
    while let (Some(&s), Some(&l)) = (small.last(), large.last()) {
        small.pop();
        large.pop();
        prob[s] = q[s];
        alias[s] = l as u8;
        q[l] = (q[l] + q[s]) - 1.0;
        if q[l] < 1.0 {
            small.push(l);
        } else {
            large.push(l);
        }
    }
    // What is left holds 1 up to rounding.
    for k in small.into_iter().chain(large) {
        prob[k] = 1.0;
    }
    (prob, alias)
}

/// The grid point and the remainder δ of a mean `0 ≤ mu < MU_TABLE_MAX` (exact).
#[inline(always)]
pub(super) fn split(mu: f64) -> (usize, f64) {
    let y = mu * GRID;
    let g = super::lanes::floor(y);
    (g as usize, (y - g) / GRID)
}

/// Whether the 27 δ bits alone show that Poisson(δ) = 0 (`U < 1 − δ ≤ e^−δ`).
#[inline(always)]
pub(super) fn delta_is_surely_zero(delta_bits: f64, delta: f64) -> bool {
    delta_bits + 1.0 <= (1.0 - delta) * (1u64 << DELTA_BITS) as f64
}

/// A Poisson(mu) deviate, `0 ≤ mu < MU_TABLE_MAX`, from the draw `bits` (see
/// the module doc for its fields); `rng` gives the rare extra bits. This is
/// the scalar form of the vector chain's table step, and how the chain
/// finishes a lane whose draw was not decided by its bits alone.
pub(super) fn sample(mu: f64, bits: u64, rng: &mut RowRng) -> f64 {
    let t = tables();
    let (g, delta) = split(mu);
    let g = g.min(MEANS - 1);
    let col = (bits & COLUMN_MASK) as usize;
    let i = g * COLUMNS + col;
    let threshold = (t.entries[i] & THRESHOLD_MASK) as f64;
    let alias = (t.entries[i] >> 40) as usize;
    let t32 = (bits >> 32) as f64;
    let k = if t32 < threshold {
        col
    } else if t32 > threshold {
        alias
    } else if rng.uniform() < t.prob[i] * 2f64.powi(32) - threshold {
        col
    } else {
        alias
    };
    let base = if k == TAIL { tail(g as f64 / GRID, rng) } else { k as f64 };
    let delta_bits = ((bits >> 5) & ((1 << DELTA_BITS) - 1)) as f64;
    if delta_is_surely_zero(delta_bits, delta) {
        return base;
    }
    let u = (delta_bits + rng.uniform()) / (1u64 << DELTA_BITS) as f64;
    base + inversion(delta, u)
}

/// A Poisson(mu) deviate, `0 ≤ mu < TABLE_MU_MAX`: `fine` is the draw of the
/// remainder below 8, `coarse` that of the coarse part (unused below 8).
pub(super) fn sample_split(mu: f64, fine: u64, coarse: u64, rng: &mut RowRng) -> f64 {
    let c = super::lanes::floor(mu * (1.0 / COARSE_STEP));
    let r = mu - COARSE_STEP * c;
    let base = if c >= 1.0 { sample_coarse(c as usize, coarse, rng) } else { 0.0 };
    base + sample(r, fine, rng)
}

/// Poisson(8c) from the coarse table and the draw `bits` (bits 0…6 the
/// column, 32…63 the threshold).
fn sample_coarse(c: usize, bits: u64, rng: &mut RowRng) -> f64 {
    let t = tables();
    let col = (bits & COARSE_COLUMN_MASK) as usize;
    let i = c * COARSE_COLUMNS + col;
    let threshold = (t.coarse_entries[i] & THRESHOLD_MASK) as f64;
    let alias = (t.coarse_entries[i] >> 40) as usize;
    let t32 = (bits >> 32) as f64;
    let j = if t32 < threshold || (t32 == threshold && rng.uniform() < t.coarse_prob[i] * 2f64.powi(32) - threshold) { col } else { alias };
    if j == OUTSIDE {
        outside(c, rng)
    } else {
        coarse_low(c as f64) + j as f64
    }
}

/// Poisson(8c) conditioned on lying outside the coarse table's counts (rare).
#[cold]
fn outside(c: usize, rng: &mut RowRng) -> f64 {
    let mu = COARSE_STEP * c as f64;
    let lo = coarse_low(c as f64);
    let mass = coarse_pmf(c)[OUTSIDE];
    let mut u = rng.uniform() * mass;
    for k in 0..lo as usize {
        u -= ln_pmf(mu, k as f64).exp();
        if u < 0.0 {
            return k as f64;
        }
    }
    let mut k = lo + OUTSIDE as f64;
    loop {
        let p = ln_pmf(mu, k).exp();
        u -= p;
        if u < 0.0 || p == 0.0 {
            return k;
        }
        k += 1.0;
    }
}

/// The Poisson(mu) deviate of the uniform `u` by sequential search.
fn inversion(mu: f64, u: f64) -> f64 {
    let mut p = (-mu).exp();
    let mut s = p;
    let mut k = 0.0;
    while u >= s && p > 0.0 {
        k += 1.0;
        p *= mu / k;
        s += p;
    }
    k
}

/// Poisson(mu) conditioned on k ≥ TAIL, by sequential search (rare).
#[cold]
fn tail(mu: f64, rng: &mut RowRng) -> f64 {
    let mass = pmf_with_tail(mu)[TAIL];
    let u = rng.uniform() * mass;
    let mut k = TAIL as f64;
    let mut p = (-mu + k * mu.ln() - ln_factorial(k)).exp();
    let mut s = p;
    while u >= s && p > 0.0 {
        k += 1.0;
        p *= mu / k;
        s += p;
    }
    k
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;

    #[test]
    fn alias_tables_reproduce_the_probabilities() {
        let t = tables();
        for g in 0..MEANS {
            let p = pmf_with_tail(g as f64 / GRID);
            let mut got = [0.0; COLUMNS];
            for j in 0..COLUMNS {
                let i = g * COLUMNS + j;
                let threshold = (t.entries[i] & THRESHOLD_MASK) as f64;
                // The probability the 32-bit test gives, ties included.
                let pj = t.prob[i];
                assert!(threshold <= pj * 2f64.powi(32) && pj * 2f64.powi(32) < threshold + 1.0);
                got[j] += pj / COLUMNS as f64;
                got[(t.entries[i] >> 40) as usize] += (1.0 - pj) / COLUMNS as f64;
            }
            for k in 0..COLUMNS {
                assert!((got[k] - p[k]).abs() <= 1e-15, "mean {}: P({k}) {} vs {}", g as f64 / GRID, got[k], p[k]);
            }
        }
    }

    #[test]
    fn coarse_tables_reproduce_the_probabilities() {
        let t = tables();
        for c in 1..COARSE_MEANS {
            let p = coarse_pmf(c);
            assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-14, "coarse mean {c}: {}", p.iter().sum::<f64>() - 1.0);
            let mu = COARSE_STEP * c as f64;
            for (j, &pj) in p.iter().enumerate().take(OUTSIDE) {
                let want = ln_pmf(mu, coarse_low(c as f64) + j as f64).exp();
                assert!((pj - want).abs() <= 1e-12 * want + 1e-30, "coarse mean {c}, column {j}: {pj} vs {want}");
            }
            let mut got = [0.0; COARSE_COLUMNS];
            for j in 0..COARSE_COLUMNS {
                let i = c * COARSE_COLUMNS + j;
                got[j] += t.coarse_prob[i] / COARSE_COLUMNS as f64;
                got[(t.coarse_entries[i] >> 40) as usize] += (1.0 - t.coarse_prob[i]) / COARSE_COLUMNS as f64;
            }
            for k in 0..COARSE_COLUMNS {
                assert!((got[k] - p[k]).abs() <= 1e-15, "coarse mean {c}: column {k} {} vs {}", got[k], p[k]);
            }
        }
    }

    #[test]
    fn split_sampler_probabilities() {
        let mut r = RowRng::new(5, 6, 7);
        for &mu in &[8.0f64, 10.5, 37.3, 99.9, 255.9] {
            let n = 200_000;
            let top = (mu + 12.0 * mu.sqrt() + 20.0) as usize;
            let mut hist = vec![0usize; top];
            for _ in 0..n {
                let (fine, coarse) = (r.next_u64(), r.next_u64());
                let k = sample_split(mu, fine, coarse, &mut r) as usize;
                if k < top {
                    hist[k] += 1;
                }
            }
            let p: Vec<f64> = (0..top).map(|k| ln_pmf(mu, k as f64).exp()).collect();
            let z = chi_square_z(&hist, &p, n);
            assert!(z < 4.5, "mu {mu}: χ² z-score {z:.2}");
            let mean = hist.iter().enumerate().map(|(k, &h)| k as f64 * h as f64).sum::<f64>() / n as f64;
            assert!((mean - mu).abs() < 4.5 * (mu / n as f64).sqrt(), "mu {mu}: mean {mean}");
        }
        // Both tails of a coarse table are reached, and only outside it.
        for _ in 0..200 {
            let k = outside(31, &mut r);
            assert!(k < coarse_low(31.0) || k >= coarse_low(31.0) + OUTSIDE as f64, "{k}");
        }
    }

    #[test]
    fn split_is_exact() {
        for &mu in &[0.0, 1e-300, 0.03125, 0.1, 3.999_999, 9.999_999_999] {
            let (g, d) = split(mu);
            assert_eq!(g as f64 / GRID + d, mu);
            assert!((0.0..1.0 / GRID).contains(&d));
        }
    }

    /// Pearson's χ² of counts `hist` against probabilities `p` (bins
    /// expecting fewer than 10 draws pooled), as a z-score by Wilson and
    /// Hilferty's cube-root transform.
    pub(in crate::sensor) fn chi_square_z(hist: &[usize], p: &[f64], n: usize) -> f64 {
        let (mut chi2, mut df) = (0.0, -1.0);
        let (mut pooled_h, mut pooled_e) = (0.0, 0.0);
        for (&h, &pk) in hist.iter().zip(p) {
            let e = pk * n as f64;
            if e < 10.0 {
                pooled_h += h as f64;
                pooled_e += e;
                continue;
            }
            chi2 += (h as f64 - e).powi(2) / e;
            df += 1.0;
        }
        let rest = n as f64 - hist.iter().sum::<usize>() as f64;
        pooled_h += rest;
        pooled_e += n as f64 * (1.0 - p.iter().sum::<f64>()).max(0.0);
        if pooled_e > 0.0 {
            chi2 += (pooled_h - pooled_e).powi(2) / pooled_e.max(1e-300);
            df += 1.0;
        }
        let a = 2.0 / (9.0 * df);
        ((chi2 / df).cbrt() - (1.0 - a)) / a.sqrt()
    }

    #[test]
    fn table_sampler_probabilities() {
        // The histogram against the pmf, for means on and off the grid, with
        // bits from the row generator (the chain's layout).
        let mut r = RowRng::new(11, 2, 3);
        for &mu in &[0.02, 0.5, 1.0, 2.71, 6.4, 9.97] {
            let n = 200_000;
            let mut hist = [0usize; 40];
            for _ in 0..n {
                let bits = r.next_u64();
                let k = sample(mu, bits, &mut r) as usize;
                if k < 40 {
                    hist[k] += 1;
                }
            }
            let p: Vec<f64> = (0..40).map(|k| (-mu + k as f64 * mu.ln() - ln_factorial(k as f64)).exp()).collect();
            let z = chi_square_z(&hist, &p, n);
            assert!(z < 4.5, "mu {mu}: χ² z-score {z:.2}, histogram {hist:?}");
            // And the mean, against its standard error.
            let mean = hist.iter().enumerate().map(|(k, &h)| k as f64 * h as f64).sum::<f64>() / n as f64;
            assert!((mean - mu).abs() < 4.5 * (mu / n as f64).sqrt(), "mu {mu}: mean {mean}");
        }
    }

    #[test]
    fn tail_is_reached_and_conditional() {
        let mut r = RowRng::new(1, 1, 1);
        for _ in 0..1000 {
            assert!(tail(9.5, &mut r) >= TAIL as f64);
        }
        assert_eq!(inversion(0.0, 0.999), 0.0);
    }
}
