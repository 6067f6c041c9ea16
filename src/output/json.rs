//! `cube.json` (what the cube's axes and values mean) and `summary.json`
//! (run statistics).

use super::csv::range_of_time_m;
use super::png::ImageReport;
use super::{write_bytes_atomic, OutputError, OutputOptions, CUBE_NPY, IMAGE_PNG};
use crate::engine::result::RenderResult;
use crate::numbers::round_sig;
use crate::scene::Scene;
use serde_json::{json, Value};
use std::path::Path;

pub const STOKES_REFERENCE: &str = "Stokes vectors are given before the analyzer, in the image frame of \
the camera: Q > 0 is light polarized along the camera's right axis (the direction in which columns \
increase), U > 0 is light polarized at 45 degrees from the right axis toward the up axis (toward row 0), \
and V > 0 is a field rotating from the right axis toward the up axis. Row 0 is the top of the image, \
column 0 its left edge.";

pub const RANGE_OF_TIME: &str = "Times are measured from the emission time reference of the sources; \
the one-way range of a round-trip time t is range_m = c t / (2 n), with c = 299792458 m/s and n the \
refractive index of the medium.";

// Values derived from the scene by unit conversion (time_bin_ns,
// pixel_pitch_um, the gate) are rounded to 12 significant digits: the scene
// said 0.1 ns, and 0.10000000000000002 is only the noise of 0.1e-9 × 1e9.
// Measured values (energies, rates) are written as they are.

fn write_json(path: &Path, value: &Value) -> Result<(), OutputError> {
    let mut text = serde_json::to_string_pretty(value).expect("JSON values serialize");
    text.push('\n');
    write_bytes_atomic(path, text.as_bytes())
}

pub(super) fn write_cube_json(path: &Path, r: &RenderResult, image: &ImageReport) -> Result<(), OutputError> {
    let tb = r.time_bins;
    let value = json!({
        "file": CUBE_NPY,
        "dtype": "float32, little-endian (NumPy '<f4')",
        "shape": [tb.bins, r.height, r.width, 4],
        "layout": "[time_bin][row][col][stokes]",
        "stokes": ["I", "Q", "U", "V"],
        "units": "J",
        "units_note": "energy received per pixel per time bin",
        "time_start_ns": round_sig(tb.start_s * 1e9),
        "time_bin_ns": round_sig(tb.bin_width_s * 1e9),
        "time_end_ns": round_sig(tb.end_s() * 1e9),
        "bins": tb.bins,
        "width": r.width,
        "height": r.height,
        "pixel_pitch_um": round_sig(r.pixel_pitch_m * 1e6),
        "row_order": "row 0 = top of image, column 0 = left of image",
        "stokes_reference": STOKES_REFERENCE,
        "refractive_index": r.refractive_index,
        "range_start_m": round_sig(range_of_time_m(tb.start_s, r.refractive_index)),
        "range_bin_m": round_sig(range_of_time_m(tb.bin_width_s, r.refractive_index)),
        "range_of_time": RANGE_OF_TIME,
        "image_file": IMAGE_PNG,
        "image_j_per_count": image.j_per_count,
        "scene_name": r.scene_name,
        "scene_hash": r.scene_hash,
    });
    write_json(path, &value)
}

pub(super) fn write_summary_json(
    path: &Path,
    scene: &Scene,
    r: &RenderResult,
    image: &ImageReport,
    files: &[String],
    options: &OutputOptions,
) -> Result<(), OutputError> {
    let n = r.photons;
    let by_order = |f: &dyn Fn(usize) -> [f64; 4]| {
        json!({ "0": f(0), "1": f(1), "2": f(2), "3+": f(3) })
    };
    let photons_per_s = if r.wall_s > 0.0 { r.photons as f64 / r.wall_s } else { 0.0 };
    let gate = scene.camera.gate;
    let value = json!({
        "version": env!("CARGO_PKG_VERSION"),
        "mode": r.mode,
        "scatterings": r.scatterings,
        "scene_name": r.scene_name,
        "scene_hash": r.scene_hash,
        "seed": r.seed,
        "photons": r.photons,
        "interactions": r.interactions,
        "threads": r.threads,
        "wall_s": r.wall_s,
        "photons_per_s": photons_per_s,
        "peak_rss_bytes": peak_rss_bytes(),
        "received_j": r.received_j(),
        "received_stderr_j": r.received_stderr_j(),
        "received_by_order_j": by_order(&|k| r.received_by_order[k].map(|t| t.sum)),
        "received_by_order_stderr_j": by_order(&|k| r.received_by_order[k].map(|t| t.stderr(n))),
        "energy_budget_j": r.budget,
        "variance_reduction": variance_reduction_json(scene, r),
        "statistics": r.statistics,
        "image_j_per_count": image.j_per_count,
        "image_max_j": image.max_j,
        "image_scale": image,
        "image_gate_ns": [round_sig(gate.delay_s * 1e9), round_sig((gate.delay_s + gate.width_s) * 1e9)],
        "image_analyzer": scene.camera.analyzer,
        "gate_sweep_ns": options.gate_sweep.map(|s| json!({
            "delays_ns": s.delays_s().iter().map(|d| round_sig(d * 1e9)).collect::<Vec<_>>(),
            "width_ns": round_sig(gate.width_s * 1e9),
        })),
        "files": files,
    });
    write_json(path, &value)
}

/// The largest resident set this process has had (Linux `VmHWM`), bytes;
/// `null` where the kernel does not say.
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.trim_start_matches("VmHWM:").trim().trim_end_matches("kB").trim().parse().ok()?;
    Some(kib * 1024)
}

/// What variance reduction did: the counts of split and killed photons,
/// and the settings (which apply only to the semi-analytic mode).
fn variance_reduction_json(scene: &Scene, r: &RenderResult) -> serde_json::Value {
    let c = r.variance_reduction;
    let direct = r.mode == "direct";
    json!({
        "active": !direct,
        "split_photons": c.forced_splits + c.window_splits,
        "killed_photons": c.roulette_killed,
        "forced_collision_splits": c.forced_splits,
        "weight_window_splits": c.window_splits,
        "roulette_killed": c.roulette_killed,
        "roulette_survived": c.roulette_survived,
        "receiver_biased_directions": c.receiver_biased,
        "settings": if direct { serde_json::Value::Null } else { json!(scene.variance_reduction) },
    })
}
