//! `undique bench-link --gige[=IP[:PORT]]`: the GigE Vision link measured
//! end to end (issue #16). A rig serves its GigE link (127.0.0.1 on a free
//! port by default, so that a `serve --link gige` on 3956 is left alone)
//! and a GigE Vision host in the same process
//! ([`undique::client::gige`]) takes the control privilege, points the
//! stream channel at its own socket (8 MiB of SO_RCVBUF asked for), sets
//! the pixel format, the gate, ExposureTime and UndReadoutTime 0, and for
//! each packet size (`--gige-packet`, 1500 bytes by default) measures:
//!
//! * **latency**: from just before the TriggerSoftware command (a WRITEREG
//!   of its register; the host waits for the acknowledge, as GVCP wants)
//!   to the arrival of the block's trailer, one trigger at a time,
//!   `--frames` triggers after 50 warm-up ones. "Closed loop" is the frames
//!   per second of that loop.
//! * **back-to-back triggers**: for `--seconds`, a trigger whenever fewer
//!   blocks are in flight than the device has frame buffers: as fast as the
//!   device takes triggers with the host keeping up, so that nothing is
//!   lost by design.
//! * **free-running**: TriggerMode Off at AcquisitionFrameRate 100000 (the
//!   device as fast as it sends) for `--seconds`. UDP has no flow control:
//!   what the host does not take in time is lost, and counted.
//!
//! Every block is compared with the source's image for the gate set
//! (rendered here before the source goes to the rig), and the host counts
//! missing packets, incomplete blocks, block-id gaps and stray packets: a
//! figure is only worth quoting where all are 0. Loopback has no line
//! rate, so the figures are set against 1 Gbit/s Ethernet: a frame's bytes
//! on such a wire (per packet the 36 bytes of IP, UDP and GVSP headers,
//! and Ethernet's 38 of header, FCS, preamble and gap, an IP packet under
//! 46 bytes padded to 46) and the frames per second that fit.
//!
//! Timing lives here only; the test of this path checks counts and pixels.

use crate::cli::bench_can::RigThread;
use crate::cli::serve::{bench_source, cpu_model, percentile, BenchLinkArgs};
use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::process::ExitCode;
use std::time::{Duration, Instant};
use undique::client::gige::{GigeClientError, GvcpClient, GvspReceiver, ReceiverStats};
use undique::protocol::gige::gvsp;
use undique::protocol::{pixel_format_from_code, table};
use undique::sensor::{GateSpec, PixelFormat};
use undique::server::rig::gige::parse_target;
use undique::server::rig::spec::{self, LinkSpec};
use undique::server::rig::{Rig, RigConfig, RigError};
use undique::server::{FrameSource, Settings, SourceError};

/// Bytes per second of 1 Gbit/s Ethernet.
const LINE_BYTES_PER_S: f64 = 125e6;
/// Ethernet's bytes per packet besides the IP packet: header 14, FCS 4,
/// preamble and start delimiter 8, inter-packet gap 12.
const ETHERNET_FRAMING_BYTES: usize = 38;
/// Shorter IP packets are padded to this (the least Ethernet payload).
const ETHERNET_MIN_PAYLOAD_BYTES: usize = 46;
const IP_UDP_HEADER_BYTES: usize = 28;
/// `GevSCPSPacketSize` when `--gige-packet` is not given.
pub(crate) const DEFAULT_PACKET_SIZE: u32 = 1500;
const WARMUP_TRIGGERS: u32 = 50;
/// SO_RCVBUF asked for the stream socket: a few hundred frames of 32 KiB,
/// so that the host may be descheduled for milliseconds without loss.
const RCVBUF_BYTES: usize = 8 << 20;
/// The free-running rate asked for: above what the device sends, so that
/// it sends as fast as it can.
const FREE_RUN_RATE_HZ: f64 = 100_000.0;
/// How often the host reads CCP while it only receives (the privilege
/// ends after GevHeartbeatTimeout, 3 s, of silence).
const HEARTBEAT_PERIOD: Duration = Duration::from_millis(500);
/// A block not begun within this is counted as never come.
const BLOCK_TIMEOUT: Duration = Duration::from_secs(1);

#[derive(Debug, thiserror::Error)]
pub(crate) enum BenchGigeError {
    #[error("GigE host: {0}")]
    Host(#[from] GigeClientError),
    #[error(transparent)]
    Rig(#[from] RigError),
    #[error("the frame source: {0}")]
    Source(#[from] SourceError),
    #[error("{0}")]
    Setup(String),
}

/// The packets of a frame and its bytes on a 1 GbE wire, in packets of
/// `packet_size` (GevSCPSPacketSize: the IP packet).
pub(crate) fn wire_bytes_per_frame(payload_len: usize, packet_size: usize) -> (u32, usize) {
    let per = gvsp::data_per_packet(packet_size);
    let on_wire = |gvsp_bytes: usize| (IP_UDP_HEADER_BYTES + gvsp_bytes).max(ETHERNET_MIN_PAYLOAD_BYTES) + ETHERNET_FRAMING_BYTES;
    let (full, rest) = (payload_len / per, payload_len % per);
    let mut bytes = on_wire(gvsp::LEADER_LEN) + on_wire(gvsp::TRAILER_LEN) + full * on_wire(gvsp::HEADER_LEN + per);
    if rest > 0 {
        bytes += on_wire(gvsp::HEADER_LEN + rest);
    }
    (payload_len.div_ceil(per) as u32 + 2, bytes)
}

/// What the bench asks of the device and its host.
pub(crate) struct Plan {
    pub format: String,
    pub packet_sizes: Vec<u32>,
    pub frames: u32,
    pub warmup: u32,
    pub seconds: f64,
}

/// The device's counters over a phase (read over GVCP).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct DeviceCounts {
    pub frames_sent: i64,
    pub frames_dropped: i64,
    pub overtriggers: i64,
}

impl DeviceCounts {
    fn read(h: &mut GvcpClient) -> Result<DeviceCounts, GigeClientError> {
        Ok(DeviceCounts {
            frames_sent: h.get_i64("UndFramesSent")?,
            frames_dropped: h.get_i64("UndFramesDroppedCount")?,
            overtriggers: h.get_i64("UndOvertriggerCount")?,
        })
    }

    fn since(&self, earlier: &DeviceCounts) -> DeviceCounts {
        DeviceCounts {
            frames_sent: self.frames_sent - earlier.frames_sent,
            frames_dropped: self.frames_dropped - earlier.frames_dropped,
            overtriggers: self.overtriggers - earlier.overtriggers,
        }
    }
}

/// One phase of one packet size.
#[derive(Clone, Debug, Default)]
pub(crate) struct Phase {
    /// Measured window.
    pub seconds: f64,
    /// Complete blocks in the window.
    pub frames: u64,
    /// What the host counted in the phase.
    pub rx: ReceiverStats,
    /// Complete blocks whose pixels are not the source's.
    pub blocks_differing: u64,
    /// Blocks waited for that never began (no leader within 1 s).
    pub blocks_never_came: u64,
    pub device: DeviceCounts,
}

impl Phase {
    /// Nothing lost, nothing wrong: the figures may be quoted.
    pub fn lossless(&self) -> bool {
        let r = &self.rx;
        r.packets_missing == 0
            && r.blocks_incomplete == 0
            && r.block_id_gaps == 0
            && r.packets_stray == 0
            && r.packets_malformed == 0
            && self.blocks_differing == 0
            && self.blocks_never_came == 0
            && self.device.frames_dropped == 0
            && self.device.overtriggers == 0
    }

    pub fn frames_per_s(&self) -> f64 {
        self.frames as f64 / self.seconds.max(1e-9)
    }

    fn json(&self, payload_len: usize, line_frames_per_s: f64) -> serde_json::Value {
        let fps = self.frames_per_s();
        serde_json::json!({
            "seconds": self.seconds,
            "frames": self.frames,
            "frames_per_s": fps,
            "payload_mb_per_s": fps * payload_len as f64 / 1e6,
            "ratio_to_1gbe": fps / line_frames_per_s,
            "lossless": self.lossless(),
            "packets_received": self.rx.packets,
            "packets_missing": self.rx.packets_missing,
            "blocks_incomplete": self.rx.blocks_incomplete,
            "block_id_gaps": self.rx.block_id_gaps,
            "packets_stray": self.rx.packets_stray,
            "packets_malformed": self.rx.packets_malformed,
            "blocks_differing_from_source": self.blocks_differing,
            "blocks_never_came": self.blocks_never_came,
            "device_frames_sent": self.device.frames_sent,
            "device_frames_dropped": self.device.frames_dropped,
            "device_overtriggers": self.device.overtriggers,
        })
    }

    /// "nothing lost", or what was lost and went wrong.
    fn losses(&self) -> String {
        if self.lossless() {
            return "nothing lost".into();
        }
        let r = &self.rx;
        format!(
            "NOT LOSSLESS (not a figure to quote): {} packets missing, {} blocks incomplete, {} block-id gaps, {} stray and {} malformed packets, {} blocks differing from the source, {} never came; device: {} dropped, {} overtriggers",
            r.packets_missing, r.blocks_incomplete, r.block_id_gaps, r.packets_stray, r.packets_malformed, self.blocks_differing, self.blocks_never_came,
            self.device.frames_dropped, self.device.overtriggers
        )
    }
}

/// The figures of one packet size.
#[derive(Clone, Debug, Default)]
pub(crate) struct PacketSizeFigures {
    pub packet_size: u32,
    pub payload_len: usize,
    pub packets_per_frame: u32,
    pub wire_bytes_per_frame: usize,
    pub line_frames_per_s: f64,
    /// Trigger to trailer, sorted.
    pub latency_us: Vec<f64>,
    pub closed_loop_frames_per_s: f64,
    pub triggered: Phase,
    pub back_to_back: Phase,
    pub free_run: Phase,
}

/// The host's end: control channel, stream socket, and what it compares with.
pub(crate) struct Host {
    gvcp: GvcpClient,
    rx: GvspReceiver,
    reference: Vec<u8>,
    trigger_register: u32,
    /// Blocks in flight in the back-to-back phase: the device's frame
    /// buffers, so that a trigger always finds one free.
    in_flight: u32,
}

impl Host {
    /// Connects to the device at `device`, takes control and sets it up
    /// for frames of `format` with `gate`, exposure and readout 0.
    pub(crate) fn connect(device: SocketAddr, ip: Ipv4Addr, format: &str, gate: &GateSpec, reference: Vec<u8>) -> Result<Host, BenchGigeError> {
        let mut gvcp = GvcpClient::connect(device)?;
        let mut rx = GvspReceiver::bind(ip, RCVBUF_BYTES)?;
        rx.set_timeout(BLOCK_TIMEOUT)?;
        gvcp.take_control()?;
        if gvcp.get_u32("AcquisitionStatus")? != 0 {
            gvcp.execute("AcquisitionStop")?;
        }
        gvcp.set_enum("PixelFormat", format)?;
        gvcp.set_enum("AcquisitionMode", "Continuous")?;
        gvcp.set_f64("ExposureTime", 0.0)?;
        gvcp.set_f64("UndReadoutTime", 0.0)?;
        gvcp.set_i64("UndGateDelay", gate.delay_ps as i64)?;
        gvcp.set_i64("UndGateWidth", gate.width_ps as i64)?;
        gvcp.set_i64("UndGateRise", i64::from(gate.rise_ps))?;
        gvcp.set_i64("UndGateFall", i64::from(gate.fall_ps))?;
        let payload = gvcp.get_i64("PayloadSize")?;
        if payload != reference.len() as i64 {
            return Err(BenchGigeError::Setup(format!("the device's PayloadSize is {payload} B, the source's image {} B", reference.len())));
        }
        let (trigger_register, _) = GvcpClient::feature("TriggerSoftware")?;
        let in_flight = RigConfig::default().server.frame_buffers.max(1) as u32;
        Ok(Host { gvcp, rx, reference, trigger_register, in_flight })
    }

    /// Whether the block just received is the source's image.
    fn differs(&self) -> bool {
        self.rx.image() != self.reference.as_slice()
    }

    /// Measures one packet size.
    pub(crate) fn measure(&mut self, packet_size: u32, plan: &Plan) -> Result<PacketSizeFigures, BenchGigeError> {
        let payload_len = self.reference.len();
        let took = self.gvcp.open_stream_channel(self.rx.local_addr()?, packet_size)?;
        if took != packet_size {
            return Err(BenchGigeError::Setup(format!("the device took GevSCPSPacketSize {took} for {packet_size}")));
        }
        self.rx.expect(payload_len, packet_size as usize);
        let (packets_per_frame, wire) = wire_bytes_per_frame(payload_len, packet_size as usize);
        let line_frames_per_s = LINE_BYTES_PER_S / wire as f64;
        self.gvcp.set_enum("TriggerMode", "On")?;
        self.gvcp.execute("AcquisitionStart")?;
        let (latency_us, closed_loop_frames_per_s, triggered) = self.triggered(plan)?;
        let back_to_back = self.back_to_back(plan.seconds)?;
        self.gvcp.execute("AcquisitionStop")?;
        let free_run = self.free_run(plan.seconds)?;
        Ok(PacketSizeFigures {
            packet_size,
            payload_len,
            packets_per_frame,
            wire_bytes_per_frame: wire,
            line_frames_per_s,
            latency_us,
            closed_loop_frames_per_s,
            triggered,
            back_to_back,
            free_run,
        })
    }

    /// One trigger at a time: TriggerSoftware to trailer.
    fn triggered(&mut self, plan: &Plan) -> Result<(Vec<f64>, f64, Phase), BenchGigeError> {
        self.rx.drain()?;
        let (rx0, dev0) = (self.rx.stats(), DeviceCounts::read(&mut self.gvcp)?);
        let mut phase = Phase::default();
        let mut latency_us = Vec::with_capacity(plan.frames as usize);
        let total = plan.warmup + plan.frames;
        let t0 = Instant::now();
        for i in 0..total {
            let t = Instant::now();
            self.gvcp.write_reg(self.trigger_register, 1)?;
            let b = match self.rx.receive_block(None) {
                Ok(b) => b,
                Err(GigeClientError::Timeout(_)) => {
                    phase.blocks_never_came += 1;
                    continue;
                }
                Err(e) => return Err(e.into()),
            };
            if !b.complete() {
                continue;
            }
            phase.frames += 1;
            phase.blocks_differing += u64::from(self.differs());
            if let (true, Some(at)) = (i >= plan.warmup, b.trailer_at) {
                latency_us.push((at - t).as_secs_f64() * 1e6);
            }
        }
        phase.seconds = t0.elapsed().as_secs_f64();
        let closed_loop = f64::from(total) / phase.seconds;
        latency_us.sort_by(|a, b| a.total_cmp(b));
        phase.rx = self.rx.stats().since(&rx0);
        phase.device = DeviceCounts::read(&mut self.gvcp)?.since(&dev0);
        Ok((latency_us, closed_loop, phase))
    }

    /// Triggers whenever a frame buffer is free, for `seconds`.
    fn back_to_back(&mut self, seconds: f64) -> Result<Phase, BenchGigeError> {
        self.rx.drain()?;
        let (rx0, dev0) = (self.rx.stats(), DeviceCounts::read(&mut self.gvcp)?);
        let mut phase = Phase::default();
        let t0 = Instant::now();
        let (mut in_flight, mut last) = (0u32, t0);
        loop {
            if in_flight < self.in_flight && t0.elapsed().as_secs_f64() < seconds {
                self.gvcp.write_reg(self.trigger_register, 1)?;
                in_flight += 1;
                continue;
            }
            if in_flight == 0 {
                break;
            }
            match self.rx.receive_block(None) {
                Ok(b) => {
                    in_flight -= 1;
                    if b.complete() {
                        phase.frames += 1;
                        phase.blocks_differing += u64::from(self.differs());
                        last = b.trailer_at.unwrap_or_else(Instant::now);
                    }
                }
                Err(GigeClientError::Timeout(_)) => {
                    phase.blocks_never_came += u64::from(in_flight);
                    break;
                }
                Err(e) => return Err(e.into()),
            }
        }
        phase.seconds = (last - t0).as_secs_f64();
        phase.rx = self.rx.stats().since(&rx0);
        phase.device = DeviceCounts::read(&mut self.gvcp)?.since(&dev0);
        Ok(phase)
    }

    /// Free-running as fast as the device sends, for `seconds` after a
    /// first block; the acquisition stopped at the end.
    fn free_run(&mut self, seconds: f64) -> Result<Phase, BenchGigeError> {
        self.gvcp.set_enum("TriggerMode", "Off")?;
        self.gvcp.set_f64("AcquisitionFrameRate", FREE_RUN_RATE_HZ)?;
        self.rx.drain()?;
        let dev0 = DeviceCounts::read(&mut self.gvcp)?;
        let mut phase = Phase::default();
        self.gvcp.execute("AcquisitionStart")?;
        // The first block starts the window.
        let first = self.rx.receive_block(None)?;
        let (rx0, t0) = (self.rx.stats(), first.trailer_at.unwrap_or_else(Instant::now));
        let (mut last, mut next_heartbeat) = (t0, t0 + HEARTBEAT_PERIOD);
        while (Instant::now() - t0).as_secs_f64() < seconds {
            match self.rx.receive_block(None) {
                Ok(b) if b.complete() => {
                    phase.frames += 1;
                    phase.blocks_differing += u64::from(self.differs());
                    last = b.trailer_at.unwrap_or_else(Instant::now);
                }
                Ok(_) => {}
                Err(GigeClientError::Timeout(_)) => {
                    phase.blocks_never_came += 1;
                    break;
                }
                Err(e) => return Err(e.into()),
            }
            if Instant::now() >= next_heartbeat {
                self.gvcp.heartbeat()?;
                next_heartbeat += HEARTBEAT_PERIOD;
            }
        }
        // Before the stop: the tail cut off by it is no loss.
        phase.rx = self.rx.stats().since(&rx0);
        phase.seconds = (last - t0).as_secs_f64();
        self.gvcp.execute("AcquisitionStop")?;
        std::thread::sleep(Duration::from_millis(20));
        self.rx.drain()?;
        phase.device = DeviceCounts::read(&mut self.gvcp)?.since(&dev0);
        self.gvcp.set_enum("TriggerMode", "On")?;
        Ok(phase)
    }

    /// The kernel's figure for the stream socket's receive buffer.
    pub(crate) fn rcvbuf_bytes(&self) -> usize {
        self.rx.rcvbuf_bytes()
    }

    /// Gives the privilege back.
    pub(crate) fn close(mut self) -> Result<(), BenchGigeError> {
        Ok(self.gvcp.release_control()?)
    }
}

/// The device's power-up gate for `source` (the table's defaults, or the
/// scene's own gate) and the source's image for it in `format`.
pub(crate) fn reference_image(source: &mut dyn FrameSource, format: PixelFormat) -> Result<(GateSpec, Vec<u8>), BenchGigeError> {
    let gate = source.default_gate().unwrap_or(Settings::new(source.default_analyzer()).gate);
    let mut image = vec![0u8; source.payload_len(format)];
    let analyzer = source.default_analyzer();
    source.render_frame(&gate, &analyzer, 0, format, &mut image)?;
    Ok((gate, image))
}

/// The pixel format named `name` (an entry of PixelFormat).
fn pixel_format(name: &str) -> Result<PixelFormat, String> {
    let f = table().by_name("PixelFormat").ok_or("the feature table has no PixelFormat")?;
    let names = || f.entries.iter().map(|e| e.name.as_str()).collect::<Vec<_>>().join(", ");
    f.entries
        .iter()
        .find(|e| e.name == name)
        .and_then(|e| pixel_format_from_code(e.value))
        .ok_or_else(|| format!("--format {name}: not a pixel format ({})", names()))
}

/// `--gige` (127.0.0.1), `--gige=IP` (a free port there) or `--gige=IP:PORT`.
fn parse_gige(target: &str) -> Result<(Ipv4Addr, Option<u16>), String> {
    let t = target.trim();
    if t.is_empty() {
        return Ok((Ipv4Addr::LOCALHOST, None));
    }
    let cfg = parse_target(Some(t)).map_err(|e| format!("--gige={t}: {e}"))?;
    Ok((cfg.ip, t.contains(':').then_some(cfg.port)))
}

/// A rig with a GigE link (all roles) on `ip`:`port` (a free port if
/// none) serving `source`; the device's GVCP address.
pub(crate) fn start_device(source: Box<dyn FrameSource>, ip: Ipv4Addr, port: Option<u16>) -> Result<(RigThread, SocketAddr), BenchGigeError> {
    let port = match port {
        Some(p) => p,
        // Asked of the system, then given back for the link to take.
        None => UdpSocket::bind((ip, 0)).and_then(|s| s.local_addr()).map_err(|e| BenchGigeError::Setup(format!("no free UDP port on {ip}: {e}")))?.port(),
    };
    let cfg = RigConfig::default();
    let send_timeout = cfg.server.send_timeout;
    let mut rig = Rig::new(vec![source], cfg)?;
    let link = LinkSpec::parse(&format!("gige:{ip}:{port}")).map_err(|e| BenchGigeError::Setup(e.to_string()))?;
    spec::open(&mut rig, &link, send_timeout)?;
    let rig = RigThread::spawn(rig).map_err(BenchGigeError::Setup)?;
    Ok((rig, SocketAddr::from((ip, port))))
}

/// Runs the whole bench on a device serving `source`.
pub(crate) fn run(source: Box<dyn FrameSource>, ip: Ipv4Addr, port: Option<u16>, plan: &Plan) -> Result<(Vec<PacketSizeFigures>, usize, SocketAddr), BenchGigeError> {
    let mut source = source;
    let format = pixel_format(&plan.format).map_err(BenchGigeError::Setup)?;
    let (gate, reference) = reference_image(source.as_mut(), format)?;
    let (rig, device) = start_device(source, ip, port)?;
    let result = measure_all(device, ip, plan, &gate, reference);
    let stopped = rig.stop().map_err(BenchGigeError::Setup);
    let (figures, rcvbuf) = result?;
    stopped?;
    Ok((figures, rcvbuf, device))
}

/// The host's part of [`run`]: every packet size of the plan in turn;
/// the figures and the host's receive buffer.
fn measure_all(device: SocketAddr, ip: Ipv4Addr, plan: &Plan, gate: &GateSpec, reference: Vec<u8>) -> Result<(Vec<PacketSizeFigures>, usize), BenchGigeError> {
    let mut host = Host::connect(device, ip, &plan.format, gate, reference)?;
    let mut figures = Vec::with_capacity(plan.packet_sizes.len());
    for &size in &plan.packet_sizes {
        eprintln!("GigE packet size {size} ...");
        figures.push(host.measure(size, plan)?);
    }
    let rcvbuf = host.rcvbuf_bytes();
    host.close()?;
    Ok((figures, rcvbuf))
}

pub(crate) fn bench_gige(args: &BenchLinkArgs, target: &str) -> Result<(), ExitCode> {
    let usage = |e: String| {
        eprintln!("error: {e}");
        ExitCode::from(2)
    };
    let (ip, port) = parse_gige(target).map_err(usage)?;
    pixel_format(&args.format).map_err(usage)?;
    if !(args.seconds.is_finite() && args.seconds > 0.0) {
        return Err(usage(format!("--seconds {}: a duration > 0", args.seconds)));
    }
    let packet_sizes = if args.gige_packet.is_empty() { vec![DEFAULT_PACKET_SIZE] } else { args.gige_packet.clone() };
    let source = bench_source(args)?;
    let (w, h, name) = (source.width(), source.height(), source.name().to_string());
    let plan = Plan { format: args.format.clone(), packet_sizes, frames: args.frames, warmup: WARMUP_TRIGGERS, seconds: args.seconds };
    let (figures, rcvbuf, device) = run(source, ip, port, &plan).map_err(|e| {
        eprintln!("error: {e}");
        ExitCode::from(1)
    })?;
    let cpu = cpu_model();
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let payload = figures.first().map_or(0, |f| f.payload_len);
    if args.json {
        let sizes: Vec<_> = figures.iter().map(figures_json).collect();
        let report = serde_json::json!({
            "link": format!("gige:{device}"),
            "source": name,
            "width": w, "height": h, "pixel_format": args.format, "payload_bytes": payload,
            "cpu": cpu,
            "cores": cores,
            "host_rcvbuf_bytes": rcvbuf,
            "line_bytes_per_s": LINE_BYTES_PER_S,
            "packet_sizes": sizes,
        });
        println!("{}", serde_json::to_string_pretty(&report).expect("json"));
        return Ok(());
    }
    println!("link benchmark over GigE Vision, loopback {device}: {name}, {w}x{h} {} ({payload} B/frame), CPU {cpu}, {cores} cores; host SO_RCVBUF {rcvbuf} B (the kernel's figure)", args.format);
    for f in &figures {
        print_figures(f);
    }
    Ok(())
}

fn figures_json(f: &PacketSizeFigures) -> serde_json::Value {
    let (p, l) = (f.payload_len, f.line_frames_per_s);
    serde_json::json!({
        "packet_size": f.packet_size,
        "packets_per_frame": f.packets_per_frame,
        "payload_bytes_per_packet": gvsp::data_per_packet(f.packet_size as usize),
        "wire_bytes_per_frame_1gbe": f.wire_bytes_per_frame,
        "line_frames_per_s_1gbe": l,
        "line_payload_mb_per_s_1gbe": l * p as f64 / 1e6,
        "latency_frames": f.latency_us.len(),
        "latency_us_median": percentile(&f.latency_us, 0.5),
        "latency_us_p99": percentile(&f.latency_us, 0.99),
        "latency_us_max": f.latency_us.last().copied().unwrap_or(f64::NAN),
        "closed_loop_frames_per_s": f.closed_loop_frames_per_s,
        "triggered": f.triggered.json(p, l),
        "back_to_back": f.back_to_back.json(p, l),
        "free_run": f.free_run.json(p, l),
    })
}

fn print_figures(f: &PacketSizeFigures) {
    let mb = |fps: f64| fps * f.payload_len as f64 / 1e6;
    let l = f.line_frames_per_s;
    println!(
        "packet size {} B: {} packets a frame ({} payload of up to {} B, leader, trailer); {} B a frame on a 1 Gbit/s wire (headers and Ethernet framing in): at most {l:.0} frames/s, {:.1} MB/s of pixels",
        f.packet_size,
        f.packets_per_frame,
        f.packets_per_frame - 2,
        gvsp::data_per_packet(f.packet_size as usize),
        f.wire_bytes_per_frame,
        mb(l)
    );
    println!(
        "  TriggerSoftware to trailer ({} triggers, exposure and readout 0): median {:.1} us, p99 {:.1} us, max {:.1} us; closed loop {:.0} frames/s ({:.2} × 1 GbE); {}",
        f.latency_us.len(),
        percentile(&f.latency_us, 0.5),
        percentile(&f.latency_us, 0.99),
        f.latency_us.last().copied().unwrap_or(f64::NAN),
        f.closed_loop_frames_per_s,
        f.closed_loop_frames_per_s / l,
        f.triggered.losses()
    );
    for (what, p) in [("back-to-back triggers (a frame buffer free)", &f.back_to_back), ("free-running (AcquisitionFrameRate 100000)", &f.free_run)] {
        let fps = p.frames_per_s();
        println!("  {what}, {:.1} s: {fps:.0} frames/s, {:.1} MB/s of pixels, {:.2} × 1 GbE; {}", p.seconds, mb(fps), fps / l, p.losses());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use undique::server::TestPattern;

    #[test]
    fn a_frame_on_the_wire() {
        // 22 full payload packets of 1464 B and one of 560: 22 × 1538 + 634,
        // a leader of 72 + 38 and a trailer padded to 46 + 38.
        assert_eq!(wire_bytes_per_frame(32_768, 1500), (25, 22 * 1538 + 634 + 110 + 84));
        assert_eq!(wire_bytes_per_frame(32_768, 8192), (7, 4 * 8230 + (8 + 144 + 28 + 38) + 110 + 84));
        assert_eq!(wire_bytes_per_frame(2 * 1464, 1500), (4, 2 * 1538 + 110 + 84));
    }

    #[test]
    fn bad_targets_and_formats_are_named() {
        assert_eq!(parse_gige(""), Ok((Ipv4Addr::LOCALHOST, None)));
        assert_eq!(parse_gige("127.0.0.2"), Ok((Ipv4Addr::new(127, 0, 0, 2), None)));
        assert_eq!(parse_gige("127.0.0.1:4000"), Ok((Ipv4Addr::LOCALHOST, Some(4000))));
        assert!(parse_gige("localhost").unwrap_err().contains("not an IPv4 address"));
        assert!(parse_gige("127.0.0.1:99999").unwrap_err().contains("not a UDP port"));
        assert_eq!(pixel_format("Mono16"), Ok(PixelFormat::Mono16));
        assert!(pixel_format("Mono17").unwrap_err().contains("Mono16"));
    }

    /// The bench's own path, briefly: every block whole and the source's.
    #[test]
    fn the_bench_loses_nothing_and_delivers_the_source() {
        let plan = Plan { format: "Mono16".into(), packet_sizes: vec![1500, 8192], frames: 20, warmup: 2, seconds: 0.2 };
        let (figures, _, _) = run(Box::new(TestPattern::new(128, 128)), Ipv4Addr::LOCALHOST, None, &plan).unwrap();
        assert_eq!(figures.len(), 2);
        for f in &figures {
            assert_eq!(f.packets_per_frame, if f.packet_size == 1500 { 25 } else { 7 });
            assert_eq!(f.latency_us.len(), 20, "{f:?}");
            for (what, p) in [("triggered", &f.triggered), ("back to back", &f.back_to_back)] {
                assert!(p.lossless(), "{} B, {what}: {}", f.packet_size, p.losses());
                assert!(p.frames > 0);
                assert_eq!(p.rx.blocks_complete, p.frames);
                assert_eq!(p.device.frames_sent, p.frames as i64, "{what}: every frame the device sent came whole");
            }
            assert_eq!(f.triggered.frames, 22);
            // UDP has no flow control: a loaded machine may lose packets when
            // free-running, which the figures say; what came must be right.
            let r = &f.free_run;
            assert!(r.frames > 0 && r.blocks_differing == 0 && r.rx.packets_malformed == 0, "{r:?}");
        }
    }
}
