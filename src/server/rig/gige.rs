//! A GigE Vision link of a rig (`--link gige[:IP[:PORT]]`): the emulator
//! as a GenICam camera on UDP. The reader thread answers GVCP: discovery,
//! the bootstrap registers, the GenICam XML in device memory and the
//! control privilege (CCP, heartbeat) are the link's own; a register of a
//! UGCP feature becomes a UGCP request to the device, and the device's
//! reply, coming back through [`PortTx::reply`], becomes the GVCP
//! acknowledge. Frames go out as GVSP blocks to the stream channel the
//! host set up (SCDA0/SCP0), in packets of `GevSCPSPacketSize`.
//!
//! So the core sees one more link that speaks UGCP, and the flow stays
//! one-way: the link translates, the device decides.

use super::{Input, PortTx, ReaderCtx, Request};
use crate::link::LinkError;
use crate::protocol::features::FeatureType;
use crate::protocol::gige::gvcp::{self, command, Command, Status};
use crate::protocol::gige::{gvsp, regmap};
use crate::protocol::message::msg_type;
use crate::protocol::{table, DecoderStats, EventRepr, FrameHeaderRepr, Message, Value};
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

const READER_POLL: Duration = Duration::from_millis(20);
/// UGCP requests in flight from GVCP at once (a host waits for each ack).
const PENDING: usize = 8;
/// Default `GevHeartbeatTimeout`, ms (the standard's default).
const HEARTBEAT_DEFAULT_MS: u32 = 3000;
/// Largest `GevSCPSPacketSize` (jumbo frames).
pub const MAX_PACKET_SIZE: usize = 9000;
const MIN_PACKET_SIZE: u32 = 576;

/// What `--link gige:...` asks for.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GigeConfig {
    /// Never a routable address unless the user names one.
    pub ip: Ipv4Addr,
    pub port: u16,
}

impl Default for GigeConfig {
    fn default() -> Self {
        GigeConfig { ip: Ipv4Addr::LOCALHOST, port: gvcp::GVCP_PORT }
    }
}

/// Strings of the bootstrap block and of discovery.
#[derive(Clone, Debug, Default)]
pub struct GigeIdentity {
    pub vendor: String,
    pub model: String,
    pub version: String,
    pub serial: String,
}

/// Where a pending UGCP request's answer goes.
#[derive(Clone, Copy, Debug)]
struct Pending {
    seq: u32,
    req_id: u16,
    /// The GVCP command being answered (READREG, WRITEREG, READMEM, WRITEMEM).
    command: u16,
    host: SocketAddr,
    ty: FeatureType,
    /// Bytes of the register asked for: offset in the value, length.
    offset: u32,
    len: u32,
    address: u32,
}

/// The link's state: the host's privilege and stream channel.
struct State {
    controller: Option<SocketAddr>,
    ccp: u32,
    last_contact: Instant,
    heartbeat_ms: u32,
    stream_port: u16,
    stream_ip: Ipv4Addr,
    packet_size: u32,
    packet_delay_ticks: u32,
    user_name: [u8; 16],
    pending: [Option<Pending>; PENDING],
    next_seq: u32,
    stats: GigeStats,
}

/// What the GigE link counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GigeStats {
    pub commands: u64,
    pub malformed: u64,
    pub access_denied: u64,
    pub not_implemented: u64,
    pub heartbeat_expiries: u64,
    pub blocks_sent: u64,
    pub packets_sent: u64,
}

struct Shared {
    state: Mutex<State>,
    gvcp: UdpSocket,
    identity: GigeIdentity,
    xml: &'static [u8],
    mac: [u8; 6],
    ip: Ipv4Addr,
    stream_source_port: u16,
}

impl Shared {
    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Opens the GVCP socket and the stream socket, and starts the reader.
pub(crate) fn start(cfg: &GigeConfig, identity: GigeIdentity, xml: &'static [u8], ctx: ReaderCtx) -> Result<(Box<dyn PortTx>, JoinHandle<()>), LinkError> {
    let gvcp = UdpSocket::bind(SocketAddrV4::new(cfg.ip, cfg.port)).map_err(LinkError::Io)?;
    gvcp.set_read_timeout(Some(READER_POLL)).map_err(LinkError::Io)?;
    let stream = UdpSocket::bind(SocketAddrV4::new(cfg.ip, 0)).map_err(LinkError::Io)?;
    let stream_source_port = stream.local_addr().map_err(LinkError::Io)?.port();
    let ip = cfg.ip;
    let o = ip.octets();
    let shared = Arc::new(Shared {
        state: Mutex::new(State {
            controller: None,
            ccp: 0,
            last_contact: Instant::now(),
            heartbeat_ms: HEARTBEAT_DEFAULT_MS,
            stream_port: 0,
            stream_ip: Ipv4Addr::UNSPECIFIED,
            packet_size: 1500,
            packet_delay_ticks: 0,
            user_name: [0; 16],
            pending: [None; PENDING],
            next_seq: 0x4000_0000,
            stats: GigeStats::default(),
        }),
        gvcp: gvcp.try_clone().map_err(LinkError::Io)?,
        identity,
        xml,
        // Locally administered, from the address: stable across runs.
        mac: [0x02, 0x55, o[0], o[1], o[2], o[3]],
        ip,
        stream_source_port,
    });
    let reader_shared = shared.clone();
    let handle = std::thread::Builder::new()
        .name(format!("undique-gige-{}", ctx.port))
        .spawn(move || read_loop(gvcp, reader_shared, ctx))
        .map_err(LinkError::Io)?;
    let tx = GigeTx { shared, stream, packet: vec![0u8; MAX_PACKET_SIZE], ack: [0u8; gvcp::MAX_PACKET], value: [0u8; 256] };
    Ok((Box::new(tx), handle))
}

// --------------------------------------------------------------- reader

fn read_loop(sock: UdpSocket, shared: Arc<Shared>, ctx: ReaderCtx) {
    let mut buf = [0u8; 1500];
    let mut out = [0u8; gvcp::MAX_PACKET];
    let mut reported = DecoderStats::default();
    while !ctx.stopped() {
        expire_heartbeat(&shared);
        let (n, host) = match sock.recv_from(&mut buf) {
            Ok(r) => r,
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut | std::io::ErrorKind::Interrupted) => {
                let s = shared.lock().stats;
                let now = DecoderStats { frames_ok: s.commands, frames_dropped: s.malformed, ..DecoderStats::default() };
                if now != reported {
                    reported = now;
                    ctx.send(Input::RxStats { port: ctx.port, stats: now, last_error: None });
                }
                continue;
            }
            Err(_) => {
                std::thread::sleep(READER_POLL);
                continue;
            }
        };
        let reply = handle_command(&shared, &buf[..n], host, &mut out, &ctx);
        // A malformed command is reported before it is answered, so that a
        // host that has the answer finds it counted.
        let s = shared.lock().stats;
        if s.malformed != reported.frames_dropped {
            reported = DecoderStats { frames_ok: s.commands, frames_dropped: s.malformed, ..DecoderStats::default() };
            ctx.send(Input::RxStats { port: ctx.port, stats: reported, last_error: None });
        }
        if let Some(len) = reply {
            let _ = sock.send_to(&out[..len], host);
        }
    }
}

/// The controller's privilege ends when it has been silent too long.
fn expire_heartbeat(shared: &Shared) {
    let mut st = shared.lock();
    if st.controller.is_some() && st.last_contact.elapsed() > Duration::from_millis(u64::from(st.heartbeat_ms)) {
        st.controller = None;
        st.ccp = 0;
        st.stats.heartbeat_expiries += 1;
    }
}

/// Answers one datagram; the length of the acknowledge to send, if any
/// now (a feature register is answered later by the device thread).
fn handle_command(shared: &Shared, d: &[u8], host: SocketAddr, out: &mut [u8], ctx: &ReaderCtx) -> Option<usize> {
    let c = match Command::parse(d) {
        Ok(c) => c,
        Err(_) => {
            shared.lock().stats.malformed += 1;
            // A header we can read gets an answer; noise does not.
            if d.len() >= gvcp::HEADER_LEN && d[0] == gvcp::KEY && d[1] & gvcp::FLAG_ACK_REQUIRED != 0 {
                let cmd = u16::from_be_bytes([d[2], d[3]]);
                let id = u16::from_be_bytes([d[6], d[7]]);
                return Some(gvcp::emit_ack(out, Status::InvalidHeader, gvcp::ack_code(cmd), id, 0));
            }
            return None;
        }
    };
    let ack = |out: &mut [u8], status, len| gvcp::emit_ack(out, status, gvcp::ack_code(c.command), c.req_id, len);
    let request = match c.request() {
        Ok(r) => r,
        Err(_) => {
            shared.lock().stats.malformed += 1;
            return Some(ack(out, Status::InvalidParameter, 0));
        }
    };
    {
        let mut st = shared.lock();
        st.stats.commands += 1;
        if st.controller == Some(host) {
            st.last_contact = Instant::now();
        }
    }
    use gvcp::Request as R;
    match request {
        R::Discovery => {
            let n = discovery_ack(shared, &mut out[gvcp::HEADER_LEN..]);
            Some(gvcp::emit_ack(out, Status::Success, command::DISCOVERY_ACK, c.req_id, n))
        }
        R::ReadReg { addresses } => {
            let count = addresses.len() / 4;
            if count == 1 {
                let a = gvcp::Request::read_address(addresses, 0);
                if let Some(r) = feature_request(shared, a, 4, c, host, None, ctx) {
                    return r.map(|status| ack(out, status, 0));
                }
            }
            for i in 0..count {
                let a = gvcp::Request::read_address(addresses, i);
                match read_local(shared, a) {
                    Some(v) => out[gvcp::HEADER_LEN + 4 * i..gvcp::HEADER_LEN + 4 * i + 4].copy_from_slice(&v.to_be_bytes()),
                    None => return Some(ack(out, if a % 4 != 0 { Status::BadAlignment } else { Status::InvalidAddress }, 4 * i)),
                }
            }
            Some(ack(out, Status::Success, 4 * count))
        }
        R::WriteReg { pairs } => {
            let count = pairs.len() / 8;
            if !may_write(shared, host, pairs) {
                shared.lock().stats.access_denied += 1;
                return Some(write_ack(out, c, Status::AccessDenied, 0));
            }
            if count == 1 {
                let (a, v) = gvcp::Request::write_pair(pairs, 0);
                if let Some(r) = feature_request(shared, a, 4, c, host, Some(&v.to_be_bytes()), ctx) {
                    return r.map(|status| write_ack(out, c, status, 0));
                }
            }
            for i in 0..count {
                let (a, v) = gvcp::Request::write_pair(pairs, i);
                if let Err(status) = write_local(shared, a, v, host) {
                    return Some(write_ack(out, c, status, i));
                }
            }
            Some(write_ack(out, c, Status::Success, count))
        }
        R::ReadMem { address, count } => {
            if count == 0 || count > gvcp::MAX_MEM || count % 4 != 0 || address % 4 != 0 {
                return Some(ack(out, Status::InvalidParameter, 0));
            }
            if let Some(r) = feature_request(shared, address, count as u32, c, host, None, ctx) {
                return r.map(|status| ack(out, status, 0));
            }
            out[gvcp::HEADER_LEN..gvcp::HEADER_LEN + 4].copy_from_slice(&address.to_be_bytes());
            let data = &mut out[gvcp::HEADER_LEN + 4..gvcp::HEADER_LEN + 4 + count];
            match read_memory(shared, address, data) {
                Ok(()) => Some(ack(out, Status::Success, 4 + count)),
                Err(status) => Some(ack(out, status, 0)),
            }
        }
        R::WriteMem { address, data } => {
            if data.is_empty() || data.len() > gvcp::MAX_MEM || data.len() % 4 != 0 || address % 4 != 0 {
                return Some(write_ack(out, c, Status::InvalidParameter, 0));
            }
            if !may_write_mem(shared, host, address) {
                shared.lock().stats.access_denied += 1;
                return Some(write_ack(out, c, Status::AccessDenied, 0));
            }
            if let Some(r) = feature_request(shared, address, data.len() as u32, c, host, Some(data), ctx) {
                return r.map(|status| write_ack(out, c, status, 0));
            }
            for (i, w) in data.chunks_exact(4).enumerate() {
                let v = u32::from_be_bytes([w[0], w[1], w[2], w[3]]);
                if let Err(status) = write_local(shared, address + 4 * i as u32, v, host) {
                    return Some(write_ack(out, c, status, 4 * i));
                }
            }
            Some(write_ack(out, c, Status::Success, data.len()))
        }
        R::Other(_) => {
            shared.lock().stats.not_implemented += 1;
            Some(ack(out, Status::NotImplemented, 0))
        }
    }
}

/// WRITEREG_ACK and WRITEMEM_ACK: reserved, then how many registers (or
/// bytes) were written before the status.
fn write_ack(out: &mut [u8], c: Command<'_>, status: Status, index: usize) -> usize {
    out[gvcp::HEADER_LEN..gvcp::HEADER_LEN + 2].fill(0);
    out[gvcp::HEADER_LEN + 2..gvcp::HEADER_LEN + 4].copy_from_slice(&(index as u16).to_be_bytes());
    gvcp::emit_ack(out, status, gvcp::ack_code(c.command), c.req_id, 4)
}

/// Writes need the control privilege, except a CCP write that takes a
/// privilege nobody holds (or that the holder gives up).
fn may_write(shared: &Shared, host: SocketAddr, pairs: &[u8]) -> bool {
    let st = shared.lock();
    match st.controller {
        Some(c) => c == host,
        None => (0..pairs.len() / 8).all(|i| gvcp::Request::write_pair(pairs, i).0 == regmap::CCP),
    }
}

fn may_write_mem(shared: &Shared, host: SocketAddr, address: u32) -> bool {
    let st = shared.lock();
    st.controller == Some(host) || (st.controller.is_none() && address == regmap::CCP)
}

/// A register access that lands in a feature's block: `None` if it does
/// not; `Some(None)` when the UGCP request is on its way (the device
/// thread acknowledges); `Some(Some(status))` when refused at once.
fn feature_request(shared: &Shared, address: u32, len: u32, c: Command<'_>, host: SocketAddr, write: Option<&[u8]>, ctx: &ReaderCtx) -> Option<Option<Status>> {
    let (id, offset) = regmap::feature_at(address)?;
    let Some(f) = table().by_id(id) else { return Some(Some(Status::InvalidAddress)) };
    let reg_len = regmap::register_len(f.ty);
    if offset + len > reg_len {
        return Some(Some(Status::InvalidAddress));
    }
    let mut payload = [0u8; 300];
    let (ty, n) = match write {
        None => (msg_type::READ_FEATURE, Message::ReadFeature { id }.emit(&mut payload)),
        Some(data) => {
            // A value register is written whole (8-byte registers by WRITEMEM).
            if offset != 0 || (len != reg_len && f.ty != FeatureType::String) {
                return Some(Some(Status::InvalidParameter));
            }
            match decode_register(f.ty, data) {
                _ if f.ty == FeatureType::Command => (msg_type::EXECUTE, Message::Execute { id }.emit(&mut payload)),
                Some(RegValue::Int(v)) => (msg_type::WRITE_FEATURE, Message::WriteFeature { id, value: Value::Integer(v) }.emit(&mut payload)),
                Some(RegValue::Float(v)) => (msg_type::WRITE_FEATURE, Message::WriteFeature { id, value: Value::Float(v) }.emit(&mut payload)),
                Some(RegValue::Bool(v)) => (msg_type::WRITE_FEATURE, Message::WriteFeature { id, value: Value::Boolean(v) }.emit(&mut payload)),
                Some(RegValue::Enum(v)) => (msg_type::WRITE_FEATURE, Message::WriteFeature { id, value: Value::Enumeration(v) }.emit(&mut payload)),
                Some(RegValue::Str(s)) => {
                    let text = std::str::from_utf8(&s[..s.iter().position(|&b| b == 0).unwrap_or(s.len())]).unwrap_or("");
                    (msg_type::WRITE_FEATURE, Message::WriteFeature { id, value: Value::String(text) }.emit(&mut payload))
                }
                None => return Some(Some(Status::InvalidParameter)),
            }
        }
    };
    let seq = {
        let mut st = shared.lock();
        let Some(slot) = st.pending.iter().position(Option::is_none) else { return Some(Some(Status::Busy)) };
        let seq = st.next_seq;
        st.next_seq = st.next_seq.wrapping_add(1);
        st.pending[slot] = Some(Pending { seq, req_id: c.req_id, command: c.command, host, ty: f.ty, offset, len, address });
        seq
    };
    let request = Request::new(1, ty, seq, &payload[..n]);
    ctx.send(Input::Request { port: ctx.port, request, at: Instant::now() });
    Some(None)
}

enum RegValue<'a> {
    Int(i64),
    Float(f64),
    Bool(bool),
    Enum(u32),
    Str(&'a [u8]),
}

fn decode_register(ty: FeatureType, d: &[u8]) -> Option<RegValue<'_>> {
    let b8 = || -> Option<[u8; 8]> { d.get(..8)?.try_into().ok() };
    let b4 = || -> Option<[u8; 4]> { d.get(..4)?.try_into().ok() };
    Some(match ty {
        FeatureType::Integer => RegValue::Int(i64::from_be_bytes(b8()?)),
        FeatureType::Float => RegValue::Float(f64::from_be_bytes(b8()?)),
        FeatureType::Boolean => RegValue::Bool(u32::from_be_bytes(b4()?) != 0),
        FeatureType::Enumeration | FeatureType::Command => RegValue::Enum(u32::from_be_bytes(b4()?)),
        FeatureType::String => RegValue::Str(d),
    })
}

/// The value of a feature as its register's bytes.
fn encode_register(value: &Value<'_>, out: &mut [u8; 256]) -> usize {
    match value {
        Value::Integer(v) => out[..8].copy_from_slice(&v.to_be_bytes()),
        Value::Float(v) => out[..8].copy_from_slice(&v.to_be_bytes()),
        Value::Boolean(v) => out[..4].copy_from_slice(&u32::from(*v).to_be_bytes()),
        Value::Enumeration(v) => out[..4].copy_from_slice(&v.to_be_bytes()),
        Value::String(s) => {
            out.fill(0);
            let n = s.len().min(255);
            out[..n].copy_from_slice(&s.as_bytes()[..n]);
            return 256;
        }
    }
    match value {
        Value::Integer(_) | Value::Float(_) => 8,
        _ => 4,
    }
}

fn discovery_ack(shared: &Shared, out: &mut [u8]) -> usize {
    let n = gvcp::DISCOVERY_ACK_LEN;
    let _ = read_memory(shared, 0, &mut out[..n]);
    // Discovery carries the spec version in 2 × 16 bits (same word).
    n
}

fn put_str(out: &mut [u8], s: &str) {
    out.fill(0);
    let n = s.len().min(out.len() - 1);
    out[..n].copy_from_slice(&s.as_bytes()[..n]);
}

/// Reads bootstrap bytes, or the XML, into `out` (4-aligned).
fn read_memory(shared: &Shared, address: u32, out: &mut [u8]) -> Result<(), Status> {
    let end = address as usize + out.len();
    let xml = regmap::XML_ADDRESS as usize;
    if address as usize >= xml {
        let off = address as usize - xml;
        // Past the end reads as zeros, up to the next 4-byte boundary.
        if off > shared.xml.len() + 4 {
            return Err(Status::InvalidAddress);
        }
        for (i, b) in out.iter_mut().enumerate() {
            *b = shared.xml.get(off + i).copied().unwrap_or(0);
        }
        return Ok(());
    }
    if end > regmap::FEATURE_BASE as usize {
        return Err(Status::InvalidAddress);
    }
    // String regions first (bytes, not words).
    let id = &shared.identity;
    let strings: [((u32, u32), String); 8] = [
        (regmap::MANUFACTURER_NAME, id.vendor.clone()),
        (regmap::MODEL_NAME, id.model.clone()),
        (regmap::DEVICE_VERSION, id.version.clone()),
        (regmap::MANUFACTURER_INFO, "Undique flash-ladar emulator".into()),
        (regmap::SERIAL_NUMBER, id.serial.clone()),
        (regmap::USER_NAME, String::from_utf8_lossy(&shared.lock().user_name).trim_end_matches('\0').to_string()),
        (regmap::FIRST_URL, regmap::xml_url(shared.xml.len())),
        (regmap::SECOND_URL, String::new()),
    ];
    let mut a = address;
    let mut i = 0usize;
    while i < out.len() {
        if let Some(((start, len), s)) = strings.iter().find(|((s, l), _)| (*s..s + l).contains(&a)) {
            let mut field = [0u8; 512];
            put_str(&mut field[..*len as usize], s);
            let from = (a - start) as usize;
            let k = (*len as usize - from).min(out.len() - i);
            out[i..i + k].copy_from_slice(&field[from..from + k]);
            i += k;
            a += k as u32;
            continue;
        }
        let v = read_local(shared, a).unwrap_or(0);
        let k = 4.min(out.len() - i);
        out[i..i + k].copy_from_slice(&v.to_be_bytes()[..k]);
        i += k;
        a += k as u32;
    }
    Ok(())
}

/// A 4-byte bootstrap register (or a word of a string region through
/// `read_memory`); `None` where there is none.
fn read_local(shared: &Shared, a: u32) -> Option<u32> {
    use regmap::*;
    if a % 4 != 0 {
        return None;
    }
    let st = shared.lock();
    let ip = u32::from(shared.ip);
    Some(match a {
        VERSION => 0x0002_0000,
        // Big-endian, class transmitter.
        DEVICE_MODE => 0x8000_0000,
        MAC_HIGH => u32::from(u16::from_be_bytes([shared.mac[0], shared.mac[1]])),
        MAC_LOW => u32::from_be_bytes([shared.mac[2], shared.mac[3], shared.mac[4], shared.mac[5]]),
        // LLA and persistent IP.
        IP_CONFIG_SUPPORTED => 0x0000_0005,
        IP_CONFIG_CURRENT => 0x0000_0005,
        CURRENT_IP => ip,
        SUBNET_MASK => 0xFF00_0000,
        DEFAULT_GATEWAY => 0,
        NETWORK_INTERFACES => 1,
        MESSAGE_CHANNELS => 0,
        STREAM_CHANNELS => 1,
        // User-defined name (bit 0 = MSB) and serial number; WRITEMEM (bit 31 = LSB).
        GVCP_CAPABILITY => 0xC000_0001,
        HEARTBEAT_TIMEOUT => st.heartbeat_ms,
        TIMESTAMP_TICK_FREQUENCY_HIGH => (TIMESTAMP_TICK_HZ >> 32) as u32,
        TIMESTAMP_TICK_FREQUENCY_LOW => TIMESTAMP_TICK_HZ as u32,
        TIMESTAMP_CONTROL | TIMESTAMP_VALUE_HIGH | TIMESTAMP_VALUE_LOW => 0,
        GVCP_CONFIGURATION => 0,
        CCP => st.ccp,
        MCP | MCDA => 0,
        SCP0 => u32::from(st.stream_port),
        SCPS0 => st.packet_size,
        SCPD0 => st.packet_delay_ticks,
        SCDA0 => u32::from(st.stream_ip),
        SCSP0 => u32::from(shared.stream_source_port),
        SCC0 | SCCFG0 => 0,
        TL_PARAMS_LOCKED => 0,
        _ if (MANUFACTURER_NAME.0..FIRST_URL.0 + 2 * FIRST_URL.1).contains(&a) => 0,
        _ => return None,
    })
}

fn write_local(shared: &Shared, a: u32, v: u32, host: SocketAddr) -> Result<(), Status> {
    use regmap::*;
    if a % 4 != 0 {
        return Err(Status::BadAlignment);
    }
    let mut st = shared.lock();
    match a {
        CCP => match (st.controller, v & 0x3) {
            (None, 0) => st.ccp = 0,
            (None, p) => {
                st.controller = Some(host);
                st.ccp = p;
                st.last_contact = Instant::now();
            }
            (Some(c), 0) if c == host => {
                st.controller = None;
                st.ccp = 0;
            }
            (Some(c), p) if c == host => st.ccp = p,
            _ => {
                st.stats.access_denied += 1;
                return Err(Status::AccessDenied);
            }
        },
        HEARTBEAT_TIMEOUT => st.heartbeat_ms = v.clamp(500, 600_000),
        SCP0 => st.stream_port = v as u16,
        SCPS0 => {
            let size = (v & 0xFFFF).clamp(MIN_PACKET_SIZE, MAX_PACKET_SIZE as u32);
            st.packet_size = size;
        }
        SCPD0 => st.packet_delay_ticks = v,
        SCDA0 => st.stream_ip = Ipv4Addr::from(v),
        TIMESTAMP_CONTROL | GVCP_CONFIGURATION | SCCFG0 | TL_PARAMS_LOCKED => {}
        _ if (USER_NAME.0..USER_NAME.0 + USER_NAME.1).contains(&a) => {
            let o = (a - USER_NAME.0) as usize;
            st.user_name[o..o + 4].copy_from_slice(&v.to_be_bytes());
        }
        _ if read_local_exists(a) => return Err(Status::WriteProtect),
        _ => return Err(Status::InvalidAddress),
    }
    Ok(())
}

fn read_local_exists(a: u32) -> bool {
    a < regmap::FEATURE_BASE && (a <= regmap::SCCFG0 || a == regmap::TL_PARAMS_LOCKED)
}

// --------------------------------------------------------------- device side

struct GigeTx {
    shared: Arc<Shared>,
    stream: UdpSocket,
    packet: Vec<u8>,
    ack: [u8; gvcp::MAX_PACKET],
    value: [u8; 256],
}

impl GigeTx {
    /// The GVCP acknowledge of the UGCP reply to a register access.
    fn acknowledge(&mut self, msg: &Message<'_>, reference: u32) -> Result<(), LinkError> {
        let p = {
            let mut st = self.shared.lock();
            let Some(slot) = st.pending.iter().position(|p| p.is_some_and(|p| p.seq == reference)) else { return Ok(()) };
            st.pending[slot].take().expect("found")
        };
        let h = gvcp::HEADER_LEN;
        let code = gvcp::ack_code(p.command);
        let n = match msg {
            Message::FeatureValue { value, .. } => {
                let _ = encode_register(value, &mut self.value);
                let (o, l) = (p.offset as usize, p.len as usize);
                let _ = p.ty;
                if p.command == command::READMEM {
                    self.ack[h..h + 4].copy_from_slice(&p.address.to_be_bytes());
                    self.ack[h + 4..h + 4 + l].copy_from_slice(&self.value[o..o + l]);
                    gvcp::emit_ack(&mut self.ack, Status::Success, code, p.req_id, 4 + l)
                } else {
                    self.ack[h..h + 4].copy_from_slice(&self.value[o..o + 4]);
                    gvcp::emit_ack(&mut self.ack, Status::Success, code, p.req_id, 4)
                }
            }
            Message::WriteAck { .. } | Message::ExecuteAck { .. } => {
                let index = if p.command == command::WRITEMEM { p.len as u16 } else { 1 };
                self.ack[h..h + 2].fill(0);
                self.ack[h + 2..h + 4].copy_from_slice(&index.to_be_bytes());
                gvcp::emit_ack(&mut self.ack, Status::Success, code, p.req_id, 4)
            }
            Message::Error { code: e, .. } => {
                let status = status_of(*e);
                let len = if matches!(p.command, command::WRITEREG | command::WRITEMEM) {
                    self.ack[h..h + 4].fill(0);
                    4
                } else {
                    0
                };
                gvcp::emit_ack(&mut self.ack, status, code, p.req_id, len)
            }
            _ => return Ok(()),
        };
        self.shared.gvcp.send_to(&self.ack[..n], p.host).map(|_| ()).map_err(LinkError::Io)
    }
}

/// A UGCP error code as a GVCP status.
fn status_of(code: u16) -> Status {
    use crate::protocol::ErrorCode as E;
    match code {
        // Writing a read-only feature is refused as AccessDenied by UGCP.
        c if c == E::AccessDenied as u16 => Status::WriteProtect,
        c if c == E::UnknownFeature as u16 => Status::InvalidAddress,
        c if c == E::OutOfRange as u16 || c == E::WrongType as u16 => Status::InvalidParameter,
        c if c == E::WrongState as u16 => Status::Busy,
        _ => Status::Error,
    }
}

impl PortTx for GigeTx {
    fn reply(&mut self, msg: &Message<'_>, reference: u32) -> Result<(), LinkError> {
        self.acknowledge(msg, reference)
    }

    /// Events would go on the message channel, which this device does not
    /// have (MESSAGE_CHANNELS = 0).
    fn event(&mut self, _event: &EventRepr) -> Result<(), LinkError> {
        Ok(())
    }

    /// One GVSP block to the stream channel; none open: the frame is not
    /// delivered, which the core counts.
    fn frame(&mut self, header: &FrameHeaderRepr, payload: &[u8]) -> Result<(), LinkError> {
        let (dest, size, delay) = {
            let st = self.shared.lock();
            if st.stream_port == 0 || st.stream_ip.is_unspecified() {
                return Err(LinkError::Stalled { written: 0, len: payload.len() });
            }
            (SocketAddrV4::new(st.stream_ip, st.stream_port), st.packet_size as usize, st.packet_delay_ticks)
        };
        let block = gvsp::block_id(header.frame_id);
        let info = gvsp::ImageInfo {
            timestamp_ticks: header.timestamp_ns,
            pixel_format: header.pixel_format,
            width: u32::from(header.width),
            height: u32::from(header.height),
        };
        let mut sent = 0u64;
        let mut send = |sock: &UdpSocket, b: &[u8]| -> Result<(), LinkError> {
            if delay > 0 && sent > 0 {
                let until = Instant::now() + Duration::from_nanos(u64::from(delay));
                while Instant::now() < until {
                    std::hint::spin_loop();
                }
            }
            sent += 1;
            sock.send_to(b, dest).map(|_| ()).map_err(LinkError::Io)
        };
        let n = gvsp::emit_leader(&mut self.packet, block, &info);
        send(&self.stream, &self.packet[..n])?;
        let len = (header.payload_len as usize).min(payload.len());
        let per = gvsp::data_per_packet(size).min(MAX_PACKET_SIZE - gvsp::HEADER_LEN);
        let mut id = 1u32;
        for data in payload[..len].chunks(per) {
            let n = gvsp::emit_payload(&mut self.packet, block, id, data);
            send(&self.stream, &self.packet[..n])?;
            id += 1;
        }
        let n = gvsp::emit_trailer(&mut self.packet, block, id, info.height);
        send(&self.stream, &self.packet[..n])?;
        let mut st = self.shared.lock();
        st.stats.blocks_sent += 1;
        st.stats.packets_sent += sent;
        Ok(())
    }
}

/// `gige`, `gige:IP` or `gige:IP:PORT`.
pub fn parse_target(rest: Option<&str>) -> Result<GigeConfig, String> {
    let mut cfg = GigeConfig::default();
    let Some(rest) = rest.filter(|r| !r.is_empty()) else { return Ok(cfg) };
    let (ip, port) = match rest.split_once(':') {
        Some((ip, port)) => (ip, Some(port)),
        None => (rest, None),
    };
    cfg.ip = ip.parse().map_err(|_| format!("`{ip}` is not an IPv4 address (gige:127.0.0.1)"))?;
    if let Some(p) = port {
        cfg.port = p.parse().map_err(|_| format!("`{p}` is not a UDP port"))?;
    }
    Ok(cfg)
}
