//! The `undique` command-line tool.
//!
//! Exit codes: 0 success, 1 runtime error (engine or output), 2 bad input
//! (command line or scene file, or a render estimated over an hour without
//! `--yes`).

use clap::{Args, CommandFactory, FromArgMatches, Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use undique::engine::result::ORDER_CLASSES;
use undique::engine::{self, EngineError, RenderOptions, RenderResult};
use undique::output::{self, OutputError};
use undique::scene::{self, Scene, SceneError};

mod cli;

#[derive(Parser, Debug)]
#[command(name = "undique", version, about = "Monte Carlo flash-ladar simulator")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Render a scene: time- and polarization-resolved image cube, gated
    /// image, waveform and run summary.
    Render(RenderArgs),
    /// Benchmark the engine on the fog scene (optical depth 3, HG g = 0.85,
    /// Lambertian target at 100 m): photons/s and scattering events/s.
    Bench(BenchArgs),
    /// Single-scattering properties of spheres (Lorenz–Mie), their size
    /// distributions and spheroids (T-matrix): efficiencies, g, albedo and
    /// the phase matrix at chosen angles.
    Mie(cli::optics::MieArgs),
    /// The phase matrix table and integral properties a scene's cloud uses.
    Phase(cli::optics::PhaseArgs),
    /// Lidar multiple scattering: ratio of total to single scattering versus
    /// penetration depth into a cloud, per receiver field of view (CSV, SVG,
    /// JSON); see docs/multiple-scattering.md.
    Multiscatter(cli::multiscatter::MultiscatterArgs),
    /// Serve the emulated gated camera on a link (`pty: /dev/pts/N` is the
    /// first line on stdout); see protocols/ugcp.md.
    Serve(cli::serve::ServeArgs),
    /// Benchmark the protocol end to end over a pty: trigger-to-last-byte
    /// latency (median, p99) and sustained frames per second; with `--can`,
    /// from a CAN trigger's arrival to the last byte on the pty, and the CAN
    /// frames per second the bus sustains.
    BenchLink(cli::serve::BenchLinkArgs),
    /// Merge the partial results of `render --shard K/N` (every shard of one
    /// run) into the outputs of `render`, bit-identical to one process.
    Merge(cli::shard::MergeArgs),
    /// A library of scenes (a parameter sweep of a base scene) rendered as
    /// shards and merged into the scene cache `serve --library` loads:
    /// `library plan`, `library render --shard K/N`, `library merge`.
    Library(cli::library::LibraryArgs),
    /// Print the GenICam XML of the GigE Vision device, generated from
    /// protocols/features.toml (what hosts read at the first URL register).
    #[command(hide = true)]
    GenicamXml,
}

#[derive(Args, Debug)]
struct BenchArgs {
    /// Scene to benchmark [default: the embedded scenes/bench_fog.toml].
    scene: Option<PathBuf>,

    /// Photons per timed run.
    #[arg(long, short = 'n', value_name = "N", default_value = "2000000", value_parser = parse_photons)]
    photons: u64,

    /// Thread counts to time, comma-separated [default: 1 and all cores].
    #[arg(long, short = 't', value_name = "T,..", value_delimiter = ',', value_parser = parse_threads)]
    threads: Vec<usize>,

    /// Timed repetitions per thread count; the best is reported.
    #[arg(long, default_value_t = 3)]
    repeat: u32,

    /// Print the figures as JSON on stdout.
    #[arg(long)]
    json: bool,

    /// Time the virtual sensor instead (gate-to-frame render, one thread,
    /// synthetic 128x128 and 256x256 cubes); the other options are ignored.
    #[arg(long)]
    sensor: bool,

    /// Measure the figure of merit of direct and semi-analytic modes on the
    /// fog scene at optical depths 1, 3 and 5 (128x128, one core), with
    /// `--photons` photons per run.
    #[arg(long)]
    fom: bool,

    /// With `--fom`: the optical depths to measure (comma-separated, > 0).
    #[arg(long, value_delimiter = ',', default_values_t = [1.0, 3.0, 5.0], value_parser = positive_f64)]
    optical_depths: Vec<f64>,

    /// With `--fom`: the random seed of the runs.
    #[arg(long, default_value_t = 1)]
    seed: u64,

    /// Measure strong scaling (the semi-analytic render of SCENE, or of the
    /// embedded default scene, at 1 … all threads, `--photons` photons) and
    /// the cost of adding up parts of a run, and print the model of a run
    /// over 1 to 1024 MPI ranks (docs/scale-out.md).
    #[arg(long, conflicts_with_all = ["sensor", "fom"])]
    scaling: bool,

    /// With `--scaling`: bandwidth of the links between ranks, Gbit/s.
    #[arg(long, default_value_t = 10.0, value_parser = positive_f64)]
    link_gbit: f64,

    /// With `--scaling`: also draw the figure into this SVG file.
    #[arg(long, value_name = "FILE")]
    svg: Option<PathBuf>,

    /// With `--fom`: also repeat the semi-analytic run with this many seeds
    /// and measure the per-pixel error from the spread of the images (it
    /// catches rare large scores that one run's own error estimate misses).
    #[arg(long, default_value_t = 0)]
    replicas: u32,
}

fn positive_f64(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
        _ => Err(format!("`{s}` is not a finite number > 0")),
    }
}

/// The benchmark scene, embedded so that `undique bench` runs anywhere.
const BENCH_SCENE_TOML: &str = include_str!("../scenes/bench_fog.toml");

#[derive(Args, Debug)]
struct RenderArgs {
    /// Scene file (TOML). Without it, the embedded default scene is used.
    scene: Option<PathBuf>,

    /// Photons to launch, all sources together (underscores and exponents
    /// like 2e6 are accepted).
    #[arg(long, short = 'n', value_name = "N", default_value = "1000000", value_parser = parse_photons)]
    photons: u64,

    /// Random seed; the same seed gives the same result for any thread count.
    #[arg(long, short = 's', value_name = "S", default_value_t = 1)]
    seed: u64,

    /// Worker threads [default: all cores].
    #[arg(long, short = 't', value_name = "T", value_parser = parse_threads)]
    threads: Option<usize>,

    /// Output directory [default: out/<scene name>].
    #[arg(long, short = 'o', value_name = "DIR")]
    out: Option<PathBuf>,

    /// Estimator: semi-analytic (local estimate at every interaction, the
    /// default), direct (analog, the unbiased reference), slices (always the
    /// 24-slice aperture sampling) or exact (always a uniform aperture point).
    #[arg(long, short = 'm', value_name = "MODE", default_value = "semi-analytic", value_parser = parse_mode)]
    mode: engine::Mode,

    /// Run only shard K of N (0 ≤ K < N) of the render and write its partial
    /// result, `partial-K-of-N.undqpart`, into the output directory; `undique
    /// merge` adds the shards up into the outputs of the whole run,
    /// bit-identical to one process.
    #[arg(long, value_name = "K/N", value_parser = cli::shard::parse_shard)]
    shard: Option<cli::shard::Shard>,

    /// Run as one rank of an MPI job (`mpirun -np R undique render --mpi`):
    /// ranks share the chunks, rank 0 adds them up and writes the outputs,
    /// bit-identical to one process. Needs a build with `--features mpi`.
    #[arg(long, conflicts_with = "shard")]
    mpi: bool,

    /// How image.png is scaled: percentile[:P] (colour picture, linear from 0
    /// to the P-th percentile of the positive pixels, default P = 98), log[:DECADES]
    /// (colour, DECADES below the brightest pixel, default 3), max (colour, linear
    /// to the brightest pixel) or linear (the exact 16-bit grayscale image,
    /// brightest pixel = 65535, J per count in its Comment chunk).
    #[arg(long, value_name = "SCALE", default_value = "percentile", value_parser = output::ImageScale::parse,
          conflicts_with_all = ["shard", "mpi"])]
    image_scale: output::ImageScale,

    /// Also write contact_sheet.png: the gated image at STEPS gate delays
    /// from START_NS to END_NS (the scene's gate width), on one scale.
    #[arg(long, value_name = "START_NS:END_NS:STEPS", value_parser = output::GateSweep::parse,
          conflicts_with_all = ["shard", "mpi"])]
    gate_sweep: Option<output::GateSweep>,

    /// No progress display on stderr.
    #[arg(long, short = 'q')]
    quiet: bool,

    /// Run even when a pilot render estimates the run at over an hour
    /// (runs above 10^7 photons are timed first; the estimate is printed
    /// beyond a minute).
    #[arg(long)]
    yes: bool,
}

fn parse_mode(s: &str) -> Result<engine::Mode, String> {
    use engine::{ApertureSampling, Mode};
    match s {
        "direct" => Ok(Mode::Direct),
        "semi-analytic" | "sa" => Ok(Mode::SemiAnalytic(ApertureSampling::Auto)),
        "slices" => Ok(Mode::SemiAnalytic(ApertureSampling::Slices)),
        "exact" => Ok(Mode::SemiAnalytic(ApertureSampling::UniformArea)),
        other => Err(format!("unknown mode `{other}` (expected direct, semi-analytic, slices or exact)")),
    }
}

#[derive(Debug, thiserror::Error)]
pub(crate) enum CliError {
    #[error("{0}")]
    Scene(#[from] SceneError),
    /// A render estimated beyond an hour, without `--yes`.
    #[error("{0}")]
    TooLong(String),
    /// Asked for what this build or setup cannot do (`--mpi` without the feature).
    #[error("{0}")]
    Unsupported(String),
    #[error("render failed: {0}")]
    Engine(#[from] EngineError),
    #[error("{0}")]
    Output(#[from] OutputError),
}

impl CliError {
    fn exit_code(&self) -> u8 {
        match self {
            CliError::Scene(_) | CliError::TooLong(_) | CliError::Unsupported(_) => 2,
            CliError::Engine(_) | CliError::Output(_) => 1,
        }
    }
}

fn print_genicam_xml() -> ExitCode {
    use std::io::Write as _;
    let xml = match undique::protocol::gige::genicam::genicam_xml() {
        Ok(xml) => xml,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(1);
        }
    };
    // write_all rather than print!, which panics on a closed pipe.
    match std::io::stdout().lock().write_all(xml.as_bytes()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(1)
        }
    }
}

/// The command line, with negative numbers taken as values everywhere:
/// `--angles-deg -30,0,30` and `--photons -5` (then refused as "at least 1")
/// instead of clap's "unexpected argument '-5'" that asks for `=-5`.
fn command() -> clap::Command {
    fn negatives(cmd: clap::Command) -> clap::Command {
        cmd.mut_args(|a| if a.get_action().takes_values() { a.allow_negative_numbers(true) } else { a })
            .mut_subcommands(negatives)
    }
    negatives(Cli::command())
}

fn main() -> ExitCode {
    let cli = Cli::from_arg_matches(&command().get_matches()).unwrap_or_else(|e| e.exit());
    let result = match cli.command {
        Command::Render(args) => run_render(args),
        Command::Bench(args) => run_bench(args),
        Command::Mie(args) => return cli::optics::run_mie(args),
        Command::Phase(args) => return cli::optics::run_phase(args),
        Command::Multiscatter(args) => return cli::multiscatter::run(args),
        Command::Serve(args) => return cli::serve::run_serve(args),
        Command::BenchLink(args) => return cli::serve::run_bench_link(args),
        Command::Merge(args) => return cli::shard::run_merge(args),
        Command::Library(args) => return cli::library::run(args),
        Command::GenicamXml => return print_genicam_xml(),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

/// Most photons of one run: 10¹⁵, years at any rate the engine reaches.
const MAX_PHOTONS: u64 = 1_000_000_000_000_000;
/// Most worker threads.
const MAX_THREADS: u64 = 4096;

/// A count from 1 to `max`, accepting `2_000_000`, `2,000,000` and `2e6`
/// (any whole number a double holds exactly: up to 2⁵³).
fn parse_count(s: &str, max: u64) -> Result<u64, String> {
    let cleaned: String = s.trim().chars().filter(|&c| c != '_' && c != ',').collect();
    let too_large = || format!("`{s}` is too large: at most {max}");
    let value = match cleaned.parse::<u64>() {
        Ok(v) => v,
        Err(_) => match cleaned.parse::<f64>() {
            Ok(x) if (x.is_finite() && x < 0.0) || cleaned.starts_with('-') => return Err("must be at least 1".into()),
            Ok(x) if x.is_finite() && x.fract() == 0.0 && x <= 9_007_199_254_740_992.0 => x as u64,
            Ok(x) if x.fract() == 0.0 => return Err(too_large()),
            _ => return Err(format!("`{s}` is not a whole number")),
        },
    };
    match value {
        0 => Err("must be at least 1".into()),
        v if v > max => Err(too_large()),
        v => Ok(v),
    }
}

pub(crate) fn parse_photons(s: &str) -> Result<u64, String> {
    parse_count(s, MAX_PHOTONS)
}

pub(crate) fn parse_threads(s: &str) -> Result<usize, String> {
    let t = parse_count(s, MAX_THREADS)?;
    usize::try_from(t).map_err(|_| format!("`{s}` is too large"))
}

/// Longest output directory name, in bytes (file systems allow 255).
const MAX_NAME_BYTES: usize = 100;

/// A scene name made safe as a single directory name. Letters and digits of
/// any script are kept (`霧の中` stays `霧の中`); other characters become `_`.
/// A name with nothing left (`🌫🌫`) or cut to length gets a hash of the full
/// name, so that different scenes never share a directory.
pub(crate) fn sanitize_name(name: &str) -> String {
    let mut out = String::new();
    for c in name.trim().chars() {
        let keep = c.is_alphanumeric() || c == '-' || c == '.';
        let c = if keep { c } else { '_' };
        if !(c == '_' && out.ends_with('_')) {
            out.push(c);
        }
    }
    let mut out = out.trim_matches(|c| c == '_' || c == '.').to_string();
    let cut = out.len() > MAX_NAME_BYTES;
    if cut {
        let end = (0..=MAX_NAME_BYTES).rev().find(|&i| out.is_char_boundary(i)).unwrap_or(0);
        out.truncate(end);
    }
    let hash = || format!("{:08x}", crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC).checksum(name.as_bytes()));
    if out.is_empty() {
        if name.trim().is_empty() {
            "scene".to_string()
        } else {
            format!("scene-{}", hash())
        }
    } else if cut {
        format!("{out}-{}", hash())
    } else {
        out
    }
}

fn run_render(args: RenderArgs) -> Result<(), CliError> {
    let opts = RenderOptions { photons: args.photons, seed: args.seed, threads: args.threads };
    if args.mpi {
        return cli::mpi::render_mpi(args.scene.as_deref(), &opts, args.mode, args.out.as_deref(), args.quiet);
    }
    let source = cli::shard::load_scene_source(args.scene.as_deref(), false)?;
    let scene = &source.scene;
    // A shard is judged by its own share of the photons.
    let share = match args.shard {
        Some(s) => engine::runner::ChunkSet::shard(opts.photons, s.index, s.count).photons(opts.photons),
        None => opts.photons,
    };
    match cli::run_size::judge(scene, &RenderOptions { photons: share.max(1), ..opts.clone() }, args.mode, args.yes)? {
        cli::run_size::Verdict::Go => {}
        cli::run_size::Verdict::Note(estimate) => eprintln!("note: {estimate}"),
        cli::run_size::Verdict::NeedsYes(estimate) => return Err(CliError::TooLong(estimate)),
    }
    let out_dir = args.out.clone().unwrap_or_else(|| Path::new("out").join(sanitize_name(&scene.name)));
    if let Some(shard) = args.shard {
        cli::shard::render_shard(&source, &opts, args.mode, shard, &out_dir, args.quiet)?;
        return Ok(());
    }
    let result = render_with_progress(scene, &opts, args.mode, args.quiet)?;
    let options = output::OutputOptions { image_scale: args.image_scale, gate_sweep: args.gate_sweep };
    let files = output::write_outputs_with(&out_dir, scene, &result, &options)?;
    print_report(&files.dir, &result);
    Ok(())
}

/// Runs the engine with a progress bar on stderr that appears only once the
/// run has lasted a second (and only when stderr is a terminal).
fn render_with_progress(scene: &Scene, opts: &RenderOptions, mode: engine::Mode, quiet: bool) -> Result<RenderResult, EngineError> {
    cli::progress::with_progress(opts.photons, quiet, |progress| engine::render_with(scene, opts, mode, &mut [], Some(progress)))
}

fn run_bench(args: BenchArgs) -> Result<(), CliError> {
    if args.sensor {
        undique::sensor::bench::run_cli(args.json);
        return Ok(());
    }
    if args.fom {
        return cli::fom::run(args.photons, &args.optical_depths, args.seed, args.replicas, args.json).map_err(|e| match e {
            cli::fom::FomError::Scene(e) => CliError::Scene(e),
            cli::fom::FomError::Engine(e) => CliError::Engine(e),
        });
    }
    if args.scaling {
        let scene = match &args.scene {
            Some(path) => scene::load_scene_file(path)?,
            None => scene::default_scene(),
        };
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let m = cli::scaling::measure(&scene, args.photons, cores)?;
        if args.json {
            println!("{}", serde_json::to_string_pretty(&cli::scaling::report(&m, &scene, args.link_gbit)).expect("json"));
        } else {
            cli::scaling::print(&m, args.link_gbit);
        }
        if let Some(svg) = &args.svg {
            cli::scaling::draw(&m, args.link_gbit, svg).map_err(|e| CliError::Unsupported(format!("cannot draw {}: {e}", svg.display())))?;
            eprintln!("figure: {}", svg.display());
        }
        return Ok(());
    }
    let scene = match &args.scene {
        Some(path) => scene::load_scene_file(path)?,
        None => scene::parse_scene_str(BENCH_SCENE_TOML, "scenes/bench_fog.toml")?,
    };
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads = if args.threads.is_empty() {
        let mut t = vec![1];
        if cores > 1 {
            t.push(cores);
        }
        t
    } else {
        args.threads.clone()
    };
    // Warm-up run so that page faults and lazy initialisation are not timed.
    engine::render(&scene, &RenderOptions { photons: args.photons.min(100_000), seed: 1, threads: Some(1) }, None)?;
    let mut rows = Vec::new();
    for &t in &threads {
        let mut best: Option<RenderResult> = None;
        for rep in 0..args.repeat.max(1) {
            let r = engine::render(&scene, &RenderOptions { photons: args.photons, seed: 1 + rep as u64, threads: Some(t) }, None)?;
            if best.as_ref().is_none_or(|b| r.wall_s < b.wall_s) {
                best = Some(r);
            }
        }
        let r = best.expect("at least one repetition");
        let per_core = |x: u64| x as f64 / r.wall_s / t as f64;
        rows.push(serde_json::json!({
            "threads": t,
            "photons": r.photons,
            "wall_s": r.wall_s,
            "photons_per_s": r.photons as f64 / r.wall_s,
            "photons_per_s_per_core": per_core(r.photons),
            "scatterings_per_s_per_core": per_core(r.scatterings),
            "interactions_per_s_per_core": per_core(r.interactions),
            "scatterings_per_photon": r.scatterings as f64 / r.photons as f64,
        }));
    }
    let report = serde_json::json!({
        "scene": scene.name,
        "scene_hash": scene.hash,
        "mode": "direct",
        "version": env!("CARGO_PKG_VERSION"),
        "cores_available": cores,
        "runs": rows,
    });
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report).expect("json"));
    } else {
        println!("benchmark: {} (direct mode), best of {} runs of {} photons", scene.name, args.repeat.max(1), args.photons);
        println!("{:>8} {:>10} {:>16} {:>22} {:>22}", "threads", "wall_s", "photons/s/core", "scatterings/s/core", "scatterings/photon");
        for row in report["runs"].as_array().expect("rows") {
            println!(
                "{:>8} {:>10.3} {:>16.3e} {:>22.3e} {:>22.2}",
                row["threads"], row["wall_s"].as_f64().unwrap_or(0.0),
                row["photons_per_s_per_core"].as_f64().unwrap_or(0.0),
                row["scatterings_per_s_per_core"].as_f64().unwrap_or(0.0),
                row["scatterings_per_photon"].as_f64().unwrap_or(0.0),
            );
        }
    }
    Ok(())
}

/// The failed statistical checks of a run, on stderr (docs/outputs.md, `statistics`).
pub(crate) fn warn_statistics(r: &RenderResult) {
    let Some(stats) = &r.statistics else { return };
    let warnings = stats.warnings();
    if warnings.is_empty() {
        return;
    }
    eprintln!(
        "warning: {} statistical check(s) failed: the error estimates of this run may not be trustworthy ({} photons, {} batches):",
        warnings.len(),
        stats.photons,
        stats.batches
    );
    for w in &warnings {
        eprintln!("  {w}");
    }
    eprintln!("  run more photons; summary.json `statistics` has every figure (docs/outputs.md)");
}

pub(crate) fn print_report(dir: &Path, r: &RenderResult) {
    warn_statistics(r);
    let n = r.photons;
    let rate = if r.wall_s > 0.0 { r.photons as f64 / r.wall_s } else { 0.0 };
    let received = r.received[0];
    println!("output:      {}", dir.display());
    println!("scene:       {} ({})", r.scene_name, r.scene_hash);
    println!("photons:     {} in {:.2} s on {} threads ({:.3e} photons/s)", n, r.wall_s, r.threads, rate);
    println!(
        "received:    {:.4e} J ± {:.2e} J (Stokes I, all orders, all bins)",
        received.sum,
        received.stderr(n)
    );
    let names = ["0 (unscattered)", "1", "2", "3+"];
    for (k, name) in names.iter().enumerate().take(ORDER_CLASSES) {
        let t = r.received_by_order[k][0];
        let share = if received.sum != 0.0 { 100.0 * t.sum / received.sum } else { 0.0 };
        println!("  order {name:<16} {:.4e} J ± {:.2e} J  ({share:5.1} %)", t.sum, t.stderr(n));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts() {
        assert_eq!(parse_photons("2_000_000"), Ok(2_000_000));
        assert_eq!(parse_photons("2e6"), Ok(2_000_000));
        assert_eq!(parse_photons("1E6"), Ok(1_000_000));
        assert_eq!(parse_photons("2.5e6"), Ok(2_500_000));
        assert_eq!(parse_photons("1,000"), Ok(1000));
        assert_eq!(parse_photons("1e15"), Ok(MAX_PHOTONS));
        assert_eq!(parse_photons("1e30"), Err("`1e30` is too large: at most 1000000000000000".into()));
        assert_eq!(parse_photons("18446744073709551616"), Err("`18446744073709551616` is too large: at most 1000000000000000".into()));
        assert_eq!(parse_photons("-5"), Err("must be at least 1".into()));
        assert_eq!(parse_photons("-1e6"), Err("must be at least 1".into()));
        assert!(parse_photons("0").is_err());
        assert_eq!(parse_photons("1.5"), Err("`1.5` is not a whole number".into()));
        assert!(parse_photons("lots").is_err() && parse_photons("inf").is_err() && parse_photons("nan").is_err());
        assert_eq!(parse_threads("5000"), Err("`5000` is too large: at most 4096".into()));
    }

    #[test]
    fn names() {
        assert_eq!(sanitize_name("fog test / v2"), "fog_test_v2");
        assert!(sanitize_name("..").starts_with("scene-"), "nothing left: a hash of the name");
        assert_eq!(sanitize_name(""), "scene");
        assert_eq!(sanitize_name("default"), "default");
        assert_eq!(sanitize_name("Nebel über dem Fluss"), "Nebel_über_dem_Fluss");
        assert_eq!(sanitize_name("霧の中"), "霧の中");
        let (a, b) = (sanitize_name("🌫"), sanitize_name("🌧"));
        assert!(a.starts_with("scene-") && b.starts_with("scene-") && a != b, "{a} {b}");
        let long = "é".repeat(80);
        let (x, y) = (sanitize_name(&long), sanitize_name(&format!("{long}x")));
        assert!(x.len() <= MAX_NAME_BYTES + 9 && x != y, "{x} {y}");
    }

    #[test]
    fn cli_parses() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
        let parse = |args: &[&str]| command().try_get_matches_from(args).and_then(|m| Cli::from_arg_matches(&m));
        let cli = parse(&["undique", "render", "x.toml", "--photons", "1e3", "-t", "2"]).unwrap();
        #[allow(unreachable_patterns)]
        let a = match cli.command {
            Command::Render(a) => a,
            _ => panic!("expected render"),
        };
        assert_eq!((a.photons, a.threads, a.seed), (1000, Some(2), 1));
        assert!(parse(&["undique", "render", "--photons", "0"]).is_err());
        assert!(parse(&["undique", "render", "--threads", "0"]).is_err());
        // A negative value is the option's value, refused for what it is.
        let e = parse(&["undique", "render", "--photons", "-5"]).unwrap_err().to_string();
        assert!(e.contains("must be at least 1"), "{e}");
        command().debug_assert();
    }
}
