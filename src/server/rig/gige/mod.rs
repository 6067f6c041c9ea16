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

mod blocks;
mod reader;
mod registers;
mod tx;

pub use blocks::GvspFaults;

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
    /// Injected GVSP packet faults (tests of a host's resend).
    pub faults: GvspFaults,
}

impl Default for GigeConfig {
    fn default() -> Self {
        GigeConfig { ip: Ipv4Addr::LOCALHOST, port: gvcp::GVCP_PORT, faults: GvspFaults::default() }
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
pub(super) struct Pending {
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
pub(super) struct State {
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
    pub packets_dropped_by_fault: u64,
    pub resend_requests: u64,
    pub packets_resent: u64,
    /// Resends asked for a block no longer kept.
    pub resend_unavailable: u64,
}

pub(super) struct Shared {
    state: Mutex<State>,
    gvcp: UdpSocket,
    identity: GigeIdentity,
    xml: &'static [u8],
    /// The bootstrap's first URL (where the XML lies), made once.
    xml_url: String,
    mac: [u8; 6],
    ip: Ipv4Addr,
    stream_source_port: u16,
    stream: UdpSocket,
    blocks: Mutex<blocks::BlockRing>,
    faults: GvspFaults,
    /// Of the interface that has `ip` (255.0.0.0 for loopback).
    netmask: Ipv4Addr,
}

impl Shared {
    /// Whether `host` is on this device's network: a broadcast discovery
    /// from elsewhere (another interface of the same machine) gets no
    /// answer, or the host would stream through that interface.
    fn on_our_network(&self, host: SocketAddr) -> bool {
        let SocketAddr::V4(h) = host else { return false };
        let m = u32::from(self.netmask);
        u32::from(*h.ip()) & m == u32::from(self.ip) & m
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The stream channel's destination, packet size and delay, once the
    /// host has set it up.
    fn destination(&self) -> Option<(SocketAddrV4, usize, u32)> {
        let st = self.lock();
        if st.stream_port == 0 || st.stream_ip.is_unspecified() {
            return None;
        }
        Some((SocketAddrV4::new(st.stream_ip, st.stream_port), st.packet_size as usize, st.packet_delay_ticks))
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
    let netmask = netmask_of(ip);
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
        xml_url: regmap::xml_url(xml.len()),
        // Locally administered, from the address: stable across runs.
        mac: [0x02, 0x55, o[0], o[1], o[2], o[3]],
        ip,
        stream_source_port,
        stream,
        blocks: Mutex::new(blocks::BlockRing::new()),
        faults: cfg.faults,
        netmask,
    });
    // Hosts discover by broadcasting to 255.255.255.255:3956 (Aravis does,
    // from every interface). Answers go out from the GVCP socket, whose
    // address a host elsewhere cannot be answered from when it is a
    // loopback one. Without the broadcast socket (the port's broadcast
    // address taken without SO_REUSEADDR) unicast discovery still works.
    let broadcast = bind_broadcast(cfg.port).ok();
    let reader_shared = shared.clone();
    let handle = std::thread::Builder::new()
        .name(format!("undique-gige-{}", ctx.port))
        .spawn(move || reader::read_loop(gvcp, broadcast, reader_shared, ctx))
        .map_err(LinkError::Io)?;
    let tx = tx::GigeTx::new(shared);
    Ok((Box::new(tx), handle))
}

/// The netmask of the interface that has `ip`.
fn netmask_of(ip: Ipv4Addr) -> Ipv4Addr {
    if ip.is_loopback() {
        return Ipv4Addr::new(255, 0, 0, 0);
    }
    let found = nix::ifaddrs::getifaddrs().ok().and_then(|mut addrs| {
        addrs.find_map(|a| {
            let addr = a.address?.as_sockaddr_in()?.ip();
            (addr == ip).then(|| a.netmask.and_then(|m| m.as_sockaddr_in().map(|m| m.ip())))?
        })
    });
    found.unwrap_or(Ipv4Addr::new(255, 255, 255, 0))
}

/// A non-blocking socket on 255.255.255.255:`port`, shared with other
/// devices on this machine (SO_REUSEADDR).
fn bind_broadcast(port: u16) -> std::io::Result<UdpSocket> {
    use nix::sys::socket::{bind, setsockopt, socket, sockopt, AddressFamily, SockFlag, SockType, SockaddrIn};
    use std::os::fd::AsRawFd;
    let fd = socket(AddressFamily::Inet, SockType::Datagram, SockFlag::SOCK_CLOEXEC | SockFlag::SOCK_NONBLOCK, None)?;
    setsockopt(&fd, sockopt::ReuseAddr, &true)?;
    bind(fd.as_raw_fd(), &SockaddrIn::new(255, 255, 255, 255, port))?;
    Ok(UdpSocket::from(fd))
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
