//! The host side of the USB bulk mapping (protocols/ugcp.md section 12):
//! [`RusbHost`] opens a device by `VID:PID[:SERIAL]` through rusb (libusb,
//! vendored), claims its vendor interface and does bulk transfers with the
//! ZLP rule; [`UsbStream`] makes any [`BulkHost`] (rusb, or the mock twin
//! in tests) a `Read + Write` byte stream for the existing [`Client`].
//!
//! Why an adapter rather than a second client: the client is written
//! against a COBS byte stream, and a datagram link maps onto one exactly.
//! Each transfer that arrives is COBS-encoded locally and followed by a
//! delimiter; each COBS frame the client writes is decoded and sent as one
//! transfer. COBS never touches the bus, so the wire is the datagram
//! mapping, bit for bit; the cost is one copy of each frame in memory.
//!
//! [`RusbHost`] keeps several IN transfers queued on the endpoint at all
//! times (libusb's asynchronous API) rather than polling with timed
//! synchronous reads: cancelling a timed-out read races with its
//! completion, and a transfer that completed in that window was reported
//! as timed out and then run together with the next one (1 frame in about
//! 500 under emulation, issue #12). A queued transfer is never cancelled
//! while the link is up, so no completion can be lost or merged.
//!
//! Hot unplug: a transfer that fails with `NoDevice` makes the stream
//! reopen the device by the same VID:PID[:SERIAL] (counted in
//! [`UsbLinkStats`]); until then reads time out, so the client's own
//! timeouts apply. What was in flight is lost, as the spec says; a caller
//! that sees `reconnects` grow should Identify again.
//!
//! [`Client`]: super::Client

mod rusb_host;

pub use rusb_host::RusbHost;

use crate::link::usb::{BulkHost, Direction, UsbError, RX_BUFFER};
use crate::protocol::cobs;
use crate::protocol::framing::{MAX_ENCODED_LEN, MAX_FRAME_LEN};
use std::io::{self, Read, Write};
use std::time::{Duration, Instant};

/// `VID:PID[:SERIAL]`, hexadecimal ids (with or without `0x`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UsbTarget {
    pub vid: u16,
    pub pid: u16,
    pub serial: Option<String>,
}

#[derive(Debug, PartialEq, Eq, thiserror::Error)]
#[error("`{0}` is not a USB device: expected VID:PID[:SERIAL] with hexadecimal ids, e.g. 1d6b:0105:UQ-0001")]
pub struct UsbTargetError(pub String);

impl UsbTarget {
    /// Parses `1d6b:0105` or `1d6b:0105:UQ-0001` (a leading `usb:` is allowed).
    pub fn parse(s: &str) -> Result<UsbTarget, UsbTargetError> {
        let bad = || UsbTargetError(s.to_string());
        let rest = s.strip_prefix("usb:").unwrap_or(s);
        let mut parts = rest.splitn(3, ':');
        let hex = |p: Option<&str>| {
            let p = p.ok_or_else(bad)?;
            let p = p.strip_prefix("0x").unwrap_or(p);
            if p.is_empty() || p.len() > 4 {
                return Err(bad());
            }
            u16::from_str_radix(p, 16).map_err(|_| bad())
        };
        let vid = hex(parts.next())?;
        let pid = hex(parts.next())?;
        let serial = match parts.next() {
            Some("") => return Err(bad()),
            s => s.map(str::to_string),
        };
        Ok(UsbTarget { vid, pid, serial })
    }
}

impl std::fmt::Display for UsbTarget {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:04x}:{:04x}", self.vid, self.pid)?;
        if let Some(s) = &self.serial {
            write!(f, ":{s}")?;
        }
        Ok(())
    }
}

/// What the USB stream saw beside the frames.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct UsbLinkStats {
    pub transfers_in: u64,
    /// IN transfers whose length was an exact multiple of the max packet
    /// size: the device ended each with a ZLP.
    pub zlp_transfers_in: u64,
    pub transfers_out: u64,
    /// Times the device went away (`NoDevice`).
    pub disconnects: u64,
    /// Successful reopens after a disconnect.
    pub reconnects: u64,
    /// Halts cleared (either endpoint).
    pub stalls: u64,
    /// Transfers too long for the mapping, discarded.
    pub oversize: u64,
    /// Bytes the client wrote that were not a valid COBS frame (not sent).
    pub bad_writes: u64,
}

/// A [`BulkHost`] as a COBS byte stream for [`Client`](super::Client).
pub struct UsbStream<H: BulkHost> {
    host: H,
    /// Bytes written by the client, up to the next delimiter.
    pending: Vec<u8>,
    /// COBS-encoded transfers waiting to be read.
    out: Vec<u8>,
    out_pos: usize,
    transfer: Vec<u8>,
    connected: bool,
    stats: UsbLinkStats,
    /// How long one `read` waits for a transfer (the client polls).
    pub read_timeout: Duration,
    /// How long a write, and a reopen after an unplug, may take.
    pub write_timeout: Duration,
}

impl<H: BulkHost> UsbStream<H> {
    pub fn new(host: H) -> UsbStream<H> {
        UsbStream {
            host,
            pending: Vec::with_capacity(MAX_ENCODED_LEN + 2),
            out: Vec::with_capacity(2 * (MAX_ENCODED_LEN + 1)),
            out_pos: 0,
            transfer: vec![0; RX_BUFFER],
            connected: true,
            stats: UsbLinkStats::default(),
            read_timeout: Duration::from_millis(5),
            write_timeout: Duration::from_secs(1),
        }
    }

    pub fn stats(&self) -> UsbLinkStats {
        self.stats
    }

    pub fn host_mut(&mut self) -> &mut H {
        &mut self.host
    }

    fn lost(&mut self) {
        if std::mem::take(&mut self.connected) {
            self.stats.disconnects += 1;
        }
    }

    /// One reopen attempt; true when the device is back.
    fn try_reopen(&mut self) -> bool {
        match self.host.reopen() {
            Ok(()) => {
                self.connected = true;
                self.stats.reconnects += 1;
                true
            }
            Err(_) => false,
        }
    }

    /// Sends one frame as one transfer: clears a stall and retries once,
    /// reopens after an unplug (until `write_timeout`) and retries.
    fn send_frame(&mut self, frame: &[u8]) -> io::Result<()> {
        let deadline = Instant::now() + self.write_timeout;
        let mut stalled = false;
        loop {
            if !self.connected && !self.try_reopen() {
                if Instant::now() >= deadline {
                    return Err(io::Error::new(io::ErrorKind::NotConnected, UsbError::NoDevice));
                }
                std::thread::sleep(Duration::from_millis(20));
                continue;
            }
            match self.host.write_transfer(frame, self.write_timeout) {
                Ok(()) => {
                    self.stats.transfers_out += 1;
                    return Ok(());
                }
                Err(UsbError::Stall) if !stalled => {
                    stalled = true;
                    self.stats.stalls += 1;
                    self.host.clear_halt(Direction::Out).map_err(io::Error::other)?;
                }
                Err(UsbError::NoDevice) => self.lost(),
                Err(e) => return Err(io::Error::other(e)),
            }
        }
    }
}

impl<H: BulkHost> Write for UsbStream<H> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let mut frame = [0u8; MAX_FRAME_LEN];
        for &b in buf {
            if b != 0 {
                if self.pending.len() < MAX_ENCODED_LEN {
                    self.pending.push(b);
                } else {
                    self.stats.bad_writes += 1;
                }
                continue;
            }
            // A delimiter ends a frame (an empty one is the client's lead-in).
            if !self.pending.is_empty() {
                let r = cobs::decode(&self.pending, &mut frame);
                self.pending.clear();
                match r {
                    Ok(n) => self.send_frame(&frame[..n])?,
                    Err(_) => self.stats.bad_writes += 1,
                }
            }
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl<H: BulkHost> Read for UsbStream<H> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if self.out_pos == self.out.len() {
            self.out.clear();
            self.out_pos = 0;
            let timed_out = || Err(io::Error::from(io::ErrorKind::TimedOut));
            if !self.connected && !self.try_reopen() {
                std::thread::sleep(self.read_timeout);
                return timed_out();
            }
            let n = match self.host.read_transfer(&mut self.transfer, self.read_timeout) {
                Ok(Some(0)) | Ok(None) => return timed_out(),
                Ok(Some(n)) => n,
                Err(UsbError::Stall) => {
                    self.stats.stalls += 1;
                    self.host.clear_halt(Direction::In).map_err(io::Error::other)?;
                    return timed_out();
                }
                Err(UsbError::Oversize { .. }) => {
                    self.stats.oversize += 1;
                    return timed_out();
                }
                Err(UsbError::NoDevice) => {
                    self.lost();
                    return timed_out();
                }
                Err(e) => return Err(io::Error::other(e)),
            };
            self.stats.transfers_in += 1;
            if n % self.host.max_packet_size().max(1) == 0 {
                self.stats.zlp_transfers_in += 1;
            }
            self.out.resize(cobs::max_encoded_len(n) + 1, 0);
            let m = cobs::encode(&self.transfer[..n], &mut self.out).map_err(io::Error::other)?;
            self.out.truncate(m);
            self.out.push(0);
        }
        let k = buf.len().min(self.out.len() - self.out_pos);
        buf[..k].copy_from_slice(&self.out[self.out_pos..self.out_pos + k]);
        self.out_pos += k;
        Ok(k)
    }
}

impl super::Client<UsbStream<RusbHost>> {
    /// Opens `VID:PID[:SERIAL]` over USB bulk (section 12 of the spec).
    pub fn open_usb(target: &UsbTarget) -> Result<Self, UsbError> {
        Ok(super::Client::new(UsbStream::new(RusbHost::open(target)?)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn usb_targets() {
        assert_eq!(UsbTarget::parse("1d6b:0105").unwrap(), UsbTarget { vid: 0x1d6b, pid: 0x0105, serial: None });
        let t = UsbTarget::parse("usb:0x1D6B:105:UQ-0001").unwrap();
        assert_eq!((t.vid, t.pid, t.serial.as_deref()), (0x1d6b, 0x105, Some("UQ-0001")));
        assert_eq!(t.to_string(), "1d6b:0105:UQ-0001");
        for bad in ["", "1d6b", "1d6b:", "zz:0105", "1d6b:10500", "1d6b:0105:", "/dev/ttyACM0"] {
            let e = UsbTarget::parse(bad).unwrap_err().to_string();
            assert!(e.contains("VID:PID[:SERIAL]"), "{bad}: {e}");
        }
    }
}
