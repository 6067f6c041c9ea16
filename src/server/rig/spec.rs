//! The links of a rig as a user writes them: `--link` strings on the
//! command line (`pty`, `can:vcan0,fd`, `slcan:/dev/ttyACM0@115200`,
//! `slcan-device`, `isotp:vcan0`, `serial:/dev/ttyUSB0@921600,8N1`), each
//! with optional `roles=control+frames+status` and CAN options, and their
//! opening into a [`Rig`](super::Rig). `docs/rig.md` documents them.

use super::can::CanLinkConfig;
use super::{Rig, RigError, Roles};
use crate::link::can::kernel_isotp::{KernelIsoTp, KernelIsoTpOptions};
use crate::link::can::slcan::device::{DeviceInfo, SlcanDevice};
use crate::link::can::slcan::host::{BitRate, SlcanHost, SlcanHostConfig};
use crate::link::can::CanInterface;
use crate::link::serial::{SerialLink, SerialSpec};
use crate::link::usb::GadgetConfig;
use crate::link::{Device, LineRate, Paced, PtyLink};
use crate::protocol::can::offset;
use std::time::Duration;

#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LinkKind {
    /// A new pseudo-terminal (UGCP over COBS); `pty@BAUD[,8N1]` paces it
    /// to a UART's line rate ([`Paced`]).
    Pty(Option<LineRate>),
    /// A serial port (UGCP over COBS).
    Serial(SerialSpec),
    /// A SocketCAN interface.
    Can { iface: String },
    /// An SLCAN adapter on a serial port, driven by the emulator.
    Slcan(SerialSpec),
    /// The emulator as an SLCAN adapter on a new pty (for `slcand`).
    SlcanDevice,
    /// UGCP over the kernel's ISO-TP sockets (control and status only).
    KernelIsoTp { iface: String },
    /// A USB gadget with a FunctionFS bulk interface (ugcp.md section 12).
    UsbGadget(GadgetConfig),
    /// A USB gadget with a CDC-ACM function, COBS UGCP on /dev/ttyGS*.
    UsbAcm(GadgetConfig),
    /// A GigE Vision camera on UDP (GVCP on port 3956, GVSP streams).
    Gige(super::gige::GigeConfig),
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LinkSpec {
    pub kind: LinkKind,
    pub roles: Roles,
    /// CAN links: ids, FD.
    pub can: CanLinkConfig,
    /// USB bulk links: pixel bytes per FrameChunk transfer (default: the
    /// most one transfer holds, 4096). `chunk_bytes=4070` makes every full
    /// chunk a 4096-byte transfer, 8 packets of 512 and a ZLP.
    pub chunk_bytes: Option<usize>,
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("--link `{spec}`: {message}")]
pub struct LinkSpecError {
    pub spec: String,
    pub message: String,
}

impl LinkKind {
    fn default_roles(&self) -> Roles {
        match self {
            LinkKind::Pty(_) | LinkKind::Serial(_) | LinkKind::UsbGadget(_) | LinkKind::UsbAcm(_) | LinkKind::Gige(_) => Roles::CONTROL | Roles::FRAMES | Roles::STATUS,
            LinkKind::Can { .. } | LinkKind::Slcan(_) | LinkKind::SlcanDevice => Roles::TRIGGER | Roles::STATUS | Roles::CONTROL,
            LinkKind::KernelIsoTp { .. } => Roles::CONTROL,
        }
    }

    fn is_can(&self) -> bool {
        matches!(self, LinkKind::Can { .. } | LinkKind::Slcan(_) | LinkKind::SlcanDevice | LinkKind::KernelIsoTp { .. })
    }
}

fn parse_number(s: &str) -> Option<u32> {
    match s.strip_prefix("0x").or_else(|| s.strip_prefix("0X")) {
        Some(h) => u32::from_str_radix(h, 16).ok(),
        None => s.parse().ok(),
    }
}

impl LinkSpec {
    /// Parses one `--link` value.
    pub fn parse(spec: &str) -> Result<LinkSpec, LinkSpecError> {
        let err = |m: String| LinkSpecError { spec: spec.to_string(), message: m };
        if let Some(rest) = spec.strip_prefix("pty@") {
            // `pty@BAUD[,FRAMING][,key=value]`: the line part is a serial spec's.
            let line_items = rest.split(',').take_while(|o| !o.contains('=')).count();
            let line_end = rest.split(',').take(line_items).map(|o| o.len() + 1).sum::<usize>().saturating_sub(1);
            let line = SerialSpec::parse(&format!("pty@{}", &rest[..line_end])).map_err(|e| err(e.to_string()))?;
            if line.settings.flow_control != serialport::FlowControl::None {
                return Err(err("a pty has no flow-control lines (rtscts, xonxoff apply to serial: links)".into()));
            }
            let kind = LinkKind::Pty(Some(LineRate::new(line.baud, &line.settings)));
            return LinkSpec::with_options(spec, kind, rest.get(line_end + 1..).unwrap_or(""));
        }
        let (kind_part, arg) = match spec.split_once(':') {
            Some((k, rest)) => (k, Some(rest)),
            None => (spec.split(',').next().unwrap_or(""), None),
        };
        // Options follow the first comma after the argument (or the kind).
        let (arg, options) = match arg {
            // Serial specs carry their own `,8N1,rtscts`: options are `key=` or CAN flags only.
            Some(rest) => split_options(rest),
            None => ("", spec.split_once(',').map_or("", |(_, o)| o)),
        };
        let need_arg = |what: &str| if arg.is_empty() { Err(err(format!("`{kind_part}` needs {what}, e.g. {kind_part}:{}", example(kind_part)))) } else { Ok(arg.to_string()) };
        let kind = match kind_part {
            "pty" => LinkKind::Pty(None),
            "serial" => LinkKind::Serial(SerialSpec::parse(&need_arg("a port")?).map_err(|e| err(e.to_string()))?),
            "can" => LinkKind::Can { iface: need_arg("an interface")? },
            "slcan" => LinkKind::Slcan(SerialSpec::parse(&need_arg("a port")?).map_err(|e| err(e.to_string()))?),
            "slcan-device" => LinkKind::SlcanDevice,
            "isotp" => LinkKind::KernelIsoTp { iface: need_arg("an interface")? },
            "usb-gadget" => LinkKind::UsbGadget(GadgetConfig::default()),
            "usb-acm" => LinkKind::UsbAcm(GadgetConfig::default()),
            "gige" => LinkKind::Gige(super::gige::parse_target(Some(arg)).map_err(err)?),
            other => return Err(err(format!("unknown link kind `{other}` (pty, pty@BAUD, serial, can, slcan, slcan-device, isotp, usb-gadget, usb-acm, gige)"))),
        };
        LinkSpec::with_options(spec, kind, options)
    }

    /// The link of `kind` with the `key=value` and CAN options of `spec`.
    fn with_options(spec: &str, kind: LinkKind, options: &str) -> Result<LinkSpec, LinkSpecError> {
        let err = |m: String| LinkSpecError { spec: spec.to_string(), message: m };
        let mut l = LinkSpec { roles: kind.default_roles(), kind, can: CanLinkConfig::default(), chunk_bytes: None };
        for opt in options.split(',').map(str::trim).filter(|o| !o.is_empty()) {
            let (key, value) = opt.split_once('=').map_or((opt, None), |(k, v)| (k, Some(v)));
            let can_only = |l: &LinkSpec| if l.kind.is_can() { Ok(()) } else { Err(err(format!("`{key}` applies to CAN links only"))) };
            match (key, value) {
                ("roles", Some(v)) => l.roles = Roles::parse(v).map_err(err)?,
                ("fd", None) => {
                    can_only(&l)?;
                    l.can.fd = true;
                }
                ("ext", None) => {
                    can_only(&l)?;
                    l.can.plan.extended = true;
                }
                ("base", Some(v)) => {
                    can_only(&l)?;
                    l.can.plan.base = parse_number(v).ok_or_else(|| err(format!("base `{v}` is not a number")))?;
                }
                ("gvsp_loss", Some(_)) | ("gvsp_reorder", None) if !matches!(l.kind, LinkKind::Gige(_)) => {
                    return Err(err(format!("`{key}` applies to gige links only")));
                }
                ("gvsp_loss", Some(v)) => {
                    let n = parse_number(v)
                        .filter(|n| *n <= 1000)
                        .ok_or_else(|| err(format!("gvsp_loss `{v}` is not a number of packets per thousand (0 to 1000)")))?;
                    if let LinkKind::Gige(g) = &mut l.kind {
                        g.faults.loss_per_mille = n;
                    }
                }
                ("gvsp_reorder", None) => {
                    if let LinkKind::Gige(g) = &mut l.kind {
                        g.faults.reorder = true;
                    }
                }
                ("chunk_bytes", Some(v)) => {
                    if !matches!(l.kind, LinkKind::UsbGadget(_)) {
                        return Err(err("`chunk_bytes` applies to usb-gadget links only".into()));
                    }
                    let max = crate::server::rig::datagram::chunk_len(crate::link::usb::MAX_TRANSFER);
                    l.chunk_bytes = Some(
                        parse_number(v)
                            .and_then(|n| usize::try_from(n).ok())
                            .filter(|n| (1..=max).contains(n))
                            .ok_or_else(|| err(format!("chunk_bytes `{v}` is not a number of bytes from 1 to {max}")))?,
                    );
                }
                ("vid" | "pid" | "serial" | "udc", Some(v)) => {
                    let (LinkKind::UsbGadget(g) | LinkKind::UsbAcm(g)) = &mut l.kind else {
                        return Err(err(format!("`{key}` applies to USB links only")));
                    };
                    let id = || parse_number(v).and_then(|n| u16::try_from(n).ok()).ok_or_else(|| err(format!("{key} `{v}` is not a 16-bit number")));
                    match key {
                        "vid" => g.vid = id()?,
                        "pid" => g.pid = id()?,
                        "serial" if !v.is_empty() && v.len() <= 126 => g.serial = v.into(),
                        "serial" => return Err(err("serial must be 1 to 126 characters".into())),
                        _ => g.udc = Some(v.into()),
                    }
                }
                _ => return Err(err(format!("unknown option `{opt}` (roles=..., for CAN links fd, ext, base=0x100, for USB links vid=, pid=, serial=, udc=, for usb-gadget chunk_bytes=, for gige gvsp_loss=, gvsp_reorder)"))),
            }
        }
        l.validate().map_err(err)?;
        Ok(l)
    }

    /// Checks what the link can carry against its roles.
    pub fn validate(&self) -> Result<(), String> {
        if self.kind.is_can() && self.roles.contains(Roles::FRAMES) {
            return Err("CAN carries control, triggers and status, not frames (a 32 KiB frame takes over half a second at 1 Mbit/s)".into());
        }
        if matches!(self.kind, LinkKind::KernelIsoTp { .. }) && self.roles.contains(Roles::TRIGGER) {
            return Err("an ISO-TP link takes UGCP requests; CAN triggers come on a `can:` link".into());
        }
        self.can.plan.validate().map_err(|e| format!("CAN id plan: {e}"))
    }
}

fn example(kind: &str) -> &'static str {
    match kind {
        "serial" | "slcan" => "/dev/ttyACM0@115200",
        _ => "can0",
    }
}

/// Splits `ARG,opt,opt` where ARG may itself hold commas (a serial spec's
/// `,8N1,rtscts`): options are the trailing items that are `key=value` or
/// a CAN flag.
fn split_options(rest: &str) -> (&str, &str) {
    let items: Vec<&str> = rest.split(',').collect();
    let mut cut = items.len();
    while cut > 1 && (items[cut - 1].contains('=') || matches!(items[cut - 1], "fd" | "ext" | "gvsp_reorder")) {
        cut -= 1;
    }
    let arg_len = items[..cut].iter().map(|s| s.len()).sum::<usize>() + cut - 1;
    let arg = &rest[..arg_len];
    let options = rest.get(arg_len + 1..).unwrap_or("");
    (arg, options)
}

/// What opening a link printed for the user (the path a client opens).
pub struct OpenedLink {
    pub name: String,
    pub announce: Option<String>,
}

/// Opens `spec` and adds it to `rig`.
pub fn open(rig: &mut Rig, spec: &LinkSpec, send_timeout: Duration) -> Result<OpenedLink, RigError> {
    let fail = |name: &str, e: &dyn std::fmt::Display| RigError::Link { name: name.into(), message: e.to_string() };
    match &spec.kind {
        LinkKind::Pty(pace) => {
            let link = PtyLink::open().map_err(|e| fail("pty", &e))?;
            let path = link.path().display().to_string();
            let name = format!("pty:{path}");
            let link: Box<dyn Device> = match pace {
                Some(rate) => Box::new(Paced::new(link, *rate)),
                None => Box::new(link),
            };
            add_stream(rig, &name, spec.roles, link, send_timeout)?;
            Ok(OpenedLink { announce: Some(format!("pty: {path}")), name })
        }
        LinkKind::Serial(s) => {
            let name = format!("serial:{}", s.path);
            let link = SerialLink::open_spec(s).map_err(|e| fail(&name, &e))?;
            add_stream(rig, &name, spec.roles, Box::new(link), send_timeout)?;
            Ok(OpenedLink { announce: Some(format!("serial: {}", s.path)), name })
        }
        LinkKind::Can { iface } => {
            let name = format!("can:{iface}");
            let can = open_socketcan(iface, spec.can.fd).map_err(|e| fail(&name, &e))?;
            add_can(rig, &name, spec, can)?;
            Ok(OpenedLink { announce: Some(format!("can: {iface}")), name })
        }
        LinkKind::Slcan(s) => {
            let name = format!("slcan:{}", s.path);
            let link = SerialLink::open_spec(s).map_err(|e| fail(&name, &e))?;
            let cfg = SlcanHostConfig { bit_rate: BitRate::Preset(6), fd: spec.can.fd, ..SlcanHostConfig::default() };
            let host = SlcanHost::open(link, cfg).map_err(|e| fail(&name, &e))?;
            add_can(rig, &name, spec, Box::new(host))?;
            Ok(OpenedLink { announce: Some(format!("slcan: {}", s.path)), name })
        }
        LinkKind::SlcanDevice => {
            let dev = SlcanDevice::open_pty(DeviceInfo { fd: spec.can.fd, ..DeviceInfo::default() }).map_err(|e| fail("slcan-device", &e))?;
            let path = dev.path().map(|p| p.display().to_string()).unwrap_or_default();
            let name = format!("slcan-device:{path}");
            add_can(rig, &name, spec, Box::new(dev))?;
            Ok(OpenedLink { announce: Some(format!("slcan-device: {path}")), name })
        }
        LinkKind::KernelIsoTp { iface } => {
            let name = format!("isotp:{iface}");
            let plan = spec.can.plan;
            let id = |o| plan.id(o).map_err(|e| fail(&name, &e));
            let opts = KernelIsoTpOptions {
                tx_id: id(offset::ISOTP_RESPONSE)?,
                rx_id: id(offset::ISOTP_REQUEST)?,
                fd: spec.can.fd,
                tx_dl: if spec.can.fd { 64 } else { 8 },
                block_size: 0,
                st_min_us: 0,
                padding: None,
            };
            let link = KernelIsoTp::open(iface, opts).map_err(|e| fail(&name, &e))?;
            let timeout = send_timeout.max(Duration::from_secs(1));
            rig.add_port(&name, spec.roles, |ctx| super::datagram::start(Box::new(link), timeout, None, ctx))?;
            Ok(OpenedLink { announce: Some(format!("isotp: {iface}")), name })
        }
        LinkKind::UsbGadget(g) | LinkKind::UsbAcm(g) => open_usb(rig, spec, g, send_timeout),
        LinkKind::Gige(g) => {
            let name = format!("gige:{}:{}", g.ip, g.port);
            let s = &rig.cfg.server;
            let identity = super::gige::GigeIdentity { vendor: s.vendor.clone(), model: s.model.clone(), version: s.firmware.clone(), serial: s.serial.clone() };
            let xml = crate::protocol::gige::device_xml().map_err(|e| RigError::Link { name: name.clone(), message: format!("the GenICam XML: {e}") })?;
            rig.add_port(&name, spec.roles, |ctx| super::gige::start(g, identity, xml, ctx))?;
            Ok(OpenedLink { announce: Some(format!("gige: {}:{} (GVCP; arv-tool-0.8 -a {} features)", g.ip, g.port, g.ip)), name })
        }
    }
}

#[cfg(target_os = "linux")]
fn open_usb(rig: &mut Rig, spec: &LinkSpec, g: &GadgetConfig, send_timeout: Duration) -> Result<OpenedLink, RigError> {
    use crate::link::usb::gadget::{FfsLink, Gadget, Functions};
    let ids = format!("{:04x}:{:04x}:{}", g.vid, g.pid, g.serial);
    match &spec.kind {
        LinkKind::UsbAcm(_) => {
            let name = format!("usb-acm:{ids}");
            let fail = |e: &dyn std::fmt::Display| RigError::Link { name: name.clone(), message: e.to_string() };
            let mut gadget = Gadget::create(g, Functions { ffs: false, acm: true }).map_err(|e| fail(&e))?;
            gadget.bind().map_err(|e| fail(&e))?;
            let tty = gadget.acm_tty().map_err(|e| fail(&e))?;
            let s = SerialSpec::parse(&format!("{}@115200", tty.display())).map_err(|e| fail(&e))?;
            let link = SerialLink::open_spec(&s).map_err(|e| fail(&e))?;
            let link = WithGadget { link: Box::new(link), _gadget: std::sync::Arc::new(gadget) };
            add_stream(rig, &name, spec.roles, Box::new(link), send_timeout)?;
            Ok(OpenedLink { announce: Some(format!("usb-acm: {} (host: /dev/ttyACM*, {ids})", tty.display())), name })
        }
        _ => {
            let name = format!("usb-gadget:{ids}");
            let (link, _) = FfsLink::open(g, false).map_err(|e| RigError::Link { name: name.clone(), message: e.to_string() })?;
            add_usb(rig, &name, spec.roles, Box::new(link), send_timeout, spec.chunk_bytes)?;
            Ok(OpenedLink { announce: Some(format!("usb-gadget: {ids}")), name })
        }
    }
}

#[cfg(not(target_os = "linux"))]
fn open_usb(_rig: &mut Rig, spec: &LinkSpec, _g: &GadgetConfig, _t: Duration) -> Result<OpenedLink, RigError> {
    Err(RigError::Link { name: format!("{:?}", spec.kind), message: "USB gadgets exist on Linux only".into() })
}

/// A byte link that keeps the gadget it runs on alive (the ACM function's tty).
#[cfg(target_os = "linux")]
struct WithGadget {
    link: Box<dyn Device>,
    _gadget: std::sync::Arc<crate::link::usb::gadget::Gadget>,
}

#[cfg(target_os = "linux")]
impl Device for WithGadget {
    fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, crate::link::LinkError> {
        self.link.recv(buf, timeout)
    }
    fn send(&mut self, data: &[u8], timeout: Duration) -> Result<(), crate::link::LinkError> {
        self.link.send(data, timeout)
    }
    fn capabilities(&self) -> crate::link::DeviceCapabilities {
        self.link.capabilities()
    }
    fn try_clone(&self) -> Result<Box<dyn Device>, crate::link::LinkError> {
        Ok(Box::new(WithGadget { link: self.link.try_clone()?, _gadget: self._gadget.clone() }))
    }
}

/// Adds a USB bulk link (the gadget, or the mock twin in tests) to `rig`,
/// its frames in chunks of `chunk_bytes` (default: the most a transfer holds).
pub fn add_usb(
    rig: &mut Rig,
    name: &str,
    roles: Roles,
    link: Box<dyn crate::link::DatagramDevice>,
    send_timeout: Duration,
    chunk_bytes: Option<usize>,
) -> Result<usize, RigError> {
    rig.add_port(name, roles, |ctx| super::datagram::start(link, send_timeout, chunk_bytes, ctx))
}

#[cfg(target_os = "linux")]
fn open_socketcan(iface: &str, fd: bool) -> Result<Box<dyn CanInterface>, crate::link::can::CanError> {
    Ok(Box::new(crate::link::can::socketcan::SocketCanInterface::open(iface, fd)?))
}

#[cfg(not(target_os = "linux"))]
fn open_socketcan(_iface: &str, _fd: bool) -> Result<Box<dyn CanInterface>, crate::link::can::CanError> {
    Err(crate::link::can::CanError::Other("SocketCAN exists on Linux only".into()))
}

/// Adds a byte-stream link (pty, serial, loopback) to `rig`.
pub fn add_stream(rig: &mut Rig, name: &str, roles: Roles, link: Box<dyn Device>, send_timeout: Duration) -> Result<usize, RigError> {
    rig.add_port(name, roles, |ctx| super::stream::start(link, send_timeout, ctx))
}

/// Adds a CAN link on any interface (the mock bus in tests) to `rig`.
pub fn add_can(rig: &mut Rig, name: &str, spec: &LinkSpec, can: Box<dyn CanInterface>) -> Result<usize, RigError> {
    spec.validate().map_err(|m| RigError::Link { name: name.into(), message: m })?;
    let cfg = spec.can.clone();
    rig.add_port(name, spec.roles, |ctx| super::can::start(can, cfg, ctx))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn link_specs() {
        let p = LinkSpec::parse("pty").unwrap();
        assert_eq!((p.kind, p.roles), (LinkKind::Pty(None), Roles::CONTROL | Roles::FRAMES | Roles::STATUS));
        let c = LinkSpec::parse("can:vcan0,fd,base=0x200,ext,roles=trigger+status").unwrap();
        assert_eq!(c.kind, LinkKind::Can { iface: "vcan0".into() });
        assert!(c.can.fd && c.can.plan.extended && c.can.plan.base == 0x200);
        assert_eq!(c.roles, Roles::TRIGGER | Roles::STATUS);
        let s = LinkSpec::parse("serial:/dev/ttyUSB0@921600,8N1,rtscts,roles=control+frames").unwrap();
        match s.kind {
            LinkKind::Serial(ss) => assert_eq!((ss.path.as_str(), ss.baud), ("/dev/ttyUSB0", 921600)),
            k => panic!("{k:?}"),
        }
        assert_eq!(LinkSpec::parse("pty,roles=frames").unwrap().roles, Roles::FRAMES);
        let g = LinkSpec::parse("gige:127.0.0.2:4000,gvsp_loss=10,gvsp_reorder").unwrap();
        let LinkKind::Gige(gc) = &g.kind else { panic!("{g:?}") };
        assert_eq!((gc.ip, gc.port, gc.faults.loss_per_mille, gc.faults.reorder), ("127.0.0.2".parse().unwrap(), 4000, 10, true));
        assert_eq!(LinkSpec::parse("gige").unwrap().kind, LinkKind::Gige(super::super::gige::GigeConfig::default()));
        let u = LinkSpec::parse("usb-gadget,vid=0x1234,pid=0x5678,serial=UQ-0042,udc=dummy_udc.0").unwrap();
        let want = GadgetConfig { vid: 0x1234, pid: 0x5678, serial: "UQ-0042".into(), udc: Some("dummy_udc.0".into()) };
        assert_eq!(u.kind, LinkKind::UsbGadget(want));
        assert_eq!(u.roles, Roles::CONTROL | Roles::FRAMES | Roles::STATUS);
        assert_eq!(LinkSpec::parse("usb-acm").unwrap().kind, LinkKind::UsbAcm(GadgetConfig::default()));
    }

    #[test]
    fn paced_pty_specs() {
        let line = |baud, bits_per_byte| LinkKind::Pty(Some(LineRate { baud, bits_per_byte }));
        assert_eq!(LinkSpec::parse("pty@921600").unwrap().kind, line(921_600, 10));
        assert_eq!(LinkSpec::parse("pty@3000000,8N1").unwrap().kind, line(3_000_000, 10));
        assert_eq!(LinkSpec::parse("pty@115200,8E1").unwrap().kind, line(115_200, 11));
        let p = LinkSpec::parse("pty@921600,8N2,roles=frames+status").unwrap();
        assert_eq!((p.kind, p.roles), (line(921_600, 11), Roles::FRAMES | Roles::STATUS));
        assert_eq!(LinkSpec::parse("pty@115200,roles=control").unwrap().roles, Roles::CONTROL);
        for (spec, needle) in [("pty@", "baud"), ("pty@fast", "bad baud"), ("pty@9600,9N1", "framing"), ("pty@9600,rtscts", "flow-control"), ("pty@9600,fd", "unknown serial option")] {
            let e = LinkSpec::parse(spec).unwrap_err().to_string();
            assert!(e.contains(needle), "{spec}: {e}");
        }
    }

    #[test]
    fn bad_link_specs_say_why() {
        for (spec, needle) in [
            ("usb", "unknown link kind"),
            ("usb-gadget,vid=0x12345", "16-bit"),
            ("usb-gadget,fd", "CAN links only"),
            ("gige:300.0.0.1", "not an IPv4 address"),
            ("gige:127.0.0.1:99999", "not a UDP port"),
            ("gige,gvsp_loss=2000", "per thousand"),
            ("pty,gvsp_loss=5", "gige links only"),
            ("usb-gadget,gvsp_reorder", "gige links only"),
            ("pty,vid=1", "USB links only"),
            ("can", "needs an interface"),
            ("can:vcan0,roles=frames", "not frames"),
            ("can:vcan0,base=0x7FF", "id plan"),
            ("can:vcan0,base=zz", "not a number"),
            ("pty,fd", "CAN links only"),
            ("pty,roles=", "at least one role"),
            ("pty,roles=everything", "unknown role"),
            ("can:vcan0,speed=1", "unknown option"),
            ("slcan:/dev/ttyACM0", "baud"),
            ("isotp:vcan0,roles=trigger", "ISO-TP"),
        ] {
            let e = LinkSpec::parse(spec).unwrap_err().to_string();
            assert!(e.contains(needle), "{spec}: {e}");
        }
    }
}

/// A rig file (`undique serve --rig rig.toml`, documented in docs/rig.md):
///
/// ```toml
/// heartbeat_ms = 100
/// serial = "UQ-0042"
/// links = ["pty,roles=control+frames", "can:can0,roles=trigger+status"]
/// ```
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct RigFileToml {
    links: Vec<toml::Spanned<String>>,
    heartbeat_ms: Option<toml::Spanned<u64>>,
    serial: Option<String>,
}

/// What a rig file asks for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RigFile {
    pub links: Vec<LinkSpec>,
    pub heartbeat: Option<Duration>,
    pub serial: Option<String>,
}

/// A rig file error, with where it is.
#[derive(Debug, thiserror::Error)]
#[error("{file}:{line}:{column}: {message}")]
pub struct RigFileError {
    pub file: String,
    pub line: usize,
    pub column: usize,
    pub message: String,
}

impl RigFile {
    pub fn parse(file: &str, text: &str) -> Result<RigFile, RigFileError> {
        let at = |span: std::ops::Range<usize>, message: String| {
            let (line, column) = crate::scene::error::line_column(text, span.start);
            RigFileError { file: file.into(), line, column, message }
        };
        let raw: RigFileToml = toml::from_str(text).map_err(|e| at(e.span().unwrap_or(0..0), e.message().to_string()))?;
        let mut links = Vec::new();
        for l in &raw.links {
            links.push(LinkSpec::parse(l.get_ref()).map_err(|e| at(l.span(), format!("links: {e}")))?);
        }
        if links.is_empty() {
            return Err(at(0..0, "links: a rig needs at least one link".into()));
        }
        let heartbeat = match &raw.heartbeat_ms {
            Some(h) if !(1..=60_000).contains(h.get_ref()) => return Err(at(h.span(), format!("heartbeat_ms: {} is outside 1..=60000", h.get_ref()))),
            Some(h) => Some(Duration::from_millis(*h.get_ref())),
            None => None,
        };
        Ok(RigFile { links, heartbeat, serial: raw.serial })
    }
}

#[cfg(test)]
mod rig_file_tests {
    use super::*;

    #[test]
    fn rig_files_and_their_errors() {
        let ok = RigFile::parse("r.toml", "heartbeat_ms = 50\nlinks = [\"pty\", \"can:vcan0,roles=trigger+status\"]\n").unwrap();
        assert_eq!(ok.links.len(), 2);
        assert_eq!(ok.heartbeat, Some(Duration::from_millis(50)));
        for (text, where_, needle) in [
            ("links = [\"pty\",\n  \"can:vcan0,roles=frames\"]\n", "r.toml:2:3", "not frames"),
            ("links = []\n", "r.toml:1:1", "at least one link"),
            ("links = [\"pty\"]\nheartbeat_ms = 0\n", "r.toml:2:16", "outside"),
            ("links = [\"pty\"]\nlink = 3\n", "r.toml:2:1", "unknown field"),
            ("links = \"pty\"\n", "r.toml:1:9", "invalid type"),
        ] {
            let e = RigFile::parse("r.toml", text).unwrap_err().to_string();
            assert!(e.starts_with(where_) && e.contains(needle), "{text:?}: {e}");
        }
    }
}
