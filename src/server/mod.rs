//! The emulated camera: serves the protocol over any [`Device`], turning
//! gate commands into frames in real time.
//!
//! One thread runs [`Server::run`], a loop that (1) sends the frames whose
//! readout has finished, (2) starts free-running frames when due, (3) waits
//! on the link until the next deadline and (4) decodes and answers what
//! arrived. A frame taken at time t (trigger arrival, or its free-running
//! schedule) is exposed during `ExposureTime`, read out during
//! `UndReadoutTime`, and sent at t + exposure + readout; until then the
//! sensor is busy and a trigger gives an Overtrigger event instead of a
//! frame. Pixels are rendered into one of a few preallocated frame buffers
//! as soon as the frame is taken; when all buffers wait on a slow link the
//! frame is dropped with a FrameDropped event. Nothing on this path
//! allocates.

pub mod harness;
pub mod rig;
pub mod source;
pub mod state;

pub use source::{FrameSource, SensorSource, SourceError, TestPattern};
pub use state::{AcquisitionMode, Key, Settings};

use crate::link::{Device, LinkError};
use crate::protocol::features::{table, Access, FeatureType};
use crate::protocol::message::{frame_flags, msg_type, NO_FEATURE};
use crate::protocol::{
    pixel_format_code, Codec, DecoderStats, Decoded, Decoder, DeviceInfo, ErrorCode, EventKind, EventRepr, FrameError,
    FrameHeaderRepr, Message, Value, WireError, NO_REF, VERSION_MAJOR, VERSION_MINOR,
};
use crate::protocol::can::CanRequest;
use crate::protocol::describe::FeatureInfoRepr;
use crate::sensor::GateSpec;
use state::KeyMap;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(Clone, Debug)]
pub struct ServerConfig {
    pub vendor: String,
    pub model: String,
    pub serial: String,
    pub firmware: String,
    /// How long one send may wait for the peer before the frame is dropped.
    pub send_timeout: Duration,
    /// Frame buffers (frames read out but not yet sent, plus one).
    pub frame_buffers: usize,
    /// Longest wait on the link per loop iteration.
    pub idle_wait: Duration,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            vendor: "Undique".into(),
            model: "Undique virtual flash ladar".into(),
            serial: "UQ-0001".into(),
            firmware: env!("CARGO_PKG_VERSION").into(),
            send_timeout: Duration::from_millis(100),
            frame_buffers: 4,
            idle_wait: Duration::from_millis(20),
        }
    }
}

/// Counters of the server.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ServerStats {
    pub frames_taken: u64,
    pub frames_sent: u64,
    pub frames_dropped: u64,
    pub overtriggers: u64,
    pub error_replies: u64,
    pub error_events: u64,
    pub rx: DecoderStats,
    /// Triggers received on any link (each gave a frame, an Overtrigger or an error).
    pub triggers: u64,
    /// Frames sent to a link that never reached the wire (see
    /// `DatagramDevice::tx_losses`), over all links of a rig.
    pub frames_lost_on_link: u64,
    /// Free-running frames that started late (frame flag LATE).
    pub frames_late: u64,
}

struct Slot {
    header: FrameHeaderRepr,
    ready_at: Instant,
    payload: Vec<u8>,
}

struct Acquisition {
    active: bool,
    t0: Instant,
    busy_until: Instant,
    next_start: Instant,
    frames: u64,
}

struct Core {
    cfg: ServerConfig,
    keys: KeyMap,
    settings: Settings,
    sources: Vec<Box<dyn FrameSource>>,
    acq: Acquisition,
    slots: Vec<Slot>,
    free: Vec<usize>,
    ready: VecDeque<usize>,
    next_frame_id: u64,
    last_frame: (u64, u64),
    latch_ns: u64,
    chunk_len: usize,
    stats: ServerStats,
    rx_reported: u64,
    last_rx_error: Option<FrameError>,
}

pub struct Server<D: Device> {
    link: D,
    codec: Codec,
    rx: Decoder,
    rx_buf: Vec<u8>,
    msg_buf: Vec<u8>,
    core: Core,
}

#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    #[error("the server needs at least one scene")]
    NoScenes,
}

/// The feature whose range a trigger's gate violates, and why.
fn gate_out_of_range(gate: &GateSpec) -> Option<(u16, crate::protocol::features::ValueError)> {
    for (name, v) in [("UndGateDelay", gate.delay_ps as i64), ("UndGateWidth", gate.width_ps as i64)] {
        let f = table().by_name(name).expect("gate features in the table");
        if let Err(e) = f.check(&Value::Integer(v)) {
            return Some((f.id, e));
        }
    }
    None
}

fn ns(d: Duration) -> u64 {
    d.as_nanos().min(u64::MAX as u128) as u64
}

/// Which link a request came from; its replies go back there.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Origin(pub usize);

/// Where the device's messages go: the one link of a [`Server`], or the
/// links of a rig, each with its roles ([`rig`]).
pub trait Outputs {
    /// A reply to a request that came from `origin`; a stalled peer is not an error.
    fn reply(&mut self, origin: Origin, msg: &Message<'_>, reference: u32) -> Result<(), LinkError>;
    /// An event, to every link that reports status.
    fn event(&mut self, event: &EventRepr) -> Result<(), LinkError>;
    /// A whole frame (header and chunks), to every link that carries frames;
    /// `Stalled` when one of them could not take it in time (the frame is dropped).
    fn frame(&mut self, header: &FrameHeaderRepr, payload: &[u8]) -> Result<(), LinkError>;
    /// The frame was sent: links that report status hear of it.
    fn frame_sent(&mut self, _header: &FrameHeaderRepr, _payload: &[u8]) {}
}

/// Encodes and sends one message; marks the codec interrupted on a partial send.
pub(crate) fn send<D: Device + ?Sized>(link: &mut D, codec: &mut Codec, msg: &Message<'_>, reference: u32, timeout: Duration) -> Result<(), LinkError> {
    let (_, bytes) = codec.encode(msg, reference);
    let r = link.send(bytes, timeout);
    if r.is_err() {
        codec.interrupted = true;
    }
    r
}

/// A send that may fail without ending the session (the peer may be away).
pub(crate) fn send_soft<D: Device + ?Sized>(link: &mut D, codec: &mut Codec, msg: &Message<'_>, reference: u32, timeout: Duration) -> Result<(), LinkError> {
    match send(link, codec, msg, reference, timeout) {
        Err(LinkError::Stalled { .. }) => Ok(()),
        other => other,
    }
}

/// A frame as a header and its chunks of `chunk_len` bytes, on a byte link.
pub(crate) fn send_frame_chunks<D: Device + ?Sized>(
    link: &mut D,
    codec: &mut Codec,
    header: &FrameHeaderRepr,
    payload: &[u8],
    chunk_len: usize,
    timeout: Duration,
) -> Result<(), LinkError> {
    let header = FrameHeaderRepr { chunk_len: chunk_len as u16, ..*header };
    send(link, codec, &Message::FrameHeader(header), NO_REF, timeout)?;
    let len = header.payload_len as usize;
    let mut off = 0;
    while off < len {
        let n = chunk_len.min(len - off);
        let msg = Message::FrameChunk { frame_id: header.frame_id, offset: off as u32, data: &payload[off..off + n] };
        send(link, codec, &msg, NO_REF, timeout)?;
        off += n;
    }
    Ok(())
}

/// The single link of a [`Server`]: every role at once.
struct SingleLink<'a, D: Device> {
    link: &'a mut D,
    codec: &'a mut Codec,
    timeout: Duration,
    chunk_len: usize,
}

impl<D: Device> Outputs for SingleLink<'_, D> {
    fn reply(&mut self, _origin: Origin, msg: &Message<'_>, reference: u32) -> Result<(), LinkError> {
        send_soft(self.link, self.codec, msg, reference, self.timeout)
    }
    fn event(&mut self, event: &EventRepr) -> Result<(), LinkError> {
        send_soft(self.link, self.codec, &Message::Event(*event), NO_REF, self.timeout)
    }
    fn frame(&mut self, header: &FrameHeaderRepr, payload: &[u8]) -> Result<(), LinkError> {
        send_frame_chunks(self.link, self.codec, header, payload, self.chunk_len, self.timeout)
    }
}

impl<D: Device> Server<D> {
    pub fn new(link: D, sources: Vec<Box<dyn FrameSource>>, cfg: ServerConfig) -> Result<Server<D>, ServerError> {
        let chunk_len = link.capabilities().max_chunk.clamp(1, crate::protocol::MAX_CHUNK_DATA);
        let core = Core::new(sources, cfg, chunk_len)?;
        Ok(Server {
            link,
            codec: Codec::new(),
            rx: Decoder::new(),
            rx_buf: vec![0; 16 * 1024],
            msg_buf: vec![0; crate::protocol::framing::MAX_FRAME_LEN],
            core,
        })
    }

    pub fn stats(&self) -> ServerStats {
        let mut s = self.core.stats;
        s.rx = self.rx.stats();
        s
    }

    pub fn settings(&self) -> &Settings {
        &self.core.settings
    }

    pub fn link_mut(&mut self) -> &mut D {
        &mut self.link
    }

    /// Serves until `stop` is set or the link closes for good.
    pub fn run(&mut self, stop: &AtomicBool) -> Result<(), LinkError> {
        while !stop.load(Ordering::Relaxed) {
            match self.step() {
                Ok(()) => {}
                Err(LinkError::Closed) => return Ok(()),
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }

    /// One iteration of the loop (see the module docs).
    pub fn step(&mut self) -> Result<(), LinkError> {
        let Server { link, codec, rx, rx_buf, msg_buf, core } = self;
        let now = Instant::now();
        let (timeout, chunk_len) = (core.cfg.send_timeout, core.chunk_len);
        let mut out = SingleLink { link, codec, timeout, chunk_len };
        core.send_due(&mut out, now)?;
        core.free_run(&mut out, now)?;
        let mut deadline = now + core.cfg.idle_wait;
        if let Some(&i) = core.ready.front() {
            deadline = deadline.min(core.slots[i].ready_at);
        }
        if core.acq.active && !core.settings.trigger_on {
            deadline = deadline.min(core.acq.next_start.max(core.acq.busy_until));
        }
        let n = out.link.recv(rx_buf, deadline.saturating_duration_since(Instant::now()))?;
        let mut input = &rx_buf[..n];
        // The first drop of a batch is reported at once (in stream order,
        // before later requests are answered); further drops of the same
        // batch are reported together at its end, so noise on the line
        // cannot make the device flood the link with events.
        let mut reported_in_batch = false;
        loop {
            let (version, ty, seq, len) = match rx.decode(&mut input) {
                None => break,
                Some(Decoded::Dropped(e)) => {
                    core.last_rx_error = Some(e);
                    if !reported_in_batch {
                        reported_in_batch = true;
                        core.stats.rx = rx.stats();
                        core.report_rx_drops(&mut out)?;
                    }
                    continue;
                }
                Some(Decoded::Frame(f)) => {
                    let p = f.payload();
                    msg_buf[..p.len()].copy_from_slice(p);
                    (f.version(), f.msg_type(), f.seq(), p.len())
                }
            };
            core.stats.rx = rx.stats();
            // Frames whose readout ended go out between requests, so that a
            // burst of triggers in one read does not run out of frame buffers.
            let now = Instant::now();
            core.send_due(&mut out, now)?;
            core.handle(&mut out, Origin(0), version, ty, seq, &msg_buf[..len], now)?;
        }
        core.stats.rx = rx.stats();
        core.report_rx_drops(&mut out)?;
        Ok(())
    }
}

impl Core {
    /// The device at power-up: the table's defaults, the gate and analyzer
    /// of the first scene, frame buffers for the largest scene.
    fn new(sources: Vec<Box<dyn FrameSource>>, cfg: ServerConfig, chunk_len: usize) -> Result<Core, ServerError> {
        let first = sources.first().ok_or(ServerError::NoScenes)?;
        let mut settings = Settings::new(first.default_analyzer());
        if let Some(g) = first.default_gate() {
            settings.gate = g;
        }
        let max_payload = sources
            .iter()
            .map(|s| s.sensor_width() * s.sensor_height() * 4)
            .max()
            .unwrap_or(0);
        let n = cfg.frame_buffers.max(1);
        let now = Instant::now();
        let slots = (0..n)
            .map(|_| Slot { header: FrameHeaderRepr::default(), ready_at: now, payload: vec![0; max_payload] })
            .collect();
        Ok(Core {
            cfg,
            keys: KeyMap::new(),
            settings,
            sources,
            acq: Acquisition { active: false, t0: now, busy_until: now, next_start: now, frames: 0 },
            slots,
            free: (0..n).rev().collect(),
            ready: VecDeque::with_capacity(n),
            next_frame_id: 0,
            last_frame: (0, 0),
            latch_ns: 0,
            chunk_len,
            stats: ServerStats::default(),
            rx_reported: 0,
            last_rx_error: None,
        })
    }

    /// An Error event for received frames dropped since the last report.
    fn report_rx_drops(&mut self, out: &mut dyn Outputs) -> Result<(), LinkError> {
        if self.stats.rx.frames_dropped <= self.rx_reported {
            return Ok(());
        }
        self.rx_reported = self.stats.rx.frames_dropped;
        let code = match self.last_rx_error {
            Some(FrameError::Crc) => ErrorCode::FramingCrc,
            Some(FrameError::Truncated(_)) => ErrorCode::FramingTruncated,
            Some(FrameError::Oversized) => ErrorCode::FramingOversized,
            _ => ErrorCode::FramingCobs,
        };
        self.stats.error_events += 1;
        let count = self.rx_reported;
        self.event(out, EventKind::Error, code as u16, NO_REF as u64, 0, count)
    }

    fn source(&self) -> &dyn FrameSource {
        self.sources[self.settings.scene].as_ref()
    }

    fn since_t0(&self, t: Instant) -> u64 {
        ns(t.saturating_duration_since(self.acq.t0))
    }

    #[allow(clippy::too_many_arguments)]
    fn event(
        &mut self,
        out: &mut dyn Outputs,
        kind: EventKind,
        code: u16,
        frame_id: u64,
        gate_id: u32,
        count: u64,
    ) -> Result<(), LinkError> {
        let e = EventRepr { kind: kind as u16, code, timestamp_ns: self.since_t0(Instant::now()), frame_id, gate_id, count };
        out.event(&e)
    }

    fn error(
        &mut self,
        out: &mut dyn Outputs,
        origin: Origin,
        reference: u32,
        code: ErrorCode,
        feature: u16,
        message: &str,
    ) -> Result<(), LinkError> {
        self.stats.error_replies += 1;
        out.reply(origin, &Message::Error { code: code as u16, feature, message }, reference)
    }

    /// Sends every frame whose readout ended by `now`.
    fn send_due(&mut self, out: &mut dyn Outputs, now: Instant) -> Result<(), LinkError> {
        while let Some(&i) = self.ready.front() {
            if self.slots[i].ready_at > now {
                break;
            }
            self.ready.pop_front();
            let slot = &self.slots[i];
            let payload = &slot.payload[..slot.header.payload_len as usize];
            let r = out.frame(&slot.header, payload);
            self.free.push(i);
            match r {
                Ok(()) => {
                    self.stats.frames_sent += 1;
                    out.frame_sent(&slot.header, payload);
                    let h = &slot.header;
                    self.last_frame = (h.frame_id, h.timestamp_ns);
                }
                Err(LinkError::Stalled { .. }) => {
                    self.stats.frames_dropped += 1;
                    let (id, gate, count) = (self.slots[i].header.frame_id, self.slots[i].header.gate_id, self.stats.frames_dropped);
                    self.event(out, EventKind::FrameDropped, 0, id, gate, count)?;
                }
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }

    /// The gate of the next step of the sweep, and the step.
    fn next_gate_of_sweep(&mut self) -> (GateSpec, u32, u16) {
        let s = &mut self.settings;
        let i = s.sweep_index;
        s.sweep_index = (i + 1) % s.sweep_steps.max(1);
        (GateSpec { delay_ps: s.sweep_delay(i), ..s.gate }, i as u32, frame_flags::SWEEP)
    }

    /// The gate of the next TriggerSoftware or free-running frame.
    fn next_gate(&mut self) -> (GateSpec, u32, u16) {
        if self.settings.sweep_enable {
            self.next_gate_of_sweep()
        } else {
            (self.settings.gate, 0, 0)
        }
    }

    fn free_run(&mut self, out: &mut dyn Outputs, now: Instant) -> Result<(), LinkError> {
        if !self.acq.active || self.settings.trigger_on {
            return Ok(());
        }
        let start = self.acq.next_start.max(self.acq.busy_until);
        if start > now {
            return Ok(());
        }
        let period = Duration::from_secs_f64(1.0 / self.settings.frame_rate_hz.max(1e-3));
        let (gate, gate_id, mut flags) = self.next_gate();
        // A frame that starts well after its slot says so, and when.
        let start = if now - start > period / 10 {
            flags |= frame_flags::LATE;
            self.stats.frames_late += 1;
            now
        } else {
            start
        };
        self.start_frame(out, start, gate, gate_id, flags | frame_flags::FREE_RUN)?;
        // Keep the schedule, but never catch up in a burst after a stall.
        self.acq.next_start = (start + period).max(now);
        Ok(())
    }

    /// Takes a frame exposed from `start`.
    fn start_frame(
        &mut self,
        out: &mut dyn Outputs,
        start: Instant,
        gate: GateSpec,
        gate_id: u32,
        flags: u16,
    ) -> Result<(), LinkError> {
        let frame_id = self.next_frame_id;
        self.next_frame_id += 1;
        self.stats.frames_taken += 1;
        let busy = Duration::from_secs_f64((self.settings.exposure_us + self.settings.readout_us).max(0.0) * 1e-6);
        self.acq.busy_until = start + busy;
        self.acq.frames += 1;
        let done = match self.settings.acquisition_mode {
            AcquisitionMode::SingleFrame => true,
            AcquisitionMode::MultiFrame => self.acq.frames >= self.settings.frame_count,
            AcquisitionMode::Continuous => false,
        };
        let result = match self.free.pop() {
            None => {
                self.stats.frames_dropped += 1;
                let count = self.stats.frames_dropped;
                self.event(out, EventKind::FrameDropped, 0, frame_id, gate_id, count)
            }
            Some(i) => {
                let fmt = self.settings.pixel_format;
                let analyzer = self.settings.analyzer;
                let scene = self.settings.scene;
                let src = &mut self.sources[scene];
                let (w, h) = (src.width(), src.height());
                let len = src.payload_len(fmt);
                let slot = &mut self.slots[i];
                match src.render_frame(&gate, &analyzer, frame_id, fmt, &mut slot.payload[..len]) {
                    Ok(()) => {
                        slot.header = FrameHeaderRepr {
                            frame_id,
                            gate_id,
                            gate,
                            timestamp_ns: ns(start.saturating_duration_since(self.acq.t0)),
                            exposure_ns: ns(busy),
                            pixel_format: pixel_format_code(fmt),
                            width: w as u16,
                            height: h as u16,
                            payload_len: len as u32,
                            chunk_len: self.chunk_len as u16,
                            scene: scene as u16,
                            flags,
                        };
                        slot.ready_at = start + busy;
                        self.ready.push_back(i);
                        Ok(())
                    }
                    Err(_) => {
                        self.free.push(i);
                        self.stats.error_events += 1;
                        let count = self.stats.error_events;
                        self.event(out, EventKind::Error, ErrorCode::Internal as u16, frame_id, gate_id, count)
                    }
                }
            }
        };
        if done {
            self.acq.active = false;
            let frames = self.acq.frames;
            self.event(out, EventKind::AcquisitionEnd, 0, frame_id, gate_id, frames)?;
        }
        result
    }

    /// A trigger (message or TriggerSoftware) at `now`. Err: refused (WrongState).
    fn trigger(
        &mut self,
        out: &mut dyn Outputs,
        now: Instant,
        gate: GateSpec,
        gate_id: u32,
        flags: u16,
    ) -> Result<Result<(), &'static str>, LinkError> {
        self.stats.triggers += 1;
        if !self.acq.active {
            return Ok(Err("no acquisition is active (execute AcquisitionStart)"));
        }
        if !self.settings.trigger_on {
            return Ok(Err("TriggerMode is Off"));
        }
        if now < self.acq.busy_until {
            self.stats.overtriggers += 1;
            let (id, count) = (self.next_frame_id, self.stats.overtriggers);
            self.event(out, EventKind::Overtrigger, 0, id, gate_id, count)?;
            return Ok(Ok(()));
        }
        self.start_frame(out, now, gate, gate_id, flags).map(Ok)
    }

    /// A trigger from a CAN link, received at `at`. Refusals (gate out of
    /// range, no acquisition, TriggerMode Off) are Error events, so that the
    /// trigger is accounted for on every status link.
    fn can_trigger(&mut self, out: &mut dyn Outputs, request: CanRequest, at: Instant) -> Result<(), LinkError> {
        let s = &self.settings;
        let (gate, gate_id, flags) = match request {
            CanRequest::GateTrigger { gate_id, delay_ps, width_ps } => {
                let gate = GateSpec { delay_ps, width_ps, ..s.gate };
                (gate, gate_id as u32, frame_flags::TRIGGER_EXTERNAL)
            }
            CanRequest::SweepTrigger { step: None } => {
                let (gate, step, _) = self.next_gate_of_sweep();
                (gate, step, frame_flags::TRIGGER_EXTERNAL | frame_flags::SWEEP)
            }
            CanRequest::SweepTrigger { step: Some(i) } => {
                if i as u64 >= s.sweep_steps {
                    self.stats.triggers += 1;
                    return self.error_event(out, ErrorCode::OutOfRange, i);
                }
                let gate = GateSpec { delay_ps: s.sweep_delay(i as u64), ..s.gate };
                (gate, i, frame_flags::TRIGGER_EXTERNAL | frame_flags::SWEEP)
            }
        };
        if gate_out_of_range(&gate).is_some() {
            self.stats.triggers += 1;
            return self.error_event(out, ErrorCode::OutOfRange, gate_id);
        }
        match self.trigger(out, at, gate, gate_id, flags)? {
            Ok(()) => Ok(()),
            Err(_) => self.error_event(out, ErrorCode::WrongState, gate_id),
        }
    }

    /// An asynchronous Error event about input that has no reply path.
    fn error_event(&mut self, out: &mut dyn Outputs, code: ErrorCode, gate_id: u32) -> Result<(), LinkError> {
        self.stats.error_events += 1;
        let count = self.stats.error_events;
        self.event(out, EventKind::Error, code as u16, NO_REF as u64, gate_id, count)
    }

    fn read(&self, key: Key) -> Value<'_> {
        if let Some(v) = self.settings.read(key) {
            return v;
        }
        if let Some(v) = state::read_control(&self.source().controls(), key) {
            return v;
        }
        let s = &self.stats;
        let int = |v: u64| Value::Integer(v.min(i64::MAX as u64) as i64);
        match key {
            Key::DeviceVendorName => Value::String(&self.cfg.vendor),
            Key::DeviceModelName => Value::String(&self.cfg.model),
            Key::DeviceSerialNumber => Value::String(&self.cfg.serial),
            Key::DeviceFirmwareVersion => Value::String(&self.cfg.firmware),
            Key::DeviceTemperature => Value::Float(40.0),
            Key::Width => int(self.source().width() as u64),
            Key::Height => int(self.source().height() as u64),
            Key::SensorWidth => int(self.source().sensor_width() as u64),
            Key::SensorHeight => int(self.source().sensor_height() as u64),
            Key::OffsetX => int(self.source().roi().offset_x as u64),
            Key::OffsetY => int(self.source().roi().offset_y as u64),
            Key::WidthMax => int((self.source().sensor_width() - self.source().roi().offset_x) as u64),
            Key::HeightMax => int((self.source().sensor_height() - self.source().roi().offset_y) as u64),
            Key::PayloadSize => int(self.source().payload_len(self.settings.pixel_format) as u64),
            Key::AcquisitionStatus => Value::Boolean(self.acq.active),
            Key::Scan3dInvalidDataFlag => Value::Boolean(true),
            Key::Scan3dInvalidDataValue => Value::Float(crate::sensor::RANGE_INVALID_MM as f64),
            Key::TimestampLatchValue => int(self.latch_ns),
            Key::ChunkFrameID => int(self.last_frame.0),
            Key::ChunkTimestamp => int(self.last_frame.1),
            Key::UndSceneCount => int(self.sources.len() as u64),
            Key::UndSceneName => Value::String(self.source().name()),
            Key::UndFramesSent => int(s.frames_sent),
            Key::UndOvertriggerCount => int(s.overtriggers),
            Key::UndFramesDroppedCount => int(s.frames_dropped),
            Key::UndRxFramesDropped => int(s.rx.frames_dropped),
            Key::UndRxBytesDropped => int(s.rx.bytes_dropped),
            Key::UndRxSequenceGaps => int(s.rx.seq_gaps),
            Key::UndFramesLostOnLinkCount => int(s.frames_lost_on_link),
            Key::UndFramesLateCount => int(s.frames_late),
            _ => Value::Integer(0),
        }
    }

    /// Answers one received message.
    #[allow(clippy::too_many_arguments)]
    fn handle(
        &mut self,
        out: &mut dyn Outputs,
        origin: Origin,
        version: u8,
        ty: u8,
        seq: u32,
        payload: &[u8],
        now: Instant,
    ) -> Result<(), LinkError> {
        if version != VERSION_MAJOR {
            let m = "this device speaks protocol version 1";
            return self.error(out, origin, seq, ErrorCode::UnsupportedVersion, NO_FEATURE, m);
        }
        // A device → host type is not a request, whatever its payload
        // (checked before the payload, so that the answer does not depend on it).
        if ty & 0x80 != 0 {
            return self.error(out, origin, seq, ErrorCode::UnknownMessage, NO_FEATURE, "not a request: a device-to-host message type");
        }
        let msg = match Message::parse(ty, payload) {
            Ok(m) => m,
            Err(WireError::UnknownType(_)) => {
                return self.error(out, origin, seq, ErrorCode::UnknownMessage, NO_FEATURE, "unknown message type")
            }
            Err(_) => return self.error(out, origin, seq, ErrorCode::MalformedMessage, NO_FEATURE, "malformed payload"),
        };
        match msg {
            Message::Identify => {
                let src = self.source();
                let info = DeviceInfo {
                    version_major: VERSION_MAJOR,
                    version_minor: VERSION_MINOR,
                    table_digest: table().digest(),
                    width: src.width() as u16,
                    height: src.height() as u16,
                    scene_count: self.sources.len() as u16,
                    vendor: &self.cfg.vendor,
                    model: &self.cfg.model,
                    serial: &self.cfg.serial,
                    firmware: &self.cfg.firmware,
                };
                out.reply(origin, &Message::IdentifyReply(info), seq)
            }
            Message::Ping { nonce } => out.reply(origin, &Message::Pong { nonce }, seq),
            Message::DescribeFeature { index } => {
                let t = table();
                let count = t.features.len().min(u16::MAX as usize) as u16;
                match t.features.get(index as usize) {
                    Some(f) => out.reply(origin, &Message::FeatureInfo(FeatureInfoRepr::of(f, index, count)), seq),
                    None => {
                        let m = format!("DescribeFeature index {index}: the table has features 0 to {}", count.saturating_sub(1));
                        self.error(out, origin, seq, ErrorCode::OutOfRange, NO_FEATURE, &m)
                    }
                }
            }
            Message::ReadFeature { id } => {
                let Some((key, f)) = self.keys.get(id) else {
                    return self.error(out, origin, seq, ErrorCode::UnknownFeature, id, "no feature with this id");
                };
                if !f.access.readable() {
                    return self.error(out, origin, seq, ErrorCode::AccessDenied, id, "feature is not readable");
                }
                let value = self.read(key);
                out.reply(origin, &Message::FeatureValue { id, value }, seq)
            }
            Message::WriteFeature { id, value } => {
                let Some((key, f)) = self.keys.get(id) else {
                    return self.error(out, origin, seq, ErrorCode::UnknownFeature, id, "no feature with this id");
                };
                if f.ty == FeatureType::Command {
                    return self.error(out, origin, seq, ErrorCode::WrongType, id, "commands are executed, not written");
                }
                if f.access != Access::RW {
                    return self.error(out, origin, seq, ErrorCode::AccessDenied, id, "feature is read-only");
                }
                if let Err(e) = f.check(&value) {
                    let code = match e {
                        crate::protocol::features::ValueError::WrongType { .. } => ErrorCode::WrongType,
                        _ => ErrorCode::OutOfRange,
                    };
                    return self.error(out, origin, seq, code, id, &e.to_string());
                }
                if key.is_roi() {
                    if self.acq.active {
                        return self.error(out, origin, seq, ErrorCode::WrongState, id, &format!("{} cannot change during an acquisition", f.name));
                    }
                    let Value::Integer(v) = value else {
                        return self.error(out, origin, seq, ErrorCode::WrongType, id, "expects an Integer");
                    };
                    let src = &mut self.sources[self.settings.scene];
                    if let Err(m) = src.set_roi(state::write_roi(src.roi(), key, v)) {
                        return self.error(out, origin, seq, ErrorCode::OutOfRange, id, &m);
                    }
                    let value = self.read(key);
                    return out.reply(origin, &Message::WriteAck { id, value }, seq);
                }
                if key.is_sensor_control() {
                    let scene = self.settings.scene;
                    let applied = state::write_control(&self.sources[scene].controls(), key, &value)
                        .and_then(|c| self.sources[scene].set_controls(&c).map_err(|m| (ErrorCode::OutOfRange, m)));
                    if let Err((code, m)) = applied {
                        return self.error(out, origin, seq, code, id, &m);
                    }
                    let value = self.read(key);
                    return out.reply(origin, &Message::WriteAck { id, value }, seq);
                }
                let scenes = self.sources.len();
                if let Err((code, m)) = self.settings.write(key, f, &value, self.acq.active, scenes) {
                    return self.error(out, origin, seq, code, id, &m);
                }
                if key == Key::UndSceneSelector {
                    self.settings.analyzer = self.source().default_analyzer();
                }
                if key == Key::UndSceneSelector || key.is_analyzer() {
                    let analyzer = self.settings.analyzer;
                    self.sources[self.settings.scene].prepare_analyzer(&analyzer);
                }
                let value = self.read(key);
                out.reply(origin, &Message::WriteAck { id, value }, seq)
            }
            Message::Execute { id } => {
                let Some((key, f)) = self.keys.get(id) else {
                    return self.error(out, origin, seq, ErrorCode::UnknownFeature, id, "no feature with this id");
                };
                if f.ty != FeatureType::Command {
                    return self.error(out, origin, seq, ErrorCode::WrongType, id, "only commands can be executed");
                }
                match key {
                    Key::AcquisitionStart => {
                        if self.acq.active {
                            return self.error(out, origin, seq, ErrorCode::WrongState, id, "acquisition already active");
                        }
                        self.acq = Acquisition { active: true, t0: now, busy_until: now, next_start: now, frames: 0 };
                    }
                    Key::AcquisitionStop => self.acq.active = false,
                    Key::TimestampLatch => self.latch_ns = self.since_t0(now),
                    Key::TimestampReset => self.acq.t0 = now,
                    Key::TriggerSoftware => {
                        // Refusals are answered before any frame; the ack precedes the frame.
                        if !self.acq.active || !self.settings.trigger_on {
                            self.stats.triggers += 1;
                            let m = if self.acq.active { "TriggerMode is Off" } else { "no acquisition is active" };
                            return self.error(out, origin, seq, ErrorCode::WrongState, id, m);
                        }
                        out.reply(origin, &Message::ExecuteAck { id }, seq)?;
                        let (gate, gate_id, flags) = self.next_gate();
                        return self.trigger(out, now, gate, gate_id, flags | frame_flags::TRIGGER_SOFTWARE).map(|_| ());
                    }
                    _ => {}
                }
                out.reply(origin, &Message::ExecuteAck { id }, seq)
            }
            Message::Trigger { gate_id, gate } => {
                if let Some((id, e)) = gate_out_of_range(&gate) {
                    self.stats.triggers += 1;
                    return self.error(out, origin, seq, ErrorCode::OutOfRange, id, &e.to_string());
                }
                match self.trigger(out, now, gate, gate_id, frame_flags::TRIGGER_MESSAGE)? {
                    Ok(()) => Ok(()),
                    Err(m) => self.error(out, origin, seq, ErrorCode::WrongState, NO_FEATURE, m),
                }
            }
            _ => {
                debug_assert!(ty & 0x80 != 0 || ty == msg_type::ERROR);
                self.error(out, origin, seq, ErrorCode::UnknownMessage, NO_FEATURE, "not a request")
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::server::source::TestPattern;

    #[derive(Default)]
    struct Recorder {
        frames: Vec<FrameHeaderRepr>,
    }

    impl Outputs for Recorder {
        fn reply(&mut self, _: Origin, _: &Message<'_>, _: u32) -> Result<(), LinkError> {
            Ok(())
        }
        fn event(&mut self, _: &EventRepr) -> Result<(), LinkError> {
            Ok(())
        }
        fn frame(&mut self, header: &FrameHeaderRepr, _: &[u8]) -> Result<(), LinkError> {
            self.frames.push(*header);
            Ok(())
        }
    }

    #[test]
    fn a_free_running_frame_that_starts_late_says_so() {
        let mut core = Core::new(vec![Box::new(TestPattern::new(4, 4))], ServerConfig::default(), 4096).unwrap();
        core.settings.frame_rate_hz = 100.0;
        core.settings.exposure_us = 0.0;
        core.settings.readout_us = 0.0;
        let t0 = Instant::now();
        core.acq = Acquisition { active: true, t0, busy_until: t0, next_start: t0, frames: 0 };
        let mut out = Recorder::default();
        let ms = |n: u64| t0 + Duration::from_millis(n);
        // On time, 0.9 ms late (under a tenth of the 10 ms period), then 5 ms late.
        for now in [ms(0), ms(10) + Duration::from_micros(900), ms(25)] {
            core.free_run(&mut out, now).unwrap();
            core.send_due(&mut out, now).unwrap();
        }
        let got: Vec<(u64, bool)> = out.frames.iter().map(|h| (h.timestamp_ns, h.flags & frame_flags::LATE != 0)).collect();
        assert_eq!(got, vec![(0, false), (10_000_000, false), (25_000_000, true)]);
        assert_eq!(core.stats.frames_late, 1);
        assert_eq!(core.read(Key::UndFramesLateCount), Value::Integer(1));
    }
}
