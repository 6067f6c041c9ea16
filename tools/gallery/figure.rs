//! What one of the paper's examples (section 4, figures 5 to 7) hands the
//! gallery: its images and plots as plain numbers, and the comparison of what
//! it measured with the physics it expects.
//!
//! The example modules (`fig5.rs`, `fig6.rs`, `fig7.rs`) only simulate and
//! analyse; `main.rs` turns a [`FigureReport`] into pictures and a section of
//! `docs/gallery.md`. The tests in `tests/paper_fig*.rs` run the same modules
//! at small photon counts and assert on [`Check::holds`] and the numbers.
#![allow(dead_code)]

use std::path::PathBuf;

/// How an image's values should be shown (intensity, range with NaN as
/// "no range", signed), and one curve of a plot: the library's own types.
pub use undique::output::plot::{LinePlot, Series};
pub use undique::output::tone::Tone;

/// One image: row-major `values`, row 0 at the top.
#[derive(Clone, Debug)]
pub struct ImagePanel {
    /// File stem of the picture (`fig5_od3_gated`).
    pub name: String,
    /// One line under the picture: what it is, the gate, the photon count.
    pub caption: String,
    pub width: usize,
    pub height: usize,
    pub values: Vec<f64>,
    /// Unit of `values` (`J`, `m`, ``).
    pub unit: String,
    pub tone: Tone,
    /// Full field of view across the image, mrad (for a scale bar); 0 if none.
    pub fov_mrad: f64,
}

/// A line plot, named for its file.
#[derive(Clone, Debug)]
pub struct PlotPanel {
    pub name: String,
    pub plot: LinePlot,
}

/// One comparison with the expected physics.
#[derive(Clone, Debug)]
pub struct Check {
    pub what: String,
    pub expected: String,
    pub measured: String,
    pub holds: bool,
}

/// Everything one example produced.
#[derive(Clone, Debug)]
pub struct FigureReport {
    /// `fig5`, `fig6`, `fig7`.
    pub id: &'static str,
    pub title: String,
    /// The scene files used, relative to the repository root.
    pub scenes: Vec<PathBuf>,
    pub photons: u64,
    /// CPU and wall time of the whole example (renders and analysis), s.
    pub cpu_s: f64,
    pub wall_s: f64,
    pub images: Vec<ImagePanel>,
    pub plots: Vec<PlotPanel>,
    pub checks: Vec<Check>,
    /// A short paragraph for the gallery page: what the pictures show.
    pub notes: String,
}

/// Process CPU time so far (user + system), s.
pub fn process_cpu_s() -> f64 {
    use nix::sys::resource::{getrusage, UsageWho};
    match getrusage(UsageWho::RUSAGE_SELF) {
        Ok(u) => {
            let t = |tv: nix::sys::time::TimeVal| tv.tv_sec() as f64 + tv.tv_usec() as f64 * 1e-6;
            t(u.user_time()) + t(u.system_time())
        }
        Err(_) => f64::NAN,
    }
}
