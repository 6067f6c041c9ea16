//! The totals of a render, or of any part of one (a shard, an MPI rank):
//! the image cube, the waveform and received-energy tallies with their sums
//! of squares, the energy budget and the event counts, all kept in the
//! order-independent integer sums of [`super::exact_sum`]. Parts of one run
//! add up to the bits of the whole run, whatever the split; the floating
//! point [`RenderResult`] is made from the totals once, at the end.

use super::exact_sum::{CubeScale, CubeSum, WideSum};
use super::estimator::Detection;
use super::result::{EnergyBudget, RenderResult, Tally, ORDER_CLASSES};
use super::statistics::{ChunkStats, StatSums};
use super::transport::HistoryCounts;
use super::variance_reduction::VrCounts;
use crate::scene::Scene;

/// Revision of what a seed means: bump it with any change that alters the
/// bits a scene and seed give (physics, sampling, summation), so that parts
/// rendered by different builds are never merged into a result neither gives.
pub const ENGINE_REVISION: u32 = 1;

/// A tally in wide sums: the sum in units of the photon weight, the sum of
/// squares in units of its square.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WideTally {
    pub sum: WideSum,
    pub sum_sq: WideSum,
}

/// Fields of [`EnergyBudget`], in the order of [`budget_fields`].
pub const BUDGET_FIELDS: usize = 8;

fn budget_fields(b: &EnergyBudget) -> [f64; BUDGET_FIELDS] {
    [
        b.launched_j,
        b.captured_j,
        b.absorbed_medium_j,
        b.absorbed_background_j,
        b.absorbed_targets_j,
        b.escaped_j,
        b.timed_out_j,
        b.vr_weight_change_j,
    ]
}

fn budget_from_fields(f: [f64; BUDGET_FIELDS]) -> EnergyBudget {
    EnergyBudget {
        launched_j: f[0],
        captured_j: f[1],
        absorbed_medium_j: f[2],
        absorbed_background_j: f[3],
        absorbed_targets_j: f[4],
        escaped_j: f[5],
        timed_out_j: f[6],
        vr_weight_change_j: f[7],
    }
}

/// What one chunk adds besides its detections: its floating-point tallies
/// (summed in history order inside the chunk), budget, counts and photons.
pub struct ChunkTotals<'a> {
    pub waveform: &'a [Vec<Tally>],
    pub waveform_total: &'a [Tally],
    pub received: &'a [Tally; 4],
    pub received_by_order: &'a [[Tally; 4]; ORDER_CLASSES],
    pub budget: &'a EnergyBudget,
    pub counts: &'a HistoryCounts,
    pub photons: u64,
    pub stats: &'a ChunkStats,
}

/// Order-independent totals of the chunks run so far.
#[derive(Clone, Debug, PartialEq)]
pub struct RunSums {
    pub bins: usize,
    pub pixels: usize,
    /// Starting weight of every photon, J: the unit of the sums.
    pub photon_weight_j: f64,
    /// Photons of the whole run (which sets the cube's unit).
    pub run_photons: u64,
    /// `[bin][pixel][stokes]`, as `RenderResult::cube`.
    pub cube: Vec<CubeSum>,
    /// `[order_class × bins + bin]`.
    pub waveform: Vec<WideTally>,
    pub waveform_total: Vec<WideTally>,
    pub received: [WideTally; 4],
    pub received_by_order: [[WideTally; 4]; ORDER_CLASSES],
    pub budget: [WideSum; BUDGET_FIELDS],
    pub scatterings: u64,
    pub reflections: u64,
    pub vr: VrCounts,
    /// Chunks and photons these totals hold.
    pub chunks: u64,
    pub photons: u64,
    /// The history statistics of the tallies (super::statistics).
    pub stats: StatSums,
}

/// Two totals that cannot be added (different shapes or photon weights).
#[derive(Debug, thiserror::Error)]
#[error("partial results of different shape: {0}")]
pub struct ShapeMismatch(pub String);

impl RunSums {
    pub fn new(bins: usize, pixels: usize, photon_weight_j: f64, run_photons: u64) -> Self {
        Self {
            bins,
            pixels,
            photon_weight_j,
            run_photons,
            cube: vec![0; bins * pixels * 4],
            waveform: vec![WideTally::default(); ORDER_CLASSES * bins],
            waveform_total: vec![WideTally::default(); bins],
            received: [WideTally::default(); 4],
            received_by_order: [[WideTally::default(); 4]; ORDER_CLASSES],
            budget: [WideSum::ZERO; BUDGET_FIELDS],
            scatterings: 0,
            reflections: 0,
            vr: VrCounts::default(),
            chunks: 0,
            photons: 0,
            stats: StatSums::new(StatSums::batch_count(run_photons)),
        }
    }

    /// The empty totals of a render of `scene` with `photons` photons.
    pub fn for_scene(scene: &Scene, photons: u64) -> Self {
        let w = super::source::SourceSet::new(&scene.sources).total_energy_j / photons as f64;
        Self::new(scene.time_bins.bins, scene.camera.pixels * scene.camera.pixels, w, photons)
    }

    pub fn cube_scale(&self) -> CubeScale {
        CubeScale::new(self.photon_weight_j, self.run_photons)
    }

    #[inline]
    pub fn add_detections(&mut self, scale: &CubeScale, detections: &[Detection]) {
        for d in detections {
            let i = (d.bin as usize * self.pixels + d.pixel as usize) * 4;
            for (cell, &x) in self.cube[i..i + 4].iter_mut().zip(&d.stokes_j) {
                *cell = cell.wrapping_add(scale.to_units(x));
            }
        }
    }

    /// Adds one chunk's floating-point tallies (each summed in history
    /// order inside the chunk), budget and counts.
    pub fn add_chunk_tallies(&mut self, chunk: ChunkTotals) {
        let ChunkTotals { waveform, waveform_total, received, received_by_order, budget, counts, photons, stats } = chunk;
        self.stats.add_chunk(stats, self.photon_weight_j);
        let (w, w2) = (self.photon_weight_j, self.photon_weight_j * self.photon_weight_j);
        let add = |wide: &mut WideTally, t: &Tally| {
            if t.sum != 0.0 || t.sum_sq != 0.0 {
                wide.sum.add_f64(t.sum, w);
                wide.sum_sq.add_f64(t.sum_sq, w2);
            }
        };
        for (order, row) in waveform.iter().enumerate() {
            for (bin, t) in row.iter().enumerate() {
                add(&mut self.waveform[order * self.bins + bin], t);
            }
        }
        for (wide, t) in self.waveform_total.iter_mut().zip(waveform_total) {
            add(wide, t);
        }
        for (wide, t) in self.received.iter_mut().zip(received) {
            add(wide, t);
        }
        for (wide, t) in self.received_by_order.iter_mut().flatten().zip(received_by_order.iter().flatten()) {
            add(wide, t);
        }
        for (wide, x) in self.budget.iter_mut().zip(budget_fields(budget)) {
            wide.add_f64(x, w);
        }
        self.scatterings += counts.scatterings;
        self.reflections += counts.reflections;
        self.vr.add(&counts.vr);
        self.chunks += 1;
        self.photons += photons;
    }

    /// Adds another part of the same run.
    pub fn merge(&mut self, o: &RunSums) -> Result<(), ShapeMismatch> {
        if (self.bins, self.pixels) != (o.bins, o.pixels) {
            return Err(ShapeMismatch(format!(
                "{} bins × {} pixels against {} bins × {} pixels",
                self.bins, self.pixels, o.bins, o.pixels
            )));
        }
        if self.run_photons != o.run_photons {
            return Err(ShapeMismatch(format!("parts of runs of {} and {} photons", self.run_photons, o.run_photons)));
        }
        if self.photon_weight_j.to_bits() != o.photon_weight_j.to_bits() {
            return Err(ShapeMismatch(format!("photon weight {:e} J against {:e} J", self.photon_weight_j, o.photon_weight_j)));
        }
        for (a, b) in self.cube.iter_mut().zip(&o.cube) {
            *a = a.wrapping_add(*b);
        }
        let add = |a: &mut WideTally, b: &WideTally| {
            a.sum = a.sum + b.sum;
            a.sum_sq = a.sum_sq + b.sum_sq;
        };
        for (a, b) in self.waveform.iter_mut().zip(&o.waveform) {
            add(a, b);
        }
        for (a, b) in self.waveform_total.iter_mut().zip(&o.waveform_total) {
            add(a, b);
        }
        for (a, b) in self.received.iter_mut().zip(&o.received) {
            add(a, b);
        }
        for (a, b) in self.received_by_order.iter_mut().flatten().zip(o.received_by_order.iter().flatten()) {
            add(a, b);
        }
        for (a, b) in self.budget.iter_mut().zip(&o.budget) {
            *a = *a + *b;
        }
        self.scatterings += o.scatterings;
        self.reflections += o.reflections;
        self.vr.add(&o.vr);
        self.chunks += o.chunks;
        self.photons += o.photons;
        self.stats.merge(&o.stats);
        Ok(())
    }

    /// The render result of these totals, for `scene` rendered in `mode`
    /// (`Mode::name`) with `seed`. `threads` and `wall_s` say how it ran;
    /// nothing else depends on that.
    pub fn to_result(&self, scene: &Scene, mode: &str, seed: u64, threads: usize, wall_s: f64) -> RenderResult {
        let scale = self.cube_scale();
        let (w, w2) = (self.photon_weight_j, self.photon_weight_j * self.photon_weight_j);
        let tally = |t: &WideTally| Tally { sum: t.sum.to_f64(w), sum_sq: t.sum_sq.to_f64(w2) };
        RenderResult {
            scene_name: scene.name.clone(),
            scene_hash: scene.hash.clone(),
            seed,
            photons: self.photons,
            interactions: self.scatterings + self.reflections,
            scatterings: self.scatterings,
            wall_s,
            threads,
            time_bins: scene.time_bins,
            width: scene.camera.pixels,
            height: scene.camera.pixels,
            pixel_pitch_m: scene.camera.pixel_pitch_m,
            cube: self.cube.iter().map(|&u| scale.to_j(u)).collect(),
            waveform: self.waveform.chunks(self.bins.max(1)).map(|row| row.iter().map(tally).collect()).collect(),
            waveform_total: self.waveform_total.iter().map(tally).collect(),
            received: self.received.map(|t| tally(&t)),
            received_by_order: self.received_by_order.map(|row| row.map(|t| tally(&t))),
            budget: budget_from_fields(self.budget.map(|s| s.to_f64(w))),
            refractive_index: scene.medium.refractive_index,
            mode: mode.to_string(),
            variance_reduction: self.vr,
            statistics: Some(self.stats.analyse(w)),
        }
    }
}
