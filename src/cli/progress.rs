//! The progress display of long runs: an indicatif bar on a terminal, a
//! plain line every 5 s elsewhere (CI logs, pipes), nothing for the first
//! second; `--quiet` shows none of it.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressState, ProgressStyle};
use std::io::IsTerminal;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use undique::engine::Progress;

/// Seconds between two plain progress lines.
const PLAIN_EVERY_S: f64 = 5.0;

/// Runs `run` with a progress callback for `photons` photons on stderr; the
/// bar appears only once the run has lasted a second. `quiet`: no display.
pub fn with_progress<T>(photons: u64, quiet: bool, run: impl FnOnce(Progress) -> T) -> T {
    if quiet {
        return run(&|_: u64, _: u64| {});
    }
    let bar = ProgressBar::with_draw_target(Some(photons), ProgressDrawTarget::hidden());
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {wide_bar} {human_pos}/{human_len} photons ({rate}, eta {eta})",
        )
        .expect("valid progress template")
        .with_key("rate", |state: &ProgressState, w: &mut dyn std::fmt::Write| {
            let _ = write!(w, "{:.3e} photons/s", state.per_sec());
        }),
    );
    // Workers may report out of order; show the largest count seen.
    let done = AtomicU64::new(0);
    // Without a terminal (CI logs, pipes) the bar draws nothing: a plain
    // line every few seconds instead.
    let plain = !std::io::stderr().is_terminal();
    // When the next plain line is due, ms since the start.
    let next_line_ms = AtomicU64::new((PLAIN_EVERY_S * 1e3) as u64);
    let t0 = Instant::now();
    let progress = |n: u64, total: u64| {
        let previous = done.fetch_max(n, Ordering::Relaxed);
        if n > previous {
            if total != photons {
                bar.set_length(total);
            }
            bar.set_position(n);
            let elapsed = t0.elapsed().as_secs_f64();
            let now_ms = (elapsed * 1e3) as u64;
            let due = next_line_ms.load(Ordering::Relaxed);
            let mine = now_ms >= due
                && next_line_ms.compare_exchange(due, now_ms + (PLAIN_EVERY_S * 1e3) as u64, Ordering::Relaxed, Ordering::Relaxed).is_ok();
            if plain && mine {
                let rate = n as f64 / elapsed;
                let eta = (total - n) as f64 / rate.max(1e-9);
                eprintln!("render: {} % ({n}/{total} photons, {elapsed:.0} s, {rate:.3e} photons/s, eta {eta:.0} s)", n * 100 / total.max(1));
            }
        }
    };

    let (stop_tx, stop_rx) = mpsc::channel::<()>();
    let revealer = {
        let bar = bar.clone();
        std::thread::spawn(move || {
            if let Err(mpsc::RecvTimeoutError::Timeout) = stop_rx.recv_timeout(Duration::from_secs(1)) {
                bar.set_draw_target(ProgressDrawTarget::stderr());
                bar.enable_steady_tick(Duration::from_millis(200));
            }
        })
    };
    let result = run(&progress);
    drop(stop_tx);
    let _ = revealer.join();
    bar.finish_and_clear();
    result
}
