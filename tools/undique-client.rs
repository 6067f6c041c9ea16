//! `undique-client`: command-line client of the gated-camera protocol
//! (protocols/ugcp.md) for a device on a serial port or pty, or on USB bulk
//! (`undique-client usb:1d6b:0105:UQ-0001 identify`).
//!
//! ```text
//! undique-client /dev/pts/3 identify
//! undique-client /dev/pts/3 features
//! undique-client /dev/pts/3 get PixelFormat
//! undique-client /dev/pts/3 set UndGateDelay 9000
//! undique-client /dev/pts/3 exec AcquisitionStart
//! undique-client /dev/pts/3 trigger --delay-ns 9 --width-ns 3.5 --out frames/
//! undique-client /dev/pts/3 sweep --start-ns 0 --end-ns 16 --steps 33 --width-ns 1 --out sweep/
//! ```
//!
//! Exit codes: 0 success, 1 device or link error, 2 bad command line.

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};
use std::io::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;
use undique::client::usb::UsbTarget;
use undique::client::{save, Client, ClientError, RemoteFeature};
use undique::numbers::fmt_num;
use undique::protocol::table;
use undique::sensor::GateSpec;

#[derive(Parser, Debug)]
#[command(name = "undique-client", version, about = "Client of the Undique gated-camera protocol (UGCP)")]
struct Cli {
    /// Serial port or pty of the device (`undique serve` prints it), or
    /// `usb:VID:PID[:SERIAL]` for the USB bulk link.
    port: String,
    #[command(subcommand)]
    command: Cmd,
    /// Seconds to wait for each reply or frame.
    #[arg(long, global = true, default_value_t = 5.0)]
    timeout: f64,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Print the device identity.
    Identify,
    /// List the device's features as it describes them over the wire (name,
    /// id, type, access, unit, range, entries) with their current values.
    Features,
    /// Read a feature and print it with its unit.
    Get {
        /// Feature name, as `features` lists it (e.g. PixelFormat, UndGateDelay).
        name: String,
    },
    /// Write a feature and print the value the device applied, with its unit.
    Set {
        /// Feature name, as `features` lists it.
        name: String,
        /// New value in the feature's unit: a number (`9000`, `9e3`, `0x10`),
        /// `true`/`false`, or an enumeration entry (`Mono16`, case-insensitive).
        value: String,
    },
    /// Execute a command feature (AcquisitionStart, TriggerSoftware, ...).
    Exec {
        /// Command feature name (type Command in `features`).
        name: String,
    },
    /// Trigger one gate and save its frame.
    Trigger {
        /// Gate delay after the laser pulse (to the 50 % point of the rising edge), in ns.
        #[arg(long)]
        delay_ns: f64,
        /// Gate width between the 50 % points of its edges, in ns; at least 0.001.
        #[arg(long)]
        width_ns: f64,
        /// Linear rise time of the gate, in ns.
        #[arg(long, default_value_t = 0.0)]
        rise_ns: f64,
        /// Linear fall time of the gate, in ns.
        #[arg(long, default_value_t = 0.0)]
        fall_ns: f64,
        /// Pixel format: Mono8, Mono12, Mono16, Coord3D_C16 or UndFloat32
        /// (case-insensitive; `Float32` is UndFloat32).
        #[arg(long, default_value = "Mono16")]
        format: String,
        /// Where to save: a file ending in .png (scaled for viewing), .pgm
        /// (raw codes, their range as maxval), .npy or .bin (raw values), or
        /// else a directory that gets frame_<id>_d<delay>ps_w<width>ps.png and .npy.
        #[arg(long)]
        out: PathBuf,
    },
    /// Sweep the gate delay from START to END in STEPS gates, saving every frame.
    Sweep {
        /// Delay of the first gate, in ns.
        #[arg(long)]
        start_ns: f64,
        /// Delay of the last gate, in ns.
        #[arg(long)]
        end_ns: f64,
        /// Number of gates (evenly spaced, both ends included).
        #[arg(long)]
        steps: u32,
        /// Width of every gate, in ns.
        #[arg(long)]
        width_ns: f64,
        /// Pixel format (as for `trigger`).
        #[arg(long, default_value = "Mono16")]
        format: String,
        /// Directory that gets a PNG (scaled for viewing) and a .npy (raw values) per gate.
        #[arg(long)]
        out: PathBuf,
    },
}

/// A gate time given in ns on the command line, in ps, checked against
/// the range of `feature` (ps) and refused in the user's unit: a user who
/// typed `--width-ns 0` reads ns, not `UndGateWidth = 0 is outside [1, …]`.
fn gate_ps(flag: &str, ns: f64, feature: &str) -> Result<u64, String> {
    let (lo, hi) = table().by_name(feature).map_or((0, i64::MAX), |f| f.int_range());
    let ps = (ns * 1000.0).round();
    if ns.is_finite() && ps >= lo as f64 && ps <= hi as f64 {
        Ok(ps as u64)
    } else {
        Err(format!(
            "--{flag} {} is outside the allowed range {} ... {} ns",
            fmt_num(ns),
            fmt_num(lo as f64 / 1000.0),
            fmt_num(hi as f64 / 1000.0)
        ))
    }
}

/// Converter resolution of the device (`UndAdcBitDepth`), which decides how
/// frames are scaled for viewing; 16 (no scaling) for a device without it.
fn adc_bits<S: std::io::Read + std::io::Write>(c: &mut Client<S>) -> u32 {
    c.get("UndAdcBitDepth").ok().and_then(|v| v.as_i64()).map_or(16, |b| b.clamp(1, 16) as u32)
}

/// The command line, with negative numbers taken as values everywhere
/// (`--delay-ns -1`, then refused for its range, instead of clap's
/// "unexpected argument '-1'"), as `undique` does.
fn command() -> clap::Command {
    fn negatives(cmd: clap::Command) -> clap::Command {
        cmd.mut_args(|a| if a.get_action().takes_values() { a.allow_negative_numbers(true) } else { a })
            .mut_subcommands(negatives)
    }
    negatives(Cli::command())
}

fn main() -> ExitCode {
    let cli = Cli::from_arg_matches(&command().get_matches()).unwrap_or_else(|e| e.exit());
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::Usage(m)) => {
            eprintln!("error: {m}");
            ExitCode::from(2)
        }
        Err(Failure::Client(e)) => {
            eprintln!("error: {e}");
            ExitCode::from(1)
        }
    }
}

enum Failure {
    Usage(String),
    Client(ClientError),
}

impl From<ClientError> for Failure {
    fn from(e: ClientError) -> Self {
        match e {
            ClientError::UnknownFeature(_) | ClientError::Value(_) | ClientError::Sweep(_) => Failure::Usage(e.to_string()),
            e => Failure::Client(e),
        }
    }
}

impl From<std::io::Error> for Failure {
    fn from(e: std::io::Error) -> Self {
        Failure::Client(ClientError::Io(e))
    }
}

fn run(cli: Cli) -> Result<(), Failure> {
    // `usb:VID:PID[:SERIAL]` is the USB bulk link (ugcp.md section 12).
    if cli.port.starts_with("usb:") {
        let target = UsbTarget::parse(&cli.port).map_err(|e| Failure::Usage(e.to_string()))?;
        let c = Client::open_usb(&target).map_err(|e| Failure::Client(ClientError::Io(std::io::Error::other(e))))?;
        return run_on(c, cli);
    }
    run_on(Client::open_serial(&cli.port)?, cli)
}

fn run_on<S: std::io::Read + std::io::Write>(mut c: Client<S>, cli: Cli) -> Result<(), Failure> {
    c.timeout = Duration::from_secs_f64(cli.timeout.max(0.01));
    match cli.command {
        Cmd::Identify => {
            let id = c.identify()?;
            println!("vendor:    {}", id.vendor);
            println!("model:     {}", id.model);
            println!("serial:    {}", id.serial);
            println!("firmware:  {}", id.firmware);
            println!("protocol:  {}.{} (feature table {:08x}{})", id.version.0, id.version.1, id.table_digest,
                if id.table_digest == table().digest() { ", same as this client" } else { ", DIFFERENT from this client's" });
            println!("image:     {} x {} px", id.width, id.height);
            println!("scenes:    {}", id.scene_count);
        }
        Cmd::Features => print_features(&mut c)?,
        Cmd::Get { name } => println!("{}", c.get_display(&name)?),
        Cmd::Set { name, value } => {
            let applied = c.set(&name, &value)?;
            let f = table().by_name(&name).ok_or_else(|| ClientError::UnknownFeature(name.clone()))?;
            println!("{name} = {}", f.format_with_unit(&applied.as_value()));
        }
        Cmd::Exec { name } => {
            c.execute(&name)?;
            println!("{name}: done");
        }
        Cmd::Trigger { delay_ns, width_ns, rise_ns, fall_ns, format, out } => {
            let gate = GateSpec {
                delay_ps: gate_ps("delay-ns", delay_ns, "UndGateDelay").map_err(Failure::Usage)?,
                width_ps: gate_ps("width-ns", width_ns, "UndGateWidth").map_err(Failure::Usage)?,
                rise_ps: gate_ps("rise-ns", rise_ns, "UndGateRise").map_err(Failure::Usage)?.min(u32::MAX as u64) as u32,
                fall_ps: gate_ps("fall-ns", fall_ns, "UndGateFall").map_err(Failure::Usage)?.min(u32::MAX as u64) as u32,
            };
            c.arm_triggered(&format)?;
            let bits = adc_bits(&mut c);
            let f = c.trigger_and_wait(1, gate, c.timeout)?;
            let saved = save::save_frame(&out, &f, bits)?;
            let files: Vec<String> = saved.files.iter().map(|p| p.display().to_string()).collect();
            println!("frame {} (t = {} ns): {}", f.header.frame_id, f.header.timestamp_ns, files.join(" and "));
            if let Some(s) = saved.scaling {
                println!("picture scaling: {s}");
            }
        }
        Cmd::Sweep { start_ns, end_ns, steps, width_ns, format, out } => {
            if let Some(kind) = save::file_kind(&out) {
                return Err(Failure::Usage(format!("a sweep saves one frame per gate: --out is a directory, not a .{kind} file")));
            }
            let a = gate_ps("start-ns", start_ns, "UndGateDelay").map_err(Failure::Usage)?;
            let b = gate_ps("end-ns", end_ns, "UndGateDelay").map_err(Failure::Usage)?;
            let w = gate_ps("width-ns", width_ns, "UndGateWidth").map_err(Failure::Usage)?;
            c.arm_triggered(&format)?;
            let bits = adc_bits(&mut c);
            let mut n = 0;
            let mut scaling = None;
            c.sweep(a, b, steps, w, |f| {
                let saved = save::save_frame(&out, f, bits)?;
                println!("gate {:4}: delay {:9.3} ns -> {}", f.header.gate_id, f.header.gate.delay_ps as f64 / 1000.0, saved.files[0].display());
                scaling = saved.scaling;
                n += 1;
                Ok(())
            })?;
            println!("{n} frames saved in {}", out.display());
            if let Some(s) = scaling {
                println!("picture scaling: {s}");
            }
        }
    }
    Ok(())
}

/// Prints the device's feature table as it describes it (DescribeFeature,
/// UGCP 1.2), so that what is listed is what this device offers, whatever
/// table this client was built with; a device older than 1.2 gets the
/// client's own table, with a note saying so.
fn print_features<S: std::io::Read + std::io::Write>(c: &mut Client<S>) -> Result<(), Failure> {
    let remote = match c.describe_features() {
        Ok(r) => r,
        Err(ClientError::Device { code_name, .. }) => {
            eprintln!("note: the device does not describe its features ({code_name}); listing this client's table");
            table().features.iter().map(RemoteFeature::from_table).collect()
        }
        Err(e) => return Err(e.into()),
    };
    // Written, not println!ed: a long list piped into `head` ends quietly
    // when the pipe closes instead of panicking.
    let mut out = std::io::stdout().lock();
    let mut write = || -> std::io::Result<()> {
        writeln!(out, "{:<28} {:<6} {:<11} {:<6} {:<5} {:<24} VALUE", "NAME", "ID", "TYPE", "ACCESS", "UNIT", "RANGE")?;
        for f in &remote {
            let value = if f.access.readable() {
                match c.get_id(f.id) {
                    Ok(v) => f.format_with_unit(&v.as_value()),
                    Err(e) => format!("<{e}>"),
                }
            } else {
                "(command)".into()
            };
            let (ty, access) = (f.ty.name(), f.access.name());
            writeln!(out, "{:<28} 0x{:04x} {ty:<11} {access:<6} {:<5} {:<24} {value}", f.name, f.id, f.unit, f.range_text())?;
            if !f.entries.is_empty() {
                let e: Vec<String> = f.entries.iter().map(|(v, n)| format!("{n} (0x{v:08x})")).collect();
                writeln!(out, "    entries: {}", e.join(", "))?;
            }
        }
        writeln!(out, "{} features", remote.len())
    };
    match write() {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}
