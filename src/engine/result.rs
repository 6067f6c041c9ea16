//! What a render produces: the time- and polarization-resolved image cube,
//! the detector-integrated waveform per scattering order, and the run's
//! statistics, each with the standard error of its Monte Carlo estimate.

use crate::optics::stokes::{self, Stokes};
use crate::scene::{Analyzer, Gate, TimeBinning};
use serde::Serialize;

/// Scattering orders kept apart in the waveform: 0 (no volume scattering:
/// the direct target/background return or the direct view of a source),
/// 1, 2 and "3 or more".
pub const ORDER_CLASSES: usize = 4;

/// Map a volume-scattering count to its order class.
#[inline]
pub fn order_class(scatterings: u32) -> usize {
    (scatterings as usize).min(ORDER_CLASSES - 1)
}

/// Where launched energy ended up, J (sums over photons of their weight at
/// the end of their history). `launched_j` equals the sum of the others.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct EnergyBudget {
    pub launched_j: f64,
    /// Crossed the aperture from the front (imaged or not).
    pub captured_j: f64,
    /// Absorbed in the clouds (1 − single-scattering albedo).
    pub absorbed_medium_j: f64,
    /// Absorbed by the background plane (1 − albedo).
    pub absorbed_background_j: f64,
    /// Absorbed by targets (1 − albedo).
    pub absorbed_targets_j: f64,
    /// Left the scene toward the camera side with nothing left to scatter it back.
    pub escaped_j: f64,
    /// Still travelling when the time window closed.
    pub timed_out_j: f64,
    /// Net weight that variance reduction added (Russian roulette and
    /// importance-sampling corrections): zero on average, exactly zero in
    /// direct mode. `launched_j + vr_weight_change_j` equals the end states.
    pub vr_weight_change_j: f64,
}

impl EnergyBudget {
    pub fn add(&mut self, o: &EnergyBudget) {
        self.launched_j += o.launched_j;
        self.captured_j += o.captured_j;
        self.absorbed_medium_j += o.absorbed_medium_j;
        self.absorbed_background_j += o.absorbed_background_j;
        self.absorbed_targets_j += o.absorbed_targets_j;
        self.escaped_j += o.escaped_j;
        self.timed_out_j += o.timed_out_j;
        self.vr_weight_change_j += o.vr_weight_change_j;
    }

    /// Sum of all end states; equals `launched_j + vr_weight_change_j` when
    /// nothing is lost.
    pub fn accounted_j(&self) -> f64 {
        self.captured_j
            + self.absorbed_medium_j
            + self.absorbed_background_j
            + self.absorbed_targets_j
            + self.escaped_j
            + self.timed_out_j
    }
}

/// A sum over photon histories together with the sum of squares of each
/// history's contribution, from which the standard error follows.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Tally {
    pub sum: f64,
    pub sum_sq: f64,
}

impl Tally {
    /// Standard error of `sum` as an estimate of the expected total, for
    /// `n` independent histories: √(Σx² − (Σx)²/n) · √(n/(n−1)).
    pub fn stderr(&self, n: u64) -> f64 {
        if n < 2 {
            return 0.0;
        }
        let n = n as f64;
        let var = (self.sum_sq - self.sum * self.sum / n).max(0.0);
        (var * n / (n - 1.0)).sqrt()
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct RenderResult {
    pub scene_name: String,
    pub scene_hash: String,
    pub seed: u64,
    pub photons: u64,
    /// Volume scatterings and surface reflections, all photons together.
    pub interactions: u64,
    /// Volume scatterings alone.
    pub scatterings: u64,
    /// Estimator that produced the result ("direct").
    pub mode: String,
    pub wall_s: f64,
    pub threads: usize,
    pub time_bins: TimeBinning,
    pub width: usize,
    pub height: usize,
    pub pixel_pitch_m: f64,
    /// Energy (J) received per time bin, pixel and Stokes component, laid out
    /// `[bin][row][col][stokes]`, row 0 at the top of the image, column 0 at
    /// the left, Stokes referenced to the camera's right/up axes (see
    /// `docs/outputs.md`), before the analyzer.
    pub cube: Vec<f64>,
    /// `[order_class][bin]`: detector-integrated intensity (Stokes I), J.
    pub waveform: Vec<Vec<Tally>>,
    /// [bin]: detector-integrated intensity, all orders together, J.
    pub waveform_total: Vec<Tally>,
    /// Received energy per Stokes component, J, all orders and bins.
    pub received: [Tally; 4],
    /// `[order_class][stokes]`: received energy split by scattering order, J.
    pub received_by_order: [[Tally; 4]; ORDER_CLASSES],
    pub budget: EnergyBudget,
    /// Refractive index of the medium (to turn times into ranges).
    pub refractive_index: f64,
    /// What variance reduction did (all zero in direct mode).
    pub variance_reduction: super::variance_reduction::VrCounts,
    /// The statistical checks of the tallies (`None` for a result that was
    /// not rendered here: a cache file, a synthetic cube).
    pub statistics: Option<super::statistics::Statistics>,
}

impl RenderResult {
    #[inline]
    pub fn cube_index(&self, bin: usize, row: usize, col: usize) -> usize {
        ((bin * self.height + row) * self.width + col) * 4
    }

    pub fn stokes_at(&self, bin: usize, row: usize, col: usize) -> Stokes {
        let i = self.cube_index(bin, row, col);
        [self.cube[i], self.cube[i + 1], self.cube[i + 2], self.cube[i + 3]]
    }

    pub fn received_j(&self) -> [f64; 4] {
        self.received.map(|t| t.sum)
    }

    pub fn received_stderr_j(&self) -> [f64; 4] {
        self.received.map(|t| t.stderr(self.photons))
    }

    /// Time-integrated Stokes image `[row][col][stokes]` over all bins.
    pub fn integrated_stokes(&self) -> Vec<f64> {
        let plane = self.width * self.height * 4;
        let mut out = vec![0.0; plane];
        for bin in 0..self.time_bins.bins {
            let base = bin * plane;
            for (o, c) in out.iter_mut().zip(&self.cube[base..base + plane]) {
                *o += c;
            }
        }
        out
    }

    /// Energy image (J per pixel, row-major) for a gate, seen through an
    /// analyzer. Bins partially inside the gate count in proportion to their
    /// overlap (arrivals are taken as uniform inside a bin).
    pub fn gated_image(&self, gate: Gate, analyzer: &Analyzer) -> Vec<f64> {
        let mueller = analyzer_mueller(analyzer);
        let pixels = self.width * self.height;
        let mut stokes_sum = vec![[0.0f64; 4]; pixels];
        let tb = self.time_bins;
        let (g0, g1) = (gate.delay_s, gate.delay_s + gate.width_s);
        for bin in 0..tb.bins {
            let b0 = tb.start_s + bin as f64 * tb.bin_width_s;
            let overlap = ((g1.min(b0 + tb.bin_width_s) - g0.max(b0)) / tb.bin_width_s).clamp(0.0, 1.0);
            if overlap == 0.0 {
                continue;
            }
            let base = bin * pixels * 4;
            for (p, acc) in stokes_sum.iter_mut().enumerate() {
                let i = base + p * 4;
                for (a, &c) in acc.iter_mut().zip(&self.cube[i..i + 4]) {
                    *a += overlap * c;
                }
            }
        }
        stokes_sum.into_iter().map(|s| stokes::apply(&mueller, s)[0]).collect()
    }
}

/// Mueller matrix of the analyzer: retarder first, then polarizer.
pub fn analyzer_mueller(analyzer: &Analyzer) -> stokes::Mueller {
    let mut m = stokes::IDENTITY;
    if let Some(r) = analyzer.retarder {
        m = stokes::multiply(&stokes::linear_retarder(r.fast_axis_rad, r.retardance_rad), &m);
    }
    if let Some(p) = analyzer.polarizer {
        m = stokes::multiply(&stokes::linear_polarizer(p.axis_rad), &m);
    }
    m
}
