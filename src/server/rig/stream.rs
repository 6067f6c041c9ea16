//! A UGCP byte-stream link of a rig (pty, serial, loopback): the reader
//! thread COBS-decodes what arrives and hands requests over; the device
//! thread sends replies, events and frames on a second handle. A serial
//! port that vanishes is not the end of the link: it reports
//! [`LinkError::Lost`] and reopens itself, and its line events reach the
//! rig as `Input::Line`.

use super::{Input, PortTx, ReaderCtx, Request};
use crate::link::{Device, LinkError};
use crate::protocol::{Codec, Decoded, Decoder, EventRepr, FrameHeaderRepr, Message, NO_REF};
use crate::server::{send_frame_chunks, send_soft};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How long a reader waits on its link before it looks at the stop flag.
const READER_POLL: Duration = Duration::from_millis(20);

pub(crate) struct StreamTx {
    link: Box<dyn Device>,
    codec: Codec,
    chunk_len: usize,
    timeout: Duration,
}

impl PortTx for StreamTx {
    fn reply(&mut self, msg: &Message<'_>, reference: u32) -> Result<(), LinkError> {
        send_soft(self.link.as_mut(), &mut self.codec, msg, reference, self.timeout)
    }

    fn event(&mut self, event: &EventRepr) -> Result<(), LinkError> {
        send_soft(self.link.as_mut(), &mut self.codec, &Message::Event(*event), NO_REF, self.timeout)
    }

    fn frame(&mut self, header: &FrameHeaderRepr, payload: &[u8]) -> Result<(), LinkError> {
        send_frame_chunks(self.link.as_mut(), &mut self.codec, header, payload, self.chunk_len, self.timeout)
    }
}

/// Starts the reader of `link` and returns the sending half.
pub(crate) fn start(link: Box<dyn Device>, send_timeout: Duration, ctx: ReaderCtx) -> Result<(Box<dyn PortTx>, JoinHandle<()>), LinkError> {
    let tx_link = link.try_clone()?;
    let chunk_len = link.capabilities().max_chunk.clamp(1, crate::protocol::MAX_CHUNK_DATA);
    let handle = std::thread::Builder::new()
        .name(format!("undique-link-{}", ctx.port))
        .spawn(move || read_loop(link, ctx))
        .map_err(LinkError::Io)?;
    Ok((Box::new(StreamTx { link: tx_link, codec: Codec::new(), chunk_len, timeout: send_timeout }), handle))
}

fn read_loop(mut link: Box<dyn Device>, ctx: ReaderCtx) {
    let mut decoder = Decoder::new();
    let mut buf = vec![0u8; 16 * 1024];
    let mut reported_drops = 0;
    let mut reported = decoder.stats();
    while !ctx.stopped() {
        let r = link.recv(&mut buf, READER_POLL);
        // Line events (UART errors, a port gone and back) before the bytes.
        while let Some(event) = link.line_event() {
            if !ctx.send(Input::Line { port: ctx.port, event }) {
                return;
            }
        }
        let n = match r {
            Ok(n) => n,
            // The link reopens a lost port by itself: not final. What the
            // decoder held of a frame cut off is dropped as it resyncs.
            Err(LinkError::Lost(_)) => 0,
            Err(e) => {
                ctx.send(Input::Down { port: ctx.port, reason: e.to_string() });
                return;
            }
        };
        let at = Instant::now();
        let mut input = &buf[..n];
        let mut last_error = None;
        loop {
            match decoder.decode(&mut input) {
                None => break,
                Some(Decoded::Frame(f)) => {
                    let request = Request::new(f.version(), f.msg_type(), f.seq(), f.payload());
                    if !ctx.send(Input::Request { port: ctx.port, request, at }) {
                        return;
                    }
                }
                Some(Decoded::Dropped(e)) => {
                    // The first drop of a batch is reported at once, in stream order.
                    if last_error.is_none() {
                        reported_drops = decoder.stats().frames_dropped;
                        ctx.send(Input::RxStats { port: ctx.port, stats: decoder.stats(), last_error: Some(e) });
                    }
                    last_error = Some(e);
                }
            }
        }
        let stats = decoder.stats();
        if stats.frames_dropped > reported_drops || (n > 0 && stats.seq_gaps > 0) {
            reported_drops = stats.frames_dropped;
            reported = stats;
            ctx.send(Input::RxStats { port: ctx.port, stats, last_error });
        } else if n == 0 && stats != reported {
            // An idle poll: the good frames' count reaches the rig's stats too.
            reported = stats;
            ctx.send(Input::RxStats { port: ctx.port, stats, last_error: None });
        }
    }
}
