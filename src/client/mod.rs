//! Blocking client of the gated-camera protocol, generic over any
//! `Read + Write` byte stream (a serial port or pty opened with the
//! `serialport` crate, an in-process [`Loopback`](crate::link::Loopback)
//! end, …).
//!
//! Requests wait for the reply that references their sequence number;
//! frames and events that arrive meanwhile are queued. Frame buffers are
//! recycled ([`Client::recycle`]), so a steady stream of frames allocates
//! nothing. Feature names, types and ranges come from the same table as the
//! server's ([`crate::protocol::features`]). [`save`] writes frames as PNG
//! and `.npy`; [`usb`] is the USB bulk link (rusb) as a byte stream;
//! [`gige`] is a GigE Vision host (GVCP control, GVSP receive), which
//! speaks the camera world's protocol rather than UGCP.

pub mod gige;
pub mod save;
pub mod usb;

use crate::protocol::features::{table, Feature, FeatureType, ValueError};
use crate::protocol::message::frame_flags;
use crate::protocol::{
    Codec, Decoded, Decoder, DecoderStats, DeviceInfo, ErrorCode, EventKind, EventRepr, FrameHeaderRepr, Message, Value,
    NO_REF,
};
use crate::sensor::GateSpec;
use std::collections::VecDeque;
use std::io::{self, Read, Write};
use std::time::{Duration, Instant};

#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("I/O error: {0}")]
    Io(#[from] io::Error),
    #[error("cannot open the port: {0}")]
    Serial(#[from] serialport::Error),
    #[error("timed out waiting for {0}")]
    Timeout(&'static str),
    #[error("device error {code_name} (0x{code:04x}){}: {message}", feature_name(*.feature))]
    Device { code: u16, code_name: String, feature: u16, message: String },
    #[error("unknown feature `{0}`")]
    UnknownFeature(String),
    #[error(transparent)]
    Value(#[from] ValueError),
    #[error("unexpected reply to {0}")]
    UnexpectedReply(&'static str),
    #[error("overtrigger: the device was busy when gate {gate_id} arrived")]
    Overtrigger { gate_id: u32 },
    #[error(transparent)]
    Sweep(#[from] crate::sensor::SweepError),
    #[error("frame {frame_id} was dropped by the device")]
    FrameDropped { frame_id: u64 },
}

fn feature_name(id: u16) -> String {
    match table().by_id(id) {
        Some(f) => format!(" on {}", f.name),
        None => String::new(),
    }
}

/// A feature value that owns its string.
#[derive(Clone, Debug, PartialEq)]
pub enum OwnedValue {
    Integer(i64),
    Float(f64),
    Boolean(bool),
    Enumeration(u32),
    String(String),
}

impl OwnedValue {
    pub fn from_value(v: &Value<'_>) -> OwnedValue {
        match *v {
            Value::Integer(i) => OwnedValue::Integer(i),
            Value::Float(x) => OwnedValue::Float(x),
            Value::Boolean(b) => OwnedValue::Boolean(b),
            Value::Enumeration(e) => OwnedValue::Enumeration(e),
            Value::String(s) => OwnedValue::String(s.to_string()),
        }
    }
    pub fn as_value(&self) -> Value<'_> {
        match self {
            OwnedValue::Integer(i) => Value::Integer(*i),
            OwnedValue::Float(x) => Value::Float(*x),
            OwnedValue::Boolean(b) => Value::Boolean(*b),
            OwnedValue::Enumeration(e) => Value::Enumeration(*e),
            OwnedValue::String(s) => Value::String(s),
        }
    }
    pub fn as_i64(&self) -> Option<i64> {
        if let OwnedValue::Integer(i) = self {
            Some(*i)
        } else {
            None
        }
    }
}

/// Identity of the device (owned copy of the Identify reply).
#[derive(Clone, Debug, PartialEq)]
pub struct Identity {
    pub version: (u8, u8),
    pub table_digest: u32,
    pub width: u16,
    pub height: u16,
    pub scene_count: u16,
    pub vendor: String,
    pub model: String,
    pub serial: String,
    pub firmware: String,
}

impl Identity {
    fn from_info(d: &DeviceInfo<'_>) -> Identity {
        Identity {
            version: (d.version_major, d.version_minor),
            table_digest: d.table_digest,
            width: d.width,
            height: d.height,
            scene_count: d.scene_count,
            vendor: d.vendor.into(),
            model: d.model.into(),
            serial: d.serial.into(),
            firmware: d.firmware.into(),
        }
    }
}

/// A complete frame.
#[derive(Clone, Debug, Default)]
pub struct ReceivedFrame {
    pub header: FrameHeaderRepr,
    /// Link sequence number of the header message.
    pub seq: u32,
    /// Pixels (`header.payload_len` bytes).
    pub data: Vec<u8>,
    received: usize,
    /// Arrival number (the client's count of complete frames).
    arrival: u64,
    /// When the last chunk was decoded.
    pub completed_at: Option<Instant>,
}

/// Counters of the client.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ClientStats {
    pub frames_complete: u64,
    /// Frames abandoned because chunks went missing.
    pub frames_incomplete: u64,
    /// Chunks for no frame in progress (or out of bounds).
    pub chunks_orphaned: u64,
    pub events: u64,
    pub rx: DecoderStats,
}

#[derive(Debug)]
enum Reply {
    Identity(Identity),
    Value(u16, OwnedValue),
    WriteAck(u16, OwnedValue),
    ExecuteAck(u16),
    Pong(u32),
    Info(RemoteFeature),
    Error { code: u16, feature: u16, message: String },
}

/// A feature as the device describes it (DescribeFeature).
#[derive(Clone, Debug, PartialEq)]
pub struct RemoteFeature {
    pub index: u16,
    pub count: u16,
    pub id: u16,
    pub ty: crate::protocol::FeatureType,
    pub access: crate::protocol::Access,
    pub sfnc: bool,
    pub name: String,
    pub unit: String,
    pub range: crate::protocol::describe::InfoRange,
    /// (value, name) of each enumeration entry.
    pub entries: Vec<(u32, String)>,
    pub description: String,
}

impl RemoteFeature {
    fn from_repr(f: &crate::protocol::describe::FeatureInfoRepr<'_>) -> Self {
        RemoteFeature {
            index: f.index,
            count: f.count,
            id: f.id,
            ty: f.ty,
            access: f.access,
            sfnc: f.sfnc,
            name: f.name.to_string(),
            unit: f.unit.to_string(),
            range: f.range,
            entries: f.entries.iter().map(|(v, n)| (v, n.to_string())).collect(),
            description: f.description.to_string(),
        }
    }
}

impl RemoteFeature {
    /// The description of a feature of this client's own table (for a
    /// device that cannot describe its own).
    pub fn from_table(f: &Feature) -> Self {
        let count = table().features.len() as u16;
        let index = table().features.iter().position(|g| g.id == f.id).unwrap_or(0) as u16;
        RemoteFeature::from_repr(&crate::protocol::describe::FeatureInfoRepr::of(f, index, count))
    }

    /// The range as people read it: `1 ... 1000000000000`, `>= 0`, empty
    /// when none; the type's own limits (what the wire carries for "no
    /// bound") are not shown.
    pub fn range_text(&self) -> String {
        use crate::numbers::fmt_num;
        use crate::protocol::describe::InfoRange;
        let (lo, hi) = match self.range {
            InfoRange::None => (None, None),
            InfoRange::Integer { min, max } => ((min > i64::MIN).then(|| min.to_string()), (max < i64::MAX).then(|| max.to_string())),
            InfoRange::Float { min, max } => ((min > f64::MIN).then(|| fmt_num(min)), (max < f64::MAX).then(|| fmt_num(max))),
        };
        match (lo, hi) {
            (Some(lo), Some(hi)) => format!("{lo} ... {hi}"),
            (Some(lo), None) => format!(">= {lo}"),
            (None, Some(hi)) => format!("<= {hi}"),
            (None, None) => String::new(),
        }
    }

    /// A value of this feature for people: enumerations by the device's
    /// entry names, numbers with the device's unit.
    pub fn format_with_unit(&self, value: &Value<'_>) -> String {
        let s = match value {
            Value::Enumeration(v) => match self.entries.iter().find(|(e, _)| e == v) {
                Some((_, n)) => n.clone(),
                None => format!("{v:#x}"),
            },
            other => other.to_string(),
        };
        if self.unit.is_empty() || matches!(value, Value::Enumeration(_)) {
            s
        } else {
            format!("{s} {}", self.unit)
        }
    }
}

/// Most complete frames kept while nobody takes them (older ones are recycled).
pub const MAX_QUEUED_FRAMES: usize = 64;

pub struct Client<S> {
    stream: S,
    codec: Codec,
    rx: Decoder,
    rx_buf: Vec<u8>,
    assembling: Option<ReceivedFrame>,
    frames: VecDeque<ReceivedFrame>,
    pool: Vec<ReceivedFrame>,
    /// (arrival number, event).
    events: VecDeque<(u64, EventRepr)>,
    replies: VecDeque<(u32, Reply)>,
    stats: ClientStats,
    /// Default wait for replies.
    pub timeout: Duration,
}

impl Client<serialport::TTYPort> {
    /// Opens a serial port or pty (`/dev/pts/N`) in raw mode, non-exclusive
    /// (a pty whose server holds the slave open keeps the exclusive flag
    /// across opens), and discards bytes left in its input buffer.
    pub fn open_serial(path: &str) -> Result<Client<serialport::TTYPort>, ClientError> {
        use serialport::SerialPort;
        let port = serialport::new(path, 115_200).timeout(Duration::from_millis(5)).exclusive(false).open_native()?;
        port.clear(serialport::ClearBuffer::Input)?;
        Ok(Client::new(port))
    }
}

fn lookup(name: &str) -> Result<&'static Feature, ClientError> {
    table().by_name(name).ok_or_else(|| ClientError::UnknownFeature(name.to_string()))
}

impl<S: Read + Write> Client<S> {
    pub fn new(stream: S) -> Self {
        // The first frame starts with a delimiter, ending whatever partial
        // frame a previous user of the port left in the device's decoder.
        let mut codec = Codec::new();
        codec.interrupted = true;
        Client {
            stream,
            codec,
            rx: Decoder::new(),
            rx_buf: vec![0; 64 * 1024],
            assembling: None,
            frames: VecDeque::with_capacity(MAX_QUEUED_FRAMES),
            pool: Vec::new(),
            events: VecDeque::new(),
            replies: VecDeque::new(),
            stats: ClientStats::default(),
            timeout: Duration::from_secs(2),
        }
    }

    pub fn stats(&self) -> ClientStats {
        let mut s = self.stats;
        s.rx = self.rx.stats();
        s
    }

    pub fn stream_mut(&mut self) -> &mut S {
        &mut self.stream
    }

    /// Writes raw bytes (robustness tests).
    pub fn send_raw(&mut self, bytes: &[u8]) -> Result<(), ClientError> {
        self.stream.write_all(bytes)?;
        self.stream.flush()?;
        Ok(())
    }

    /// Sends a message; returns its sequence number.
    pub fn send(&mut self, msg: &Message<'_>) -> Result<u32, ClientError> {
        let (seq, bytes) = self.codec.encode(msg, NO_REF);
        self.stream.write_all(bytes)?;
        self.stream.flush()?;
        Ok(seq)
    }

    /// Sends a message with a type code and payload of the caller's choice
    /// (robustness tests: unknown types, malformed payloads).
    pub fn send_custom(&mut self, ty: u8, version: u8, payload: &[u8]) -> Result<u32, ClientError> {
        let (seq, bytes) = self.codec.encode_raw(version, ty, NO_REF, payload);
        self.stream.write_all(bytes)?;
        self.stream.flush()?;
        Ok(seq)
    }

    /// Reads once from the stream (waiting at most the stream's own timeout)
    /// and dispatches what it completes. Returns whether bytes came.
    pub fn poll(&mut self) -> Result<bool, ClientError> {
        let n = match self.stream.read(&mut self.rx_buf) {
            Ok(n) => n,
            Err(e) if matches!(e.kind(), io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted) => 0,
            Err(e) => return Err(e.into()),
        };
        let Client { rx, rx_buf, .. } = self;
        let mut input = &rx_buf[..n];
        // Decode into a local list of actions to keep borrows simple.
        loop {
            let d = rx.decode(&mut input);
            let Some(Decoded::Frame(f)) = d else {
                if d.is_none() {
                    break;
                }
                continue;
            };
            let (ty, seq, reference) = (f.msg_type(), f.seq(), f.reference());
            let msg = match Message::parse(ty, f.payload()) {
                Ok(m) => m,
                Err(_) => continue,
            };
            Self::dispatch(
                &mut self.assembling,
                &mut self.frames,
                &mut self.pool,
                &mut self.events,
                &mut self.replies,
                &mut self.stats,
                msg,
                seq,
                reference,
            );
        }
        Ok(n > 0)
    }

    #[allow(clippy::too_many_arguments)]
    fn dispatch(
        assembling: &mut Option<ReceivedFrame>,
        frames: &mut VecDeque<ReceivedFrame>,
        pool: &mut Vec<ReceivedFrame>,
        events: &mut VecDeque<(u64, EventRepr)>,
        replies: &mut VecDeque<(u32, Reply)>,
        stats: &mut ClientStats,
        msg: Message<'_>,
        seq: u32,
        reference: u32,
    ) {
        let reply = match msg {
            Message::FrameHeader(h) => {
                if let Some(old) = assembling.take() {
                    stats.frames_incomplete += 1;
                    pool.push(old);
                }
                let mut f = pool.pop().unwrap_or_default();
                f.header = h;
                f.seq = seq;
                f.received = 0;
                f.completed_at = None;
                f.data.resize(h.payload_len as usize, 0);
                if h.payload_len == 0 {
                    f.completed_at = Some(Instant::now());
                    stats.frames_complete += 1;
                    f.arrival = stats.frames_complete;
                    frames.push_back(f);
                } else {
                    *assembling = Some(f);
                }
                None
            }
            Message::FrameChunk { frame_id, offset, data } => {
                let ok = match assembling.as_mut() {
                    Some(f) if f.header.frame_id == frame_id && offset as usize + data.len() <= f.data.len() => {
                        f.data[offset as usize..offset as usize + data.len()].copy_from_slice(data);
                        f.received += data.len();
                        true
                    }
                    _ => false,
                };
                if !ok {
                    stats.chunks_orphaned += 1;
                } else if assembling.as_ref().is_some_and(|f| f.received >= f.data.len()) {
                    let mut f = assembling.take().expect("frame in progress");
                    f.completed_at = Some(Instant::now());
                    stats.frames_complete += 1;
                    f.arrival = stats.frames_complete;
                    if frames.len() >= MAX_QUEUED_FRAMES {
                        if let Some(old) = frames.pop_front() {
                            pool.push(old);
                        }
                    }
                    frames.push_back(f);
                }
                None
            }
            Message::Event(e) => {
                stats.events += 1;
                if events.len() >= 1024 {
                    events.pop_front();
                }
                events.push_back((stats.events, e));
                None
            }
            Message::IdentifyReply(d) => Some(Reply::Identity(Identity::from_info(&d))),
            Message::FeatureValue { id, value } => Some(Reply::Value(id, OwnedValue::from_value(&value))),
            Message::WriteAck { id, value } => Some(Reply::WriteAck(id, OwnedValue::from_value(&value))),
            Message::ExecuteAck { id } => Some(Reply::ExecuteAck(id)),
            Message::Pong { nonce } => Some(Reply::Pong(nonce)),
            Message::FeatureInfo(f) => Some(Reply::Info(RemoteFeature::from_repr(&f))),
            Message::Error { code, feature, message } => {
                Some(Reply::Error { code, feature, message: message.to_string() })
            }
            _ => None,
        };
        if let Some(r) = reply {
            if replies.len() >= 256 {
                replies.pop_front();
            }
            replies.push_back((reference, r));
        }
    }

    fn device_error(code: u16, feature: u16, message: String) -> ClientError {
        let code_name = ErrorCode::from_u16(code).map_or_else(|| "Unknown".to_string(), |c| format!("{c:?}"));
        ClientError::Device { code, code_name, feature, message }
    }

    /// Waits for the reply to request `seq`.
    fn wait_reply(&mut self, seq: u32, what: &'static str) -> Result<Reply, ClientError> {
        let deadline = Instant::now() + self.timeout;
        loop {
            if let Some(i) = self.replies.iter().position(|(r, _)| *r == seq) {
                let (_, reply) = self.replies.remove(i).expect("index is valid");
                return match reply {
                    Reply::Error { code, feature, message } => Err(Self::device_error(code, feature, message)),
                    r => Ok(r),
                };
            }
            if Instant::now() >= deadline {
                return Err(ClientError::Timeout(what));
            }
            self.poll()?;
        }
    }

    /// Error replies that answered no request this client waited for
    /// (e.g. a refused Trigger message), oldest first, removing them.
    pub fn take_unsolicited_errors(&mut self) -> Vec<(u32, ClientError)> {
        let mut out = Vec::new();
        self.replies.retain(|(r, reply)| {
            if let Reply::Error { code, feature, message } = reply {
                out.push((*r, Self::device_error(*code, *feature, message.clone())));
                false
            } else {
                true
            }
        });
        out
    }

    /// Waits for the reply to a request sent with [`send`](Self::send) or
    /// [`send_custom`](Self::send_custom); Ok(()) for any non-error reply.
    pub fn expect_reply(&mut self, seq: u32) -> Result<(), ClientError> {
        self.wait_reply(seq, "a reply").map(|_| ())
    }

    pub fn identify(&mut self) -> Result<Identity, ClientError> {
        let seq = self.send(&Message::Identify)?;
        match self.wait_reply(seq, "the Identify reply")? {
            Reply::Identity(i) => Ok(i),
            _ => Err(ClientError::UnexpectedReply("Identify")),
        }
    }

    pub fn ping(&mut self, nonce: u32) -> Result<(), ClientError> {
        let seq = self.send(&Message::Ping { nonce })?;
        match self.wait_reply(seq, "Pong")? {
            Reply::Pong(n) if n == nonce => Ok(()),
            _ => Err(ClientError::UnexpectedReply("Ping")),
        }
    }

    /// Feature `index` of the device's own table (DescribeFeature, UGCP 1.2).
    pub fn describe_feature(&mut self, index: u16) -> Result<RemoteFeature, ClientError> {
        let seq = self.send(&Message::DescribeFeature { index })?;
        match self.wait_reply(seq, "the FeatureInfo reply")? {
            Reply::Info(f) if f.index == index => Ok(f),
            _ => Err(ClientError::UnexpectedReply("DescribeFeature")),
        }
    }

    /// The device's whole feature table, read from the wire (no `features.toml` needed).
    pub fn describe_features(&mut self) -> Result<Vec<RemoteFeature>, ClientError> {
        let first = self.describe_feature(0)?;
        let mut all = Vec::with_capacity(first.count as usize);
        all.push(first);
        for i in 1..all[0].count {
            all.push(self.describe_feature(i)?);
        }
        Ok(all)
    }

    pub fn get_id(&mut self, id: u16) -> Result<OwnedValue, ClientError> {
        let seq = self.send(&Message::ReadFeature { id })?;
        match self.wait_reply(seq, "the feature value")? {
            Reply::Value(i, v) if i == id => Ok(v),
            _ => Err(ClientError::UnexpectedReply("ReadFeature")),
        }
    }

    /// Reads a feature by name.
    pub fn get(&mut self, name: &str) -> Result<OwnedValue, ClientError> {
        let f = lookup(name)?;
        self.get_id(f.id)
    }

    /// Reads a feature and formats it for people (enumerations by name, with unit).
    pub fn get_display(&mut self, name: &str) -> Result<String, ClientError> {
        let f = lookup(name)?;
        let v = self.get_id(f.id)?;
        Ok(f.format_with_unit(&v.as_value()))
    }

    /// Writes a value without the client's own checks (the device checks).
    pub fn set_raw(&mut self, id: u16, value: Value<'_>) -> Result<OwnedValue, ClientError> {
        let seq = self.send(&Message::WriteFeature { id, value })?;
        match self.wait_reply(seq, "the write acknowledgement")? {
            Reply::WriteAck(i, v) if i == id => Ok(v),
            _ => Err(ClientError::UnexpectedReply("WriteFeature")),
        }
    }

    /// Writes a typed value after checking it against the table; returns the value applied.
    pub fn set_value(&mut self, name: &str, value: Value<'_>) -> Result<OwnedValue, ClientError> {
        let f = lookup(name)?;
        f.check(&value)?;
        self.set_raw(f.id, value)
    }

    /// Writes a value given as text (`Mono16`, `9000`, `true`, `12.5`).
    pub fn set(&mut self, name: &str, text: &str) -> Result<OwnedValue, ClientError> {
        let f = lookup(name)?;
        let v = f.parse_value(text)?;
        self.set_raw(f.id, v)
    }

    pub fn execute(&mut self, name: &str) -> Result<(), ClientError> {
        let f = lookup(name)?;
        if f.ty != FeatureType::Command {
            return Err(f.not_a_command().into());
        }
        let seq = self.send(&Message::Execute { id: f.id })?;
        match self.wait_reply(seq, "the command acknowledgement")? {
            Reply::ExecuteAck(i) if i == f.id => Ok(()),
            _ => Err(ClientError::UnexpectedReply("Execute")),
        }
    }

    /// Puts the device in triggered mode with `format` and starts an
    /// acquisition (stopping one in progress first).
    pub fn arm_triggered(&mut self, format: &str) -> Result<(), ClientError> {
        if self.get("AcquisitionStatus")? == OwnedValue::Boolean(true) {
            self.execute("AcquisitionStop")?;
        }
        self.set("PixelFormat", format)?;
        self.set("AcquisitionMode", "Continuous")?;
        self.set("TriggerMode", "On")?;
        self.execute("AcquisitionStart")
    }

    /// Sends a Trigger message (no reply: a frame, an Overtrigger event or an
    /// Error reply follows). Returns the message's sequence number.
    pub fn trigger(&mut self, gate_id: u32, gate: GateSpec) -> Result<u32, ClientError> {
        self.send(&Message::Trigger { gate_id, gate })
    }

    /// Takes the oldest complete frame, if any, without reading the stream.
    pub fn try_frame(&mut self) -> Option<ReceivedFrame> {
        self.frames.pop_front()
    }

    /// Waits up to `timeout` for the next complete frame.
    pub fn recv_frame(&mut self, timeout: Duration) -> Result<ReceivedFrame, ClientError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(f) = self.frames.pop_front() {
                return Ok(f);
            }
            if Instant::now() >= deadline {
                return Err(ClientError::Timeout("a frame"));
            }
            self.poll()?;
        }
    }

    /// Triggers one gate and waits for its frame; an Overtrigger or
    /// FrameDropped event, or an Error reply, for it ends the wait with an error.
    pub fn trigger_and_wait(&mut self, gate_id: u32, gate: GateSpec, timeout: Duration) -> Result<ReceivedFrame, ClientError> {
        // Only frames and events that arrive after this trigger count.
        let (seen_frames, seen_events) = (self.stats.frames_complete, self.stats.events);
        let seq = self.trigger(gate_id, gate)?;
        let deadline = Instant::now() + timeout;
        loop {
            let fresh = |f: &ReceivedFrame| {
                f.arrival > seen_frames && f.header.gate_id == gate_id && f.header.flags & frame_flags::TRIGGER_MESSAGE != 0
            };
            if let Some(i) = self.frames.iter().position(fresh) {
                return Ok(self.frames.remove(i).expect("index is valid"));
            }
            if let Some(i) = self.replies.iter().position(|(r, _)| *r == seq) {
                if let Some((_, Reply::Error { code, feature, message })) = self.replies.remove(i) {
                    return Err(Self::device_error(code, feature, message));
                }
            }
            let mine = |(n, e): &(u64, EventRepr)| {
                *n > seen_events
                    && e.gate_id == gate_id
                    && (e.kind == EventKind::Overtrigger as u16 || e.kind == EventKind::FrameDropped as u16)
            };
            if let Some(i) = self.events.iter().position(mine) {
                let (_, e) = self.events.remove(i).expect("index is valid");
                return Err(if e.kind == EventKind::Overtrigger as u16 {
                    ClientError::Overtrigger { gate_id }
                } else {
                    ClientError::FrameDropped { frame_id: e.frame_id }
                });
            }
            if Instant::now() >= deadline {
                return Err(ClientError::Timeout("the triggered frame"));
            }
            self.poll()?;
        }
    }

    /// Gate delays of a sweep: `steps` values from `start_ps` to `end_ps`
    /// inclusive (the sensor's [`sweep`](crate::sensor::sweep) rounding).
    pub fn sweep_delays(start_ps: u64, end_ps: u64, steps: u32) -> Result<Vec<u64>, crate::sensor::SweepError> {
        let sw = crate::sensor::sweep(start_ps, end_ps, steps, 1)?;
        Ok((0..steps).map(|i| sw.gate(i).delay_ps).collect())
    }

    /// Runs a gate sweep with Trigger messages (gate ids 0 .. steps), handing
    /// each frame to `each` and recycling it afterwards.
    pub fn sweep(
        &mut self,
        start_ps: u64,
        end_ps: u64,
        steps: u32,
        width_ps: u64,
        mut each: impl FnMut(&ReceivedFrame) -> Result<(), ClientError>,
    ) -> Result<(), ClientError> {
        let delays = Self::sweep_delays(start_ps, end_ps, steps)?;
        for (i, delay_ps) in delays.into_iter().enumerate() {
            let gate = GateSpec { delay_ps, width_ps, rise_ps: 0, fall_ps: 0 };
            let f = self.trigger_and_wait(i as u32, gate, self.timeout)?;
            let r = each(&f);
            self.recycle(f);
            r?;
        }
        Ok(())
    }

    /// Returns a frame's buffer for reuse.
    pub fn recycle(&mut self, frame: ReceivedFrame) {
        if self.pool.len() < MAX_QUEUED_FRAMES {
            self.pool.push(frame);
        }
    }

    /// Takes the events received so far.
    pub fn take_events(&mut self) -> Vec<EventRepr> {
        self.events.drain(..).map(|(_, e)| e).collect()
    }

    /// Reads for `dur`, dispatching everything that arrives.
    pub fn drain_for(&mut self, dur: Duration) -> Result<(), ClientError> {
        let deadline = Instant::now() + dur;
        while Instant::now() < deadline {
            self.poll()?;
        }
        Ok(())
    }
}
