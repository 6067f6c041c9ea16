//! The Monte Carlo photon engine: transport structures built from a scene
//! (medium, geometry, camera, sources), the photon history, estimators that
//! score contributions on the detector, and the parallel, deterministic
//! driver that assembles a [`RenderResult`].

pub mod aperture;
pub mod camera;
pub mod estimator;
pub mod exact_sum;
pub mod fom;
pub mod geometry;
pub mod local_estimate;
pub mod medium;
pub mod natural_light;
pub mod phase_lut;
pub mod ray_distance;
pub mod result;
pub mod runner;
pub mod source;
pub mod statistics;
pub mod stratify;
pub mod sums;
pub mod transport;
pub mod variance_reduction;
pub mod ziggurat;

pub use local_estimate::ApertureSampling;
pub use result::RenderResult;
pub use runner::{render_with, Mode};

/// How to run a render.
#[derive(Clone, Debug)]
pub struct RenderOptions {
    /// Photons launched, all sources together.
    pub photons: u64,
    pub seed: u64,
    /// Worker threads; `None` uses all cores. Output does not depend on it.
    pub threads: Option<usize>,
}

/// Progress callback: (photons done, photons total).
pub type Progress<'a> = &'a (dyn Fn(u64, u64) + Sync);

#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    #[error("photon count must be at least 1")]
    NoPhotons,
    #[error("thread count must be at least 1")]
    NoThreads,
    #[error("cannot start the worker thread pool: {0}")]
    ThreadPool(String),
    #[error("scene has no source")]
    NoSource,
}

/// Runs the Monte Carlo simulation of `scene` (direct propagation).
pub fn render(
    scene: &crate::scene::Scene,
    opts: &RenderOptions,
    progress: Option<Progress>,
) -> Result<RenderResult, EngineError> {
    runner::render(scene, opts, progress)
}
