//! The GigE Vision link against a host nobody on this project wrote:
//! Aravis 0.8 (Debian's `aravis-tools-cli`, `aravis-tools` for
//! arv-camera-test and arv-test, `gir1.2-aravis-0.8`). On
//! 127.0.0.1:3956, with the embedded default scene (noise off):
//! `arv-tool-0.8` discovers the emulator, reads and writes features (gate,
//! exposure, pixel format, gain, black level, range scale, the region of
//! interest); `arv-camera-test-0.8` streams free-running and
//! software-triggered frames with no missing packet, through a plain UDP
//! socket and (as root) Aravis's packet socket; `arv-test-0.8`, Aravis's
//! conformance suite, passes every check that applies;
//! `tests/gige/aravis_frames.py`, on the GObject bindings, receives frames
//! bit-identical to `Sensor::render_frame` for the gate it set, full frame
//! and over a region set with `arv_camera_set_region`.
//!
//! Skipped, saying why, where Aravis is missing or port 3956 is taken,
//! unless `UNDIQUE_REQUIRE_ARAVIS=1` (what `.ci/run` sets after
//! installing Aravis). One test, because GVCP's port is one.

mod vm_common;

use std::net::UdpSocket;
use std::path::Path;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use undique::sensor::GateSpec;
use vm_common::{build_rig, repo};

const PYTHON: &str = "/usr/bin/python3";

fn skip(why: &str) -> bool {
    if std::env::var("UNDIQUE_REQUIRE_ARAVIS").as_deref() == Ok("1") {
        panic!("UNDIQUE_REQUIRE_ARAVIS=1 but {why}");
    }
    eprintln!("skipped: {why} (apt install aravis-tools-cli aravis-tools gir1.2-aravis-0.8 python3-gi)");
    true
}

fn run(cmd: &str, args: &[&str]) -> String {
    let o = Command::new(cmd).args(args).output().unwrap_or_else(|e| panic!("{cmd}: {e}"));
    let out = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    println!("$ {cmd} {}\n{out}", args.join(" "));
    assert!(o.status.success(), "{cmd} {args:?} failed");
    out
}

/// `name = value` of arv-camera-test's statistics.
fn stat(out: &str, name: &str) -> u64 {
    out.lines()
        .find_map(|l| l.trim_start().strip_prefix(name).and_then(|r| r.trim_start().strip_prefix('=')))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("no `{name}` in:\n{out}"))
}

#[test]
fn aravis_discovers_configures_and_streams_the_emulator() {
    if !Path::new("/usr/bin/arv-tool-0.8").exists() || !Path::new("/usr/bin/arv-camera-test-0.8").exists() {
        skip("arv-tool-0.8 / arv-camera-test-0.8 are not installed");
        return;
    }
    let gi = Command::new(PYTHON).args(["-c", "import gi; gi.require_version('Aravis', '0.8'); from gi.repository import Aravis"]).output();
    if !gi.is_ok_and(|o| o.status.success()) {
        skip("/usr/bin/python3 cannot import Aravis through gi");
        return;
    }
    if UdpSocket::bind("127.0.0.1:3956").is_err() {
        skip("UDP 127.0.0.1:3956 is taken (another camera or emulator)");
        return;
    }
    let (mut rig, mut reference, announced) = build_rig(64, &["gige:127.0.0.1"], Duration::from_millis(500));
    println!("rig: {announced:?}");
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let device = std::thread::spawn(move || {
        rig.run(&flag).unwrap();
        rig.stats()
    });

    // Discovery (Aravis broadcasts from every interface) and features.
    let list = run("arv-tool-0.8", &[]);
    assert!(list.contains("UQ-0001 (127.0.0.1)"), "not discovered:\n{list}");
    let features = run("arv-tool-0.8", &["-a", "127.0.0.1", "features"]);
    for f in ["UndGateDelay", "TriggerSoftware", "PixelFormat", "GevSCPSPacketSize", "UndAnalyzerPolarizerAngle"] {
        assert!(features.contains(&format!("'{f}'")), "{f} not listed");
    }
    run("arv-tool-0.8", &["-a", "127.0.0.1", "control", "UndGateDelay=12000", "UndGateWidth=3000", "ExposureTime=10", "PixelFormat=Mono16"]);
    let values = run("arv-tool-0.8", &["-a", "127.0.0.1", "control", "UndGateDelay", "UndGateWidth", "ExposureTime", "PixelFormat", "Width"]);
    for want in ["UndGateDelay = 12000", "UndGateWidth = 3000", "ExposureTime = 10", "PixelFormat = Mono16", "Width = 64"] {
        assert!(values.contains(want), "`{want}` not read back");
    }
    // The detector and range-encoding features (restored after: the frames below are compared).
    run("arv-tool-0.8", &["-a", "127.0.0.1", "control", "Gain=6.5", "BlackLevel=12", "Scan3dCoordinateScale=2.5", "ComponentSelector=Range"]);
    let values = run("arv-tool-0.8", &["-a", "127.0.0.1", "control", "Gain", "BlackLevel", "Scan3dCoordinateScale", "PixelFormat", "Scan3dInvalidDataValue"]);
    for want in ["Gain = 6.5", "BlackLevel = 12", "Scan3dCoordinateScale = 2.5", "PixelFormat = Coord3D_C16", "Scan3dInvalidDataValue = 65535"] {
        assert!(values.contains(want), "`{want}` not read back:\n{values}");
    }
    run("arv-tool-0.8", &["-a", "127.0.0.1", "control", "Gain=0", "BlackLevel=0", "Scan3dCoordinateScale=1", "PixelFormat=Mono16"]);
    // A region of interest: Width and Height first, then the offsets (each must fit).
    run("arv-tool-0.8", &["-a", "127.0.0.1", "control", "Width=32", "Height=16", "OffsetX=24", "OffsetY=40"]);
    let values = run("arv-tool-0.8", &["-a", "127.0.0.1", "control", "Width", "Height", "OffsetX", "OffsetY", "WidthMax", "PayloadSize"]);
    for want in ["Width = 32", "Height = 16", "OffsetX = 24", "OffsetY = 40", "WidthMax = 40", "PayloadSize = 1024"] {
        assert!(values.contains(want), "`{want}` not read back:\n{values}");
    }
    run("arv-tool-0.8", &["-a", "127.0.0.1", "control", "OffsetX=0", "OffsetY=0", "Width=64", "Height=64"]);

    // Streaming: free-running and software-triggered, plain UDP socket (any user).
    for (what, args) in [
        ("free-running at 50 Hz", vec!["-a", "--no-packet-socket", "--duration=2", "-f", "50"]),
        ("software trigger at 20 Hz", vec!["-a", "--no-packet-socket", "--duration=2", "-o", "20"]),
    ] {
        let out = run("arv-camera-test-0.8", &args);
        let (done, missing, failures) = (stat(&out, "n_completed_buffers"), stat(&out, "n_missing_packets"), stat(&out, "n_failures"));
        println!("ARAVIS {what}: {done} frames, {missing} missing packets, {failures} failures");
        assert!(done >= 10, "{what}: {done} frames");
        assert_eq!((missing, failures), (0, 0), "{what}");
    }
    // Aravis's packet socket needs root (CAP_NET_RAW).
    let root = run("id", &["-u"]).trim() == "0";
    if root {
        let out = run("arv-camera-test-0.8", &["--duration=2", "-f", "50"]);
        assert!(stat(&out, "n_completed_buffers") >= 10);
        assert_eq!(stat(&out, "n_missing_packets"), 0);
    } else {
        println!("not root: Aravis's packet socket not tried");
    }

    // Aravis's conformance suite, with our model's section (tests/gige/arv-test.cfg).
    let cfg = repo().join("tests/gige/arv-test.cfg");
    let o = Command::new("arv-test-0.8").arg("-c").arg(&cfg).output().unwrap();
    let report = String::from_utf8_lossy(&o.stdout).into_owned();
    println!("$ arv-test-0.8 -c {}\n{report}", cfg.display());
    let results: Vec<(&str, &str)> = report
        .lines()
        .filter_map(|l| {
            let mut w = l.split_whitespace();
            let (name, status) = (w.next()?, w.next()?);
            (name.contains(':') && matches!(status, "SUCCESS" | "FAILURE" | "IGNORED")).then_some((name, status))
        })
        .collect();
    assert!(results.len() >= 15, "arv-test ran {} checks:\n{report}", results.len());
    let failed: Vec<&str> = results.iter().filter(|(_, s)| *s == "FAILURE").map(|(n, _)| *n).collect();
    assert!(failed.is_empty(), "arv-test failures: {failed:?}");
    assert!(results.iter().any(|(n, s)| *n == "Properties:GainAvailable" && *s == "SUCCESS"), "{report}");
    println!("ARAVIS arv-test: {} checks, failed {failed:?}", results.len());

    // Frames through the GObject bindings, bit-identical to the sensor's.
    let dir = std::env::temp_dir().join(format!("undique-aravis-{}", std::process::id()));
    let (delay, width) = (12_000u64, 3_000u64);
    let script = repo().join("tests/gige/aravis_frames.py");
    let out = run(PYTHON, &[&script.to_string_lossy(), "--delay-ps", &delay.to_string(), "--width-ps", &width.to_string(), "--frames", "3", "--no-packet-socket", "--out", &dir.to_string_lossy()]);
    let summary: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(summary["ok"], true);
    assert_eq!(summary["gate"], serde_json::json!([delay, width, 0, 0]));
    let gate = GateSpec { delay_ps: delay, width_ps: width, rise_ps: 0, fall_ps: 0 };
    for (i, f) in summary["frames"].as_array().unwrap().iter().enumerate() {
        let data = std::fs::read(dir.join(format!("{i}.bin"))).unwrap();
        // GVSP block ids are UGCP frame ids + 1 (0 is reserved).
        let frame_id = f["frame_id"].as_u64().unwrap() - 1;
        assert!(data == reference.render(&gate, frame_id), "Aravis's frame {frame_id} differs from Sensor::render_frame");
        assert!(data.iter().any(|&b| b != 0), "an empty frame");
    }
    // A region of interest set through arv_camera_set_region: the crop, bit for bit.
    let out = run(PYTHON, &[&script.to_string_lossy(), "--delay-ps", &delay.to_string(), "--width-ps", &width.to_string(), "--frames", "2", "--no-packet-socket", "--roi", "8,20,40,12", "--out", &dir.to_string_lossy()]);
    let summary: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(summary["ok"], true);
    assert_eq!(summary["region"], serde_json::json!([8, 20, 40, 12]));
    reference.set_roi(undique::sensor::Roi { offset_x: 8, offset_y: 20, width: 40, height: 12 });
    for (i, f) in summary["frames"].as_array().unwrap().iter().enumerate() {
        let data = std::fs::read(dir.join(format!("{i}.bin"))).unwrap();
        let frame_id = f["frame_id"].as_u64().unwrap() - 1;
        assert_eq!(data.len(), 40 * 12 * 2);
        assert!(data == reference.render(&gate, frame_id), "Aravis's region frame {frame_id} differs from Sensor::render_frame");
    }
    println!("ARAVIS region 40x12 at (8, 20): {} frames bit-identical", summary["frames"].as_array().unwrap().len());
    let _ = std::fs::remove_dir_all(&dir);

    stop.store(true, Ordering::Relaxed);
    let stats = device.join().unwrap();
    println!("rig: {:?}", stats.device);
    assert_eq!(stats.device.frames_dropped, 0, "{stats:#?}");

    // 2 % of the payload packets lost on the way: Aravis asks for them again and
    // completes every frame; without resend it cannot.
    let (mut rig, _, _) = build_rig(64, &["gige:127.0.0.1,gvsp_loss=20"], Duration::from_millis(500));
    let flag = Arc::new(AtomicBool::new(false));
    let f = flag.clone();
    let device = std::thread::spawn(move || rig.run(&f).unwrap());
    let out = run("arv-camera-test-0.8", &["-a", "--no-packet-socket", "--duration=3", "-f", "50"]);
    let (done, failures, resent) = (stat(&out, "n_completed_buffers"), stat(&out, "n_failures"), stat(&out, "n_resent_packets"));
    println!("ARAVIS at 2 % packet loss, resend on: {done} frames, {failures} failures, {resent} packets resent");
    assert!(done >= 10 && resent > 0, "{done} frames, {resent} resent");
    assert_eq!(failures, 0, "a frame was not recovered by resend");
    let out = run("arv-camera-test-0.8", &["-a", "--no-packet-socket", "--duration=3", "-f", "50", "-r"]);
    let (done, failures) = (stat(&out, "n_completed_buffers"), stat(&out, "n_failures"));
    println!("ARAVIS at 2 % packet loss, resend off: {done} frames complete, {failures} failed");
    flag.store(true, Ordering::Relaxed);
    device.join().unwrap();
}
