//! Parallel driver. Photons are split into fixed-size chunks, each with its
//! own PCG stream (stream number = chunk index), run on worker threads and
//! added into order-independent integer sums ([`super::sums`]), so the
//! output is bit-identical whatever the thread count and however the run is
//! split over processes ([`ChunkSet`]: shards, MPI ranks). Workers add
//! their detections straight into the cube (behind per-stripe locks; the
//! integer sums make the order irrelevant); the chunks' floating-point
//! tallies are merged in chunk order, as are the detections when output
//! sinks must see them in a fixed order. Memory holds the cube and the few
//! recycled chunk buffers waiting for their turn, not the run's photon count.

use super::camera::CameraModel;
use super::estimator::{Detection, DirectCapture, Estimator, HistorySink};
use super::geometry::Geometry;
use super::local_estimate::{ApertureSampling, SemiAnalytic};
use super::medium::StratifiedMedium;
use super::result::{EnergyBudget, RenderResult, Tally, ORDER_CLASSES};
use super::statistics::{ChunkStats, STAT_TALLIES};
use super::exact_sum::{CubeScale, CubeSum};
use super::sums::{ChunkTotals, RunSums};
use super::source::{splitmix64, SourceSet, Uniform};
use super::stratify::{HistoryStratum, Stratum};
use super::transport::{run_history, HistoryCounts, World};
use super::variance_reduction::WeightWindow;
use super::{EngineError, Progress, RenderOptions};
use crate::scene::Scene;
use rand::Rng;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Condvar, Mutex};
use std::time::Instant;

/// Photons per chunk; part of the definition of a seed's output, so it must
/// not depend on the machine.
pub const CHUNK_PHOTONS: u64 = 4096;
/// Chunks handed out ahead of the merge, per worker: what a chunk produced
/// waits until every earlier chunk is merged, so memory is bounded by this
/// window, not by the photon count, while workers stay busy when chunk
/// costs differ.
const CHUNKS_IN_FLIGHT_PER_THREAD: u64 = 2;

pub struct ChunkRng(rand_pcg::Pcg64);

impl ChunkRng {
    pub fn new(seed: u64, chunk: u64) -> Self {
        let state = ((splitmix64(seed) as u128) << 64) | splitmix64(seed ^ 0x9e37_79b9_7f4a_7c15) as u128;
        Self(rand_pcg::Pcg64::new(state, chunk as u128))
    }
}

impl Uniform for ChunkRng {
    #[inline]
    fn uniform(&mut self) -> f64 {
        // 53 random bits → [0, 1).
        (self.0.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    #[inline]
    fn exponential(&mut self) -> f64 {
        super::ziggurat::exponential(|| self.0.next_u64())
    }

    #[inline]
    fn normal(&mut self) -> f64 {
        super::ziggurat::normal(|| self.0.next_u64())
    }

    /// The azimuth of a point uniform in the unit disk, by rejection from
    /// the square, doubled: (x² − y², 2xy)/r² needs no square root (von
    /// Neumann 1951). Both coordinates come from one word, 32 bits each
    /// (the two halves of a PCG output are independent): the square is then
    /// a grid of step 2⁻³¹, and the grid cells that a sector's two edges
    /// cut (some 2³² of area 2⁻⁶² each) change any sector's probability by
    /// less than 10⁻⁹, far below any tally's noise; an azimuth then costs
    /// 4/π words instead of 8/π.
    #[inline]
    fn azimuth(&mut self) -> (f64, f64) {
        const STEP: f64 = 1.0 / (1u64 << 31) as f64;
        loop {
            let word = self.0.next_u64();
            let x = ((word >> 32) as u32 as i32) as f64 * STEP;
            let y = (word as u32 as i32) as f64 * STEP;
            let r2 = x * x + y * y;
            // Away from the centre, where the angle is not resolved.
            if r2 <= 1.0 && r2 > 1e-12 {
                let inv = 1.0 / r2;
                return ((x * x - y * y) * inv, 2.0 * x * y * inv);
            }
        }
    }
}

/// What one chunk produced.
struct ChunkOutput {
    /// The chunk's detections in history order, kept only when output
    /// sinks need them (otherwise the workers add them to the cube).
    detections: Vec<Detection>,
    /// End index in `detections` of each history that scored.
    history_ends: Vec<u32>,
    tallies: Tallies,
    budget: EnergyBudget,
    counts: HistoryCounts,
    photons: u64,
    stats: ChunkStats,
}

impl ChunkOutput {
    fn new(bins: usize, run_photons: u64) -> Self {
        Self {
            detections: Vec::new(),
            history_ends: Vec::new(),
            tallies: Tallies::new(bins),
            budget: EnergyBudget::default(),
            counts: HistoryCounts::default(),
            photons: 0,
            stats: ChunkStats::new(run_photons),
        }
    }

    /// Empties the output for the next chunk, keeping its buffers.
    fn reset(&mut self, run_photons: u64) {
        self.detections.clear();
        self.history_ends.clear();
        self.tallies.reset();
        self.budget = EnergyBudget::default();
        self.counts = HistoryCounts::default();
        self.photons = 0;
        self.stats = ChunkStats::new(run_photons);
    }
}

/// Per-history tallies: each history's total contribution to a quantity is
/// squared before summing, which gives the standard errors.
struct Tallies {
    waveform: Vec<Vec<Tally>>,
    waveform_total: Vec<Tally>,
    received: [Tally; 4],
    by_order: [[Tally; 4]; ORDER_CLASSES],
}

impl Tallies {
    fn new(bins: usize) -> Self {
        Self {
            waveform: vec![vec![Tally::default(); bins]; ORDER_CLASSES],
            waveform_total: vec![Tally::default(); bins],
            received: [Tally::default(); 4],
            by_order: [[Tally::default(); 4]; ORDER_CLASSES],
        }
    }

    fn reset(&mut self) {
        for order in &mut self.waveform {
            order.fill(Tally::default());
        }
        self.waveform_total.fill(Tally::default());
        self.received = [Tally::default(); 4];
        self.by_order = [[Tally::default(); 4]; ORDER_CLASSES];
    }

    /// Folds one finished history; `gate` weighs each time bin by its
    /// overlap with the default gate, and `stats` gets the history's scores.
    fn add_history(&mut self, detections: &mut [Detection], gate: &[f64], stats: &mut ChunkStats) {
        if detections.is_empty() {
            return;
        }
        let mut total = [0.0; 4];
        let mut by_order = [[0.0; 4]; ORDER_CLASSES];
        let mut gated = 0.0;
        for d in detections.iter() {
            for k in 0..4 {
                total[k] += d.stokes_j[k];
                by_order[d.order as usize][k] += d.stokes_j[k];
            }
            gated += d.stokes_j[0] * gate[d.bin as usize];
        }
        let mut scores = [0.0; STAT_TALLIES];
        scores[0] = total[0];
        for (s, o) in scores[1..=ORDER_CLASSES].iter_mut().zip(&by_order) {
            *s = o[0];
        }
        scores[STAT_TALLIES - 1] = gated;
        stats.add_history(&scores);
        for k in 0..4 {
            add(&mut self.received[k], total[k]);
            for (mine, theirs) in self.by_order.iter_mut().zip(by_order.iter()) {
                if theirs[k] != 0.0 {
                    add(&mut mine[k], theirs[k]);
                }
            }
        }
        // Per-bin sums of this history, for the waveform.
        detections.sort_unstable_by_key(|d| (d.bin, d.order));
        let mut i = 0;
        while i < detections.len() {
            let bin = detections[i].bin;
            let mut bin_total = 0.0;
            while i < detections.len() && detections[i].bin == bin {
                let order = detections[i].order;
                let mut order_sum = 0.0;
                while i < detections.len() && detections[i].bin == bin && detections[i].order == order {
                    order_sum += detections[i].stokes_j[0];
                    i += 1;
                }
                add(&mut self.waveform[order as usize][bin as usize], order_sum);
                bin_total += order_sum;
            }
            add(&mut self.waveform_total[bin as usize], bin_total);
        }
    }
}

#[inline]
fn add(t: &mut Tally, x: f64) {
    t.sum += x;
    t.sum_sq += x * x;
}

/// The scene turned into transport structures, built once per render.
pub struct Prepared {
    pub medium: StratifiedMedium,
    pub geometry: Geometry,
    pub camera: CameraModel,
    pub sources: SourceSet,
}

impl Prepared {
    pub fn new(scene: &Scene) -> Self {
        Self {
            medium: StratifiedMedium::new(&scene.clouds),
            geometry: Geometry::new(scene),
            camera: CameraModel::new(&scene.camera),
            sources: SourceSet::new(&scene.sources),
        }
    }
}

/// Receives every detection, in the deterministic order (chunk by chunk,
/// history by history) in which the image cube is summed. Sinks let later
/// consumers (per-region tallies, event lists) see the raw contributions
/// without changing the engine.
pub trait OutputSink {
    fn record(&mut self, detection: &Detection);

    /// Called after the detections of each photon history that had any, so
    /// sinks can keep per-history tallies (and with them standard errors).
    fn end_history(&mut self) {}
}

/// Which estimator scores contributions on the detector.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Analog: only photons that physically cross the aperture count.
    Direct,
    /// The local estimate at every interaction (paper, section 2.2).
    SemiAnalytic(ApertureSampling),
}

impl Mode {
    pub fn name(&self) -> &'static str {
        match self {
            Mode::Direct => "direct",
            Mode::SemiAnalytic(ApertureSampling::Auto) => "semi-analytic",
            Mode::SemiAnalytic(ApertureSampling::Slices) => "semi-analytic-slices",
            Mode::SemiAnalytic(ApertureSampling::UniformArea) => "semi-analytic-exact",
        }
    }
}

/// Renders with the direct estimator.
pub fn render(scene: &Scene, opts: &RenderOptions, progress: Option<Progress>) -> Result<RenderResult, EngineError> {
    render_with(scene, opts, Mode::Direct, &mut [], progress)
}

/// Renders with the estimator of `mode`, also feeding `sinks`.
pub fn render_with(
    scene: &Scene,
    opts: &RenderOptions,
    mode: Mode,
    sinks: &mut [&mut dyn OutputSink],
    progress: Option<Progress>,
) -> Result<RenderResult, EngineError> {
    let start = Instant::now();
    let all = ChunkSet::all(opts.photons);
    let (sums, threads) = render_part(scene, opts, mode, all, sinks, progress)?;
    Ok(sums.to_result(scene, mode.name(), opts.seed, threads, start.elapsed().as_secs_f64()))
}

/// Chunks in a run of `photons` photons.
pub fn chunk_count(photons: u64) -> u64 {
    photons.div_ceil(CHUNK_PHOTONS)
}

/// The chunks of a run that one process computes: every `step`-th chunk
/// from `first`, below `end`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ChunkSet {
    pub first: u64,
    pub end: u64,
    pub step: u64,
}

impl ChunkSet {
    /// Every chunk of a run of `photons` photons.
    pub fn all(photons: u64) -> Self {
        Self { first: 0, end: chunk_count(photons), step: 1 }
    }

    /// Shard `k` of `n` (0 ≤ k < n): a contiguous run of chunks, the shards
    /// together covering every chunk once, their sizes differing by one at
    /// most. A shard may be empty when there are more shards than chunks.
    pub fn shard(photons: u64, k: u64, n: u64) -> Self {
        let chunks = chunk_count(photons) as u128;
        let bound = |i: u64| (chunks * i as u128 / n.max(1) as u128) as u64;
        Self { first: bound(k), end: bound(k + 1), step: 1 }
    }

    /// Rank `rank` of `size`: every `size`-th chunk, so that ranks share
    /// the costly and the cheap parts of a run alike.
    pub fn strided(photons: u64, rank: u64, size: u64) -> Self {
        Self { first: rank, end: chunk_count(photons), step: size.max(1) }
    }

    pub fn len(&self) -> u64 {
        if self.first >= self.end { 0 } else { (self.end - self.first).div_ceil(self.step) }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The `i`-th chunk of the set.
    pub fn get(&self, i: u64) -> u64 {
        self.first + i * self.step
    }

    /// Photons in chunk `chunk` of a run of `total` photons.
    pub fn chunk_photons(chunk: u64, total: u64) -> u64 {
        CHUNK_PHOTONS.min(total - chunk * CHUNK_PHOTONS)
    }

    /// Photons in the set's chunks.
    pub fn photons(&self, total: u64) -> u64 {
        if self.is_empty() {
            return 0;
        }
        let last = self.get(self.len() - 1);
        (self.len() - 1) * CHUNK_PHOTONS + Self::chunk_photons(last, total)
    }
}

/// Runs the chunks of `set` of a render of `opts.photons` photons and
/// returns their totals (and the thread count used); the totals of the
/// sets that cover a run add up to the run's, bit for bit. `sinks` see the
/// detections in chunk order; `progress` counts the set's photons as the
/// workers finish them (every 256 histories, from the worker threads).
pub fn render_part(
    scene: &Scene,
    opts: &RenderOptions,
    mode: Mode,
    set: ChunkSet,
    sinks: &mut [&mut dyn OutputSink],
    progress: Option<Progress>,
) -> Result<(RunSums, usize), EngineError> {
    if opts.photons == 0 {
        return Err(EngineError::NoPhotons);
    }
    if opts.threads == Some(0) {
        return Err(EngineError::NoThreads);
    }
    if scene.sources.is_empty() {
        return Err(EngineError::NoSource);
    }
    // As rayon would choose: RAYON_NUM_THREADS, else every core.
    let threads = opts.threads.unwrap_or_else(|| {
        std::env::var("RAYON_NUM_THREADS")
            .ok()
            .and_then(|v| v.parse::<usize>().ok())
            .filter(|&n| n > 0)
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
    });
    let prepared = Prepared::new(scene);
    let photon_weight_j = prepared.sources.total_energy_j / opts.photons as f64;
    let world = World {
        medium: &prepared.medium,
        geometry: &prepared.geometry,
        camera: &prepared.camera,
        sources: &prepared.sources,
        speed_m_per_s: scene.medium.speed_m_per_s(),
        max_time_s: scene.max_time_s(),
        time_bins: scene.time_bins,
        photon_weight_j,
        window: match mode {
            Mode::Direct => None,
            Mode::SemiAnalytic(_) => Some(WeightWindow::new(&scene.variance_reduction, photon_weight_j)),
        },
    };
    let semi_analytic;
    let estimator: &dyn Estimator = match mode {
        Mode::Direct => &DirectCapture,
        Mode::SemiAnalytic(sampling) => {
            semi_analytic = SemiAnalytic::new(&prepared.medium.layers, &prepared.camera, sampling);
            &semi_analytic
        }
    };
    let bins = scene.time_bins.bins;
    let pixels = scene.camera.pixels * scene.camera.pixels;
    let mut sums = RunSums::new(bins, pixels, photon_weight_j, opts.photons);
    let scale = sums.cube_scale();
    let set_photons = set.photons(opts.photons);
    let gate = gate_weights(scene);
    // Without sinks, which must see the detections in chunk order, the
    // workers add them straight into the cube (integer sums: the order does
    // not matter), so a chunk keeps no detection list.
    let mut cube = std::mem::take(&mut sums.cube);
    let striped = StripedCube::new(&mut cube, pixels, scale);
    let workers_add = sinks.is_empty().then_some(&striped);
    // Photons finished by the workers, reported every PROGRESS_EVERY
    // histories, so that progress moves within a chunk in slow scenes.
    let finished = AtomicU64::new(0);
    let tick = |n: u64| {
        let done = finished.fetch_add(n, Ordering::Relaxed) + n;
        if let Some(p) = progress {
            p(done.min(set_photons), set_photons);
        }
    };
    let run = |i: u64, spare: Option<ChunkOutput>| {
        let c = set.get(i);
        let mut out = spare.unwrap_or_else(|| ChunkOutput::new(bins, opts.photons));
        run_chunk(&world, estimator, opts.seed, c, ChunkSet::chunk_photons(c, opts.photons), opts.photons, &gate, &tick, workers_add, &mut out);
        out
    };
    run_in_chunk_order(set.len(), threads, run, |_, out| {
        if !sinks.is_empty() {
            striped.add(&out.detections);
            let mut begin = 0;
            for &end in &out.history_ends {
                for d in &out.detections[begin..end as usize] {
                    for sink in sinks.iter_mut() {
                        sink.record(d);
                    }
                }
                for sink in sinks.iter_mut() {
                    sink.end_history();
                }
                begin = end as usize;
            }
        }
        let t = &out.tallies;
        sums.add_chunk_tallies(ChunkTotals {
            waveform: &t.waveform,
            waveform_total: &t.waveform_total,
            received: &t.received,
            received_by_order: &t.by_order,
            budget: &out.budget,
            counts: &out.counts,
            photons: out.photons,
            stats: &out.stats,
        });
        out
    });
    drop(striped);
    sums.cube = cube;
    debug_assert_eq!(sums.photons, set_photons);
    Ok((sums, threads))
}

/// The run's cube cut by time bin into stripes, each behind its own lock,
/// so that workers can add detections as they score them.
struct StripedCube<'a> {
    stripes: Vec<Mutex<&'a mut [CubeSum]>>,
    bins_per_stripe: usize,
    pixels: usize,
    scale: CubeScale,
}

/// Stripes of the cube: enough that workers seldom wait on each other.
const CUBE_STRIPES: usize = 64;

impl<'a> StripedCube<'a> {
    fn new(cube: &'a mut [CubeSum], pixels: usize, scale: CubeScale) -> Self {
        let bins = cube.len() / (4 * pixels).max(1);
        let bins_per_stripe = bins.div_ceil(CUBE_STRIPES).max(1);
        let stripes = cube.chunks_mut((bins_per_stripe * pixels * 4).max(1)).map(Mutex::new).collect();
        Self { stripes, bins_per_stripe, pixels, scale }
    }

    /// Adds the detections; each run of them in one stripe takes its lock once.
    fn add(&self, detections: &[Detection]) {
        let stripe_of = |d: &Detection| d.bin as usize / self.bins_per_stripe;
        let mut rest = detections;
        while let Some(first) = rest.first() {
            let k = stripe_of(first);
            let run = rest.iter().position(|d| stripe_of(d) != k).unwrap_or(rest.len());
            let mut cells = self.stripes[k].lock().unwrap_or_else(|e| e.into_inner());
            let first_bin = k * self.bins_per_stripe;
            for d in &rest[..run] {
                let i = ((d.bin as usize - first_bin) * self.pixels + d.pixel as usize) * 4;
                for (cell, &x) in cells[i..i + 4].iter_mut().zip(&d.stokes_j) {
                    *cell = cell.wrapping_add(self.scale.to_units(x));
                }
            }
            rest = &rest[run..];
        }
    }
}

/// Runs chunks 0 … `chunks` − 1 on `threads` workers and hands each output
/// to `merge` on this thread, strictly in chunk order (which is what makes
/// the result independent of the thread count). At most
/// `CHUNKS_IN_FLIGHT_PER_THREAD × threads` chunks are run ahead of the
/// merge. What `merge` hands back is given to a later `run` to fill again,
/// so the window's buffers are allocated once, not per chunk (freed in
/// another thread's arena, they would also fragment the heap as the run
/// goes). A panic in a worker stops the others and is raised here.
fn run_in_chunk_order<T, R, M>(chunks: u64, threads: usize, run: R, mut merge: M)
where
    T: Send,
    R: Fn(u64, Option<T>) -> T + Sync,
    M: FnMut(u64, T) -> T,
{
    struct Shared<T> {
        /// Next chunk to hand out.
        next: u64,
        /// Chunks merged so far.
        merged: u64,
        ready: std::collections::BTreeMap<u64, T>,
        /// Merged outputs, to be filled again.
        spare: Vec<T>,
        panic: Option<Box<dyn std::any::Any + Send>>,
    }
    let window = (threads as u64 * CHUNKS_IN_FLIGHT_PER_THREAD).max(2);
    let shared = Mutex::new(Shared { next: 0, merged: 0, ready: Default::default(), spare: Vec::new(), panic: None });
    let changed = Condvar::new();
    let lock = || shared.lock().unwrap_or_else(|e| e.into_inner());
    std::thread::scope(|scope| {
        for _ in 0..threads.max(1) {
            scope.spawn(|| loop {
                let (c, spare) = {
                    let mut st = lock();
                    while st.panic.is_none() && st.next < chunks && st.next >= st.merged + window {
                        st = changed.wait(st).unwrap_or_else(|e| e.into_inner());
                    }
                    if st.panic.is_some() || st.next >= chunks {
                        return;
                    }
                    st.next += 1;
                    (st.next - 1, st.spare.pop())
                };
                let out = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run(c, spare)));
                let mut st = lock();
                match out {
                    Ok(out) => {
                        st.ready.insert(c, out);
                    }
                    Err(p) => st.panic = st.panic.take().or(Some(p)),
                }
                changed.notify_all();
            });
        }
        for c in 0..chunks {
            let out = {
                let mut st = lock();
                loop {
                    if st.panic.is_some() {
                        break None;
                    }
                    if let Some(out) = st.ready.remove(&c) {
                        break Some(out);
                    }
                    st = changed.wait(st).unwrap_or_else(|e| e.into_inner());
                }
            };
            let Some(out) = out else { break };
            let spent = merge(c, out);
            let mut st = lock();
            st.merged = c + 1;
            st.spare.push(spent);
            drop(st);
            changed.notify_all();
        }
    });
    if let Some(p) = shared.into_inner().unwrap_or_else(|e| e.into_inner()).panic {
        std::panic::resume_unwind(p);
    }
}

/// Overlap of each time bin with the scene's default gate (0 to 1), as
/// `RenderResult::gated_image` weighs them.
fn gate_weights(scene: &Scene) -> Vec<f64> {
    let tb = scene.time_bins;
    let (g0, g1) = (scene.camera.gate.delay_s, scene.camera.gate.delay_s + scene.camera.gate.width_s);
    (0..tb.bins)
        .map(|bin| {
            let b0 = tb.start_s + bin as f64 * tb.bin_width_s;
            ((g1.min(b0 + tb.bin_width_s) - g0.max(b0)) / tb.bin_width_s).clamp(0.0, 1.0)
        })
        .collect()
}

/// Histories between two progress reports of a worker.
const PROGRESS_EVERY: u64 = 256;

/// Runs the `photons` histories of chunk `chunk` of a render of `total`
/// photons; `tick(n)` is told every [`PROGRESS_EVERY`] histories.
#[allow(clippy::too_many_arguments)]
fn run_chunk(
    world: &World,
    estimator: &dyn Estimator,
    seed: u64,
    chunk: u64,
    photons: u64,
    total: u64,
    gate: &[f64],
    tick: &(dyn Fn(u64) + Sync),
    cube: Option<&StripedCube>,
    out: &mut ChunkOutput,
) {
    let stratified = world.window.is_some_and(|w| w.stratified_emission);
    // Direct mode's own loop when the light stays natural (DirectCapture is
    // the only estimator without a weight window).
    let natural = super::natural_light::applies(world);
    let mut rng = ChunkRng::new(seed, chunk);
    let mut sink = HistorySink::default();
    let mut stack = Vec::new();
    out.reset(total);
    out.photons = photons;
    for j in 0..photons {
        sink.detections.clear();
        let stratum = Stratum { index: chunk * CHUNK_PHOTONS + j, count: total };
        out.stats.begin_history(stratum.index);
        sink.stratum = stratified.then_some(HistoryStratum { stratum, key: seed });
        if natural {
            super::natural_light::run_history(world, &mut rng, &mut sink, &mut out.budget, &mut out.counts);
        } else {
            run_history(world, estimator, &mut rng, &mut sink, &mut out.budget, &mut out.counts, &mut stack);
        }
        if cube.is_none() && !sink.detections.is_empty() {
            out.detections.extend_from_slice(&sink.detections);
            out.history_ends.push(out.detections.len() as u32);
        }
        // Sorts the history's detections by time bin.
        out.tallies.add_history(&mut sink.detections, gate, &mut out.stats);
        if let Some(cube) = cube {
            cube.add(&sink.detections);
        }
        if (j + 1).is_multiple_of(PROGRESS_EVERY) {
            tick(PROGRESS_EVERY);
        }
    }
    if !photons.is_multiple_of(PROGRESS_EVERY) {
        tick(photons % PROGRESS_EVERY);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicU64, Ordering};

    /// The one-word azimuths: unit vectors whose angles fall evenly into 90
    /// sectors (χ², 89 dof, its 99.99 % point 141), with E cos φ = E sin φ
    /// = E cos φ sin φ = 0 and E cos²φ = 1/2 (standard errors √(1/2n),
    /// √(1/8n) and √(1/8n)), 4·10⁶ draws.
    #[test]
    fn one_word_azimuths_are_uniform() {
        let mut rng = ChunkRng::new(5, 3);
        let (n, sectors) = (4_000_000usize, 90usize);
        let mut counts = vec![0u64; sectors];
        let (mut sum_c, mut sum_s, mut sum_cs, mut sum_c2) = (0.0, 0.0, 0.0, 0.0);
        for _ in 0..n {
            let (c, s) = rng.azimuth();
            assert!((c * c + s * s - 1.0).abs() < 1e-12, "{c} {s}");
            let phi = s.atan2(c) + std::f64::consts::PI;
            counts[((phi / std::f64::consts::TAU * sectors as f64) as usize).min(sectors - 1)] += 1;
            (sum_c, sum_s, sum_cs, sum_c2) = (sum_c + c, sum_s + s, sum_cs + c * s, sum_c2 + c * c);
        }
        let e = n as f64 / sectors as f64;
        let chi2: f64 = counts.iter().map(|&k| (k as f64 - e).powi(2) / e).sum();
        assert!(chi2 < 141.0, "χ² {chi2}");
        let nf = n as f64;
        for (name, mean, se) in [("cos", sum_c / nf, (0.5 / nf).sqrt()), ("sin", sum_s / nf, (0.5 / nf).sqrt()), ("cos·sin", sum_cs / nf, (0.125 / nf).sqrt()), ("cos² − 1/2", sum_c2 / nf - 0.5, (0.125 / nf).sqrt())] {
            assert!(mean.abs() < 4.0 * se, "E {name} = {mean} (σ {se})");
        }
    }

    #[test]
    fn chunks_are_merged_in_order_with_a_bounded_window() {
        for threads in [1, 2, 5] {
            let started = AtomicU64::new(0);
            let mut merged = Vec::new();
            let mut most_ahead = 0;
            run_in_chunk_order(
                200,
                threads,
                |c, _| {
                    started.fetch_add(1, Ordering::SeqCst);
                    // Uneven costs, so that chunks finish out of order.
                    std::thread::sleep(std::time::Duration::from_micros((c * 7919 % 13) * 50));
                    c * 3
                },
                |c, v| {
                    assert_eq!(v, c * 3);
                    merged.push(c);
                    most_ahead = most_ahead.max(started.load(Ordering::SeqCst) - c);
                    v
                },
            );
            assert_eq!(merged, (0..200).collect::<Vec<_>>(), "{threads} threads");
            let window = (threads as u64 * CHUNKS_IN_FLIGHT_PER_THREAD).max(2);
            assert!(most_ahead <= window, "{threads} threads: {most_ahead} chunks started ahead of the merge (window {window})");
        }
    }

    #[test]
    fn progress_moves_within_a_chunk() {
        let scene = crate::scene::default_scene();
        let seen = Mutex::new(Vec::new());
        let progress = |done: u64, total: u64| seen.lock().unwrap().push((done, total));
        let opts = RenderOptions { photons: 5000, seed: 1, threads: Some(1) };
        render_with(&scene, &opts, Mode::Direct, &mut [], Some(&progress)).unwrap();
        let seen = seen.into_inner().unwrap();
        // Every 256 histories, not every 4096-photon chunk: 19 reports and the rest.
        assert_eq!(seen.len(), 5000 / 256 + 1, "{seen:?}");
        assert!(seen.windows(2).all(|w| w[0].0 < w[1].0) && seen.iter().all(|&(_, t)| t == 5000), "{seen:?}");
        assert_eq!(seen.last(), Some(&(5000, 5000)));
        assert_eq!(seen[0], (256, 5000));
    }

    #[test]
    fn a_panicking_chunk_stops_the_run_and_is_raised() {
        let r = std::panic::catch_unwind(|| {
            run_in_chunk_order(100, 2, |c, _| if c == 17 { panic!("chunk 17") } else { c }, |_, v| v);
        });
        let msg = r.unwrap_err();
        assert_eq!(msg.downcast_ref::<&str>(), Some(&"chunk 17"));
    }
}
