//! Shared by the protocol tests over loopback and pty: the robustness list.
#![allow(dead_code)]

use std::io::{Read, Write};
use std::time::Duration;
use undique::client::{Client, ClientError};
use undique::protocol::framing::MAX_ENCODED_LEN;
use undique::protocol::{ErrorCode, EventKind, Message};
use undique::sensor::GateSpec;

pub fn device_code(e: &ClientError) -> Option<ErrorCode> {
    match e {
        ClientError::Device { code, .. } => ErrorCode::from_u16(*code),
        _ => None,
    }
}

/// After each bad input the session must still answer.
pub fn still_alive<S: Read + Write>(c: &mut Client<S>, width: u16) {
    let id = c.identify().expect("session goes on");
    assert_eq!(id.width, width);
}

/// The robustness list: garbage, truncated and oversized frames, a wrong
/// CRC, unknown messages, bad values — each answered by an error reply or a
/// counted drop (with an Error event), after which the session goes on.
/// Leaves the device armed in triggered mode.
pub fn robustness<S: Read + Write>(c: &mut Client<S>, width: u16) {
    still_alive(c, width);

    // Garbage bytes (with delimiters inside): counted drops and an Error event.
    let garbage: Vec<u8> = (0..3000u32).map(|i| (i.wrapping_mul(2654435761) >> 13) as u8).collect();
    c.send_raw(&garbage).unwrap();
    c.send_raw(&[0]).unwrap();
    still_alive(c, width);
    let dropped = c.get("UndRxFramesDropped").unwrap().as_i64().unwrap();
    assert!(dropped > 0);
    assert!(c.take_events().iter().any(|e| e.kind == EventKind::Error as u16));

    // Truncated frame: a valid frame cut short, then the delimiter.
    let mut codec = undique::protocol::Codec::new();
    let whole = codec.encode(&Message::ReadFeature { id: 0x10 }, u32::MAX).1.to_vec();
    c.send_raw(&whole[..whole.len() / 2]).unwrap();
    c.send_raw(&[0]).unwrap();
    still_alive(c, width);
    let d2 = c.get("UndRxFramesDropped").unwrap().as_i64().unwrap();
    assert_eq!(d2, dropped + 1);

    // Oversized frame: more bytes than any frame before a delimiter.
    c.send_raw(&vec![0x55; MAX_ENCODED_LEN + 100]).unwrap();
    c.send_raw(&[0]).unwrap();
    still_alive(c, width);
    let bytes = c.get("UndRxBytesDropped").unwrap().as_i64().unwrap();
    assert!(bytes as usize > MAX_ENCODED_LEN);
    assert!(c.take_events().iter().any(|e| e.kind == EventKind::Error as u16 && e.code == ErrorCode::FramingOversized as u16));

    // Wrong CRC.
    let mut bad = codec.encode(&Message::Identify, u32::MAX).1.to_vec();
    let k = bad.len() - 2;
    bad[k] ^= 0x01;
    if bad[k] == 0 {
        bad[k] = 0x7F;
    }
    c.send_raw(&bad).unwrap();
    still_alive(c, width);
    assert!(c.take_events().iter().any(|e| e.kind == EventKind::Error as u16 && e.code == ErrorCode::FramingCrc as u16));

    // Unknown message type and wrong version: error replies.
    let seq = c.send_custom(0x42, 1, &[1, 2, 3]).unwrap();
    assert_eq!(device_code(&c.expect_reply(seq).unwrap_err()), Some(ErrorCode::UnknownMessage));
    // Device → host types are not requests, whatever their payload (§4): an
    // empty or malformed one too (it was MalformedMessage before 1.2).
    for (ty, payload) in [(0x81u8, &[][..]), (0x82, &[1][..]), (0x86, &[0, 0, 0, 0][..]), (0xA0, &[][..]), (0xFF, &[9][..])] {
        let seq = c.send_custom(ty, 1, payload).unwrap();
        assert_eq!(device_code(&c.expect_reply(seq).unwrap_err()), Some(ErrorCode::UnknownMessage), "type {ty:#04x}");
    }
    let seq = c.send_custom(0x01, 9, &[]).unwrap();
    assert_eq!(device_code(&c.expect_reply(seq).unwrap_err()), Some(ErrorCode::UnsupportedVersion));
    // Malformed payload (ReadFeature with one byte).
    let seq = c.send_custom(0x02, 1, &[1]).unwrap();
    assert_eq!(device_code(&c.expect_reply(seq).unwrap_err()), Some(ErrorCode::MalformedMessage));

    // Out-of-range, read-only, unknown feature, wrong type, wrong state.
    let rate = undique::protocol::table().by_name("AcquisitionFrameRate").unwrap().id;
    let e = c.set_raw(rate, undique::protocol::Value::Float(1e9)).unwrap_err();
    assert_eq!(device_code(&e), Some(ErrorCode::OutOfRange));
    let e = c.set_raw(0x14, undique::protocol::Value::Integer(5)).unwrap_err(); // SensorWidth
    assert_eq!(device_code(&e), Some(ErrorCode::AccessDenied));
    let e = c.get_id(0x7777).unwrap_err();
    assert_eq!(device_code(&e), Some(ErrorCode::UnknownFeature));
    let e = c.set_raw(rate, undique::protocol::Value::Integer(5)).unwrap_err();
    assert_eq!(device_code(&e), Some(ErrorCode::WrongType));
    let e = c.trigger_and_wait(1, GateSpec { delay_ps: 0, width_ps: 1, ..Default::default() }, Duration::from_secs(5)).unwrap_err();
    assert_eq!(device_code(&e), Some(ErrorCode::WrongState));
    c.arm_triggered("Mono16").unwrap();
    let e = c.trigger_and_wait(1, GateSpec { delay_ps: 0, width_ps: 0, ..Default::default() }, Duration::from_secs(5)).unwrap_err();
    assert_eq!(device_code(&e), Some(ErrorCode::OutOfRange));
    // A trigger still works afterwards.
    let f = c.trigger_and_wait(2, GateSpec { delay_ps: 0, width_ps: 1000, ..Default::default() }, Duration::from_secs(5)).unwrap();
    assert_eq!(f.header.gate_id, 2);
    still_alive(c, width);
}
