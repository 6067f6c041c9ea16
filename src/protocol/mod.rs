//! The Undique Gated-Camera Protocol (UGCP), specified in `protocols/ugcp.md`:
//!
//! * [`cobs`] — byte stuffing, so that 0x00 delimits frames on a stream;
//! * [`framing`] — the frame envelope (version, type, sequence, reference,
//!   CRC-32C), the encoder and the resynchronizing decoder;
//! * [`message`] — message payloads (`Message::parse` / `emit`);
//! * [`features`] — the feature table from `protocols/features.toml`.
//!
//! [`Codec`] puts framing and messages together for one end of a link.

pub mod can;
pub mod cobs;
pub mod describe;
pub mod features;
pub mod gige;
pub mod framing;
pub mod message;

pub use features::{table, Access, Feature, FeatureTable, FeatureType};
pub use framing::{Decoded, Decoder, DecoderStats, Frame, FrameEncoder, FrameError, NO_REF};
pub use message::{
    DeviceInfo, ErrorCode, EventKind, EventRepr, FrameHeaderRepr, Message, Value, WireError, MAX_CHUNK_DATA,
};

use crate::sensor::PixelFormat;

/// Protocol version this build speaks (also in `protocols/features.toml`).
pub const VERSION_MAJOR: u8 = 1;
pub const VERSION_MINOR: u8 = 2;

/// PFNC code of a pixel format (`UndFloat32` is vendor-specific: bit 31 set).
pub fn pixel_format_code(f: PixelFormat) -> u32 {
    match f {
        PixelFormat::Mono8 => 0x0108_0001,
        PixelFormat::Mono12 => 0x0110_0005,
        PixelFormat::Mono16 => 0x0110_0007,
        PixelFormat::Coord3dC16 => 0x0110_00B8,
        PixelFormat::Float32 => 0x8120_0001,
    }
}

pub fn pixel_format_from_code(code: u32) -> Option<PixelFormat> {
    [PixelFormat::Mono8, PixelFormat::Mono12, PixelFormat::Mono16, PixelFormat::Coord3dC16, PixelFormat::Float32]
        .into_iter()
        .find(|&f| pixel_format_code(f) == code)
}

/// Encoder state of one end of a link: frames messages with this end's
/// sequence numbers into a reused buffer.
#[derive(Default)]
pub struct Codec {
    enc: FrameEncoder,
    /// Set after a send was cut short, so the next frame starts with a delimiter.
    pub interrupted: bool,
}

impl Codec {
    pub fn new() -> Self {
        Codec { enc: FrameEncoder::new(), interrupted: false }
    }

    /// Wire bytes of `msg` answering the request with sequence `reference`
    /// (`NO_REF` for none), and the sequence number it carries.
    pub fn encode(&mut self, msg: &Message<'_>, reference: u32) -> (u32, &[u8]) {
        let lead = std::mem::take(&mut self.interrupted);
        self.enc.encode_with(VERSION_MAJOR, msg.msg_type(), reference, lead, |buf| msg.emit(buf))
    }

    /// Wire bytes of a frame with any version, type and payload (tests of
    /// the peer's error handling), with this end's next sequence number.
    pub fn encode_raw(&mut self, version: u8, msg_type: u8, reference: u32, payload: &[u8]) -> (u32, &[u8]) {
        let lead = std::mem::take(&mut self.interrupted);
        self.enc.encode_with(version, msg_type, reference, lead, |buf| {
            let n = payload.len().min(buf.len());
            buf[..n].copy_from_slice(&payload[..n]);
            n
        })
    }

    /// `msg` as one frame for a datagram medium (no COBS, no delimiter).
    pub fn encode_datagram(&mut self, msg: &Message<'_>, reference: u32) -> (u32, &[u8]) {
        self.enc.encode_datagram_with(VERSION_MAJOR, msg.msg_type(), reference, |buf| msg.emit(buf))
    }

    pub fn next_seq(&self) -> u32 {
        self.enc.next_seq()
    }

    pub fn reset_seq(&mut self) {
        self.enc.reset_seq()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn version_matches_table() {
        let t = table();
        assert_eq!((t.protocol.version_major, t.protocol.version_minor), (VERSION_MAJOR, VERSION_MINOR));
        assert_eq!(t.protocol.timestamp_frequency_hz, 1_000_000_000);
    }

    #[test]
    fn pixel_formats_match_table() {
        let pf = table().by_name("PixelFormat").unwrap();
        for e in &pf.entries {
            let f = pixel_format_from_code(e.value).unwrap_or_else(|| panic!("{} has no sensor format", e.name));
            assert_eq!(pixel_format_code(f), e.value);
        }
        assert_eq!(pf.entries.len(), 5);
    }
}
