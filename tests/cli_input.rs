//! The command line takes what a user types: counts written `1e6`,
//! negative values without `=`, scene names in any script, and it refuses
//! runs that would take days and bad scenes before any work.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A small scene that renders in a blink.
const TINY: &str = r#"
[range]
background_m = 20.0
[[source]]
kind = "beam"
wavelength_nm = 532.0
pulse_energy_j = 1e-3
[camera]
aperture_diameter_m = 0.05
focal_length_mm = 50.0
pixels = 8
fov_mrad = 100.0
"#;

/// Runs undique in `dir`; (exit code, stdout, stderr). A run that is not
/// refused up front would render for days: it is killed after a minute.
fn undique(dir: &Path, args: &[&str]) -> (i32, String, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_undique"))
        .current_dir(dir)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run undique");
    let start = Instant::now();
    while child.try_wait().expect("wait").is_none() {
        if start.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("undique {args:?} still running after a minute");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = child.wait_with_output().expect("output");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn tiny_scene(dir: &Path, file: &str, name: &str) -> String {
    std::fs::write(dir.join(file), format!("name = {name:?}\n{TINY}")).unwrap();
    file.to_string()
}

#[test]
fn photon_counts_as_people_write_them() {
    let dir = tempfile::tempdir().unwrap();
    // Accepted: the error is about the missing scene, not the count.
    let (code, _, err) = undique(dir.path(), &["render", "--photons", "1e6", "missing.toml"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("missing.toml") && !err.contains("--photons"), "{err}");
    let (code, _, err) = undique(dir.path(), &["render", "--photons", "1e30", "missing.toml"]);
    assert_eq!(code, 2);
    assert!(err.contains("`1e30` is too large: at most 1000000000000000"), "{err}");
    // A negative value is read as the option's value, without `=-5`.
    let (code, _, err) = undique(dir.path(), &["render", "--photons", "-5", "missing.toml"]);
    assert_eq!(code, 2);
    assert!(err.contains("must be at least 1") && !err.contains("unexpected argument"), "{err}");
    let (code, _, err) = undique(dir.path(), &["bench", "--fom", "--optical-depths", "-3"]);
    assert_eq!(code, 2);
    assert!(err.contains("`-3` is not a finite number > 0"), "{err}");
}

#[test]
fn a_run_of_days_needs_yes() {
    let dir = tempfile::tempdir().unwrap();
    let scene = tiny_scene(dir.path(), "tiny.toml", "tiny");
    let (code, _, err) = undique(dir.path(), &["render", "--photons", "1e15", "-t", "1", &scene]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("1e15 photons will take about") && err.contains("give --yes to run it"), "{err}");
    assert!(err.contains("the image cube takes") && err.contains(" MB"), "{err}");
    assert!(!dir.path().join("out").exists(), "nothing is rendered");
}

#[test]
fn scene_names_in_any_script_keep_their_own_directory() {
    let dir = tempfile::tempdir().unwrap();
    for (file, name) in [("a.toml", "霧の中"), ("b.toml", "Туман"), ("c.toml", "🌫"), ("d.toml", "🌧")] {
        let scene = tiny_scene(dir.path(), file, name);
        let (code, _, err) = undique(dir.path(), &["render", "--photons", "2000", "-t", "1", &scene]);
        assert_eq!(code, 0, "{err}");
    }
    let mut dirs: Vec<String> = std::fs::read_dir(dir.path().join("out"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    dirs.sort();
    assert_eq!(dirs.len(), 4, "{dirs:?}");
    assert!(dirs.contains(&"霧の中".to_string()) && dirs.contains(&"Туман".to_string()), "{dirs:?}");
    assert_eq!(dirs.iter().filter(|d| d.starts_with("scene-")).count(), 2, "{dirs:?}");
}

#[test]
fn serve_checks_every_scene_before_rendering_any() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("bad.toml"), "[range]\nbackground_m = \"far\"\n").unwrap();
    let (code, _, err) =
        undique(dir.path(), &["serve", "--also", "bad.toml", "--link", "loopback", "--photons", "1e6"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("bad.toml:2:16: field `range.background_m`: expected a number in metres"), "{err}");
    assert!(!err.contains("rendering"), "the embedded scene was rendered first:\n{err}");
}

#[test]
fn serve_checks_its_links_and_rig_file_before_rendering() {
    let dir = tempfile::tempdir().unwrap();
    // A directory, a file far too large, and a bad link: each refused at once.
    std::fs::create_dir(dir.path().join("rig.d")).unwrap();
    std::fs::write(dir.path().join("big.toml"), vec![b'#'; (1 << 20) + 1]).unwrap();
    for (args, want) in [
        (vec!["serve", "--rig", "rig.d", "--photons", "1e6"], "a directory, not a rig file"),
        (vec!["serve", "--rig", "big.toml", "--photons", "1e6"], "larger than the 1 MiB limit for a rig file"),
        (vec!["serve", "--link", "carrier-pigeon", "--photons", "1e6"], "carrier-pigeon"),
    ] {
        let (code, _, err) = undique(dir.path(), &args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
        assert!(!err.contains("rendering"), "{args:?}: the scene was rendered first:\n{err}");
    }
}
