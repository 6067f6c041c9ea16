//! The statistical checks of a run's tallies, after those MCNP prints for
//! every tally (X-5 Monte Carlo Team, MCNP manual vol. I, §2.VI.D: relative
//! error, variance of the variance, figure-of-merit stability, slope of the
//! high-score tail), plus the spread of 20 independent batches: a history
//! error can look small while the rare large scores that carry the mean
//! have not yet been drawn, and these are the signs of that.
//!
//! Tallies: the energy received (Stokes I) in all, per scattering order
//! (0, 1, 2, 3+), and within the scene's default gate. Per history x the
//! run keeps Σx, Σx² per batch, Σx³ and Σx⁴, and the largest scores, all
//! order-independent (exact sums; the largest scores as a sorted set), so
//! shards and MPI ranks merge them like the rest.

use super::exact_sum::WideSum;
use super::result::ORDER_CLASSES;
use serde::Serialize;

/// Independent batches: history i of a run is in batch i mod 20. Not runs
/// of consecutive histories: stratified emission gives consecutive
/// histories neighbouring patches of the beam, so such a batch would see
/// one part of it; every 20th history is a stratified sample of the whole
/// beam, independent of the other batches.
pub const BATCHES: usize = 20;
/// Largest history scores kept per tally, for the tail slope.
pub const TOP_SCORES: usize = 100;
/// Tallies checked: all orders, orders 0, 1, 2, 3+, the default gate.
pub const STAT_TALLIES: usize = 2 + ORDER_CLASSES;
pub const TALLY_NAMES: [&str; STAT_TALLIES] = ["received", "order 0", "order 1", "order 2", "order 3+", "default gate"];

/// Relative error a tally should reach (MCNP: 0.05 for point detectors,
/// which the local estimate is, 0.10 for other tallies).
pub const MAX_RELATIVE_ERROR: f64 = 0.05;
/// Largest variance of the variance (MCNP: 0.1).
pub const MAX_VOV: f64 = 0.1;
/// Smallest slope of the high-score tail, f(x) ∝ x^−slope (MCNP: 3, below
/// which the variance may not exist).
pub const MIN_TAIL_SLOPE: f64 = 3.0;
/// Largest ratio of the batch error to the history error: with 20 batches
/// the batch error is itself uncertain by about 16 %, so 1.5 is 3σ.
pub const MAX_BATCH_RATIO: f64 = 1.5;
/// Figure of merit of the first half against the whole run.
pub const FOM_RANGE: (f64, f64) = (0.5, 2.0);
/// Tallies carrying less than this share of the received energy are
/// reported but not checked.
pub const MIN_SHARE_CHECKED: f64 = 0.05;

/// One chunk's history statistics, in floating point (history order).
#[derive(Clone, Debug)]
pub struct ChunkStats {
    /// Batches of the run (20, or its photon count if smaller).
    batches: u64,
    /// The batch of the current history.
    batch: usize,
    /// The index that follows the current history's.
    next_index: Option<u64>,
    /// `[batch][tally][Σx, Σx²]`.
    pub batch_moments: [[[f64; 2]; STAT_TALLIES]; BATCHES],
    pub batch_photons: [u64; BATCHES],
    /// `[tally][Σx³, Σx⁴]`.
    pub high_moments: [[f64; 2]; STAT_TALLIES],
    /// The largest scores per tally, descending.
    pub top: [Vec<f64>; STAT_TALLIES],
}

impl ChunkStats {
    /// For a chunk of a run of `run_photons` photons.
    pub fn new(run_photons: u64) -> Self {
        Self {
            batches: StatSums::batch_count(run_photons) as u64,
            batch: 0,
            next_index: None,
            batch_moments: [[[0.0; 2]; STAT_TALLIES]; BATCHES],
            batch_photons: [0; BATCHES],
            high_moments: [[0.0; 2]; STAT_TALLIES],
            top: Default::default(),
        }
    }

    /// Starts history `index` of the run (every history, scoring or not).
    pub fn begin_history(&mut self, index: u64) {
        // Histories come in order within a chunk: step the batch instead
        // of dividing, and divide only where a chunk starts.
        self.batch = if self.next_index == Some(index) {
            let next = self.batch + 1;
            if next as u64 == self.batches { 0 } else { next }
        } else {
            (index % self.batches) as usize
        };
        self.next_index = Some(index + 1);
        self.batch_photons[self.batch] += 1;
    }

    /// Adds the current history's scores (J).
    pub fn add_history(&mut self, scores: &[f64; STAT_TALLIES]) {
        for (t, &x) in scores.iter().enumerate() {
            if x == 0.0 {
                continue;
            }
            let x2 = x * x;
            let m = &mut self.batch_moments[self.batch][t];
            m[0] += x;
            m[1] += x2;
            let h = &mut self.high_moments[t];
            h[0] += x2 * x;
            h[1] += x2 * x2;
            keep_top(&mut self.top[t], x);
        }
    }
}

/// Inserts `x` into the descending list `top` of at most [`TOP_SCORES`].
fn keep_top(top: &mut Vec<f64>, x: f64) {
    if top.len() == TOP_SCORES && x <= top[TOP_SCORES - 1] {
        return;
    }
    let at = top.partition_point(|&y| y.total_cmp(&x).is_ge());
    top.insert(at, x);
    top.truncate(TOP_SCORES);
}

/// The run's history statistics as order-independent sums.
#[derive(Clone, Debug, PartialEq)]
pub struct StatSums {
    /// `[batch][tally][Σx, Σx²]`, in units of the photon weight and its square.
    pub batches: Vec<[[WideSum; 2]; STAT_TALLIES]>,
    /// Photons per batch.
    pub batch_photons: Vec<u64>,
    /// `[tally][Σx³, Σx⁴]`, in units of w³ and w⁴.
    pub high_moments: [[WideSum; 2]; STAT_TALLIES],
    /// The largest scores per tally (J), descending.
    pub top: [Vec<f64>; STAT_TALLIES],
}

impl StatSums {
    pub fn new(batches: usize) -> Self {
        Self {
            batches: vec![[[WideSum::ZERO; 2]; STAT_TALLIES]; batches],
            batch_photons: vec![0; batches],
            high_moments: [[WideSum::ZERO; 2]; STAT_TALLIES],
            top: Default::default(),
        }
    }

    /// Batches of a run of `photons` photons.
    pub fn batch_count(photons: u64) -> usize {
        (BATCHES as u64).min(photons.max(1)) as usize
    }

    pub fn add_chunk(&mut self, c: &ChunkStats, w: f64) {
        let (w2, w3, w4) = (w * w, w * w * w, w * w * w * w);
        for (mine, theirs) in self.batches.iter_mut().zip(&c.batch_moments) {
            for (a, m) in mine.iter_mut().zip(theirs) {
                if m[0] != 0.0 || m[1] != 0.0 {
                    a[0].add_f64(m[0], w);
                    a[1].add_f64(m[1], w2);
                }
            }
        }
        for (a, b) in self.batch_photons.iter_mut().zip(&c.batch_photons) {
            *a += b;
        }
        for t in 0..STAT_TALLIES {
            self.high_moments[t][0].add_f64(c.high_moments[t][0], w3);
            self.high_moments[t][1].add_f64(c.high_moments[t][1], w4);
            for &x in &c.top[t] {
                keep_top(&mut self.top[t], x);
            }
        }
    }

    pub fn merge(&mut self, o: &StatSums) {
        for (a, b) in self.batches.iter_mut().zip(&o.batches) {
            for (ta, tb) in a.iter_mut().zip(b) {
                ta[0] = ta[0] + tb[0];
                ta[1] = ta[1] + tb[1];
            }
        }
        for (a, b) in self.batch_photons.iter_mut().zip(&o.batch_photons) {
            *a += b;
        }
        for (a, b) in self.high_moments.iter_mut().zip(&o.high_moments) {
            a[0] = a[0] + b[0];
            a[1] = a[1] + b[1];
        }
        for (a, b) in self.top.iter_mut().zip(&o.top) {
            for &x in b {
                keep_top(a, x);
            }
        }
    }

    /// The checks of every tally, for photon weight `w`.
    pub fn analyse(&self, w: f64) -> Statistics {
        let n: u64 = self.batch_photons.iter().sum();
        let received = self.sum(0, 0, self.batches.len(), w);
        let tallies = (0..STAT_TALLIES).map(|t| self.tally(t, w, n, received)).collect();
        Statistics { batches: self.batches.len(), photons: n, tallies }
    }

    /// Σx over batches `from..to` of tally `t`, J.
    fn sum(&self, t: usize, from: usize, to: usize, w: f64) -> f64 {
        self.batches[from..to].iter().fold(WideSum::ZERO, |a, b| a + b[t][0]).to_f64(w)
    }

    fn sum_sq(&self, t: usize, from: usize, to: usize, w: f64) -> f64 {
        self.batches[from..to].iter().fold(WideSum::ZERO, |a, b| a + b[t][1]).to_f64(w * w)
    }

    fn tally(&self, t: usize, w: f64, n: u64, received: f64) -> TallyStatistics {
        let b = self.batches.len();
        let nf = n as f64;
        let s1 = self.sum(t, 0, b, w);
        let s2 = self.sum_sq(t, 0, b, w);
        let s3 = self.high_moments[t][0].to_f64(w * w * w);
        let s4 = self.high_moments[t][1].to_f64(w * w * w * w);
        let relative_error = relative_error_of(s1, s2, nf);
        // Σ(x − x̄)⁴ / (Σ(x − x̄)²)² − 1/N, expanded in the raw moments.
        let mean = s1 / nf;
        let central2 = s2 - nf * mean * mean;
        let central4 = s4 - 4.0 * mean * s3 + 6.0 * mean * mean * s2 - 3.0 * nf * mean.powi(4);
        let vov = if central2 > 0.0 { central4 / (central2 * central2) - 1.0 / nf } else { f64::NAN };
        // Spread of the batch means, as a relative error of the total.
        let batch_error = if b >= 2 {
            let means: Vec<f64> =
                (0..b).map(|k| self.sum(t, k, k + 1, w) / self.batch_photons[k].max(1) as f64).collect();
            let m = means.iter().sum::<f64>() / b as f64;
            let var = means.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (b - 1) as f64;
            if m != 0.0 { (var / b as f64).sqrt() / m.abs() } else { f64::NAN }
        } else {
            f64::NAN
        };
        // Figure of merit ∝ 1 / (R² N): the first half of the batches (each
        // spread over the whole run) against all.
        let half = b / 2;
        let fom_ratio = if half >= 1 {
            let nh: u64 = self.batch_photons[..half].iter().sum();
            let rh = relative_error_of(self.sum(t, 0, half, w), self.sum_sq(t, 0, half, w), nh as f64);
            (relative_error * relative_error * nf) / (rh * rh * nh as f64)
        } else {
            f64::NAN
        };
        let top = &self.top[t];
        let tail_slope = tail_slope(top);
        let largest_share = if s1 > 0.0 { top.first().map_or(0.0, |x| x / s1) } else { f64::NAN };
        let share = if received > 0.0 { s1 / received } else { 0.0 };
        let checked = share >= MIN_SHARE_CHECKED && top.len() >= 2;
        let mut failed = Vec::new();
        if checked {
            if relative_error >= MAX_RELATIVE_ERROR {
                failed.push(format!("relative error {relative_error:.3} ≥ {MAX_RELATIVE_ERROR}"));
            }
            if vov >= MAX_VOV {
                failed.push(format!("variance of the variance {vov:.3} ≥ {MAX_VOV}"));
            }
            if batch_error.is_finite() && self.batches.len() >= 10 && batch_error > MAX_BATCH_RATIO * relative_error {
                failed.push(format!(
                    "the {} batches spread {:.1}× more than the history error says",
                    self.batches.len(),
                    batch_error / relative_error
                ));
            }
            if fom_ratio.is_finite() && !(FOM_RANGE.0..=FOM_RANGE.1).contains(&fom_ratio) {
                failed.push(format!("figure of merit unstable (first half against the whole run: {fom_ratio:.2})"));
            }
            if let Some(slope) = tail_slope {
                if slope < MIN_TAIL_SLOPE {
                    failed.push(format!("high-score tail slope {slope:.2} < {MIN_TAIL_SLOPE} (the variance may not exist)"));
                }
            }
        }
        TallyStatistics {
            tally: TALLY_NAMES[t].to_string(),
            sum_j: s1,
            share,
            relative_error,
            batch_relative_error: batch_error,
            vov,
            fom_ratio,
            tail_slope,
            largest_history_share: largest_share,
            checked,
            failed,
        }
    }
}

fn relative_error_of(s1: f64, s2: f64, n: f64) -> f64 {
    if s1 == 0.0 || n < 2.0 {
        return f64::NAN;
    }
    let var = (s2 - s1 * s1 / n).max(0.0) * n / (n - 1.0);
    var.sqrt() / s1.abs()
}

/// Slope of the high-score tail, f(x) ∝ x^−slope, from the Hill estimator
/// over the largest scores (at least 20 positive ones).
fn tail_slope(top: &[f64]) -> Option<f64> {
    let positive: Vec<f64> = top.iter().copied().filter(|&x| x > 0.0).collect();
    if positive.len() < 20 {
        return None;
    }
    let k = positive.len() - 1;
    let threshold = positive[k];
    let sum_log: f64 = positive[..k].iter().map(|x| (x / threshold).ln()).sum();
    if sum_log <= 0.0 {
        return None;
    }
    // Survival P(X > x) ∝ x^−α with α = k / Σ ln(x_i / x_k); the density's slope is α + 1.
    Some(1.0 + k as f64 / sum_log)
}

/// The checks of a run, for `summary.json` (`statistics`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Statistics {
    pub batches: usize,
    pub photons: u64,
    pub tallies: Vec<TallyStatistics>,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TallyStatistics {
    pub tally: String,
    pub sum_j: f64,
    /// Share of the received energy.
    pub share: f64,
    /// From the history scores.
    pub relative_error: f64,
    /// From the spread of the batches.
    pub batch_relative_error: f64,
    pub vov: f64,
    /// Figure of merit of the whole run over that of its first half.
    pub fom_ratio: f64,
    pub tail_slope: Option<f64>,
    pub largest_history_share: f64,
    /// Whether the checks apply (the tally carries enough of the light).
    pub checked: bool,
    /// The checks it failed, in words.
    pub failed: Vec<String>,
}

impl Statistics {
    /// One line per failed check, for stderr.
    pub fn warnings(&self) -> Vec<String> {
        self.tallies.iter().flat_map(|t| t.failed.iter().map(move |f| format!("tally `{}`: {f}", t.tally))).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chunk_stats(scores: &[f64], first: usize, total: usize) -> ChunkStats {
        let mut cs = ChunkStats::new(total as u64);
        for (j, &x) in scores.iter().enumerate() {
            cs.begin_history((first + j) as u64);
            cs.add_history(&[x; STAT_TALLIES]);
        }
        cs
    }

    fn sums_of(scores: &[f64], chunk: usize) -> StatSums {
        let mut s = StatSums::new(StatSums::batch_count(scores.len() as u64));
        for (c, part) in scores.chunks(chunk).enumerate() {
            s.add_chunk(&chunk_stats(part, c * chunk, scores.len()), 1.0);
        }
        s
    }

    fn lcg(n: usize) -> Vec<f64> {
        let mut s = 12345u64;
        (0..n)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((s >> 11) as f64 + 0.5) / (1u64 << 53) as f64
            })
            .collect()
    }

    #[test]
    fn well_behaved_scores_pass_and_a_heavy_tail_fails() {
        // Uniform scores: every moment finite.
        let good = sums_of(&lcg(200_000), 4096).analyse(1.0);
        let t = &good.tallies[0];
        assert!(t.failed.is_empty(), "{t:?}");
        assert!((t.relative_error - 0.577 / (200_000f64).sqrt()).abs() < 1e-4, "{t:?}");
        assert!(t.vov < 1e-4 && t.tail_slope.is_none_or(|s| s > 3.0), "{t:?}");
        // Pareto scores of density slope 2.5 (α = 1.5: the variance does not exist).
        let heavy: Vec<f64> = lcg(200_000).iter().map(|u| u.powf(-1.0 / 1.5)).collect();
        let bad = sums_of(&heavy, 4096).analyse(1.0);
        let t = &bad.tallies[0];
        assert!(t.tail_slope.is_some_and(|s| (s - 2.5).abs() < 0.6), "{t:?}");
        assert!(!t.failed.is_empty() && t.failed.iter().any(|f| f.contains("tail slope")), "{t:?}");
    }

    #[test]
    fn the_sums_do_not_depend_on_how_chunks_are_grouped() {
        let scores = lcg(50_000);
        let whole = sums_of(&scores, 1000);
        // The same chunks in two parts, merged.
        let mut a = StatSums::new(whole.batches.len());
        let mut b = StatSums::new(whole.batches.len());
        for (c, part) in scores.chunks(1000).enumerate() {
            let target = if c % 3 == 0 { &mut a } else { &mut b };
            target.add_chunk(&chunk_stats(part, c * 1000, scores.len()), 1.0);
        }
        b.merge(&a);
        assert_eq!(b, whole);
    }
}
