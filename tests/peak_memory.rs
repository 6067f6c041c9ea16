//! The engine's memory must not grow with the photon count (issue #17):
//! chunk outputs wait in a bounded window and are recycled, and without
//! output sinks the workers add their detections straight into the cube.
//! Each render runs in a fresh process, which reports its own peak resident
//! memory (Linux `VmHWM`) as `peak_rss_bytes` in summary.json; a render of
//! 5× the photons may need at most 10 % more.

mod common;

use common::cli::ok;
use std::path::Path;

fn peak_rss_bytes(dir: &Path) -> Option<u64> {
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    v["peak_rss_bytes"].as_u64()
}

#[test]
fn peak_memory_does_not_grow_with_the_photon_count() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/memory/flat.toml");
    let render = |photons: u64| {
        let out = tmp.path().join(photons.to_string());
        let args = ["render", scene.to_str().unwrap(), "--photons", &photons.to_string(), "--threads", "2", "--quiet", "--out", out.to_str().unwrap()];
        ok(tmp.path(), &args);
        peak_rss_bytes(&out)
    };
    // 10 chunks fill the window of 2 threads (4 chunks ahead of the merge).
    let (Some(small), Some(large)) = (render(40_960), render(204_800)) else {
        eprintln!("no VmHWM on this system: nothing to compare");
        return;
    };
    let mb = |b: u64| b as f64 / 1e6;
    eprintln!("peak RSS: {:.1} MB for 40 960 photons, {:.1} MB for 204 800", mb(small), mb(large));
    assert!(
        large as f64 <= 1.10 * small as f64,
        "peak memory grew with the photon count: {:.1} MB for 40 960 photons, {:.1} MB for 204 800",
        mb(small),
        mb(large)
    );
}
