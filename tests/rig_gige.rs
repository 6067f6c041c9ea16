//! The rig with a GigE Vision link (`gige:127.0.0.1:PORT`), driven by a
//! raw GVCP/GVSP host written here from the standard's packet layouts:
//! discovery, bootstrap registers, the XML in device memory, the control
//! privilege (a second host refused, heartbeat expiry), feature registers
//! (read, write, refused writes), streaming (leader, payload packets of
//! exactly packet size − 36 bytes but the last, trailer; pixels equal to
//! the source's), and malformed commands answered and counted.

use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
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
        // A free port (GVCP's 3956 may be taken by another test or a camera).
        let port = UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let sources: Vec<Box<dyn FrameSource>> = vec![Box::new(TestPattern::new(W, H))];
        let mut rig = Rig::new(sources, RigConfig { server: ServerConfig::default(), heartbeat: Duration::from_millis(100) }).unwrap();
        let s = LinkSpec::parse(&format!("gige:127.0.0.1:{port}")).unwrap();
        let opened = spec::open(&mut rig, &s, Duration::from_millis(100)).unwrap();
        assert!(opened.announce.unwrap().contains(&port.to_string()));
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            while !flag.load(Ordering::Relaxed) {
                rig.step(Duration::from_millis(5));
            }
            rig.stats()
        });
        Device { stop, thread: Some(thread), gvcp: SocketAddr::from((Ipv4Addr::LOCALHOST, port)) }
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
    assert_eq!(xml, undique::protocol::gige::device_xml());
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

#[test]
fn frames_stream_as_gvsp_blocks_equal_to_the_source() {
    let dev = Device::start();
    let mut h = Host::new(dev.gvcp);
    let stream = UdpSocket::bind("127.0.0.1:0").unwrap();
    stream.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    assert_eq!(h.write_reg(regmap::CCP, 2), 0);
    assert_eq!(h.write_reg(regmap::SCDA0, u32::from(Ipv4Addr::LOCALHOST)), 0);
    assert_eq!(h.write_reg(regmap::SCP0, u32::from(stream.local_addr().unwrap().port())), 0);
    let packet_size = 1000u32;
    assert_eq!(h.write_reg(regmap::SCPS0, packet_size), 0);
    assert_eq!(h.read_reg(regmap::SCPS0).unwrap(), packet_size);
    let gate = GateSpec {
        delay_ps: h.get_i64("UndGateDelay") as u64,
        width_ps: h.get_i64("UndGateWidth") as u64,
        rise_ps: h.get_i64("UndGateRise") as u32,
        fall_ps: h.get_i64("UndGateFall") as u32,
    };
    let mut expected = vec![0u8; W * H * 2];
    TestPattern::new(W, H).render_frame(&gate, &Default::default(), 0, PixelFormat::Mono16, &mut expected).unwrap();
    assert_eq!(h.set_enum("TriggerMode", "Off"), 0);
    assert_eq!(h.set_f64("AcquisitionFrameRate", 50.0), 0);
    assert_eq!(h.execute("AcquisitionStart"), 0);
    let per = packet_size as usize - gvsp::PACKET_OVERHEAD;
    let mut buf = [0u8; 9000];
    let mut blocks = 0;
    let mut last_block = None;
    let deadline = Instant::now() + Duration::from_secs(20);
    while blocks < 5 {
        assert!(Instant::now() < deadline);
        // Leader
        let n = stream.recv(&mut buf).unwrap();
        let p = gvsp::Packet::parse(&buf[..n]).unwrap();
        assert_eq!((p.format, p.packet_id), (gvsp::format::LEADER, 0), "a block starts with its leader");
        let info = p.leader().unwrap();
        assert_eq!((info.width, info.height, info.pixel_format), (W as u32, H as u32, 0x0110_0007));
        let block = p.block;
        if let Some(l) = last_block {
            assert_eq!(block, l + 1, "block ids count up");
        }
        last_block = Some(block);
        let mut image = Vec::new();
        let mut id = 1;
        loop {
            let n = stream.recv(&mut buf).unwrap();
            let q = gvsp::Packet::parse(&buf[..n]).unwrap();
            assert_eq!((q.block, q.packet_id), (block, id));
            if q.format == gvsp::format::TRAILER {
                break;
            }
            assert_eq!(q.format, gvsp::format::PAYLOAD);
            image.extend_from_slice(q.body);
            if image.len() < expected.len() {
                assert_eq!(q.body.len(), per, "every payload packet but the last is packet size − 36");
            }
            id += 1;
        }
        assert!(image == expected, "block {block} differs from the source");
        blocks += 1;
    }
    assert_eq!(h.execute("AcquisitionStop"), 0);
    dev.finish();
}
