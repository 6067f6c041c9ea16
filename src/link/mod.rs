//! Links: how protocol bytes reach the receiver software. A [`Device`] is a
//! byte pipe with timeouts (in the spirit of smoltcp's `phy::Device`), one
//! backend per file — [`loopback`] (in-process), [`pty`] (a pseudo-terminal
//! the client opens like a serial port), [`serial`] (a real serial port or
//! USB CDC-ACM adapter), [`fake`] (scripted, for tests) —
//! and wrappers that stack on any device: [`FaultInjector`], [`Tracer`] and
//! [`Paced`] (a UART's line rate on a medium that has none).
//!
//! Further backends slot in as further files: byte-stream
//! media (serial, USB CDC-ACM) reuse the COBS framing unchanged; a datagram
//! medium (CAN FD, USB bulk) reports `Medium::Datagram` with its MTU, and the
//! server sizes frame chunks from [`DeviceCapabilities::max_chunk`].
//! [`usb`] holds the USB bulk links (a mock twin, the Linux gadget).

pub mod can;
pub mod fake;
pub mod fault;
pub mod icount;
pub mod loopback;
pub mod paced;
pub mod pty;
pub mod serial;
pub mod tracer;
pub mod usb;

pub use fault::{FaultConfig, FaultInjector};
pub use loopback::Loopback;
pub use paced::{LineRate, Paced};
pub use pty::PtyLink;
pub use serial::{SerialLink, SerialSettings, SerialSpec};
pub use tracer::Tracer;

use std::time::Duration;

/// What kind of medium a device is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Medium {
    /// An ordered byte stream without boundaries (pty, UART, USB CDC-ACM).
    ByteStream,
    /// Packets of at most `mtu` bytes (CAN FD, USB bulk endpoints).
    Datagram { mtu: usize },
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DeviceCapabilities {
    pub medium: Medium,
    /// Most pixel bytes the server should put in one FrameChunk.
    pub max_chunk: usize,
    /// Line rate in bits per second, when the medium is rate-limited (a
    /// paced pty: its baud; bytes/s is that over the bits per character).
    pub bit_rate: Option<u64>,
}

impl Default for DeviceCapabilities {
    fn default() -> Self {
        DeviceCapabilities {
            medium: Medium::ByteStream,
            max_chunk: crate::protocol::MAX_CHUNK_DATA,
            bit_rate: None,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("link I/O error: {0}")]
    Io(#[from] std::io::Error),
    /// The peer did not take the data in time; `written` bytes went out.
    #[error("link stalled after {written} of {len} bytes")]
    Stalled { written: usize, len: usize },
    /// The other end is gone for good.
    #[error("link closed")]
    Closed,
    /// A datagram did not fit the receive buffer (it was discarded).
    #[error("a datagram of {len} bytes does not fit the {max}-byte buffer")]
    Oversize { len: usize, max: usize },
    #[error("{0}")]
    Unsupported(&'static str),
    /// The port went away (a USB-serial adapter unplugged); the link
    /// reopens it by itself, so this is not final.
    #[error("port lost: {0} (reopening)")]
    Lost(String),
    /// The endpoint halted (USB stall); the peer clears it.
    #[error("the endpoint is halted")]
    Halted,
    /// The peer is gone for now (USB unplug, bus reset) and may come back.
    #[error("the peer is disconnected")]
    Disconnected,
    /// A datagram was cut short (USB stall or reset mid-transfer) and discarded.
    #[error("a datagram was cut short after {len} bytes")]
    Truncated { len: usize },
}

/// What a link saw on its line besides bytes: the errors a UART reports
/// (counted since the last event of the kind) and a port that vanished
/// and came back. A pty has none of these.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LineEvent {
    /// Characters lost because the receiver was not read in time.
    Overrun(u32),
    /// Line breaks (the line held low longer than a character).
    Break(u32),
    /// Characters without a valid stop bit.
    Framing(u32),
    Parity(u32),
    /// The port disappeared; the link polls to reopen the same path.
    Vanished,
    /// The port is back under the same path.
    Reopened,
}

/// A byte link, server side.
pub trait Device: Send {
    /// Reads what is available into `buf`, waiting up to `timeout` for the
    /// first byte; `Ok(0)` when nothing came.
    fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, LinkError>;

    /// Sends all of `data`, waiting up to `timeout` for room in total;
    /// `Stalled` when the peer did not take it all in time.
    fn send(&mut self, data: &[u8], timeout: Duration) -> Result<(), LinkError>;

    fn capabilities(&self) -> DeviceCapabilities {
        DeviceCapabilities::default()
    }

    /// A second handle on the same link, so that one thread can receive
    /// while another sends (the multi-link server does this). Only one
    /// handle should receive.
    fn try_clone(&self) -> Result<Box<dyn Device>, LinkError> {
        Err(LinkError::Unsupported("this link cannot be shared between threads"))
    }

    /// The next line event not yet taken (the receiving handle asks after
    /// each `recv`); `None` when there is none or the medium has no line.
    fn line_event(&mut self) -> Option<LineEvent> {
        None
    }
}

/// A link that carries whole messages rather than a byte stream: each send
/// is one datagram and each receive returns one (kernel ISO-TP sockets, USB
/// bulk transfers). UGCP frames travel on it without COBS.
pub trait DatagramDevice: Send {
    /// Sends `msg` as one datagram, waiting up to `timeout` for it to go out.
    fn send_datagram(&mut self, msg: &[u8], timeout: Duration) -> Result<(), LinkError>;

    /// Waits up to `timeout` for one datagram and copies it into `buf`;
    /// `Ok(None)` when nothing came. A datagram longer than `buf` is
    /// discarded and reported as `LinkError::Oversize`.
    fn recv_datagram(&mut self, buf: &mut [u8], timeout: Duration) -> Result<Option<usize>, LinkError>;

    /// Largest datagram the link carries, bytes.
    fn max_datagram(&self) -> usize;

    /// A second handle on the same link (see [`Device::try_clone`]).
    fn try_clone(&self) -> Result<Box<dyn DatagramDevice>, LinkError>;

    /// What the link lost after `send_datagram` had accepted it: a link
    /// that queues datagrams for a writer thread (the USB gadget) learns of
    /// a failed write only later.
    fn tx_losses(&self) -> TxLosses {
        TxLosses::default()
    }
}

/// Datagrams accepted for sending that never reached the wire, and the
/// distinct images (frame ids of FrameHeader/FrameChunk) they belonged to.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TxLosses {
    pub datagrams: u64,
    pub frames: u64,
}

impl<D: Device + ?Sized> Device for Box<D> {
    fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, LinkError> {
        (**self).recv(buf, timeout)
    }
    fn send(&mut self, data: &[u8], timeout: Duration) -> Result<(), LinkError> {
        (**self).send(data, timeout)
    }
    fn capabilities(&self) -> DeviceCapabilities {
        (**self).capabilities()
    }
    fn try_clone(&self) -> Result<Box<dyn Device>, LinkError> {
        (**self).try_clone()
    }
    fn line_event(&mut self) -> Option<LineEvent> {
        (**self).line_event()
    }
}
