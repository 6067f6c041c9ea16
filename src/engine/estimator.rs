//! Estimators: how a photon history contributes to the detector. Direct
//! mode scores photons that physically cross the aperture; the
//! semi-analytic local estimate (a later estimator) scores a sub-photon at
//! every interaction through `on_interaction`, without touching transport.

use super::result::order_class;
use super::source::Uniform;
use super::transport::{Photon, World};
use crate::scene::Surface;
use glam::DVec3;

/// An interaction at the photon's current position, reported before the
/// photon's direction changes (and before analog absorption is decided).
#[derive(Debug, Clone, Copy)]
pub enum Interaction {
    /// Volume scattering in cloud `layer`.
    Scatter { layer: usize },
    /// Reflection on a surface with the given outward normal (facing the photon).
    Reflect { surface: Surface, normal: DVec3 },
}

/// One contribution to the image cube.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// Time bin.
    pub bin: u32,
    /// Pixel, row-major.
    pub pixel: u32,
    /// Order class (0, 1, 2, 3+).
    pub order: u8,
    /// Energy per Stokes component in the detector frame, J.
    pub stokes_j: [f64; 4],
}

/// Collects the detections of the current history.
#[derive(Debug, Default)]
pub struct HistorySink {
    pub detections: Vec<Detection>,
    /// The history's stratum (semi-analytic mode with stratified emission):
    /// read for the emitted direction, then taken by the uncollided
    /// reflection estimate for its aperture point.
    pub stratum: Option<super::stratify::HistoryStratum>,
}

impl HistorySink {
    pub fn push(&mut self, d: Detection) {
        self.detections.push(d);
    }
}

pub trait Estimator: Sync {
    /// Called before the photon flies `flight_m` in a straight line. Returns
    /// true when the photon is absorbed by the receiver on the way, which
    /// ends its history.
    fn on_flight(&self, world: &World, photon: &Photon, flight_m: f64, sink: &mut HistorySink) -> bool;

    /// Called at every interaction; estimators that score at interactions
    /// (the local estimate) override it.
    fn on_interaction(&self, world: &World, photon: &Photon, event: Interaction, rng: &mut dyn Uniform, sink: &mut HistorySink) {
        let _ = (world, photon, event, rng, sink);
    }

    fn name(&self) -> &'static str;
}

/// Scores light of Stokes `s` (reference axis `m`) and energy factor
/// `energy_j` that reaches aperture point `q` along `dir` at `arrival_s`,
/// after `scatterings` volume scatterings: the thin lens images it, and it
/// counts when it lands on the detector inside the time window.
#[inline]
#[allow(clippy::too_many_arguments)]
pub(super) fn score_arrival(world: &World, q: DVec3, dir: DVec3, arrival_s: f64, s: [f64; 4], m: DVec3, energy_j: f64, scatterings: u32, sink: &mut HistorySink) {
    let camera = world.camera;
    if let (Some(bin), Some(hit)) = (world.time_bins.bin_of(arrival_s), camera.image(q, dir)) {
        let s_det = camera.to_detector_frame(s, dir, m);
        sink.push(Detection {
            bin: bin as u32,
            pixel: (hit.row * camera.pixels + hit.col) as u32,
            order: order_class(scatterings) as u8,
            stokes_j: [energy_j * s_det[0], energy_j * s_det[1], energy_j * s_det[2], energy_j * s_det[3]],
        });
    }
}

/// Direct (analog) estimator: a photon scores only if its path crosses the
/// aperture disk from the scene side; the thin lens then images it.
pub struct DirectCapture;

impl Estimator for DirectCapture {
    #[inline]
    fn on_flight(&self, world: &World, photon: &Photon, flight_m: f64, sink: &mut HistorySink) -> bool {
        let camera = world.camera;
        let Some((s, q)) = camera.aperture_crossing(photon.position, photon.direction, flight_m) else {
            return false;
        };
        let arrival_s = photon.time_s + s / world.speed_m_per_s;
        score_arrival(world, q, photon.direction, arrival_s, photon.stokes, photon.reference, photon.weight_j, photon.scatterings, sink);
        true
    }

    fn name(&self) -> &'static str {
        "direct"
    }
}
