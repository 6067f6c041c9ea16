//! `undique-client` as a user runs it, against the emulated camera serving
//! the synthetic test pattern on a pty: pixel formats by the names people
//! type, the valid entries listed on error, values echoed with their unit,
//! `exec` of a non-command, a refused gate reported in ns, `--out` naming a
//! file, 12-bit frames scaled for viewing, the device's feature table from
//! the wire, and help text on every option.

use std::path::{Path, PathBuf};
use std::process::Command;
use undique::protocol::table;
use undique::server::harness::{spawn_pty, ServerThread};
use undique::server::{ServerConfig, TestPattern};

struct Run {
    code: i32,
    stdout: String,
    stderr: String,
}

fn client(args: &[&str]) -> Run {
    let out = Command::new(env!("CARGO_BIN_EXE_undique-client")).args(args).output().expect("run undique-client");
    Run {
        code: out.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

fn device() -> (ServerThread, String) {
    let (server, path) = spawn_pty(vec![Box::new(TestPattern::new(16, 8))], ServerConfig::default()).unwrap();
    (server, path.to_string_lossy().into_owned())
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("undique_client_cli_{}_{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn formats_by_the_names_people_type_and_out_as_a_file() {
    let (_server, port) = device();
    let dir = scratch("formats");
    let png = dir.join("trig.png");
    let r = client(&[&port, "trigger", "--delay-ns", "9", "--width-ns", "3.5", "--format", "Float32", "--out", s(&png)]);
    assert_eq!(r.code, 0, "{}{}", r.stdout, r.stderr);
    assert!(png.is_file(), "--out trig.png writes that file, not a directory");
    assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
    assert!(r.stdout.contains("picture scaling: float values x 65535 /"), "{}", r.stdout);

    // Mono12 from the default 12-bit converter: the PNG is scaled, and says so.
    let png12 = dir.join("sub/m12.PNG");
    let r = client(&[&port, "trigger", "--delay-ns", "9", "--width-ns", "3.5", "--format", "mono12", "--out", s(&png12)]);
    assert_eq!(r.code, 0, "{}{}", r.stdout, r.stderr);
    assert!(r.stdout.contains("picture scaling: 12-bit codes x 16"), "{}", r.stdout);
    assert!(png12.is_file());
    // Mono16 from the same converter likewise; the .npy keeps the codes (≤ 4095).
    let npy = dir.join("m16.npy");
    let r = client(&[&port, "trigger", "--delay-ns", "9", "--width-ns", "3.5", "--format", "MONO16", "--out", s(&npy)]);
    assert_eq!(r.code, 0, "{}{}", r.stdout, r.stderr);
    assert!(!r.stdout.contains("picture scaling"), "no picture written: {}", r.stdout);
    let bytes = std::fs::read(&npy).unwrap();
    assert_eq!(bytes.len(), 128 + 16 * 8 * 2);
    assert!(bytes[128..].chunks_exact(2).all(|c| u16::from_le_bytes([c[0], c[1]]) <= 4095));
    let r = client(&[&port, "trigger", "--delay-ns", "9", "--width-ns", "3.5", "--format", "coord3d_c16", "--out", s(&dir.join("frames"))]);
    assert_eq!(r.code, 0, "{}{}", r.stdout, r.stderr);
    assert_eq!(std::fs::read_dir(dir.join("frames")).unwrap().count(), 2, "a directory gets a PNG and a .npy");

    let r = client(&[&port, "trigger", "--delay-ns", "9", "--width-ns", "3.5", "--format", "Mono7", "--out", s(&dir)]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("PixelFormat has no entry Mono7 (entries: Mono8, Mono12, Mono16, Coord3D_C16, UndFloat32)"), "{}", r.stderr);
    let r = client(&[&port, "set", "TriggerMode", "maybe"]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("(entries: Off, On)"), "{}", r.stderr);
    let r = client(&[&port, "sweep", "--start-ns", "0", "--end-ns", "1", "--steps", "2", "--width-ns", "1", "--out", "x.png"]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("--out is a directory"), "{}", r.stderr);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn values_units_and_refusals_in_the_users_terms() {
    let (_server, port) = device();
    let r = client(&[&port, "set", "UndGateDelay", "9000"]);
    assert_eq!((r.code, r.stdout.trim()), (0, "UndGateDelay = 9000 ps"), "{}", r.stderr);
    let r = client(&[&port, "set", "PixelFormat", "float32"]);
    assert_eq!((r.code, r.stdout.trim()), (0, "PixelFormat = UndFloat32"), "{}", r.stderr);
    let r = client(&[&port, "get", "UndGateWidth"]);
    assert!(r.stdout.trim().ends_with(" ps"), "{}", r.stdout);

    let r = client(&[&port, "exec", "UndGateDelay"]);
    assert_eq!(r.code, 2);
    assert_eq!(r.stderr.trim(), "error: UndGateDelay is an Integer feature, not a command: use `set UndGateDelay VALUE`");

    for (flag, value, range) in [("--width-ns", "0", "0.001 ... 1e9 ns"), ("--delay-ns", "-1", "0 ... 1e9 ns")] {
        let mut args = vec![port.as_str(), "trigger", "--delay-ns", "9", "--width-ns", "3", "--out", "unused"];
        let i = args.iter().position(|a| *a == flag).unwrap();
        args[i + 1] = value;
        let r = client(&args);
        assert_eq!(r.code, 2, "{}", r.stdout);
        assert_eq!(r.stderr.trim(), format!("error: {flag} {value} is outside the allowed range {range}"));
    }
    assert!(!Path::new("unused").exists());
}

#[test]
fn features_lists_the_devices_table_from_the_wire() {
    let (_server, port) = device();
    let r = client(&[&port, "features"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(r.stderr.is_empty(), "a 1.2 device describes itself: {}", r.stderr);
    let t = table();
    assert!(r.stdout.contains(&format!("{} features", t.features.len())), "{}", r.stdout);
    for f in &t.features {
        assert!(r.stdout.lines().any(|l| l.starts_with(&format!("{} ", f.name))), "{} missing", f.name);
    }
    let line = |name: &str| r.stdout.lines().find(|l| l.starts_with(&format!("{name} "))).unwrap().to_string();
    let w = line("UndGateWidth");
    assert!(w.contains("Integer") && w.contains("RW") && w.contains(" ps ") && w.contains("1 ... 1000000000000"), "{w}");
    assert!(w.ends_with("3500 ps"), "{w}");
    assert!(line("AcquisitionStart").ends_with("(command)"));
    assert!(r.stdout.contains("    entries: Mono8 (0x01080001), Mono12 (0x01100005), Mono16 (0x01100007), Coord3D_C16 (0x011000b8), UndFloat32 (0x81200001)"), "{}", r.stdout);
}

#[test]
fn every_option_and_subcommand_has_help() {
    let mut pages = vec![client(&["--help"]).stdout];
    for sub in ["identify", "features", "get", "set", "exec", "trigger", "sweep"] {
        pages.push(client(&["PORT", sub, "--help"]).stdout);
    }
    for page in &pages {
        let mut entries = 0;
        for l in page.lines().filter(|l| l.starts_with("  ") && !l.trim().is_empty()) {
            let t = l.trim_start();
            // Flags, `<ARG>`s, and subcommand names (indented by two).
            if t.starts_with('-') || t.starts_with('<') || l.len() - t.len() == 2 {
                entries += 1;
                // `  --flag <V>  help`: a flag or name, two spaces, then its help.
                assert!(t.split_once("  ").is_some_and(|(_, h)| !h.trim().is_empty()), "no help: `{l}` in\n{page}");
            }
        }
        assert!(entries >= 2, "{page}");
    }
}
