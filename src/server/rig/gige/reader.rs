//! The GVCP side of the GigE link: one thread answers every command,
//! the link's own registers at once, a feature's through the device.

use super::registers::{discovery_ack, read_local, read_memory, write_local};
use super::*;


pub(super) fn read_loop(sock: UdpSocket, broadcast: Option<UdpSocket>, shared: Arc<Shared>, ctx: ReaderCtx) {
    let mut buf = [0u8; 1500];
    let mut out = [0u8; gvcp::MAX_PACKET];
    let mut reported = DecoderStats::default();
    while !ctx.stopped() {
        expire_heartbeat(&shared);
        // Broadcast discoveries (only those: nothing else is broadcast).
        while let Some(Ok((n, host))) = broadcast.as_ref().map(|b| b.recv_from(&mut buf)) {
            let is_discovery = Command::parse(&buf[..n]).is_ok_and(|c| c.command == command::DISCOVERY);
            if is_discovery && shared.on_our_network(host) {
                if let Some(len) = handle_command(&shared, &buf[..n], host, &mut out, &ctx) {
                    // A host this address cannot reach gets no answer.
                    let _ = sock.send_to(&out[..len], host);
                }
            }
        }
        let (n, host) = match sock.recv_from(&mut buf) {
            Ok(r) => r,
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut | std::io::ErrorKind::Interrupted) => {
                let s = shared.lock().stats;
                let now = DecoderStats { frames_ok: s.commands, frames_dropped: s.malformed, ..DecoderStats::default() };
                if now != reported {
                    reported = now;
                    ctx.send(Input::RxStats { port: ctx.port, stats: now, last_error: None });
                }
                continue;
            }
            Err(_) => {
                std::thread::sleep(READER_POLL);
                continue;
            }
        };
        let reply = handle_command(&shared, &buf[..n], host, &mut out, &ctx);
        // A malformed command is reported before it is answered, so that a
        // host that has the answer finds it counted.
        let s = shared.lock().stats;
        if s.malformed != reported.frames_dropped {
            reported = DecoderStats { frames_ok: s.commands, frames_dropped: s.malformed, ..DecoderStats::default() };
            ctx.send(Input::RxStats { port: ctx.port, stats: reported, last_error: None });
        }
        if let Some(len) = reply {
            let _ = sock.send_to(&out[..len], host);
        }
    }
}

/// The controller's privilege ends when it has been silent too long.
pub(super) fn expire_heartbeat(shared: &Shared) {
    let mut st = shared.lock();
    if st.controller.is_some() && st.last_contact.elapsed() > Duration::from_millis(u64::from(st.heartbeat_ms)) {
        st.controller = None;
        st.ccp = 0;
        st.stats.heartbeat_expiries += 1;
    }
}

/// Answers one datagram; the length of the acknowledge to send, if any
/// now (a feature register is answered later by the device thread).
pub(super) fn handle_command(shared: &Shared, d: &[u8], host: SocketAddr, out: &mut [u8], ctx: &ReaderCtx) -> Option<usize> {
    let c = match Command::parse(d) {
        Ok(c) => c,
        Err(_) => {
            shared.lock().stats.malformed += 1;
            // A header we can read gets an answer; noise does not.
            if d.len() >= gvcp::HEADER_LEN && d[0] == gvcp::KEY && d[1] & gvcp::FLAG_ACK_REQUIRED != 0 {
                let cmd = u16::from_be_bytes([d[2], d[3]]);
                let id = u16::from_be_bytes([d[6], d[7]]);
                return Some(gvcp::emit_ack(out, Status::InvalidHeader, gvcp::ack_code(cmd), id, 0));
            }
            return None;
        }
    };
    let ack = |out: &mut [u8], status, len| gvcp::emit_ack(out, status, gvcp::ack_code(c.command), c.req_id, len);
    let request = match c.request() {
        Ok(r) => r,
        Err(_) => {
            shared.lock().stats.malformed += 1;
            return Some(ack(out, Status::InvalidParameter, 0));
        }
    };
    {
        let mut st = shared.lock();
        st.stats.commands += 1;
        if st.controller == Some(host) {
            st.last_contact = Instant::now();
        }
    }
    use gvcp::Request as R;
    match request {
        R::Discovery => {
            let n = discovery_ack(shared, &mut out[gvcp::HEADER_LEN..]);
            Some(gvcp::emit_ack(out, Status::Success, command::DISCOVERY_ACK, c.req_id, n))
        }
        R::ReadReg { addresses } => {
            let count = addresses.len() / 4;
            if count == 1 {
                let a = gvcp::Request::read_address(addresses, 0);
                if let Some(r) = feature_request(shared, a, 4, c, host, None, ctx) {
                    return r.map(|status| ack(out, status, 0));
                }
            }
            for i in 0..count {
                let a = gvcp::Request::read_address(addresses, i);
                match read_local(shared, a) {
                    Some(v) => out[gvcp::HEADER_LEN + 4 * i..gvcp::HEADER_LEN + 4 * i + 4].copy_from_slice(&v.to_be_bytes()),
                    None => return Some(ack(out, if !a.is_multiple_of(4) { Status::BadAlignment } else { Status::InvalidAddress }, 4 * i)),
                }
            }
            Some(ack(out, Status::Success, 4 * count))
        }
        R::WriteReg { pairs } => {
            let count = pairs.len() / 8;
            if !may_write(shared, host, pairs) {
                shared.lock().stats.access_denied += 1;
                return Some(write_ack(out, c, Status::AccessDenied, 0));
            }
            if count == 1 {
                let (a, v) = gvcp::Request::write_pair(pairs, 0);
                if let Some(r) = feature_request(shared, a, 4, c, host, Some(&v.to_be_bytes()), ctx) {
                    return r.map(|status| write_ack(out, c, status, 0));
                }
            }
            for i in 0..count {
                let (a, v) = gvcp::Request::write_pair(pairs, i);
                if let Err(status) = write_local(shared, a, v, host) {
                    return Some(write_ack(out, c, status, i));
                }
            }
            Some(write_ack(out, c, Status::Success, count))
        }
        R::ReadMem { address, count } => {
            if count == 0 || count > gvcp::MAX_MEM || count % 4 != 0 || address % 4 != 0 {
                return Some(ack(out, Status::InvalidParameter, 0));
            }
            if let Some(r) = feature_request(shared, address, count as u32, c, host, None, ctx) {
                return r.map(|status| ack(out, status, 0));
            }
            out[gvcp::HEADER_LEN..gvcp::HEADER_LEN + 4].copy_from_slice(&address.to_be_bytes());
            let data = &mut out[gvcp::HEADER_LEN + 4..gvcp::HEADER_LEN + 4 + count];
            match read_memory(shared, address, data) {
                Ok(()) => Some(ack(out, Status::Success, 4 + count)),
                Err(status) => Some(ack(out, status, 0)),
            }
        }
        R::WriteMem { address, data } => {
            if data.is_empty() || data.len() > gvcp::MAX_MEM || data.len() % 4 != 0 || address % 4 != 0 {
                return Some(write_ack(out, c, Status::InvalidParameter, 0));
            }
            if !may_write_mem(shared, host, address) {
                shared.lock().stats.access_denied += 1;
                return Some(write_ack(out, c, Status::AccessDenied, 0));
            }
            if let Some(r) = feature_request(shared, address, data.len() as u32, c, host, Some(data), ctx) {
                return r.map(|status| write_ack(out, c, status, 0));
            }
            for (i, w) in data.chunks_exact(4).enumerate() {
                let v = u32::from_be_bytes([w[0], w[1], w[2], w[3]]);
                if let Err(status) = write_local(shared, address + 4 * i as u32, v, host) {
                    return Some(write_ack(out, c, status, 4 * i));
                }
            }
            Some(write_ack(out, c, Status::Success, data.len()))
        }
        R::PacketResend { block, first, last } => {
            super::tx::resend(shared, block, first, last);
            None
        }
        R::Other(_) => {
            shared.lock().stats.not_implemented += 1;
            Some(ack(out, Status::NotImplemented, 0))
        }
    }
}

/// WRITEREG_ACK and WRITEMEM_ACK: reserved, then how many registers (or
/// bytes) were written before the status.
pub(super) fn write_ack(out: &mut [u8], c: Command<'_>, status: Status, index: usize) -> usize {
    out[gvcp::HEADER_LEN..gvcp::HEADER_LEN + 2].fill(0);
    out[gvcp::HEADER_LEN + 2..gvcp::HEADER_LEN + 4].copy_from_slice(&(index as u16).to_be_bytes());
    gvcp::emit_ack(out, status, gvcp::ack_code(c.command), c.req_id, 4)
}

/// Writes need the control privilege, except a CCP write that takes a
/// privilege nobody holds (or that the holder gives up).
pub(super) fn may_write(shared: &Shared, host: SocketAddr, pairs: &[u8]) -> bool {
    let st = shared.lock();
    match st.controller {
        Some(c) => c == host,
        None => (0..pairs.len() / 8).all(|i| gvcp::Request::write_pair(pairs, i).0 == regmap::CCP),
    }
}

pub(super) fn may_write_mem(shared: &Shared, host: SocketAddr, address: u32) -> bool {
    let st = shared.lock();
    st.controller == Some(host) || (st.controller.is_none() && address == regmap::CCP)
}

/// A register access that lands in a feature's block: `None` if it does
/// not; `Some(None)` when the UGCP request is on its way (the device
/// thread acknowledges); `Some(Some(status))` when refused at once.
pub(super) fn feature_request(shared: &Shared, address: u32, len: u32, c: Command<'_>, host: SocketAddr, write: Option<&[u8]>, ctx: &ReaderCtx) -> Option<Option<Status>> {
    let (id, offset) = regmap::feature_at(address)?;
    let Some(f) = table().by_id(id) else { return Some(Some(Status::InvalidAddress)) };
    let reg_len = regmap::register_len(f.ty);
    if offset + len > reg_len {
        return Some(Some(Status::InvalidAddress));
    }
    let mut payload = [0u8; 300];
    let (ty, n) = match write {
        None => (msg_type::READ_FEATURE, Message::ReadFeature { id }.emit(&mut payload)),
        Some(_) if f.access == crate::protocol::Access::RO => return Some(Some(Status::WriteProtect)),
        Some(data) => {
            // A value register is written whole (8-byte registers by WRITEMEM).
            if offset != 0 || (len != reg_len && f.ty != FeatureType::String) {
                return Some(Some(Status::InvalidParameter));
            }
            match decode_register(f.ty, data) {
                _ if f.ty == FeatureType::Command => (msg_type::EXECUTE, Message::Execute { id }.emit(&mut payload)),
                Some(RegValue::Int(v)) => (msg_type::WRITE_FEATURE, Message::WriteFeature { id, value: Value::Integer(v) }.emit(&mut payload)),
                Some(RegValue::Float(v)) => (msg_type::WRITE_FEATURE, Message::WriteFeature { id, value: Value::Float(v) }.emit(&mut payload)),
                Some(RegValue::Bool(v)) => (msg_type::WRITE_FEATURE, Message::WriteFeature { id, value: Value::Boolean(v) }.emit(&mut payload)),
                Some(RegValue::Enum(v)) => (msg_type::WRITE_FEATURE, Message::WriteFeature { id, value: Value::Enumeration(v) }.emit(&mut payload)),
                Some(RegValue::Str(s)) => {
                    let text = std::str::from_utf8(&s[..s.iter().position(|&b| b == 0).unwrap_or(s.len())]).unwrap_or("");
                    (msg_type::WRITE_FEATURE, Message::WriteFeature { id, value: Value::String(text) }.emit(&mut payload))
                }
                None => return Some(Some(Status::InvalidParameter)),
            }
        }
    };
    let seq = {
        let mut st = shared.lock();
        let Some(slot) = st.pending.iter().position(Option::is_none) else { return Some(Some(Status::Busy)) };
        let seq = st.next_seq;
        st.next_seq = st.next_seq.wrapping_add(1);
        st.pending[slot] = Some(Pending { seq, req_id: c.req_id, command: c.command, host, ty: f.ty, offset, len, address });
        seq
    };
    let request = Request::new(1, ty, seq, &payload[..n]);
    ctx.send(Input::Request { port: ctx.port, request, at: Instant::now() });
    Some(None)
}

pub(super) enum RegValue<'a> {
    Int(i64),
    Float(f64),
    Bool(bool),
    Enum(u32),
    Str(&'a [u8]),
}

pub(super) fn decode_register(ty: FeatureType, d: &[u8]) -> Option<RegValue<'_>> {
    let b8 = || -> Option<[u8; 8]> { d.get(..8)?.try_into().ok() };
    let b4 = || -> Option<[u8; 4]> { d.get(..4)?.try_into().ok() };
    Some(match ty {
        FeatureType::Integer => RegValue::Int(i64::from_be_bytes(b8()?)),
        FeatureType::Float => RegValue::Float(f64::from_be_bytes(b8()?)),
        FeatureType::Boolean => RegValue::Bool(u32::from_be_bytes(b4()?) != 0),
        FeatureType::Enumeration | FeatureType::Command => RegValue::Enum(u32::from_be_bytes(b4()?)),
        FeatureType::String => RegValue::Str(d),
    })
}
