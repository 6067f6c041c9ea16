//! `undique serve` and `undique bench-link`: the emulated camera on a link,
//! and the end-to-end benchmark of the link (trigger-to-last-byte latency,
//! sustained frames per second) over a pty; the other links' benchmarks
//! are `bench_*` beside it.

use clap::Args;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};
use undique::client::Client;
use undique::scene::{self, Scene};
use undique::sensor::{DetectorConfig, GateSpec, Percentile, Sensor};
use undique::server::harness::{spawn_loopback, spawn_pty};
use undique::server::rig::spec::{self, LinkSpec, RigFile};
use undique::server::rig::{Rig, RigConfig};
use undique::server::{FrameSource, SensorSource, ServerConfig, TestPattern};

#[derive(Args, Debug)]
pub struct ServeArgs {
    /// Scene file (TOML) [default: the embedded default scene].
    scene: Option<PathBuf>,

    /// More scenes to load; `UndSceneSelector` switches between them (0 = SCENE).
    #[arg(long = "also", value_name = "FILE")]
    also: Vec<PathBuf>,

    /// Serve the scenes of a library made by `undique library` (in its
    /// order; UndSceneSelector 0 is the first), with its photon count and
    /// seed, from its cache (LIB/cache unless --cache-dir).
    #[arg(long, value_name = "LIB", conflicts_with_all = ["scene", "also", "photons", "seed"])]
    library: Option<PathBuf>,

    /// A link, repeatable: `pty`, `loopback` (a built-in demo client),
    /// `can:IFACE[,fd][,ext][,base=0x100]`, `slcan:PORT@BAUD`, `slcan-device`,
    /// `isotp:IFACE`, `serial:PORT@BAUD[,8N1][,rtscts]`, `pty@BAUD`, `usb-gadget`, `usb-acm`, `gige[:IP[:PORT]]` (GigE Vision, 127.0.0.1:3956 by default), each with optional
    /// `,roles=control+trigger+frames+status` (docs/rig.md).
    #[arg(long, value_name = "SPEC")]
    link: Vec<String>,

    /// A rig file: the links and their roles (docs/rig.md); adds to --link.
    #[arg(long, value_name = "FILE")]
    rig: Option<PathBuf>,

    /// Period of the CAN heartbeat, ms.
    #[arg(long, value_name = "MS")]
    heartbeat_ms: Option<u64>,

    /// Photons to launch per scene, semi-analytic mode (`1e6`, `1_000_000` accepted).
    #[arg(long, short = 'n', value_name = "N", default_value = "1000000", value_parser = crate::parse_photons)]
    photons: u64,

    #[arg(long, short = 's', value_name = "S", default_value_t = 1)]
    seed: u64,

    /// Keep rendered scenes here and reuse them on the next start.
    #[arg(long, value_name = "DIR")]
    cache_dir: Option<PathBuf>,

    /// Noise-free frames (expected values).
    #[arg(long)]
    no_noise: bool,

    /// The ideal detector (one count per photon, 16 bits, no noise) instead of the default ICCD.
    #[arg(long)]
    ideal: bool,

    /// Power-up gain of the gain stage (UndIntensifierGain) for every scene,
    /// instead of the one chosen per scene so that the default gate's
    /// 99th-percentile pixel sits at 70 % of full scale.
    #[arg(long, value_name = "G", conflicts_with = "ideal")]
    intensifier_gain: Option<f64>,

    /// Device serial number reported by DeviceSerialNumber.
    #[arg(long, default_value = "UQ-0001")]
    serial: String,
}

#[derive(Args, Debug)]
pub struct BenchLinkArgs {
    /// Scene file [default: the embedded default scene].
    pub(crate) scene: Option<PathBuf>,

    /// Photons for the scene render (the figures do not depend on it).
    #[arg(long, short = 'n', default_value = "200000", value_parser = crate::parse_photons)]
    pub(crate) photons: u64,

    /// Use a synthetic test pattern of this size (e.g. 256x256) instead of a scene.
    #[arg(long, value_name = "WxH")]
    pub(crate) synthetic: Option<String>,

    /// Triggered frames timed for the latency.
    #[arg(long, default_value_t = 2000)]
    pub(crate) frames: u32,

    /// Seconds of free-running (with --can: of CAN flooding) for the sustained rate.
    #[arg(long, default_value_t = 3.0)]
    pub(crate) seconds: f64,

    #[arg(long, default_value = "Mono16")]
    pub(crate) format: String,

    #[arg(long, value_name = "DIR")]
    pub(crate) cache_dir: Option<PathBuf>,

    /// Trigger over CAN instead: a rig with a CAN link (trigger+status) and
    /// the pty (control+frames+status). `mock` (the in-memory bus, timed, at
    /// 500 kbit/s and 1 Mbit/s), `mock:BITRATE` (e.g. `mock:250k`), or a
    /// SocketCAN interface (`vcan0`, `can0`).
    #[arg(long, value_name = "BUS")]
    pub(crate) can: Option<String>,

    /// Pace the pty to these UART line rates (8N1) and compare each with
    /// the line's limit, e.g. `--baud 115200,921600,3000000`.
    #[arg(long, value_name = "BAUD", value_delimiter = ',', value_parser = clap::value_parser!(u32).range(1..))]
    pub(crate) baud: Vec<u32>,

    /// Over USB bulk instead: `mock` (the in-memory bulk pipe, 512-byte
    /// packets; `mock:64` for full speed), `gadget[:UDC]` (the FunctionFS
    /// gadget on a real or dummy UDC, with the rusb client on this machine)
    /// or `acm[:UDC]` (its CDC-ACM function, the client on /dev/ttyACM*).
    #[arg(long, value_name = "USB")]
    pub(crate) usb: Option<String>,

    /// Over GigE Vision instead: the rig's GigE link on IP[:PORT] (127.0.0.1
    /// and a free port by default, leaving a `serve --link gige` on 3956
    /// alone) and a GVCP/GVSP host in this process; figures against 1 GbE.
    #[arg(long, value_name = "IP[:PORT]", num_args = 0..=1, default_missing_value = "", require_equals = true,
          conflicts_with_all = ["can", "usb", "baud"])]
    pub(crate) gige: Option<String>,

    /// GigE packet sizes (GevSCPSPacketSize, the IP packet: 576 to 9000
    /// bytes), measured in turn, e.g. `1500,8192` (8192 needs jumbo frames
    /// on a real wire) [default: 1500].
    #[arg(long, value_name = "BYTES", value_delimiter = ',', requires = "gige",
          value_parser = clap::value_parser!(u32).range(576..=9000))]
    pub(crate) gige_packet: Vec<u32>,

    /// Print the figures as JSON.
    #[arg(long)]
    pub(crate) json: bool,
}

pub(crate) fn load_scene(path: &Option<PathBuf>) -> Result<Scene, ExitCode> {
    match path {
        Some(p) => scene::load_scene_file(p).map_err(|e| {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }),
        None => {
            eprintln!("using the embedded default scene");
            Ok(scene::default_scene())
        }
    }
}

/// Renders (or loads from the cache) and builds the sensor, with progress on stderr.
fn build_source(
    scene: &Scene,
    photons: u64,
    seed: u64,
    cache: Option<&PathBuf>,
    from_library: bool,
    detector: DetectorConfig,
) -> Result<SensorSource, ExitCode> {
    let last = AtomicU64::new(0);
    let t0 = Instant::now();
    let progress = |done: u64, total: u64| {
        let pct = done * 100 / total.max(1);
        if pct >= last.load(Ordering::Relaxed) + 10 || done == total {
            last.store(pct, Ordering::Relaxed);
            eprint!("\rrendering {}: {pct:3} % ({done}/{total} photons, {:.1} s)", scene.name, t0.elapsed().as_secs_f64());
        }
    };
    let result = match cache {
        Some(dir) => {
            // A cache hit says so instead of showing a render that did not happen.
            let path = undique::sensor::cache::cache_path(scene, photons, seed, dir);
            let (result, outcome) = match undique::sensor::cache::read_file(&path, &scene.hash, photons, seed) {
                Ok(r) => (Ok(r), undique::sensor::CacheOutcome::Hit),
                // A library's scenes are rendered by `library render`; one missing
                // here would otherwise be rendered now, at the library's photon count.
                Err(e) if from_library => {
                    eprintln!("error: {} is not in the library's cache ({}: {e}); run `undique library merge` first", scene.name, path.display());
                    return Err(ExitCode::from(2));
                }
                Err(_) => match undique::sensor::load_or_render_report(scene, photons, seed, dir, Some(&progress)) {
                    Ok((r, o)) => (Ok(r), o),
                    Err(e) => (Err(e.to_string()), undique::sensor::CacheOutcome::Rendered { write_error: None }),
                },
            };
            match &outcome {
                undique::sensor::CacheOutcome::Hit => eprint!("loaded {} from the cache ({})", scene.name, path.display()),
                undique::sensor::CacheOutcome::Rendered { write_error: Some(e) }
                | undique::sensor::CacheOutcome::Replaced { write_error: Some(e), .. } => {
                    eprint!("\nwarning: cannot write the scene cache in {}: {e}", dir.display())
                }
                _ => {}
            }
            result
        }
        None => {
            let mode = undique::engine::Mode::SemiAnalytic(undique::engine::ApertureSampling::Auto);
            let opts = undique::engine::RenderOptions { photons, seed, threads: None };
            undique::engine::render_with(scene, &opts, mode, &mut [], Some(&progress)).map_err(|e| e.to_string())
        }
    };
    eprintln!();
    let result = result.map_err(|e| {
        eprintln!("error: render failed: {e}");
        ExitCode::from(1)
    })?;
    let sensor = Sensor::try_new(scene, &result, detector).map_err(|e| {
        eprintln!("error: {e}");
        ExitCode::from(2)
    })?;
    Ok(SensorSource::new(scene, sensor))
}

/// A rig file is a few lines of TOML; anything larger is the wrong file.
const RIG_FILE_LIMIT: undique::scene::read::TextLimit = undique::scene::read::TextLimit {
    what: "rig file",
    purpose: "a rig file",
    why: "a rig file lists a few links (docs/rig.md): is this the right file?",
    limit_bytes: 1 << 20,
};

/// Fraction of full scale the chosen gain puts the default gate's
/// 99th-percentile pixel at: bright enough to use the converter, with room
/// for the brighter 1 % and for noise.
const AUTO_GAIN_TARGET: f64 = 0.7;

/// Sets the scene's power-up UndIntensifierGain, the given one or the one
/// [`Sensor::choose_gain`] finds, and says which on stderr.
fn set_power_up_gain(source: &mut SensorSource, fixed: Option<f64>) -> Result<(), ExitCode> {
    let f = undique::protocol::table().by_name("UndIntensifierGain").expect("UndIntensifierGain in the feature table");
    let (lo, hi) = f.float_range();
    let name = source.name().to_string();
    if let Some(g) = fixed {
        if !(lo..=hi).contains(&g) {
            eprintln!("error: --intensifier-gain {g} is outside {lo}..={hi} (UndIntensifierGain)");
            return Err(ExitCode::from(2));
        }
        let mut c = source.sensor.controls();
        c.detector.intensifier_gain = g;
        source.sensor.set_controls(&c).map_err(|e| {
            eprintln!("error: {e}");
            ExitCode::from(2)
        })?;
        eprintln!("scene {name}: UndIntensifierGain {g} (--intensifier-gain)");
        return Ok(());
    }
    let choice = source.sensor.choose_gain(AUTO_GAIN_TARGET, lo..=hi);
    let pct = 100.0 * choice.fraction_of_full_scale;
    let g = choice.gain;
    let gate = source.sensor.default_gate();
    let gate = format!("{} ns + {} ns", gate.delay_ps as f64 / 1000.0, gate.width_ps as f64 / 1000.0);
    let how = match choice.by {
        Percentile::P99 => format!("its 99th-percentile pixel in the default gate ({gate}) sits at {pct:.0} % of full scale"),
        Percentile::Brightest => format!("fewer than 1 % of its pixels see light in the default gate ({gate}); the brightest sits at {pct:.0} % of full scale"),
        Percentile::NoLight => format!("no pixel sees light in the default gate ({gate}); the gain is left at the detector's"),
    };
    let clamp = if choice.clamped && choice.by != Percentile::NoLight { " (the target is out of reach of the gain and filter)" } else { "" };
    let nd = if choice.neutral_density_od > 0.0 { format!(", UndNeutralDensity {:.2}", choice.neutral_density_od) } else { String::new() };
    eprintln!("scene {name}: UndIntensifierGain {}{nd}: {how}{clamp}", fmt_sig(g));
    Ok(())
}

/// `x` to 4 significant digits, without float noise (12.35, 0.01235, 1235).
fn fmt_sig(x: f64) -> String {
    if x == 0.0 || !x.is_finite() {
        return x.to_string();
    }
    let digits = (3 - x.abs().log10().floor() as i32).max(0) as usize;
    format!("{x:.digits$}")
}

pub fn run_serve(args: ServeArgs) -> ExitCode {
    match serve(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(code) => code,
    }
}

fn serve(args: ServeArgs) -> Result<(), ExitCode> {
    let mut detector = if args.ideal { DetectorConfig::ideal() } else { DetectorConfig::default() };
    if args.no_noise {
        detector.noise = false;
    }
    detector.seed = args.seed;
    let mut cfg = ServerConfig { serial: args.serial.clone(), ..ServerConfig::default() };
    let fail = |e: &dyn std::fmt::Display| {
        eprintln!("error: {e}");
        ExitCode::from(1)
    };
    // The links and the rig file are checked before any scene is rendered,
    // so that a typo in them does not wait for the renders.
    let loopback = args.link.len() == 1 && args.link[0] == "loopback" && args.rig.is_none();
    let mut rig_cfg = RigConfig::default();
    let mut specs = Vec::new();
    if let Some(path) = &args.rig {
        let text = undique::scene::read::read_text(path, RIG_FILE_LIMIT).map_err(|e| {
            eprintln!("error: {}: {e}", path.display());
            ExitCode::from(2)
        })?;
        let file = RigFile::parse(&path.display().to_string(), &text).map_err(|e| {
            eprintln!("error: {e}");
            ExitCode::from(2)
        })?;
        specs.extend(file.links);
        if let Some(h) = file.heartbeat {
            rig_cfg.heartbeat = h;
        }
        if let Some(s) = file.serial {
            cfg.serial = s;
        }
    }
    for l in args.link.iter().filter(|_| !loopback) {
        specs.push(LinkSpec::parse(l).map_err(|e| {
            eprintln!("error: {e}");
            ExitCode::from(2)
        })?);
    }
    if specs.is_empty() && !loopback {
        specs.push(LinkSpec::parse("pty").expect("the default link"));
    }
    if let Some(ms) = args.heartbeat_ms {
        if !(1..=60_000).contains(&ms) {
            eprintln!("error: --heartbeat-ms {ms} is outside 1..=60000");
            return Err(ExitCode::from(2));
        }
        rig_cfg.heartbeat = Duration::from_millis(ms);
    }
    let mut sources: Vec<Box<dyn FrameSource>> = Vec::new();
    let (mut paths, mut photons, mut seed, mut cache_dir) = (vec![args.scene.clone()], args.photons, args.seed, args.cache_dir.clone());
    paths.extend(args.also.iter().cloned().map(Some));
    let mut hashes = Vec::new();
    if let Some(lib) = &args.library {
        let m = super::library::read_manifest(lib).map_err(|e| {
            eprintln!("error: {e}");
            ExitCode::from(2)
        })?;
        paths = m.scenes.iter().map(|s| Some(lib.join(&s.file))).collect();
        hashes = m.scenes.iter().map(|s| s.hash.clone()).collect();
        (photons, seed) = (m.photons, m.seed);
        cache_dir = Some(cache_dir.unwrap_or_else(|| lib.join("cache")));
        eprintln!("library {}: {} scenes of {photons} photons, seed {seed}", m.name, m.scenes.len());
    }
    // Every scene is checked before any is rendered: a bad `--also` must
    // not wait for the renders of the scenes before it.
    let scenes = paths.iter().map(load_scene).collect::<Result<Vec<_>, _>>()?;
    for (scene, hash) in scenes.iter().zip(&hashes) {
        if &scene.hash != hash {
            eprintln!("error: scene `{}` changed since its library was planned (hash {} against {hash})", scene.name, scene.hash);
            return Err(ExitCode::from(2));
        }
    }
    for scene in &scenes {
        let mut source = build_source(scene, photons, seed, cache_dir.as_ref(), args.library.is_some(), detector.clone())?;
        if !args.ideal {
            set_power_up_gain(&mut source, args.intensifier_gain)?;
        }
        sources.push(Box::new(source));
    }
    if loopback {
        return loopback_demo(sources, cfg);
    }
    let send_timeout = cfg.send_timeout;
    rig_cfg.server = cfg;
    let mut rig = Rig::new(sources, rig_cfg).map_err(|e| fail(&e))?;
    let mut out = std::io::stdout().lock();
    for spec in &specs {
        let opened = spec::open(&mut rig, spec, send_timeout).map_err(|e| fail(&e))?;
        if let Some(a) = &opened.announce {
            let _ = writeln!(out, "{a}");
        }
        eprintln!("link {} ({})", opened.name, spec.roles);
    }
    let _ = writeln!(out, "ready");
    let _ = out.flush();
    drop(out);
    eprintln!("serving on {} link(s); stop with Ctrl-C", specs.len());
    let stop = AtomicBool::new(false);
    rig.run(&stop).map_err(|e| fail(&e))
}

/// `--link loopback`: an in-process client that identifies the device,
/// sweeps a few gates and reports.
fn loopback_demo(sources: Vec<Box<dyn FrameSource>>, cfg: ServerConfig) -> Result<(), ExitCode> {
    let fail = |e: &dyn std::fmt::Display| {
        eprintln!("error: {e}");
        ExitCode::from(1)
    };
    let (server, end) = spawn_loopback(sources, cfg).map_err(|e| fail(&e))?;
    let mut end = end;
    end.io_timeout = Duration::from_millis(5);
    let mut c = Client::new(end);
    let id = c.identify().map_err(|e| fail(&e))?;
    println!("loopback: {} {} (serial {}, firmware {}), protocol {}.{}, {}x{} px, {} scene(s)",
        id.vendor, id.model, id.serial, id.firmware, id.version.0, id.version.1, id.width, id.height, id.scene_count);
    c.arm_triggered("Mono16").map_err(|e| fail(&e))?;
    let t0 = Instant::now();
    let steps = 8u32;
    let mut sums = Vec::new();
    c.sweep(0, 14_000, steps, 2_000, |f| {
        let sum: u64 = f.data.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]]) as u64).sum();
        sums.push((f.header.frame_id, f.header.gate.delay_ps, f.header.timestamp_ns, sum));
        Ok(())
    })
    .map_err(|e| fail(&e))?;
    for (id, d, ts, sum) in &sums {
        println!("frame {id:3}  gate {:6.2} ns + 2.00 ns  t = {:10} ns  sum of counts {sum}", *d as f64 / 1000.0, ts);
    }
    println!("{} frames in {:.2} ms", sums.len(), t0.elapsed().as_secs_f64() * 1e3);
    drop(c);
    let stats = server.stop().map_err(|e| fail(&e))?;
    println!("server: {} frames sent, {} dropped, {} overtriggers", stats.frames_sent, stats.frames_dropped, stats.overtriggers);
    Ok(())
}

pub(crate) fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i]
}

pub fn run_bench_link(args: BenchLinkArgs) -> ExitCode {
    match bench_link(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(code) => code,
    }
}

/// The frame source of a link benchmark: `--synthetic WxH` or the scene.
pub(crate) fn bench_source(args: &BenchLinkArgs) -> Result<Box<dyn FrameSource>, ExitCode> {
    Ok(match &args.synthetic {
        Some(s) => {
            let (w, h) = s.split_once(['x', 'X']).and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?))).ok_or_else(|| {
                eprintln!("error: --synthetic takes WxH, e.g. 64x64");
                ExitCode::from(2)
            })?;
            Box::new(TestPattern::new(w, h))
        }
        None => {
            let scene = load_scene(&args.scene)?;
            let det = DetectorConfig { noise: false, ..DetectorConfig::default() };
            Box::new(build_source(&scene, args.photons, 1, args.cache_dir.as_ref(), false, det)?)
        }
    })
}

/// The CPU model as /proc/cpuinfo names it.
pub(crate) fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("model name")).map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string()))
        .unwrap_or_else(|| "unknown".into())
}

fn bench_link(args: BenchLinkArgs) -> Result<(), ExitCode> {
    if args.can.is_some() {
        return crate::cli::bench_can::bench_can(&args);
    }
    if !args.baud.is_empty() {
        return crate::cli::bench_baud::bench_baud(&args);
    }
    if let Some(usb) = &args.usb {
        return crate::cli::bench_usb::bench_usb(&args, usb);
    }
    if let Some(target) = &args.gige {
        return crate::cli::bench_gige::bench_gige(&args, target);
    }
    let fail = |e: &dyn std::fmt::Display| {
        eprintln!("error: {e}");
        ExitCode::from(1)
    };
    let source = bench_source(&args)?;
    let (w, h, name) = (source.width(), source.height(), source.name().to_string());
    let (server, path) = spawn_pty(vec![source], ServerConfig::default()).map_err(|e| fail(&e))?;
    let mut c = Client::open_serial(&path.to_string_lossy()).map_err(|e| fail(&e))?;
    let report = client_figures(&mut c, &args, "pty", &name, (w, h)).map_err(|e| fail(&e))?;
    drop(c);
    let _ = server.stop();
    print_figures(&args, &report);
    Ok(())
}

/// Latency and sustained rate of frames through `c`, a client of a device
/// with one frame source (`name`, `w`×`h`): the pty and USB benchmarks.
pub(crate) fn client_figures<S: std::io::Read + std::io::Write>(
    c: &mut Client<S>,
    args: &BenchLinkArgs,
    link: &str,
    name: &str,
    (w, h): (usize, usize),
) -> Result<serde_json::Value, undique::client::ClientError> {
    c.arm_triggered(&args.format)?;
    c.set("ExposureTime", "0")?;
    c.set("UndReadoutTime", "0")?;
    let payload = c.get("PayloadSize")?.as_i64().unwrap_or(0);

    // Latency: one trigger at a time, from just before the write of the
    // Trigger message to the decoding of the frame's last chunk.
    let warm = 50u32;
    let mut lat = Vec::with_capacity(args.frames as usize);
    let t_lat = Instant::now();
    for i in 0..args.frames + warm {
        let gate = GateSpec { delay_ps: 1000 * (i as u64 % 16), width_ps: 2000, rise_ps: 0, fall_ps: 0 };
        let t = Instant::now();
        let f = c.trigger_and_wait(i, gate, Duration::from_secs(5))?;
        let done = f.completed_at.unwrap_or_else(Instant::now);
        if i >= warm {
            lat.push((done - t).as_secs_f64() * 1e6);
        }
        c.recycle(f);
    }
    let closed_loop_fps = (args.frames + warm) as f64 / t_lat.elapsed().as_secs_f64();
    lat.sort_by(|a, b| a.total_cmp(b));

    // Sustained: free-running as fast as the link carries frames.
    c.execute("AcquisitionStop")?;
    c.set("TriggerMode", "Off")?;
    c.set("AcquisitionFrameRate", "100000")?;
    let dropped0 = c.get("UndFramesDroppedCount")?.as_i64().unwrap_or(0);
    c.execute("AcquisitionStart")?;
    let _ = c.recv_frame(Duration::from_secs(5))?;
    let before = c.stats();
    let t0 = Instant::now();
    let mut n = 0u64;
    let mut last_id = None;
    let mut gaps = 0u64;
    while t0.elapsed().as_secs_f64() < args.seconds {
        let f = c.recv_frame(Duration::from_secs(5))?;
        if let Some(l) = last_id {
            gaps += f.header.frame_id - l - 1;
        }
        last_id = Some(f.header.frame_id);
        n += 1;
        c.recycle(f);
    }
    let secs = t0.elapsed().as_secs_f64();
    c.execute("AcquisitionStop")?;
    c.drain_for(Duration::from_millis(100))?;
    let dropped = c.get("UndFramesDroppedCount")?.as_i64().unwrap_or(0) - dropped0;
    let after = c.stats();
    let fps = n as f64 / secs;
    let mbps = fps * payload as f64 / 1e6;
    Ok(serde_json::json!({
        "link": link,
        "source": name,
        "width": w, "height": h, "pixel_format": args.format, "payload_bytes": payload,
        "cpu": cpu_model(),
        "latency_frames": lat.len(),
        "latency_us_median": percentile(&lat, 0.5),
        "latency_us_p99": percentile(&lat, 0.99),
        "latency_us_max": lat.last().copied().unwrap_or(f64::NAN),
        "closed_loop_frames_per_s": closed_loop_fps,
        "sustained_seconds": secs,
        "sustained_frames": n,
        "sustained_frames_per_s": fps,
        "sustained_payload_mb_per_s": mbps,
        "sustained_frame_id_gaps": gaps,
        "device_frames_dropped": dropped,
        "client_incomplete_frames": after.frames_incomplete - before.frames_incomplete,
    }))
}

/// Prints what [`client_figures`] measured.
pub(crate) fn print_figures(args: &BenchLinkArgs, r: &serde_json::Value) {
    if args.json {
        println!("{}", serde_json::to_string_pretty(r).expect("json"));
        return;
    }
    let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
    let s = |k: &str| r[k].as_str().unwrap_or("").to_string();
    println!("link benchmark over {}: {}, {}x{} {} ({} B/frame), CPU {}", s("link"), s("source"), r["width"], r["height"], args.format, r["payload_bytes"], s("cpu"));
    println!("trigger-to-last-byte latency ({} triggers, exposure and readout 0): median {:.1} us, p99 {:.1} us, max {:.1} us",
        r["latency_frames"], f("latency_us_median"), f("latency_us_p99"), f("latency_us_max"));
    println!("closed loop (trigger, wait for the frame, repeat): {:.0} frames/s", f("closed_loop_frames_per_s"));
    println!("sustained free-running: {:.0} frames/s ({:.1} MB/s of pixels) over {:.1} s; {} frame-id gaps, {} dropped by the device",
        f("sustained_frames_per_s"), f("sustained_payload_mb_per_s"), f("sustained_seconds"), r["sustained_frame_id_gaps"], r["device_frames_dropped"]);
}

