//! `undique bench-link --usb mock[:64|:512]` and `--usb gadget`: the link
//! benchmark (trigger-to-last-byte latency, sustained frames/s and MB/s)
//! over a USB bulk link (protocols/ugcp.md section 12), with the device in
//! a rig and the client on the host side in the same process.
//!
//! `mock` is the in-memory bulk pipe (full-speed 64-byte or high-speed
//! 512-byte packets, no bus timing: its figures are the software's cost);
//! `gadget` is the emulator's FunctionFS gadget on a real UDC (a board's,
//! or `dummy_hcd` in the VM) and the rusb client of the same machine;
//! `acm` its CDC-ACM function and the serial client on `/dev/ttyACM*`. The
//! USB 2.0 high-speed bulk limit is printed beside the figures: at most 13
//! packets of 512 bytes per 125 µs microframe, 53.2 MB/s.

use crate::cli::serve::{bench_source, client_figures, print_figures, BenchLinkArgs};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use undique::client::usb::UsbStream;
use undique::client::Client;
use undique::link::usb::mock::pair;
use undique::link::usb::{FULL_SPEED_PACKET, HIGH_SPEED_PACKET};
use undique::server::rig::spec::add_usb;
use undique::server::rig::{Rig, RigConfig, Roles};

/// Bytes per second of USB 2.0 high-speed bulk at best (13 × 512 B per 125 µs).
const HIGH_SPEED_BULK_LIMIT: f64 = 13.0 * 512.0 * 8000.0;

pub(crate) fn bench_usb(args: &BenchLinkArgs, which: &str) -> Result<(), ExitCode> {
    let fail = |e: &dyn std::fmt::Display| {
        eprintln!("error: {e}");
        ExitCode::from(1)
    };
    let source = bench_source(args)?;
    let (w, h, name) = (source.width(), source.height(), source.name().to_string());
    let mut rig = Rig::new(vec![source], RigConfig::default()).map_err(|e| fail(&e))?;
    let roles = Roles::CONTROL | Roles::FRAMES | Roles::STATUS;
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let mut report = match which.split_once(':').map_or((which, None), |(k, v)| (k, Some(v))) {
        ("mock", mps) => {
            let mps = match mps {
                None | Some("512") => HIGH_SPEED_PACKET,
                Some("64") => FULL_SPEED_PACKET,
                Some(other) => return Err(fail(&format!("--usb mock:{other}: the packet size is 64 or 512"))),
            };
            let (dev, host) = pair(mps);
            add_usb(&mut rig, "usb:mock", roles, Box::new(dev), Duration::from_millis(100), None).map_err(|e| fail(&e))?;
            let device = std::thread::spawn(move || {
                while !flag.load(Ordering::Relaxed) {
                    rig.step(Duration::from_millis(5));
                }
            });
            let mut c = Client::new(UsbStream::new(host));
            let r = client_figures(&mut c, args, &format!("usb-mock:{mps}"), &name, (w, h)).map_err(|e| fail(&e));
            stop.store(true, Ordering::Relaxed);
            let _ = device.join();
            r?
        }
        ("gadget", udc) => gadget(args, rig, roles, udc, false, stop, &name, (w, h)).map_err(|e| fail(&e))?,
        ("acm", udc) => gadget(args, rig, roles, udc, true, stop, &name, (w, h)).map_err(|e| fail(&e))?,
        _ => return Err(fail(&format!("--usb {which}: expected mock, mock:64, mock:512, gadget[:UDC] or acm[:UDC]"))),
    };
    report["usb2_high_speed_bulk_limit_mb_per_s"] = serde_json::json!(HIGH_SPEED_BULK_LIMIT / 1e6);
    print_figures(args, &report);
    if !args.json {
        println!("(USB 2.0 high-speed bulk carries at most {:.1} MB/s)", HIGH_SPEED_BULK_LIMIT / 1e6);
    }
    Ok(())
}

/// The gadget on a UDC of this machine, its host side here too: the
/// FunctionFS function with the rusb client, or (`acm`) the CDC-ACM
/// function with the serial client on the host's `/dev/ttyACM*`.
#[cfg(target_os = "linux")]
#[allow(clippy::too_many_arguments)]
fn gadget(
    args: &BenchLinkArgs,
    mut rig: Rig,
    roles: Roles,
    udc: Option<&str>,
    acm: bool,
    stop: Arc<AtomicBool>,
    name: &str,
    size: (usize, usize),
) -> Result<serde_json::Value, String> {
    use undique::link::usb::GadgetConfig;
    use undique::server::rig::spec::{open, LinkKind, LinkSpec};
    let cfg = GadgetConfig { udc: udc.map(str::to_string), ..GadgetConfig::default() };
    let target = undique::client::usb::UsbTarget { vid: cfg.vid, pid: cfg.pid, serial: Some(cfg.serial.clone()) };
    let mut spec = LinkSpec::parse("usb-gadget").map_err(|e| e.to_string())?;
    spec.kind = if acm { LinkKind::UsbAcm(cfg.clone()) } else { LinkKind::UsbGadget(cfg.clone()) };
    spec.roles = roles;
    open(&mut rig, &spec, Duration::from_millis(100)).map_err(|e| e.to_string())?;
    let flag = stop.clone();
    let device = std::thread::spawn(move || {
        while !flag.load(Ordering::Relaxed) {
            rig.step(Duration::from_millis(5));
        }
    });
    let give_up = |e: String| {
        stop.store(true, Ordering::Relaxed);
        e
    };
    // The host enumerates the gadget after the bind: wait for it.
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    let r = if acm {
        let tty = loop {
            match acm_tty_of(&cfg.serial) {
                Some(t) => break t,
                None if std::time::Instant::now() > deadline => return Err(give_up("no /dev/ttyACM* of the gadget appeared (modprobe cdc_acm?)".into())),
                None => std::thread::sleep(Duration::from_millis(200)),
            }
        };
        let mut c = Client::open_serial(&tty).map_err(|e| give_up(format!("{tty}: {e}")))?;
        client_figures(&mut c, args, &format!("usb-acm:{target} ({tty})"), name, size).map_err(|e| e.to_string())
    } else {
        let mut c = loop {
            match Client::open_usb(&target) {
                Ok(c) => break c,
                Err(e) if std::time::Instant::now() > deadline => return Err(give_up(format!("the gadget did not appear on the host side: {e}"))),
                Err(_) => std::thread::sleep(Duration::from_millis(200)),
            }
        };
        client_figures(&mut c, args, &format!("usb-gadget:{target}"), name, size).map_err(|e| e.to_string())
    };
    stop.store(true, Ordering::Relaxed);
    let _ = device.join();
    r
}

/// The host's `/dev/ttyACM*` whose USB device has this serial number.
#[cfg(target_os = "linux")]
fn acm_tty_of(serial: &str) -> Option<String> {
    let dir = std::fs::read_dir("/sys/class/tty").ok()?;
    dir.filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("ttyACM"))
        .find(|n| std::fs::read_to_string(format!("/sys/class/tty/{n}/device/../serial")).is_ok_and(|s| s.trim() == serial))
        .map(|n| format!("/dev/{n}"))
        .filter(|p| std::path::Path::new(p).exists())
}

#[cfg(not(target_os = "linux"))]
#[allow(clippy::too_many_arguments)]
fn gadget(_: &BenchLinkArgs, _: Rig, _: Roles, _: Option<&str>, _: bool, _: Arc<AtomicBool>, _: &str, _: (usize, usize)) -> Result<serde_json::Value, String> {
    Err("USB gadgets exist on Linux only".into())
}
