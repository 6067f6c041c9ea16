//! The rig: one emulated camera on several links at once, each with roles
//! (`control`, `trigger`, `frames`, `status`), as on a receiver-software
//! test bench where a timing controller triggers over CAN, the host takes
//! frames over serial or USB, and status goes back on the bus.
//!
//! Each link has a reader thread ([`stream`], [`datagram`], [`can`]) that
//! decodes what arrives, stamps it with its arrival time and hands it to
//! the device thread through a bounded channel of fixed-size messages (no
//! allocation per message). The device thread runs the same core as the
//! single-link [`Server`](super::Server) and writes to the links itself,
//! through a second handle on each, holding no lock while a frame is sent.
//!
//! The event loop is plain threads and a `sync_channel`, not tokio: every
//! link here is a blocking device with timeouts, and the frame deadlines
//! (exposure + readout) are microseconds, where tokio's timer fires about
//! 1 ms late (measured: docs/rig.md, "Design").

pub mod can;
pub mod datagram;
pub mod gige;
#[cfg(test)]
mod serial_tests;
pub mod spec;
pub mod stream;

use super::{Core, FrameSource, Origin, Outputs, ServerConfig, ServerError, ServerStats};
use crate::link::can::BusError;
use crate::link::{LineEvent, LinkError, TxLosses};
use crate::protocol::can::{AcquisitionState, CanRequest, Counters, Heartbeat};
use crate::protocol::framing::{FrameError, MAX_PAYLOAD_LEN};
use crate::protocol::message::msg_type;
use crate::protocol::message::NO_FEATURE;
use crate::protocol::{DecoderStats, ErrorCode, EventRepr, FrameHeaderRepr, Message};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, SyncSender};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// What a link is for. A link may have several roles.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Roles(u8);

impl Roles {
    /// Identify, features, commands: requests and their replies.
    pub const CONTROL: Roles = Roles(1);
    /// Triggers (Trigger messages, CAN gate and sweep triggers).
    pub const TRIGGER: Roles = Roles(2);
    /// Frames of pixels.
    pub const FRAMES: Roles = Roles(4);
    /// Events, heartbeats, frame-ready reports.
    pub const STATUS: Roles = Roles(8);
    pub const NONE: Roles = Roles(0);
    pub const ALL: Roles = Roles(15);

    pub fn contains(self, other: Roles) -> bool {
        self.0 & other.0 == other.0 && other.0 != 0
    }

    pub fn intersects(self, other: Roles) -> bool {
        self.0 & other.0 != 0
    }

    /// Parses `control+frames+status` (also with `,` or `|`).
    pub fn parse(s: &str) -> Result<Roles, String> {
        let mut r = Roles::NONE;
        for name in s.split(['+', '|', ',']).map(str::trim).filter(|n| !n.is_empty()) {
            r = r | match name {
                "control" => Roles::CONTROL,
                "trigger" => Roles::TRIGGER,
                "frames" => Roles::FRAMES,
                "status" => Roles::STATUS,
                "all" => Roles::ALL,
                other => return Err(format!("unknown role `{other}` (control, trigger, frames, status)")),
            };
        }
        if r == Roles::NONE {
            return Err("a link needs at least one role".into());
        }
        Ok(r)
    }
}

impl std::ops::BitOr for Roles {
    type Output = Roles;
    fn bitor(self, o: Roles) -> Roles {
        Roles(self.0 | o.0)
    }
}

impl std::fmt::Display for Roles {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let names = [(Roles::CONTROL, "control"), (Roles::TRIGGER, "trigger"), (Roles::FRAMES, "frames"), (Roles::STATUS, "status")];
        let v: Vec<&str> = names.iter().filter(|(r, _)| self.contains(*r)).map(|(_, n)| *n).collect();
        write!(f, "{}", v.join("+"))
    }
}

/// A UGCP request as a reader thread hands it over (payload inline).
pub(crate) struct Request {
    pub version: u8,
    pub ty: u8,
    pub seq: u32,
    pub len: usize,
    pub payload: [u8; MAX_PAYLOAD_LEN],
}

impl Request {
    pub(crate) fn new(version: u8, ty: u8, seq: u32, payload: &[u8]) -> Request {
        let mut r = Request { version, ty, seq, len: payload.len().min(MAX_PAYLOAD_LEN), payload: [0; MAX_PAYLOAD_LEN] };
        r.payload[..r.len].copy_from_slice(&payload[..r.len]);
        r
    }
}

/// What reader threads hand to the device thread. A request's payload is
/// inline, so that the bounded channel's slots are all the memory the
/// hand-over needs (no allocation per message): hence the large variant.
#[allow(clippy::large_enum_variant)]
pub(crate) enum Input {
    Request { port: usize, request: Request, at: Instant },
    /// The decoder of a link dropped input; its totals so far.
    RxStats { port: usize, stats: DecoderStats, last_error: Option<FrameError> },
    CanTrigger { port: usize, request: CanRequest, at: Instant },
    /// CAN input that could not be used (bad frame, unknown request id, ISO-TP error).
    CanInputError { port: usize, code: ErrorCode, gate_id: u32 },
    Bus { port: usize, error: BusError },
    /// A UART error or a port gone and back (serial links).
    Line { port: usize, event: LineEvent },
    /// The link failed for good; its reader has stopped.
    Down { port: usize, reason: String },
}

/// The sending half of a link, on the device thread.
pub(crate) trait PortTx: Send {
    fn reply(&mut self, msg: &Message<'_>, reference: u32) -> Result<(), LinkError>;
    fn event(&mut self, event: &EventRepr) -> Result<(), LinkError>;
    /// Only called on links with the frames role.
    fn frame(&mut self, _header: &FrameHeaderRepr, _payload: &[u8]) -> Result<(), LinkError> {
        Err(LinkError::Unsupported("this link carries no frames"))
    }
    fn frame_sent(&mut self, _header: &FrameHeaderRepr, _payload: &[u8]) {}
    fn heartbeat(&mut self, _heartbeat: &Heartbeat, _counters: &Counters) {}
    /// A CAN bus error seen by this link's reader (bus state for heartbeats).
    fn bus_error(&mut self, _error: BusError) {}
    /// What the link lost after accepting it (see [`DatagramDevice::tx_losses`]).
    ///
    /// [`DatagramDevice::tx_losses`]: crate::link::DatagramDevice::tx_losses
    fn tx_losses(&self) -> TxLosses {
        TxLosses::default()
    }
}

struct Port {
    name: String,
    roles: Roles,
    tx: Box<dyn PortTx>,
    up: bool,
    rx: DecoderStats,
    send_errors: u64,
    line: LineStats,
}

/// What the line of a serial link reported.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LineStats {
    pub overruns: u64,
    pub breaks: u64,
    pub framing_errors: u64,
    pub parity_errors: u64,
    /// Times the port vanished, and came back.
    pub vanished: u64,
    pub reopened: u64,
}

impl LineStats {
    fn add(&mut self, e: LineEvent) {
        match e {
            LineEvent::Overrun(n) => self.overruns += n as u64,
            LineEvent::Break(n) => self.breaks += n as u64,
            LineEvent::Framing(n) => self.framing_errors += n as u64,
            LineEvent::Parity(n) => self.parity_errors += n as u64,
            LineEvent::Vanished => self.vanished += 1,
            LineEvent::Reopened => self.reopened += 1,
        }
    }
}

/// Counters of a rig, per link and in total.
#[derive(Clone, Debug, Default)]
pub struct RigStats {
    pub device: ServerStats,
    pub links: Vec<LinkStats>,
}

#[derive(Clone, Debug, Default)]
pub struct LinkStats {
    pub name: String,
    pub roles: String,
    pub up: bool,
    pub rx: DecoderStats,
    pub send_errors: u64,
    /// Sent, then lost on the way out (a USB gadget's writes after an unplug).
    pub tx_lost: TxLosses,
    pub can_input_errors: u64,
    pub bus_errors: u64,
    pub line: LineStats,
}

#[derive(Debug, thiserror::Error)]
pub enum RigError {
    #[error(transparent)]
    Server(#[from] ServerError),
    #[error("link {name}: {message}")]
    Link { name: String, message: String },
    #[error("the rig has no link")]
    NoLinks,
}

/// Settings of the rig beyond those of one server.
#[derive(Clone, Debug)]
pub struct RigConfig {
    pub server: ServerConfig,
    /// Period of the CAN heartbeat and counters.
    pub heartbeat: Duration,
}

impl Default for RigConfig {
    fn default() -> Self {
        RigConfig { server: ServerConfig::default(), heartbeat: Duration::from_millis(100) }
    }
}

/// Queue depth between the readers and the device thread.
const INPUT_QUEUE: usize = 64;

pub struct Rig {
    core: Core,
    cfg: RigConfig,
    ports: Vec<Port>,
    inputs: Receiver<Input>,
    input_tx: SyncSender<Input>,
    readers: Vec<JoinHandle<()>>,
    stop_readers: Arc<AtomicBool>,
    started: Instant,
    next_heartbeat: Instant,
    heartbeats: u8,
    last_state: (AcquisitionState, bool),
    can_input_errors: Vec<u64>,
    bus_errors: Vec<u64>,
}

/// Everything a reader thread needs to talk to the device thread.
#[derive(Clone)]
pub(crate) struct ReaderCtx {
    pub port: usize,
    pub inputs: SyncSender<Input>,
    pub stop: Arc<AtomicBool>,
}

impl ReaderCtx {
    pub(crate) fn stopped(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// Hands `input` over; false when the rig is gone.
    pub(crate) fn send(&self, input: Input) -> bool {
        self.inputs.send(input).is_ok()
    }
}

impl Rig {
    pub fn new(sources: Vec<Box<dyn FrameSource>>, cfg: RigConfig) -> Result<Rig, RigError> {
        let core = Core::new(sources, cfg.server.clone(), crate::protocol::MAX_CHUNK_DATA)?;
        let (input_tx, inputs) = sync_channel(INPUT_QUEUE);
        let now = Instant::now();
        Ok(Rig {
            core,
            cfg,
            ports: Vec::new(),
            inputs,
            input_tx,
            readers: Vec::new(),
            stop_readers: Arc::new(AtomicBool::new(false)),
            started: now,
            next_heartbeat: now,
            heartbeats: 0,
            last_state: (AcquisitionState::Idle, false),
            can_input_errors: Vec::new(),
            bus_errors: Vec::new(),
        })
    }

    /// Adds a link: `start` gets the reader's context and returns the
    /// sending half, after spawning the reader thread.
    pub(crate) fn add_port(
        &mut self,
        name: &str,
        roles: Roles,
        start: impl FnOnce(ReaderCtx) -> Result<(Box<dyn PortTx>, JoinHandle<()>), LinkError>,
    ) -> Result<usize, RigError> {
        let port = self.ports.len();
        let ctx = ReaderCtx { port, inputs: self.input_tx.clone(), stop: self.stop_readers.clone() };
        let (tx, handle) = start(ctx).map_err(|e| RigError::Link { name: name.into(), message: e.to_string() })?;
        self.readers.push(handle);
        self.ports.push(Port { name: name.into(), roles, tx, up: true, rx: DecoderStats::default(), send_errors: 0, line: LineStats::default() });
        self.can_input_errors.push(0);
        self.bus_errors.push(0);
        Ok(port)
    }

    pub fn stats(&self) -> RigStats {
        let mut device = self.core.stats;
        device.rx = sum_rx(&self.ports);
        device.frames_lost_on_link = self.ports.iter().map(|p| p.tx.tx_losses().frames).sum();
        let links = self
            .ports
            .iter()
            .enumerate()
            .map(|(i, p)| LinkStats {
                name: p.name.clone(),
                roles: p.roles.to_string(),
                up: p.up,
                rx: p.rx,
                send_errors: p.send_errors,
                tx_lost: p.tx.tx_losses(),
                can_input_errors: self.can_input_errors[i],
                bus_errors: self.bus_errors[i],
                line: p.line,
            })
            .collect();
        RigStats { device, links }
    }

    /// Serves until `stop` is set.
    pub fn run(&mut self, stop: &AtomicBool) -> Result<(), RigError> {
        if self.ports.is_empty() {
            return Err(RigError::NoLinks);
        }
        while !stop.load(Ordering::Relaxed) {
            self.step(self.cfg.server.idle_wait);
        }
        Ok(())
    }

    /// One iteration: due frames, free-running starts, heartbeats, then
    /// waits up to `max_wait` (or the next deadline) for input and handles it.
    pub fn step(&mut self, max_wait: Duration) {
        let now = Instant::now();
        let Rig { core, ports, .. } = self;
        core.stats.frames_lost_on_link = ports.iter().map(|p| p.tx.tx_losses().frames).sum();
        let mut out = RigOutputs { ports };
        // Send errors are counted per link and never end the rig.
        let _ = core.send_due(&mut out, now);
        let _ = core.free_run(&mut out, now);
        self.heartbeat_if_due(now);
        let mut deadline = (now + max_wait).min(self.next_heartbeat);
        if let Some(&i) = self.core.ready.front() {
            deadline = deadline.min(self.core.slots[i].ready_at);
        }
        if self.core.acq.active && !self.core.settings.trigger_on {
            deadline = deadline.min(self.core.acq.next_start.max(self.core.acq.busy_until));
        }
        match self.inputs.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
            Ok(input) => {
                self.handle(input);
                // Take what else is queued before the next deadline check,
                // sending the frames that fall due meanwhile: a burst of
                // triggers (a CAN controller's, all queued at once) must not
                // take every frame buffer while read-out frames wait.
                while let Ok(input) = self.inputs.try_recv() {
                    let Rig { core, ports, .. } = self;
                    let _ = core.send_due(&mut RigOutputs { ports }, Instant::now());
                    self.handle(input);
                }
            }
            Err(RecvTimeoutError::Timeout) | Err(RecvTimeoutError::Disconnected) => {}
        }
    }

    fn handle(&mut self, input: Input) {
        let Rig { core, ports, .. } = self;
        match input {
            Input::Request { port, request, at } => {
                // Counted here, so the count is exact whenever stats are read;
                // the reader's own reports come after the requests they count.
                ports[port].rx.frames_ok += 1;
                let roles = ports[port].roles;
                let mut out = RigOutputs { ports };
                let _ = handle_request(core, &mut out, port, roles, &request, at);
            }
            Input::RxStats { port, stats, last_error } => {
                let ok = ports[port].rx.frames_ok.max(stats.frames_ok);
                ports[port].rx = DecoderStats { frames_ok: ok, ..stats };
                core.stats.rx = sum_rx(ports);
                core.last_rx_error = last_error.or(core.last_rx_error);
                let _ = core.report_rx_drops(&mut RigOutputs { ports });
            }
            Input::CanTrigger { port, request, at } => {
                if !ports[port].roles.contains(Roles::TRIGGER) {
                    self.can_input_errors[port] += 1;
                    return;
                }
                let _ = core.can_trigger(&mut RigOutputs { ports }, request, at);
            }
            Input::CanInputError { port, code, gate_id } => {
                self.can_input_errors[port] += 1;
                let _ = core.error_event(&mut RigOutputs { ports }, code, gate_id);
            }
            Input::Bus { port, error } => {
                self.bus_errors[port] += 1;
                eprintln!("link {}: CAN {error:?}", ports[port].name);
                ports[port].tx.bus_error(error);
                let count = self.bus_errors[port];
                link_fault(core, ports, bus_error_code(error) as u32, count);
            }
            Input::Line { port, event } => {
                eprintln!("link {}: {event:?}", ports[port].name);
                ports[port].line.add(event);
                // Nothing goes to a vanished port until it is back.
                match event {
                    LineEvent::Vanished => ports[port].up = false,
                    LineEvent::Reopened => ports[port].up = true,
                    _ => {}
                }
                let count = match event {
                    LineEvent::Overrun(n) | LineEvent::Break(n) | LineEvent::Framing(n) | LineEvent::Parity(n) => n,
                    LineEvent::Vanished | LineEvent::Reopened => 1,
                };
                link_fault(core, ports, line_event_code(event) as u32, count as _);
            }
            Input::Down { port, reason } => {
                eprintln!("link {}: down: {reason}", ports[port].name);
                ports[port].up = false;
            }
        }
    }

    fn heartbeat_if_due(&mut self, now: Instant) {
        let state = (acquisition_state(&self.core), self.core.settings.trigger_on);
        if now < self.next_heartbeat && state == self.last_state {
            return;
        }
        self.last_state = state;
        self.next_heartbeat = now + self.cfg.heartbeat;
        self.heartbeats = self.heartbeats.wrapping_add(1);
        let s = &self.core.stats;
        let hb = Heartbeat {
            acquisition: state.0,
            trigger_mode_on: state.1,
            bus_state: Default::default(),
            rolling_counter: self.heartbeats,
            uptime_ms: now.saturating_duration_since(self.started).as_millis() as u64,
            errors: s.error_events + s.error_replies,
        };
        let counters = Counters { triggers: s.triggers, frames: s.frames_sent, overtriggers: s.overtriggers, drops: s.frames_dropped };
        for p in self.ports.iter_mut().filter(|p| p.up && p.roles.contains(Roles::STATUS)) {
            p.tx.heartbeat(&hb, &counters);
        }
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        self.stop_readers.store(true, Ordering::Relaxed);
        // Readers blocked on a full queue wake up when it is drained or dropped.
        while self.inputs.try_recv().is_ok() {}
        for h in self.readers.drain(..) {
            let _ = h.join();
        }
    }
}

fn acquisition_state(core: &Core) -> AcquisitionState {
    match (core.acq.active, core.settings.trigger_on) {
        (false, _) => AcquisitionState::Idle,
        (true, true) => AcquisitionState::ArmedTriggered,
        (true, false) => AcquisitionState::FreeRunning,
    }
}

/// The code a bus error has in DeviceEvent and Error events (ugcp-can.dbc).
pub fn bus_error_code(e: BusError) -> u16 {
    match e {
        BusError::ErrorFrame => 1,
        BusError::ErrorWarning => 2,
        BusError::ErrorPassive => 3,
        BusError::ErrorActive => 4,
        BusError::BusOff => 5,
        BusError::Restarted => 6,
        BusError::RxOverflow { .. } => 7,
        BusError::InterfaceDown => 8,
        BusError::InterfaceUp => 9,
        BusError::Garbage { .. } => 10,
    }
}

/// The code a line event has in LinkFault Error events (after the bus
/// errors' 1-10, protocols/ugcp.md §2).
pub fn line_event_code(e: LineEvent) -> u16 {
    match e {
        LineEvent::Overrun(_) => 11,
        LineEvent::Break(_) => 12,
        LineEvent::Framing(_) => 13,
        LineEvent::Parity(_) => 14,
        LineEvent::Vanished => 15,
        LineEvent::Reopened => 16,
    }
}

fn sum_rx(ports: &[Port]) -> DecoderStats {
    let mut t = DecoderStats::default();
    for p in ports {
        t.add(&p.rx);
    }
    t
}

/// A request from a link, checked against the link's roles: Identify and
/// Ping are always answered, a Trigger needs the trigger or control role,
/// everything else the control role.
/// A LinkFault Error event on every status link: `code` says what the
/// link saw (bus error or line event), `count` how often.
fn link_fault(core: &mut Core, ports: &mut [Port], code: u32, count: u64) {
    let e = EventRepr {
        kind: crate::protocol::EventKind::Error as u16,
        code: ErrorCode::LinkFault as u16,
        timestamp_ns: core.since_t0(Instant::now()),
        frame_id: crate::protocol::NO_REF as u64,
        gate_id: code,
        count,
    };
    core.stats.error_events += 1;
    let _ = RigOutputs { ports }.event(&e);
}

fn handle_request(core: &mut Core, out: &mut RigOutputs<'_>, port: usize, roles: Roles, r: &Request, at: Instant) -> Result<(), LinkError> {
    let allowed = match r.ty {
        msg_type::IDENTIFY | msg_type::PING => true,
        msg_type::TRIGGER => roles.intersects(Roles::TRIGGER | Roles::CONTROL),
        _ => roles.contains(Roles::CONTROL),
    };
    if !allowed {
        let m = "this link's roles do not allow this request";
        return core.error(out, Origin(port), r.seq, ErrorCode::AccessDenied, NO_FEATURE, m);
    }
    core.handle(out, Origin(port), r.version, r.ty, r.seq, &r.payload[..r.len], at)
}

/// The links of a rig as the core's outputs, routed by role.
struct RigOutputs<'a> {
    ports: &'a mut [Port],
}

impl RigOutputs<'_> {
    /// A failed send marks nothing down (the peer may come back) but is counted.
    fn count(port: &mut Port, r: Result<(), LinkError>) -> Result<(), LinkError> {
        match r {
            Err(LinkError::Stalled { .. }) => Ok(()),
            Err(e) => {
                port.send_errors += 1;
                Err(e)
            }
            Ok(()) => Ok(()),
        }
    }
}

impl Outputs for RigOutputs<'_> {
    fn reply(&mut self, origin: Origin, msg: &Message<'_>, reference: u32) -> Result<(), LinkError> {
        let Some(p) = self.ports.get_mut(origin.0).filter(|p| p.up) else {
            return Ok(());
        };
        let r = p.tx.reply(msg, reference);
        Self::count(p, r)
    }

    fn event(&mut self, event: &EventRepr) -> Result<(), LinkError> {
        for p in self.ports.iter_mut().filter(|p| p.up && p.roles.contains(Roles::STATUS)) {
            let r = p.tx.event(event);
            let _ = Self::count(p, r);
        }
        Ok(())
    }

    fn frame(&mut self, header: &FrameHeaderRepr, payload: &[u8]) -> Result<(), LinkError> {
        let mut result = Ok(());
        for p in self.ports.iter_mut().filter(|p| p.up && p.roles.contains(Roles::FRAMES)) {
            if let Err(e) = p.tx.frame(header, payload) {
                if !matches!(e, LinkError::Stalled { .. }) {
                    p.send_errors += 1;
                }
                result = Err(LinkError::Stalled { written: 0, len: payload.len() });
            }
        }
        result
    }

    fn frame_sent(&mut self, header: &FrameHeaderRepr, payload: &[u8]) {
        for p in self.ports.iter_mut().filter(|p| p.up && p.roles.contains(Roles::STATUS)) {
            p.tx.frame_sent(header, payload);
        }
    }
}
