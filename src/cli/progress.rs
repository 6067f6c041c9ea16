//! The progress display of long runs: an indicatif bar on a terminal, a
//! plain line every 10 % elsewhere (CI logs, pipes), nothing for the first
//! second.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressState, ProgressStyle};
use std::io::IsTerminal;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use undique::engine::Progress;

/// Runs `run` with a progress callback for `photons` photons on stderr; the
/// bar appears only once the run has lasted a second.
pub fn with_progress<T>(photons: u64, run: impl FnOnce(Progress) -> T) -> T {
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
    // line every 10 % instead, once the run has lasted a second.
    let plain = !std::io::stderr().is_terminal();
    let printed_tenths = AtomicU64::new(0);
    let t0 = Instant::now();
    let progress = |n: u64, total: u64| {
        let previous = done.fetch_max(n, Ordering::Relaxed);
        if n > previous {
            if total != photons {
                bar.set_length(total);
            }
            bar.set_position(n);
            let tenths = n * 10 / total.max(1);
            let elapsed = t0.elapsed().as_secs_f64();
            if plain && elapsed >= 1.0 && tenths > printed_tenths.fetch_max(tenths, Ordering::Relaxed) {
                let eta = elapsed * (total - n) as f64 / n as f64;
                eprintln!("render: {} % ({n}/{total} photons, {elapsed:.1} s, eta {eta:.0} s)", tenths * 10);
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
