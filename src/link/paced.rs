//! `Paced`: wraps any byte device and lets bytes through no faster than a
//! UART line of `baud` bits/s with `bits_per_byte` bits per character
//! (start + data + parity + stop: 10 for 8N1, 11 for 8E1 or 8N2), in both
//! directions. A pty or a loopback carries megabytes per second; a real
//! serial line at 921600 baud carries 92 160 bytes/s, and receiver software
//! that is tested only on the fast medium never sees its frames take 0.36 s.
//!
//! **Send** behaves as a UART's shift register: the bytes are handed to the
//! inner device in pieces of about a millisecond of line time, each piece
//! when its last byte would have left the wire, so the peer never sees a
//! byte earlier than the real line would deliver it. The due times come
//! from a virtual line clock (`base + n × bits / baud`, computed exactly in
//! integer nanoseconds from the start of a busy period), not from summing
//! sleeps, so the oversleep of one piece is made up by the next and the
//! sustained rate is exact rather than drifting low. `send` returns when the
//! last byte is on the wire; the time the line needs is not counted against
//! `timeout`, which bounds only the wait for an inner device that does not
//! take bytes (a peer that does not read).
//!
//! **Receive** is paced the same way: what the peer wrote is read from the
//! inner device at once (so the order of arrival is kept) but held and
//! released at line rate, from the time it was read. A trigger of 20 wire
//! bytes thus reaches the server 1.7 ms after it was written at 115200
//! baud, as over a real line. What the peer wrote before the server read it
//! is taken as having arrived at the read (the pty does not say when it was
//! written), so receive pacing can only make bytes later, never earlier.
//!
//! A busy period goes on across calls when the caller comes back within
//! [`CONTINUE_SLACK`] of the line's last due time, as software refilling a
//! UART's FIFO keeps the line busy; after a longer pause the line was idle
//! and the clock restarts from now.

use super::{Device, DeviceCapabilities, LinkError, SerialSettings};
use serialport::{DataBits, Parity, StopBits};
use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// How late a caller may come back and still continue the line's busy period.
pub const CONTINUE_SLACK: Duration = Duration::from_millis(2);

/// Most bytes held on the receive side before the inner device is left to
/// buffer (and push back on the peer), like a UART driver's receive buffer.
const RX_HOLD: usize = 4096;

/// Line rate of a UART: baud and bits per character.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LineRate {
    pub baud: u32,
    pub bits_per_byte: u32,
}

impl LineRate {
    /// The line of a port with these settings: one start bit, the data
    /// bits, a parity bit if any, and the stop bits.
    pub fn new(baud: u32, settings: &SerialSettings) -> LineRate {
        LineRate { baud: baud.max(1), bits_per_byte: bits_per_byte(settings) }
    }

    /// Bytes per second the line carries (baud / bits per byte).
    pub fn bytes_per_s(&self) -> f64 {
        self.baud as f64 / self.bits_per_byte as f64
    }

    /// Time `n` bytes take on the line, exact to the nanosecond.
    pub fn time_of(&self, n: u64) -> Duration {
        let ns = n as u128 * self.bits_per_byte as u128 * 1_000_000_000 / self.baud.max(1) as u128;
        Duration::from_nanos(ns.min(u64::MAX as u128) as u64)
    }

    /// Whole bytes the line carries in `d`.
    fn bytes_in(&self, d: Duration) -> u64 {
        (d.as_nanos() * self.baud as u128 / (self.bits_per_byte as u128 * 1_000_000_000)).min(u64::MAX as u128) as u64
    }

    /// Bytes of about one millisecond of line time (at least one): the
    /// piece the wrapper hands over at once, so it wakes up ~1000 times a
    /// second at most.
    fn quantum(&self) -> usize {
        (self.bytes_per_s() / 1000.0).clamp(1.0, 1024.0) as usize
    }
}

/// Bits a character takes on the line with `s`.
pub fn bits_per_byte(s: &SerialSettings) -> u32 {
    let data = match s.data_bits {
        DataBits::Five => 5,
        DataBits::Six => 6,
        DataBits::Seven => 7,
        DataBits::Eight => 8,
    };
    let parity = if s.parity == Parity::None { 0 } else { 1 };
    let stop = if s.stop_bits == StopBits::Two { 2 } else { 1 };
    1 + data + parity + stop
}

/// The virtual clock of one direction: byte `n` of the busy period that
/// began at `base` leaves the wire at `base + time_of(n)`.
#[derive(Debug)]
struct LineClock {
    base: Instant,
    n: u64,
    /// Nothing sent yet: the first byte starts the line's clock, however
    /// soon after the link was opened it comes.
    fresh: bool,
}

impl LineClock {
    fn new() -> LineClock {
        LineClock { base: Instant::now(), n: 0, fresh: true }
    }

    /// When the last byte counted so far is (or was) off the wire.
    fn busy_until(&self, rate: &LineRate) -> Instant {
        self.base + rate.time_of(self.n)
    }

    /// Restarts the busy period at `now` if the line has been idle longer
    /// than the slack (see the module docs).
    fn resume(&mut self, rate: &LineRate, now: Instant) {
        if std::mem::take(&mut self.fresh) || now > self.busy_until(rate) + CONTINUE_SLACK {
            self.base = now;
            self.n = 0;
        }
    }
}

struct RxState {
    clock: LineClock,
    /// Bytes read from the inner device and not yet due; the last of them is byte `clock.n`.
    held: VecDeque<u8>,
}

/// A device paced to a UART line rate (see the module docs).
pub struct Paced<D> {
    inner: D,
    rate: LineRate,
    // Shared by clones: one line, whichever handle sends.
    tx: Arc<Mutex<LineClock>>,
    rx: Arc<Mutex<RxState>>,
    scratch: Vec<u8>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl<D: Device> Paced<D> {
    pub fn new(inner: D, rate: LineRate) -> Paced<D> {
        let rate = LineRate { baud: rate.baud.max(1), bits_per_byte: rate.bits_per_byte.max(1) };
        Paced {
            inner,
            rate,
            tx: Arc::new(Mutex::new(LineClock::new())),
            rx: Arc::new(Mutex::new(RxState { clock: LineClock::new(), held: VecDeque::new() })),
            scratch: vec![0; RX_HOLD],
        }
    }

    pub fn rate(&self) -> LineRate {
        self.rate
    }

    pub fn inner(&self) -> &D {
        &self.inner
    }

    /// Reads what the inner device has (waiting up to `timeout`) into the
    /// held bytes, stamping them from now.
    fn take_inner(&mut self, st: &mut RxState, timeout: Duration) -> Result<usize, LinkError> {
        let room = RX_HOLD.saturating_sub(st.held.len()).min(self.scratch.len());
        if room == 0 {
            return Ok(0);
        }
        let n = self.inner.recv(&mut self.scratch[..room], timeout)?;
        if n > 0 {
            if st.held.is_empty() {
                st.clock.resume(&self.rate, Instant::now());
            }
            st.clock.n += n as u64;
            st.held.extend(&self.scratch[..n]);
        }
        Ok(n)
    }
}

/// Sleeps until `t` (at once when it has passed).
fn sleep_until(t: Instant) {
    let now = Instant::now();
    if t > now {
        std::thread::sleep(t - now);
    }
}

impl<D: Device> Device for Paced<D> {
    fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, LinkError> {
        if buf.is_empty() {
            return Ok(0);
        }
        let deadline = Instant::now() + timeout;
        let rx = self.rx.clone();
        let mut st = lock(&rx);
        loop {
            if st.held.is_empty() {
                let left = deadline.saturating_duration_since(Instant::now());
                if self.take_inner(&mut st, left)? == 0 {
                    return Ok(0);
                }
            } else {
                // Keep reading what is already waiting, so that a burst is
                // stamped as one busy period.
                self.take_inner(&mut st, Duration::ZERO)?;
            }
            // Byte `first` (1-based in the busy period) is the oldest held one.
            let first = st.clock.n - st.held.len() as u64 + 1;
            let now = Instant::now();
            let on_wire = self.rate.bytes_in(now.saturating_duration_since(st.clock.base));
            let due = on_wire.saturating_sub(first - 1).min(st.held.len() as u64) as usize;
            // Release a whole quantum (or all that is held) at once, not byte by byte.
            let want = st.held.len().min(self.rate.quantum()).min(buf.len());
            if due >= want || (due > 0 && now >= deadline) {
                let n = due.min(buf.len());
                for (d, s) in buf.iter_mut().zip(st.held.drain(..n)) {
                    *d = s;
                }
                return Ok(n);
            }
            if now >= deadline {
                return Ok(0);
            }
            let at = st.clock.base + self.rate.time_of(first - 1 + want as u64);
            sleep_until(at.min(deadline));
        }
    }

    fn send(&mut self, data: &[u8], timeout: Duration) -> Result<(), LinkError> {
        // Held for the whole send: one shift register, and concurrent
        // senders do not interleave their bytes.
        let tx = self.tx.clone();
        let mut clock = lock(&tx);
        let quantum = self.rate.quantum();
        let mut sent = 0;
        // Only a new send may find the line idle: within one send the bytes
        // are queued back to back, however late this thread wakes up.
        clock.resume(&self.rate, Instant::now());
        for piece in data.chunks(quantum) {
            clock.n += piece.len() as u64;
            sleep_until(clock.busy_until(&self.rate));
            match self.inner.send(piece, timeout) {
                Ok(()) => sent += piece.len(),
                Err(LinkError::Stalled { written, .. }) => return Err(LinkError::Stalled { written: sent + written, len: data.len() }),
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }

    fn line_event(&mut self) -> Option<super::LineEvent> {
        self.inner.line_event()
    }

    fn capabilities(&self) -> DeviceCapabilities {
        DeviceCapabilities { bit_rate: Some(self.rate.baud as u64), ..self.inner.capabilities() }
    }

    fn try_clone(&self) -> Result<Box<dyn Device>, LinkError> {
        let inner = self.inner.try_clone()?;
        Ok(Box::new(Paced { inner, rate: self.rate, tx: self.tx.clone(), rx: self.rx.clone(), scratch: vec![0; RX_HOLD] }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::Loopback;

    #[test]
    fn bits_per_byte_follow_the_framing() {
        let mut s = SerialSettings::default();
        assert_eq!(bits_per_byte(&s), 10);
        s.parity = Parity::Even;
        assert_eq!(bits_per_byte(&s), 11);
        s.parity = Parity::None;
        s.stop_bits = StopBits::Two;
        assert_eq!(bits_per_byte(&s), 11);
        s.data_bits = DataBits::Seven;
        s.parity = Parity::Odd;
        assert_eq!(bits_per_byte(&s), 11);
        let r = LineRate::new(921_600, &SerialSettings::default());
        assert_eq!(r.bytes_per_s(), 92_160.0);
        assert_eq!(r.time_of(92_160), Duration::from_secs(1));
        assert_eq!(r.bytes_in(Duration::from_secs(1)), 92_160);
    }

    /// Only lower bounds: the bytes never cross faster than the line
    /// allows. How close to the line rate they come is a benchmark figure
    /// (`undique bench-link --baud`), not a test of the machine's load.
    #[test]
    fn bytes_never_cross_faster_than_the_line() {
        let rate = LineRate { baud: 115_200, bits_per_byte: 10 };
        let (a, b) = Loopback::pair(64 * 1024);
        let mut a = Paced::new(a, rate);
        let mut b = Paced::new(b, rate);
        assert_eq!(a.capabilities().bit_rate, Some(115_200));
        let data: Vec<u8> = (0..1152u32).map(|i| i as u8).collect();
        // Send: 1152 bytes at 11 520 bytes/s take at least 100 ms.
        let t0 = Instant::now();
        a.send(&data, Duration::from_millis(50)).unwrap();
        assert!(t0.elapsed() >= rate.time_of(1152), "send took {:?}", t0.elapsed());
        // Receive: the same bytes are released no faster than the line either.
        let t1 = Instant::now();
        let mut got = Vec::new();
        let mut buf = [0u8; 256];
        while got.len() < data.len() && t1.elapsed() < Duration::from_secs(5) {
            let n = b.recv(&mut buf, Duration::from_millis(50)).unwrap();
            assert!(got.len() + n <= 1 + rate.bytes_in(t1.elapsed()) as usize, "{} bytes after {:?}", got.len() + n, t1.elapsed());
            got.extend_from_slice(&buf[..n]);
        }
        assert_eq!(got, data);
        assert!(t1.elapsed() >= rate.time_of(1151));
        // Clones share the line: two sends in a row take the time of both.
        let mut c = a.try_clone().unwrap();
        let t2 = Instant::now();
        a.send(&data[..576], Duration::from_millis(50)).unwrap();
        c.send(&data[..576], Duration::from_millis(50)).unwrap();
        assert!(t2.elapsed() >= rate.time_of(1152));
    }

    #[test]
    fn a_peer_that_does_not_read_still_stalls() {
        let rate = LineRate { baud: 3_000_000, bits_per_byte: 10 };
        let (a, _b) = Loopback::pair(100);
        let mut a = Paced::new(a, rate);
        match a.send(&[7u8; 1000], Duration::from_millis(10)) {
            Err(LinkError::Stalled { written, len: 1000 }) => assert!((100..1000).contains(&written)),
            r => panic!("{r:?}"),
        }
    }
}
