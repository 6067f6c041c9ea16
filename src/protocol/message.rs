//! Messages of the protocol: their type codes, payload layouts and the
//! [`Message`] representation with `parse` / `emit` (smoltcp's `Repr`
//! pattern). Parsing borrows strings and chunk data from the frame, and
//! emitting writes into a caller buffer: neither allocates.
//!
//! All integers are little-endian. A string is a u8 length followed by that
//! many UTF-8 bytes. A feature value is a u8 tag followed by its data
//! (see [`Value`]). Layouts are specified in `protocols/ugcp.md`.

use super::describe::{self, Entries, FeatureInfoRepr, InfoRange};
use crate::sensor::GateSpec;
use std::fmt;

/// Most pixel bytes in one FrameChunk message.
pub const MAX_CHUNK_DATA: usize = 4096;
/// Most bytes of a string on the wire.
pub const MAX_STRING: usize = 255;

/// Message type codes (byte 1 of a frame).
pub mod msg_type {
    pub const IDENTIFY: u8 = 0x01;
    pub const READ_FEATURE: u8 = 0x02;
    pub const WRITE_FEATURE: u8 = 0x03;
    pub const EXECUTE: u8 = 0x04;
    pub const TRIGGER: u8 = 0x05;
    pub const PING: u8 = 0x06;
    pub const DESCRIBE_FEATURE: u8 = 0x07;
    pub const IDENTIFY_REPLY: u8 = 0x81;
    pub const FEATURE_VALUE: u8 = 0x82;
    pub const WRITE_ACK: u8 = 0x83;
    pub const EXECUTE_ACK: u8 = 0x84;
    pub const PONG: u8 = 0x86;
    pub const FEATURE_INFO: u8 = 0x87;
    pub const FRAME_HEADER: u8 = 0x90;
    pub const FRAME_CHUNK: u8 = 0x91;
    pub const EVENT: u8 = 0xA0;
    pub const ERROR: u8 = 0xFF;
}

/// Value tags.
mod tag {
    pub const INTEGER: u8 = 1;
    pub const FLOAT: u8 = 2;
    pub const BOOLEAN: u8 = 3;
    pub const ENUMERATION: u8 = 4;
    pub const STRING: u8 = 5;
}

/// Error codes carried by Error replies and Error events.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u16)]
pub enum ErrorCode {
    UnsupportedVersion = 0x0001,
    UnknownMessage = 0x0002,
    MalformedMessage = 0x0003,
    UnknownFeature = 0x0010,
    AccessDenied = 0x0011,
    WrongType = 0x0012,
    OutOfRange = 0x0013,
    WrongState = 0x0020,
    FramingCrc = 0x0030,
    FramingCobs = 0x0031,
    FramingTruncated = 0x0032,
    FramingOversized = 0x0033,
    /// (Error event) an ISO-TP transfer failed: sequence error, timeout, overflow.
    TransportError = 0x0034,
    /// (Error event) a CAN link reported a bus error; the event's gate_id holds its code.
    LinkFault = 0x0035,
    Internal = 0x0040,
}

impl ErrorCode {
    pub const ALL: [ErrorCode; 15] = [
        ErrorCode::UnsupportedVersion,
        ErrorCode::UnknownMessage,
        ErrorCode::MalformedMessage,
        ErrorCode::UnknownFeature,
        ErrorCode::AccessDenied,
        ErrorCode::WrongType,
        ErrorCode::OutOfRange,
        ErrorCode::WrongState,
        ErrorCode::FramingCrc,
        ErrorCode::FramingCobs,
        ErrorCode::FramingTruncated,
        ErrorCode::FramingOversized,
        ErrorCode::TransportError,
        ErrorCode::LinkFault,
        ErrorCode::Internal,
    ];

    pub fn from_u16(v: u16) -> Option<ErrorCode> {
        Self::ALL.into_iter().find(|c| *c as u16 == v)
    }
}

/// Event kinds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u16)]
pub enum EventKind {
    /// A trigger arrived while the sensor was busy; no frame was taken.
    Overtrigger = 1,
    /// A frame was taken but could not be sent (link full or stalled).
    FrameDropped = 2,
    /// An asynchronous error; `code` says which (framing errors of received data).
    Error = 3,
    /// A SingleFrame or MultiFrame acquisition completed.
    AcquisitionEnd = 4,
}

impl EventKind {
    pub fn from_u16(v: u16) -> Option<EventKind> {
        match v {
            1 => Some(EventKind::Overtrigger),
            2 => Some(EventKind::FrameDropped),
            3 => Some(EventKind::Error),
            4 => Some(EventKind::AcquisitionEnd),
            _ => None,
        }
    }
}

/// A feature value on the wire.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Value<'a> {
    Integer(i64),
    Float(f64),
    Boolean(bool),
    /// Entry code (see the feature's `entries`).
    Enumeration(u32),
    String(&'a str),
}

impl Value<'_> {
    pub fn type_name(&self) -> &'static str {
        match self {
            Value::Integer(_) => "Integer",
            Value::Float(_) => "Float",
            Value::Boolean(_) => "Boolean",
            Value::Enumeration(_) => "Enumeration",
            Value::String(_) => "String",
        }
    }

    fn wire_len(&self) -> usize {
        1 + match self {
            Value::Integer(_) | Value::Float(_) => 8,
            Value::Boolean(_) => 1,
            Value::Enumeration(_) => 4,
            Value::String(s) => 1 + clip(s).len(),
        }
    }
}

impl fmt::Display for Value<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Value::Integer(v) => write!(f, "{v}"),
            Value::Float(v) => write!(f, "{v}"),
            Value::Boolean(v) => write!(f, "{v}"),
            Value::Enumeration(v) => write!(f, "{v:#x}"),
            Value::String(s) => write!(f, "{s}"),
        }
    }
}

/// Why a payload does not parse.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    #[error("unknown message type 0x{0:02x}")]
    UnknownType(u8),
    #[error("payload ends early")]
    Truncated,
    #[error("{0} unexpected bytes after the payload")]
    Trailing(usize),
    #[error("unknown value tag {0}")]
    BadTag(u8),
    #[error("boolean byte {0} is neither 0 nor 1")]
    BadBool(u8),
    #[error("string is not UTF-8")]
    BadUtf8,
    #[error("a FeatureInfo field holds a code the protocol does not define")]
    BadValue,
}

/// Device identity (Identify reply).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DeviceInfo<'a> {
    pub version_major: u8,
    pub version_minor: u8,
    /// CRC-32C of the feature table text the device was built with.
    pub table_digest: u32,
    pub width: u16,
    pub height: u16,
    pub scene_count: u16,
    pub vendor: &'a str,
    pub model: &'a str,
    pub serial: &'a str,
    pub firmware: &'a str,
}

/// Header of a frame: everything about it except the pixels, which follow in
/// FrameChunk messages.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct FrameHeaderRepr {
    pub frame_id: u64,
    pub gate_id: u32,
    pub gate: GateSpec,
    /// Start of exposure, ns since AcquisitionStart (1 GHz ticks).
    pub timestamp_ns: u64,
    /// Exposure + readout time of this frame, ns.
    pub exposure_ns: u64,
    /// PFNC code.
    pub pixel_format: u32,
    pub width: u16,
    pub height: u16,
    pub payload_len: u32,
    /// Pixel bytes per FrameChunk (all but the last carry exactly this many).
    pub chunk_len: u16,
    pub scene: u16,
    pub flags: u16,
}

/// `FrameHeaderRepr::flags` bits.
pub mod frame_flags {
    /// Started by a Trigger message.
    pub const TRIGGER_MESSAGE: u16 = 1 << 0;
    /// Started by TriggerSoftware.
    pub const TRIGGER_SOFTWARE: u16 = 1 << 1;
    /// Free-running frame.
    pub const FREE_RUN: u16 = 1 << 2;
    /// Gate taken from the gate sweep.
    pub const SWEEP: u16 = 1 << 3;
    /// Started by a trigger on another link of a rig (a CAN trigger).
    pub const TRIGGER_EXTERNAL: u16 = 1 << 4;
    /// A free-running frame that started later than its schedule by more
    /// than a tenth of the frame period (the device was busy or starved of
    /// CPU); its timestamp is the late start, not the schedule.
    pub const LATE: u16 = 1 << 5;
}

impl FrameHeaderRepr {
    pub const WIRE_LEN: usize = 8 + 4 + 8 + 8 + 4 + 4 + 8 + 8 + 4 + 2 + 2 + 4 + 2 + 2 + 2;

    /// Number of FrameChunk messages that carry the payload.
    pub fn chunk_count(&self) -> usize {
        if self.chunk_len == 0 {
            0
        } else {
            (self.payload_len as usize).div_ceil(self.chunk_len as usize)
        }
    }
}

/// Event message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EventRepr {
    /// An [`EventKind`] code (unknown kinds parse, for forward compatibility).
    pub kind: u16,
    /// [`ErrorCode`] for Error events, else 0.
    pub code: u16,
    pub timestamp_ns: u64,
    /// Frame concerned (FrameDropped), or the id the frame would have had.
    pub frame_id: u64,
    pub gate_id: u32,
    /// Running count of this kind of event since power-up.
    pub count: u64,
}

impl EventRepr {
    pub const WIRE_LEN: usize = 2 + 2 + 8 + 8 + 4 + 8;
}

/// Feature id used in an Error reply that concerns no feature.
pub const NO_FEATURE: u16 = 0xFFFF;

/// One message, any direction.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Message<'a> {
    Identify,
    ReadFeature { id: u16 },
    WriteFeature { id: u16, value: Value<'a> },
    Execute { id: u16 },
    /// Trigger one frame with this gate; `gate_id` comes back in the frame header.
    Trigger { gate_id: u32, gate: GateSpec },
    Ping { nonce: u32 },
    /// Feature `index` of the device's table (0 … count − 1).
    DescribeFeature { index: u16 },
    IdentifyReply(DeviceInfo<'a>),
    FeatureValue { id: u16, value: Value<'a> },
    WriteAck { id: u16, value: Value<'a> },
    ExecuteAck { id: u16 },
    Pong { nonce: u32 },
    FeatureInfo(FeatureInfoRepr<'a>),
    FrameHeader(FrameHeaderRepr),
    FrameChunk { frame_id: u64, offset: u32, data: &'a [u8] },
    Event(EventRepr),
    Error { code: u16, feature: u16, message: &'a str },
}

fn clip(s: &str) -> &str {
    if s.len() <= MAX_STRING {
        return s;
    }
    let mut end = MAX_STRING;
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    &s[..end]
}

struct Rd<'a> {
    b: &'a [u8],
}

impl<'a> Rd<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], WireError> {
        if self.b.len() < n {
            return Err(WireError::Truncated);
        }
        let (h, t) = self.b.split_at(n);
        self.b = t;
        Ok(h)
    }
    fn u8(&mut self) -> Result<u8, WireError> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16, WireError> {
        let b = self.take(2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }
    fn u32(&mut self) -> Result<u32, WireError> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn u64(&mut self) -> Result<u64, WireError> {
        let b = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }
    fn str8(&mut self) -> Result<&'a str, WireError> {
        let n = self.u8()? as usize;
        std::str::from_utf8(self.take(n)?).map_err(|_| WireError::BadUtf8)
    }
    fn value(&mut self) -> Result<Value<'a>, WireError> {
        Ok(match self.u8()? {
            tag::INTEGER => Value::Integer(self.u64()? as i64),
            tag::FLOAT => Value::Float(f64::from_bits(self.u64()?)),
            tag::BOOLEAN => match self.u8()? {
                0 => Value::Boolean(false),
                1 => Value::Boolean(true),
                b => return Err(WireError::BadBool(b)),
            },
            tag::ENUMERATION => Value::Enumeration(self.u32()?),
            tag::STRING => Value::String(self.str8()?),
            t => return Err(WireError::BadTag(t)),
        })
    }
    fn rest(&mut self) -> &'a [u8] {
        std::mem::take(&mut self.b)
    }
    fn gate(&mut self) -> Result<GateSpec, WireError> {
        Ok(GateSpec { delay_ps: self.u64()?, width_ps: self.u64()?, rise_ps: self.u32()?, fall_ps: self.u32()? })
    }
    fn feature_info(&mut self) -> Result<FeatureInfoRepr<'a>, WireError> {
        let (index, count, id) = (self.u16()?, self.u16()?, self.u16()?);
        let ty = describe::type_from_code(self.u8()?).ok_or(WireError::BadValue)?;
        let access = describe::access_from_code(self.u8()?).ok_or(WireError::BadValue)?;
        let sfnc = match self.u8()? {
            0 => false,
            1 => true,
            _ => return Err(WireError::BadValue),
        };
        let (name, unit) = (self.str8()?, self.str8()?);
        let range = match self.u8()? {
            0 => InfoRange::None,
            1 => InfoRange::Integer { min: self.u64()? as i64, max: self.u64()? as i64 },
            2 => InfoRange::Float { min: f64::from_bits(self.u64()?), max: f64::from_bits(self.u64()?) },
            _ => return Err(WireError::BadValue),
        };
        let n = self.u8()?;
        let start = self.b;
        for _ in 0..n {
            self.u32()?;
            self.str8()?;
        }
        let bytes = &start[..start.len() - self.b.len()];
        let entries = Entries::Wire { count: n, bytes };
        let description = self.str8()?;
        Ok(FeatureInfoRepr { index, count, id, ty, access, sfnc, name, unit, range, entries, description })
    }
    fn finish(self) -> Result<(), WireError> {
        if self.b.is_empty() {
            Ok(())
        } else {
            Err(WireError::Trailing(self.b.len()))
        }
    }
}

/// Bounded writer: writes past the end are dropped (callers size buffers
/// with `buffer_len`, so that never happens in practice).
struct Wr<'a> {
    b: &'a mut [u8],
    n: usize,
}

impl Wr<'_> {
    fn put(&mut self, d: &[u8]) {
        let room = self.b.len().saturating_sub(self.n);
        let k = d.len().min(room);
        self.b[self.n..self.n + k].copy_from_slice(&d[..k]);
        self.n += k;
    }
    fn u8(&mut self, v: u8) {
        self.put(&[v]);
    }
    fn u16(&mut self, v: u16) {
        self.put(&v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.put(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.put(&v.to_le_bytes());
    }
    fn str8(&mut self, s: &str) {
        let s = clip(s);
        self.u8(s.len() as u8);
        self.put(s.as_bytes());
    }
    fn value(&mut self, v: &Value<'_>) {
        match *v {
            Value::Integer(i) => {
                self.u8(tag::INTEGER);
                self.u64(i as u64);
            }
            Value::Float(x) => {
                self.u8(tag::FLOAT);
                self.u64(x.to_bits());
            }
            Value::Boolean(b) => {
                self.u8(tag::BOOLEAN);
                self.u8(u8::from(b));
            }
            Value::Enumeration(e) => {
                self.u8(tag::ENUMERATION);
                self.u32(e);
            }
            Value::String(s) => {
                self.u8(tag::STRING);
                self.str8(s);
            }
        }
    }
    fn gate(&mut self, g: &GateSpec) {
        self.u64(g.delay_ps);
        self.u64(g.width_ps);
        self.u32(g.rise_ps);
        self.u32(g.fall_ps);
    }
}

impl<'a> Message<'a> {
    pub fn msg_type(&self) -> u8 {
        use msg_type::*;
        match self {
            Message::Identify => IDENTIFY,
            Message::ReadFeature { .. } => READ_FEATURE,
            Message::WriteFeature { .. } => WRITE_FEATURE,
            Message::Execute { .. } => EXECUTE,
            Message::Trigger { .. } => TRIGGER,
            Message::Ping { .. } => PING,
            Message::DescribeFeature { .. } => DESCRIBE_FEATURE,
            Message::FeatureInfo(_) => FEATURE_INFO,
            Message::IdentifyReply(_) => IDENTIFY_REPLY,
            Message::FeatureValue { .. } => FEATURE_VALUE,
            Message::WriteAck { .. } => WRITE_ACK,
            Message::ExecuteAck { .. } => EXECUTE_ACK,
            Message::Pong { .. } => PONG,
            Message::FrameHeader(_) => FRAME_HEADER,
            Message::FrameChunk { .. } => FRAME_CHUNK,
            Message::Event(_) => EVENT,
            Message::Error { .. } => ERROR,
        }
    }

    /// Parses the payload of a message of type `ty`; the whole payload must
    /// be used.
    pub fn parse(ty: u8, payload: &'a [u8]) -> Result<Message<'a>, WireError> {
        use msg_type::*;
        let mut r = Rd { b: payload };
        let m = match ty {
            IDENTIFY => Message::Identify,
            READ_FEATURE => Message::ReadFeature { id: r.u16()? },
            WRITE_FEATURE => Message::WriteFeature { id: r.u16()?, value: r.value()? },
            EXECUTE => Message::Execute { id: r.u16()? },
            TRIGGER => Message::Trigger { gate_id: r.u32()?, gate: r.gate()? },
            PING => Message::Ping { nonce: r.u32()? },
            DESCRIBE_FEATURE => Message::DescribeFeature { index: r.u16()? },
            FEATURE_INFO => Message::FeatureInfo(r.feature_info()?),
            IDENTIFY_REPLY => Message::IdentifyReply(DeviceInfo {
                version_major: r.u8()?,
                version_minor: r.u8()?,
                table_digest: r.u32()?,
                width: r.u16()?,
                height: r.u16()?,
                scene_count: r.u16()?,
                vendor: r.str8()?,
                model: r.str8()?,
                serial: r.str8()?,
                firmware: r.str8()?,
            }),
            FEATURE_VALUE => Message::FeatureValue { id: r.u16()?, value: r.value()? },
            WRITE_ACK => Message::WriteAck { id: r.u16()?, value: r.value()? },
            EXECUTE_ACK => Message::ExecuteAck { id: r.u16()? },
            PONG => Message::Pong { nonce: r.u32()? },
            FRAME_HEADER => Message::FrameHeader(FrameHeaderRepr {
                frame_id: r.u64()?,
                gate_id: r.u32()?,
                gate: r.gate()?,
                timestamp_ns: r.u64()?,
                exposure_ns: r.u64()?,
                pixel_format: r.u32()?,
                width: r.u16()?,
                height: r.u16()?,
                payload_len: r.u32()?,
                chunk_len: r.u16()?,
                scene: r.u16()?,
                flags: r.u16()?,
            }),
            FRAME_CHUNK => Message::FrameChunk { frame_id: r.u64()?, offset: r.u32()?, data: r.rest() },
            EVENT => Message::Event(EventRepr {
                kind: r.u16()?,
                code: r.u16()?,
                timestamp_ns: r.u64()?,
                frame_id: r.u64()?,
                gate_id: r.u32()?,
                count: r.u64()?,
            }),
            ERROR => Message::Error { code: r.u16()?, feature: r.u16()?, message: r.str8()? },
            t => return Err(WireError::UnknownType(t)),
        };
        r.finish()?;
        Ok(m)
    }

    /// Payload length of this message on the wire.
    pub fn buffer_len(&self) -> usize {
        match self {
            Message::Identify => 0,
            Message::ReadFeature { .. } | Message::Execute { .. } | Message::ExecuteAck { .. } => 2,
            Message::DescribeFeature { .. } => 2,
            Message::FeatureInfo(f) => {
                let range = match f.range {
                    InfoRange::None => 1,
                    _ => 17,
                };
                let entries: usize = f.entries.iter().take(u8::MAX as usize).map(|(_, n)| 5 + clip(n).len()).sum();
                9 + [f.name, f.unit, f.description].iter().map(|s| 1 + clip(s).len()).sum::<usize>() + range + 1 + entries
            }
            Message::WriteFeature { value, .. }
            | Message::FeatureValue { value, .. }
            | Message::WriteAck { value, .. } => 2 + value.wire_len(),
            Message::Trigger { .. } => 4 + 24,
            Message::Ping { .. } | Message::Pong { .. } => 4,
            Message::IdentifyReply(d) => {
                12 + [d.vendor, d.model, d.serial, d.firmware].iter().map(|s| 1 + clip(s).len()).sum::<usize>()
            }
            Message::FrameHeader(_) => FrameHeaderRepr::WIRE_LEN,
            Message::FrameChunk { data, .. } => 12 + data.len(),
            Message::Event(_) => EventRepr::WIRE_LEN,
            Message::Error { message, .. } => 5 + clip(message).len(),
        }
    }

    /// Writes the payload into `buf` (at least `buffer_len()` bytes; a
    /// shorter buffer gets a truncated payload) and returns its length.
    pub fn emit(&self, buf: &mut [u8]) -> usize {
        let mut w = Wr { b: buf, n: 0 };
        match self {
            Message::Identify => {}
            Message::ReadFeature { id } | Message::Execute { id } | Message::ExecuteAck { id } => w.u16(*id),
            Message::DescribeFeature { index } => w.u16(*index),
            Message::FeatureInfo(f) => {
                w.u16(f.index);
                w.u16(f.count);
                w.u16(f.id);
                w.u8(describe::type_code(f.ty));
                w.u8(describe::access_code(f.access));
                w.u8(u8::from(f.sfnc));
                w.str8(f.name);
                w.str8(f.unit);
                match f.range {
                    InfoRange::None => w.u8(0),
                    InfoRange::Integer { min, max } => {
                        w.u8(1);
                        w.u64(min as u64);
                        w.u64(max as u64);
                    }
                    InfoRange::Float { min, max } => {
                        w.u8(2);
                        w.u64(min.to_bits());
                        w.u64(max.to_bits());
                    }
                }
                w.u8(f.entries.len() as u8);
                for (value, name) in f.entries.iter() {
                    w.u32(value);
                    w.str8(name);
                }
                w.str8(f.description);
            }
            Message::WriteFeature { id, value }
            | Message::FeatureValue { id, value }
            | Message::WriteAck { id, value } => {
                w.u16(*id);
                w.value(value);
            }
            Message::Trigger { gate_id, gate } => {
                w.u32(*gate_id);
                w.gate(gate);
            }
            Message::Ping { nonce } | Message::Pong { nonce } => w.u32(*nonce),
            Message::IdentifyReply(d) => {
                w.u8(d.version_major);
                w.u8(d.version_minor);
                w.u32(d.table_digest);
                w.u16(d.width);
                w.u16(d.height);
                w.u16(d.scene_count);
                for s in [d.vendor, d.model, d.serial, d.firmware] {
                    w.str8(s);
                }
            }
            Message::FrameHeader(h) => {
                w.u64(h.frame_id);
                w.u32(h.gate_id);
                w.gate(&h.gate);
                w.u64(h.timestamp_ns);
                w.u64(h.exposure_ns);
                w.u32(h.pixel_format);
                w.u16(h.width);
                w.u16(h.height);
                w.u32(h.payload_len);
                w.u16(h.chunk_len);
                w.u16(h.scene);
                w.u16(h.flags);
            }
            Message::FrameChunk { frame_id, offset, data } => {
                w.u64(*frame_id);
                w.u32(*offset);
                w.put(data);
            }
            Message::Event(e) => {
                w.u16(e.kind);
                w.u16(e.code);
                w.u64(e.timestamp_ns);
                w.u64(e.frame_id);
                w.u32(e.gate_id);
                w.u64(e.count);
            }
            Message::Error { code, feature, message } => {
                w.u16(*code);
                w.u16(*feature);
                w.str8(message);
            }
        }
        w.n
    }
}
