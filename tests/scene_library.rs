//! `undique library`: a sweep planned into scene files, rendered as shards,
//! merged into the scene cache, holds for every scene exactly what a
//! one-process render gives (what `serve` would have rendered itself), and
//! `serve --library` loads them from that cache. Bad sweeps are refused
//! with the reason.

use undique::engine::{render_with, ApertureSampling, Mode, RenderOptions};
use undique::sensor::cache;

mod common;
use common::cli::{ok, undique};

const BASE: &str = include_str!("library/base.toml");

const SWEEP: &str = r#"
base = "base.toml"
photons = 9000
seed = 4
[[sweep]]
key = "cloud.0.optical_depth"
values = [0.5, 2.0]
[[sweep]]
key = "range.background_m"
values = [2.5, 3.0]
"#;

#[test]
fn a_library_rendered_in_shards_is_what_one_process_renders() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("base.toml"), BASE).unwrap();
    std::fs::write(d.join("sweep.toml"), SWEEP).unwrap();
    let stdout = ok(d, &["library", "plan", "sweep.toml", "-o", "lib"]);
    assert!(stdout.contains("4 scenes of 9000 photons, seed 4"), "{stdout}");
    for k in 0..3 {
        ok(d, &["library", "render", "lib", "--shard", &format!("{k}/3"), "-t", "1"]);
    }
    let stdout = ok(d, &["library", "merge", "lib"]);
    assert!(stdout.contains("(4 scenes)"), "{stdout}");

    let manifest: serde_json::Value = serde_json::from_slice(&std::fs::read(d.join("lib/library.json")).unwrap()).unwrap();
    let scenes = manifest["scenes"].as_array().unwrap();
    assert_eq!(scenes.len(), 4);
    // The last axis varies fastest.
    assert_eq!(scenes[1]["values"], serde_json::json!([["cloud.0.optical_depth", "0.5"], ["range.background_m", "3.0"]]));
    for entry in scenes {
        let scene = undique::scene::load_scene_file(&d.join("lib").join(entry["file"].as_str().unwrap())).unwrap();
        assert_eq!(scene.hash, entry["hash"].as_str().unwrap());
        let path = cache::cache_path(&scene, 9000, 4, &d.join("lib/cache"));
        let merged = cache::read_file(&path, &scene.hash, 9000, 4).expect("the merge wrote the cache file");
        let opts = RenderOptions { photons: 9000, seed: 4, threads: Some(1) };
        let one = render_with(&scene, &opts, Mode::SemiAnalytic(ApertureSampling::Auto), &mut [], None).unwrap();
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&merged.cube), bits(&one.cube), "{}: cube", scene.name);
        assert_eq!(merged.waveform, one.waveform, "{}: waveform", scene.name);
        assert_eq!(merged.received_by_order, one.received_by_order);
        assert_eq!(merged.budget, one.budget);
        assert_eq!((merged.scatterings, merged.variance_reduction), (one.scatterings, one.variance_reduction));
        // What serve does with it: a cache hit.
        let (_, outcome) = cache::load_or_render_report(&scene, 9000, 4, &d.join("lib/cache"), None).unwrap();
        assert!(outcome.is_hit(), "{}: {outcome:?}", scene.name);
    }
    // serve --library loads the four scenes from the cache.
    let (code, stdout, stderr) = undique(d, &["serve", "--library", "lib", "--link", "loopback"]);
    assert_eq!(code, 0, "{stdout}\n{stderr}");
    assert_eq!(stderr.matches("from the cache").count(), 4, "{stderr}");
    assert!(stdout.contains("4 scene(s)"), "{stdout}");
    // A scene missing from the cache is not quietly rendered at the library's photon count.
    let first = undique::scene::load_scene_file(&d.join("lib/scenes/0000.toml")).unwrap();
    std::fs::remove_file(cache::cache_path(&first, 9000, 4, &d.join("lib/cache"))).unwrap();
    let (code, _, stderr) = undique(d, &["serve", "--library", "lib", "--link", "loopback"]);
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("run `undique library merge` first"), "{stderr}");
}

#[test]
fn bad_sweeps_and_incomplete_libraries_are_refused_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("base.toml"), BASE).unwrap();
    let refused = |sweep: &str, expect: &str| {
        std::fs::write(d.join("bad.toml"), sweep).unwrap();
        let (code, stdout, stderr) = undique(d, &["library", "plan", "bad.toml", "-o", "never"]);
        assert_eq!(code, 2, "{stdout} {stderr}");
        assert!(stderr.contains(expect), "expected `{expect}` in: {stderr}");
    };
    refused(&SWEEP.replace("cloud.0.optical_depth", "cloud.3.optical_depth"), "has 1 entries");
    refused(&SWEEP.replace("cloud.0.optical_depth", "fog.depth"), "no `fog`");
    // A value the scene rules refuse names the sweep point and the field.
    refused(&SWEEP.replace("[0.5, 2.0]", "[0.5, -2.0]"), "cloud.0.optical_depth=-2.0");
    refused(&SWEEP.replace("photons = 9000", "photons = 0"), "photons");
    refused(&SWEEP.replace("seed = 4", "seed = 4\ncolour = 1"), "unknown field `colour`");
    refused(&SWEEP.replace("base.toml", "nowhere.toml"), "nowhere.toml");
    refused(&SWEEP.replace("range.background_m", "cloud.0.optical_depth"), "swept twice");

    std::fs::write(d.join("sweep.toml"), SWEEP).unwrap();
    ok(d, &["library", "plan", "sweep.toml", "-o", "lib"]);
    let (code, _, stderr) = undique(d, &["library", "plan", "sweep.toml", "-o", "lib"]);
    assert_eq!(code, 2);
    assert!(stderr.contains("already holds a library"), "{stderr}");
    // One shard of two rendered: the merge names what is missing.
    ok(d, &["library", "render", "lib", "--shard", "0/2", "-t", "1"]);
    let (code, _, stderr) = undique(d, &["library", "merge", "lib"]);
    assert_eq!(code, 2);
    assert!(stderr.contains("1 of 2 shards missing: shard 1"), "{stderr}");
    // A scene file edited after planning is caught.
    let scene = d.join("lib/scenes/0002.toml");
    let text = std::fs::read_to_string(&scene).unwrap();
    std::fs::write(&scene, text.replace("optical_depth = 2.0", "optical_depth = 2.5")).unwrap();
    let (code, _, stderr) = undique(d, &["library", "render", "lib", "--shard", "1/2"]);
    assert_eq!(code, 2);
    assert!(stderr.contains("changed since the library was planned"), "{stderr}");
}
