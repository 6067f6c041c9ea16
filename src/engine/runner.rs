//! Parallel driver. Photons are split into fixed-size chunks, each with its
//! own PCG stream (stream number = chunk index), run on rayon workers, and
//! merged strictly in chunk order, so the output is bit-identical whatever
//! the thread count.

use super::camera::CameraModel;
use super::estimator::{Detection, DirectCapture, Estimator, HistorySink};
use super::geometry::Geometry;
use super::local_estimate::{ApertureSampling, SemiAnalytic};
use super::medium::StratifiedMedium;
use super::result::{EnergyBudget, RenderResult, Tally, ORDER_CLASSES};
use super::source::{splitmix64, SourceSet, Uniform};
use super::stratify::{HistoryStratum, Stratum};
use super::transport::{run_history, HistoryCounts, World};
use super::variance_reduction::WeightWindow;
use super::{EngineError, Progress, RenderOptions};
use crate::scene::Scene;
use rand::Rng;
use rayon::prelude::*;
use std::time::Instant;

/// Photons per chunk; part of the definition of a seed's output, so it must
/// not depend on the machine.
pub const CHUNK_PHOTONS: u64 = 4096;
/// Chunks run in parallel between two ordered merges.
const CHUNKS_PER_BATCH: u64 = 128;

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
}

/// What one chunk produced.
struct ChunkOutput {
    detections: Vec<Detection>,
    /// End index in `detections` of each history that scored.
    history_ends: Vec<u32>,
    tallies: Tallies,
    budget: EnergyBudget,
    counts: HistoryCounts,
}

/// Per-history tallies: each history's total contribution to a quantity is
/// squared before summing, which gives the standard errors.
#[derive(Clone)]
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

    /// Folds one finished history. `scratch` is reused between histories.
    fn add_history(&mut self, detections: &mut [Detection]) {
        if detections.is_empty() {
            return;
        }
        let mut total = [0.0; 4];
        let mut by_order = [[0.0; 4]; ORDER_CLASSES];
        for d in detections.iter() {
            for k in 0..4 {
                total[k] += d.stokes_j[k];
                by_order[d.order as usize][k] += d.stokes_j[k];
            }
        }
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

    fn merge(&mut self, o: &Tallies) {
        for (a, b) in self.waveform.iter_mut().flatten().zip(o.waveform.iter().flatten()) {
            merge(a, b);
        }
        for (a, b) in self.waveform_total.iter_mut().zip(&o.waveform_total) {
            merge(a, b);
        }
        for k in 0..4 {
            merge(&mut self.received[k], &o.received[k]);
            for ord in 0..ORDER_CLASSES {
                merge(&mut self.by_order[ord][k], &o.by_order[ord][k]);
            }
        }
    }
}

#[inline]
fn add(t: &mut Tally, x: f64) {
    t.sum += x;
    t.sum_sq += x * x;
}

#[inline]
fn merge(a: &mut Tally, b: &Tally) {
    a.sum += b.sum;
    a.sum_sq += b.sum_sq;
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
    if opts.photons == 0 {
        return Err(EngineError::NoPhotons);
    }
    if opts.threads == Some(0) {
        return Err(EngineError::NoThreads);
    }
    if scene.sources.is_empty() {
        return Err(EngineError::NoSource);
    }
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(t) = opts.threads {
        builder = builder.num_threads(t);
    }
    let pool = builder.build().map_err(|e| EngineError::ThreadPool(e.to_string()))?;
    let threads = pool.current_num_threads();
    let start = Instant::now();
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
    let mut cube = vec![0.0f64; bins * pixels * 4];
    let mut tallies = Tallies::new(bins);
    let mut budget = EnergyBudget::default();
    let mut counts = HistoryCounts::default();
    let chunks = opts.photons.div_ceil(CHUNK_PHOTONS);
    let mut done = 0u64;
    let mut chunk = 0u64;
    while chunk < chunks {
        let batch_end = (chunk + CHUNKS_PER_BATCH).min(chunks);
        let outputs: Vec<ChunkOutput> = pool.install(|| {
            (chunk..batch_end)
                .into_par_iter()
                .map(|c| {
                    let n = CHUNK_PHOTONS.min(opts.photons - c * CHUNK_PHOTONS);
                    run_chunk(&world, estimator, opts.seed, c, n, opts.photons, bins)
                })
                .collect()
        });
        for out in outputs {
            for d in &out.detections {
                let i = (d.bin as usize * pixels + d.pixel as usize) * 4;
                for k in 0..4 {
                    cube[i + k] += d.stokes_j[k];
                }
            }
            if !sinks.is_empty() {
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
            tallies.merge(&out.tallies);
            budget.add(&out.budget);
            counts.scatterings += out.counts.scatterings;
            counts.reflections += out.counts.reflections;
            counts.vr.add(&out.counts.vr);
        }
        done = (batch_end * CHUNK_PHOTONS).min(opts.photons);
        if let Some(p) = progress {
            p(done, opts.photons);
        }
        chunk = batch_end;
    }
    debug_assert_eq!(done, opts.photons);
    Ok(RenderResult {
        scene_name: scene.name.clone(),
        scene_hash: scene.hash.clone(),
        seed: opts.seed,
        photons: opts.photons,
        interactions: counts.scatterings + counts.reflections,
        scatterings: counts.scatterings,
        wall_s: start.elapsed().as_secs_f64(),
        threads,
        time_bins: scene.time_bins,
        width: scene.camera.pixels,
        height: scene.camera.pixels,
        pixel_pitch_m: scene.camera.pixel_pitch_m,
        cube,
        waveform: tallies.waveform,
        waveform_total: tallies.waveform_total,
        received: tallies.received,
        received_by_order: tallies.by_order,
        budget,
        refractive_index: scene.medium.refractive_index,
        mode: mode.name().to_string(),
        variance_reduction: counts.vr,
    })
}

/// Runs the `photons` histories of chunk `chunk` of a render of `total` photons.
fn run_chunk(world: &World, estimator: &dyn Estimator, seed: u64, chunk: u64, photons: u64, total: u64, bins: usize) -> ChunkOutput {
    let stratified = world.window.is_some_and(|w| w.stratified_emission);
    let mut rng = ChunkRng::new(seed, chunk);
    let mut sink = HistorySink::default();
    let mut stack = Vec::new();
    let mut out = ChunkOutput {
        detections: Vec::new(),
        history_ends: Vec::new(),
        tallies: Tallies::new(bins),
        budget: EnergyBudget::default(),
        counts: HistoryCounts::default(),
    };
    for j in 0..photons {
        sink.detections.clear();
        let stratum = Stratum { index: chunk * CHUNK_PHOTONS + j, count: total };
        sink.stratum = stratified.then_some(HistoryStratum { stratum, key: seed });
        run_history(world, estimator, &mut rng, &mut sink, &mut out.budget, &mut out.counts, &mut stack);
        if !sink.detections.is_empty() {
            out.detections.extend_from_slice(&sink.detections);
            out.history_ends.push(out.detections.len() as u32);
        }
        out.tallies.add_history(&mut sink.detections);
    }
    out
}
