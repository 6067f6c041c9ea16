//! [`RusbHost`]: a device opened through rusb (libusb, vendored), its
//! vendor interface claimed, the bulk endpoints found from its descriptors.
//!
//! OUT transfers are synchronous (`write_bulk`, then a ZLP when the length
//! is a multiple of the max packet size). IN transfers are asynchronous:
//! [`IN_QUEUE`] transfers of [`RX_BUFFER`] bytes stay submitted on the
//! endpoint, each ended by the device's short packet or ZLP, and are
//! resubmitted in ring order as they are taken, so the kernel's URB queue
//! and the ring agree on the order of the transfers. Nothing is cancelled
//! while the link is up: a timed-out synchronous read is cancelled, and a
//! transfer that completes while it is being cancelled is reported as
//! timed out, indistinguishable from a partial one (seen under QEMU: a
//! FrameHeader transfer run together with the FrameChunk after it).
//!
//! libusb runs the completion callbacks inside `libusb_handle_events*`,
//! which only the thread that owns this host calls (directly, or inside
//! libusb's synchronous writes); a callback only sets its slot's flag.

use crate::link::usb::{needs_zlp, BulkHost, Direction, UsbError, RX_BUFFER};
use rusb::ffi;
use rusb::UsbContext;
use std::os::raw::{c_int, c_void};
use std::ptr::NonNull;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::UsbTarget;

/// IN transfers kept submitted: enough to cover a frame's chunks while the
/// client is busy, few enough that a stall or unplug drains at once.
pub const IN_QUEUE: usize = 8;

/// How long cancelled transfers may take to come back before they are
/// leaked rather than freed while the kernel may still write into them.
const DRAIN_LIMIT: Duration = Duration::from_secs(2);

fn usb_err(e: rusb::Error) -> UsbError {
    match e {
        rusb::Error::Pipe => UsbError::Stall,
        rusb::Error::NoDevice => UsbError::NoDevice,
        e => UsbError::Other(e.to_string()),
    }
}

/// One IN transfer and its buffer; the slot lives in a boxed slice, so the
/// addresses libusb holds (`buf`, `done`) never move.
struct InSlot {
    transfer: NonNull<ffi::libusb_transfer>,
    buf: Box<[u8]>,
    /// Set by the completion callback.
    done: AtomicBool,
    submitted: bool,
}

extern "system" fn in_completed(t: *mut ffi::libusb_transfer) {
    // SAFETY: libusb passes back the transfer we filled, whose user_data
    // points at the `done` flag of a slot that outlives it (see InQueue::drop).
    unsafe { (*((*t).user_data as *const AtomicBool)).store(true, Ordering::Release) }
}

/// The ring of IN transfers of one open device. Submitted slots always
/// form one run of the ring starting at `next`.
struct InQueue {
    ctx: *mut ffi::libusb_context,
    slots: Box<[InSlot]>,
    next: usize,
    submitted: usize,
}

/// What a completed IN transfer brought.
enum Completion {
    Data(usize),
    Stall,
    NoDevice,
    Overflow,
    Cancelled,
    Failed(c_int),
}

impl InQueue {
    fn new(ctx: *mut ffi::libusb_context, handle: *mut ffi::libusb_device_handle, ep_in: u8) -> Result<InQueue, UsbError> {
        let mut slots = Vec::with_capacity(IN_QUEUE);
        for _ in 0..IN_QUEUE {
            // SAFETY: plain allocation; checked for null below.
            let t = NonNull::new(unsafe { ffi::libusb_alloc_transfer(0) }).ok_or_else(|| UsbError::Other("libusb cannot allocate a transfer".into()))?;
            slots.push(InSlot { transfer: t, buf: vec![0u8; RX_BUFFER].into_boxed_slice(), done: AtomicBool::new(false), submitted: false });
        }
        let mut q = InQueue { ctx, slots: slots.into_boxed_slice(), next: 0, submitted: 0 };
        for s in q.slots.iter_mut() {
            let done: *const AtomicBool = &s.done;
            // SAFETY: the transfer was allocated above; buffer and flag are
            // owned by the slot, which outlives every submission.
            unsafe {
                ffi::libusb_fill_bulk_transfer(
                    s.transfer.as_ptr(),
                    handle,
                    ep_in,
                    s.buf.as_mut_ptr(),
                    s.buf.len() as c_int,
                    in_completed,
                    done as *mut c_void,
                    0, // no timeout: a queued read waits for the device
                );
            }
        }
        Ok(q)
    }

    /// Submits every idle slot, in ring order after the submitted run.
    fn fill(&mut self) -> Result<(), UsbError> {
        while self.submitted < self.slots.len() {
            let i = (self.next + self.submitted) % self.slots.len();
            let s = &mut self.slots[i];
            s.done.store(false, Ordering::Relaxed);
            // SAFETY: the slot's transfer is filled and not in flight.
            let r = unsafe { ffi::libusb_submit_transfer(s.transfer.as_ptr()) };
            match r {
                0 => {
                    s.submitted = true;
                    self.submitted += 1;
                }
                ffi::constants::LIBUSB_ERROR_NO_DEVICE => return Err(UsbError::NoDevice),
                ffi::constants::LIBUSB_ERROR_PIPE => return Err(UsbError::Stall),
                e => return Err(UsbError::Other(format!("libusb cannot submit an IN transfer (error {e})"))),
            }
        }
        Ok(())
    }

    /// Lets libusb run completions for up to `wait`.
    fn handle_events(&self, wait: Duration) {
        let tv = nix::libc::timeval { tv_sec: wait.as_secs() as _, tv_usec: wait.subsec_micros() as _ };
        // SAFETY: the context is alive as long as the host that owns this queue.
        unsafe { ffi::libusb_handle_events_timeout_completed(self.ctx, &tv, std::ptr::null_mut()) };
    }

    /// Takes the oldest submitted transfer if it has completed: what it
    /// brought, and its slot (whose buffer holds the data until the next
    /// `fill`).
    fn take(&mut self) -> Option<(Completion, usize)> {
        let i = self.next;
        let n_slots = self.slots.len();
        let s = &mut self.slots[i];
        if !s.submitted || !s.done.load(Ordering::Acquire) {
            return None;
        }
        s.submitted = false;
        self.submitted -= 1;
        self.next = (i + 1) % n_slots;
        // SAFETY: the transfer completed, so libusb no longer touches it.
        let (status, len) = unsafe { ((*s.transfer.as_ptr()).status, (*s.transfer.as_ptr()).actual_length.max(0) as usize) };
        use ffi::constants::*;
        let c = match status {
            LIBUSB_TRANSFER_COMPLETED => Completion::Data(len.min(s.buf.len())),
            LIBUSB_TRANSFER_STALL => Completion::Stall,
            LIBUSB_TRANSFER_NO_DEVICE => Completion::NoDevice,
            LIBUSB_TRANSFER_OVERFLOW => Completion::Overflow,
            LIBUSB_TRANSFER_CANCELLED => Completion::Cancelled,
            other => Completion::Failed(other),
        };
        Some((c, i))
    }

    /// Cancels every submitted transfer and waits for them to come back
    /// (after a stall, an unplug, or before closing the device).
    fn drain(&mut self) {
        for s in self.slots.iter().filter(|s| s.submitted) {
            // SAFETY: submitted, so a valid in-flight transfer; cancelling
            // one that already completed is a harmless NOT_FOUND.
            unsafe { ffi::libusb_cancel_transfer(s.transfer.as_ptr()) };
        }
        let deadline = Instant::now() + DRAIN_LIMIT;
        while self.slots.iter().any(|s| s.submitted && !s.done.load(Ordering::Acquire)) && Instant::now() < deadline {
            self.handle_events(Duration::from_millis(10));
        }
        for s in self.slots.iter_mut() {
            if s.submitted && s.done.load(Ordering::Acquire) {
                s.submitted = false;
                self.submitted -= 1;
            }
        }
        if self.submitted == 0 {
            self.next = 0;
        }
    }
}

impl Drop for InQueue {
    fn drop(&mut self) {
        self.drain();
        for s in self.slots.iter_mut() {
            if s.submitted {
                // Still in flight after the drain limit: freeing it would let
                // the kernel write into freed memory, so it is leaked.
                std::mem::forget(std::mem::take(&mut s.buf));
                continue;
            }
            // SAFETY: not in flight; allocated by libusb_alloc_transfer.
            unsafe { ffi::libusb_free_transfer(s.transfer.as_ptr()) };
        }
    }
}

/// A device opened through rusb (see the module docs).
pub struct RusbHost {
    target: UsbTarget,
    /// Dropped before `handle`: transfers go before their device handle.
    queue: Option<InQueue>,
    handle: Option<rusb::DeviceHandle<rusb::Context>>,
    ctx: rusb::Context,
    iface: u8,
    ep_in: u8,
    ep_out: u8,
    max_packet: usize,
    /// Bytes of a transfer too long for the buffer, discarded up to its end.
    discarded: usize,
    /// The IN endpoint stalled: nothing is resubmitted until it is cleared.
    in_halted: bool,
}

// SAFETY: the raw pointers (libusb transfers and context) are used only
// through `&mut self`, by one thread at a time; libusb itself is thread-safe.
unsafe impl Send for RusbHost {}

impl RusbHost {
    pub fn open(target: &UsbTarget) -> Result<RusbHost, UsbError> {
        let ctx = rusb::Context::new().map_err(|e| UsbError::Other(format!("cannot start libusb ({e}): does this machine have USB (/dev/bus/usb)?")))?;
        let mut h = RusbHost {
            target: target.clone(),
            queue: None,
            handle: None,
            ctx,
            iface: 0,
            ep_in: 0,
            ep_out: 0,
            max_packet: 64,
            discarded: 0,
            in_halted: false,
        };
        h.reopen()?;
        Ok(h)
    }

    /// Finds the device, its vendor interface and bulk endpoints, claims it.
    fn find(&self) -> Result<(rusb::DeviceHandle<rusb::Context>, u8, u8, u8, usize), UsbError> {
        let t = &self.target;
        let devices = self.ctx.devices().map_err(|e| UsbError::Other(format!("cannot list USB devices ({e}): does this machine have USB (/dev/bus/usb)?")))?;
        for dev in devices.iter() {
            let Ok(desc) = dev.device_descriptor() else { continue };
            if desc.vendor_id() != t.vid || desc.product_id() != t.pid {
                continue;
            }
            let Ok(handle) = dev.open() else { continue };
            if let Some(want) = &t.serial {
                if handle.read_serial_number_string_ascii(&desc).ok().as_deref() != Some(want.as_str()) {
                    continue;
                }
            }
            let config = dev.active_config_descriptor().map_err(usb_err)?;
            for intf in config.interfaces() {
                for alt in intf.descriptors().filter(|a| a.class_code() == 0xFF) {
                    let bulk = |d: rusb::Direction| {
                        alt.endpoint_descriptors().find(|e| e.transfer_type() == rusb::TransferType::Bulk && e.direction() == d)
                    };
                    let (Some(i), Some(o)) = (bulk(rusb::Direction::In), bulk(rusb::Direction::Out)) else { continue };
                    let _ = handle.set_auto_detach_kernel_driver(true);
                    handle.claim_interface(alt.interface_number()).map_err(usb_err)?;
                    let mps = usize::from(i.max_packet_size() & 0x7FF).max(1);
                    return Ok((handle, alt.interface_number(), i.address(), o.address(), mps));
                }
            }
            return Err(UsbError::Other(format!("{t} has no vendor interface with bulk IN and OUT")));
        }
        Err(UsbError::NotFound(t.to_string()))
    }

    fn handle(&self) -> Result<&rusb::DeviceHandle<rusb::Context>, UsbError> {
        self.handle.as_ref().ok_or(UsbError::NoDevice)
    }

    /// The device went away: the queue is drained and the handle closed, so
    /// that only `reopen` brings it back.
    fn gone(&mut self) -> UsbError {
        self.queue = None;
        self.handle = None;
        UsbError::NoDevice
    }
}

impl BulkHost for RusbHost {
    fn write_transfer(&mut self, data: &[u8], timeout: Duration) -> Result<(), UsbError> {
        let h = self.handle()?;
        let r = h.write_bulk(self.ep_out, data, timeout).and_then(|n| {
            if needs_zlp(data.len(), self.max_packet) {
                h.write_bulk(self.ep_out, &[], timeout)?;
            }
            Ok(n)
        });
        match r {
            Ok(n) if n == data.len() => Ok(()),
            Ok(n) => Err(UsbError::Other(format!("short write: {n} of {} bytes", data.len()))),
            Err(rusb::Error::NoDevice) => Err(self.gone()),
            Err(e) => Err(usb_err(e)),
        }
    }

    fn read_transfer(&mut self, buf: &mut [u8], timeout: Duration) -> Result<Option<usize>, UsbError> {
        let deadline = Instant::now() + timeout;
        loop {
            let q = self.queue.as_mut().ok_or(UsbError::NoDevice)?;
            // What completed goes first, even when the device has gone since:
            // those transfers did arrive.
            let Some((c, slot)) = q.take() else {
                if !self.in_halted {
                    match q.fill() {
                        Ok(()) => {}
                        Err(UsbError::NoDevice) => return Err(self.gone()),
                        Err(e) => return Err(e),
                    }
                }
                let now = Instant::now();
                if now >= deadline {
                    return Ok(None);
                }
                q.handle_events(deadline - now);
                continue;
            };
            match c {
                Completion::Data(n) if n == RX_BUFFER => {
                    // No short packet yet: the transfer goes on past what the
                    // mapping allows.
                    self.discarded += n;
                }
                Completion::Data(n) if self.discarded > 0 => {
                    let len = std::mem::take(&mut self.discarded) + n;
                    return Err(UsbError::Oversize { len, max: RX_BUFFER });
                }
                Completion::Data(n) if n > buf.len() => return Err(UsbError::Oversize { len: n, max: buf.len() }),
                Completion::Data(n) => {
                    buf[..n].copy_from_slice(&q.slots[slot].buf[..n]);
                    return Ok(Some(n));
                }
                Completion::Overflow => {
                    // A packet longer than the room left: the device broke the
                    // packet rules; the rest of its transfer follows.
                    self.discarded += RX_BUFFER + 1;
                }
                Completion::Stall => {
                    // The other queued reads are void until the halt is
                    // cleared (clear_halt resubmits them).
                    self.in_halted = true;
                    q.drain();
                    self.discarded = 0;
                    return Err(UsbError::Stall);
                }
                Completion::NoDevice => return Err(self.gone()),
                Completion::Cancelled => {}
                Completion::Failed(status) => return Err(UsbError::Other(format!("IN transfer failed (libusb transfer status {status})"))),
            }
        }
    }

    fn clear_halt(&mut self, dir: Direction) -> Result<(), UsbError> {
        let ep = if dir == Direction::In { self.ep_in } else { self.ep_out };
        if dir == Direction::In {
            if let Some(q) = self.queue.as_mut() {
                q.drain();
            }
            self.discarded = 0;
        }
        let r = self.handle()?.clear_halt(ep).map_err(usb_err);
        if dir == Direction::In && r.is_ok() {
            self.in_halted = false;
        }
        r
    }

    fn reopen(&mut self) -> Result<(), UsbError> {
        self.queue = None;
        if let Some(h) = self.handle.take() {
            let _ = h.release_interface(self.iface);
        }
        let (h, iface, ep_in, ep_out, mps) = self.find()?;
        (self.iface, self.ep_in, self.ep_out, self.max_packet) = (iface, ep_in, ep_out, mps);
        self.discarded = 0;
        self.in_halted = false;
        self.queue = Some(InQueue::new(self.ctx.as_raw(), h.as_raw(), ep_in)?);
        self.handle = Some(h);
        Ok(())
    }

    fn max_packet_size(&self) -> usize {
        self.max_packet
    }
}
