//! The protocol end to end over the in-process loopback link, with the
//! synthetic test pattern as the frame source: features, triggers, sweeps,
//! free-running, overtrigger, scene switching, and the robustness list
//! (garbage, truncated and oversized frames, wrong CRC, unknown message,
//! out-of-range value) — each answered by an error reply or a counted drop,
//! after which the session goes on.

mod protocol_common;
use protocol_common as common;
use std::time::Duration;
use undique::client::{Client, OwnedValue};
use undique::link::Loopback;
use undique::protocol::{ErrorCode, EventKind};
use undique::sensor::{GateSpec, PixelFormat};
use undique::server::harness::{spawn_loopback, ServerThread};
use undique::server::{FrameSource, ServerConfig, TestPattern};

fn start(scenes: Vec<Box<dyn FrameSource>>) -> (ServerThread, Client<Loopback>) {
    let (server, mut end) = spawn_loopback(scenes, ServerConfig::default()).unwrap();
    end.io_timeout = Duration::from_millis(5);
    let mut client = Client::new(end);
    client.timeout = Duration::from_secs(5);
    (server, client)
}

fn pattern(w: usize, h: usize) -> Vec<Box<dyn FrameSource>> {
    vec![Box::new(TestPattern::new(w, h))]
}

fn expected(w: usize, h: usize, gate: &GateSpec, fmt: PixelFormat) -> Vec<u8> {
    let mut p = TestPattern::new(w, h);
    let mut out = vec![0u8; w * h * fmt.bytes_per_pixel()];
    p.render_frame(gate, &Default::default(), 0, fmt, &mut out).unwrap();
    out
}

use common::device_code;

#[test]
fn identify_and_features() {
    let (_server, mut c) = start(pattern(32, 16));
    let id = c.identify().unwrap();
    assert_eq!((id.width, id.height, id.version), (32, 16, (1, 2)));
    assert_eq!(id.table_digest, undique::protocol::table().digest());
    assert_eq!(c.get("Width").unwrap(), OwnedValue::Integer(32));
    assert_eq!(c.get("DeviceVendorName").unwrap(), OwnedValue::String("Undique".into()));
    assert_eq!(c.get_display("PixelFormat").unwrap(), "Mono16");
    assert_eq!(c.set("PixelFormat", "Mono8").unwrap(), OwnedValue::Enumeration(0x0108_0001));
    assert_eq!(c.get("PayloadSize").unwrap(), OwnedValue::Integer(32 * 16));
    assert_eq!(c.set("UndGateDelay", "12_000").unwrap(), OwnedValue::Integer(12_000));
    // Every readable feature of the table can be read.
    for f in &undique::protocol::table().features {
        if f.access.readable() {
            let v = c.get(&f.name).unwrap_or_else(|e| panic!("{}: {e}", f.name));
            f.check(&v.as_value()).unwrap_or_else(|e| panic!("{} reads back invalid: {e}", f.name));
        }
    }
    c.ping(77).unwrap();
}

#[test]
fn triggered_frames_match_the_source() {
    let (server, mut c) = start(pattern(24, 20));
    c.arm_triggered("Mono16").unwrap();
    c.set("ExposureTime", "0").unwrap();
    c.set("UndReadoutTime", "0").unwrap();
    let mut last = None;
    for i in 0..50u32 {
        let gate = GateSpec { delay_ps: 1000 * i as u64, width_ps: 500 + 100 * i as u64, rise_ps: i, fall_ps: 2 * i };
        let f = c.trigger_and_wait(i, gate, Duration::from_secs(5)).unwrap();
        assert_eq!(f.header.gate, gate);
        assert_eq!(f.data, expected(24, 20, &gate, PixelFormat::Mono16));
        if let Some((id, ts)) = last {
            assert!(f.header.frame_id > id && f.header.timestamp_ns > ts);
        }
        last = Some((f.header.frame_id, f.header.timestamp_ns));
        c.recycle(f);
    }
    let stats = server.stop().unwrap();
    assert_eq!(stats.frames_sent, 50);
    assert_eq!(stats.frames_dropped, 0);
}

#[test]
fn pixel_formats() {
    let (_server, mut c) = start(pattern(8, 8));
    for fmt in [("Mono8", PixelFormat::Mono8), ("Mono12", PixelFormat::Mono12), ("UndFloat32", PixelFormat::Float32), ("Coord3D_C16", PixelFormat::Coord3dC16)] {
        c.arm_triggered(fmt.0).unwrap();
        let gate = GateSpec { delay_ps: 4000, width_ps: 2000, rise_ps: 0, fall_ps: 0 };
        let f = c.trigger_and_wait(1, gate, Duration::from_secs(5)).unwrap();
        assert_eq!(f.data, expected(8, 8, &gate, fmt.1), "{}", fmt.0);
    }
}

#[test]
fn software_trigger_and_sweep() {
    let (_server, mut c) = start(pattern(8, 4));
    c.set("UndGateSweepFirstDelay", "10000").unwrap();
    c.set("UndGateSweepLastDelay", "0").unwrap();
    c.set("UndGateSweepSteps", "3").unwrap();
    c.set("UndGateSweepEnable", "true").unwrap();
    c.arm_triggered("Mono16").unwrap();
    let mut delays = Vec::new();
    for _ in 0..4 {
        c.execute("TriggerSoftware").unwrap();
        let f = c.recv_frame(Duration::from_secs(5)).unwrap();
        delays.push(f.header.gate.delay_ps);
    }
    assert_eq!(delays, [10000, 5000, 0, 10000]);
    // The client-side sweep uses Trigger messages.
    let mut got = Vec::new();
    c.sweep(0, 3000, 4, 500, |f| {
        got.push((f.header.gate_id, f.header.gate.delay_ps));
        Ok(())
    })
    .unwrap();
    assert_eq!(got, [(0, 0), (1, 1000), (2, 2000), (3, 3000)]);
}

#[test]
fn overtrigger_gives_an_event_not_a_silent_drop() {
    let (server, mut c) = start(pattern(8, 8));
    c.arm_triggered("Mono16").unwrap();
    c.set("ExposureTime", "0").unwrap();
    c.set("UndReadoutTime", "200000").unwrap(); // 200 ms busy per frame
    let gate = GateSpec { delay_ps: 0, width_ps: 1000, rise_ps: 0, fall_ps: 0 };
    c.trigger(1, gate).unwrap();
    c.trigger(2, gate).unwrap();
    let f = c.recv_frame(Duration::from_secs(5)).unwrap();
    assert_eq!(f.header.gate_id, 1);
    let ev = c.take_events();
    assert!(ev.iter().any(|e| e.kind == EventKind::Overtrigger as u16 && e.gate_id == 2 && e.count == 1), "{ev:?}");
    assert_eq!(c.get("UndOvertriggerCount").unwrap(), OwnedValue::Integer(1));
    drop(c);
    assert_eq!(server.stop().unwrap().overtriggers, 1);
}

#[test]
fn free_running_multi_frame() {
    let (_server, mut c) = start(pattern(8, 8));
    c.set("AcquisitionMode", "MultiFrame").unwrap();
    c.set("AcquisitionFrameCount", "5").unwrap();
    c.set("AcquisitionFrameRate", "1000").unwrap();
    c.set("ExposureTime", "10").unwrap();
    c.set("UndReadoutTime", "10").unwrap();
    c.execute("AcquisitionStart").unwrap();
    let mut ts = Vec::new();
    for _ in 0..5 {
        let f = c.recv_frame(Duration::from_secs(5)).unwrap();
        ts.push(f.header.timestamp_ns);
    }
    // 1 kHz schedule: timestamps at least one period apart (exactly one
    // while the host keeps up; no timing is asserted beyond that).
    for w in ts.windows(2) {
        assert!(w[1] - w[0] >= 1_000_000, "{ts:?}");
    }
    c.drain_for(Duration::from_millis(50)).unwrap();
    assert!(c.take_events().iter().any(|e| e.kind == EventKind::AcquisitionEnd as u16 && e.count == 5));
    assert_eq!(c.get("AcquisitionStatus").unwrap(), OwnedValue::Boolean(false));
    assert!(c.try_frame().is_none());
}

#[test]
fn scene_switch() {
    let (_server, mut c) = start(vec![Box::new(TestPattern::new(8, 8)), Box::new(TestPattern::new(16, 4))]);
    assert_eq!(c.get("UndSceneCount").unwrap(), OwnedValue::Integer(2));
    c.arm_triggered("Mono8").unwrap();
    c.set("UndSceneSelector", "1").unwrap();
    assert_eq!(c.get("Width").unwrap(), OwnedValue::Integer(16));
    assert_eq!(c.get("UndSceneName").unwrap(), OwnedValue::String("test pattern 16x4".into()));
    let f = c.trigger_and_wait(9, GateSpec { delay_ps: 0, width_ps: 1000, ..Default::default() }, Duration::from_secs(5)).unwrap();
    assert_eq!((f.header.width, f.header.height, f.header.scene), (16, 4, 1));
    let e = c.set("UndSceneSelector", "2").unwrap_err();
    assert_eq!(device_code(&e), Some(ErrorCode::OutOfRange));
}

#[test]
fn robustness() {
    let (server, mut c) = start(pattern(8, 8));
    common::robustness(&mut c, 8);
    drop(c);
    let stats = server.stop().unwrap();
    assert!(stats.rx.frames_dropped >= 4, "{stats:?}");
    assert!(stats.error_replies >= 9, "{stats:?}");
}

/// A host without `features.toml` builds the whole table from the wire
/// (DescribeFeature, UGCP 1.2), and it is the device's table.
#[test]
fn the_device_describes_its_feature_table() {
    use undique::protocol::describe::InfoRange;
    let (_server, mut c) = start(pattern(8, 8));
    let remote = c.describe_features().unwrap();
    let t = undique::protocol::table();
    assert_eq!(remote.len(), t.features.len());
    let clip = |s: &str| s.char_indices().take_while(|(i, ch)| i + ch.len_utf8() <= 255).map(|(_, ch)| ch).collect::<String>();
    for (i, (r, f)) in remote.iter().zip(&t.features).enumerate() {
        assert_eq!((r.index as usize, r.count as usize), (i, t.features.len()));
        assert_eq!((r.id, r.ty, r.access, r.sfnc), (f.id, f.ty, f.access, f.sfnc), "{}", f.name);
        assert_eq!((&r.name, &r.unit), (&f.name, &f.unit));
        assert_eq!(r.description, clip(&f.description), "{}", f.name);
        let entries: Vec<(u32, String)> = f.entries.iter().map(|e| (e.value, e.name.clone())).collect();
        assert_eq!(r.entries, entries, "{}", f.name);
        match r.range {
            InfoRange::Integer { min, max } => assert_eq!((min, max), f.int_range(), "{}", f.name),
            InfoRange::Float { min, max } => assert_eq!((min, max), f.float_range(), "{}", f.name),
            InfoRange::None => assert!(!matches!(f.ty, undique::protocol::FeatureType::Integer | undique::protocol::FeatureType::Float)),
        }
    }
    let e = c.describe_feature(t.features.len() as u16).unwrap_err();
    assert_eq!(device_code(&e), Some(ErrorCode::OutOfRange), "{e}");
    common::still_alive(&mut c, 8);
}

/// When several checks fail, the first in §7's order decides; framing Error
/// events carry the running total of discarded frames (§3.4, §6), one event
/// per piece of input read.
#[test]
fn check_order_and_error_event_counts() {
    use undique::protocol::{Message, Value};
    let (_server, mut c) = start(pattern(8, 8));
    let id = |n: &str| undique::protocol::table().by_name(n).unwrap().id;
    // Unknown version beats an unknown type beats a malformed payload.
    let seq = c.send_custom(0x42, 9, &[1]).unwrap();
    assert_eq!(device_code(&c.expect_reply(seq).unwrap_err()), Some(ErrorCode::UnsupportedVersion));
    let seq = c.send_custom(0x83, 1, &[1]).unwrap();
    assert_eq!(device_code(&c.expect_reply(seq).unwrap_err()), Some(ErrorCode::UnknownMessage));
    // Unknown feature beats a wrong type; access beats type; type beats range.
    let e = c.set_raw(0x7777, Value::String("x")).unwrap_err();
    assert_eq!(device_code(&e), Some(ErrorCode::UnknownFeature));
    let e = c.set_raw(id("SensorWidth"), Value::String("x")).unwrap_err();
    assert_eq!(device_code(&e), Some(ErrorCode::AccessDenied));
    let e = c.set_raw(id("ExposureTime"), Value::Integer(-1)).unwrap_err();
    assert_eq!(device_code(&e), Some(ErrorCode::WrongType));
    // Range beats state: PixelFormat is locked while acquiring, but a bad code is OutOfRange first.
    c.arm_triggered("Mono16").unwrap();
    let e = c.set_raw(id("PixelFormat"), Value::Enumeration(0x1234)).unwrap_err();
    assert_eq!(device_code(&e), Some(ErrorCode::OutOfRange));
    let e = c.set_raw(id("PixelFormat"), Value::Enumeration(0x0108_0001)).unwrap_err();
    assert_eq!(device_code(&e), Some(ErrorCode::WrongState));
    c.execute("AcquisitionStop").unwrap();
    let _ = c.take_events();

    // Two pieces of garbage, two frames each: an Error event per piece the
    // device read (two, unless it read a piece in parts), each count the
    // running total of discarded frames, ending at 4.
    let mut codec = undique::protocol::Codec::new();
    let (_, good) = codec.encode(&Message::Ping { nonce: 1 }, undique::protocol::NO_REF);
    let mut bad = good.to_vec();
    // A wrong CRC: a changed byte inside the frame, never a new delimiter.
    let k = bad.len() - 3;
    bad[k] ^= 0x01;
    if bad[k] == 0 {
        bad[k] = 0x7F;
    }
    for _ in 0..2 {
        let mut piece = bad.clone();
        piece.extend_from_slice(&bad);
        c.send_raw(&piece).unwrap();
        c.ping(9).unwrap();
    }
    // The event of a read follows the replies to that read's requests: one
    // more round trip makes sure the last one is in.
    c.ping(10).unwrap();
    let counts: Vec<u64> = c
        .take_events()
        .iter()
        .filter(|e| e.kind == undique::protocol::EventKind::Error as u16)
        .map(|e| e.count)
        .collect();
    assert!((2..=4).contains(&counts.len()) && counts.windows(2).all(|w| w[0] < w[1]), "{counts:?}");
    assert_eq!(counts.last(), Some(&4), "{counts:?}");
    assert_eq!(c.get("UndRxFramesDropped").unwrap(), OwnedValue::Integer(4));
}
