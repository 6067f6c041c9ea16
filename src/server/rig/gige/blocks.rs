//! The last few GVSP blocks kept for PACKETRESEND, and how a block is cut
//! into packets: id 0 the leader, 1..=n the payload (packet size − 36
//! bytes each but the last), n + 1 the trailer. The first sending and a
//! resend go through the same code, so a resent packet is the packet.

use crate::protocol::gige::gvsp::{self, ImageInfo};

/// Blocks kept for resends (a host asks within a few frame times).
pub(super) const RESEND_BLOCKS: usize = 4;

pub(super) struct StoredBlock {
    pub block: u16,
    pub info: ImageInfo,
    pub data: Vec<u8>,
    /// Pixel bytes per payload packet when it was sent.
    pub per_packet: usize,
    valid: bool,
}

impl StoredBlock {
    /// Payload packets of the block.
    pub fn payload_packets(&self) -> u32 {
        self.data.len().div_ceil(self.per_packet.max(1)) as u32
    }

    /// Writes packet `id` into `buf`; `None` past the trailer.
    pub fn emit(&self, buf: &mut [u8], id: u32) -> Option<usize> {
        let n = self.payload_packets();
        Some(match id {
            0 => gvsp::emit_leader(buf, self.block, &self.info),
            i if i <= n => {
                let start = (i as usize - 1) * self.per_packet;
                let end = (start + self.per_packet).min(self.data.len());
                gvsp::emit_payload(buf, self.block, i, &self.data[start..end])
            }
            i if i == n + 1 => gvsp::emit_trailer(buf, self.block, i, self.info.height),
            _ => return None,
        })
    }
}

pub(super) struct BlockRing {
    slots: Vec<StoredBlock>,
    next: usize,
}

impl BlockRing {
    pub fn new() -> BlockRing {
        let empty = || StoredBlock { block: 0, info: ImageInfo { timestamp_ticks: 0, pixel_format: 0, width: 0, height: 0 }, data: Vec::new(), per_packet: 1, valid: false };
        BlockRing { slots: (0..RESEND_BLOCKS).map(|_| empty()).collect(), next: 0 }
    }

    /// Keeps a copy of a block about to be sent (its buffer grows to the
    /// frame size once, then is reused); returns its slot.
    pub fn store(&mut self, block: u16, info: ImageInfo, payload: &[u8], per_packet: usize) -> usize {
        let i = self.next;
        self.next = (self.next + 1) % self.slots.len();
        let s = &mut self.slots[i];
        s.block = block;
        s.info = info;
        s.per_packet = per_packet.max(1);
        s.data.clear();
        s.data.extend_from_slice(payload);
        s.valid = true;
        i
    }

    pub fn slot(&self, i: usize) -> &StoredBlock {
        &self.slots[i]
    }

    pub fn find(&self, block: u16) -> Option<&StoredBlock> {
        self.slots.iter().find(|s| s.valid && s.block == block)
    }
}

/// Packet faults for tests (`gige:...,gvsp_loss=N,gvsp_reorder`): the
/// first sending of a payload packet is dropped with probability N/1000,
/// or swapped with the next one; resends are never touched.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GvspFaults {
    pub loss_per_mille: u32,
    pub reorder: bool,
}

/// A deterministic generator for the faults (xorshift64*), so a test sees
/// the same losses on every run.
pub(super) struct FaultRng(u64);

impl FaultRng {
    pub fn new() -> FaultRng {
        FaultRng(0x9E37_79B9_7F4A_7C15)
    }

    pub fn per_mille(&mut self) -> u32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 33) as u32 % 1000
    }
}
