//! How long a render will take, said before it starts.
//!
//! `--photons 1e12` is easy to type and takes days. Runs above
//! [`ESTIMATE_ABOVE`] photons are timed on a short pilot render of the same
//! scene, mode and threads first (a few chunks per thread: a fraction of a
//! second, and an upper bound on the time per photon, since warm-up is
//! included); the estimate is printed on stderr beyond [`WARN_ABOVE_S`], and
//! beyond [`CONFIRM_ABOVE_S`] the run needs `--yes`. Memory does not grow
//! with the photon count: the engine merges fixed-size batches into one
//! image cube, whose size is printed with the estimate.

use std::time::Duration;
use undique::engine::{self, runner::CHUNK_PHOTONS, EngineError, RenderOptions};
use undique::numbers::fmt_num;
use undique::scene::Scene;

/// Smaller runs start at once: at the slowest rates seen (about 10⁵
/// photons/s on one core in dense fog) they take under two minutes.
pub const ESTIMATE_ABOVE: u64 = 10_000_000;
/// Estimates beyond this are printed.
pub const WARN_ABOVE_S: f64 = 60.0;
/// Runs estimated beyond an hour need `--yes`.
pub const CONFIRM_ABOVE_S: f64 = 3600.0;

/// What to do about a run: start it, start it with a note, or stop.
pub enum Verdict {
    Go,
    Note(String),
    NeedsYes(String),
}

/// Times a pilot of the render `opts` describes and judges the full run.
pub fn judge(scene: &Scene, opts: &RenderOptions, mode: engine::Mode, yes: bool) -> Result<Verdict, EngineError> {
    if opts.photons <= ESTIMATE_ABOVE {
        return Ok(Verdict::Go);
    }
    let threads = opts.threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let pilot_photons = CHUNK_PHOTONS * 4 * threads as u64;
    let pilot = RenderOptions { photons: pilot_photons, seed: opts.seed, threads: opts.threads };
    let r = engine::render_with(scene, &pilot, mode, &mut [], None)?;
    let rate = pilot_photons as f64 / r.wall_s.max(1e-6);
    let seconds = opts.photons as f64 / rate;
    let cube_bytes = scene.time_bins.bins * scene.camera.pixels * scene.camera.pixels * 4 * 8;
    let estimate = format!(
        "{} photons will take about {} ({} photons/s measured on {} thread(s)); the image cube takes {} whatever the photon count",
        fmt_num(opts.photons as f64),
        fmt_duration(seconds),
        fmt_num((rate / 100.0).round() * 100.0),
        r.threads,
        fmt_megabytes(cube_bytes as f64),
    );
    Ok(if seconds > CONFIRM_ABOVE_S && !yes {
        Verdict::NeedsYes(format!("{estimate}; give --yes to run it, or fewer --photons"))
    } else if seconds > WARN_ABOVE_S {
        Verdict::Note(estimate)
    } else {
        Verdict::Go
    })
}

/// `45 s`, `12 min`, `3.2 h`, `4.5 days`, `31 years`.
pub fn fmt_duration(seconds: f64) -> String {
    let d = Duration::from_secs_f64(seconds.clamp(0.0, 1e18));
    let s = d.as_secs_f64();
    let (value, unit) = match s {
        s if s < 120.0 => (s, "s"),
        s if s < 7200.0 => (s / 60.0, "min"),
        s if s < 2.0 * 86400.0 => (s / 3600.0, "h"),
        s if s < 2.0 * 365.25 * 86400.0 => (s / 86400.0, "days"),
        s => (s / (365.25 * 86400.0), "years"),
    };
    format!("{} {unit}", fmt_num((value * 10.0).round() / 10.0))
}

fn fmt_megabytes(bytes: f64) -> String {
    format!("{} MB", fmt_num((bytes / 1e5).ceil() / 10.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_in_words() {
        assert_eq!(fmt_duration(45.0), "45 s");
        assert_eq!(fmt_duration(720.0), "12 min");
        assert_eq!(fmt_duration(3.2 * 3600.0), "3.2 h");
        assert_eq!(fmt_duration(4.5 * 86400.0), "4.5 days");
        assert!(fmt_duration(1e300).ends_with(" years"));
        assert_eq!(fmt_megabytes(12.3e6), "12.3 MB");
    }
}
