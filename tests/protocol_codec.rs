//! Codec: round trips of every message through framing and parsing, and
//! proptest properties — the decoder never panics on arbitrary bytes, and
//! after random corruption of some frames in a stream it recovers every
//! following good frame and counts what it dropped.

use proptest::prelude::*;
use undique::protocol::describe::FeatureInfoRepr;
use undique::protocol::message::{frame_flags, EventRepr, FrameHeaderRepr};
use undique::protocol::{Codec, Decoded, Decoder, DeviceInfo, Message, Value, NO_REF};
use undique::sensor::GateSpec;

fn all_messages(data: &[u8]) -> Vec<Message<'_>> {
    let gate = GateSpec { delay_ps: 123_456_789, width_ps: 3500, rise_ps: 7, fall_ps: 9 };
    vec![
        Message::Identify,
        Message::ReadFeature { id: 0x0010 },
        Message::WriteFeature { id: 0x0100, value: Value::Integer(-5) },
        Message::WriteFeature { id: 0x0023, value: Value::Float(12.5) },
        Message::WriteFeature { id: 0x0110, value: Value::Boolean(true) },
        Message::WriteFeature { id: 0x0012, value: Value::Enumeration(0x0110_0007) },
        Message::WriteFeature { id: 0x0001, value: Value::String("héllo") },
        Message::Execute { id: 0x0021 },
        Message::Trigger { gate_id: 42, gate },
        Message::Ping { nonce: 0xDEAD_BEEF },
        Message::DescribeFeature { index: 3 },
        Message::FeatureInfo(FeatureInfoRepr::of(undique::protocol::table().by_name("PixelFormat").unwrap(), 2, 90)),
        Message::FeatureInfo(FeatureInfoRepr::of(undique::protocol::table().by_name("Gain").unwrap(), 40, 90)),
        Message::FeatureInfo(FeatureInfoRepr::of(undique::protocol::table().by_name("UndGateDelay").unwrap(), 41, 90)),
        Message::IdentifyReply(DeviceInfo {
            version_major: 1,
            version_minor: 0,
            table_digest: 0x1234_5678,
            width: 64,
            height: 48,
            scene_count: 3,
            vendor: "Undique",
            model: "m",
            serial: "",
            firmware: "0.1.0",
        }),
        Message::FeatureValue { id: 0x0010, value: Value::Integer(64) },
        Message::WriteAck { id: 0x0023, value: Value::Float(f64::MAX) },
        Message::ExecuteAck { id: 0x0033 },
        Message::Pong { nonce: 1 },
        Message::FrameHeader(FrameHeaderRepr {
            frame_id: u64::MAX - 1,
            gate_id: 7,
            gate,
            timestamp_ns: 1_000_000_007,
            exposure_ns: 70_000,
            pixel_format: 0x0110_0007,
            width: 64,
            height: 64,
            payload_len: 8192,
            chunk_len: 4096,
            scene: 2,
            flags: frame_flags::TRIGGER_MESSAGE | frame_flags::SWEEP,
        }),
        Message::FrameChunk { frame_id: 9, offset: 4096, data },
        Message::FrameChunk { frame_id: 9, offset: 0, data: &[] },
        Message::Event(EventRepr { kind: 1, code: 0, timestamp_ns: 5, frame_id: 6, gate_id: 7, count: 8 }),
        Message::Error { code: 0x13, feature: 0x23, message: "out of range" },
    ]
}

/// (type, seq, reference, payload) of each frame decoded.
type Decoded4 = (u8, u32, u32, Vec<u8>);

fn decode_all(bytes: &[u8]) -> (Vec<Decoded4>, Decoder) {
    let mut dec = Decoder::new();
    let mut out = Vec::new();
    let mut input = bytes;
    while let Some(d) = dec.decode(&mut input) {
        if let Decoded::Frame(f) = d {
            out.push((f.msg_type(), f.seq(), f.reference(), f.payload().to_vec()));
        }
    }
    (out, dec)
}

#[test]
fn every_message_round_trips() {
    let data: Vec<u8> = (0..4096u32).map(|i| (i % 251) as u8).collect();
    let msgs = all_messages(&data);
    let mut codec = Codec::new();
    let mut stream = Vec::new();
    for (i, m) in msgs.iter().enumerate() {
        assert_eq!(m.buffer_len(), {
            let mut b = vec![0u8; 8192];
            m.emit(&mut b)
        });
        let (seq, bytes) = codec.encode(m, i as u32);
        assert_eq!(seq, i as u32);
        stream.extend_from_slice(bytes);
    }
    let (frames, dec) = decode_all(&stream);
    assert_eq!(frames.len(), msgs.len());
    for (i, ((ty, seq, reference, payload), m)) in frames.iter().zip(&msgs).enumerate() {
        assert_eq!((*ty, *seq, *reference), (m.msg_type(), i as u32, i as u32));
        assert_eq!(&Message::parse(*ty, payload).unwrap(), m);
    }
    assert_eq!(dec.stats().frames_dropped, 0);
}

#[test]
fn bad_payloads_are_errors_not_panics() {
    use undique::protocol::WireError;
    assert_eq!(Message::parse(0x02, &[1]), Err(WireError::Truncated));
    assert_eq!(Message::parse(0x02, &[1, 2, 3]), Err(WireError::Trailing(1)));
    assert_eq!(Message::parse(0x03, &[1, 0, 9, 0]), Err(WireError::BadTag(9)));
    assert_eq!(Message::parse(0x03, &[1, 0, 3, 2]), Err(WireError::BadBool(2)));
    assert_eq!(Message::parse(0x03, &[1, 0, 5, 2, 0xFF, 0xFE]), Err(WireError::BadUtf8));
    assert_eq!(Message::parse(0x42, &[]), Err(WireError::UnknownType(0x42)));
}

fn arb_message() -> impl Strategy<Value = (u8, Vec<u8>)> {
    prop_oneof![
        any::<u16>().prop_map(|id| (0u8, id.to_le_bytes().to_vec())),
        proptest::collection::vec(any::<u8>(), 0..600).prop_map(|d| (1u8, d)),
        (any::<u32>(), any::<u64>(), any::<u64>()).prop_map(|(g, d, w)| {
            let mut v = g.to_le_bytes().to_vec();
            v.extend(d.to_le_bytes());
            v.extend(w.to_le_bytes());
            v.extend([0u8; 8]);
            (2u8, v)
        }),
    ]
}

fn to_message(kind: u8, d: &[u8]) -> Message<'_> {
    match kind {
        0 => Message::ReadFeature { id: u16::from_le_bytes([d[0], d[1]]) },
        1 => Message::FrameChunk { frame_id: 3, offset: 0, data: d },
        _ => Message::parse(0x05, d).unwrap(),
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, failure_persistence: None, ..ProptestConfig::default() })]

    /// No byte sequence, split anywhere, makes the decoder or the parser panic.
    #[test]
    fn decoder_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..12_000), split in 1usize..5000) {
        let mut dec = Decoder::new();
        for chunk in bytes.chunks(split) {
            let mut input = chunk;
            while let Some(d) = dec.decode(&mut input) {
                if let Decoded::Frame(f) = d {
                    let _ = Message::parse(f.msg_type(), f.payload());
                }
            }
        }
        let s = dec.stats();
        prop_assert_eq!(s.frames_dropped, s.cobs_errors + s.crc_errors + s.truncated + s.oversized);
    }

    /// A FeatureInfo with bytes changed or cut parses or fails cleanly, and
    /// what parses re-emits to the same bytes.
    #[test]
    fn feature_info_mutations_never_panic(
        index in 0usize..200,
        flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..6),
        cut in any::<usize>(),
    ) {
        let t = undique::protocol::table();
        let f = &t.features[index % t.features.len()];
        let m = Message::FeatureInfo(FeatureInfoRepr::of(f, 0, t.features.len() as u16));
        let mut b = vec![0u8; m.buffer_len()];
        let n = m.emit(&mut b);
        prop_assert_eq!(n, b.len());
        for (i, x) in flips {
            let i = i % n;
            b[i] ^= x;
        }
        b.truncate(n - cut % (n + 1));
        if let Ok(m) = Message::parse(0x87, &b) {
            let mut o = vec![0u8; 8192];
            let k = m.emit(&mut o);
            prop_assert_eq!(&o[..k], &b[..]);
        }
    }

    /// Arbitrary payloads of every type parse or fail cleanly.
    #[test]
    fn parser_never_panics(ty in any::<u8>(), payload in proptest::collection::vec(any::<u8>(), 0..200)) {
        if let Ok(m) = Message::parse(ty, &payload) {
            // What parses re-emits to the same bytes (strings included).
            let mut b = vec![0u8; 8192];
            let n = m.emit(&mut b);
            prop_assert_eq!(&b[..n], &payload[..]);
        }
    }

    /// Valid frames, some corrupted (bytes changed inside the frame, never the
    /// delimiter): every uncorrupted frame is recovered in order, each corrupted
    /// one is dropped and counted, and the missing sequence numbers are counted.
    #[test]
    fn recovers_after_corruption(
        msgs in proptest::collection::vec(arb_message(), 1..40),
        hits in proptest::collection::vec((any::<bool>(), any::<u16>(), 1u8..=255), 40),
        garbage in proptest::collection::vec(any::<u8>(), 0..64),
        split in 1usize..700,
    ) {
        let mut codec = Codec::new();
        let mut stream = garbage.clone();
        stream.push(0); // garbage ends at a delimiter
        let mut good = Vec::new();
        let mut corrupted = 0u64;
        let mut gaps_expected = 0u64;
        let mut pending_gap = 0u64;
        for (i, (kind, d)) in msgs.iter().enumerate() {
            let m = to_message(*kind, d);
            let (seq, bytes) = codec.encode(&m, NO_REF);
            let mut bytes = bytes.to_vec();
            let (hit, pos, x) = hits[i];
            if hit {
                let p = pos as usize % (bytes.len() - 1); // not the delimiter
                bytes[p] ^= x;
                corrupted += 1;
                pending_gap += 1;
            } else {
                // Gaps count from the first good frame on (before it, nothing is expected).
                if !good.is_empty() {
                    gaps_expected += pending_gap;
                }
                good.push((m.msg_type(), seq, m.buffer_len()));
                pending_gap = 0;
            }
            stream.extend_from_slice(&bytes);
        }
        let mut dec = Decoder::new();
        let mut got = Vec::new();
        for chunk in stream.chunks(split) {
            let mut input = chunk;
            while let Some(d) = dec.decode(&mut input) {
                if let Decoded::Frame(f) = d {
                    got.push((f.msg_type(), f.seq(), f.payload().len()));
                }
            }
        }
        // Garbage may (with tiny probability) not be dropped as a frame, but
        // it can never produce a valid CRC-checked frame in practice; compare
        // the frames that carry our sequence numbers.
        prop_assert_eq!(&got, &good);
        let s = dec.stats();
        prop_assert!(s.frames_dropped >= corrupted);
        prop_assert_eq!(s.frames_ok, good.len() as u64);
        prop_assert_eq!(s.seq_gaps, gaps_expected);
    }
}
