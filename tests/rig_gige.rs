//! The rig with a GigE Vision link (`gige:127.0.0.1:PORT`), driven by a
//! GigE Vision host (`undique::client::gige`, written from the standard's
//! packet layouts, not from the device's code):
//! discovery, bootstrap registers, the XML in device memory, the control
//! privilege (a second host refused, heartbeat expiry), feature registers
//! (read, write, refused writes), streaming (leader, payload packets of
//! exactly packet size − 36 bytes but the last, trailer; pixels equal to
//! the source's), malformed commands answered and counted, packet loss
//! and reordering recovered by PACKETRESEND, and triggers from other
//! links of the rig (a pty, a CAN bus) streamed on GigE; the host's
//! trigger-and-receive loop allocates nothing.

use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;
use undique::client::gige::{BlockReport, GigeClientError, GvcpClient, GvspReceiver};
use undique::protocol::gige::gvcp::{self, command};
use undique::protocol::gige::regmap;
use undique::sensor::{GateSpec, PixelFormat};
use undique::server::rig::spec::{self, LinkSpec};
use undique::server::rig::{Rig, RigConfig, RigStats};
use undique::server::{FrameSource, ServerConfig, TestPattern};

/// Counts the allocations of the threads that arm it (the host's loop,
/// not the device's threads nor the other tests).
struct CountingOnArmedThreads;

static ALLOCATIONS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

thread_local! {
    static ARMED: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

unsafe impl std::alloc::GlobalAlloc for CountingOnArmedThreads {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        if ARMED.with(|a| a.get()) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { std::alloc::System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        unsafe { std::alloc::System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, new_size: usize) -> *mut u8 {
        if ARMED.with(|a| a.get()) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { std::alloc::System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: CountingOnArmedThreads = CountingOnArmedThreads;

const W: usize = 64;
const H: usize = 32;

struct Device {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<RigStats>>,
    gvcp: SocketAddr,
}

impl Device {
    fn start() -> Device {
        Device::start_with("")
    }

    fn start_with(options: &str) -> Device {
        Device::start_links(options, &[]).0
    }

    /// The gige link (with `options`) and more links; what opening them printed.
    fn start_links(options: &str, more: &[&str]) -> (Device, Vec<String>) {
        Device::start_custom(options, |rig| {
            let mut announced = Vec::new();
            for l in more {
                let opened = spec::open(rig, &LinkSpec::parse(l).unwrap(), Duration::from_millis(100)).unwrap();
                announced.extend(opened.announce);
            }
            announced
        })
    }

    /// The gige link, then whatever `more` adds to the rig.
    fn start_custom(options: &str, more: impl FnOnce(&mut Rig) -> Vec<String>) -> (Device, Vec<String>) {
        // A free port (GVCP's 3956 may be taken by another test or a camera).
        let port = UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let sources: Vec<Box<dyn FrameSource>> = vec![Box::new(TestPattern::new(W, H))];
        let mut rig = Rig::new(sources, RigConfig { server: ServerConfig::default(), heartbeat: Duration::from_millis(100) }).unwrap();
        let s = LinkSpec::parse(&format!("gige:127.0.0.1:{port}{options}")).unwrap();
        let opened = spec::open(&mut rig, &s, Duration::from_millis(100)).unwrap();
        assert!(opened.announce.unwrap().contains(&port.to_string()));
        let announced = more(&mut rig);
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            while !flag.load(Ordering::Relaxed) {
                rig.step(Duration::from_millis(5));
            }
            rig.stats()
        });
        (Device { stop, thread: Some(thread), gvcp: SocketAddr::from((Ipv4Addr::LOCALHOST, port)) }, announced)
    }

    fn finish(mut self) -> RigStats {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap()
    }
}

/// The host of these tests is the library's (`undique::client::gige`);
/// a command's outcome as the status of its acknowledge (0: success).
fn status<T>(r: Result<T, GigeClientError>) -> u16 {
    match r {
        Ok(_) => 0,
        Err(e) => e.status().unwrap_or_else(|| panic!("no acknowledge: {e}")),
    }
}

fn host(dev: SocketAddr) -> GvcpClient {
    GvcpClient::connect(dev).unwrap()
}

/// `n` bytes of device memory at `a`.
fn read_mem(h: &mut GvcpClient, a: u32, n: usize) -> Vec<u8> {
    let mut b = vec![0u8; n];
    h.read_mem(a, &mut b).unwrap();
    b
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(&b[..b.iter().position(|&c| c == 0).unwrap_or(b.len())]).into_owned()
}

const ACCESS_DENIED: u16 = 0x8006;
const WRITE_PROTECT: u16 = 0x8004;

#[test]
fn discovery_bootstrap_and_the_xml_in_memory() {
    let dev = Device::start();
    let mut h = host(dev.gvcp);
    let ack = h.command(command::DISCOVERY, &[]).unwrap();
    let (st, p) = (ack.status, ack.payload.to_vec());
    assert_eq!((st, p.len()), (0, gvcp::DISCOVERY_ACK_LEN));
    assert_eq!(u32::from_be_bytes(p[0..4].try_into().unwrap()), 0x0002_0000, "GigE Vision 2.0");
    assert_eq!(&p[0x24..0x28], &[127, 0, 0, 1], "current IP");
    assert_eq!(text(&p[0x48..0x68]), ServerConfig::default().vendor);
    assert_eq!(text(&p[0xD8..0xE8]), ServerConfig::default().serial);
    assert_eq!(h.read_reg(regmap::TIMESTAMP_TICK_FREQUENCY_LOW).unwrap(), 1_000_000_000);
    assert_eq!(h.read_reg(regmap::STREAM_CHANNELS).unwrap(), 1);
    assert_eq!(h.read_reg(regmap::CCP).unwrap(), 0);
    assert_eq!(status(h.read_reg(0x0003)), 0x8005, "misaligned");
    assert_eq!(status(h.read_reg(0x00F0_0000)), 0x8003, "no such register");
    // The XML: Local:<file>;<address>;<length>, read in READMEM-sized pieces.
    let url = text(&read_mem(&mut h, regmap::FIRST_URL.0, 512));
    let parts: Vec<&str> = url.trim_start_matches("Local:").split(';').collect();
    assert_eq!(parts.len(), 3, "{url}");
    let (addr, len) = (u32::from_str_radix(parts[1], 16).unwrap(), usize::from_str_radix(parts[2], 16).unwrap());
    assert_eq!(addr, regmap::XML_ADDRESS);
    let mut xml = Vec::new();
    while xml.len() < len {
        let n = (len - xml.len()).div_ceil(4).min(512 / 4) * 4;
        xml.extend(read_mem(&mut h, addr + xml.len() as u32, n));
    }
    xml.truncate(len);
    assert_eq!(xml, undique::protocol::gige::device_xml().unwrap());
    dev.finish();
}

#[test]
fn control_privilege_feature_registers_and_refusals() {
    let dev = Device::start();
    let mut h = host(dev.gvcp);
    let mut other = host(dev.gvcp);
    // Reads need no privilege; writes do.
    assert_eq!(h.get_i64("Width").unwrap(), W as i64);
    assert_eq!(h.get_i64("Height").unwrap(), H as i64);
    assert_eq!(status(h.set_f64("ExposureTime", 7.0)), ACCESS_DENIED);
    assert_eq!(status(h.write_reg(regmap::CCP, 2)), 0);
    assert_eq!(status(other.write_reg(regmap::CCP, 2)), ACCESS_DENIED, "a second host while the first holds control");
    assert_eq!(status(other.set_f64("ExposureTime", 7.0)), ACCESS_DENIED);
    assert_eq!(status(h.set_f64("ExposureTime", 7.0)), 0);
    let (a, _) = GvcpClient::feature("ExposureTime").unwrap();
    assert_eq!(f64::from_be_bytes(read_mem(&mut h, a, 8).try_into().unwrap()), 7.0);
    // Refused as the standard says: a read-only register, a value out of range.
    let (w, _) = GvcpClient::feature("SensorWidth").unwrap();
    assert_eq!(status(h.write_mem(w, &5i64.to_be_bytes())), WRITE_PROTECT);
    assert_eq!(status(h.set_f64("ExposureTime", -1.0)), 0x8002);
    // A partial write of an 8-byte register.
    assert_eq!(status(h.write_reg(a, 1)), 0x8002);
    // Heartbeat: after GevHeartbeatTimeout of silence the privilege ends.
    assert_eq!(status(h.write_reg(regmap::HEARTBEAT_TIMEOUT, 500)), 0);
    std::thread::sleep(Duration::from_millis(900));
    assert_eq!(other.read_reg(regmap::CCP).unwrap(), 0, "expired");
    assert_eq!(status(other.write_reg(regmap::CCP, 2)), 0);
    assert_eq!(status(h.set_f64("ExposureTime", 3.0)), ACCESS_DENIED, "the first host lost control");
    // Malformed commands: answered when the header says so, and counted.
    let raw = UdpSocket::bind("127.0.0.1:0").unwrap();
    raw.set_read_timeout(Some(Duration::from_millis(300))).unwrap();
    raw.send_to(&[0xde, 0xad], dev.gvcp).unwrap();
    raw.send_to(&[0x43, 1, 0, 0x80, 0, 4, 0, 1, 0, 0, 0, 0], dev.gvcp).unwrap();
    let mut b = [0u8; 64];
    assert!(raw.recv(&mut b).is_err(), "noise gets no answer");
    assert_eq!(other.command(command::READREG, &[0, 0, 1]).unwrap().status, 0x8002, "a READREG of 3 bytes");
    assert_eq!(other.command(0x0120, &[]).unwrap().status, 0x8001, "an unknown command");
    // Through the device, after the counts: they have reached the rig.
    assert_eq!(other.get_i64("Width").unwrap(), W as i64);
    let stats = dev.finish();
    let rx = stats.links[0].rx;
    assert_eq!(rx.frames_dropped, 3, "{rx:?}");
}

/// Receives one block (`resend`: asking for missing packets) and checks
/// it whole; the report.
fn receive_block(rx: &mut GvspReceiver, resend: Option<&mut GvcpClient>) -> BlockReport {
    let b = rx.receive_block(resend).unwrap();
    assert!(b.complete(), "block {}: {} packets missing of {}: {b:?}", b.block, b.missing, b.packets());
    b
}

/// Takes control and points the stream channel at a new socket of this
/// host, which expects frames of the source's Mono16 size.
fn open_stream(h: &mut GvcpClient, packet_size: u32) -> GvspReceiver {
    let mut rx = GvspReceiver::bind(Ipv4Addr::LOCALHOST, 1 << 20).unwrap();
    h.take_control().unwrap();
    assert_eq!(h.open_stream_channel(rx.local_addr().unwrap(), packet_size).unwrap(), packet_size);
    rx.expect(W * H * 2, packet_size as usize);
    rx
}

/// The source's Mono16 image for `gate`.
fn expected_image(gate: &GateSpec) -> Vec<u8> {
    let mut expected = vec![0u8; W * H * 2];
    TestPattern::new(W, H).render_frame(gate, &Default::default(), 0, PixelFormat::Mono16, &mut expected).unwrap();
    expected
}

/// Opens the stream channel and starts free-running acquisition; the
/// stream socket and the expected image.
fn stream_setup(h: &mut GvcpClient, packet_size: u32) -> (GvspReceiver, Vec<u8>) {
    let stream = open_stream(h, packet_size);
    let gate = GateSpec {
        delay_ps: h.get_i64("UndGateDelay").unwrap() as u64,
        width_ps: h.get_i64("UndGateWidth").unwrap() as u64,
        rise_ps: h.get_i64("UndGateRise").unwrap() as u32,
        fall_ps: h.get_i64("UndGateFall").unwrap() as u32,
    };
    assert_eq!(status(h.set_enum("TriggerMode", "Off")), 0);
    assert_eq!(status(h.set_f64("AcquisitionFrameRate", 20.0)), 0);
    assert_eq!(status(h.execute("AcquisitionStart")), 0);
    (stream, expected_image(&gate))
}

#[test]
fn frames_stream_as_gvsp_blocks_equal_to_the_source() {
    let dev = Device::start();
    let mut h = host(dev.gvcp);
    let (mut stream, expected) = stream_setup(&mut h, 1000);
    let mut last = None;
    for _ in 0..5 {
        let b = receive_block(&mut stream, None);
        let info = b.info.expect("the leader");
        assert_eq!((info.width, info.height, info.pixel_format), (W as u32, H as u32, 0x0110_0007));
        if let Some(l) = last {
            assert_eq!(b.block, l + 1, "block ids count up");
        }
        last = Some(b.block);
        assert_eq!((b.resent, b.out_of_order, b.first_time), (0, 0, b.payload_packets));
        assert!(stream.image() == expected, "block {} differs from the source", b.block);
    }
    assert_eq!(status(h.execute("AcquisitionStop")), 0);
    dev.finish();
}

#[test]
fn lost_and_reordered_packets_are_recovered_by_resend() {
    // 10 % of the payload packets dropped on their first sending, 10 % swapped.
    let dev = Device::start_with(",gvsp_loss=100,gvsp_reorder");
    let mut h = host(dev.gvcp);
    let (mut stream, expected) = stream_setup(&mut h, 576);
    // Other blocks keep coming meanwhile: a bound, not a timing check.
    stream.resend_timeout = Duration::from_secs(10);
    let (mut resent, mut reordered, mut first) = (0, 0, 0);
    for _ in 0..8 {
        let b = receive_block(&mut stream, Some(&mut h));
        assert!(stream.image() == expected, "block {} differs from the source after resends", b.block);
        (resent, reordered, first) = (resent + b.resent, reordered + b.out_of_order, first + b.first_time);
    }
    assert_eq!(status(h.execute("AcquisitionStop")), 0);
    println!("8 blocks of {} payload packets: {first} arrived the first time, {resent} resent, {reordered} out of order", expected.len().div_ceil(540));
    assert!(resent > 0 && reordered > 0, "the faults did not happen");
    dev.finish();
}

#[test]
fn triggers_from_another_link_give_frames_on_the_gige_stream() {
    // The controller configures and triggers over a pty; frames go out on GigE only.
    let (dev, announced) = Device::start_links(",roles=frames+status+control", &["pty,roles=control+trigger"]);
    let pty = announced.iter().find_map(|a| a.strip_prefix("pty: ")).expect("the pty's path").to_string();
    let mut h = host(dev.gvcp);
    let mut stream = open_stream(&mut h, 1500);
    let mut c = undique::client::Client::open_serial(&pty).unwrap();
    c.identify().unwrap();
    c.arm_triggered("Mono16").unwrap();
    for i in 0..3u64 {
        let gate = GateSpec { delay_ps: 2000 + 700 * i, width_ps: 1500, rise_ps: 0, fall_ps: 0 };
        c.trigger(i as u32, gate).unwrap();
        let expected = expected_image(&gate);
        receive_block(&mut stream, None);
        assert!(stream.image() == expected, "trigger {i}: the GigE block differs from the source");
    }
    assert!(c.try_frame().is_none(), "the pty has no frames role");
    let stats = dev.finish();
    assert_eq!((stats.device.triggers, stats.device.frames_sent, stats.device.frames_dropped), (3, 3, 0), "{:?}", stats.device);
}

#[test]
fn can_triggers_give_frames_on_the_gige_stream() {
    use undique::link::can::mock::{MockBus, MockBusConfig};
    use undique::link::can::CanInterface;
    use undique::protocol::can::CanRequest;
    let bus = MockBus::new(MockBusConfig::default());
    let can_spec = LinkSpec::parse("can:mock,roles=trigger+status").unwrap();
    let plan = can_spec.can.plan;
    let device_node = bus.node("device");
    let (dev, _) = Device::start_custom("", move |rig| {
        spec::add_can(rig, "can:mock", &can_spec, Box::new(device_node)).unwrap();
        Vec::new()
    });
    let mut controller = bus.node("controller");
    let mut h = host(dev.gvcp);
    let mut stream = open_stream(&mut h, 1500);
    // The GigE host arms the device; the timing controller on the bus triggers it.
    assert_eq!(status(h.set_enum("TriggerMode", "On")), 0);
    assert_eq!(status(h.execute("AcquisitionStart")), 0);
    for i in 0..3u16 {
        let gate = GateSpec { delay_ps: 3000 + 900 * u64::from(i), width_ps: 2000, rise_ps: 0, fall_ps: 0 };
        let f = CanRequest::GateTrigger { gate_id: i, delay_ps: gate.delay_ps, width_ps: gate.width_ps }.emit(&plan).unwrap();
        controller.send(&f, Duration::from_millis(100)).unwrap();
        let expected = expected_image(&gate);
        receive_block(&mut stream, None);
        assert!(stream.image() == expected, "CAN trigger {i}: the GigE block differs from the source");
    }
    let stats = dev.finish();
    assert_eq!((stats.device.triggers, stats.device.frames_sent, stats.device.frames_dropped), (3, 3, 0), "{:?}", stats.device);
}

#[test]
fn a_link_without_the_control_role_refuses_writes_as_access_denied() {
    let dev = Device::start_with(",roles=frames+status");
    let mut h = host(dev.gvcp);
    assert_eq!(status(h.write_reg(regmap::CCP, 2)), 0, "the privilege is the link's own");
    assert_eq!(status(h.set_f64("ExposureTime", 7.0)), ACCESS_DENIED, "the device refuses: no control role");
    let (w, _) = GvcpClient::feature("SensorWidth").unwrap();
    assert_eq!(status(h.write_mem(w, &5i64.to_be_bytes())), WRITE_PROTECT, "a read-only register");
    dev.finish();
}

#[test]
fn the_hosts_trigger_and_receive_loop_does_not_allocate() {
    let dev = Device::start();
    let mut h = host(dev.gvcp);
    let mut stream = open_stream(&mut h, 1500);
    assert_eq!(status(h.set_enum("TriggerMode", "On")), 0);
    assert_eq!(status(h.execute("AcquisitionStart")), 0);
    let (trigger, _) = GvcpClient::feature("TriggerSoftware").unwrap();
    let round = |h: &mut GvcpClient, stream: &mut GvspReceiver| {
        h.write_reg(trigger, 1).unwrap();
        assert!(stream.receive_block(None).unwrap().complete());
    };
    for _ in 0..5 {
        round(&mut h, &mut stream);
    }
    ARMED.with(|a| a.set(true));
    for _ in 0..50 {
        round(&mut h, &mut stream);
    }
    ARMED.with(|a| a.set(false));
    assert_eq!(ALLOCATIONS.load(Ordering::Relaxed), 0, "allocations in 50 triggers and blocks");
    assert_eq!(stream.stats().blocks_complete, 55);
    dev.finish();
}
