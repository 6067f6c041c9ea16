//! A render split with `--shard K/N` and put back together with `undique
//! merge` is the one-process render byte for byte (cube, image, waveform,
//! cube description, summary less its wall-clock fields), whatever the
//! number of shards; parts that do not belong together are refused, with
//! the reason, before anything is written.

use std::path::{Path, PathBuf};

mod common;
use common::cli::{ok, undique};

/// The summary without the fields that say how long the run took.
fn summary_less_wall_clock(dir: &Path) -> serde_json::Value {
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    let m = v.as_object_mut().unwrap();
    assert!(m.remove("wall_s").is_some() && m.remove("photons_per_s").is_some() && m.remove("peak_rss_bytes").is_some());
    v
}

fn assert_same_outputs(a: &Path, b: &Path, what: &str) {
    for f in ["cube.npy", "image.png", "waveform.csv", "cube.json"] {
        let (x, y) = (std::fs::read(a.join(f)).unwrap(), std::fs::read(b.join(f)).unwrap());
        assert!(x == y, "{what}: {f} differs from the one-process render");
    }
    assert_eq!(summary_less_wall_clock(a), summary_less_wall_clock(b), "{what}: summary.json");
}

/// Renders `args` as `shards` shards into `parts/`, merges into `merged/`.
fn render_in_shards(dir: &Path, args: &[&str], shards: u64) -> PathBuf {
    let parts = dir.join(format!("parts{shards}"));
    for k in 0..shards {
        let shard = format!("{k}/{shards}");
        let mut a = args.to_vec();
        a.extend(["--shard", &shard, "-o", parts.to_str().unwrap()]);
        let stdout = ok(dir, &a);
        assert!(stdout.contains(&format!("shard {k}/{shards}")), "{stdout}");
    }
    let merged = dir.join(format!("merged{shards}"));
    let stdout = ok(dir, &["merge", parts.to_str().unwrap(), "-o", merged.to_str().unwrap()]);
    assert!(stdout.contains(&format!("merged:      {shards} shards")), "{stdout}");
    merged
}

#[test]
fn shards_merged_are_the_one_process_render_byte_for_byte() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // 20 000 photons are 5 chunks: 5 shards of one chunk each, 2 shards of 3 and 2.
    let args = ["render", "-n", "20000", "-t", "2", "--seed", "7"];
    let mut one = args.to_vec();
    one.extend(["-o", "one"]);
    ok(d, &one);
    for shards in [1, 2, 5] {
        let merged = render_in_shards(d, &args, shards);
        assert_same_outputs(&d.join("one"), &merged, &format!("{shards} shards"));
    }
    // More shards than chunks: some shards are empty, the merge is still exact.
    let small = ["render", "-n", "9000", "-t", "1", "--mode", "direct"];
    let mut one = small.to_vec();
    one.extend(["-o", "one-small"]);
    ok(d, &one);
    let merged = render_in_shards(d, &small, 4);
    assert_same_outputs(&d.join("one-small"), &merged, "4 shards of 3 chunks");
}

#[test]
fn a_scene_file_is_found_again_by_the_merge_and_thread_counts_do_not_matter() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let scenes = d.join("scenes");
    std::fs::create_dir(&scenes).unwrap();
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/default.toml")).unwrap();
    std::fs::write(scenes.join("fog.toml"), text).unwrap();
    ok(d, &["render", "scenes/fog.toml", "-n", "12000", "-t", "1", "-o", "one"]);
    for (k, t) in [(0, "2"), (1, "1"), (2, "2")] {
        ok(d, &["render", "scenes/fog.toml", "-n", "12000", "-t", t, "--shard", &format!("{k}/3"), "-o", "parts"]);
    }
    // Merged from another directory, the files given one by one in any order.
    let elsewhere = d.join("elsewhere");
    std::fs::create_dir(&elsewhere).unwrap();
    let part = |k: u64| d.join("parts").join(format!("partial-{k:04}-of-0003.undqpart")).display().to_string();
    ok(&elsewhere, &["merge", &part(2), &part(0), &part(1), "-o", "../merged"]);
    let mut a = summary_less_wall_clock(&d.join("one"));
    let mut b = summary_less_wall_clock(&d.join("merged"));
    // The largest thread count of a part is reported; the result does not depend on it.
    assert_eq!((a["threads"].as_u64(), b["threads"].as_u64()), (Some(1), Some(2)));
    a.as_object_mut().unwrap().remove("threads");
    b.as_object_mut().unwrap().remove("threads");
    assert_eq!(a, b);
    for f in ["cube.npy", "image.png", "waveform.csv", "cube.json"] {
        assert!(std::fs::read(d.join("one").join(f)).unwrap() == std::fs::read(d.join("merged").join(f)).unwrap(), "{f}");
    }
}

#[test]
fn parts_that_do_not_belong_together_are_refused_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // Shard K of a direct run of `photons` photons with `seed`, into `out`.
    let shard = |k: &str, photons: &str, seed: &str, out: &str| {
        ok(d, &["render", "-t", "1", "--mode", "direct", "-n", photons, "--seed", seed, "--shard", k, "-o", out]);
    };
    shard("0/3", "8192", "1", "p");
    shard("1/3", "8192", "1", "p");
    shard("2/3", "8192", "2", "other-seed");
    shard("2/3", "9000", "1", "other-count");
    shard("2/4", "8192", "1", "other-split");
    let p = |k: u64| format!("p/partial-{k:04}-of-0003.undqpart");
    let refused = |args: &[&str], expect: &str| {
        let (code, stdout, stderr) = undique(d, args);
        assert_eq!(code, 2, "{args:?}: {stdout} {stderr}");
        assert!(stderr.contains(expect), "{args:?}: expected `{expect}` in: {stderr}");
        assert!(!d.join("m").exists(), "{args:?}: nothing is written");
    };
    refused(&["merge", "p", "-o", "m"], "1 of 3 shards missing: shard 2");
    refused(&["merge", &p(0), &p(1), &p(1), "-o", "m"], "shard 1 of 3 is given twice");
    refused(&["merge", "p", "other-seed", "-o", "m"], "seed 2 against 1");
    refused(&["merge", "p", "other-count", "-o", "m"], "photon count 9000 against 8192");
    refused(&["merge", "p", "other-split", "-o", "m"], "shard count 4 against 3");
    refused(&["merge", "-o", "m", "no-such-dir"], "no-such-dir");
    std::fs::create_dir(d.join("empty")).unwrap();
    refused(&["merge", "empty", "-o", "m"], "no .undqpart files");
    // A damaged part is named.
    let full = std::fs::read(d.join(p(1))).unwrap();
    std::fs::write(d.join("p").join("cut.undqpart"), &full[..full.len() / 2]).unwrap();
    refused(&["merge", &p(0), "p/cut.undqpart", "-o", "m"], "cut.undqpart");
    std::fs::remove_file(d.join("p").join("cut.undqpart")).unwrap();
    // A scene given with --scene must be the parts' scene.
    std::fs::write(d.join("other.toml"), "[range]\nbackground_m = 20.0\n[[source]]\nkind = \"beam\"\nwavelength_nm = 532.0\npulse_energy_j = 1e-3\n[camera]\naperture_diameter_m = 0.05\nfocal_length_mm = 50.0\npixels = 8\nfov_mrad = 100.0\n").unwrap();
    shard("2/3", "8192", "1", "p");
    refused(&["merge", "p", "--scene", "other.toml", "-o", "m"], "the parts were rendered from scene");
    ok(d, &["merge", "p", "-o", "m"]);
    // Bad shard arguments are refused before any work.
    let (code, _, stderr) = undique(d, &["render", "--shard", "3/3"]);
    assert_eq!(code, 2);
    assert!(stderr.contains("numbered 0 to 2"), "{stderr}");
}

#[test]
fn mpi_without_the_feature_says_how_to_get_it() {
    if cfg!(feature = "mpi") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (code, _, stderr) = undique(dir.path(), &["render", "--mpi", "-n", "1000"]);
    assert_eq!(code, 2);
    assert!(stderr.contains("--features mpi") && stderr.contains("--shard"), "{stderr}");
}

/// The exact sums lose nothing a float sum keeps: deep in a thick cloud,
/// where the local estimate scores down to 10⁻⁴⁰ photon weights, every cube
/// cell equals the f64 sum of its detections to 10⁻¹² or to the cube's unit
/// per detection (a cell holding only such faint scores may read 0), and
/// that unit is at most 2 E × 2⁻¹¹⁸ (E the pulse energy, whatever the
/// photon count): 4·10⁻³⁹ J here, 20 orders of magnitude below the energy
/// of one photon.
#[test]
fn exact_sums_keep_what_a_float_sum_keeps() {
    use undique::engine::estimator::Detection;
    use undique::engine::runner::OutputSink;
    use undique::engine::{render_with, ApertureSampling, Mode, RenderOptions};
    struct Raw {
        pixels: usize,
        cube: Vec<f64>,
        count: Vec<u32>,
        faintest: f64,
    }
    impl OutputSink for Raw {
        fn record(&mut self, d: &Detection) {
            let i = (d.bin as usize * self.pixels + d.pixel as usize) * 4;
            for k in 0..4 {
                self.cube[i + k] += d.stokes_j[k];
                self.count[i + k] += 1;
            }
            if d.stokes_j[0] > 0.0 {
                self.faintest = self.faintest.min(d.stokes_j[0]);
            }
        }
    }
    // Optical depth 30 in front of a small aperture: transmissions down to e⁻³⁰ and far below.
    let scene = undique::scene::parse_scene_str(
        r#"
        [range]
        background_m = 40.0
        [[source]]
        kind = "beam"
        wavelength_nm = 532.0
        pulse_energy_j = 1e-3
        divergence_mrad = 50.0
        [camera]
        aperture_diameter_m = 0.02
        focal_length_mm = 50.0
        pixels = 16
        fov_mrad = 80.0
        [[cloud]]
        start_m = 5.0
        end_m = 35.0
        optical_depth = 30.0
        phase = { kind = "henyey_greenstein", g = 0.9 }
        [output]
        time_bin_ns = 2.0
        time_span_ns = 300.0
        "#,
        "thick.toml",
    )
    .unwrap();
    let cells = scene.time_bins.bins * 16 * 16 * 4;
    let mut raw = Raw { pixels: 256, cube: vec![0.0; cells], count: vec![0; cells], faintest: f64::INFINITY };
    let opts = RenderOptions { photons: 3000, seed: 2, threads: Some(2) };
    let r = render_with(&scene, &opts, Mode::SemiAnalytic(ApertureSampling::Auto), &mut [&mut raw], None).unwrap();
    let photon_weight = 1e-3 / 3000.0;
    assert!(raw.faintest < 1e-30 * photon_weight, "faintest detection {:e} photon weights", raw.faintest / photon_weight);
    // 3000 photons: 2⁻⁽¹¹⁸⁻¹²⁾ photon weights.
    let unit_j = photon_weight * 2f64.powi(-106);
    assert!(unit_j < 1e-38);
    let mut worst = 0.0f64;
    for i in 0..cells {
        let (exact, float) = (r.cube[i], raw.cube[i]);
        let allowed = 1e-12 * float.abs() + raw.count[i] as f64 * unit_j;
        assert!((exact - float).abs() <= allowed, "cell {i}: {exact:e} J against the float sum {float:e} J ({} detections)", raw.count[i]);
        if float != 0.0 {
            worst = worst.max(((exact - float) / float).abs());
        }
    }
    let total: f64 = raw.cube.iter().step_by(4).sum();
    assert!((r.received[0].sum / total - 1.0).abs() < 1e-12);
    eprintln!("faintest detection {:e} photon weights; worst cell {worst:e} relative", raw.faintest / photon_weight);
}
