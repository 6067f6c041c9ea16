//! The exact detector chain of one image row (`NoiseModel::Exact`), four
//! pixels at a time: Poisson photoelectrons, gamma gain, full well, read
//! noise and conversion to counts, with the statistics of `docs/sensor.md`.
//!
//! Every stage runs the common case of its sampler in vector lanes
//! ([`Lanes`]) and hands the few lanes that its fast path cannot decide to
//! the scalar samplers of `noise` / `poisson_table`, which finish them
//! exactly from the same random bits (a rejection sampler is never
//! restarted on a candidate it has not rejected, so nothing is biased). A
//! stage draws random numbers only for vectors that hold a pixel it
//! concerns. A row runs in blocks of 64 pixels: stages 1–2 over the block,
//! then 3–4, per vector of four pixels:
//!
//! 1. **Poisson, μ < 256**: alias tables on a grid of means and the
//!    superposition of Poisson variables (`poisson_table`), one draw below
//!    μ = 8, two above.
//! 2. **Poisson, μ ≥ 256**: Hörmann's transformed rejection with squeeze
//!    (PTRS, Hörmann 1993), two draws; the squeeze decides most candidates,
//!    the exact log test (`lanes::ln`) the others. The candidates the squeeze
//!    leaves open (≈ 1 in 5) wait in a list of the row's block of 64 pixels
//!    and are tested four at a time, whichever vectors they came from;
//!    rejected ones draw new candidates there (up to 8 rounds, then scalar
//!    code).
//! 3. **Gain**, n ≥ 1: Marsaglia & Tsang (2000) for Gamma(n/(F − 1)), a
//!    ziggurat normal and a uniform per candidate. Their squeeze
//!    `u < 1 − 0.0331 x⁴` and a tighter one for large shapes
//!    ([`TIGHT_SQUEEZE_SLACK`]) first; then, instead of `ln u < B`, the bounds
//!    `ln u ≤ u − 1` (accept when `u − 1 < B`) and, for B ≤ 0, `e^B ≤ 1 + B +
//!    B²/2` (reject when `u ≥ 1 + B + B²/2`), which leave a band of width
//!    ≈ B²/2 to the exact scalar test. Normals outside their ziggurat
//!    layer, shapes below 1 and rejections go to scalar code.
//! 4. **Read-out**: full well, ziggurat read noise, counts.
//!
//! The random numbers of a row come from [`row_words`]: four xoshiro256++
//! lanes for the vector code and one scalar [`RowRng`] for the scalar
//! finishing, drawn in a fixed order, so a row is a pure function of (seed,
//! frame id, row, energies). Both backends (AVX2 and portable) give the
//! same bits.

#![allow(clippy::neg_cmp_op_on_partial_ord)] // `!(x > 0.0)` is meant: it is true for NaN.

use super::lanes::{ln, unit_open, LaneRng, Lanes, Portable, LANES};
use super::noise::{ln_factorial_table, row_words, ziggurat, RowRng, ROW_WORDS};
use super::poisson_table::{
    self, coarse_low, PoissonTables, COARSE_COLUMNS, COARSE_COLUMN_MASK, COARSE_MEANS, COARSE_STEP, COLUMNS, COLUMN_MASK, DELTA_BITS, GRID, MEANS, OUTSIDE, TABLE_MU_MAX,
    TAIL, THRESHOLD_MASK,
};

/// Largest mean the chain takes, 2⁶⁰ primary electrons (far beyond any
/// full well; it keeps every count an exact whole f64).
pub(super) const MU_CAP: f64 = 1_152_921_504_606_846_976.0;

/// The detector constants of one frame.
#[derive(Clone, Copy, Debug)]
pub(super) struct ChainParams {
    /// Photoelectrons per joule.
    pub(super) pe_per_j: f64,
    /// Dark electrons in the gate.
    pub(super) dark_e: f64,
    pub(super) gain: f64,
    /// Gamma shape per primary electron, 1/(F − 1); 0 when F = 1.
    pub(super) shape_per_e: f64,
    /// Gamma scale, G·(F − 1).
    pub(super) gamma_scale: f64,
    pub(super) full_well_e: f64,
    pub(super) read_noise_e: f64,
    pub(super) counts_per_e: f64,
    pub(super) black_level_counts: f64,
}

/// Counts of one row: `out[i]` from the gated energy `energy[i]` (J).
pub(super) fn exact_row(p: &ChainParams, energy: &[f64], out: &mut [f64], seed: u64, frame_id: u64, row: u64) {
    let words = row_words(seed, frame_id, row);
    #[cfg(target_arch = "x86_64")]
    if let Some(v) = super::lanes::Avx2::detect() {
        #[target_feature(enable = "avx2")]
        fn avx2(v: super::lanes::Avx2, p: &ChainParams, energy: &[f64], out: &mut [f64], words: &[u64; ROW_WORDS]) {
            run(v, p, energy, out, words)
        }
        // SAFETY: `v` exists only on a CPU with AVX2.
        unsafe { avx2(v, p, energy, out, &words) };
        return;
    }
    run(Portable, p, energy, out, &words)
}

/// [`exact_row`] on the portable backend whatever the CPU (tests).
#[cfg(test)]
pub(super) fn exact_row_portable(p: &ChainParams, energy: &[f64], out: &mut [f64], seed: u64, frame_id: u64, row: u64) {
    run(Portable, p, energy, out, &row_words(seed, frame_id, row))
}

/// The tables a row reads (looked up once per row, not per vector).
struct Tables {
    poisson: &'static PoissonTables,
    ziggurat_x: &'static [f64; 129],
    ln_factorial: &'static [f64; 256],
}

/// Pixels per block of a row: its stages run block by block, so that the
/// PTRS candidates that its squeeze leaves open can wait in a stack list
/// and be tested four at a time (see [`Pending`]).
const BLOCK: usize = 64;

#[inline(always)]
fn run<V: Lanes>(v: V, p: &ChainParams, energy: &[f64], out: &mut [f64], words: &[u64; ROW_WORDS]) {
    assert_eq!(energy.len(), out.len(), "one count per energy");
    let mut lanes = LaneRng::new(v, words[..16].try_into().expect("16 lane words"));
    let mut rng = RowRng::from_words(words);
    let t = Tables { poisson: poisson_table::tables(), ziggurat_x: &ziggurat().x, ln_factorial: ln_factorial_table() };
    for (e, o) in energy.chunks(BLOCK).zip(out.chunks_mut(BLOCK)) {
        // Stages 1–2: photoelectrons into `o`, the open PTRS candidates into `pending`.
        let mut pending = Pending::new();
        for i in (0..e.len()).step_by(LANES) {
            let (energy, real) = load_padded(v, &e[i..]);
            let n = photoelectrons(v, p, &t, energy, real, &mut lanes, &mut rng, &mut pending, i);
            store_padded(v, n, &mut o[i..]);
        }
        pending.resolve(v, &t, o, &mut lanes, &mut rng);
        // Stages 3–4: gain and read-out, from the photoelectrons in `o`.
        for i in (0..o.len()).step_by(LANES) {
            let (n, real) = load_padded(v, &o[i..]);
            let charge = gain(v, p, &t, n, real, &mut lanes, &mut rng);
            let counts = read_out(v, p, &t, charge, real, &mut lanes, &mut rng);
            store_padded(v, counts, &mut o[i..]);
        }
    }
}

/// The first four values of `x` (fewer at its end: zeros after them) and
/// the mask of the lanes that hold values.
#[inline(always)]
fn load_padded<V: Lanes>(v: V, x: &[f64]) -> (V::F, u32) {
    if x.len() >= LANES {
        return (v.load(x[..LANES].try_into().expect("four lanes")), 0xf);
    }
    let mut q = [0.0; LANES];
    q[..x.len()].copy_from_slice(x);
    (v.load(&q), (1 << x.len()) - 1)
}

/// Stores the lanes of `x` that `out` has room for (at most four).
#[inline(always)]
fn store_padded<V: Lanes>(v: V, x: V::F, out: &mut [f64]) {
    if out.len() >= LANES {
        v.store(x, (&mut out[..LANES]).try_into().expect("four lanes"));
        return;
    }
    let mut q = [0.0; LANES];
    v.store(x, &mut q);
    let k = out.len();
    out.copy_from_slice(&q[..k]);
}

/// Photoelectrons of four pixels from their energies; `real` marks the
/// lanes that are pixels (the others are padding: computed, never finished
/// in scalar code nor left pending). Lanes whose PTRS candidate is still
/// open go to `pending` (their value here is a placeholder).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn photoelectrons<V: Lanes>(
    v: V,
    p: &ChainParams,
    t: &Tables,
    energy: V::F,
    real: u32,
    lanes: &mut LaneRng<V>,
    rng: &mut RowRng,
    pending: &mut Pending,
    first: usize,
) -> V::F {
    let m = v.add(v.mul(energy, v.splat(p.pe_per_j)), v.splat(p.dark_e));
    // NaN and negative means give no electrons.
    let zero = v.splat(0.0);
    let mu = v.select(v.lt(zero, m), v.select(v.lt(m, v.splat(MU_CAP)), m, v.splat(MU_CAP)), zero);
    poisson(v, t, mu, real, lanes, rng, pending, first)
}

/// PTRS candidates that its squeeze did not decide, of the pixels of one
/// block: their exact tests and the rejected lanes' new candidates run
/// four candidates at a time, whichever vectors they came from (a vector
/// of four pixels has an open candidate about half of the time, a pixel
/// about one time in five).
struct Pending {
    len: usize,
    /// Pixel index in the block.
    at: [usize; BLOCK],
    mu: [f64; BLOCK],
    k: [f64; BLOCK],
    us: [f64; BLOCK],
    vv: [f64; BLOCK],
}

/// Rounds of new candidates in lanes before the scalar code finishes a pixel.
const PTRS_LANE_ROUNDS: usize = 8;

impl Pending {
    #[inline(always)]
    fn new() -> Self {
        Pending { len: 0, at: [0; BLOCK], mu: [0.0; BLOCK], k: [0.0; BLOCK], us: [0.0; BLOCK], vv: [0.0; BLOCK] }
    }

    /// Adds the lanes of `open` (first pixel of the vector: `first`).
    #[inline(always)]
    fn push<V: Lanes>(&mut self, v: V, open: u32, first: usize, mu: V::F, c: &PtrsCandidate<V>) {
        let (mu, k, us, vv) = (store_f(v, mu), store_f(v, c.k), store_f(v, c.us), store_f(v, c.vv));
        let mut open = open;
        while open != 0 {
            let l = open.trailing_zeros() as usize;
            let j = self.len;
            self.at[j] = first + l;
            (self.mu[j], self.k[j], self.us[j], self.vv[j]) = (mu[l], k[l], us[l], vv[l]);
            self.len += 1;
            open &= open - 1;
        }
    }

    /// Decides every pending candidate, writing the accepted counts into
    /// `n` (the block's photoelectrons): exact tests four at a time, new
    /// candidates for the rejected ones (kept, in order, at the front of
    /// the list when their squeeze does not decide them either).
    #[inline(always)]
    fn resolve<V: Lanes>(&mut self, v: V, t: &Tables, n: &mut [f64], lanes: &mut LaneRng<V>, rng: &mut RowRng) {
        for _ in 0..PTRS_LANE_ROUNDS {
            if self.len == 0 {
                return;
            }
            let mut kept = 0;
            for i in (0..self.len).step_by(LANES) {
                let real = if self.len - i >= LANES { 0xf } else { (1u32 << (self.len - i)) - 1 };
                // Padding lanes repeat the first candidate of the group.
                let lane = |x: &[f64; BLOCK]| -> [f64; LANES] { std::array::from_fn(|l| x[if real >> l & 1 == 1 { i + l } else { i }]) };
                let mu = v.load(&lane(&self.mu));
                let consts = PtrsConsts::new(v, mu);
                let old = PtrsCandidate { k: v.load(&lane(&self.k)), us: v.load(&lane(&self.us)), vv: v.load(&lane(&self.vv)), squeeze: v.lt(mu, v.splat(0.0)) };
                let accepted = v.bits(ptrs_exact(v, t, &consts, mu, &old, real)) & real;
                let rejected = !accepted & real;
                let new = if rejected != 0 {
                    let (bu, bv) = (lanes.next(v), lanes.next(v));
                    Some(ptrs_candidate(v, &consts, mu, bu, bv))
                } else {
                    None
                };
                let (ko, kn) = (store_f(v, old.k), new.as_ref().map(|c| store_f(v, c.k)));
                let new_open = new.as_ref().map_or(0, |c| !v.bits(c.squeeze) & rejected);
                let (nus, nvv) = match &new {
                    Some(c) => (store_f(v, c.us), store_f(v, c.vv)),
                    None => ([0.0; LANES], [0.0; LANES]),
                };
                for l in 0..LANES {
                    if real >> l & 1 == 0 {
                        continue;
                    }
                    let at = self.at[i + l];
                    if accepted >> l & 1 == 1 {
                        n[at] = ko[l];
                    } else if new_open >> l & 1 == 0 {
                        n[at] = kn.expect("a new candidate for a rejected lane")[l];
                    } else {
                        // `kept ≤ i + l`: the front of the list is free.
                        let mu = self.mu[i + l];
                        self.at[kept] = at;
                        (self.mu[kept], self.k[kept], self.us[kept], self.vv[kept]) = (mu, kn.expect("a new candidate")[l], nus[l], nvv[l]);
                        kept += 1;
                    }
                }
            }
            self.len = kept;
        }
        finish_pending(self, n, rng);
    }
}

/// Candidates still open after [`PTRS_LANE_ROUNDS`] rounds: new draws in scalar code.
#[cold]
#[inline(never)]
fn finish_pending(p: &mut Pending, n: &mut [f64], rng: &mut RowRng) {
    for j in 0..p.len {
        n[p.at[j]] = rng.poisson(p.mu[j]);
    }
    p.len = 0;
}

#[inline(always)]
fn store_u<V: Lanes>(v: V, x: V::U) -> [u64; LANES] {
    let mut o = [0; LANES];
    v.u_store(x, &mut o);
    o
}

#[inline(always)]
fn store_f<V: Lanes>(v: V, x: V::F) -> [f64; LANES] {
    let mut o = [0.0; LANES];
    v.store(x, &mut o);
    o
}

/// Stages 1 and 2: photoelectrons of means `mu`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn poisson<V: Lanes>(v: V, t: &Tables, mu: V::F, real: u32, lanes: &mut LaneRng<V>, rng: &mut RowRng, pending: &mut Pending, first: usize) -> V::F {
    let small = v.lt(mu, v.splat(TABLE_MU_MAX));
    let small_bits = v.bits(small) & real;
    let large_bits = !v.bits(small) & real;
    let mut n = v.splat(0.0);
    if small_bits != 0 {
        // μ = 8c + r: Poisson(8c) from the coarse table (when c ≥ 1), Poisson(r) from the fine one.
        let c = v.floor(v.mul(mu, v.splat(1.0 / COARSE_STEP)));
        let r = v.sub(mu, v.mul(c, v.splat(COARSE_STEP)));
        let fine_bits = lanes.next(v);
        let (mut k, mut ok) = poisson_table_lanes(v, t.poisson, r, fine_bits);
        let mid = v.and(small, v.le(v.splat(1.0), c));
        let mut coarse_bits = v.u_splat(0);
        if v.bits(mid) & real != 0 {
            coarse_bits = lanes.next(v);
            let (kc, okc) = coarse_lanes(v, t.poisson, c, coarse_bits);
            k = v.add(k, v.select(mid, kc, v.splat(0.0)));
            ok = v.and(ok, v.or(okc, v.and_not(small, mid)));
        }
        n = v.select(small, k, n);
        let failed = !v.bits(ok) & small_bits;
        if failed != 0 {
            n = v.load(&finish_small(store_f(v, n), store_f(v, mu), store_u(v, fine_bits), store_u(v, coarse_bits), failed, rng));
        }
    }
    if large_bits != 0 {
        // A candidate the squeeze leaves open waits in `pending`, to be
        // tested with open candidates of other vectors.
        let consts = PtrsConsts::new(v, mu);
        let (bu, bv) = (lanes.next(v), lanes.next(v));
        let c = ptrs_candidate(v, &consts, mu, bu, bv);
        n = v.select(small, n, c.k);
        let open = !v.bits(c.squeeze) & large_bits;
        if open != 0 {
            pending.push(v, open, first, mu, &c);
        }
    }
    n
}

/// The fine table in lanes (see `poisson_table` for the bits), for means
/// `mu < 10`: the count and whether the draw's bits alone decided it.
#[inline(always)]
fn poisson_table_lanes<V: Lanes>(v: V, t: &PoissonTables, mu: V::F, bits: V::U) -> (V::F, V::M) {
    let one = v.splat(1.0);
    let y = v.mul(mu, v.splat(GRID));
    let g = v.floor(y);
    let delta = v.mul(v.sub(y, g), v.splat(1.0 / GRID));
    // Lanes of larger means (their result is not used) read grid point 0.
    let g = v.select(v.lt(g, v.splat(MEANS as f64)), g, v.splat(0.0));
    let col = v.small_to_f(v.u_and(bits, v.u_splat(COLUMN_MASK)));
    let entry = v.gather_u(&t.entries, v.add(v.mul(g, v.splat(COLUMNS as f64)), col));
    let threshold = v.small_to_f(v.u_and(entry, v.u_splat(THRESHOLD_MASK)));
    let alias = v.small_to_f(v.u_shr::<40>(entry));
    let t32 = v.small_to_f(v.u_shr::<32>(bits));
    let below = v.lt(t32, threshold);
    let decided = v.or(below, v.lt(threshold, t32));
    let k = v.select(below, col, alias);
    let delta_bits = v.small_to_f(v.u_and(v.u_shr::<5>(bits), v.u_splat((1 << DELTA_BITS) - 1)));
    let delta_zero = v.le(v.add(delta_bits, one), v.mul(v.sub(one, delta), v.splat((1u64 << DELTA_BITS) as f64)));
    (k, v.and(v.and(decided, delta_zero), v.lt(k, v.splat(TAIL as f64))))
}

/// The coarse table in lanes: Poisson(8c) for whole `1 ≤ c < 32`, and whether decided.
#[inline(always)]
fn coarse_lanes<V: Lanes>(v: V, t: &PoissonTables, c: V::F, bits: V::U) -> (V::F, V::M) {
    let c = v.select(v.lt(c, v.splat(COARSE_MEANS as f64)), c, v.splat(0.0));
    let col = v.small_to_f(v.u_and(bits, v.u_splat(COARSE_COLUMN_MASK)));
    let entry = v.gather_u(&t.coarse_entries, v.add(v.mul(c, v.splat(COARSE_COLUMNS as f64)), col));
    let threshold = v.small_to_f(v.u_and(entry, v.u_splat(THRESHOLD_MASK)));
    let alias = v.small_to_f(v.u_shr::<40>(entry));
    let t32 = v.small_to_f(v.u_shr::<32>(bits));
    let below = v.lt(t32, threshold);
    let decided = v.or(below, v.lt(threshold, t32));
    let j = v.select(below, col, alias);
    // coarse_low(c) = max(0, 8c − 63).
    let lo = v.sub(v.mul(c, v.splat(COARSE_STEP)), v.splat(63.0));
    let lo = v.select(v.lt(v.splat(0.0), lo), lo, v.splat(0.0));
    debug_assert_eq!(coarse_low(2.0), 0.0);
    (v.add(lo, j), v.and(decided, v.lt(j, v.splat(OUTSIDE as f64))))
}

#[cold]
#[inline(never)]
fn finish_small(mut n: [f64; LANES], mu: [f64; LANES], fine: [u64; LANES], coarse: [u64; LANES], mut failed: u32, rng: &mut RowRng) -> [f64; LANES] {
    while failed != 0 {
        let l = failed.trailing_zeros() as usize;
        n[l] = poisson_table::sample_split(mu[l], fine[l], coarse[l], rng);
        failed &= failed - 1;
    }
    n
}

/// ln k! in lanes for whole `0 ≤ k < 2⁵²`: the table below 256, Stirling's
/// series above (as `noise::ln_factorial`); `lanes` marks the lanes that count.
#[inline(always)]
fn ln_factorial_lanes<V: Lanes>(v: V, table: &[f64; 256], k: V::F, lanes: u32) -> V::F {
    let in_table = v.lt(k, v.splat(256.0));
    let table = v.gather(table, v.select(in_table, k, v.splat(0.0)));
    if v.bits(in_table) & lanes == lanes {
        return table;
    }
    let x = v.add(k, v.splat(1.0));
    let inv = v.div(v.splat(1.0), x);
    let inv2 = v.mul(inv, inv);
    let series = v.mul(inv, v.sub(v.splat(1.0 / 12.0), v.mul(inv2, v.sub(v.splat(1.0 / 360.0), v.div(inv2, v.splat(1260.0))))));
    let stirling = v.add(v.add(v.sub(v.mul(v.sub(x, v.splat(0.5)), ln(v, x)), x), v.splat(0.918_938_533_204_672_8)), series);
    v.select(in_table, table, stirling)
}

/// The per-mean constants of PTRS (Hörmann 1993, "The transformed
/// rejection method for generating Poisson random variables", constants as
/// in his paper and in `RowRng::poisson`), computed once per vector and
/// shared by its candidates.
struct PtrsConsts<V: Lanes> {
    b: V::F,
    a: V::F,
    vr: V::F,
}

impl<V: Lanes> PtrsConsts<V> {
    #[inline(always)]
    fn new(v: V, mu: V::F) -> Self {
        let slam = v.sqrt(mu);
        let b = v.add(v.splat(0.931), v.mul(v.splat(2.53), slam));
        let a = v.add(v.splat(-0.059), v.mul(v.splat(0.02483), b));
        let vr = v.sub(v.splat(0.9277), v.div(v.splat(3.6224), v.sub(b, v.splat(2.0))));
        PtrsConsts { b, a, vr }
    }
}

/// One PTRS candidate in lanes, with what its exact test needs.
struct PtrsCandidate<V: Lanes> {
    k: V::F,
    us: V::F,
    vv: V::F,
    /// Accepted by the squeeze.
    squeeze: V::M,
}

/// Stage 2 in lanes: a PTRS candidate from the draws `bu`, `bv`.
#[inline(always)]
fn ptrs_candidate<V: Lanes>(v: V, p: &PtrsConsts<V>, mu: V::F, bu: V::U, bv: V::U) -> PtrsCandidate<V> {
    let (a, b) = (p.a, p.b);
    let u = v.sub(v.unit_open(bu), v.splat(0.5));
    let vv = v.unit_open(bv);
    let us = v.sub(v.splat(0.5), v.abs(u));
    let k = v.floor(v.add(v.add(v.mul(v.add(v.div(v.mul(v.splat(2.0), a), us), b), u), mu), v.splat(0.43)));
    let squeeze = v.and(v.le(v.splat(0.07), us), v.le(vv, p.vr));
    PtrsCandidate { k, us, vv, squeeze }
}

/// PTRS's exact test of candidates the squeeze did not accept: ln(v · α⁻¹ /
/// (a/us² + b)) ≤ −μ + k ln μ − ln k!; `lanes` marks the lanes that count.
#[inline(always)]
fn ptrs_exact<V: Lanes>(v: V, t: &Tables, p: &PtrsConsts<V>, mu: V::F, c: &PtrsCandidate<V>, lanes: u32) -> V::M {
    let (a, b, k, us, vv) = (p.a, p.b, c.k, c.us, c.vv);
    let k_ok = v.le(v.splat(0.0), k);
    let quick_reject = v.and(v.lt(us, v.splat(0.013)), v.lt(us, vv));
    let kc = v.select(k_ok, k, v.splat(0.0));
    let inv_alpha = v.add(v.splat(1.1239), v.div(v.splat(1.1328), v.sub(b, v.splat(3.4))));
    let lhs = ln(v, v.div(v.mul(vv, inv_alpha), v.add(v.div(a, v.mul(us, us)), b)));
    let rhs = v.sub(v.sub(v.mul(kc, ln(v, mu)), mu), ln_factorial_lanes(v, t.ln_factorial, kc, lanes));
    v.or(c.squeeze, v.and_not(v.and(k_ok, v.le(lhs, rhs)), quick_reject))
}

/// The ziggurat's fast path in lanes (as `RowRng::normal_from`): the
/// deviate and whether it is final.
#[inline(always)]
fn normal_lanes<V: Lanes>(v: V, edges: &[f64; 129], bits: V::U) -> (V::F, V::M) {
    let x = v.mul(v.unit(bits), v.gather_7bit::<0>(edges, bits));
    let inside = v.lt(x, v.gather_7bit::<1>(edges, bits));
    // Bit 7 → the sign bit.
    let sign = v.u_shl::<56>(v.u_and(bits, v.u_splat(0x80)));
    (v.f_of_bits(v.u_xor(v.bits_of_f(x), sign)), inside)
}

/// Stage 3: the charge after the gain.
#[inline(always)]
fn gain<V: Lanes>(v: V, p: &ChainParams, t: &Tables, n: V::F, real: u32, lanes: &mut LaneRng<V>, rng: &mut RowRng) -> V::F {
    if !(p.shape_per_e > 0.0) {
        // F = 1: a noiseless gain.
        return v.mul(n, v.splat(p.gain));
    }
    let one = v.splat(1.0);
    let lit = v.le(one, n);
    let lit_bits = v.bits(lit) & real;
    if lit_bits == 0 {
        return v.splat(0.0);
    }
    let shape = v.mul(n, v.splat(p.shape_per_e));
    let (bz, bu) = (lanes.next(v), lanes.next(v));
    let d = v.sub(shape, v.splat(1.0 / 3.0));
    let c = v.div(one, v.sqrt(v.mul(v.splat(9.0), d)));
    let (x, inside) = normal_lanes(v, t.ziggurat_x, bz);
    let t = v.add(one, v.mul(c, x));
    let cube = v.mul(v.mul(t, t), t);
    let u = v.unit_open(bu);
    let x2 = v.mul(x, x);
    let candidate = v.and(v.and(inside, v.le(one, shape)), v.lt(v.splat(0.0), t));
    let x4 = v.mul(x2, x2);
    let squeeze = v.lt(u, v.sub(one, v.mul(v.splat(0.0331), x4)));
    // A squeeze that tightens as the shape grows (derivation in the
    // comment of `TIGHT_SQUEEZE_SLACK`): accept when t ≥ ½ and
    // u − 1 < −k c² x⁴ − slack · x², k = 1/12 for t ≥ 1, 1/6 below.
    let tight = tight_squeeze(v, c, t, x2, x4, u);
    let mut ok = v.and(candidate, v.or(squeeze, tight));
    if v.bits(v.and_not(candidate, ok)) & lit_bits != 0 {
        // B = x²/2 + d(1 − v + ln v); ln u ≤ u − 1 < B accepts.
        let bound = v.add(v.mul(v.splat(0.5), x2), v.mul(d, v.add(v.sub(one, cube), ln(v, cube))));
        ok = v.or(ok, v.and(candidate, v.lt(v.sub(u, one), bound)));
    }
    let charge = v.select(ok, v.mul(v.mul(d, cube), v.splat(p.gamma_scale)), v.splat(0.0));
    let failed = !v.bits(ok) & lit_bits;
    if failed != 0 {
        return v.load(&finish_gain(p, store_f(v, charge), store_f(v, shape), store_u(v, bz), store_u(v, bu), failed, rng));
    }
    charge
}

/// The second squeeze of the gamma stage. Marsaglia & Tsang (2000, eq. 2
/// and their acceptance test) accept x when ln u < f(x) = x²/2 + d(1 − v +
/// ln v), v = t³, t = 1 + cx, c = 1/√(9d). With s = t − 1, Taylor's bounds
/// ln(1 + s) ≥ s − s²/2 + s³/3 − s⁴/4 (s ≥ 0) and ≥ s − s²/2 + s³/3 −
/// s⁴/(4t) (−1 < s < 0, from the geometric bound of the series' tail) give
/// 1 − v + ln v ≥ −9s²/2 − 3s⁴/(4·min(1, t)); the s² term cancels x²/2
/// because 9dc² = 1, so f(x) ≥ −(3/4)·d·c⁴x⁴/min(1, t) = −c²x⁴/(12·min(1, t)),
/// i.e. ≥ −c²x⁴/12 for t ≥ 1 and ≥ −c²x⁴/6 for ½ ≤ t < 1. Since ln u ≤ u − 1,
/// u − 1 below that bound accepts. The slack covers the rounding of
/// 9dc² − 1 (a few ulp, times x²/2), so the squeeze never accepts what the
/// exact test would reject. Failing it costs ≈ c²/2 of the draws (MT's own
/// squeeze: ≈ 10 % whatever the shape).
const TIGHT_SQUEEZE_SLACK: f64 = 1e-15;

/// The squeeze of [`TIGHT_SQUEEZE_SLACK`]: true where it accepts.
#[inline(always)]
fn tight_squeeze<V: Lanes>(v: V, c: V::F, t: V::F, x2: V::F, x4: V::F, u: V::F) -> V::M {
    let one = v.splat(1.0);
    let k = v.select(v.le(one, t), v.splat(1.0 / 12.0), v.splat(1.0 / 6.0));
    let bound = v.add(v.mul(v.mul(k, v.mul(c, c)), x4), v.mul(v.splat(TIGHT_SQUEEZE_SLACK), x2));
    v.and(v.le(v.splat(0.5), t), v.lt(v.sub(u, one), v.sub(v.splat(0.0), bound)))
}

#[cold]
#[inline(never)]
fn finish_gain(p: &ChainParams, mut charge: [f64; LANES], shape: [f64; LANES], bz: [u64; LANES], bu: [u64; LANES], mut failed: u32, rng: &mut RowRng) -> [f64; LANES] {
    while failed != 0 {
        let l = failed.trailing_zeros() as usize;
        charge[l] = gamma_from(rng, shape[l], bz[l], bu[l]) * p.gamma_scale;
        failed &= failed - 1;
    }
    charge
}

/// Gamma(shape) whose first Marsaglia–Tsang candidate is the normal of the
/// draw `bz` and the uniform of `bu` (shapes below 1: `RowRng::gamma`).
fn gamma_from(rng: &mut RowRng, shape: f64, bz: u64, bu: u64) -> f64 {
    if shape < 1.0 {
        return rng.gamma(shape);
    }
    let d = shape - 1.0 / 3.0;
    let c = 1.0 / (9.0 * d).sqrt();
    let mut x = rng.normal_from(bz);
    let mut u = unit_open(bu);
    loop {
        let t = 1.0 + c * x;
        if t > 0.0 {
            let cube = t * t * t;
            let x2 = x * x;
            if u < 1.0 - 0.0331 * x2 * x2 || u.ln() < 0.5 * x2 + d * (1.0 - cube + cube.ln()) {
                return d * cube;
            }
        }
        x = rng.normal();
        u = rng.uniform_open();
    }
}

/// Stage 4: full well, read noise, counts.
#[inline(always)]
fn read_out<V: Lanes>(v: V, p: &ChainParams, t: &Tables, charge: V::F, real: u32, lanes: &mut LaneRng<V>, rng: &mut RowRng) -> V::F {
    let well = v.splat(p.full_well_e);
    let e = v.select(v.lt(charge, well), charge, well);
    let (cpe, black) = (v.splat(p.counts_per_e), v.splat(p.black_level_counts));
    if !(p.read_noise_e > 0.0) {
        return v.add(v.mul(e, cpe), black);
    }
    let bits = lanes.next(v);
    let (z, inside) = normal_lanes(v, t.ziggurat_x, bits);
    let counts = v.add(v.mul(v.add(e, v.mul(v.splat(p.read_noise_e), z)), cpe), black);
    let failed = !v.bits(inside) & real;
    if failed != 0 {
        return v.load(&finish_read(p, store_f(v, counts), store_f(v, e), store_u(v, bits), failed, rng));
    }
    counts
}

#[cold]
#[inline(never)]
fn finish_read(p: &ChainParams, mut counts: [f64; LANES], e: [f64; LANES], bits: [u64; LANES], mut failed: u32, rng: &mut RowRng) -> [f64; LANES] {
    while failed != 0 {
        let l = failed.trailing_zeros() as usize;
        counts[l] = (e[l] + p.read_noise_e * rng.normal_from(bits[l])) * p.counts_per_e + p.black_level_counts;
        failed &= failed - 1;
    }
    counts
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> ChainParams {
        ChainParams {
            pe_per_j: 1.0,
            dark_e: 0.0,
            gain: 200.0,
            shape_per_e: 1.0 / 0.6,
            gamma_scale: 200.0 * 0.6,
            full_well_e: 1e5,
            read_noise_e: 8.0,
            counts_per_e: 1.0 / 25.0,
            black_level_counts: 3.0,
        }
    }

    /// Means from 0 to 10⁴, every regime of every stage.
    fn energies(w: usize) -> Vec<f64> {
        (0..w).map(|i| if i % 7 == 0 { 0.0 } else { 1e-3 * 1.21f64.powi((i % 61) as i32) }).collect()
    }

    #[test]
    fn ln_factorial_lanes_matches_scalar() {
        for k in [0.0, 1.0, 5.0, 255.0, 256.0, 1000.0, 123_456.0, 1e12] {
            let got = ln_factorial_lanes(Portable, ln_factorial_table(), [k; LANES], 0xf)[0];
            let want = crate::sensor::noise::ln_factorial(k);
            assert!((got - want).abs() <= 1e-13 * want.abs().max(1.0), "{k}: {got} vs {want}");
        }
    }

    /// Counts = photoelectrons: noiseless unit gain, no read noise.
    fn counter() -> ChainParams {
        ChainParams {
            pe_per_j: 1.0,
            dark_e: 0.0,
            gain: 1.0,
            shape_per_e: 0.0,
            gamma_scale: 0.0,
            full_well_e: f64::INFINITY,
            read_noise_e: 0.0,
            counts_per_e: 1.0,
            black_level_counts: 0.0,
        }
    }

    #[test]
    fn poisson_lanes_at_means_off_the_grid() {
        // Every Poisson path of the lanes (fine table with δ > 0, coarse +
        // fine, PTRS) against the pmf by χ², and the mean.
        use crate::sensor::noise::ln_factorial;
        use crate::sensor::poisson_table::tests::chi_square_z;
        let p = counter();
        let w = 1001;
        for &mu in &[0.37f64, 2.71, 9.99, 37.3, 150.7, 411.5, 3000.5] {
            let e = vec![mu; w];
            let mut out = vec![0.0; w];
            let top = (mu + 12.0 * mu.sqrt() + 20.0) as usize;
            let mut hist = vec![0usize; top];
            let rows = 200;
            for row in 0..rows {
                exact_row(&p, &e, &mut out, 3, 1, row);
                for &k in &out {
                    assert_eq!(k, k.floor(), "whole counts");
                    if (k as usize) < top {
                        hist[k as usize] += 1;
                    }
                }
            }
            let n = rows as usize * w;
            let pmf: Vec<f64> = (0..top).map(|k| (-mu + k as f64 * mu.ln() - ln_factorial(k as f64)).exp()).collect();
            let z = chi_square_z(&hist, &pmf, n);
            assert!(z < 4.5, "mu {mu}: χ² z-score {z:.2}");
            let mean = hist.iter().enumerate().map(|(k, &h)| k as f64 * h as f64).sum::<f64>() / n as f64;
            assert!((mean - mu).abs() < 4.5 * (mu / n as f64).sqrt(), "mu {mu}: mean {mean}");
        }
    }

    #[test]
    fn tight_gamma_squeeze_accepts_only_what_the_exact_test_accepts() {
        // Marsaglia–Tsang candidates at shapes from 1 to 10⁶: wherever the
        // squeeze accepts, ln u < f(x) must hold (the squeeze is a bound,
        // not an approximation), and it must accept most candidates.
        let mut r = RowRng::new(21, 0, 0);
        for &shape in &[1.0f64, 1.667, 3.3, 10.0, 83.0, 1e3, 5e4, 1e6] {
            let d = shape - 1.0 / 3.0;
            let c = 1.0 / (9.0 * d).sqrt();
            let (mut accepted, n) = (0usize, 200_000);
            for _ in 0..n {
                let x = r.normal();
                let u = r.uniform_open();
                let t = 1.0 + c * x;
                let x2 = x * x;
                if Portable.bits(tight_squeeze(Portable, [c; LANES], [t; LANES], [x2; LANES], [x2 * x2; LANES], [u; LANES])) & 1 == 0 {
                    continue;
                }
                accepted += 1;
                let cube = t * t * t;
                assert!(u.ln() < 0.5 * x2 + d * (1.0 - cube + cube.ln()), "shape {shape}: x {x}, u {u} accepted by the squeeze, rejected by the exact test");
            }
            let want = 1.0 - 2.0 * c * c;
            assert!(accepted as f64 > want * n as f64, "shape {shape}: the squeeze accepts {accepted} of {n}");
        }
    }

    #[test]
    fn backends_give_identical_rows() {
        let w = 203;
        let mut e = energies(w);
        // And means of 256 to 10⁶ (PTRS and its retries in lanes).
        e.extend((0..w).map(|i| 256.0 * 1.07f64.powi(i as i32 % 120)));
        let w = e.len();
        for (frame, p) in [(0u64, params()), (1, ChainParams { read_noise_e: 0.0, ..params() }), (2, ChainParams { shape_per_e: 2.0, gamma_scale: 100.0, ..params() })] {
            let (mut a, mut b) = (vec![0.0; w], vec![0.0; w]);
            exact_row(&p, &e, &mut a, 9, frame, 4);
            exact_row_portable(&p, &e, &mut b, 9, frame, 4);
            assert_eq!(a.iter().map(|x| x.to_bits()).collect::<Vec<_>>(), b.iter().map(|x| x.to_bits()).collect::<Vec<_>>());
            let mut c = vec![0.0; w];
            exact_row(&p, &e, &mut c, 9, frame, 4);
            assert_eq!(a, c, "a row is a function of its inputs");
        }
    }
}
