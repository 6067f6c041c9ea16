//! The rig with a GigE Vision link (`gige:127.0.0.1:PORT`), driven by a
//! raw GVCP/GVSP host written here from the standard's packet layouts:
//! discovery, bootstrap registers, the XML in device memory, the control
//! privilege (a second host refused, heartbeat expiry), feature registers
//! (read, write, refused writes), streaming (leader, payload packets of
//! exactly packet size − 36 bytes but the last, trailer; pixels equal to
//! the source's), malformed commands answered and counted, packet loss
//! and reordering recovered by PACKETRESEND, and triggers from other
//! links of the rig (a pty, a CAN bus) streamed on GigE.

use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;
use undique::protocol::gige::gvcp::{self, command, Ack};
use undique::protocol::gige::{gvsp, regmap};
use undique::protocol::table;
use undique::sensor::{GateSpec, PixelFormat};
use undique::server::rig::spec::{self, LinkSpec};
use undique::server::rig::{Rig, RigConfig, RigStats};
use undique::server::{FrameSource, ServerConfig, TestPattern};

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

/// A GVCP host: one socket, request ids counting up.
struct Host {
    sock: UdpSocket,
    dev: SocketAddr,
    req: u16,
    buf: [u8; 1500],
}

impl Host {
    fn new(dev: SocketAddr) -> Host {
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        sock.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        Host { sock, dev, req: 0, buf: [0; 1500] }
    }

    /// Sends a command and waits for its acknowledge: (status, payload).
    fn cmd(&mut self, cmd: u16, payload: &[u8]) -> (u16, Vec<u8>) {
        self.req = self.req.wrapping_add(1).max(1);
        let mut b = [0u8; 600];
        let n = gvcp::emit_command(&mut b, gvcp::FLAG_ACK_REQUIRED, cmd, self.req, payload);
        self.sock.send_to(&b[..n], self.dev).unwrap();
        loop {
            let n = self.sock.recv(&mut self.buf).expect("an acknowledge");
            let a = Ack::parse(&self.buf[..n]).unwrap();
            if a.ack_id == self.req {
                assert_eq!(a.ack, gvcp::ack_code(cmd));
                return (a.status, a.payload.to_vec());
            }
        }
    }

    fn read_reg(&mut self, a: u32) -> Result<u32, u16> {
        let (st, p) = self.cmd(command::READREG, &a.to_be_bytes());
        if st != 0 {
            return Err(st);
        }
        Ok(u32::from_be_bytes(p[..4].try_into().unwrap()))
    }

    fn write_reg(&mut self, a: u32, v: u32) -> u16 {
        let mut p = a.to_be_bytes().to_vec();
        p.extend_from_slice(&v.to_be_bytes());
        self.cmd(command::WRITEREG, &p).0
    }

    fn read_mem(&mut self, a: u32, n: usize) -> Result<Vec<u8>, u16> {
        let mut p = a.to_be_bytes().to_vec();
        p.extend_from_slice(&(n as u32).to_be_bytes());
        let (st, p) = self.cmd(command::READMEM, &p);
        if st != 0 {
            return Err(st);
        }
        assert_eq!(u32::from_be_bytes(p[..4].try_into().unwrap()), a);
        Ok(p[4..].to_vec())
    }

    fn write_mem(&mut self, a: u32, data: &[u8]) -> u16 {
        let mut p = a.to_be_bytes().to_vec();
        p.extend_from_slice(data);
        self.cmd(command::WRITEMEM, &p).0
    }

    fn feature(name: &str) -> (u32, &'static undique::protocol::Feature) {
        let f = table().by_name(name).unwrap();
        (regmap::feature_address(f.id), f)
    }

    fn get_i64(&mut self, name: &str) -> i64 {
        let (a, _) = Self::feature(name);
        i64::from_be_bytes(self.read_mem(a, 8).unwrap().try_into().unwrap())
    }

    fn set_f64(&mut self, name: &str, v: f64) -> u16 {
        let (a, _) = Self::feature(name);
        self.write_mem(a, &v.to_be_bytes())
    }

    fn set_enum(&mut self, name: &str, entry: &str) -> u16 {
        let (a, f) = Self::feature(name);
        let code = f.entries.iter().find(|e| e.name == entry).unwrap().value;
        self.write_reg(a, code)
    }

    fn execute(&mut self, name: &str) -> u16 {
        let (a, _) = Self::feature(name);
        self.write_reg(a, 1)
    }
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(&b[..b.iter().position(|&c| c == 0).unwrap_or(b.len())]).into_owned()
}

const ACCESS_DENIED: u16 = 0x8006;
const WRITE_PROTECT: u16 = 0x8004;

#[test]
fn discovery_bootstrap_and_the_xml_in_memory() {
    let dev = Device::start();
    let mut h = Host::new(dev.gvcp);
    let (st, p) = h.cmd(command::DISCOVERY, &[]);
    assert_eq!((st, p.len()), (0, gvcp::DISCOVERY_ACK_LEN));
    assert_eq!(u32::from_be_bytes(p[0..4].try_into().unwrap()), 0x0002_0000, "GigE Vision 2.0");
    assert_eq!(&p[0x24..0x28], &[127, 0, 0, 1], "current IP");
    assert_eq!(text(&p[0x48..0x68]), ServerConfig::default().vendor);
    assert_eq!(text(&p[0xD8..0xE8]), ServerConfig::default().serial);
    assert_eq!(h.read_reg(regmap::TIMESTAMP_TICK_FREQUENCY_LOW).unwrap(), 1_000_000_000);
    assert_eq!(h.read_reg(regmap::STREAM_CHANNELS).unwrap(), 1);
    assert_eq!(h.read_reg(regmap::CCP).unwrap(), 0);
    assert_eq!(h.read_reg(0x0003).unwrap_err(), 0x8005, "misaligned");
    assert_eq!(h.read_reg(0x00F0_0000).unwrap_err(), 0x8003, "no such register");
    // The XML: Local:<file>;<address>;<length>, read in READMEM-sized pieces.
    let url = text(&h.read_mem(regmap::FIRST_URL.0, 512).unwrap());
    let parts: Vec<&str> = url.trim_start_matches("Local:").split(';').collect();
    assert_eq!(parts.len(), 3, "{url}");
    let (addr, len) = (u32::from_str_radix(parts[1], 16).unwrap(), usize::from_str_radix(parts[2], 16).unwrap());
    assert_eq!(addr, regmap::XML_ADDRESS);
    let mut xml = Vec::new();
    while xml.len() < len {
        let n = (len - xml.len()).div_ceil(4).min(512 / 4) * 4;
        xml.extend(h.read_mem(addr + xml.len() as u32, n).unwrap());
    }
    xml.truncate(len);
    assert_eq!(xml, undique::protocol::gige::device_xml().unwrap());
    dev.finish();
}

#[test]
fn control_privilege_feature_registers_and_refusals() {
    let dev = Device::start();
    let mut h = Host::new(dev.gvcp);
    let mut other = Host::new(dev.gvcp);
    // Reads need no privilege; writes do.
    assert_eq!(h.get_i64("Width"), W as i64);
    assert_eq!(h.get_i64("Height"), H as i64);
    assert_eq!(h.set_f64("ExposureTime", 7.0), ACCESS_DENIED);
    assert_eq!(h.write_reg(regmap::CCP, 2), 0);
    assert_eq!(other.write_reg(regmap::CCP, 2), ACCESS_DENIED, "a second host while the first holds control");
    assert_eq!(other.set_f64("ExposureTime", 7.0), ACCESS_DENIED);
    assert_eq!(h.set_f64("ExposureTime", 7.0), 0);
    let (a, _) = Host::feature("ExposureTime");
    assert_eq!(f64::from_be_bytes(h.read_mem(a, 8).unwrap().try_into().unwrap()), 7.0);
    // Refused as the standard says: a read-only register, a value out of range.
    let (w, _) = Host::feature("Width");
    assert_eq!(h.write_mem(w, &5i64.to_be_bytes()), WRITE_PROTECT);
    assert_eq!(h.set_f64("ExposureTime", -1.0), 0x8002);
    // A partial write of an 8-byte register.
    assert_eq!(h.write_reg(a, 1), 0x8002);
    // Heartbeat: after GevHeartbeatTimeout of silence the privilege ends.
    assert_eq!(h.write_reg(regmap::HEARTBEAT_TIMEOUT, 500), 0);
    std::thread::sleep(Duration::from_millis(900));
    assert_eq!(other.read_reg(regmap::CCP).unwrap(), 0, "expired");
    assert_eq!(other.write_reg(regmap::CCP, 2), 0);
    assert_eq!(h.set_f64("ExposureTime", 3.0), ACCESS_DENIED, "the first host lost control");
    // Malformed commands: answered when the header says so, and counted.
    let raw = UdpSocket::bind("127.0.0.1:0").unwrap();
    raw.set_read_timeout(Some(Duration::from_millis(300))).unwrap();
    raw.send_to(&[0xde, 0xad], dev.gvcp).unwrap();
    raw.send_to(&[0x43, 1, 0, 0x80, 0, 4, 0, 1, 0, 0, 0, 0], dev.gvcp).unwrap();
    let mut b = [0u8; 64];
    assert!(raw.recv(&mut b).is_err(), "noise gets no answer");
    let (st, _) = other.cmd(command::READREG, &[0, 0, 1]);
    assert_eq!(st, 0x8002, "a READREG of 3 bytes");
    let (st, _) = other.cmd(0x0120, &[]);
    assert_eq!(st, 0x8001, "an unknown command");
    // Through the device, after the counts: they have reached the rig.
    assert_eq!(other.get_i64("Width"), W as i64);
    let stats = dev.finish();
    let rx = stats.links[0].rx;
    assert_eq!(rx.frames_dropped, 3, "{rx:?}");
}

/// What a host put together of one block.
struct Block {
    block: u16,
    info: gvsp::ImageInfo,
    image: Vec<u8>,
    /// Payload packets that came the first time; resends it asked for.
    first_time: usize,
    resent: usize,
    out_of_order: usize,
}

/// Receives one block as a GigE Vision host does: packets placed by id
/// whatever their order, then a PACKETRESEND for what is missing after
/// the trailer (`resend` false: missing packets fail the test).
fn receive_block(h: &mut Host, stream: &UdpSocket, packet_size: usize, len: usize, resend: bool) -> Block {
    let per = packet_size - gvsp::PACKET_OVERHEAD;
    let n = len.div_ceil(per);
    let mut buf = [0u8; 9000];
    let mut got = vec![false; n + 2];
    let mut image = vec![0u8; len];
    let (mut block, mut info) = (None, None);
    let (mut first_time, mut out_of_order, mut last_id) = (0, 0, 0);
    let place = |q: &gvsp::Packet<'_>, got: &mut Vec<bool>, image: &mut Vec<u8>| {
        let id = q.packet_id as usize;
        if q.format == gvsp::format::PAYLOAD {
            assert!((1..=n).contains(&id), "payload packet id {id} of {n}");
            let start = (id - 1) * per;
            if id < n {
                assert_eq!(q.body.len(), per, "every payload packet but the last is packet size − 36");
            }
            image[start..start + q.body.len()].copy_from_slice(q.body);
        }
        got[id] = true;
    };
    loop {
        let k = stream.recv(&mut buf).expect("a GVSP packet");
        let q = gvsp::Packet::parse(&buf[..k]).unwrap();
        if q.format == gvsp::format::LEADER {
            block = Some(q.block);
            info = q.leader();
        }
        let Some(b) = block else { continue }; // the tail of a block begun before
        assert_eq!(q.block, b);
        if (q.packet_id as usize) < last_id {
            out_of_order += 1;
        }
        last_id = q.packet_id as usize;
        if q.format == gvsp::format::PAYLOAD {
            first_time += 1;
        }
        let trailer = q.format == gvsp::format::TRAILER;
        place(&q, &mut got, &mut image);
        if trailer {
            break;
        }
    }
    let block = block.unwrap();
    let missing: Vec<usize> = (1..=n).filter(|&i| !got[i]).collect();
    let mut resent = 0;
    if !missing.is_empty() {
        assert!(resend, "block {block}: packets {missing:?} missing");
        for &i in &missing {
            let mut p = [0u8; 12];
            p[2..4].copy_from_slice(&block.to_be_bytes());
            p[4..8].copy_from_slice(&(i as u32).to_be_bytes());
            p[8..12].copy_from_slice(&(i as u32).to_be_bytes());
            let mut b = [0u8; 32];
            let k = gvcp::emit_command(&mut b, 0, command::PACKETRESEND, 0xFFFF, &p);
            h.sock.send_to(&b[..k], h.dev).unwrap();
        }
        // Other blocks keep coming meanwhile: a bound, not a timing check.
        let deadline = std::time::Instant::now() + Duration::from_secs(10);
        while missing.iter().any(|&i| !got[i]) {
            assert!(std::time::Instant::now() < deadline, "block {block}: packets {missing:?} never resent");
            let k = stream.recv(&mut buf).expect("a resent packet");
            let q = gvsp::Packet::parse(&buf[..k]).unwrap();
            if q.block != block {
                continue; // the next block began meanwhile: not asked for here
            }
            place(&q, &mut got, &mut image);
            resent += 1;
        }
    }
    Block { block, info: info.unwrap(), image, first_time, resent, out_of_order }
}

/// Sets up the stream channel and free-running acquisition; the expected image.
/// Takes control and points the stream channel at a new socket of this host.
fn open_stream(h: &mut Host, packet_size: u32) -> UdpSocket {
    let stream = UdpSocket::bind("127.0.0.1:0").unwrap();
    stream.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    assert_eq!(h.write_reg(regmap::CCP, 2), 0);
    assert_eq!(h.write_reg(regmap::SCDA0, u32::from(Ipv4Addr::LOCALHOST)), 0);
    assert_eq!(h.write_reg(regmap::SCP0, u32::from(stream.local_addr().unwrap().port())), 0);
    assert_eq!(h.write_reg(regmap::SCPS0, packet_size), 0);
    assert_eq!(h.read_reg(regmap::SCPS0).unwrap(), packet_size);
    stream
}

/// The source's Mono16 image for `gate`.
fn expected_image(gate: &GateSpec) -> Vec<u8> {
    let mut expected = vec![0u8; W * H * 2];
    TestPattern::new(W, H).render_frame(gate, &Default::default(), 0, PixelFormat::Mono16, &mut expected).unwrap();
    expected
}

/// Opens the stream channel and starts free-running acquisition; the
/// stream socket and the expected image.
fn stream_setup(h: &mut Host, packet_size: u32) -> (UdpSocket, Vec<u8>) {
    let stream = open_stream(h, packet_size);
    let gate = GateSpec {
        delay_ps: h.get_i64("UndGateDelay") as u64,
        width_ps: h.get_i64("UndGateWidth") as u64,
        rise_ps: h.get_i64("UndGateRise") as u32,
        fall_ps: h.get_i64("UndGateFall") as u32,
    };
    assert_eq!(h.set_enum("TriggerMode", "Off"), 0);
    assert_eq!(h.set_f64("AcquisitionFrameRate", 20.0), 0);
    assert_eq!(h.execute("AcquisitionStart"), 0);
    (stream, expected_image(&gate))
}

#[test]
fn frames_stream_as_gvsp_blocks_equal_to_the_source() {
    let dev = Device::start();
    let mut h = Host::new(dev.gvcp);
    let (stream, expected) = stream_setup(&mut h, 1000);
    let mut last = None;
    for _ in 0..5 {
        let b = receive_block(&mut h, &stream, 1000, expected.len(), false);
        assert_eq!((b.info.width, b.info.height, b.info.pixel_format), (W as u32, H as u32, 0x0110_0007));
        if let Some(l) = last {
            assert_eq!(b.block, l + 1, "block ids count up");
        }
        last = Some(b.block);
        assert_eq!((b.resent, b.out_of_order), (0, 0));
        assert!(b.image == expected, "block {} differs from the source", b.block);
    }
    assert_eq!(h.execute("AcquisitionStop"), 0);
    dev.finish();
}

#[test]
fn lost_and_reordered_packets_are_recovered_by_resend() {
    // 10 % of the payload packets dropped on their first sending, 10 % swapped.
    let dev = Device::start_with(",gvsp_loss=100,gvsp_reorder");
    let mut h = Host::new(dev.gvcp);
    let (stream, expected) = stream_setup(&mut h, 576);
    let (mut resent, mut reordered, mut first) = (0, 0, 0);
    for _ in 0..8 {
        let b = receive_block(&mut h, &stream, 576, expected.len(), true);
        assert!(b.image == expected, "block {} differs from the source after resends", b.block);
        (resent, reordered, first) = (resent + b.resent, reordered + b.out_of_order, first + b.first_time);
    }
    assert_eq!(h.execute("AcquisitionStop"), 0);
    println!("8 blocks of {} payload packets: {first} arrived the first time, {resent} resent, {reordered} out of order", expected.len().div_ceil(540));
    assert!(resent > 0 && reordered > 0, "the faults did not happen");
    dev.finish();
}

#[test]
fn triggers_from_another_link_give_frames_on_the_gige_stream() {
    // The controller configures and triggers over a pty; frames go out on GigE only.
    let (dev, announced) = Device::start_links(",roles=frames+status+control", &["pty,roles=control+trigger"]);
    let pty = announced.iter().find_map(|a| a.strip_prefix("pty: ")).expect("the pty's path").to_string();
    let mut h = Host::new(dev.gvcp);
    let stream = open_stream(&mut h, 1500);
    let mut c = undique::client::Client::open_serial(&pty).unwrap();
    c.identify().unwrap();
    c.arm_triggered("Mono16").unwrap();
    for i in 0..3u64 {
        let gate = GateSpec { delay_ps: 2000 + 700 * i, width_ps: 1500, rise_ps: 0, fall_ps: 0 };
        c.trigger(i as u32, gate).unwrap();
        let expected = expected_image(&gate);
        let b = receive_block(&mut h, &stream, 1500, expected.len(), false);
        assert!(b.image == expected, "trigger {i}: the GigE block differs from the source");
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
    let mut h = Host::new(dev.gvcp);
    let stream = open_stream(&mut h, 1500);
    // The GigE host arms the device; the timing controller on the bus triggers it.
    assert_eq!(h.set_enum("TriggerMode", "On"), 0);
    assert_eq!(h.execute("AcquisitionStart"), 0);
    for i in 0..3u16 {
        let gate = GateSpec { delay_ps: 3000 + 900 * u64::from(i), width_ps: 2000, rise_ps: 0, fall_ps: 0 };
        let f = CanRequest::GateTrigger { gate_id: i, delay_ps: gate.delay_ps, width_ps: gate.width_ps }.emit(&plan).unwrap();
        controller.send(&f, Duration::from_millis(100)).unwrap();
        let expected = expected_image(&gate);
        let b = receive_block(&mut h, &stream, 1500, expected.len(), false);
        assert!(b.image == expected, "CAN trigger {i}: the GigE block differs from the source");
    }
    let stats = dev.finish();
    assert_eq!((stats.device.triggers, stats.device.frames_sent, stats.device.frames_dropped), (3, 3, 0), "{:?}", stats.device);
}

#[test]
fn a_link_without_the_control_role_refuses_writes_as_access_denied() {
    let dev = Device::start_with(",roles=frames+status");
    let mut h = Host::new(dev.gvcp);
    assert_eq!(h.write_reg(regmap::CCP, 2), 0, "the privilege is the link's own");
    assert_eq!(h.set_f64("ExposureTime", 7.0), ACCESS_DENIED, "the device refuses: no control role");
    let (w, _) = Host::feature("Width");
    assert_eq!(h.write_mem(w, &5i64.to_be_bytes()), WRITE_PROTECT, "a read-only register");
    dev.finish();
}
