//! Link-level framing on byte streams: each frame is
//! `COBS(header ‖ payload ‖ CRC-32C) 0x00`.
//!
//! Decoded frame layout (all integers little-endian):
//!
//! | offset | size | field                                             |
//! |--------|------|---------------------------------------------------|
//! | 0      | 1    | protocol major version (1)                        |
//! | 1      | 1    | message type                                      |
//! | 2      | 4    | sequence number of the sender (+1 per frame)      |
//! | 6      | 4    | reference: sequence of the request answered, or `NO_REF` |
//! | 10     | n    | message payload                                   |
//! | 10 + n | 4    | CRC-32C (`crc::CRC_32_ISCSI`) of bytes 0 .. 10 + n |
//!
//! [`Frame`] is the zero-copy view (smoltcp style); [`FrameEncoder`] builds
//! and stuffs frames into a reused buffer; [`Decoder`] splits a byte stream
//! at delimiters, resynchronizes after corruption and counts what it drops.
//! None of them allocates after construction, and the decoder never panics
//! on any input.

use super::cobs;
use crc::{Crc, Table, CRC_32_ISCSI};

/// CRC-32C (Castagnoli), catalog name `CRC_32_ISCSI`.
pub const CRC32C: Crc<u32, Table<16>> = Crc::<u32, Table<16>>::new(&CRC_32_ISCSI);

/// Frame delimiter on the wire.
pub const DELIMITER: u8 = 0x00;
pub const HEADER_LEN: usize = 10;
pub const CRC_LEN: usize = 4;
/// Smallest valid decoded frame (empty payload).
pub const MIN_FRAME_LEN: usize = HEADER_LEN + CRC_LEN;
/// Largest message payload.
pub const MAX_PAYLOAD_LEN: usize = 4352;
/// Largest decoded frame.
pub const MAX_FRAME_LEN: usize = HEADER_LEN + MAX_PAYLOAD_LEN + CRC_LEN;
/// Largest COBS-encoded frame between two delimiters.
pub const MAX_ENCODED_LEN: usize = cobs::max_encoded_len(MAX_FRAME_LEN);
/// `reference` of a frame that answers no request.
pub const NO_REF: u32 = 0xFFFF_FFFF;

mod field {
    pub const VERSION: usize = 0;
    pub const TYPE: usize = 1;
    pub const SEQ: std::ops::Range<usize> = 2..6;
    pub const REF: std::ops::Range<usize> = 6..10;
}

fn le32(b: &[u8]) -> u32 {
    u32::from_le_bytes([b[0], b[1], b[2], b[3]])
}

/// Why a frame's bytes were dropped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("frame shorter than header and CRC ({0} bytes)")]
    Truncated(usize),
    #[error("frame longer than {MAX_FRAME_LEN} bytes")]
    Oversized,
    #[error("invalid COBS stuffing")]
    Cobs,
    #[error("CRC-32C mismatch")]
    Crc,
}

/// A decoded frame (delimiter and stuffing removed) over any byte buffer.
#[derive(Clone, Copy, Debug)]
pub struct Frame<T: AsRef<[u8]>> {
    buffer: T,
}

impl<T: AsRef<[u8]>> Frame<T> {
    pub const fn new_unchecked(buffer: T) -> Self {
        Frame { buffer }
    }

    /// Checks length and CRC.
    pub fn new_checked(buffer: T) -> Result<Self, FrameError> {
        let f = Frame { buffer };
        f.check_len()?;
        if !f.crc_ok() {
            return Err(FrameError::Crc);
        }
        Ok(f)
    }

    pub fn check_len(&self) -> Result<(), FrameError> {
        let n = self.buffer.as_ref().len();
        if n < MIN_FRAME_LEN {
            Err(FrameError::Truncated(n))
        } else if n > MAX_FRAME_LEN {
            Err(FrameError::Oversized)
        } else {
            Ok(())
        }
    }

    pub fn version(&self) -> u8 {
        self.buffer.as_ref()[field::VERSION]
    }
    pub fn msg_type(&self) -> u8 {
        self.buffer.as_ref()[field::TYPE]
    }
    pub fn seq(&self) -> u32 {
        le32(&self.buffer.as_ref()[field::SEQ])
    }
    pub fn reference(&self) -> u32 {
        le32(&self.buffer.as_ref()[field::REF])
    }
    /// The frame id of a FrameHeader or FrameChunk (the first 8 bytes of
    /// both payloads), without decoding the message: a link that lost a
    /// datagram can tell which image it belonged to.
    pub fn image_frame_id(&self) -> Option<u64> {
        let b = self.buffer.as_ref();
        let t = *b.get(field::TYPE)?;
        if t != super::message::msg_type::FRAME_HEADER && t != super::message::msg_type::FRAME_CHUNK {
            return None;
        }
        let id = b.get(HEADER_LEN..HEADER_LEN + 8)?;
        Some(u64::from_le_bytes(id.try_into().ok()?))
    }

    pub fn payload(&self) -> &[u8] {
        let b = self.buffer.as_ref();
        &b[HEADER_LEN..b.len() - CRC_LEN]
    }
    pub fn crc(&self) -> u32 {
        let b = self.buffer.as_ref();
        le32(&b[b.len() - CRC_LEN..])
    }
    pub fn crc_ok(&self) -> bool {
        let b = self.buffer.as_ref();
        CRC32C.checksum(&b[..b.len() - CRC_LEN]) == self.crc()
    }
    pub fn into_inner(self) -> T {
        self.buffer
    }
}

impl<T: AsRef<[u8]> + AsMut<[u8]>> Frame<T> {
    pub fn set_header(&mut self, version: u8, msg_type: u8, seq: u32, reference: u32) {
        let b = self.buffer.as_mut();
        b[field::VERSION] = version;
        b[field::TYPE] = msg_type;
        b[field::SEQ].copy_from_slice(&seq.to_le_bytes());
        b[field::REF].copy_from_slice(&reference.to_le_bytes());
    }
    pub fn payload_mut(&mut self) -> &mut [u8] {
        let b = self.buffer.as_mut();
        let n = b.len();
        &mut b[HEADER_LEN..n - CRC_LEN]
    }
    /// Computes and stores the CRC over header and payload.
    pub fn fill_crc(&mut self) {
        let b = self.buffer.as_mut();
        let n = b.len();
        let crc = CRC32C.checksum(&b[..n - CRC_LEN]);
        b[n - CRC_LEN..].copy_from_slice(&crc.to_le_bytes());
    }
}

/// Builds frames into reused buffers and keeps the sender's sequence number.
pub struct FrameEncoder {
    seq: u32,
    body: Vec<u8>,
    wire: Vec<u8>,
}

impl Default for FrameEncoder {
    fn default() -> Self {
        Self::new()
    }
}

impl FrameEncoder {
    pub fn new() -> Self {
        FrameEncoder { seq: 0, body: vec![0; MAX_FRAME_LEN], wire: vec![0; MAX_ENCODED_LEN + 2] }
    }

    /// Sequence number the next frame will carry.
    pub fn next_seq(&self) -> u32 {
        self.seq
    }

    pub fn reset_seq(&mut self) {
        self.seq = 0;
    }

    /// Encodes one frame whose payload `fill` writes (returning its length)
    /// into a buffer of `MAX_PAYLOAD_LEN` bytes. Returns the sequence number
    /// used and the wire bytes: stuffed frame and trailing delimiter, preceded
    /// by a delimiter too when `lead` is set (after an interrupted frame).
    pub fn encode_with(
        &mut self,
        version: u8,
        msg_type: u8,
        reference: u32,
        lead: bool,
        fill: impl FnOnce(&mut [u8]) -> usize,
    ) -> (u32, &[u8]) {
        let (seq, len) = self.build(version, msg_type, reference, fill);
        let start = usize::from(lead);
        if lead {
            self.wire[0] = DELIMITER;
        }
        let m = cobs::encode(&self.body[..len], &mut self.wire[start..]).expect("wire buffer sized for the largest frame");
        self.wire[start + m] = DELIMITER;
        (seq, &self.wire[..start + m + 1])
    }

    /// Like [`encode_with`](Self::encode_with), for a datagram medium: the
    /// frame itself, without stuffing or delimiter.
    pub fn encode_datagram_with(
        &mut self,
        version: u8,
        msg_type: u8,
        reference: u32,
        fill: impl FnOnce(&mut [u8]) -> usize,
    ) -> (u32, &[u8]) {
        let (seq, len) = self.build(version, msg_type, reference, fill);
        (seq, &self.body[..len])
    }

    /// Builds the unstuffed frame in `body`; returns its sequence number and length.
    fn build(&mut self, version: u8, msg_type: u8, reference: u32, fill: impl FnOnce(&mut [u8]) -> usize) -> (u32, usize) {
        let n = fill(&mut self.body[HEADER_LEN..HEADER_LEN + MAX_PAYLOAD_LEN]).min(MAX_PAYLOAD_LEN);
        let seq = self.seq;
        self.seq = self.seq.wrapping_add(1);
        let len = HEADER_LEN + n + CRC_LEN;
        let mut frame = Frame::new_unchecked(&mut self.body[..len]);
        frame.set_header(version, msg_type, seq, reference);
        frame.fill_crc();
        (seq, len)
    }
}

/// Counters of the decoder: what it accepted and what it dropped.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DecoderStats {
    /// Frames that passed length, COBS and CRC checks.
    pub frames_ok: u64,
    /// Frames dropped (any reason below).
    pub frames_dropped: u64,
    /// Bytes discarded, delimiters excluded.
    pub bytes_dropped: u64,
    pub cobs_errors: u64,
    pub crc_errors: u64,
    pub truncated: u64,
    pub oversized: u64,
    /// Frames missing according to the peer's sequence numbers.
    pub seq_gaps: u64,
}

impl DecoderStats {
    /// Adds another decoder's counters (the totals of several links).
    pub fn add(&mut self, o: &DecoderStats) {
        self.frames_ok += o.frames_ok;
        self.frames_dropped += o.frames_dropped;
        self.bytes_dropped += o.bytes_dropped;
        self.cobs_errors += o.cobs_errors;
        self.crc_errors += o.crc_errors;
        self.truncated += o.truncated;
        self.oversized += o.oversized;
        self.seq_gaps += o.seq_gaps;
    }
}

/// What one step of the decoder produced.
#[derive(Debug)]
pub enum Decoded<'a> {
    /// A valid frame (CRC checked).
    Frame(Frame<&'a [u8]>),
    /// A frame's bytes were dropped; the decoder resynchronizes at the next delimiter.
    Dropped(FrameError),
}

/// Streaming frame decoder with a fixed buffer.
pub struct Decoder {
    raw: Vec<u8>,
    raw_len: usize,
    /// Set when the frame in progress grew past `MAX_ENCODED_LEN`: discard to the next delimiter.
    overflow: bool,
    overflow_bytes: u64,
    body: Vec<u8>,
    expected_seq: Option<u32>,
    stats: DecoderStats,
}

impl Default for Decoder {
    fn default() -> Self {
        Self::new()
    }
}

impl Decoder {
    pub fn new() -> Self {
        Decoder {
            raw: vec![0; MAX_ENCODED_LEN],
            raw_len: 0,
            overflow: false,
            overflow_bytes: 0,
            body: vec![0; MAX_ENCODED_LEN],
            expected_seq: None,
            stats: DecoderStats::default(),
        }
    }

    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Bytes of an unfinished frame held.
    pub fn pending(&self) -> usize {
        self.raw_len
    }

    /// Forgets a partial frame and the peer's sequence (a new peer).
    pub fn reset(&mut self) {
        self.raw_len = 0;
        self.overflow = false;
        self.overflow_bytes = 0;
        self.expected_seq = None;
    }

    /// Consumes bytes from the front of `input` until one frame is complete
    /// or dropped, and returns it; `None` once `input` is used up (a partial
    /// frame stays buffered for the next call).
    pub fn decode<'a>(&'a mut self, input: &mut &[u8]) -> Option<Decoded<'a>> {
        loop {
            if input.is_empty() {
                return None;
            }
            let (chunk, delimited) = match input.iter().position(|&b| b == DELIMITER) {
                Some(p) => (&input[..p], true),
                None => (*input, false),
            };
            *input = &input[chunk.len() + usize::from(delimited)..];
            if self.overflow {
                self.overflow_bytes += chunk.len() as u64;
            } else if self.raw_len + chunk.len() > self.raw.len() {
                self.overflow = true;
                self.overflow_bytes = (self.raw_len + chunk.len()) as u64;
                self.raw_len = 0;
            } else {
                self.raw[self.raw_len..self.raw_len + chunk.len()].copy_from_slice(chunk);
                self.raw_len += chunk.len();
            }
            if !delimited {
                continue;
            }
            if self.overflow {
                self.overflow = false;
                self.stats.frames_dropped += 1;
                self.stats.oversized += 1;
                self.stats.bytes_dropped += self.overflow_bytes;
                self.overflow_bytes = 0;
                return Some(Decoded::Dropped(FrameError::Oversized));
            }
            let raw_len = std::mem::take(&mut self.raw_len);
            if raw_len == 0 {
                continue; // back-to-back delimiters: an empty frame, ignored
            }
            let result = match cobs::decode(&self.raw[..raw_len], &mut self.body) {
                Err(_) => Err(FrameError::Cobs),
                Ok(n) if n < MIN_FRAME_LEN => Err(FrameError::Truncated(n)),
                Ok(n) if n > MAX_FRAME_LEN => Err(FrameError::Oversized),
                Ok(n) if !Frame::new_unchecked(&self.body[..n]).crc_ok() => Err(FrameError::Crc),
                Ok(n) => Ok(n),
            };
            return Some(match result {
                Ok(n) => self.accept(n),
                Err(e) => self.record_drop(e, raw_len),
            });
        }
    }

    /// Checks one whole frame that arrived as a datagram (no COBS: ISO-TP,
    /// USB bulk), with the same checks and counters as the byte stream.
    pub fn decode_datagram<'a>(&'a mut self, datagram: &[u8]) -> Decoded<'a> {
        let n = datagram.len();
        let result = if n < MIN_FRAME_LEN {
            Err(FrameError::Truncated(n))
        } else if n > MAX_FRAME_LEN {
            Err(FrameError::Oversized)
        } else if !Frame::new_unchecked(datagram).crc_ok() {
            Err(FrameError::Crc)
        } else {
            Ok(n)
        };
        match result {
            Ok(n) => {
                self.body[..n].copy_from_slice(datagram);
                self.accept(n)
            }
            Err(e) => self.record_drop(e, n),
        }
    }

    /// Counts the valid frame in `body[..n]` and the peer's sequence gap.
    fn accept(&mut self, n: usize) -> Decoded<'_> {
        self.stats.frames_ok += 1;
        let frame = Frame::new_unchecked(&self.body[..n]);
        let seq = frame.seq();
        if let Some(e) = self.expected_seq {
            let gap = seq.wrapping_sub(e);
            if gap != 0 && gap < 0x8000_0000 {
                self.stats.seq_gaps += u64::from(gap);
            }
        }
        self.expected_seq = Some(seq.wrapping_add(1));
        Decoded::Frame(frame)
    }

    /// Counts a frame of `bytes` bytes dropped for `e` (also for drops that a
    /// datagram link detects below the decoder, such as an oversized transfer).
    pub fn record_drop(&mut self, e: FrameError, bytes: usize) -> Decoded<'static> {
        self.stats.frames_dropped += 1;
        self.stats.bytes_dropped += bytes as u64;
        match e {
            FrameError::Cobs => self.stats.cobs_errors += 1,
            FrameError::Crc => self.stats.crc_errors += 1,
            FrameError::Truncated(_) => self.stats.truncated += 1,
            FrameError::Oversized => self.stats.oversized += 1,
        }
        Decoded::Dropped(e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(enc: &mut FrameEncoder, t: u8, payload: &[u8]) -> Vec<u8> {
        enc.encode_with(1, t, NO_REF, false, |b| {
            b[..payload.len()].copy_from_slice(payload);
            payload.len()
        })
        .1
        .to_vec()
    }

    #[test]
    fn crc_catalog_is_crc32c() {
        // The CRC-32C check value of "123456789".
        assert_eq!(CRC32C.checksum(b"123456789"), 0xE306_9283);
    }

    #[test]
    fn round_trip_and_resync() {
        let mut enc = FrameEncoder::new();
        let a = frame(&mut enc, 1, &[0, 1, 2, 0, 0]);
        let mut b = frame(&mut enc, 2, &[9; 300]);
        let c = frame(&mut enc, 3, &[]);
        b[5] ^= 0x40; // corrupt b
        let mut stream = Vec::new();
        stream.extend_from_slice(&[7, 7, 7]); // garbage before the first delimiter
        stream.extend_from_slice(&a);
        stream.extend_from_slice(&b);
        stream.extend_from_slice(&c);
        let mut dec = Decoder::new();
        let mut input = &stream[..];
        let mut got = Vec::new();
        while let Some(d) = dec.decode(&mut input) {
            match d {
                Decoded::Frame(f) => got.push((f.msg_type(), f.seq(), f.payload().to_vec())),
                Decoded::Dropped(_) => got.push((0xEE, 0, vec![])),
            }
        }
        // The garbage merges with frame a (no delimiter between), so a is lost too.
        assert_eq!(got.len(), 3);
        assert_eq!(got[0].0, 0xEE);
        assert_eq!(got[1].0, 0xEE);
        assert_eq!((got[2].0, got[2].1), (3, 2));
        let s = dec.stats();
        assert_eq!(s.frames_dropped, 2);
        assert_eq!(s.frames_ok, 1);
    }

    #[test]
    fn byte_at_a_time() {
        let mut enc = FrameEncoder::new();
        let a = frame(&mut enc, 5, &[1, 2, 3]);
        let mut dec = Decoder::new();
        let mut n = 0;
        for b in &a {
            let mut input = std::slice::from_ref(b);
            while let Some(d) = dec.decode(&mut input) {
                assert!(matches!(d, Decoded::Frame(ref f) if f.payload() == [1, 2, 3]));
                n += 1;
            }
        }
        assert_eq!(n, 1);
    }

    #[test]
    fn oversized_is_dropped_and_counted() {
        let mut stream = vec![1u8; MAX_ENCODED_LEN + 10];
        stream.push(0);
        let mut enc = FrameEncoder::new();
        stream.extend_from_slice(&frame(&mut enc, 1, &[1]));
        let mut dec = Decoder::new();
        let mut input = &stream[..];
        assert!(matches!(dec.decode(&mut input), Some(Decoded::Dropped(FrameError::Oversized))));
        assert!(matches!(dec.decode(&mut input), Some(Decoded::Frame(_))));
        assert_eq!(dec.stats().bytes_dropped, (MAX_ENCODED_LEN + 10) as u64);
    }

    #[test]
    fn sequence_gaps_are_counted() {
        let mut enc = FrameEncoder::new();
        let a = frame(&mut enc, 1, &[]);
        let _lost = frame(&mut enc, 1, &[]);
        let c = frame(&mut enc, 1, &[]);
        let mut dec = Decoder::new();
        for f in [a, c] {
            let mut input = &f[..];
            while dec.decode(&mut input).is_some() {}
        }
        assert_eq!(dec.stats().seq_gaps, 1);
    }
}
