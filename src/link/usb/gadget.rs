//! The device side of the USB links on Linux: a ConfigFS gadget
//! (`/sys/kernel/config/usb_gadget`) bound to a USB device controller, with
//! a FunctionFS function (one vendor interface, bulk OUT + bulk IN: the
//! UGCP datagram mapping of protocols/ugcp.md section 12) and, optionally,
//! a CDC-ACM function (the host sees /dev/ttyACM*, the emulator serves a
//! byte stream on /dev/ttyGS*).
//!
//! Written on configfs and functionfs directly, as the project's recipe
//! (`/work/shared/vm/smoke/`) does, rather than with the `usb-gadget`
//! crate, which brings tokio for its AIO endpoints. FunctionFS endpoint
//! files have no poll and no timeouts, so each endpoint has a thread doing
//! blocking I/O, and [`FfsLink`] waits on channels with the rig's timeouts.

use super::{needs_zlp, GadgetConfig, FULL_SPEED_PACKET, MAX_TRANSFER, RX_BUFFER};
use crate::link::{DatagramDevice, LinkError, TxLosses};
use std::fs::{self, File};
use std::io::{Read, Write};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

const CONFIGFS: &str = "/sys/kernel/config/usb_gadget";
const UDC_CLASS: &str = "/sys/class/udc";
/// Transfers queued each way between the rig and the endpoint threads.
const QUEUE: usize = 16;

#[derive(Debug, thiserror::Error)]
pub enum GadgetError {
    #[error("no ConfigFS gadget support: {CONFIGFS} is missing (modprobe libcomposite; mount -t configfs none /sys/kernel/config)")]
    NoConfigfs,
    #[error("no USB device controller in {UDC_CLASS} (a machine without a gadget port; `modprobe dummy_hcd` gives a virtual one)")]
    NoUdc,
    #[error("USB device controller `{0}` not found in {UDC_CLASS} (there: {1})")]
    UdcNotFound(String, String),
    #[error("gadget {0} exists already (another emulator, or a stale one: remove it)")]
    Exists(PathBuf),
    #[error("{what} {path}: {source}")]
    Io { what: &'static str, path: PathBuf, source: std::io::Error },
    #[error("no /dev/ttyGS* appeared for the ACM function")]
    NoTty,
}

fn io(what: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> GadgetError {
    let path = path.to_path_buf();
    move |source| GadgetError::Io { what, path, source }
}

fn write(path: &Path, value: &str) -> Result<(), GadgetError> {
    fs::write(path, value).map_err(io("cannot write", path))
}

fn mkdir(path: &Path) -> Result<(), GadgetError> {
    fs::create_dir_all(path).map_err(io("cannot create", path))
}

/// Which functions the gadget has.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Functions {
    pub ffs: bool,
    pub acm: bool,
}

/// A gadget in configfs, bound to a UDC; dropping it unbinds and removes it.
pub struct Gadget {
    dir: PathBuf,
    udc: String,
    ffs_name: String,
    ffs_mount: Option<PathBuf>,
    bound: bool,
}

/// The UDC to bind: the one asked for, or the first there is.
fn pick_udc(want: Option<&str>) -> Result<String, GadgetError> {
    let names: Vec<String> = fs::read_dir(UDC_CLASS)
        .map(|d| d.filter_map(|e| e.ok()).map(|e| e.file_name().to_string_lossy().into_owned()).collect())
        .unwrap_or_default();
    match want {
        Some(w) if names.iter().any(|n| n == w) => Ok(w.to_string()),
        Some(w) if names.is_empty() => Err(GadgetError::UdcNotFound(w.into(), "none".into())),
        Some(w) => Err(GadgetError::UdcNotFound(w.into(), names.join(", "))),
        None => names.into_iter().min().ok_or(GadgetError::NoUdc),
    }
}

/// A configfs-safe name from a serial string.
fn sanitize(s: &str) -> String {
    s.chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '_' }).collect()
}

impl Gadget {
    /// Creates the gadget directories (not bound yet: FunctionFS needs its
    /// descriptors first, see [`Gadget::bind`]).
    pub fn create(cfg: &GadgetConfig, f: Functions) -> Result<Gadget, GadgetError> {
        if !Path::new(CONFIGFS).is_dir() {
            return Err(GadgetError::NoConfigfs);
        }
        let udc = pick_udc(cfg.udc.as_deref())?;
        let tag = sanitize(&cfg.serial);
        let dir = Path::new(CONFIGFS).join(format!("undique_{tag}"));
        if dir.exists() {
            return Err(GadgetError::Exists(dir));
        }
        mkdir(&dir)?;
        let mut g = Gadget { dir, udc, ffs_name: format!("uq_{tag}"), ffs_mount: None, bound: false };
        let d = g.dir.clone();
        write(&d.join("idVendor"), &format!("0x{:04x}", cfg.vid))?;
        write(&d.join("idProduct"), &format!("0x{:04x}", cfg.pid))?;
        write(&d.join("bcdUSB"), "0x0200")?;
        mkdir(&d.join("strings/0x409"))?;
        write(&d.join("strings/0x409/manufacturer"), "Undique")?;
        write(&d.join("strings/0x409/product"), "Undique flash-ladar emulator")?;
        write(&d.join("strings/0x409/serialnumber"), &cfg.serial)?;
        mkdir(&d.join("configs/c.1/strings/0x409"))?;
        write(&d.join("configs/c.1/strings/0x409/configuration"), "UGCP")?;
        write(&d.join("configs/c.1/MaxPower"), "100")?;
        if f.ffs {
            let func = d.join(format!("functions/ffs.{}", g.ffs_name));
            mkdir(&func)?;
            link(&func, &d.join(format!("configs/c.1/ffs.{}", g.ffs_name)))?;
            let mnt = PathBuf::from(format!("/run/undique/ffs-{}", g.ffs_name));
            mkdir(&mnt)?;
            nix::mount::mount(Some(g.ffs_name.as_str()), &mnt, Some("functionfs"), nix::mount::MsFlags::empty(), None::<&str>)
                .map_err(|e| GadgetError::Io { what: "cannot mount functionfs on", path: mnt.clone(), source: e.into() })?;
            g.ffs_mount = Some(mnt);
        }
        if f.acm {
            let func = d.join(format!("functions/acm.{}", g.ffs_name));
            mkdir(&func)?;
            link(&func, &d.join(format!("configs/c.1/acm.{}", g.ffs_name)))?;
        }
        Ok(g)
    }

    /// Binds the gadget to its UDC: the host sees it from now on.
    pub fn bind(&mut self) -> Result<(), GadgetError> {
        write(&self.dir.join("UDC"), &self.udc)?;
        self.bound = true;
        Ok(())
    }

    pub fn udc(&self) -> &str {
        &self.udc
    }

    /// The FunctionFS mount (ep0, ep1, ep2), when the gadget has one.
    pub fn ffs_dir(&self) -> Option<&Path> {
        self.ffs_mount.as_deref()
    }

    /// The device's tty of the ACM function (`/dev/ttyGS<port_num>`).
    pub fn acm_tty(&self) -> Result<PathBuf, GadgetError> {
        let p = self.dir.join(format!("functions/acm.{}/port_num", self.ffs_name));
        let n = fs::read_to_string(&p).map_err(io("cannot read", &p))?;
        let tty = PathBuf::from(format!("/dev/ttyGS{}", n.trim()));
        for _ in 0..50 {
            if tty.exists() {
                return Ok(tty);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        Err(GadgetError::NoTty)
    }

    fn unbind(&mut self) {
        if std::mem::take(&mut self.bound) {
            let _ = fs::write(self.dir.join("UDC"), "\n");
        }
    }
}

fn link(target: &Path, at: &Path) -> Result<(), GadgetError> {
    std::os::unix::fs::symlink(target, at).map_err(io("cannot link", at))
}

impl Drop for Gadget {
    /// Undoes `create` in reverse, best effort: a stale gadget would block
    /// the next run (`GadgetError::Exists`).
    fn drop(&mut self) {
        self.unbind();
        let d = self.dir.clone();
        let funcs = [format!("ffs.{}", self.ffs_name), format!("acm.{}", self.ffs_name)];
        for f in &funcs {
            let _ = fs::remove_file(d.join("configs/c.1").join(f));
        }
        let _ = fs::remove_dir(d.join("configs/c.1/strings/0x409"));
        let _ = fs::remove_dir(d.join("configs/c.1"));
        if let Some(m) = self.ffs_mount.take() {
            let _ = nix::mount::umount2(&m, nix::mount::MntFlags::MNT_DETACH);
            let _ = fs::remove_dir(&m);
        }
        for f in &funcs {
            // FunctionFS lets go of its instance once its files are closed.
            for _ in 0..20 {
                let p = d.join("functions").join(f);
                if !p.exists() || fs::remove_dir(&p).is_ok() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        let _ = fs::remove_dir(d.join("strings/0x409"));
        let _ = fs::remove_dir(&d);
    }
}

/// FunctionFS v2 descriptors: one vendor interface (class 0xFF) with bulk
/// IN (ep1) and bulk OUT (ep2), at full speed (64) and high speed (512).
fn descriptors() -> Vec<u8> {
    let intf: [u8; 9] = [9, 4, 0, 0, 2, 0xFF, 0, 0, 1];
    let ep = |addr: u8, mps: u16| -> [u8; 7] {
        let m = mps.to_le_bytes();
        [7, 5, addr, 2, m[0], m[1], 0]
    };
    let mut body = Vec::new();
    body.extend_from_slice(&3u32.to_le_bytes()); // FUNCTIONFS_HAS_FS_DESC | HAS_HS_DESC
    body.extend_from_slice(&3u32.to_le_bytes()); // fs count
    body.extend_from_slice(&3u32.to_le_bytes()); // hs count
    for mps in [64, 512] {
        body.extend_from_slice(&intf);
        body.extend_from_slice(&ep(0x81, mps));
        body.extend_from_slice(&ep(0x02, mps));
    }
    let mut d = Vec::new();
    d.extend_from_slice(&3u32.to_le_bytes()); // FUNCTIONFS_DESCRIPTORS_MAGIC_V2
    d.extend_from_slice(&((8 + body.len()) as u32).to_le_bytes());
    d.extend_from_slice(&body);
    d
}

fn strings() -> Vec<u8> {
    let s = b"UGCP\0";
    let mut d = Vec::new();
    for v in [2u32, (16 + 2 + s.len()) as u32, 1, 1] {
        d.extend_from_slice(&v.to_le_bytes()); // STRINGS_MAGIC, length, str_count, lang_count
    }
    d.extend_from_slice(&0x0409u16.to_le_bytes());
    d.extend_from_slice(s);
    d
}

// FUNCTIONFS_ENDPOINT_DESC: _IOR('g', 130, struct usb_endpoint_descriptor) (9 bytes, packed).
nix::ioctl_read!(ffs_endpoint_desc, b'g', 130, [u8; 9]);

/// The max packet size the endpoint has at the current speed.
fn max_packet(ep: &File) -> usize {
    let mut d = [0u8; 9];
    // SAFETY: the ioctl writes at most the 9 bytes of `d`.
    match unsafe { ffs_endpoint_desc(ep.as_raw_fd(), &mut d) } {
        Ok(_) => usize::from(u16::from_le_bytes([d[4], d[5]]) & 0x7FF).max(1),
        // Before enumeration: ZLPs after multiples of 64 cover both speeds
        // (a high-speed host ignores the extra empty transfer).
        Err(_) => FULL_SPEED_PACKET,
    }
}

/// What the OUT reader hands over: a transfer in a pooled buffer, or what
/// went wrong.
type Rx = Result<Vec<u8>, LinkError>;

/// Buffers of [`MAX_TRANSFER`] bytes, allocated when the link opens and
/// passed between the rig and the endpoint threads, so that no transfer
/// allocates.
#[derive(Clone)]
struct Pool(Arc<Mutex<Vec<Vec<u8>>>>);

impl Pool {
    fn new(n: usize) -> Pool {
        Pool(Arc::new(Mutex::new((0..n).map(|_| Vec::with_capacity(RX_BUFFER)).collect())))
    }

    fn take(&self) -> Option<Vec<u8>> {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).pop()
    }

    fn give(&self, mut b: Vec<u8>) {
        b.clear();
        self.0.lock().unwrap_or_else(|e| e.into_inner()).push(b);
    }
}

/// Bulk IN writes that failed after the rig had queued them.
#[derive(Default)]
struct InLosses {
    transfers: AtomicU64,
    frames: AtomicU64,
}

struct Inner {
    rx: Mutex<Receiver<Rx>>,
    tx: SyncSender<Vec<u8>>,
    /// Free buffers for `tx` (the rig's side of bulk IN) and for the reader.
    tx_pool: Pool,
    rx_pool: Pool,
    losses: Arc<InLosses>,
    stop: Arc<AtomicBool>,
    threads: Mutex<Vec<JoinHandle<()>>>,
    gadget: Mutex<Gadget>,
}

impl Drop for Inner {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        // Unbinding ends the endpoint threads' blocking reads and writes.
        self.gadget.lock().unwrap_or_else(|e| e.into_inner()).unbind();
        for t in self.threads.lock().unwrap_or_else(|e| e.into_inner()).drain(..) {
            let _ = t.join();
        }
    }
}

/// The FunctionFS bulk pipe pair as a [`DatagramDevice`] (the rig's
/// `--link usb-gadget`).
#[derive(Clone)]
pub struct FfsLink {
    inner: Arc<Inner>,
}

impl FfsLink {
    /// Creates the gadget, writes the descriptors, opens the endpoints and
    /// binds the UDC. Fails with a clear error where there is no configfs
    /// or UDC.
    pub fn open(cfg: &GadgetConfig, acm: bool) -> Result<(FfsLink, Option<PathBuf>), GadgetError> {
        let mut gadget = Gadget::create(cfg, Functions { ffs: true, acm })?;
        let dir = gadget.ffs_dir().map(Path::to_path_buf).ok_or(GadgetError::NoUdc)?;
        let p0 = dir.join("ep0");
        let mut ep0 = fs::OpenOptions::new().read(true).write(true).open(&p0).map_err(io("cannot open", &p0))?;
        ep0.write_all(&descriptors()).map_err(io("cannot write descriptors to", &p0))?;
        ep0.write_all(&strings()).map_err(io("cannot write strings to", &p0))?;
        // Non-blocking: while the host has not configured the function (or
        // has gone), a read or write fails at once with EAGAIN instead of
        // waiting, so nothing queued for a departed host is sent to the next
        // one. I/O on an enabled endpoint still waits for its completion.
        let open = |n: &str| {
            use std::os::unix::fs::OpenOptionsExt;
            let p = dir.join(n);
            fs::OpenOptions::new().read(true).write(true).custom_flags(nix::libc::O_NONBLOCK).open(&p).map_err(io("cannot open", &p))
        };
        let (ep_in, ep_out) = (open("ep1")?, open("ep2")?);
        gadget.bind()?;
        let tty = if acm { Some(gadget.acm_tty()?) } else { None };
        let stop = Arc::new(AtomicBool::new(false));
        let (rx_tx, rx) = sync_channel(QUEUE);
        let (tx, tx_rx) = sync_channel::<Vec<u8>>(QUEUE);
        // One buffer more than each queue holds: the one being written or
        // read by the endpoint thread.
        let (tx_pool, rx_pool) = (Pool::new(QUEUE + 1), Pool::new(QUEUE + 1));
        let losses = Arc::new(InLosses::default());
        let spawn = |name: &str, f: Box<dyn FnOnce() + Send>| {
            std::thread::Builder::new().name(name.into()).spawn(f).map_err(io("cannot start a thread for", &dir))
        };
        let s = stop.clone();
        let threads = vec![
            spawn("undique-usb-ep0", Box::new(move || ep0_loop(ep0, s)))?,
            spawn("undique-usb-out", Box::new({
                let (s, pool) = (stop.clone(), rx_pool.clone());
                move || reader(ep_out, rx_tx, pool, s)
            }))?,
            spawn("undique-usb-in", Box::new({
                let (s, pool, losses) = (stop.clone(), tx_pool.clone(), losses.clone());
                move || writer(ep_in, tx_rx, pool, losses, s)
            }))?,
        ];
        let inner = Inner { rx: Mutex::new(rx), tx, tx_pool, rx_pool, losses, stop, threads: Mutex::new(threads), gadget: Mutex::new(gadget) };
        Ok((FfsLink { inner: Arc::new(inner) }, tty))
    }
}

/// Answers ep0 events: control requests to the vendor interface are
/// stalled (the mapping uses none), the rest needs nothing.
fn ep0_loop(mut ep0: File, stop: Arc<AtomicBool>) {
    let mut ev = [0u8; 12];
    while !stop.load(Ordering::Relaxed) {
        match ep0.read(&mut ev) {
            Ok(12) if ev[8] == 4 => {
                // FUNCTIONFS_SETUP: stall by transferring the wrong way.
                let _ = if ev[0] & 0x80 != 0 { ep0.read(&mut []) } else { ep0.write(&[]) };
            }
            Ok(0) => return,
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(_) => std::thread::sleep(Duration::from_millis(50)),
        }
    }
}

/// Reads transfers off bulk OUT into pooled buffers. A read ends at a
/// short packet (or ZLP); a full buffer means a transfer too long for the
/// mapping, discarded up to its end.
fn reader(mut ep: File, out: SyncSender<Rx>, pool: Pool, stop: Arc<AtomicBool>) {
    let mut buf = [0u8; RX_BUFFER];
    let mut oversize = 0usize;
    // Disconnected is reported once per absence of the host, not per poll.
    let mut absent = false;
    while !stop.load(Ordering::Relaxed) {
        let r = match ep.read(&mut buf) {
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                // Not configured by a host (yet, or any more).
                oversize = 0;
                std::thread::sleep(Duration::from_millis(20));
                if std::mem::replace(&mut absent, true) {
                    continue;
                }
                Err(LinkError::Disconnected)
            }
            Ok(n) if n == buf.len() => {
                oversize += n;
                continue;
            }
            Ok(n) if oversize > 0 => Err(LinkError::Oversize { len: std::mem::take(&mut oversize) + n, max: MAX_TRANSFER }),
            Ok(0) => continue, // an empty transfer carries nothing
            Ok(n) if n > MAX_TRANSFER => Err(LinkError::Oversize { len: n, max: MAX_TRANSFER }),
            Ok(n) => {
                // The rig gives each buffer back once it has copied it; with
                // all of them queued, wait for one (the queue is full anyway).
                let mut b = loop {
                    match pool.take() {
                        Some(b) => break b,
                        None if stop.load(Ordering::Relaxed) => return,
                        None => std::thread::sleep(Duration::from_millis(1)),
                    }
                };
                b.extend_from_slice(&buf[..n]);
                Ok(b)
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(_) => {
                // ESHUTDOWN / ECONNRESET: the host is gone or reset the bus;
                // a partial transfer went with it.
                oversize = 0;
                std::thread::sleep(Duration::from_millis(20));
                if std::mem::replace(&mut absent, true) {
                    continue;
                }
                Err(LinkError::Disconnected)
            }
        };
        if r.is_ok() {
            absent = false;
        }
        // Not a blocking send: with the rig gone nobody drains the queue, and
        // a reader stuck in send() would hang the join in Inner::drop.
        let mut r = r;
        loop {
            match out.try_send(r) {
                Ok(()) => break,
                Err(TrySendError::Disconnected(_)) => return,
                Err(TrySendError::Full(back)) => {
                    if stop.load(Ordering::Relaxed) {
                        return;
                    }
                    r = back;
                    std::thread::sleep(Duration::from_millis(5));
                }
            }
        }
    }
}

/// Writes transfers on bulk IN: one write() each, then a ZLP when the
/// length is an exact multiple of the max packet size. A write that fails
/// (in flight when the host went away: ESHUTDOWN; no host: EAGAIN) is
/// counted with the image it belonged to, and the writer goes on with the
/// next one, so that what was queued for a departed host is not sent to
/// the next.
///
/// Ends when `stop` is set: `Inner` itself holds the sender, so waiting for
/// the channel to close would hang `Inner::drop`'s join forever.
fn writer(mut ep: File, input: Receiver<Vec<u8>>, pool: Pool, losses: Arc<InLosses>, stop: Arc<AtomicBool>) {
    let mut last_lost_frame = None;
    loop {
        match input.recv_timeout(Duration::from_millis(50)) {
            Ok(t) => {
                let ok = match ep.write(&t) {
                    Ok(n) if n == t.len() => !needs_zlp(t.len(), max_packet(&ep)) || ep.write(&[]).is_ok(),
                    _ => false,
                };
                if !ok {
                    losses.transfers.fetch_add(1, Ordering::Relaxed);
                    let id = crate::protocol::Frame::new_unchecked(&t[..]).image_frame_id();
                    if id.is_some() && id != last_lost_frame {
                        losses.frames.fetch_add(1, Ordering::Relaxed);
                        last_lost_frame = id;
                    }
                }
                pool.give(t);
            }
            Err(RecvTimeoutError::Timeout) if !stop.load(Ordering::Relaxed) => {}
            Err(_) => return,
        }
    }
}

impl DatagramDevice for FfsLink {
    fn send_datagram(&mut self, msg: &[u8], timeout: Duration) -> Result<(), LinkError> {
        if msg.len() > MAX_TRANSFER {
            return Err(LinkError::Oversize { len: msg.len(), max: MAX_TRANSFER });
        }
        // The pool holds one buffer per free place in the queue (and one for
        // the transfer being written): no buffer, no room.
        let deadline = Instant::now() + timeout;
        let mut t = loop {
            match self.inner.tx_pool.take() {
                Some(b) => break b,
                None if Instant::now() < deadline => std::thread::sleep(Duration::from_micros(200)),
                None => return Err(LinkError::Stalled { written: 0, len: msg.len() }),
            }
        };
        t.extend_from_slice(msg);
        match self.inner.tx.try_send(t) {
            Ok(()) => Ok(()),
            Err(TrySendError::Disconnected(_)) => Err(LinkError::Closed),
            Err(TrySendError::Full(back)) => {
                self.inner.tx_pool.give(back);
                Err(LinkError::Stalled { written: 0, len: msg.len() })
            }
        }
    }

    fn recv_datagram(&mut self, buf: &mut [u8], timeout: Duration) -> Result<Option<usize>, LinkError> {
        let rx = self.inner.rx.lock().unwrap_or_else(|e| e.into_inner());
        match rx.recv_timeout(timeout) {
            Ok(Ok(t)) => {
                let r = if t.len() > buf.len() {
                    Err(LinkError::Oversize { len: t.len(), max: buf.len() })
                } else {
                    buf[..t.len()].copy_from_slice(&t);
                    Ok(Some(t.len()))
                };
                self.inner.rx_pool.give(t);
                r
            }
            Ok(Err(e)) => Err(e),
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => Err(LinkError::Closed),
        }
    }

    fn max_datagram(&self) -> usize {
        MAX_TRANSFER
    }

    fn try_clone(&self) -> Result<Box<dyn DatagramDevice>, LinkError> {
        Ok(Box::new(self.clone()))
    }

    fn tx_losses(&self) -> TxLosses {
        let l = &self.inner.losses;
        TxLosses { datagrams: l.transfers.load(Ordering::Relaxed), frames: l.frames.load(Ordering::Relaxed) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn descriptors_match_the_recipe_layout() {
        let d = descriptors();
        assert_eq!(u32::from_le_bytes(d[4..8].try_into().unwrap()) as usize, d.len());
        assert_eq!(d.len(), 8 + 12 + 2 * (9 + 7 + 7));
        assert_eq!(strings().len(), 16 + 2 + 5);
    }

    #[test]
    fn no_configfs_or_udc_is_a_clear_error() {
        // This host has no USB: whichever is missing, the error says so.
        match FfsLink::open(&GadgetConfig::default(), false) {
            Err(GadgetError::NoConfigfs | GadgetError::NoUdc | GadgetError::Io { .. }) => {}
            Err(e) => panic!("unexpected: {e}"),
            Ok(_) => {} // a machine with a UDC
        }
        let e = pick_udc(Some("nope.0"));
        assert!(matches!(e, Err(GadgetError::UdcNotFound(..))), "{e:?}");
    }
}
