//! `protocols/ugcp-can.dbc` against the Rust packing of `protocol::can`:
//! a small DBC reader (BO_, SG_, VAL_ lines), then, for every message and
//! signal the DBC declares, the bits, factor, id and DLC that
//! `CanRequest::emit`/`parse` and `CanStatus::emit`/`parse` use. A DBC
//! message, signal or value table that this test does not map fails it.

use proptest::prelude::*;
use std::collections::BTreeMap;
use undique::link::can::{CanFrame, CanId};
use undique::protocol::can::{
    event_kind, offset, AcquisitionState, BusState, CanIdPlan, CanRequest, CanStatus, Counters, DeviceEvent, FrameReady, FrameStats, Heartbeat, SWEEP_NEXT,
};
use undique::server::rig::can::CanLinkConfig;

const DBC: &str = include_str!("../protocols/ugcp-can.dbc");

#[derive(Clone, Debug)]
struct Signal {
    name: String,
    start: u32,
    len: u32,
    factor: u64,
    min: u64,
    max: u64,
    unit: String,
}

impl Signal {
    /// The raw value of a physical value (offset 0, integer factor: checked on parsing).
    fn raw(&self, phys: u64) -> u64 {
        assert_eq!(phys % self.factor, 0, "{}: {phys} is not a multiple of the factor {}", self.name, self.factor);
        phys / self.factor
    }

    fn extract(&self, word: u64) -> u64 {
        (word >> self.start) & mask(self.len)
    }

    fn raw_min(&self) -> u64 {
        self.min.div_ceil(self.factor)
    }

    fn raw_max(&self) -> u64 {
        self.max / self.factor
    }
}

#[derive(Clone, Debug)]
struct Message {
    id: u32,
    name: String,
    dlc: usize,
    signals: Vec<Signal>,
}

fn mask(len: u32) -> u64 {
    if len >= 64 {
        u64::MAX
    } else {
        (1 << len) - 1
    }
}

fn number(s: &str, what: &str, line: &str) -> u64 {
    s.trim().parse().unwrap_or_else(|_| panic!("DBC: {what} `{s}` is not a whole number in `{line}`"))
}

/// `BO_ 256 GateTrigger: 8 Controller`, ` SG_ Name : 0|32@1+ (1,0) [0|4294967295] "ps" Emulator`,
/// `VAL_ 400 BusState 0 "ErrorActive" 1 "ErrorWarning" ;`.
/// `VAL_` tables: (message id, signal, (value, name) pairs).
type ValueTables = Vec<(u32, String, Vec<(u64, String)>)>;

fn parse_dbc(text: &str) -> (Vec<Message>, ValueTables) {
    let mut msgs: Vec<Message> = Vec::new();
    let mut vals = Vec::new();
    for line in text.lines() {
        let t = line.trim();
        if let Some(rest) = t.strip_prefix("BO_ ") {
            let (head, tail) = rest.split_once(':').unwrap_or_else(|| panic!("DBC: no `:` in `{line}`"));
            let mut h = head.split_whitespace();
            let id = number(h.next().expect("id"), "message id", line) as u32;
            let name = h.next().unwrap_or_else(|| panic!("DBC: no name in `{line}`")).to_string();
            let dlc = number(tail.split_whitespace().next().expect("DLC"), "DLC", line) as usize;
            msgs.push(Message { id, name, dlc, signals: Vec::new() });
        } else if let Some(rest) = t.strip_prefix("SG_ ") {
            let m = msgs.last_mut().unwrap_or_else(|| panic!("DBC: signal before any message: `{line}`"));
            let (name, spec) = rest.split_once(':').unwrap_or_else(|| panic!("DBC: no `:` in `{line}`"));
            let name = name.trim();
            assert!(!name.contains(' '), "DBC: multiplexed signals are not expected: `{line}`");
            let spec = spec.trim();
            let (layout, spec) = spec.split_once(' ').expect("layout");
            let (start, rest) = layout.split_once('|').unwrap_or_else(|| panic!("DBC: bad layout in `{line}`"));
            let (len, order) = rest.split_once('@').unwrap_or_else(|| panic!("DBC: bad layout in `{line}`"));
            assert_eq!(order, "1+", "DBC: {name}: the Rust packing is little-endian unsigned only (`@1+`), got `@{order}`");
            let spec = spec.trim();
            let (fo, spec) = spec.strip_prefix('(').and_then(|s| s.split_once(')')).unwrap_or_else(|| panic!("DBC: no (factor,offset) in `{line}`"));
            let (factor, off) = fo.split_once(',').expect("factor,offset");
            let offset: f64 = off.trim().parse().expect("offset");
            assert_eq!(offset, 0.0, "DBC: {name}: offsets other than 0 are not mapped");
            let factor = number(factor, "factor (an integer factor is mapped)", line);
            assert!(factor >= 1);
            let (mm, spec) = spec.trim().strip_prefix('[').and_then(|s| s.split_once(']')).unwrap_or_else(|| panic!("DBC: no [min|max] in `{line}`"));
            let (min, max) = mm.split_once('|').expect("min|max");
            let unit = spec.trim().strip_prefix('"').and_then(|s| s.split_once('"')).map(|(u, _)| u.to_string()).unwrap_or_else(|| panic!("DBC: no unit in `{line}`"));
            m.signals.push(Signal {
                name: name.to_string(),
                start: number(start, "start bit", line) as u32,
                len: number(len, "length", line) as u32,
                factor,
                min: number(min, "minimum", line),
                max: number(max, "maximum", line),
                unit,
            });
        } else if let Some(rest) = t.strip_prefix("VAL_ ") {
            let rest = rest.trim_end_matches(';').trim();
            let mut it = rest.splitn(3, ' ');
            let id = number(it.next().expect("id"), "VAL_ id", line) as u32;
            let sig = it.next().expect("signal").to_string();
            let mut pairs = Vec::new();
            let mut body = it.next().unwrap_or("").trim();
            while !body.is_empty() {
                let (n, r) = body.split_once(' ').expect("value");
                let r = r.trim_start().strip_prefix('"').expect("quoted name");
                let (label, r) = r.split_once('"').expect("closing quote");
                pairs.push((number(n, "value", line), label.to_string()));
                body = r.trim();
            }
            vals.push((id, sig, pairs));
        }
    }
    (msgs, vals)
}

fn dbc() -> (Vec<Message>, ValueTables) {
    let (m, v) = parse_dbc(DBC);
    assert!(m.len() >= 9, "the DBC reader found only {} messages", m.len());
    (m, v)
}

/// Physical values (DBC units) of a message's signals.
type Values = BTreeMap<String, u64>;

/// How the Rust side maps each DBC message: the id offset of the default
/// plan and the signals its Rust packing carries.
const MAPPED: &[(&str, u32, &[&str])] = &[
    ("GateTrigger", offset::GATE_TRIGGER, &["GateDelay", "GateWidth", "GateId"]),
    ("SweepTrigger", offset::SWEEP_TRIGGER, &["SweepStep"]),
    ("FrameReady", offset::FRAME_READY, &["FrameId", "Timestamp"]),
    ("FrameStats", offset::FRAME_STATS, &["FrameIdLow", "MeanCounts", "SaturatedPixels", "GateId", "Triggered", "FreeRun", "Sweep", "AnySaturated"]),
    ("Heartbeat", offset::HEARTBEAT, &["AcquisitionState", "TriggerMode", "BusState", "RollingCounter", "Uptime", "ErrorCount"]),
    ("Counters", offset::COUNTERS, &["Triggers", "Frames", "Overtriggers", "Drops"]),
    ("DeviceEvent", offset::DEVICE_EVENT, &["EventKind", "Code", "GateId", "Count"]),
    // ISO-TP: whole frames that the transport fills, not signals of this module.
    ("UgcpRequest", offset::ISOTP_REQUEST, &["IsoTpPdu"]),
    ("UgcpResponse", offset::ISOTP_RESPONSE, &["IsoTpPdu"]),
];

fn is_transport(msg: &str) -> bool {
    matches!(msg, "UgcpRequest" | "UgcpResponse")
}

/// Derived signals follow what they are derived from (FrameStats'
/// AnySaturated is `SaturatedPixels > 0`; setting it sets SaturatedPixels).
fn normalize(msg: &str, driver: Option<&str>, v: &mut Values) {
    if msg == "FrameStats" {
        if driver == Some("AnySaturated") {
            let sat = if v["AnySaturated"] == 1 { v["SaturatedPixels"].max(1) } else { 0 };
            v.insert("SaturatedPixels".into(), sat);
        }
        let any = (v["SaturatedPixels"] > 0) as u64;
        v.insert("AnySaturated".into(), any);
    }
}

fn acquisition(v: u64) -> AcquisitionState {
    match v {
        0 => AcquisitionState::Idle,
        1 => AcquisitionState::ArmedTriggered,
        2 => AcquisitionState::FreeRunning,
        _ => panic!("AcquisitionState {v}"),
    }
}

fn bus_state(v: u64) -> BusState {
    match v {
        0 => BusState::ErrorActive,
        1 => BusState::ErrorWarning,
        2 => BusState::ErrorPassive,
        _ => panic!("BusState {v}"),
    }
}

/// The Rust frame for these physical values.
fn build(msg: &str, v: &Values) -> CanFrame {
    let plan = CanIdPlan::default();
    let g = |s: &str| *v.get(s).unwrap_or_else(|| panic!("{msg}.{s} has no value"));
    let status = |s: CanStatus| s.emit(&plan).expect("status frame");
    match msg {
        "GateTrigger" => CanRequest::GateTrigger { gate_id: g("GateId") as u16, delay_ps: g("GateDelay"), width_ps: g("GateWidth") }.emit(&plan).unwrap(),
        "SweepTrigger" => {
            let s = g("SweepStep");
            CanRequest::SweepTrigger { step: (s != SWEEP_NEXT as u64).then_some(s as u32) }.emit(&plan).unwrap()
        }
        "FrameReady" => status(CanStatus::FrameReady(FrameReady { frame_id: g("FrameId"), timestamp_ns: g("Timestamp") * 1000 })),
        "FrameStats" => status(CanStatus::FrameStats(FrameStats {
            frame_id: g("FrameIdLow"),
            mean_counts: g("MeanCounts"),
            saturated_pixels: g("SaturatedPixels"),
            gate_id: g("GateId") as u32,
            triggered: g("Triggered") == 1,
            free_run: g("FreeRun") == 1,
            sweep: g("Sweep") == 1,
        })),
        "Heartbeat" => status(CanStatus::Heartbeat(Heartbeat {
            acquisition: acquisition(g("AcquisitionState")),
            trigger_mode_on: g("TriggerMode") == 1,
            bus_state: bus_state(g("BusState")),
            rolling_counter: g("RollingCounter") as u8,
            uptime_ms: g("Uptime"),
            errors: g("ErrorCount"),
        })),
        "Counters" => status(CanStatus::Counters(Counters { triggers: g("Triggers"), frames: g("Frames"), overtriggers: g("Overtriggers"), drops: g("Drops") })),
        "DeviceEvent" => status(CanStatus::Event(DeviceEvent { kind: g("EventKind") as u8, code: g("Code") as u16, gate_id: g("GateId") as u32, count: g("Count") })),
        other => panic!("no Rust packing for {other}"),
    }
}

/// The physical values the Rust parser reads back from `f`.
fn read(msg: &str, f: &CanFrame) -> Values {
    let plan = CanIdPlan::default();
    let mut v = Values::new();
    let mut put = |k: &str, x: u64| {
        v.insert(k.to_string(), x);
    };
    if matches!(msg, "GateTrigger" | "SweepTrigger") {
        match CanRequest::parse(&plan, f).expect("a valid request").expect("a request of the plan") {
            CanRequest::GateTrigger { gate_id, delay_ps, width_ps } => {
                put("GateId", gate_id as u64);
                put("GateDelay", delay_ps);
                put("GateWidth", width_ps);
            }
            CanRequest::SweepTrigger { step } => put("SweepStep", step.map_or(SWEEP_NEXT as u64, |s| s as u64)),
        }
        return v;
    }
    match CanStatus::parse(&plan, f).unwrap_or_else(|| panic!("{msg}: CanStatus::parse refused {f:?}")) {
        CanStatus::FrameReady(r) => {
            put("FrameId", r.frame_id);
            assert_eq!(r.timestamp_ns % 1000, 0);
            put("Timestamp", r.timestamp_ns / 1000);
        }
        CanStatus::FrameStats(s) => {
            put("FrameIdLow", s.frame_id);
            put("MeanCounts", s.mean_counts);
            put("SaturatedPixels", s.saturated_pixels);
            put("GateId", s.gate_id as u64);
            put("Triggered", s.triggered as u64);
            put("FreeRun", s.free_run as u64);
            put("Sweep", s.sweep as u64);
            // Not a field of FrameStats: the parser derives nothing from it,
            // so take it from SaturatedPixels (its bit is checked on the frame).
            put("AnySaturated", (s.saturated_pixels > 0) as u64);
        }
        CanStatus::Heartbeat(h) => {
            put("AcquisitionState", h.acquisition as u64);
            put("TriggerMode", h.trigger_mode_on as u64);
            put("BusState", h.bus_state as u64);
            put("RollingCounter", h.rolling_counter as u64);
            put("Uptime", h.uptime_ms);
            put("ErrorCount", h.errors);
        }
        CanStatus::Counters(c) => {
            put("Triggers", c.triggers);
            put("Frames", c.frames);
            put("Overtriggers", c.overtriggers);
            put("Drops", c.drops);
        }
        CanStatus::Event(e) => {
            put("EventKind", e.kind as u64);
            put("Code", e.code as u64);
            put("GateId", e.gate_id as u64);
            put("Count", e.count);
        }
    }
    v
}

/// Baseline values: each signal at its DBC minimum.
fn baseline(m: &Message) -> Values {
    let mut v: Values = m.signals.iter().map(|s| (s.name.clone(), s.raw_min() * s.factor)).collect();
    normalize(&m.name, None, &mut v);
    v
}

/// The frame has the DBC's id and DLC, each signal's bits hold value/factor,
/// bits outside every signal are 0, and the parser gives the values back.
fn check_frame(m: &Message, v: &Values, f: &CanFrame, what: &str) {
    assert_eq!(f.id(), CanId::Standard(m.id as u16), "{what}: id");
    assert_eq!(f.data().len(), m.dlc, "{what}: DLC");
    let mut b = [0u8; 8];
    b[..f.data().len()].copy_from_slice(f.data());
    let word = u64::from_le_bytes(b);
    let mut covered = 0u64;
    for s in &m.signals {
        let want = s.raw(v[&s.name]);
        assert_eq!(s.extract(word), want, "{what}: {}.{} at {}|{} (factor {}) in {f:?}", m.name, s.name, s.start, s.len, s.factor);
        covered |= mask(s.len) << s.start;
    }
    assert_eq!(word & !covered, 0, "{what}: bits outside every signal are set in {f:?}");
    assert_eq!(&read(&m.name, f), v, "{what}: the parser's values");
}

#[test]
fn every_dbc_message_and_signal_is_mapped_and_the_layout_is_sound() {
    let (msgs, _) = dbc();
    let plan = CanIdPlan::default();
    for m in &msgs {
        let (_, off, sigs) = MAPPED.iter().find(|(n, ..)| *n == m.name).unwrap_or_else(|| panic!("DBC message {} is not mapped by this test", m.name));
        assert_eq!(plan.id(*off).unwrap(), CanId::Standard(m.id as u16), "{}: DBC id {:#X} against the default plan", m.name, m.id);
        assert!(m.dlc <= 8, "{}: DLC {}", m.name, m.dlc);
        for s in &m.signals {
            assert!(sigs.contains(&s.name.as_str()), "DBC signal {}.{} is not mapped by this test", m.name, s.name);
            assert!(s.start + s.len <= 8 * m.dlc as u32, "{}.{} runs past the DLC", m.name, s.name);
            assert!(s.raw_max() <= mask(s.len), "{}.{}: maximum {} does not fit {} bits at factor {}", m.name, s.name, s.max, s.len, s.factor);
            assert!(s.min <= s.max);
            let overlap = m.signals.iter().filter(|o| o.name != s.name).find(|o| o.start < s.start + s.len && s.start < o.start + o.len);
            assert!(overlap.is_none(), "{}.{} overlaps {:?}", m.name, s.name, overlap.map(|o| &o.name));
        }
        for want in *sigs {
            assert!(m.signals.iter().any(|s| s.name == *want), "{}.{want} is mapped but not in the DBC", m.name);
        }
    }
    for (name, ..) in MAPPED {
        assert!(msgs.iter().any(|m| m.name == *name), "{name} is mapped but not in the DBC");
    }
    // Units the Rust side converts: GateDelay/GateWidth in ps, Timestamp in us, Uptime in ms.
    let unit = |m: &str, s: &str| msgs.iter().find(|x| x.name == m).and_then(|x| x.signals.iter().find(|y| y.name == s)).map(|y| y.unit.clone());
    assert_eq!(unit("GateTrigger", "GateDelay").as_deref(), Some("ps"));
    assert_eq!(unit("GateTrigger", "GateWidth").as_deref(), Some("ps"));
    assert_eq!(unit("FrameReady", "Timestamp").as_deref(), Some("us"));
    assert_eq!(unit("Heartbeat", "Uptime").as_deref(), Some("ms"));
}

#[test]
fn each_signal_alone_sits_at_the_dbc_bits_with_the_dbc_factor() {
    let (msgs, _) = dbc();
    let mut checked = 0;
    for m in msgs.iter().filter(|m| !is_transport(&m.name)) {
        let base = baseline(m);
        check_frame(m, &base, &build(&m.name, &base), &format!("{} at its minimum", m.name));
        for s in &m.signals {
            let (lo, hi) = (s.raw_min(), s.raw_max());
            // The extremes, a walking one and an alternating pattern, within the DBC range.
            let mut raws = vec![lo, hi, lo.max(1).min(hi), (hi / 2).max(lo), (0x5555_5555_5555_5555 & mask(s.len)).clamp(lo, hi)];
            raws.extend((0..s.len).map(|b| (1u64 << b).clamp(lo, hi)));
            for raw in raws {
                let mut v = base.clone();
                v.insert(s.name.clone(), raw * s.factor);
                normalize(&m.name, Some(&s.name), &mut v);
                let f = build(&m.name, &v);
                check_frame(m, &v, &f, &format!("{}.{} = {}", m.name, s.name, raw * s.factor));
            }
            checked += 1;
        }
    }
    assert_eq!(checked, MAPPED.iter().filter(|(n, ..)| !is_transport(n)).map(|(_, _, s)| s.len()).sum::<usize>());
}

#[test]
fn the_isotp_messages_are_the_transports_ids_and_not_requests_or_status() {
    let (msgs, _) = dbc();
    let plan = CanIdPlan::default();
    let iso = CanLinkConfig::default().isotp().unwrap();
    for m in msgs.iter().filter(|m| is_transport(&m.name)) {
        let id = CanId::Standard(m.id as u16);
        let want = if m.name == "UgcpRequest" { iso.rx_id } else { iso.tx_id };
        assert_eq!(id, want, "{}: the device's ISO-TP id", m.name);
        assert_eq!(m.dlc, iso.tx_dl, "{}: ISO-TP frame length", m.name);
        let [s] = m.signals.as_slice() else { panic!("{}: one PDU signal", m.name) };
        assert_eq!((s.start, s.len, s.factor), (0, 64, 1), "{}.{}: the whole frame", m.name, s.name);
        let f = CanFrame::new(id, &[0x02, 0x11, 0x22, 0, 0, 0, 0, 0]).unwrap();
        assert_eq!(CanRequest::parse(&plan, &f), Ok(None), "{}: left to ISO-TP", m.name);
        assert_eq!(CanStatus::parse(&plan, &f), None, "{}: not a status message", m.name);
    }
}

#[test]
fn value_tables_match_the_rust_enums() {
    let (msgs, vals) = dbc();
    let name_of = |id: u32| msgs.iter().find(|m| m.id == id).map(|m| m.name.clone()).unwrap_or_default();
    for (id, sig, pairs) in &vals {
        let rust: Vec<(u64, &str)> = match (name_of(*id).as_str(), sig.as_str()) {
            ("SweepTrigger", "SweepStep") => vec![(SWEEP_NEXT as u64, "Next")],
            ("Heartbeat", "AcquisitionState") => vec![
                (AcquisitionState::Idle as u64, "Idle"),
                (AcquisitionState::ArmedTriggered as u64, "ArmedTriggered"),
                (AcquisitionState::FreeRunning as u64, "FreeRunning"),
            ],
            ("Heartbeat", "TriggerMode") => vec![(0, "Off"), (1, "On")],
            ("Heartbeat", "BusState") => vec![
                (BusState::ErrorActive as u64, "ErrorActive"),
                (BusState::ErrorWarning as u64, "ErrorWarning"),
                (BusState::ErrorPassive as u64, "ErrorPassive"),
            ],
            ("DeviceEvent", "EventKind") => vec![
                (event_kind::OVERTRIGGER as u64, "Overtrigger"),
                (event_kind::FRAME_DROPPED as u64, "FrameDropped"),
                (event_kind::ERROR as u64, "Error"),
                (event_kind::ACQUISITION_END as u64, "AcquisitionEnd"),
                (event_kind::BUS_ERROR as u64, "BusError"),
            ],
            (m, s) => panic!("DBC value table {m}.{s} is not mapped by this test"),
        };
        let dbc: Vec<(u64, &str)> = pairs.iter().map(|(v, n)| (*v, n.as_str())).collect();
        assert_eq!(dbc, rust, "value table {}.{sig}", name_of(*id));
        // A round trip of every named value.
        let m = msgs.iter().find(|m| m.id == *id).unwrap();
        for (v, _) in &dbc {
            let mut vs = baseline(m);
            vs.insert(sig.clone(), *v);
            check_frame(m, &vs, &build(&m.name, &vs), &format!("{}.{sig} = {v}", m.name));
        }
    }
    assert_eq!(vals.len(), 5, "value tables read");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    /// Random in-range values for every signal of every message: the bits
    /// are the DBC's and the parser gives the values back.
    #[test]
    fn random_values_round_trip(seeds in prop::collection::vec(any::<u64>(), 8)) {
        let (msgs, _) = dbc();
        for m in msgs.iter().filter(|m| !is_transport(&m.name)) {
            let mut v = Values::new();
            for (s, seed) in m.signals.iter().zip(seeds.iter().cycle()) {
                let (lo, hi) = (s.raw_min(), s.raw_max());
                let raw = lo + seed % (hi - lo).saturating_add(1).max(1);
                v.insert(s.name.clone(), raw.min(hi) * s.factor);
            }
            normalize(&m.name, None, &mut v);
            let f = build(&m.name, &v);
            check_frame(m, &v, &f, &format!("{} with {v:?}", m.name));
        }
    }
}
