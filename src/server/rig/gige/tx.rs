//! The device side of the GigE link: the acknowledges of the requests
//! that went through the device, and the frames as GVSP blocks.

use super::blocks::FaultRng;
use super::registers::encode_register;
use super::*;


pub(super) struct GigeTx {
    shared: Arc<Shared>,
    packet: Vec<u8>,
    ack: [u8; gvcp::MAX_PACKET],
    value: [u8; 256],
    rng: FaultRng,
}

/// Waits the inter-packet delay (`GevSCPD`, in ticks of 1 ns) before every
/// packet but a block's first.
fn pace(delay_ticks: u32, sent: u64) {
    if delay_ticks > 0 && sent > 0 {
        let until = Instant::now() + Duration::from_nanos(u64::from(delay_ticks));
        while Instant::now() < until {
            std::hint::spin_loop();
        }
    }
}

/// Answers a PACKETRESEND: packets `first..=last` of a kept block again
/// (from the GVCP thread; the standard gives it no acknowledge).
pub(super) fn resend(shared: &Shared, block: u16, first: u32, last: u32) {
    let Some((dest, _, delay)) = shared.destination() else { return };
    let ring = shared.blocks.lock().unwrap_or_else(|e| e.into_inner());
    let mut buf = [0u8; MAX_PACKET_SIZE];
    let mut resent = 0u64;
    let found = ring.find(block).is_some();
    if let Some(b) = ring.find(block) {
        for id in first..=last.min(b.payload_packets() + 1) {
            if let Some(n) = b.emit(&mut buf, id) {
                pace(delay, resent);
                if shared.stream.send_to(&buf[..n], dest).is_ok() {
                    resent += 1;
                }
            }
        }
    }
    drop(ring);
    let mut st = shared.lock();
    st.stats.resend_requests += 1;
    st.stats.packets_resent += resent;
    if !found {
        st.stats.resend_unavailable += 1;
    }
}

impl GigeTx {
    pub(super) fn new(shared: Arc<Shared>) -> GigeTx {
        GigeTx { shared, packet: vec![0u8; MAX_PACKET_SIZE], ack: [0u8; gvcp::MAX_PACKET], value: [0u8; 256], rng: FaultRng::new() }
    }

    /// The GVCP acknowledge of the UGCP reply to a register access.
    fn acknowledge(&mut self, msg: &Message<'_>, reference: u32) -> Result<(), LinkError> {
        let p = {
            let mut st = self.shared.lock();
            let Some(slot) = st.pending.iter().position(|p| p.is_some_and(|p| p.seq == reference)) else { return Ok(()) };
            st.pending[slot].take().expect("found")
        };
        let h = gvcp::HEADER_LEN;
        let code = gvcp::ack_code(p.command);
        let n = match msg {
            Message::FeatureValue { value, .. } => {
                let _ = encode_register(value, &mut self.value);
                let (o, l) = (p.offset as usize, p.len as usize);
                let _ = p.ty;
                if p.command == command::READMEM {
                    self.ack[h..h + 4].copy_from_slice(&p.address.to_be_bytes());
                    self.ack[h + 4..h + 4 + l].copy_from_slice(&self.value[o..o + l]);
                    gvcp::emit_ack(&mut self.ack, Status::Success, code, p.req_id, 4 + l)
                } else {
                    self.ack[h..h + 4].copy_from_slice(&self.value[o..o + 4]);
                    gvcp::emit_ack(&mut self.ack, Status::Success, code, p.req_id, 4)
                }
            }
            Message::WriteAck { .. } | Message::ExecuteAck { .. } => {
                let index = if p.command == command::WRITEMEM { p.len as u16 } else { 1 };
                self.ack[h..h + 2].fill(0);
                self.ack[h + 2..h + 4].copy_from_slice(&index.to_be_bytes());
                gvcp::emit_ack(&mut self.ack, Status::Success, code, p.req_id, 4)
            }
            Message::Error { code: e, .. } => {
                let status = status_of(*e);
                let len = if matches!(p.command, command::WRITEREG | command::WRITEMEM) {
                    self.ack[h..h + 4].fill(0);
                    4
                } else {
                    0
                };
                gvcp::emit_ack(&mut self.ack, status, code, p.req_id, len)
            }
            _ => return Ok(()),
        };
        self.shared.gvcp.send_to(&self.ack[..n], p.host).map(|_| ()).map_err(LinkError::Io)
    }
}

/// A UGCP error code as a GVCP status.
pub(super) fn status_of(code: u16) -> Status {
    use crate::protocol::ErrorCode as E;
    match code {
        // Read-only registers are refused by the link itself (WriteProtect);
        // the device's AccessDenied is the link's roles.
        c if c == E::AccessDenied as u16 => Status::AccessDenied,
        c if c == E::UnknownFeature as u16 => Status::InvalidAddress,
        c if c == E::OutOfRange as u16 || c == E::WrongType as u16 => Status::InvalidParameter,
        c if c == E::WrongState as u16 => Status::Busy,
        _ => Status::Error,
    }
}

impl PortTx for GigeTx {
    fn reply(&mut self, msg: &Message<'_>, reference: u32) -> Result<(), LinkError> {
        self.acknowledge(msg, reference)
    }

    /// Events would go on the message channel, which this device does not
    /// have (MESSAGE_CHANNELS = 0).
    fn event(&mut self, _event: &EventRepr) -> Result<(), LinkError> {
        Ok(())
    }

    /// One GVSP block to the stream channel; none open: the frame is not
    /// delivered, which the core counts. The block is kept for resends.
    fn frame(&mut self, header: &FrameHeaderRepr, payload: &[u8]) -> Result<(), LinkError> {
        let Some((dest, size, delay)) = self.shared.destination() else {
            return Err(LinkError::Stalled { written: 0, len: payload.len() });
        };
        let info = gvsp::ImageInfo {
            timestamp_ticks: header.timestamp_ns,
            pixel_format: header.pixel_format,
            width: u32::from(header.width),
            height: u32::from(header.height),
        };
        let len = (header.payload_len as usize).min(payload.len());
        let per = gvsp::data_per_packet(size).min(MAX_PACKET_SIZE - gvsp::HEADER_LEN);
        let mut ring = self.shared.blocks.lock().unwrap_or_else(|e| e.into_inner());
        let slot = ring.store(gvsp::block_id(header.frame_id), info, &payload[..len], per);
        let b = ring.slot(slot);
        let last = b.payload_packets() + 1;
        let faults = self.shared.faults;
        let (mut sent, mut dropped) = (0u64, 0u64);
        let mut id = 0;
        while id <= last {
            let is_payload = id >= 1 && id < last;
            if is_payload && faults.loss_per_mille > 0 && self.rng.per_mille() < faults.loss_per_mille {
                dropped += 1;
                id += 1;
                continue;
            }
            // Reordering: the next payload packet goes first.
            let swap = is_payload && id + 1 < last && faults.reorder && self.rng.per_mille() < 100;
            for k in if swap { [id + 1, id] } else { [id, u32::MAX] } {
                let Some(n) = b.emit(&mut self.packet, k) else { continue };
                pace(delay, sent);
                self.shared.stream.send_to(&self.packet[..n], dest).map_err(LinkError::Io)?;
                sent += 1;
            }
            id += if swap { 2 } else { 1 };
        }
        drop(ring);
        let mut st = self.shared.lock();
        st.stats.blocks_sent += 1;
        st.stats.packets_sent += sent;
        st.stats.packets_dropped_by_fault += dropped;
        Ok(())
    }
}
