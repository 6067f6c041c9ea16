//! A GigE Vision host, written from the standard's packet layouts
//! ([`crate::protocol::gige`]) rather than from the device's code, for
//! `undique bench-link --gige` and `tests/rig_gige.rs`:
//!
//! - [`GvcpClient`]: the control channel. One command at a time, each
//!   waiting for its acknowledge; register and memory access, the control
//!   privilege, the stream channel's setup, feature registers by name.
//! - [`GvspReceiver`]: the stream channel. Puts GVSP blocks back together
//!   into buffers allocated when the geometry is set (not per block),
//!   counts what went missing, and asks for resends when given the
//!   control channel.
//!
//! It speaks the subset of GigE Vision that the emulator implements
//! (protocols/gige.md): standard 16-bit block ids, one stream channel,
//! image payloads.

use crate::protocol::features::{table, Feature};
use crate::protocol::gige::gvcp::{self, command, Ack, Status};
use crate::protocol::gige::{gvsp, regmap};
use std::io;
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::time::{Duration, Instant};

#[derive(Debug, thiserror::Error)]
pub enum GigeClientError {
    #[error("I/O error: {0}")]
    Io(#[from] io::Error),
    #[error("timed out waiting for {0}")]
    Timeout(&'static str),
    #[error("command 0x{command:04x} refused: status 0x{status:04x} ({})", status_name(*status))]
    Status { command: u16, status: u16 },
    #[error("a malformed acknowledge: {0}")]
    BadAck(#[from] gvcp::GvcpError),
    #[error("an unexpected acknowledge: {0}")]
    UnexpectedAck(String),
    #[error("unknown feature `{0}`")]
    UnknownFeature(String),
    #[error("{feature} has no entry `{entry}`")]
    UnknownEntry { feature: String, entry: String },
    #[error("a bad GVSP packet: {0}")]
    BadPacket(String),
}

impl GigeClientError {
    /// The GVCP status of a command the device refused.
    pub fn status(&self) -> Option<u16> {
        match self {
            GigeClientError::Status { status, .. } => Some(*status),
            _ => None,
        }
    }
}

fn status_name(code: u16) -> String {
    Status::from_code(code).map_or_else(|| "unknown".to_string(), |s| format!("{s:?}"))
}

/// An acknowledge: its status and payload (borrowed from the client).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Acknowledge<'a> {
    pub status: u16,
    pub payload: &'a [u8],
}

/// The host's end of the control channel: one UDP socket, request ids
/// counting up from 1 (0 is not a valid id).
pub struct GvcpClient {
    sock: UdpSocket,
    device: SocketAddr,
    req_id: u16,
    tx: [u8; gvcp::MAX_PACKET],
    rx: [u8; 1500],
}

/// How long a command waits for its acknowledge by default.
pub const ACK_TIMEOUT: Duration = Duration::from_secs(2);

/// The 4-byte big-endian word at `b[i..i + 4]`.
fn be32(b: &[u8], i: usize) -> u32 {
    u32::from_be_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]])
}

impl GvcpClient {
    /// A socket for talking to the device at `device` (GVCP port): on the
    /// loopback address when the device is there, so that the device's
    /// answers never leave the machine.
    pub fn connect(device: SocketAddr) -> Result<GvcpClient, GigeClientError> {
        let local = match device {
            SocketAddr::V4(a) if a.ip().is_loopback() => SocketAddr::from((Ipv4Addr::LOCALHOST, 0)),
            _ => SocketAddr::from((Ipv4Addr::UNSPECIFIED, 0)),
        };
        let sock = UdpSocket::bind(local)?;
        sock.set_read_timeout(Some(ACK_TIMEOUT))?;
        Ok(GvcpClient { sock, device, req_id: 0, tx: [0; gvcp::MAX_PACKET], rx: [0; 1500] })
    }

    pub fn device(&self) -> SocketAddr {
        self.device
    }

    /// How long a command waits for its acknowledge.
    pub fn set_timeout(&mut self, timeout: Duration) -> Result<(), GigeClientError> {
        Ok(self.sock.set_read_timeout(Some(timeout))?)
    }

    /// Sends a command without waiting; returns its request id.
    pub fn send_command(&mut self, flags: u8, cmd: u16, payload: &[u8]) -> Result<u16, GigeClientError> {
        self.req_id = self.req_id.wrapping_add(1).max(1);
        let n = gvcp::emit_command(&mut self.tx, flags, cmd, self.req_id, payload);
        self.sock.send_to(&self.tx[..n], self.device)?;
        Ok(self.req_id)
    }

    /// Sends a command and waits for its acknowledge, whatever its status.
    /// Acknowledges of earlier requests (a heartbeat's) are passed over.
    pub fn command(&mut self, cmd: u16, payload: &[u8]) -> Result<Acknowledge<'_>, GigeClientError> {
        let id = self.send_command(gvcp::FLAG_ACK_REQUIRED, cmd, payload)?;
        let n = loop {
            let n = match self.sock.recv(&mut self.rx) {
                Ok(n) => n,
                Err(e) if matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut) => return Err(GigeClientError::Timeout("a GVCP acknowledge")),
                Err(e) => return Err(e.into()),
            };
            let a = Ack::parse(&self.rx[..n])?;
            if a.ack_id != id {
                continue;
            }
            if a.ack != gvcp::ack_code(cmd) {
                return Err(GigeClientError::UnexpectedAck(format!("code 0x{:04x} answers command 0x{cmd:04x}", a.ack)));
            }
            break n;
        };
        let a = Ack::parse(&self.rx[..n])?;
        Ok(Acknowledge { status: a.status, payload: a.payload })
    }

    /// A command that must succeed: its acknowledge's payload.
    fn command_ok(&mut self, cmd: u16, payload: &[u8]) -> Result<&[u8], GigeClientError> {
        let a = self.command(cmd, payload)?;
        if a.status != Status::Success as u16 {
            return Err(GigeClientError::Status { command: cmd, status: a.status });
        }
        Ok(a.payload)
    }

    pub fn read_reg(&mut self, address: u32) -> Result<u32, GigeClientError> {
        let p = self.command_ok(command::READREG, &address.to_be_bytes())?;
        if p.len() < 4 {
            return Err(GigeClientError::UnexpectedAck(format!("READREG 0x{address:08x} answered with {} bytes", p.len())));
        }
        Ok(be32(p, 0))
    }

    pub fn write_reg(&mut self, address: u32, value: u32) -> Result<(), GigeClientError> {
        let mut p = [0u8; 8];
        p[..4].copy_from_slice(&address.to_be_bytes());
        p[4..].copy_from_slice(&value.to_be_bytes());
        self.command_ok(command::WRITEREG, &p).map(|_| ())
    }

    /// Reads `out.len()` bytes (a multiple of 4, at most 536) of device memory.
    pub fn read_mem(&mut self, address: u32, out: &mut [u8]) -> Result<(), GigeClientError> {
        let mut p = [0u8; 8];
        p[..4].copy_from_slice(&address.to_be_bytes());
        p[4..].copy_from_slice(&(out.len() as u32).to_be_bytes());
        let ack = self.command_ok(command::READMEM, &p)?;
        if ack.len() != 4 + out.len() || be32(ack, 0) != address {
            return Err(GigeClientError::UnexpectedAck(format!("READMEM of {} bytes at 0x{address:08x} answered with {} bytes", out.len(), ack.len())));
        }
        out.copy_from_slice(&ack[4..]);
        Ok(())
    }

    /// Writes `data` (a multiple of 4, at most 536 bytes) to device memory.
    pub fn write_mem(&mut self, address: u32, data: &[u8]) -> Result<(), GigeClientError> {
        let mut p = [0u8; 4 + gvcp::MAX_MEM];
        let data = &data[..data.len().min(gvcp::MAX_MEM)];
        p[..4].copy_from_slice(&address.to_be_bytes());
        p[4..4 + data.len()].copy_from_slice(data);
        self.command_ok(command::WRITEMEM, &p[..4 + data.len()]).map(|_| ())
    }

    /// Takes the control privilege (CCP = control).
    pub fn take_control(&mut self) -> Result<(), GigeClientError> {
        self.write_reg(regmap::CCP, 2)
    }

    /// Gives the control privilege back (CCP = 0).
    pub fn release_control(&mut self) -> Result<(), GigeClientError> {
        self.write_reg(regmap::CCP, 0)
    }

    /// What a host sends to keep its privilege while it only streams: a
    /// read of CCP, not waited for (its acknowledge is passed over later).
    pub fn heartbeat(&mut self) -> Result<(), GigeClientError> {
        self.send_command(gvcp::FLAG_ACK_REQUIRED, command::READREG, &regmap::CCP.to_be_bytes()).map(|_| ())
    }

    /// Asks for packets `first..=last` of `block` again (no acknowledge).
    pub fn packet_resend(&mut self, block: u16, first: u32, last: u32) -> Result<(), GigeClientError> {
        let mut p = [0u8; 12];
        p[2..4].copy_from_slice(&block.to_be_bytes());
        p[4..8].copy_from_slice(&first.to_be_bytes());
        p[8..12].copy_from_slice(&last.to_be_bytes());
        self.send_command(0, command::PACKETRESEND, &p).map(|_| ())
    }

    /// Points stream channel 0 at `destination` with packets of
    /// `packet_size` bytes (needs the privilege); returns the packet size
    /// the device took (it clamps to what it supports).
    pub fn open_stream_channel(&mut self, destination: SocketAddrV4, packet_size: u32) -> Result<u32, GigeClientError> {
        self.write_reg(regmap::SCDA0, u32::from(*destination.ip()))?;
        self.write_reg(regmap::SCP0, u32::from(destination.port()))?;
        self.write_reg(regmap::SCPS0, packet_size)?;
        Ok(self.read_reg(regmap::SCPS0)? & 0xFFFF)
    }

    /// The register of a feature of the table, and the feature.
    pub fn feature(name: &str) -> Result<(u32, &'static Feature), GigeClientError> {
        let f = table().by_name(name).ok_or_else(|| GigeClientError::UnknownFeature(name.to_string()))?;
        Ok((regmap::feature_address(f.id), f))
    }

    /// An Integer feature (8-byte register).
    pub fn get_i64(&mut self, name: &str) -> Result<i64, GigeClientError> {
        let (a, _) = Self::feature(name)?;
        let mut b = [0u8; 8];
        self.read_mem(a, &mut b)?;
        Ok(i64::from_be_bytes(b))
    }

    /// A Float feature (8-byte register).
    pub fn get_f64(&mut self, name: &str) -> Result<f64, GigeClientError> {
        let (a, _) = Self::feature(name)?;
        let mut b = [0u8; 8];
        self.read_mem(a, &mut b)?;
        Ok(f64::from_be_bytes(b))
    }

    /// A 4-byte feature register (Boolean, Enumeration) as it is.
    pub fn get_u32(&mut self, name: &str) -> Result<u32, GigeClientError> {
        let (a, _) = Self::feature(name)?;
        self.read_reg(a)
    }

    pub fn set_i64(&mut self, name: &str, value: i64) -> Result<(), GigeClientError> {
        let (a, _) = Self::feature(name)?;
        self.write_mem(a, &value.to_be_bytes())
    }

    pub fn set_f64(&mut self, name: &str, value: f64) -> Result<(), GigeClientError> {
        let (a, _) = Self::feature(name)?;
        self.write_mem(a, &value.to_be_bytes())
    }

    /// An Enumeration feature by its entry's name.
    pub fn set_enum(&mut self, name: &str, entry: &str) -> Result<(), GigeClientError> {
        let (a, f) = Self::feature(name)?;
        let code = f
            .entries
            .iter()
            .find(|e| e.name == entry)
            .ok_or_else(|| GigeClientError::UnknownEntry { feature: f.name.clone(), entry: entry.to_string() })?
            .value;
        self.write_reg(a, code)
    }

    /// Executes a Command feature (writes 1 to its register).
    pub fn execute(&mut self, name: &str) -> Result<(), GigeClientError> {
        let (a, _) = Self::feature(name)?;
        self.write_reg(a, 1)
    }
}

/// What came of one block.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BlockReport {
    pub block: u16,
    /// What the leader announced (`None`: the leader never came).
    pub info: Option<gvsp::ImageInfo>,
    /// Payload packets of a block of the expected size.
    pub payload_packets: u32,
    /// Payload packets that came with the first sending.
    pub first_time: u32,
    /// Packets that came after a PACKETRESEND.
    pub resent: u32,
    /// Packets that came after one with a higher id.
    pub out_of_order: u32,
    /// Packets (leader, payload, trailer) still missing when the block ended.
    pub missing: u32,
    /// When the trailer came.
    pub trailer_at: Option<Instant>,
}

impl BlockReport {
    pub fn complete(&self) -> bool {
        self.missing == 0
    }

    /// Packets of the block: leader, payload, trailer.
    pub fn packets(&self) -> u32 {
        self.payload_packets + 2
    }
}

/// What a [`GvspReceiver`] counted since it was made.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ReceiverStats {
    /// Datagrams read from the socket.
    pub packets: u64,
    /// Blocks begun (their leader came).
    pub blocks: u64,
    pub blocks_complete: u64,
    pub blocks_incomplete: u64,
    /// Packets of begun blocks still missing when the block ended.
    pub packets_missing: u64,
    pub packets_resent: u64,
    /// Packets of no block being put together: before a leader, a block
    /// other than the one waiting for resends, a second copy.
    pub packets_stray: u64,
    /// Datagrams too short for a GVSP header.
    pub packets_malformed: u64,
    /// Block ids skipped between one begun block and the next: blocks of
    /// which not even the leader came (or that the device never sent).
    pub block_id_gaps: u64,
}

impl ReceiverStats {
    /// What was counted since `earlier` (a copy taken before).
    pub fn since(&self, earlier: &ReceiverStats) -> ReceiverStats {
        ReceiverStats {
            packets: self.packets - earlier.packets,
            blocks: self.blocks - earlier.blocks,
            blocks_complete: self.blocks_complete - earlier.blocks_complete,
            blocks_incomplete: self.blocks_incomplete - earlier.blocks_incomplete,
            packets_missing: self.packets_missing - earlier.packets_missing,
            packets_resent: self.packets_resent - earlier.packets_resent,
            packets_stray: self.packets_stray - earlier.packets_stray,
            packets_malformed: self.packets_malformed - earlier.packets_malformed,
            block_id_gaps: self.block_id_gaps - earlier.block_id_gaps,
        }
    }
}

/// Bytes of the receive buffer: the largest GVSP packet (9000 bytes of IP
/// packet, less IP and UDP) fits.
const RECV_BUF: usize = 9216;

/// The host's end of the stream channel: a UDP socket with a large kernel
/// receive buffer, and one block's buffers, reused for every block.
pub struct GvspReceiver {
    sock: UdpSocket,
    rcvbuf_bytes: usize,
    asm: Assembly,
    packet: Vec<u8>,
    /// A packet of the next block, which ended the block before (its
    /// trailer lost); the next [`receive_block`](Self::receive_block) begins with it.
    held: Vec<u8>,
    held_len: Option<usize>,
    last_block: Option<u16>,
    stats: ReceiverStats,
    /// How long to wait for the packets a PACKETRESEND asked for.
    pub resend_timeout: Duration,
}

/// One block being put together: its geometry and buffers.
struct Assembly {
    payload_len: usize,
    data_per_packet: usize,
    payload_packets: u32,
    image: Vec<u8>,
    /// Which packet ids (0 leader ..= n + 1 trailer) of the block came.
    got: Vec<bool>,
}

/// How long a receive waits for the next packet by default.
pub const PACKET_TIMEOUT: Duration = Duration::from_secs(3);

impl GvspReceiver {
    /// A stream socket on `ip` (a free port) whose kernel receive buffer is
    /// `rcvbuf_bytes` if the system allows (SO_RCVBUFFORCE where the process
    /// may, otherwise SO_RCVBUF up to `net.core.rmem_max`).
    pub fn bind(ip: Ipv4Addr, rcvbuf_bytes: usize) -> Result<GvspReceiver, GigeClientError> {
        let sock = UdpSocket::bind((ip, 0))?;
        sock.set_read_timeout(Some(PACKET_TIMEOUT))?;
        let rcvbuf_bytes = set_receive_buffer(&sock, rcvbuf_bytes)?;
        let mut r = GvspReceiver {
            sock,
            rcvbuf_bytes,
            asm: Assembly { payload_len: 0, data_per_packet: 1, payload_packets: 0, image: Vec::new(), got: Vec::new() },
            packet: vec![0; RECV_BUF],
            held: vec![0; RECV_BUF],
            held_len: None,
            last_block: None,
            stats: ReceiverStats::default(),
            resend_timeout: Duration::from_secs(2),
        };
        r.expect(0, 1500);
        Ok(r)
    }

    /// Where the device is to send (SCDA0, SCP0).
    pub fn local_addr(&self) -> Result<SocketAddrV4, GigeClientError> {
        match self.sock.local_addr()? {
            SocketAddr::V4(a) => Ok(a),
            SocketAddr::V6(a) => Err(GigeClientError::Io(io::Error::other(format!("the stream socket is on IPv6 ({a})")))),
        }
    }

    /// The kernel's receive buffer as it reports it (Linux counts its
    /// bookkeeping in, reporting twice what was asked).
    pub fn rcvbuf_bytes(&self) -> usize {
        self.rcvbuf_bytes
    }

    pub fn set_timeout(&mut self, timeout: Duration) -> Result<(), GigeClientError> {
        Ok(self.sock.set_read_timeout(Some(timeout))?)
    }

    /// Blocks of `payload_len` bytes in packets of `packet_size`
    /// (GevSCPSPacketSize) from now on; the buffers grow here, if at all.
    pub fn expect(&mut self, payload_len: usize, packet_size: usize) {
        let a = &mut self.asm;
        a.payload_len = payload_len;
        a.data_per_packet = gvsp::data_per_packet(packet_size);
        a.payload_packets = payload_len.div_ceil(a.data_per_packet) as u32;
        a.image.resize(payload_len, 0);
        a.got.resize(a.payload_packets as usize + 2, false);
    }

    /// Payload packets of a block.
    pub fn payload_packets(&self) -> u32 {
        self.asm.payload_packets
    }

    /// The pixels of the last block received.
    pub fn image(&self) -> &[u8] {
        &self.asm.image
    }

    pub fn stats(&self) -> ReceiverStats {
        self.stats
    }

    /// Discards what the socket holds (the tail of a stream stopped) and
    /// forgets the last block id, so that the next block counts no gap;
    /// returns the packets discarded.
    pub fn drain(&mut self) -> Result<u64, GigeClientError> {
        self.sock.set_nonblocking(true)?;
        let mut n = u64::from(self.held_len.take().is_some());
        while self.sock.recv(&mut self.packet).is_ok() {
            n += 1;
        }
        self.sock.set_nonblocking(false)?;
        self.last_block = None;
        Ok(n)
    }

    /// The next datagram: the held one, or one from the socket.
    fn next_packet(&mut self) -> io::Result<usize> {
        if let Some(n) = self.held_len.take() {
            std::mem::swap(&mut self.packet, &mut self.held);
            return Ok(n);
        }
        let n = self.sock.recv(&mut self.packet)?;
        self.stats.packets += 1;
        Ok(n)
    }

    /// Receives one block as a GigE Vision host does: it begins with a
    /// leader, packets are placed by id whatever their order, and it ends
    /// with its trailer, with a packet of another block (the trailer lost)
    /// or when no packet comes within the socket's timeout. Then, given the
    /// control channel, it asks for what is missing (PACKETRESEND) and waits
    /// up to [`resend_timeout`](Self::resend_timeout) for it; packets of
    /// other blocks that come meanwhile are dropped (counted as stray).
    ///
    /// Err: no leader came within the timeout, the socket failed, or a
    /// packet broke the format (a payload packet of the wrong size, an id
    /// past the trailer, a leader announcing another payload size).
    pub fn receive_block(&mut self, resend: Option<&mut GvcpClient>) -> Result<BlockReport, GigeClientError> {
        let n = self.asm.payload_packets;
        self.asm.got.fill(false);
        let mut r = BlockReport { block: 0, info: None, payload_packets: n, first_time: 0, resent: 0, out_of_order: 0, missing: 0, trailer_at: None };
        let mut begun = false;
        let mut last_id = 0u32;
        loop {
            let len = match self.next_packet() {
                Ok(len) => len,
                Err(e) if is_timeout(&e) && begun => break,
                Err(e) if is_timeout(&e) => return Err(GigeClientError::Timeout("a GVSP leader")),
                Err(e) => return Err(e.into()),
            };
            let Some(q) = gvsp::Packet::parse(&self.packet[..len]) else {
                self.stats.packets_malformed += 1;
                continue;
            };
            if !begun {
                if q.format != gvsp::format::LEADER {
                    self.stats.packets_stray += 1;
                    continue;
                }
                begun = true;
                r.block = q.block;
                count_gap(&mut self.last_block, &mut self.stats, q.block);
            } else if q.block != r.block {
                std::mem::swap(&mut self.packet, &mut self.held);
                self.held_len = Some(len);
                break;
            }
            let (id, trailer) = (q.packet_id, q.format == gvsp::format::TRAILER);
            if !self.asm.place(&q, &mut r, false, &mut self.stats)? {
                continue;
            }
            if id < last_id {
                r.out_of_order += 1;
            }
            last_id = id;
            if trailer {
                r.trailer_at = Some(Instant::now());
                break;
            }
        }
        if let (true, Some(host)) = (self.asm.missing() > 0, resend) {
            self.resend(host, &mut r)?;
        }
        r.missing = self.asm.missing();
        let s = &mut self.stats;
        s.blocks += 1;
        s.packets_missing += u64::from(r.missing);
        s.packets_resent += u64::from(r.resent);
        if r.complete() {
            s.blocks_complete += 1;
        } else {
            s.blocks_incomplete += 1;
        }
        Ok(r)
    }

    /// Asks for the block's missing packets, a PACKETRESEND per run of
    /// consecutive ids, and takes what comes back.
    fn resend(&mut self, host: &mut GvcpClient, r: &mut BlockReport) -> Result<(), GigeClientError> {
        let mut id = 0usize;
        while id < self.asm.got.len() {
            if self.asm.got[id] {
                id += 1;
                continue;
            }
            let first = id;
            while id < self.asm.got.len() && !self.asm.got[id] {
                id += 1;
            }
            host.packet_resend(r.block, first as u32, id as u32 - 1)?;
        }
        let deadline = Instant::now() + self.resend_timeout;
        while self.asm.missing() > 0 && Instant::now() < deadline {
            let len = match self.next_packet() {
                Ok(len) => len,
                Err(e) if is_timeout(&e) => break,
                Err(e) => return Err(e.into()),
            };
            let Some(q) = gvsp::Packet::parse(&self.packet[..len]) else {
                self.stats.packets_malformed += 1;
                continue;
            };
            if q.block != r.block {
                self.stats.packets_stray += 1;
                continue;
            }
            if self.asm.place(&q, r, true, &mut self.stats)? {
                r.resent += 1;
            }
        }
        Ok(())
    }
}

impl Assembly {
    /// Packets of the block not yet come.
    fn missing(&self) -> u32 {
        self.got.iter().filter(|g| !**g).count() as u32
    }

    /// Puts a packet of the block in its place (`resent`: one asked for
    /// again); false: a second copy.
    fn place(&mut self, q: &gvsp::Packet<'_>, r: &mut BlockReport, resent: bool, stats: &mut ReceiverStats) -> Result<bool, GigeClientError> {
        let n = self.payload_packets;
        let id = q.packet_id;
        let bad = |why: String| Err(GigeClientError::BadPacket(format!("block {}, packet {id}: {why}", q.block)));
        if id > n + 1 {
            return bad(format!("past the trailer (id {})", n + 1));
        }
        if self.got[id as usize] {
            stats.packets_stray += 1;
            return Ok(false);
        }
        match q.format {
            gvsp::format::LEADER if id == 0 => {
                let Some(info) = q.leader() else { return bad("a leader too short for an image".into()) };
                let bits = (info.pixel_format >> 16) & 0xFF;
                let announced = info.width as usize * info.height as usize * bits as usize / 8;
                if announced != self.payload_len {
                    return bad(format!("the leader announces {}x{} of {bits} bits, {announced} B; expected {} B", info.width, info.height, self.payload_len));
                }
                r.info = Some(info);
            }
            gvsp::format::PAYLOAD if (1..=n).contains(&id) => {
                let start = (id as usize - 1) * self.data_per_packet;
                let want = self.data_per_packet.min(self.payload_len - start);
                if q.body.len() != want {
                    return bad(format!("{} bytes of pixels, not {want} (packet size − 36 but the last)", q.body.len()));
                }
                self.image[start..start + want].copy_from_slice(q.body);
                if !resent {
                    r.first_time += 1;
                }
            }
            gvsp::format::TRAILER if id == n + 1 => {}
            f => return bad(format!("format {f} where packet {id} of {n} payload packets belongs")),
        }
        self.got[id as usize] = true;
        Ok(true)
    }
}

/// Counts the block ids skipped before `block`; ids run 1..=65535 and
/// wrap to 1.
fn count_gap(last_block: &mut Option<u16>, stats: &mut ReceiverStats, block: u16) {
    if let Some(prev) = *last_block {
        let expected = u32::from(prev) % 65_535; // the next id, less 1
        stats.block_id_gaps += u64::from((u32::from(block) + 65_535 - 1 - expected) % 65_535);
    }
    *last_block = Some(block);
}

fn is_timeout(e: &io::Error) -> bool {
    matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut)
}

/// Sets the socket's kernel receive buffer; returns the size the kernel reports.
fn set_receive_buffer(sock: &UdpSocket, bytes: usize) -> Result<usize, GigeClientError> {
    use nix::sys::socket::{getsockopt, setsockopt, sockopt};
    // Past net.core.rmem_max only with CAP_NET_ADMIN.
    #[cfg(any(target_os = "linux", target_os = "android"))]
    let forced = setsockopt(sock, sockopt::RcvBufForce, &bytes).is_ok();
    #[cfg(not(any(target_os = "linux", target_os = "android")))]
    let forced = false;
    if !forced {
        setsockopt(sock, sockopt::RcvBuf, &bytes).map_err(io::Error::from)?;
    }
    Ok(getsockopt(sock, sockopt::RcvBuf).map_err(io::Error::from)?)
}
