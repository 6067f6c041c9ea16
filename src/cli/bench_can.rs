//! `undique bench-link --can BUS`: the rig of a receiver-software bench,
//! measured. A timing controller on the CAN bus sends GateTriggers, the
//! device (a [`Rig`] with a CAN link, trigger+status, and a pty,
//! control+frames+status) takes a frame for each and sends it on the pty,
//! where a [`Client`] decodes it.
//!
//! * **Latency**: one GateTrigger at a time, from its arrival on the bus to
//!   the decoding of the last byte of its frame on the pty. On the mock bus
//!   the arrival is the end of the trigger's frame time on the bus (when
//!   every other node receives it, from the bus's virtual clock); on
//!   SocketCAN it is the instant just before the controller's `send` (vcan
//!   delivers the frame to the other sockets inside that call; on a real
//!   controller the figure also holds the frame's time on the wire). The
//!   controller waits for the device's FrameStats of each trigger before it
//!   sends the next, so the next trigger finds the bus idle (except for the
//!   periodic Heartbeat and Counters).
//! * **Sustained CAN rate**: the controller floods GateTriggers for
//!   `--seconds`; a third node counts the frames it receives. The rig of
//!   this part has its CAN link with the trigger role only, so the bus
//!   carries the controller's frames alone (with the status role, the
//!   device's FrameReady/FrameStats lose every arbitration against the
//!   flood of lower ids and starve the device thread, which measures the
//!   starvation rather than the bus). On the mock bus (timed) the figure is
//!   set against the theoretical `bit_rate / wire_bits` of the frame.
//!
//! Timing lives here only; tests never assert on it.

use crate::cli::serve::{bench_source, cpu_model, percentile, BenchLinkArgs};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use undique::client::{Client, ReceivedFrame};
use undique::link::can::mock::{MockBus, MockBusConfig, MockNode};
use undique::link::can::{CanError, CanEvent, CanFrame, CanInterface};
use undique::link::PtyLink;
use undique::protocol::can::{CanIdPlan, CanRequest, CanStatus};
use undique::protocol::message::frame_flags;
use undique::protocol::EventKind;
use undique::server::rig::spec::{self, LinkSpec};
use undique::server::rig::{Rig, RigConfig, RigStats, Roles};

/// Which bus the benchmark runs on.
#[derive(Clone, Debug, PartialEq)]
enum BusChoice {
    /// The in-memory bus, timed, at each of these bit rates.
    Mock(Vec<u32>),
    /// A SocketCAN interface.
    Socket(String),
}

fn parse_rate(s: &str) -> Option<u32> {
    let s = s.trim();
    let (num, mult) = match s.char_indices().last() {
        Some((i, 'k' | 'K')) => (&s[..i], 1_000.0),
        Some((i, 'M' | 'm')) => (&s[..i], 1_000_000.0),
        _ => (s, 1.0),
    };
    let v = num.parse::<f64>().ok()? * mult;
    (v.is_finite() && (1_000.0..=10_000_000.0).contains(&v) && v.fract() == 0.0).then_some(v as u32)
}

fn parse_bus(s: &str) -> Result<BusChoice, String> {
    if s == "mock" {
        return Ok(BusChoice::Mock(vec![500_000, 1_000_000]));
    }
    if let Some(rest) = s.strip_prefix("mock:") {
        let rates = rest.split(',').map(|r| parse_rate(r).ok_or_else(|| format!("--can {s}: `{r}` is not a bit rate (1000..=10M bit/s, e.g. 500000, 500k, 1M)")));
        return rates.collect::<Result<Vec<_>, _>>().map(BusChoice::Mock);
    }
    if s.is_empty() || s.starts_with("mock") || s.contains(['/', ' ']) {
        return Err(format!("--can takes mock, mock:BITRATE or a SocketCAN interface name, not `{s}`"));
    }
    Ok(BusChoice::Socket(s.to_string()))
}

/// The timing controller's node.
enum Controller {
    Mock(MockNode),
    Socket(Box<dyn CanInterface>),
}

impl Controller {
    fn can(&mut self) -> &mut dyn CanInterface {
        match self {
            Controller::Mock(n) => n,
            Controller::Socket(s) => s.as_mut(),
        }
    }

    /// When the frame sent last (its `send` started at `before_send`) reached the other nodes.
    fn arrival(&self, before_send: Instant) -> Instant {
        match self {
            Controller::Mock(n) => n.last_transmitted_at().unwrap_or(before_send),
            Controller::Socket(_) => before_send,
        }
    }
}

struct Nodes {
    device: Box<dyn CanInterface>,
    controller: Controller,
    monitor: Option<Box<dyn CanInterface>>,
}

fn open_nodes(bus: &BusChoice, bit_rate: Option<u32>, monitor: bool) -> Result<Nodes, String> {
    match bus {
        BusChoice::Mock(_) => {
            let bus = MockBus::new(MockBusConfig { bit_rate, ..MockBusConfig::default() });
            let device = Box::new(bus.node("emulator"));
            let controller = Controller::Mock(bus.node("controller"));
            let monitor = monitor.then(|| Box::new(bus.node("monitor")) as Box<dyn CanInterface>);
            Ok(Nodes { device, controller, monitor })
        }
        BusChoice::Socket(iface) => {
            let open = || open_socketcan(iface).map_err(|e| format!("CAN interface {iface}: {e}"));
            let device = open()?;
            let controller = Controller::Socket(open()?);
            let monitor = if monitor { Some(open()?) } else { None };
            Ok(Nodes { device, controller, monitor })
        }
    }
}

#[cfg(target_os = "linux")]
fn open_socketcan(iface: &str) -> Result<Box<dyn CanInterface>, CanError> {
    Ok(Box::new(undique::link::can::socketcan::SocketCanInterface::open(iface, false)?))
}

#[cfg(not(target_os = "linux"))]
fn open_socketcan(_iface: &str) -> Result<Box<dyn CanInterface>, CanError> {
    Err(CanError::Other("SocketCAN exists on Linux only".into()))
}

/// A rig serving on its own thread; [`RigThread::stop`] gives its counters.
pub(crate) struct RigThread {
    stop: Arc<AtomicBool>,
    handle: JoinHandle<Rig>,
}

impl RigThread {
    /// Runs `rig` (its links open) on a thread of its own.
    pub(crate) fn spawn(mut rig: Rig) -> Result<RigThread, String> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let handle = std::thread::Builder::new()
            .name("undique-rig".into())
            .spawn(move || {
                let _ = rig.run(&flag);
                rig
            })
            .map_err(|e| e.to_string())?;
        Ok(RigThread { stop, handle })
    }

    pub(crate) fn stop(self) -> Result<RigStats, String> {
        self.stop.store(true, Ordering::Relaxed);
        self.handle.join().map(|rig| rig.stats()).map_err(|_| "the rig thread panicked".to_string())
    }
}

/// A rig with the pty (control+frames+status) and a CAN link with `can_roles` on `device`.
fn start_rig(args: &BenchLinkArgs, device: Box<dyn CanInterface>, can_roles: Roles, can_name: &str) -> Result<(RigThread, PathBuf), String> {
    let source = bench_source(args).map_err(|_| "no frame source".to_string())?;
    let cfg = RigConfig::default();
    let send_timeout = cfg.server.send_timeout;
    let mut rig = Rig::new(vec![source], cfg).map_err(|e| e.to_string())?;
    let pty = PtyLink::open().map_err(|e| e.to_string())?;
    let path = pty.path().to_path_buf();
    spec::add_stream(&mut rig, "pty", Roles::CONTROL | Roles::FRAMES | Roles::STATUS, Box::new(pty), send_timeout).map_err(|e| e.to_string())?;
    let mut can = LinkSpec::parse("can:bench").expect("a valid spec");
    can.roles = can_roles;
    spec::add_can(&mut rig, can_name, &can, device).map_err(|e| e.to_string())?;
    Ok((RigThread::spawn(rig)?, path))
}

type PtyClient = Client<serialport::TTYPort>;

/// Opens the pty, arms triggered acquisition with exposure and readout 0; returns the payload size.
fn open_client(path: &std::path::Path, format: &str) -> Result<(PtyClient, i64), String> {
    let e = |e: undique::client::ClientError| e.to_string();
    let mut c = Client::open_serial(&path.to_string_lossy()).map_err(e)?;
    c.arm_triggered(format).map_err(e)?;
    c.set("ExposureTime", "0").map_err(e)?;
    c.set("UndReadoutTime", "0").map_err(e)?;
    let payload = c.get("PayloadSize").map_err(e)?.as_i64().unwrap_or(0);
    Ok((c, payload))
}

fn gate_trigger(plan: &CanIdPlan, i: u32) -> CanFrame {
    let t = CanRequest::GateTrigger { gate_id: (i % 4096) as u16, delay_ps: 1000 * (i as u64 % 16), width_ps: 2000 };
    t.emit(plan).expect("the default plan's GateTrigger")
}

/// Waits for the frame of the CAN trigger with `gate_id`; an Overtrigger
/// or Error event about it ends the wait with an error.
fn wait_frame(c: &mut PtyClient, gate_id: u32, timeout: Duration) -> Result<ReceivedFrame, String> {
    let deadline = Instant::now() + timeout;
    loop {
        while let Some(f) = c.try_frame() {
            if f.header.gate_id == gate_id && f.header.flags & frame_flags::TRIGGER_EXTERNAL != 0 {
                return Ok(f);
            }
            c.recycle(f);
        }
        for e in c.take_events() {
            let bad = e.kind == EventKind::Overtrigger as u16 || e.kind == EventKind::Error as u16 || e.kind == EventKind::FrameDropped as u16;
            if bad && e.gate_id == gate_id {
                return Err(format!("the trigger of gate {gate_id} gave event kind {} code {}", e.kind, e.code));
            }
        }
        if Instant::now() >= deadline {
            return Err(format!("no frame for the CAN trigger of gate {gate_id} within {timeout:?}"));
        }
        c.poll().map_err(|e| e.to_string())?;
    }
}

/// The controller waits for the FrameStats of gate `gate_id` (what a timing
/// controller does before the next trigger), reading past other status.
fn wait_frame_stats(ctl: &mut Controller, plan: &CanIdPlan, gate_id: u16, timeout: Duration) -> Result<(), String> {
    let deadline = Instant::now() + timeout;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(format!("no FrameStats for gate {gate_id} on CAN within {timeout:?}"));
        }
        match ctl.can().recv(left) {
            Ok(Some(CanEvent::Frame(f))) => match CanStatus::parse(plan, &f) {
                Some(CanStatus::FrameStats(s)) if s.gate_id == gate_id as u32 => return Ok(()),
                Some(CanStatus::Event(e)) if e.gate_id == gate_id as u32 => {
                    return Err(format!("DeviceEvent kind {} code {} for gate {gate_id}", e.kind, e.code));
                }
                _ => {}
            },
            Ok(_) => {}
            Err(e) => return Err(format!("CAN: {e}")),
        }
    }
}

#[derive(Default)]
struct Latency {
    us: Vec<f64>,
    closed_loop_per_s: f64,
    overtriggers: u64,
    frames_dropped: u64,
}

fn latency(args: &BusArgs<'_>, bit_rate: Option<u32>) -> Result<(Latency, i64), String> {
    let nodes = open_nodes(args.bus, bit_rate, false)?;
    let mut ctl = nodes.controller;
    let (rig, path) = start_rig(args.cli, nodes.device, Roles::TRIGGER | Roles::STATUS, &args.can_name)?;
    let (mut c, payload) = open_client(&path, &args.cli.format)?;
    let plan = CanIdPlan::default();
    let warm = 50u32;
    let total = args.cli.frames + warm;
    let mut us = Vec::with_capacity(args.cli.frames as usize);
    let t_all = Instant::now();
    for i in 0..total {
        let frame = gate_trigger(&plan, i);
        let gate_id = (i % 4096) as u16;
        let before = Instant::now();
        ctl.can().send(&frame, Duration::from_secs(1)).map_err(|e| format!("CAN send: {e}"))?;
        let f = wait_frame(&mut c, gate_id as u32, Duration::from_secs(5))?;
        let done = f.completed_at.unwrap_or_else(Instant::now);
        let arrived = ctl.arrival(before);
        if i >= warm {
            us.push(done.saturating_duration_since(arrived).as_secs_f64() * 1e6);
        }
        c.recycle(f);
        wait_frame_stats(&mut ctl, &plan, gate_id, Duration::from_secs(2))?;
    }
    let closed_loop_per_s = total as f64 / t_all.elapsed().as_secs_f64();
    us.sort_by(|a, b| a.total_cmp(b));
    drop(c);
    let stats = rig.stop()?;
    Ok((Latency { us, closed_loop_per_s, overtriggers: stats.device.overtriggers, frames_dropped: stats.device.frames_dropped }, payload))
}

#[derive(Default)]
struct Flood {
    seconds: f64,
    wire_bits: u32,
    sent: u64,
    bus_frames: u64,
    bus_frames_per_s: f64,
    device_triggers_per_s: f64,
    pty_frames_per_s: f64,
    overtriggers: u64,
    frames_dropped: u64,
    device_bus_errors: u64,
}

fn counters(c: &mut PtyClient) -> Result<[i64; 3], String> {
    let mut out = [0; 3];
    for (o, name) in out.iter_mut().zip(["UndFramesSent", "UndFramesDroppedCount", "UndOvertriggerCount"]) {
        *o = c.get(name).map_err(|e| e.to_string())?.as_i64().unwrap_or(0);
    }
    Ok(out)
}

fn flood(args: &BusArgs<'_>, bit_rate: Option<u32>) -> Result<Flood, String> {
    let nodes = open_nodes(args.bus, bit_rate, true)?;
    let (rig, path) = start_rig(args.cli, nodes.device, Roles::TRIGGER, &args.can_name)?;
    let (mut c, _) = open_client(&path, &args.cli.format)?;
    let plan = CanIdPlan::default();
    let wire_bits = gate_trigger(&plan, 0).wire_bits();
    let stop = Arc::new(AtomicBool::new(false));
    let measuring = Arc::new(AtomicBool::new(false));

    let mut ctl = nodes.controller;
    let flag = stop.clone();
    let sender = std::thread::Builder::new()
        .name("bench-can-controller".into())
        .spawn(move || -> Result<u64, String> {
            let mut sent = 0u64;
            let mut i = 0u32;
            let mut frame = gate_trigger(&plan, i);
            while !flag.load(Ordering::Relaxed) {
                match ctl.can().send(&frame, Duration::from_millis(50)) {
                    Ok(()) => {
                        sent += 1;
                        i = i.wrapping_add(1);
                        frame = gate_trigger(&plan, i);
                    }
                    Err(CanError::Timeout) => {}
                    Err(e) => return Err(format!("CAN send: {e}")),
                }
                // Read (and drop) whatever comes back, so the controller's queue never overflows.
                while let Ok(Some(_)) = ctl.can().recv(Duration::ZERO) {}
            }
            Ok(sent)
        })
        .map_err(|e| e.to_string())?;
    let mut mon = nodes.monitor.expect("a monitor node");
    let (flag, meas) = (stop.clone(), measuring.clone());
    let monitor = std::thread::Builder::new()
        .name("bench-can-monitor".into())
        .spawn(move || {
            let (mut n, mut first, mut last) = (0u64, None, None);
            while !flag.load(Ordering::Relaxed) {
                if let Ok(Some(CanEvent::Frame(_))) = mon.recv(Duration::from_millis(10)) {
                    if meas.load(Ordering::Relaxed) {
                        let t = Instant::now();
                        n += 1;
                        first.get_or_insert(t);
                        last = Some(t);
                    }
                }
            }
            (n, first, last)
        })
        .map_err(|e| e.to_string())?;

    // Warm-up, then the measured window.
    let mut pty_frames = 0u64;
    let mut read_for = |c: &mut PtyClient, d: Duration, count: bool| -> Result<(), String> {
        let end = Instant::now() + d;
        while Instant::now() < end {
            c.poll().map_err(|e| e.to_string())?;
            while let Some(f) = c.try_frame() {
                if count {
                    pty_frames += 1;
                }
                c.recycle(f);
            }
            c.take_events();
        }
        Ok(())
    };
    read_for(&mut c, Duration::from_millis(500), false)?;
    let before = counters(&mut c)?;
    measuring.store(true, Ordering::Relaxed);
    let t0 = Instant::now();
    read_for(&mut c, Duration::from_secs_f64(args.cli.seconds), true)?;
    let secs = t0.elapsed().as_secs_f64();
    measuring.store(false, Ordering::Relaxed);
    let after = counters(&mut c)?;
    stop.store(true, Ordering::Relaxed);
    let sent = sender.join().map_err(|_| "the controller thread panicked".to_string())??;
    let (n, first, last) = monitor.join().map_err(|_| "the monitor thread panicked".to_string())?;
    read_for(&mut c, Duration::from_millis(100), false)?;
    drop(c);
    let stats = rig.stop()?;
    let bus_frames_per_s = match (first, last) {
        (Some(a), Some(b)) if n > 1 && b > a => (n - 1) as f64 / (b - a).as_secs_f64(),
        _ => 0.0,
    };
    let delta: i64 = after.iter().zip(before.iter()).map(|(a, b)| a - b).sum();
    Ok(Flood {
        seconds: secs,
        wire_bits,
        sent,
        bus_frames: n,
        bus_frames_per_s,
        device_triggers_per_s: delta as f64 / secs,
        pty_frames_per_s: pty_frames as f64 / secs,
        overtriggers: stats.device.overtriggers,
        frames_dropped: stats.device.frames_dropped,
        device_bus_errors: stats.links.iter().map(|l| l.bus_errors).sum(),
    })
}

struct BusArgs<'a> {
    cli: &'a BenchLinkArgs,
    bus: &'a BusChoice,
    can_name: String,
}

pub(crate) fn bench_can(args: &BenchLinkArgs) -> Result<(), ExitCode> {
    let bus = parse_bus(args.can.as_deref().unwrap_or("mock")).map_err(|e| {
        eprintln!("error: {e}");
        ExitCode::from(2)
    })?;
    let fail = |e: String| {
        eprintln!("error: {e}");
        ExitCode::from(1)
    };
    let source = bench_source(args)?;
    let (w, h, name) = (source.width(), source.height(), source.name().to_string());
    drop(source);
    let (rates, bus_name): (Vec<Option<u32>>, String) = match &bus {
        BusChoice::Mock(r) => (r.iter().map(|&r| Some(r)).collect(), "mock".into()),
        BusChoice::Socket(i) => (vec![None], format!("socketcan:{i}")),
    };
    let ctx = BusArgs { cli: args, bus: &bus, can_name: format!("can:{bus_name}") };
    let cpu = cpu_model();
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let mut runs = Vec::new();
    let mut lines = Vec::new();
    let mut payload = 0;
    for rate in rates {
        let (lat, p) = latency(&ctx, rate).map_err(fail)?;
        payload = p;
        let fl = flood(&ctx, rate).map_err(fail)?;
        let theory = rate.map(|r| r as f64 / fl.wire_bits as f64);
        let ratio = theory.map(|t| fl.bus_frames_per_s / t);
        let (med, p99, max) = (percentile(&lat.us, 0.5), percentile(&lat.us, 0.99), lat.us.last().copied().unwrap_or(f64::NAN));
        runs.push(serde_json::json!({
            "bit_rate": rate,
            "latency_triggers": lat.us.len(),
            "latency_us_median": med,
            "latency_us_p99": p99,
            "latency_us_max": max,
            "latency_closed_loop_triggers_per_s": lat.closed_loop_per_s,
            "latency_overtriggers": lat.overtriggers,
            "latency_frames_dropped": lat.frames_dropped,
            "flood_seconds": fl.seconds,
            "flood_frame_wire_bits": fl.wire_bits,
            "flood_frames_sent": fl.sent,
            "flood_bus_frames": fl.bus_frames,
            "flood_bus_frames_per_s": fl.bus_frames_per_s,
            "flood_theoretical_frames_per_s": theory,
            "flood_ratio": ratio,
            "flood_device_triggers_per_s": fl.device_triggers_per_s,
            "flood_pty_frames_per_s": fl.pty_frames_per_s,
            "flood_overtriggers": fl.overtriggers,
            "flood_frames_dropped": fl.frames_dropped,
            "flood_device_bus_errors": fl.device_bus_errors,
        }));
        let rate_s = rate.map_or_else(|| "its own bit rate".to_string(), |r| format!("{} kbit/s", r / 1000));
        lines.push(format!(
            "{bus_name} at {rate_s}: CAN trigger arrival to last byte on the pty ({} triggers, exposure and readout 0): median {med:.1} us, p99 {p99:.1} us, max {max:.1} us; closed loop {:.0} triggers/s",
            lat.us.len(),
            lat.closed_loop_per_s
        ));
        let vs = match (theory, ratio) {
            (Some(t), Some(q)) => format!(" of a theoretical {t:.0} ({} bits a frame): {:.1} %", fl.wire_bits, q * 100.0),
            _ => String::new(),
        };
        lines.push(format!(
            "{bus_name} at {rate_s}: GateTrigger flood {:.1} s: {:.0} frames/s on the bus{vs}; device took {:.0} triggers/s, {:.0} frames/s on the pty, {} overtriggers, {} dropped, {} bus errors",
            fl.seconds, fl.bus_frames_per_s, fl.device_triggers_per_s, fl.pty_frames_per_s, fl.overtriggers, fl.frames_dropped, fl.device_bus_errors
        ));
    }
    let report = serde_json::json!({
        "link": "can+pty",
        "can": bus_name,
        "source": name,
        "width": w, "height": h, "pixel_format": args.format, "payload_bytes": payload,
        "cpu": cpu,
        "cores": cores,
        "runs": runs,
    });
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report).expect("json"));
    } else {
        println!("link benchmark, CAN triggers and a pty: {name}, {w}x{h} {} ({payload} B/frame), CPU {cpu}, {cores} cores", args.format);
        for l in lines {
            println!("{l}");
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bus_specs() {
        assert_eq!(parse_bus("mock"), Ok(BusChoice::Mock(vec![500_000, 1_000_000])));
        assert_eq!(parse_bus("mock:250k"), Ok(BusChoice::Mock(vec![250_000])));
        assert_eq!(parse_bus("mock:1M,125000"), Ok(BusChoice::Mock(vec![1_000_000, 125_000])));
        assert_eq!(parse_bus("vcan0"), Ok(BusChoice::Socket("vcan0".into())));
        assert!(parse_bus("mock:fast").is_err());
        assert!(parse_bus("mock:0").is_err());
        assert!(parse_bus("mocky").is_err());
    }
}
