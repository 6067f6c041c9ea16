//! The rig with a CAN link on the mock bus beside a loopback stream link:
//! triggers over CAN give frames on the stream link (byte-identical to the
//! test pattern), FrameReady/FrameStats/Heartbeat/Counters on the bus;
//! every trigger is accounted for (frames, overtriggers, errors); UGCP over
//! ISO-TP on the bus (classic and FD); bad CAN input and bus faults are
//! reported and survived; link roles are enforced.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use undique::client::{Client, ClientError, OwnedValue};
use undique::link::can::isotp::{IsoTpConfig, IsoTpSocket};
use undique::link::can::mock::{ErrorState, MockBus, MockBusConfig, MockNode};
use undique::link::can::{CanEvent, CanFrame, CanId, CanInterface};
use undique::link::loopback::DEFAULT_CAPACITY;
use undique::link::Loopback;
use undique::protocol::can::{event_kind, AcquisitionState, BusState, CanIdPlan, CanRequest, CanStatus, DeviceEvent};
use undique::protocol::message::frame_flags;
use undique::protocol::{Codec, Decoded, Decoder, ErrorCode, EventKind, EventRepr, Message, Value, NO_REF};
use undique::sensor::{GateSpec, PixelFormat};
use undique::server::rig::spec::{add_can, add_stream, LinkSpec};
use undique::server::rig::{Rig, RigConfig, RigStats, Roles};
use undique::server::{FrameSource, ServerConfig, TestPattern};

const W: usize = 8;
const H: usize = 6;
const CAN_LINK: usize = 1;

/// The rig on its own thread; stats on request.
struct Bench {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<RigStats>>,
    stats_req: mpsc::Sender<mpsc::Sender<RigStats>>,
}

impl Bench {
    fn spawn(mut rig: Rig) -> Bench {
        let stop = Arc::new(AtomicBool::new(false));
        let (stats_req, reqs) = mpsc::channel::<mpsc::Sender<RigStats>>();
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            while !flag.load(Ordering::Relaxed) {
                rig.step(Duration::from_millis(5));
                while let Ok(tx) = reqs.try_recv() {
                    let _ = tx.send(rig.stats());
                }
            }
            rig.stats()
        });
        Bench { stop, thread: Some(thread), stats_req }
    }

    fn stats(&self) -> RigStats {
        let (tx, rx) = mpsc::channel();
        self.stats_req.send(tx).unwrap();
        rx.recv_timeout(Duration::from_secs(2)).expect("the rig answers")
    }

    /// Waits until `pred` holds for the rig's stats.
    fn wait_stats(&self, what: &str, pred: impl Fn(&RigStats) -> bool) -> RigStats {
        let deadline = Instant::now() + Duration::from_secs(3);
        loop {
            let s = self.stats();
            if pred(&s) {
                return s;
            }
            assert!(Instant::now() < deadline, "timed out waiting for {what}: {s:#?}");
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

impl Drop for Bench {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let r = t.join();
            if !std::thread::panicking() {
                r.expect("the rig thread");
            }
        }
    }
}

/// The controller: a node on the bus that sends triggers and records what
/// the device reports.
struct Ctl {
    node: MockNode,
    plan: CanIdPlan,
    seen: Vec<CanStatus>,
    /// Frames on the ISO-TP response id (for the FD check).
    isotp_frames: Vec<CanFrame>,
}

impl Ctl {
    fn send(&mut self, f: &CanFrame) {
        self.node.send(f, Duration::from_millis(100)).unwrap();
    }

    fn gate(&mut self, gate_id: u16, delay_ps: u64, width_ps: u64) {
        let f = CanRequest::GateTrigger { gate_id, delay_ps, width_ps }.emit(&self.plan).unwrap();
        self.send(&f);
    }

    /// Reads the bus for up to `max`, until `pred` holds.
    fn wait(&mut self, what: &str, max: Duration, pred: impl Fn(&Ctl) -> bool) {
        let deadline = Instant::now() + max;
        while !pred(self) {
            assert!(Instant::now() < deadline, "timed out waiting for {what}; seen {:#?}", self.seen);
            self.pump(Duration::from_millis(2));
        }
    }

    fn pump(&mut self, max: Duration) {
        let deadline = Instant::now() + max;
        while let Ok(Some(e)) = self.node.recv(deadline.saturating_duration_since(Instant::now())) {
            if let CanEvent::Frame(f) = e {
                if f.id() == CanId::Standard(0x708) {
                    self.isotp_frames.push(f);
                }
                if let Some(s) = CanStatus::parse(&self.plan, &f) {
                    self.seen.push(s);
                }
            }
        }
    }

    fn events(&self) -> Vec<DeviceEvent> {
        self.seen.iter().filter_map(|s| if let CanStatus::Event(e) = s { Some(*e) } else { None }).collect()
    }

    fn errors(&self, code: ErrorCode) -> usize {
        self.events().iter().filter(|e| e.kind == event_kind::ERROR && e.code == code as u16).count()
    }

    fn bus_errors(&self, code: u16) -> usize {
        self.events().iter().filter(|e| e.kind == event_kind::BUS_ERROR && e.code == code).count()
    }
}

struct Setup {
    client: Client<Loopback>,
    ctl: Ctl,
    bus: MockBus,
    bench: Bench,
}

fn setup_with(can_spec: &str, bus_cfg: MockBusConfig, server: ServerConfig) -> Setup {
    let sources: Vec<Box<dyn FrameSource>> = vec![Box::new(TestPattern::new(W, H))];
    let mut rig = Rig::new(sources, RigConfig { server, heartbeat: Duration::from_millis(20) }).unwrap();
    let (dev_end, mut host_end) = Loopback::pair(DEFAULT_CAPACITY);
    let roles = Roles::CONTROL | Roles::FRAMES | Roles::STATUS;
    assert_eq!(add_stream(&mut rig, "loopback", roles, Box::new(dev_end), Duration::from_millis(100)).unwrap(), 0);
    let bus = MockBus::new(bus_cfg);
    let node = bus.node("controller");
    let spec = LinkSpec::parse(can_spec).unwrap();
    assert_eq!(add_can(&mut rig, "can:mock", &spec, Box::new(bus.node("device"))).unwrap(), CAN_LINK);
    host_end.io_timeout = Duration::from_millis(5);
    let mut client = Client::new(host_end);
    client.timeout = Duration::from_secs(5);
    let ctl = Ctl { node, plan: spec.can.plan, seen: Vec::new(), isotp_frames: Vec::new() };
    Setup { client, ctl, bus, bench: Bench::spawn(rig) }
}

fn setup() -> Setup {
    setup_with("can:mock", MockBusConfig::default(), ServerConfig::default())
}

fn arm(c: &mut Client<Loopback>, readout_us: &str) {
    c.arm_triggered("Mono16").unwrap();
    c.set("ExposureTime", "0").unwrap();
    c.set("UndReadoutTime", readout_us).unwrap();
}

fn expected(gate: &GateSpec) -> Vec<u8> {
    let mut p = TestPattern::new(W, H);
    let mut out = vec![0u8; p.payload_len(PixelFormat::Mono16)];
    p.render_frame(gate, &Default::default(), 0, PixelFormat::Mono16, &mut out).unwrap();
    out
}

/// Reads the client's stream until `pred` holds for its events.
fn wait_events(c: &mut Client<Loopback>, got: &mut Vec<EventRepr>, what: &str, pred: impl Fn(&[EventRepr]) -> bool) {
    let deadline = Instant::now() + Duration::from_secs(3);
    loop {
        got.extend(c.take_events());
        if pred(got) {
            return;
        }
        assert!(Instant::now() < deadline, "timed out waiting for {what}: {got:#?}");
        c.poll().unwrap();
    }
}

fn count_errors(events: &[EventRepr], code: ErrorCode) -> usize {
    events.iter().filter(|e| e.kind == EventKind::Error as u16 && e.code == code as u16).count()
}

fn gate_of(i: u64) -> (u16, GateSpec) {
    (100 + i as u16, GateSpec { delay_ps: 1_000 * i + 500, width_ps: 1_000 + 10 * i, rise_ps: 0, fall_ps: 0 })
}

#[test]
fn can_triggers_give_frames_on_the_stream_link() {
    let Setup { mut client, mut ctl, bench, .. } = setup();
    assert_eq!(client.identify().unwrap().width as usize, W);
    arm(&mut client, "0");
    const N: u64 = 50;
    for i in 0..N {
        let (id, g) = gate_of(i);
        ctl.gate(id, g.delay_ps, g.width_ps);
    }
    let mut frames = Vec::new();
    for i in 0..N {
        let f = client.recv_frame(Duration::from_secs(3)).unwrap_or_else(|e| panic!("frame {i}: {e}; {:#?}", bench.stats()));
        let (id, g) = gate_of(i);
        assert_eq!(f.header.gate_id, id as u32, "frame {i}");
        assert_eq!(f.header.gate, g, "frame {i}");
        assert_ne!(f.header.flags & frame_flags::TRIGGER_EXTERNAL, 0, "frame {i}: flags {:#x}", f.header.flags);
        assert_eq!(f.header.flags & frame_flags::FREE_RUN, 0);
        assert!(f.data == expected(&g), "frame {i}: pixels differ from the test pattern");
        if let Some((prev, ts)) = frames.last().copied() {
            assert_eq!(f.header.frame_id, prev + 1, "frame ids are consecutive");
            assert!(f.header.timestamp_ns >= ts, "timestamps do not go back");
        }
        frames.push((f.header.frame_id, f.header.timestamp_ns));
        client.recycle(f);
    }
    assert!(client.take_events().is_empty(), "no overtrigger, drop or error events");

    // On the bus: FrameReady + FrameStats for each frame, Counters reaching N.
    ctl.wait("FrameReady/FrameStats of every frame and Counters reaching N", Duration::from_secs(3), |c| {
        let stats = c.seen.iter().filter(|s| matches!(s, CanStatus::FrameStats(_))).count();
        let counted = c.seen.iter().any(|s| matches!(s, CanStatus::Counters(k) if k.triggers >= N && k.frames >= N));
        stats >= N as usize && counted
    });
    let ready: Vec<_> = ctl.seen.iter().filter_map(|s| if let CanStatus::FrameReady(r) = s { Some(*r) } else { None }).collect();
    let fstats: Vec<_> = ctl.seen.iter().filter_map(|s| if let CanStatus::FrameStats(r) = s { Some(*r) } else { None }).collect();
    assert_eq!((ready.len(), fstats.len()), (N as usize, N as usize));
    for (i, ((fid, ts), (r, s))) in frames.iter().zip(ready.iter().zip(&fstats)).enumerate() {
        assert_eq!(r.frame_id, *fid & 0xFFFF_FFFF, "FrameReady {i}");
        assert_eq!(r.timestamp_ns, ts / 1000 * 1000, "FrameReady {i}: timestamp in µs");
        assert_eq!(s.frame_id, fid & 0xFFFF, "FrameStats {i}");
        let (id, g) = gate_of(i as u64);
        assert_eq!(s.gate_id, id as u32, "FrameStats {i}");
        assert!(s.triggered && !s.free_run && !s.sweep, "FrameStats {i}: {s:?}");
        // The pattern's mean value over the frame.
        let px: Vec<u64> = expected(&g).chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]]) as u64).collect();
        let n = px.len() as u64;
        assert_eq!(s.mean_counts, (px.iter().sum::<u64>() + n / 2) / n, "FrameStats {i}: mean");
        assert_eq!(s.saturated_pixels, 0);
    }
    // Every FrameReady is followed by its FrameStats.
    let order: Vec<_> = ctl.seen.iter().filter(|s| matches!(s, CanStatus::FrameReady(_) | CanStatus::FrameStats(_))).collect();
    for pair in order.chunks(2) {
        assert!(matches!(pair, [CanStatus::FrameReady(_), CanStatus::FrameStats(_)]), "{pair:?}");
    }

    // Heartbeats keep coming, armed and triggered, with a rolling counter.
    let before = ctl.seen.len();
    ctl.wait("three heartbeats", Duration::from_secs(2), |c| {
        c.seen[before..].iter().filter(|s| matches!(s, CanStatus::Heartbeat(_))).count() >= 3
    });
    let hbs: Vec<_> = ctl.seen[before..].iter().filter_map(|s| if let CanStatus::Heartbeat(h) = s { Some(*h) } else { None }).collect();
    for w in hbs.windows(2) {
        assert_eq!(w[1].rolling_counter, w[0].rolling_counter.wrapping_add(1), "{hbs:?}");
        assert!(w[1].uptime_ms >= w[0].uptime_ms);
    }
    for h in &hbs {
        assert_eq!((h.acquisition, h.trigger_mode_on, h.bus_state, h.errors), (AcquisitionState::ArmedTriggered, true, BusState::ErrorActive, 0));
    }
    let s = bench.stats();
    assert_eq!((s.device.triggers, s.device.frames_sent, s.device.frames_dropped, s.device.overtriggers), (N, N, 0, 0), "{s:#?}");
    assert_eq!((s.links[CAN_LINK].can_input_errors, s.links[CAN_LINK].bus_errors), (0, 0));
}

#[test]
fn every_trigger_is_accounted_for() {
    let Setup { mut client, mut ctl, bench, .. } = setup();
    // Not armed: each trigger is a WrongState error, on the bus and on the stream link.
    for i in 0..5 {
        ctl.gate(10 + i, 1000, 1000);
    }
    ctl.wait("5 WrongState DeviceEvents", Duration::from_secs(3), |c| c.errors(ErrorCode::WrongState) == 5);
    let gates: Vec<u32> = ctl.events().iter().map(|e| e.gate_id).collect();
    assert_eq!(gates, [10, 11, 12, 13, 14]);
    let mut events = Vec::new();
    wait_events(&mut client, &mut events, "5 WrongState events", |e| count_errors(e, ErrorCode::WrongState) == 5);

    // Armed, but busy 1 s after each trigger: a burst overtriggers (the
    // long readout keeps this independent of how loaded the machine is).
    arm(&mut client, "1000000");
    const BURST: u16 = 10;
    for i in 0..BURST {
        ctl.gate(200 + i, 2000 + i as u64, 1000);
    }
    let f = client.recv_frame(Duration::from_secs(6)).unwrap();
    assert_eq!(f.header.gate_id, 200);
    assert_ne!(f.header.flags & frame_flags::TRIGGER_EXTERNAL, 0);
    ctl.wait("overtriggers and counters", Duration::from_secs(6), |c| {
        c.seen.iter().any(|s| matches!(s, CanStatus::Counters(k) if k.triggers == 15 && k.frames == 1 && k.overtriggers == 9))
    });
    let over: Vec<_> = ctl.events().into_iter().filter(|e| e.kind == event_kind::OVERTRIGGER).collect();
    assert_eq!(over.iter().map(|e| e.gate_id).collect::<Vec<_>>(), (201..200 + BURST as u32).collect::<Vec<_>>());
    assert_eq!(over.iter().map(|e| e.count).collect::<Vec<_>>(), (1..BURST as u64).collect::<Vec<_>>());
    wait_events(&mut client, &mut events, "9 Overtrigger events", |e| e.iter().filter(|e| e.kind == EventKind::Overtrigger as u16).count() == 9);

    let s = bench.stats().device;
    let frames = s.frames_sent + s.frames_dropped;
    assert_eq!((frames, s.overtriggers, s.error_events), (1, 9, 5), "{s:?}");
    assert_eq!(frames + s.overtriggers + s.error_events, 5 + BURST as u64);
    assert_eq!(s.triggers, 5 + BURST as u64);
}

/// One UGCP request over ISO-TP and its reply: (reference, type, payload).
fn isotp_request<C: CanInterface>(sock: &mut IsoTpSocket<C>, codec: &mut Codec, msg: &Message<'_>) -> (u32, u32, u8, Vec<u8>) {
    let (seq, bytes) = codec.encode_datagram(msg, NO_REF);
    let bytes = bytes.to_vec();
    sock.send(&bytes, Duration::from_secs(1)).unwrap();
    let reply = sock.recv(Duration::from_secs(2)).unwrap().expect("a reply over ISO-TP").to_vec();
    match Decoder::new().decode_datagram(&reply) {
        Decoded::Frame(f) => (seq, f.reference(), f.msg_type(), f.payload().to_vec()),
        Decoded::Dropped(e) => panic!("reply does not decode: {e:?}"),
    }
}

fn ugcp_over_isotp(fd: bool) {
    let (spec, bus_cfg) = if fd { ("can:mock,fd", MockBusConfig { fd: true, ..Default::default() }) } else { ("can:mock", MockBusConfig::default()) };
    let Setup { mut client, mut ctl, bus, bench } = setup_with(spec, bus_cfg, ServerConfig::default());
    let mut cfg = IsoTpConfig { tx_id: CanId::Standard(0x700), rx_id: CanId::Standard(0x708), ..IsoTpConfig::default() };
    if fd {
        cfg.fd = true;
        cfg.brs = true;
        cfg.tx_dl = 64;
    }
    let mut sock = IsoTpSocket::new(bus.node("host"), cfg).unwrap();
    let mut codec = Codec::new();

    let (seq, reference, ty, payload) = isotp_request(&mut sock, &mut codec, &Message::Identify);
    assert_eq!(reference, seq);
    match Message::parse(ty, &payload).unwrap() {
        Message::IdentifyReply(d) => {
            assert_eq!((d.width as usize, d.height as usize, d.vendor), (W, H, "Undique"));
            assert_eq!(d.table_digest, undique::protocol::table().digest());
        }
        m => panic!("{m:?}"),
    }
    let width_id = undique::protocol::table().by_name("Width").unwrap().id;
    let (seq, reference, ty, payload) = isotp_request(&mut sock, &mut codec, &Message::ReadFeature { id: width_id });
    assert_eq!(reference, seq);
    assert_eq!(Message::parse(ty, &payload).unwrap(), Message::FeatureValue { id: width_id, value: Value::Integer(W as i64) });
    let delay_id = undique::protocol::table().by_name("UndGateDelay").unwrap().id;
    let write = Message::WriteFeature { id: delay_id, value: Value::Integer(12_340) };
    let (seq, reference, ty, payload) = isotp_request(&mut sock, &mut codec, &write);
    assert_eq!(reference, seq);
    assert_eq!(Message::parse(ty, &payload).unwrap(), Message::WriteAck { id: delay_id, value: Value::Integer(12_340) });
    // The same device on the stream link.
    assert_eq!(client.get("UndGateDelay").unwrap(), OwnedValue::Integer(12_340));
    // A request the CAN link may make but the device refuses: an Error reply over ISO-TP.
    let sensor_width_id = undique::protocol::table().by_name("SensorWidth").unwrap().id;
    let bad = Message::WriteFeature { id: sensor_width_id, value: Value::Integer(3) };
    let (seq, reference, ty, payload) = isotp_request(&mut sock, &mut codec, &bad);
    assert_eq!(reference, seq);
    match Message::parse(ty, &payload).unwrap() {
        Message::Error { code, .. } => assert_eq!(code, ErrorCode::AccessDenied as u16),
        m => panic!("{m:?}"),
    }

    ctl.pump(Duration::from_millis(20));
    assert!(!ctl.isotp_frames.is_empty());
    for f in &ctl.isotp_frames {
        assert_eq!(f.is_fd(), fd, "reply frame {f:?}");
    }
    if fd {
        assert!(ctl.isotp_frames.iter().any(|f| f.data().len() == 64), "the Identify reply uses 64-byte CAN FD frames");
    }
    let s = bench.stats();
    assert_eq!((s.links[CAN_LINK].can_input_errors, s.links[CAN_LINK].bus_errors), (0, 0), "{s:#?}");
}

#[test]
fn ugcp_over_isotp_on_classic_can() {
    ugcp_over_isotp(false);
}

#[test]
fn ugcp_over_isotp_on_can_fd() {
    ugcp_over_isotp(true);
}

fn trigger_gives_a_frame(client: &mut Client<Loopback>, ctl: &mut Ctl, gate_id: u16) {
    ctl.gate(gate_id, 4000, 2000);
    let f = client.recv_frame(Duration::from_secs(3)).unwrap_or_else(|e| panic!("gate {gate_id}: {e}"));
    assert_eq!(f.header.gate_id, gate_id as u32);
    assert!(f.data == expected(&GateSpec { delay_ps: 4000, width_ps: 2000, rise_ps: 0, fall_ps: 0 }));
}

#[test]
fn bad_can_input_is_reported_and_survived() {
    let Setup { mut client, mut ctl, bench, .. } = setup();
    arm(&mut client, "0");
    let id = |raw| CanId::Standard(raw);
    ctl.send(&CanFrame::new(id(0x100), &[1, 2, 3]).unwrap());
    ctl.send(&CanFrame::new(id(0x100), &[0; 8]).unwrap());
    ctl.send(&CanFrame::new(id(0x105), &[0; 8]).unwrap());
    ctl.send(&CanFrame::new_remote(id(0x100), 8).unwrap());
    ctl.wait("four input errors", Duration::from_secs(3), |c| c.events().len() >= 4);
    let codes: Vec<(u8, u16)> = ctl.events().iter().map(|e| (e.kind, e.code)).collect();
    let e = event_kind::ERROR;
    assert_eq!(
        codes,
        [
            (e, ErrorCode::MalformedMessage as u16),
            (e, ErrorCode::OutOfRange as u16),
            (e, ErrorCode::UnknownMessage as u16),
            (e, ErrorCode::MalformedMessage as u16)
        ]
    );
    let mut events = Vec::new();
    wait_events(&mut client, &mut events, "four Error events", |e| e.iter().filter(|e| e.kind == EventKind::Error as u16).count() == 4);
    assert_eq!(bench.stats().links[CAN_LINK].can_input_errors, 4);
    trigger_gives_a_frame(&mut client, &mut ctl, 1);

    // ISO-TP: a first frame, then a consecutive frame with the wrong sequence number.
    ctl.send(&CanFrame::new(id(0x700), &[0x10, 20, 1, 2, 3, 4, 5, 6]).unwrap());
    ctl.wait("the device's flow control", Duration::from_secs(1), |c| c.isotp_frames.iter().any(|f| f.data()[0] == 0x30));
    ctl.send(&CanFrame::new(id(0x700), &[0x22, 7, 8, 9, 10, 11, 12, 13]).unwrap());
    ctl.wait("TransportError", Duration::from_secs(3), |c| c.errors(ErrorCode::TransportError) == 1);
    wait_events(&mut client, &mut events, "TransportError event", |e| count_errors(e, ErrorCode::TransportError) == 1);
    bench.wait_stats("5 input errors", |s| s.links[CAN_LINK].can_input_errors == 5);
    trigger_gives_a_frame(&mut client, &mut ctl, 2);
}

#[test]
fn bus_faults_are_reported_and_survived() {
    let Setup { mut client, mut ctl, bus, bench } = setup();
    arm(&mut client, "0");
    let link_fault = |e: &EventRepr, code: u32| e.kind == EventKind::Error as u16 && e.code == ErrorCode::LinkFault as u16 && e.gate_id == code;
    let mut events = Vec::new();

    // An error frame hits every node; the device reports it on both links.
    bus.inject_error_frame();
    ctl.wait("BUS_ERROR ErrorFrame", Duration::from_secs(3), |c| c.bus_errors(1) == 1);
    wait_events(&mut client, &mut events, "LinkFault ErrorFrame", |e| e.iter().any(|e| link_fault(e, 1)));
    assert_eq!(bench.stats().links[CAN_LINK].bus_errors, 1);
    trigger_gives_a_frame(&mut client, &mut ctl, 1);

    // The device's transmissions fail until it is error passive.
    let device = bus.node("device");
    device.fail_next_transmissions(24);
    // Reported in bus order: 12 error frames, warning, 4 more, passive, the last 8.
    ctl.wait("24 error frames, warning and passive reported", Duration::from_secs(3), |c| {
        c.bus_errors(1) >= 24 && c.bus_errors(2) >= 1 && c.bus_errors(3) >= 1
    });
    assert_eq!(device.error_state(), ErrorState::Passive, "{:?}", device.error_counters());
    wait_events(&mut client, &mut events, "LinkFault ErrorPassive", |e| e.iter().any(|e| link_fault(e, 3)));
    let s = bench.stats();
    assert!(s.links[CAN_LINK].bus_errors >= 1 + 24 + 2, "{s:#?}");
    // The heartbeat tells the bus state.
    let before = ctl.seen.len();
    ctl.wait("a heartbeat after error passive", Duration::from_secs(2), |c| {
        c.seen[before..].iter().any(|s| matches!(s, CanStatus::Heartbeat(_)))
    });
    let hb = ctl.seen[before..].iter().find_map(|s| if let CanStatus::Heartbeat(h) = s { Some(*h) } else { None }).unwrap();
    assert_eq!(hb.bus_state, BusState::ErrorPassive, "{hb:?}; device {:?}", device.error_counters());
    trigger_gives_a_frame(&mut client, &mut ctl, 2);

    // The interface goes down and comes back.
    device.set_down(true);
    wait_events(&mut client, &mut events, "LinkFault InterfaceDown", |e| e.iter().any(|e| link_fault(e, 8)));
    device.set_down(false);
    wait_events(&mut client, &mut events, "LinkFault InterfaceUp", |e| e.iter().any(|e| link_fault(e, 9)));
    ctl.wait("BUS_ERROR InterfaceUp on the bus", Duration::from_secs(3), |c| c.bus_errors(9) == 1);
    trigger_gives_a_frame(&mut client, &mut ctl, 3);
    let before = ctl.seen.len();
    ctl.wait("a heartbeat after the restart", Duration::from_secs(2), |c| {
        c.seen[before..].iter().any(|s| matches!(s, CanStatus::Heartbeat(h) if h.acquisition == AcquisitionState::ArmedTriggered))
    });
    let hb = ctl.seen[before..].iter().find_map(|s| if let CanStatus::Heartbeat(h) = s { Some(*h) } else { None }).unwrap();
    assert_eq!(hb.bus_state, BusState::ErrorActive, "{hb:?}");
    let s = bench.stats();
    assert!(s.links.iter().all(|l| l.up), "{s:#?}");
    assert_eq!(s.device.frames_sent, 3);
}

#[test]
fn roles_are_enforced() {
    let sources: Vec<Box<dyn FrameSource>> = vec![Box::new(TestPattern::new(W, H))];
    let mut rig = Rig::new(sources, RigConfig { server: ServerConfig::default(), heartbeat: Duration::from_millis(20) }).unwrap();
    let mut clients = Vec::new();
    for (name, roles) in [("full", Roles::CONTROL | Roles::FRAMES | Roles::STATUS), ("frames-only", Roles::FRAMES)] {
        let (dev_end, mut host_end) = Loopback::pair(DEFAULT_CAPACITY);
        add_stream(&mut rig, name, roles, Box::new(dev_end), Duration::from_millis(100)).unwrap();
        host_end.io_timeout = Duration::from_millis(5);
        let mut c = Client::new(host_end);
        c.timeout = Duration::from_secs(3);
        clients.push(c);
    }
    let bus = MockBus::new(MockBusConfig::default());
    let node = bus.node("controller");
    let spec = LinkSpec::parse("can:mock,roles=control+status").unwrap();
    assert_eq!(add_can(&mut rig, "can:mock", &spec, Box::new(bus.node("device"))).unwrap(), 2);
    // Frames cannot go on CAN.
    let framed = LinkSpec::parse("can:mock,roles=frames");
    assert!(framed.is_err());
    let bench = Bench::spawn(rig);
    let mut ctl = Ctl { node, plan: spec.can.plan, seen: Vec::new(), isotp_frames: Vec::new() };
    let (full, frames_only) = clients.split_at_mut(1);
    let (full, frames_only) = (&mut full[0], &mut frames_only[0]);

    // A frames-only link may identify, not write or trigger.
    assert_eq!(frames_only.identify().unwrap().width as usize, W);
    let code = |e: ClientError| match e {
        ClientError::Device { code, .. } => ErrorCode::from_u16(code),
        e => panic!("{e}"),
    };
    assert_eq!(code(frames_only.set("UndGateDelay", "1000").unwrap_err()), Some(ErrorCode::AccessDenied));
    assert_eq!(code(frames_only.get("Width").unwrap_err()), Some(ErrorCode::AccessDenied));
    assert_eq!(code(frames_only.execute("AcquisitionStart").unwrap_err()), Some(ErrorCode::AccessDenied));

    arm(full, "0");
    // Triggers on a CAN link without the trigger role are ignored, and counted.
    for i in 0..3 {
        ctl.gate(i, 1000, 1000);
    }
    bench.wait_stats("3 ignored triggers", |s| s.links[2].can_input_errors == 3);
    assert_eq!(bench.stats().device.triggers, 0);
    // A Trigger message on the frames-only link is refused.
    let g = GateSpec { delay_ps: 1000, width_ps: 1000, rise_ps: 0, fall_ps: 0 };
    let seq = frames_only.trigger(7, g).unwrap();
    let deadline = Instant::now() + Duration::from_secs(3);
    let refused = loop {
        let errs = frames_only.take_unsolicited_errors();
        if let Some((r, e)) = errs.into_iter().next() {
            break (r, code(e));
        }
        assert!(Instant::now() < deadline, "no reply to the refused Trigger");
        frames_only.poll().unwrap();
    };
    assert_eq!(refused, (seq, Some(ErrorCode::AccessDenied)));
    // The full link triggers; both frames links get the frame.
    let f = full.trigger_and_wait(8, g, Duration::from_secs(3)).unwrap();
    assert_eq!(f.header.gate_id, 8);
    let f2 = frames_only.recv_frame(Duration::from_secs(3)).unwrap();
    assert_eq!((f2.header.frame_id, f2.header.gate_id), (f.header.frame_id, 8));
    assert!(f2.data == f.data && f.data == expected(&g));
    // No events reach the frames-only link (no status role); the full link has none either.
    frames_only.drain_for(Duration::from_millis(30)).unwrap();
    assert!(frames_only.take_events().is_empty());
    // The CAN link has the status role: FrameReady for the frame.
    ctl.wait("FrameReady on the bus", Duration::from_secs(2), |c| c.seen.iter().any(|s| matches!(s, CanStatus::FrameReady(r) if r.frame_id == f.header.frame_id)));
    let s = bench.stats();
    assert_eq!((s.device.triggers, s.device.frames_sent), (1, 1), "{s:#?}");
}
