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

pub(super) struct PoissonTables {
    /// `[mean][column]`: threshold | alias << 40.
    pub(super) entries: Vec<u64>,
    /// `[mean][column]`: the column's own probability (for ties).
    prob: Vec<f64>,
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

fn build() -> PoissonTables {
    let mut entries = vec![0u64; MEANS * COLUMNS];
    let mut prob = vec![0.0; MEANS * COLUMNS];
    for g in 0..MEANS {
        let p = pmf_with_tail(g as f64 / GRID);
        let (pr, alias) = vose(&p);
        for j in 0..COLUMNS {
            let t = (pr[j] * 2f64.powi(32)).floor();
            entries[g * COLUMNS + j] = t as u64 | (alias[j] as u64) << 40;
            prob[g * COLUMNS + j] = pr[j];
        }
    }
    PoissonTables { entries, prob }
}

/// Alias table of `p` (sums to 1): column j gives j with probability
/// `prob[j]`, else `alias[j]` (Vose 1991).
fn vose(p: &[f64; COLUMNS]) -> ([f64; COLUMNS], [u8; COLUMNS]) {
    let n = COLUMNS as f64;
    let total: f64 = p.iter().sum();
    let mut q: [f64; COLUMNS] = std::array::from_fn(|k| p[k] * n / total);
    let mut prob = [1.0; COLUMNS];
    let mut alias: [u8; COLUMNS] = std::array::from_fn(|k| k as u8);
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
mod tests {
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
