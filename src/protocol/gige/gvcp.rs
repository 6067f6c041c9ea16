//! GVCP, the GigE Vision control protocol (UDP port 3956): the command
//! and acknowledge headers and the commands a device answers, as
//! zero-copy views and emitters in the style of the UGCP codec. All
//! fields are big-endian.
//!
//! Command header (8 bytes): key 0x42, flags (bit 0: acknowledge
//! required; bit 4 of DISCOVERY: the ack may be broadcast), command,
//! payload length, request id. Acknowledge header (8 bytes): status,
//! acknowledge code, payload length, the request id answered.

/// Port of the control channel.
pub const GVCP_PORT: u16 = 3956;
/// First byte of every command.
pub const KEY: u8 = 0x42;
pub const HEADER_LEN: usize = 8;
/// Flag bit: the host wants an acknowledge.
pub const FLAG_ACK_REQUIRED: u8 = 0x01;
/// Most bytes READMEM/WRITEMEM move at once (the standard's limit).
pub const MAX_MEM: usize = 536;
/// Most registers one READREG/WRITEREG carries (540 bytes of payload).
pub const MAX_REGS: usize = 135;
/// Largest GVCP datagram a device must take.
pub const MAX_PACKET: usize = HEADER_LEN + 540;

pub mod command {
    pub const DISCOVERY: u16 = 0x0002;
    pub const DISCOVERY_ACK: u16 = 0x0003;
    pub const FORCEIP: u16 = 0x0004;
    pub const PACKETRESEND: u16 = 0x0040;
    pub const READREG: u16 = 0x0080;
    pub const READREG_ACK: u16 = 0x0081;
    pub const WRITEREG: u16 = 0x0082;
    pub const WRITEREG_ACK: u16 = 0x0083;
    pub const READMEM: u16 = 0x0084;
    pub const READMEM_ACK: u16 = 0x0085;
    pub const WRITEMEM: u16 = 0x0086;
    pub const WRITEMEM_ACK: u16 = 0x0087;
    pub const PENDING_ACK: u16 = 0x0089;
}

/// Status codes of an acknowledge.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u16)]
pub enum Status {
    Success = 0x0000,
    NotImplemented = 0x8001,
    InvalidParameter = 0x8002,
    InvalidAddress = 0x8003,
    WriteProtect = 0x8004,
    BadAlignment = 0x8005,
    AccessDenied = 0x8006,
    Busy = 0x8007,
    InvalidHeader = 0x800E,
    Error = 0x8FFF,
}

impl Status {
    /// The status of an acknowledge's code, if this module names it.
    pub fn from_code(code: u16) -> Option<Status> {
        use Status::*;
        [Success, NotImplemented, InvalidParameter, InvalidAddress, WriteProtect, BadAlignment, AccessDenied, Busy, InvalidHeader, Error]
            .into_iter()
            .find(|s| *s as u16 == code)
    }
}

/// Why a datagram is not a GVCP command.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum GvcpError {
    #[error("{0} bytes: shorter than a GVCP header")]
    Short(usize),
    #[error("key 0x{0:02x}, not 0x42")]
    BadKey(u8),
    #[error("payload length {declared} but {actual} bytes follow the header")]
    BadLength { declared: usize, actual: usize },
    #[error("command 0x{command:04x}: {why}")]
    BadPayload { command: u16, why: &'static str },
}

/// A received command (zero-copy over the datagram).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Command<'a> {
    pub flags: u8,
    pub command: u16,
    pub req_id: u16,
    pub payload: &'a [u8],
}

fn be16(b: &[u8]) -> u16 {
    u16::from_be_bytes([b[0], b[1]])
}

fn be32(b: &[u8]) -> u32 {
    u32::from_be_bytes([b[0], b[1], b[2], b[3]])
}

impl<'a> Command<'a> {
    /// Checks the header and the declared length; any byte sequence is safe.
    pub fn parse(d: &'a [u8]) -> Result<Command<'a>, GvcpError> {
        if d.len() < HEADER_LEN {
            return Err(GvcpError::Short(d.len()));
        }
        if d[0] != KEY {
            return Err(GvcpError::BadKey(d[0]));
        }
        let declared = usize::from(be16(&d[4..6]));
        let actual = d.len() - HEADER_LEN;
        // Trailing bytes past the declared length are tolerated (some
        // hosts pad to 4); missing ones are not.
        if declared > actual {
            return Err(GvcpError::BadLength { declared, actual });
        }
        Ok(Command { flags: d[1], command: be16(&d[2..4]), req_id: be16(&d[6..8]), payload: &d[HEADER_LEN..HEADER_LEN + declared] })
    }

    pub fn ack_required(&self) -> bool {
        self.flags & FLAG_ACK_REQUIRED != 0
    }

    /// What the command asks, its payload checked.
    pub fn request(&self) -> Result<Request<'a>, GvcpError> {
        let bad = |why| GvcpError::BadPayload { command: self.command, why };
        let p = self.payload;
        Ok(match self.command {
            command::DISCOVERY => Request::Discovery,
            command::READREG => {
                if p.is_empty() || !p.len().is_multiple_of(4) || p.len() / 4 > MAX_REGS {
                    return Err(bad("READREG takes 1 to 135 addresses of 4 bytes"));
                }
                Request::ReadReg { addresses: p }
            }
            command::WRITEREG => {
                if p.is_empty() || !p.len().is_multiple_of(8) || p.len() / 8 > MAX_REGS {
                    return Err(bad("WRITEREG takes 1 to 135 address and value pairs of 8 bytes"));
                }
                Request::WriteReg { pairs: p }
            }
            command::READMEM => {
                if p.len() < 8 {
                    return Err(bad("READMEM takes an address and a count"));
                }
                let count = usize::from(be16(&p[6..8]));
                Request::ReadMem { address: be32(&p[0..4]), count }
            }
            command::WRITEMEM => {
                if p.len() < 8 {
                    return Err(bad("WRITEMEM takes an address and at least 4 bytes"));
                }
                Request::WriteMem { address: be32(&p[0..4]), data: &p[4..] }
            }
            command::PACKETRESEND => {
                if p.len() < 12 {
                    return Err(bad("PACKETRESEND takes a stream channel, a block id and a packet range"));
                }
                Request::PacketResend { block: be16(&p[2..4]), first: be32(&p[4..8]) & 0x00FF_FFFF, last: be32(&p[8..12]) & 0x00FF_FFFF }
            }
            other => Request::Other(other),
        })
    }
}

/// The commands a device answers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Request<'a> {
    Discovery,
    /// `n × 4` bytes of addresses.
    ReadReg { addresses: &'a [u8] },
    /// `n × 8` bytes of (address, value).
    WriteReg { pairs: &'a [u8] },
    ReadMem { address: u32, count: usize },
    WriteMem { address: u32, data: &'a [u8] },
    /// Send packets `first..=last` of a block again (no acknowledge).
    PacketResend { block: u16, first: u32, last: u32 },
    /// A command this device does not implement (answered NotImplemented).
    Other(u16),
}

impl Request<'_> {
    /// The i-th address of a READREG.
    pub fn read_address(addresses: &[u8], i: usize) -> u32 {
        be32(&addresses[4 * i..4 * i + 4])
    }

    /// The i-th (address, value) of a WRITEREG.
    pub fn write_pair(pairs: &[u8], i: usize) -> (u32, u32) {
        (be32(&pairs[8 * i..8 * i + 4]), be32(&pairs[8 * i + 4..8 * i + 8]))
    }
}

/// The acknowledge code that answers `command`.
pub fn ack_code(command: u16) -> u16 {
    command | 1
}

/// Writes an acknowledge header into `buf[..8]` for `payload_len` bytes
/// that the caller puts at `buf[8..]`; returns the datagram's length.
pub fn emit_ack(buf: &mut [u8], status: Status, ack: u16, ack_id: u16, payload_len: usize) -> usize {
    buf[0..2].copy_from_slice(&(status as u16).to_be_bytes());
    buf[2..4].copy_from_slice(&ack.to_be_bytes());
    buf[4..6].copy_from_slice(&(payload_len as u16).to_be_bytes());
    buf[6..8].copy_from_slice(&ack_id.to_be_bytes());
    HEADER_LEN + payload_len
}

/// Writes a command header (the host side: tests and tools).
pub fn emit_command(buf: &mut [u8], flags: u8, command: u16, req_id: u16, payload: &[u8]) -> usize {
    buf[0] = KEY;
    buf[1] = flags;
    buf[2..4].copy_from_slice(&command.to_be_bytes());
    buf[4..6].copy_from_slice(&(payload.len() as u16).to_be_bytes());
    buf[6..8].copy_from_slice(&req_id.to_be_bytes());
    buf[HEADER_LEN..HEADER_LEN + payload.len()].copy_from_slice(payload);
    HEADER_LEN + payload.len()
}

/// A parsed acknowledge (host side).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Ack<'a> {
    pub status: u16,
    pub ack: u16,
    pub ack_id: u16,
    pub payload: &'a [u8],
}

impl<'a> Ack<'a> {
    pub fn parse(d: &'a [u8]) -> Result<Ack<'a>, GvcpError> {
        if d.len() < HEADER_LEN {
            return Err(GvcpError::Short(d.len()));
        }
        let declared = usize::from(be16(&d[4..6]));
        if declared > d.len() - HEADER_LEN {
            return Err(GvcpError::BadLength { declared, actual: d.len() - HEADER_LEN });
        }
        Ok(Ack { status: be16(&d[0..2]), ack: be16(&d[2..4]), ack_id: be16(&d[6..8]), payload: &d[HEADER_LEN..HEADER_LEN + declared] })
    }
}

/// Bytes of a DISCOVERY_ACK payload: the bootstrap block 0x0000..0x00F8.
pub const DISCOVERY_ACK_LEN: usize = 0xF8;

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn commands_round_trip_and_bad_ones_are_named() {
        let mut b = [0u8; 64];
        let n = emit_command(&mut b, FLAG_ACK_REQUIRED, command::READREG, 7, &[0, 0, 0x0A, 0]);
        let c = Command::parse(&b[..n]).unwrap();
        assert!(c.ack_required());
        assert_eq!(c.req_id, 7);
        let Request::ReadReg { addresses } = c.request().unwrap() else { panic!() };
        assert_eq!(Request::read_address(addresses, 0), 0x0A00);
        assert_eq!(Command::parse(&b[..5]), Err(GvcpError::Short(5)));
        b[0] = 0x43;
        assert_eq!(Command::parse(&b[..n]), Err(GvcpError::BadKey(0x43)));
        b[0] = KEY;
        assert_eq!(Command::parse(&b[..n - 1]), Err(GvcpError::BadLength { declared: 4, actual: 3 }));
        let n = emit_command(&mut b, 1, command::READREG, 8, &[0, 0, 1]);
        assert!(matches!(Command::parse(&b[..n]).unwrap().request(), Err(GvcpError::BadPayload { .. })));
        let n = emit_command(&mut b, 1, 0x1234, 9, &[]);
        assert_eq!(Command::parse(&b[..n]).unwrap().request(), Ok(Request::Other(0x1234)));
        let n = emit_ack(&mut b, Status::AccessDenied, ack_code(command::WRITEREG), 9, 4);
        let a = Ack::parse(&b[..n]).unwrap();
        assert_eq!((a.status, a.ack, a.ack_id, a.payload.len()), (0x8006, 0x0083, 9, 4));
    }

    proptest! {
        #[test]
        fn any_bytes_parse_without_panic(d in proptest::collection::vec(any::<u8>(), 0..600)) {
            if let Ok(c) = Command::parse(&d) {
                if let Ok(r) = c.request() {
                    match r {
                        Request::ReadReg { addresses } => for i in 0..addresses.len() / 4 { let _ = Request::read_address(addresses, i); },
                        Request::WriteReg { pairs } => for i in 0..pairs.len() / 8 { let _ = Request::write_pair(pairs, i); },
                        _ => {}
                    }
                }
            }
            let _ = Ack::parse(&d);
        }
    }
}
