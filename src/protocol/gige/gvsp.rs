//! GVSP, the GigE Vision stream protocol: an image block is a leader
//! packet, payload packets that carry the pixels, and a trailer packet,
//! all sent to the host's stream port. Standard (16-bit) block ids;
//! big-endian fields.
//!
//! Header (8 bytes): status (0), block id, then a word whose top byte is
//! the packet format (1 leader, 2 trailer, 3 generic payload; bit 7 would
//! mark the extended-id mode, unused here) and whose low 24 bits are the
//! packet id: 0 for the leader, 1..=n for the payload, n + 1 for the
//! trailer.

/// IP (20) + UDP (8) + GVSP header (8): what a packet of
/// `GevSCPSPacketSize` bytes spends besides the pixels.
pub const PACKET_OVERHEAD: usize = 36;
pub const HEADER_LEN: usize = 8;
/// Payload type of an uncompressed image.
pub const PAYLOAD_IMAGE: u16 = 0x0001;
pub const LEADER_LEN: usize = HEADER_LEN + 36;
pub const TRAILER_LEN: usize = HEADER_LEN + 8;

pub mod format {
    pub const LEADER: u8 = 1;
    pub const TRAILER: u8 = 2;
    pub const PAYLOAD: u8 = 3;
}

/// Block id of a UGCP frame id: ids 1..=65535 in turn (0 is reserved).
pub fn block_id(frame_id: u64) -> u16 {
    (frame_id % 65_535) as u16 + 1
}

fn header(buf: &mut [u8], block: u16, fmt: u8, packet_id: u32) {
    buf[0..2].copy_from_slice(&0u16.to_be_bytes());
    buf[2..4].copy_from_slice(&block.to_be_bytes());
    let word = (u32::from(fmt) << 24) | (packet_id & 0x00FF_FFFF);
    buf[4..8].copy_from_slice(&word.to_be_bytes());
}

/// What the leader says of an image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ImageInfo {
    pub timestamp_ticks: u64,
    pub pixel_format: u32,
    pub width: u32,
    pub height: u32,
}

/// Writes the leader into `buf` (at least [`LEADER_LEN`]); returns its length.
pub fn emit_leader(buf: &mut [u8], block: u16, image: &ImageInfo) -> usize {
    header(buf, block, format::LEADER, 0);
    let p = &mut buf[HEADER_LEN..LEADER_LEN];
    p[0..2].copy_from_slice(&0u16.to_be_bytes());
    p[2..4].copy_from_slice(&PAYLOAD_IMAGE.to_be_bytes());
    p[4..8].copy_from_slice(&((image.timestamp_ticks >> 32) as u32).to_be_bytes());
    p[8..12].copy_from_slice(&(image.timestamp_ticks as u32).to_be_bytes());
    p[12..16].copy_from_slice(&image.pixel_format.to_be_bytes());
    p[16..20].copy_from_slice(&image.width.to_be_bytes());
    p[20..24].copy_from_slice(&image.height.to_be_bytes());
    p[24..36].fill(0); // offsets x, y; paddings x, y
    LEADER_LEN
}

/// Writes payload packet `packet_id` (1-based) carrying `data`.
pub fn emit_payload(buf: &mut [u8], block: u16, packet_id: u32, data: &[u8]) -> usize {
    header(buf, block, format::PAYLOAD, packet_id);
    buf[HEADER_LEN..HEADER_LEN + data.len()].copy_from_slice(data);
    HEADER_LEN + data.len()
}

/// Writes the trailer (packet id `packet_id` = payload packets + 1).
pub fn emit_trailer(buf: &mut [u8], block: u16, packet_id: u32, height: u32) -> usize {
    header(buf, block, format::TRAILER, packet_id);
    buf[8..10].copy_from_slice(&0u16.to_be_bytes());
    buf[10..12].copy_from_slice(&PAYLOAD_IMAGE.to_be_bytes());
    buf[12..16].copy_from_slice(&height.to_be_bytes());
    TRAILER_LEN
}

/// Pixel bytes per payload packet for a `GevSCPSPacketSize` of `packet_size`.
pub fn data_per_packet(packet_size: usize) -> usize {
    packet_size.saturating_sub(PACKET_OVERHEAD).max(4)
}

/// A parsed GVSP packet (host side: tests and tools).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Packet<'a> {
    pub block: u16,
    pub format: u8,
    pub packet_id: u32,
    pub body: &'a [u8],
}

impl<'a> Packet<'a> {
    pub fn parse(d: &'a [u8]) -> Option<Packet<'a>> {
        if d.len() < HEADER_LEN {
            return None;
        }
        let word = u32::from_be_bytes([d[4], d[5], d[6], d[7]]);
        Some(Packet { block: u16::from_be_bytes([d[2], d[3]]), format: (word >> 24) as u8 & 0x0F, packet_id: word & 0x00FF_FFFF, body: &d[HEADER_LEN..] })
    }

    /// The image a leader announces.
    pub fn leader(&self) -> Option<ImageInfo> {
        let b = self.body;
        if self.format != format::LEADER || b.len() < 36 {
            return None;
        }
        let be32 = |o: usize| u32::from_be_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]);
        Some(ImageInfo {
            timestamp_ticks: (u64::from(be32(4)) << 32) | u64::from(be32(8)),
            pixel_format: be32(12),
            width: be32(16),
            height: be32(20),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_block_round_trips() {
        let mut b = [0u8; 64];
        let info = ImageInfo { timestamp_ticks: 0x1_2345_6789, pixel_format: 0x0110_0007, width: 128, height: 96 };
        let n = emit_leader(&mut b, block_id(7), &info);
        let p = Packet::parse(&b[..n]).unwrap();
        assert_eq!((p.block, p.format, p.packet_id), (8, format::LEADER, 0));
        assert_eq!(p.leader(), Some(info));
        let n = emit_payload(&mut b, 8, 3, &[1, 2, 3]);
        let p = Packet::parse(&b[..n]).unwrap();
        assert_eq!((p.format, p.packet_id, p.body), (format::PAYLOAD, 3, &[1u8, 2, 3][..]));
        let n = emit_trailer(&mut b, 8, 4, 96);
        assert_eq!(n, TRAILER_LEN);
        assert_eq!(Packet::parse(&b[..n]).unwrap().format, format::TRAILER);
        assert_eq!(block_id(65_534), 65_535);
        assert_eq!(block_id(65_535), 1);
        assert_eq!(data_per_packet(1500), 1464);
    }
}
