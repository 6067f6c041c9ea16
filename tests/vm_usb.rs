//! Real-kernel USB tests: the emulator's FunctionFS gadget and its CDC-ACM
//! function on `dummy_hcd` (a UDC and a host controller in the same kernel),
//! against our rusb client, pyusb (`tests/vm/usb_ugcp.py`) and pyserial
//! (`tests/vm/acm_ugcp.py`); a UDC unbind and rebind mid-acquisition. They
//! need the VM (`tools/vm-test tests/vm/guest.sh rust-vm-usb-tests`,
//! docs/vm-tests.md), where `tests/vm/guest.sh` loads dummy_hcd (num=2),
//! libcomposite, usb_f_fs and cdc_acm. Outside it (no `UNDIQUE_VM=1`) each
//! returns at once; they are also `#[ignore]`d.
//!
//! Frames are compared byte for byte with `Sensor::render_frame` (noise off).

#![cfg(target_os = "linux")]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use undique::client::usb::{RusbHost, UsbStream, UsbTarget};
use undique::client::{Client, ClientError};
use undique::link::usb::BulkHost;
use undique::sensor::GateSpec;
use undique::server::rig::{Rig, RigStats};

mod vm_common;
use vm_common::{build_rig, python, repo, Reference};

const GADGETS: &str = "/sys/kernel/config/usb_gadget";

fn in_vm() -> bool {
    vm_common::in_vm("rust-vm-usb-tests")
}

struct RunningRig {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Rig>>,
}

impl RunningRig {
    /// A rig serving the default scene at `pixels` × `pixels` on `links`.
    fn start(pixels: usize, links: &[&str]) -> (RunningRig, Reference) {
        let (mut rig, reference, announced) = build_rig(pixels, links, Duration::from_millis(500));
        eprintln!("rig: {announced:?}");
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        let thread = std::thread::spawn(move || {
            rig.run(&s).unwrap();
            rig
        });
        (RunningRig { stop, thread: Some(thread) }, reference)
    }

    /// Stops the rig and drops it (the gadget is unbound and removed). A
    /// rig that does not end in 20 s is left behind, said loudly (its UDC
    /// is then not reused: each test has its own).
    fn stop(mut self) -> Option<RigStats> {
        self.stop.store(true, Ordering::Relaxed);
        let t = self.thread.take().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let rig = t.join().expect("the rig thread");
            let stats = rig.stats();
            let _ = tx.send(Some(stats.clone()));
            drop(rig);
            let _ = tx.send(None);
        });
        let stats = rx.recv_timeout(Duration::from_secs(20)).ok().flatten();
        match (&stats, rx.recv_timeout(Duration::from_secs(20))) {
            (None, _) => println!("RIG-STOP-HUNG: Rig::run did not return within 20 s of the stop flag"),
            (Some(_), Err(_)) => println!("RIG-STOP-HUNG: dropping the rig (its links) did not end within 20 s"),
            _ => println!("rig stopped and dropped"),
        }
        stats
    }
}

impl Drop for RunningRig {
    fn drop(&mut self) {
        // a panicking test: stop the rig, do not wait for it
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// Our client over rusb, once the device has enumerated (60 s: TCG).
fn usb_client(serial: &str) -> Client<UsbStream<RusbHost>> {
    let target = UsbTarget::parse(&format!("1d6b:0105:{serial}")).unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    let host = loop {
        match RusbHost::open(&target) {
            Ok(h) => break h,
            Err(e) if Instant::now() < deadline => {
                let _ = e;
                std::thread::sleep(Duration::from_millis(200));
            }
            Err(e) => panic!("open {target}: {e}"),
        }
    };
    let mut c = Client::new(UsbStream::new(host));
    c.timeout = Duration::from_secs(20);
    c
}

fn arm<S: std::io::Read + std::io::Write>(c: &mut Client<S>, pixels: u16) {
    let id = c.identify().unwrap();
    assert_eq!((id.width, id.height), (pixels, pixels));
    c.arm_triggered("Mono16").unwrap();
    c.set("ExposureTime", "5").unwrap();
    c.set("UndReadoutTime", "5").unwrap();
}

fn gate_of(i: u32) -> GateSpec {
    GateSpec { delay_ps: 160 * (i as u64 % 100), width_ps: 500 + 40 * (i as u64 % 50), rise_ps: 0, fall_ps: 0 }
}

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    sorted[((sorted.len() as f64 - 1.0) * p).round() as usize]
}

/// Triggers `n` frames one after the other: checks each, prints frames/s,
/// MB/s and trigger-to-last-byte latency.
fn bench<S: std::io::Read + std::io::Write>(c: &mut Client<S>, reference: &mut Reference, n: u32, what: &str) {
    let mut lat = Vec::with_capacity(n as usize);
    let mut bytes = 0usize;
    let t0 = Instant::now();
    let mut checking = Duration::ZERO;
    let mut lost = 0u32;
    for i in 0..n {
        let t = Instant::now();
        // A measurement, not a check: a frame that does not come is counted and printed
        // (seen once over FunctionFS under TCG, see docs/vm-tests.md)
        let f = match c.trigger_and_wait(5000 + i, gate_of(i), Duration::from_secs(5)) {
            Ok(f) => f,
            Err(e) => {
                println!("BENCH-LOST {what}: trigger {i}: {e}");
                lost += 1;
                continue;
            }
        };
        lat.push(f.completed_at.unwrap_or_else(Instant::now) - t);
        bytes += f.data.len();
        let tc = Instant::now();
        reference.check(&f, what);
        checking += tc.elapsed();
        c.recycle(f);
    }
    let secs = (t0.elapsed() - checking).as_secs_f64();
    let n = n - lost;
    println!("BENCH {what}: {lost} frame(s) lost (5 s timeout each, included in the time); client {:?}", c.stats());
    assert!(n > 0, "{what}: no frame at all");
    lat.sort();
    println!(
        "BENCH (measured under QEMU TCG emulation, not real hardware) {what}: {n} frames of {} B one at a time: {:.1} frames/s, {:.2} MB/s; trigger -> last byte median {:.2} ms, p99 {:.2} ms, min {:.2} ms, max {:.2} ms",
        bytes / n as usize,
        n as f64 / secs,
        bytes as f64 / secs / 1e6,
        percentile(&lat, 0.5).as_secs_f64() * 1e3,
        percentile(&lat, 0.99).as_secs_f64() * 1e3,
        lat[0].as_secs_f64() * 1e3,
        lat[lat.len() - 1].as_secs_f64() * 1e3
    );
}

fn print_stats(stats: &Option<RigStats>) {
    let Some(stats) = stats else { return };
    for l in &stats.links {
        println!("rig link {} ({}): up {} rx {:?} send_errors {} bus_errors {}", l.name, l.roles, l.up, l.rx, l.send_errors, l.bus_errors);
    }
    println!("rig device: {:?}", stats.device);
}

#[test]
#[ignore = "needs the VM: tools/vm-test"]
fn functionfs_gadget_with_rusb_client() {
    if !in_vm() {
        return;
    }
    // chunk_bytes=4070: each full FrameChunk is a 4096-byte transfer, 8 packets of 512, so the
    // gadget must end it with a ZLP (without one the host would run two chunks together)
    let (rig, mut reference) = RunningRig::start(64, &["usb-gadget,serial=UQ-RUSB,udc=dummy_udc.0,chunk_bytes=4070"]);
    let mut c = usb_client("UQ-RUSB");
    // dummy_hcd is high speed: 512-byte packets; the 64x64 Mono16 payload (8192 B) is 16 of them
    assert_eq!(c.stream_mut().host_mut().max_packet_size(), 512);
    // The OUT side's ZLP: a request of exactly 512 bytes (10 header + 498 payload + 4 CRC) of a
    // type the device does not know. Without the host's ZLP the device would run it together
    // with the next request and drop both; with it, the device answers UnknownMessage.
    let seq = c.send_custom(0x7E, 1, &[0xA5; 498]).unwrap();
    match c.expect_reply(seq) {
        Err(ClientError::Device { code: 0x0002, .. }) => {}
        other => panic!("a 512-byte request: want UnknownMessage, got {other:?}"),
    }
    arm(&mut c, 64);
    let mut nonzero = 0;
    for i in 0..30 {
        let f = c.trigger_and_wait(100 + i, gate_of(i * 7 + 3), Duration::from_secs(20)).unwrap_or_else(|e| panic!("trigger {i}: {e}"));
        assert_eq!(f.data.len(), 8192);
        assert_eq!(f.data.len() % 512, 0);
        assert_eq!(f.header.gate_id, 100 + i);
        reference.check(&f, "ffs rusb");
        nonzero += usize::from(f.data.iter().any(|&b| b != 0));
        c.recycle(f);
    }
    assert!(nonzero > 5, "only {nonzero} frames had signal");
    let st = c.stream_mut().stats();
    let cs = c.stats();
    println!("usb link stats (client): {st:?}; client stats {cs:?}");
    assert_eq!((st.disconnects, st.oversize, st.stalls), (0, 0, 0));
    // 30 frames of 8192 B in chunks of 4070: two 4096-byte transfers each, ended by ZLPs
    assert_eq!(st.zlp_transfers_in, 60, "{st:?}");
    assert_eq!((cs.frames_incomplete, cs.chunks_orphaned, cs.rx.frames_dropped, cs.rx.seq_gaps), (0, 0, 0, 0), "{cs:?}");
    let stats = rig.stop();
    print_stats(&stats);
    let stats = stats.expect("the rig stopped");
    let l = &stats.links[0];
    assert_eq!((l.rx.frames_dropped, l.send_errors, l.tx_lost.frames), (0, 0, 0), "{l:?}");
    assert!(l.rx.frames_ok >= 35, "the rig's count of good requests: {l:?}");
}

#[test]
#[ignore = "needs the VM: tools/vm-test"]
fn pyusb_third_party_client() {
    if !in_vm() {
        return;
    }
    // As above, every full chunk a 4096-byte transfer ended by a ZLP, which pyusb must honour.
    let (rig, mut reference) = RunningRig::start(64, &["usb-gadget,serial=UQ-PYUSB,udc=dummy_udc.3,chunk_bytes=4070"]);
    let out = std::env::temp_dir().join("usb_ugcp_frame.bin");
    let _ = std::fs::remove_file(&out);
    let (delay, width) = (5120u64, 2500u64);
    let o = Command::new(python())
        .arg(repo().join("tests/vm/usb_ugcp.py"))
        .args(["--vid", "1d6b", "--pid", "0105", "--serial", "UQ-PYUSB", "--triggers", "3", "--timeout", "60"])
        .args(["--delay-ps", &delay.to_string(), "--width-ps", &width.to_string(), "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    println!("usb_ugcp.py: {stdout}{}", String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "usb_ugcp.py failed");
    let last = stdout.lines().last().unwrap();
    assert!(last.contains("\"ok\": true") && last.contains("\"max_packet\": 512"), "{last}");
    // 3 frames of 8192 B in chunks of 4070: 2 transfers of 4096 B (8 × 512, then a ZLP) each
    assert!(last.contains("\"exact_multiples_in\": 6,"), "pyusb saw no ZLP-ended transfers: {last}");
    // the last frame's id from the summary
    let fid: u64 = last.rsplit("\"frame_id\": ").next().unwrap().split(',').next().unwrap().trim().parse().unwrap();
    let data = std::fs::read(&out).unwrap();
    assert_eq!(data.len(), 8192);
    let gate = GateSpec { delay_ps: delay, width_ps: width, rise_ps: 0, fall_ps: 0 };
    assert!(data == reference.render(&gate, fid), "pyusb's frame {fid} differs from Sensor::render_frame");
    assert!(data.iter().any(|&b| b != 0), "an empty frame");
    print_stats(&rig.stop());
}

/// The host's /dev/ttyACM* of the gadget (cdc_acm is loaded by guest.sh).
fn wait_acm(serial: &str) -> PathBuf {
    let deadline = Instant::now() + Duration::from_secs(60);
    let ours = |i: usize| {
        // /sys/class/tty/ttyACMi/device is the interface; its parent the USB device
        let s = std::fs::read_to_string(format!("/sys/class/tty/ttyACM{i}/device/../serial")).unwrap_or_default();
        s.trim() == serial && Path::new(&format!("/dev/ttyACM{i}")).exists()
    };
    loop {
        if let Some(i) = (0..8).find(|&i| ours(i)) {
            return PathBuf::from(format!("/dev/ttyACM{i}"));
        }
        assert!(Instant::now() < deadline, "no /dev/ttyACM* after 60 s (modprobe cdc_acm?)");
        std::thread::sleep(Duration::from_millis(200));
    }
}

#[test]
#[ignore = "needs the VM: tools/vm-test"]
fn cdc_acm_pyserial_and_client() {
    if !in_vm() {
        return;
    }
    let (rig, mut reference) = RunningRig::start(64, &["usb-acm,serial=UQ-ACM,udc=dummy_udc.1"]);
    let tty = wait_acm("UQ-ACM");
    println!("host tty: {}", tty.display());
    let o = Command::new(python()).arg(repo().join("tests/vm/acm_ugcp.py")).arg("--port").arg(&tty).output().unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    println!("acm_ugcp.py: {stdout}{}", String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success() && stdout.contains("\"ok\": true") && stdout.contains("\"width\": 64"), "acm_ugcp.py failed");
    let mut c = Client::open_serial(&tty.to_string_lossy()).unwrap();
    c.timeout = Duration::from_secs(20);
    arm(&mut c, 64);
    for i in 0..10 {
        let f = c.trigger_and_wait(300 + i, gate_of(i * 11 + 1), Duration::from_secs(20)).unwrap_or_else(|e| panic!("acm trigger {i}: {e}"));
        reference.check(&f, "cdc-acm");
        c.recycle(f);
    }
    println!("client stats {:?}", c.stats());
    drop(c);
    print_stats(&rig.stop());
}

#[test]
#[ignore = "needs the VM: tools/vm-test"]
fn bench_128_functionfs_and_cdc_acm() {
    if !in_vm() {
        return;
    }
    let (rig, mut reference) = RunningRig::start(128, &["usb-gadget,serial=UQ-BENCH,udc=dummy_udc.2"]);
    let mut c = usb_client("UQ-BENCH");
    arm(&mut c, 128);
    bench(&mut c, &mut reference, 60, "FunctionFS bulk, rusb client, 128x128 Mono16");
    c.execute("AcquisitionStop").unwrap();
    drop(c);
    print_stats(&rig.stop());
    let (rig, mut reference) = RunningRig::start(128, &["usb-acm,serial=UQ-BACM,udc=dummy_udc.5"]);
    let tty = wait_acm("UQ-BACM");
    let mut a = Client::open_serial(&tty.to_string_lossy()).unwrap();
    a.timeout = Duration::from_secs(20);
    arm(&mut a, 128);
    bench(&mut a, &mut reference, 30, "CDC-ACM /dev/ttyACM, serialport client, 128x128 Mono16");
    drop(a);
    print_stats(&rig.stop());
}

#[test]
#[ignore = "needs the VM: tools/vm-test"]
fn udc_unbind_and_rebind_mid_acquisition() {
    if !in_vm() {
        return;
    }
    let (rig, mut reference) = RunningRig::start(64, &["usb-gadget,serial=UQ-PLUG,udc=dummy_udc.4"]);
    let udc_file = Path::new(GADGETS).join("undique_UQ_PLUG/UDC");
    let mut c = usb_client("UQ-PLUG");
    arm(&mut c, 64);
    for i in 0..5 {
        let f = c.trigger_and_wait(i, gate_of(i), Duration::from_secs(20)).unwrap();
        reference.check(&f, "before unplug");
        c.recycle(f);
    }
    // Mid-acquisition: free-running at 50 frames/s, then the UDC is unbound (an unplug) for
    // 2 s, then bound again. The client keeps every frame id it completes.
    c.execute("AcquisitionStop").unwrap();
    c.set("TriggerMode", "Off").unwrap();
    c.set("AcquisitionFrameRate", "50").unwrap();
    c.execute("AcquisitionStart").unwrap();
    let mut ids = Vec::new();
    fn take(c: &mut Client<UsbStream<RusbHost>>, reference: &mut Reference, ids: &mut Vec<u64>) {
        while let Some(f) = c.try_frame() {
            reference.check(&f, "streaming");
            ids.push(f.header.frame_id);
            c.recycle(f);
        }
    }
    while ids.len() < 10 {
        let f = c.recv_frame(Duration::from_secs(20)).expect("streaming before the unplug");
        reference.check(&f, "before unplug");
        ids.push(f.header.frame_id);
        c.recycle(f);
    }
    std::fs::write(&udc_file, "\n").unwrap();
    println!("unbound {} after frame {:?}", udc_file.display(), ids.last());
    // The client notices (NoDevice) while it polls; the device is gone for 2 s.
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(2) {
        let _ = c.poll();
        take(&mut c, &mut reference, &mut ids);
    }
    let before_replug = ids.len();
    std::fs::write(&udc_file, "dummy_udc.4").unwrap();
    println!("bound again");
    // Our client reopens by itself while it polls: frames come again (60 s, TCG enumeration).
    let deadline = Instant::now() + Duration::from_secs(60);
    while ids.len() < before_replug + 10 {
        assert!(Instant::now() < deadline, "no frames after the rebind");
        let _ = c.poll();
        take(&mut c, &mut reference, &mut ids);
    }
    let st = c.stream_mut().stats();
    println!("usb link stats after replug (client): {st:?}");
    assert!(st.disconnects >= 1 && st.reconnects >= 1, "{st:?}");
    c.execute("AcquisitionStop").unwrap();
    let _ = c.drain_for(Duration::from_millis(500));
    take(&mut c, &mut reference, &mut ids);
    // Frame ids are consecutive at the device: what the client misses is what was lost.
    assert!(ids.windows(2).all(|w| w[0] < w[1]), "frame ids out of order: {ids:?}");
    let missing = (ids[ids.len() - 1] - ids[0] + 1) - ids.len() as u64;
    // The device's own count, over the wire.
    let lost_by_device = c.get("UndFramesLostOnLinkCount").unwrap().as_i64().unwrap() as u64;
    let dropped_by_device = c.get("UndFramesDroppedCount").unwrap().as_i64().unwrap() as u64;
    assert_eq!(missing, lost_by_device + dropped_by_device, "UndFramesLostOnLinkCount + UndFramesDroppedCount");
    let id = c.identify().unwrap();
    assert_eq!(id.width, 64);
    // The device kept its state: triggered frames again, bit-identical.
    c.set("TriggerMode", "On").unwrap();
    c.execute("AcquisitionStart").unwrap();
    for i in 0..5 {
        let f = c.trigger_and_wait(200 + i, gate_of(200 + i), Duration::from_secs(20)).unwrap_or_else(|e| panic!("after replug {i}: {e}"));
        reference.check(&f, "after replug");
        c.recycle(f);
    }
    let cs = c.stats();
    println!("client stats after replug: {cs:?}; usb {:?}", c.stream_mut().stats());
    let stats = rig.stop();
    print_stats(&stats);
    let stats = stats.expect("the rig stopped");
    let (lost_on_link, dropped) = (stats.links[0].tx_lost.frames, stats.device.frames_dropped);
    println!("UNPLUG: client missed {missing} frame ids; device: {lost_on_link} frames lost on the link, {dropped} dropped before it");
    assert!(missing > 0, "2 s unplugged at 50 frames/s lost nothing?");
    // Counted on both sides, and the same frames.
    assert_eq!(missing, lost_on_link + dropped, "client and device disagree on the losses: {stats:#?}");
}
