//! A UGCP datagram link of a rig (the kernel's ISO-TP sockets, USB bulk):
//! one UGCP frame per datagram, without COBS. CAN-borne datagram links
//! carry control and status, never frames (the link spec refuses them);
//! a USB link carries frames as a FrameHeader datagram and FrameChunk
//! datagrams sized so that each fits one datagram.

use super::{Input, PortTx, ReaderCtx, Request};
use crate::link::{DatagramDevice, LinkError, TxLosses};
use crate::protocol::framing::MAX_FRAME_LEN;
use crate::protocol::{Codec, Decoded, Decoder, EventRepr, FrameError, FrameHeaderRepr, Message, MAX_CHUNK_DATA, NO_REF};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

const READER_POLL: Duration = Duration::from_millis(20);

pub(crate) struct DatagramTx {
    link: Box<dyn DatagramDevice>,
    codec: Codec,
    timeout: Duration,
    /// Pixel bytes per FrameChunk: what fits one datagram.
    chunk_len: usize,
}

/// Pixel bytes per FrameChunk on a link of `max_datagram` bytes.
pub(crate) fn chunk_len(max_datagram: usize) -> usize {
    max_datagram.saturating_sub(crate::link::usb::CHUNK_OVERHEAD).clamp(1, MAX_CHUNK_DATA)
}

impl DatagramTx {
    fn send(&mut self, msg: &Message<'_>, reference: u32) -> Result<(), LinkError> {
        let (_, bytes) = self.codec.encode_datagram(msg, reference);
        match self.link.send_datagram(bytes, self.timeout) {
            Err(LinkError::Stalled { .. }) => Ok(()),
            other => other,
        }
    }
}

impl PortTx for DatagramTx {
    fn reply(&mut self, msg: &Message<'_>, reference: u32) -> Result<(), LinkError> {
        self.send(msg, reference)
    }

    fn event(&mut self, event: &EventRepr) -> Result<(), LinkError> {
        self.send(&Message::Event(*event), NO_REF)
    }

    /// Unlike replies, a frame's datagram that does not go out fails the
    /// frame (the core counts it dropped): the host could not rebuild it.
    fn frame(&mut self, header: &FrameHeaderRepr, payload: &[u8]) -> Result<(), LinkError> {
        let header = FrameHeaderRepr { chunk_len: self.chunk_len as u16, ..*header };
        let (_, bytes) = self.codec.encode_datagram(&Message::FrameHeader(header), NO_REF);
        self.link.send_datagram(bytes, self.timeout)?;
        let len = (header.payload_len as usize).min(payload.len());
        for (i, data) in payload[..len].chunks(self.chunk_len).enumerate() {
            let msg = Message::FrameChunk { frame_id: header.frame_id, offset: (i * self.chunk_len) as u32, data };
            let (_, bytes) = self.codec.encode_datagram(&msg, NO_REF);
            self.link.send_datagram(bytes, self.timeout)?;
        }
        Ok(())
    }

    fn tx_losses(&self) -> TxLosses {
        self.link.tx_losses()
    }
}

/// Starts the link's reader; frames go out in chunks of `chunk_bytes`
/// (at most, and by default, what one datagram holds).
pub(crate) fn start(link: Box<dyn DatagramDevice>, send_timeout: Duration, chunk_bytes: Option<usize>, ctx: ReaderCtx) -> Result<(Box<dyn PortTx>, JoinHandle<()>), LinkError> {
    let tx_link = link.try_clone()?;
    let most = chunk_len(link.max_datagram());
    let chunk_len = chunk_bytes.map_or(most, |c| c.clamp(1, most));
    let handle = std::thread::Builder::new()
        .name(format!("undique-link-{}", ctx.port))
        .spawn(move || read_loop(link, ctx))
        .map_err(LinkError::Io)?;
    Ok((Box::new(DatagramTx { link: tx_link, codec: Codec::new(), timeout: send_timeout, chunk_len }), handle))
}

fn read_loop(mut link: Box<dyn DatagramDevice>, ctx: ReaderCtx) {
    let mut decoder = Decoder::new();
    let mut buf = vec![0u8; MAX_FRAME_LEN];
    let mut reported = decoder.stats();
    while !ctx.stopped() {
        match link.recv_datagram(&mut buf, READER_POLL) {
            Ok(None) => {
                // An idle poll: the good frames' count reaches the rig's stats too.
                if decoder.stats() != reported {
                    reported = decoder.stats();
                    ctx.send(Input::RxStats { port: ctx.port, stats: reported, last_error: None });
                }
            }
            Ok(Some(n)) => {
                let at = Instant::now();
                match decoder.decode_datagram(&buf[..n]) {
                    Decoded::Frame(f) => {
                        let request = Request::new(f.version(), f.msg_type(), f.seq(), f.payload());
                        if !ctx.send(Input::Request { port: ctx.port, request, at }) {
                            return;
                        }
                    }
                    Decoded::Dropped(e) => {
                        ctx.send(Input::RxStats { port: ctx.port, stats: decoder.stats(), last_error: Some(e) });
                    }
                }
            }
            Err(LinkError::Oversize { len, .. }) => {
                // Counted as an oversized frame, like a byte stream's.
                decoder.record_drop(FrameError::Oversized, len);
                ctx.send(Input::RxStats { port: ctx.port, stats: decoder.stats(), last_error: Some(FrameError::Oversized) });
            }
            Err(LinkError::Truncated { len }) => {
                // A transfer cut short by a stall or reset: a truncated frame.
                decoder.record_drop(FrameError::Truncated(len), len);
                ctx.send(Input::RxStats { port: ctx.port, stats: decoder.stats(), last_error: Some(FrameError::Truncated(len)) });
            }
            Err(e @ (LinkError::Closed | LinkError::Unsupported(_))) => {
                ctx.send(Input::Down { port: ctx.port, reason: e.to_string() });
                return;
            }
            // Disconnected (USB unplug) and I/O errors: the link may come
            // back, so the reader keeps trying.
            Err(_) => std::thread::sleep(READER_POLL),
        }
    }
}
