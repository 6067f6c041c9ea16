//! A render split over processes: `undique render --shard K/N` runs shard
//! K's chunks and writes a partial result; `undique merge` checks that the
//! parts belong together and writes the outputs of `render`, bit-identical
//! to one process (the engine's sums do not depend on how a run is split;
//! `engine::exact_sum`). Batch schedulers (tools/slurm, tools/k8s) and MPI
//! (`render --mpi`) are built on these two.

use clap::Args;
use std::path::{Path, PathBuf};
use std::time::Instant;
use undique::engine::runner::{render_part, ChunkSet, CHUNK_PHOTONS};
use undique::engine::sums::RunSums;
use undique::engine::{self, RenderOptions};
use undique::output::partial::{self, PartialError, PartialHeader};
use undique::scene::{self, Scene, SceneError};

/// Shard `K/N`: the K-th (from 0) of N parts of a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub index: u64,
    pub count: u64,
}

use undique::output::partial::MAX_SHARDS;

pub fn parse_shard(s: &str) -> Result<Shard, String> {
    let usage = || format!("`{s}` is not a shard: expected K/N with 0 ≤ K < N, like 0/4 (the first of four)");
    let (k, n) = s.trim().split_once('/').ok_or_else(usage)?;
    let (k, n): (u64, u64) = (k.trim().parse().map_err(|_| usage())?, n.trim().parse().map_err(|_| usage())?);
    if n == 0 {
        return Err(format!("`{s}`: the shard count N must be at least 1"));
    }
    if n > MAX_SHARDS {
        return Err(format!("`{s}`: at most {MAX_SHARDS} shards"));
    }
    if k >= n {
        return Err(format!("`{s}`: shards are numbered 0 to {} (K < N)", n - 1));
    }
    Ok(Shard { index: k, count: n })
}

/// A scene as a partial result records it: the scene, where it came from and its text.
pub struct SceneSource {
    pub scene: Scene,
    pub file: String,
    pub toml: String,
}

/// Loads the scene of a render (or the embedded default), keeping its text.
/// `quiet` leaves out the note about the default scene (MPI ranks but 0).
pub fn load_scene_source(path: Option<&Path>, quiet: bool) -> Result<SceneSource, SceneError> {
    match path {
        Some(path) => {
            let (scene, toml) = scene::load_scene_file_with_text(path)?;
            // Absolute, so that a merge run elsewhere finds tabulated files next to it.
            let file = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf()).display().to_string();
            Ok(SceneSource { scene, file, toml })
        }
        None => {
            if !quiet {
                eprintln!("using the embedded default scene");
            }
            Ok(SceneSource {
                scene: scene::default_scene(),
                file: scene::DEFAULT_SCENE_NAME.to_string(),
                toml: scene::DEFAULT_SCENE_TOML.to_string(),
            })
        }
    }
}

/// The header of a part of a render of `source`.
#[allow(clippy::too_many_arguments)]
pub fn header_for(
    source: &SceneSource,
    opts: &RenderOptions,
    mode: engine::Mode,
    shard: Shard,
    set: ChunkSet,
    sums: &RunSums,
    threads: usize,
    wall_s: f64,
) -> PartialHeader {
    PartialHeader {
        version: env!("CARGO_PKG_VERSION").to_string(),
        engine_revision: undique::engine::sums::ENGINE_REVISION,
        scene_name: source.scene.name.clone(),
        scene_hash: source.scene.hash.clone(),
        scene_file: source.file.clone(),
        scene_toml: source.toml.clone(),
        seed: opts.seed,
        photons: opts.photons,
        chunk_photons: CHUNK_PHOTONS,
        mode: mode.name().to_string(),
        shard: shard.index,
        shards: shard.count,
        chunks: set.into(),
        bins: sums.bins,
        pixels: sums.pixels,
        photon_weight_bits: sums.photon_weight_j.to_bits(),
        chunks_done: sums.chunks,
        photons_done: sums.photons,
        scatterings: sums.scatterings,
        reflections: sums.reflections,
        variance_reduction: sums.vr,
        threads,
        wall_s,
    }
}

/// `render --shard K/N`: runs the shard's chunks and writes its partial
/// result into `out_dir`; returns the file written.
pub fn render_shard(
    source: &SceneSource,
    opts: &RenderOptions,
    mode: engine::Mode,
    shard: Shard,
    out_dir: &Path,
    quiet: bool,
) -> Result<PathBuf, crate::CliError> {
    let set = ChunkSet::shard(opts.photons, shard.index, shard.count);
    let t0 = Instant::now();
    let (sums, threads) = super::progress::with_progress(set.photons(opts.photons).max(1), quiet, |progress| {
        render_part(&source.scene, opts, mode, set, &mut [], Some(progress))
    })?;
    let header = header_for(source, opts, mode, shard, set, &sums, threads, t0.elapsed().as_secs_f64());
    std::fs::create_dir_all(out_dir).map_err(|source| undique::output::OutputError::Io {
        action: "create directory",
        path: out_dir.to_path_buf(),
        source,
    })?;
    let path = out_dir.join(partial::file_name(shard.index, shard.count));
    partial::write_partial(&path, &header, &sums)?;
    println!(
        "shard {}/{}: chunks {}..{} of {}, {} photons in {:.2} s on {threads} threads",
        shard.index,
        shard.count,
        set.first,
        set.end,
        ChunkSet::all(opts.photons).end,
        sums.photons,
        header.wall_s
    );
    println!("partial:     {}", path.display());
    Ok(path)
}

#[derive(Args, Debug)]
pub struct MergeArgs {
    /// Partial results (`*.undqpart`) of every shard of one run, or
    /// directories holding them.
    #[arg(required = true, value_name = "PARTIAL")]
    parts: Vec<PathBuf>,

    /// Output directory for the merged render's files.
    #[arg(long, short = 'o', value_name = "DIR")]
    out: PathBuf,

    /// The scene file, when the one the shards read has moved (its
    /// tabulated phase-function files are looked for next to it); it must
    /// be the same scene (same hash).
    #[arg(long, value_name = "FILE")]
    scene: Option<PathBuf>,
}

#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    #[error("{0}")]
    Partial(#[from] PartialError),
    #[error("{0}")]
    Scene(#[from] SceneError),
    #[error("{0}")]
    Output(#[from] undique::output::OutputError),
    #[error("{0}")]
    Input(String),
}

/// The partial files named by `args`: files as given, directories expanded
/// to their `*.undqpart` files in name order.
fn partial_files(args: &[PathBuf]) -> Result<Vec<PathBuf>, MergeError> {
    let mut files = Vec::new();
    for path in args {
        if path.is_dir() {
            let found = partial::partial_files_in(path).map_err(|e| MergeError::Input(format!("{}: {e}", path.display())))?;
            if found.is_empty() {
                return Err(MergeError::Input(format!("{}: no .{} files in this directory", path.display(), partial::EXTENSION)));
            }
            files.extend(found);
        } else {
            files.push(path.clone());
        }
    }
    Ok(files)
}

/// The scene of merged parts: from `--scene`, else the text the parts carry.
pub fn scene_of(header: &PartialHeader, override_file: Option<&Path>) -> Result<Scene, MergeError> {
    let scene = match override_file {
        Some(path) => scene::load_scene_file(path)?,
        None => scene::parse_scene_str(&header.scene_toml, &header.scene_file)?,
    };
    if scene.hash != header.scene_hash {
        let from = override_file.map_or_else(|| "the scene text the parts carry".to_string(), |p| p.display().to_string());
        return Err(MergeError::Input(format!(
            "{from} is scene {}, the parts were rendered from scene {} ({}){}",
            scene.hash,
            header.scene_hash,
            header.scene_name,
            if override_file.is_some() { "" } else { " (give the scene file with --scene)" }
        )));
    }
    Ok(scene)
}

/// `undique merge`.
pub fn run_merge(args: MergeArgs) -> std::process::ExitCode {
    match merge(&args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            let code = match e {
                MergeError::Output(_) => 1,
                _ => 2,
            };
            std::process::ExitCode::from(code)
        }
    }
}

fn merge(args: &MergeArgs) -> Result<(), MergeError> {
    let files = partial_files(&args.parts)?;
    let merged = partial::merge_partials(&files)?;
    let scene = scene_of(&merged.header, args.scene.as_deref())?;
    merged.header.check_fits(&scene).map_err(|e| MergeError::Input(format!("the parts do not fit their scene: {e}")))?;
    let result = merged.sums.to_result(&scene, &merged.header.mode, merged.header.seed, merged.threads, merged.wall_s);
    let written = undique::output::write_outputs(&args.out, &scene, &result)?;
    println!("merged:      {} shards of {} photons", merged.header.shards, merged.header.photons);
    crate::print_report(&written.dir, &result);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_parse_and_bad_ones_say_why() {
        assert_eq!(parse_shard("0/4"), Ok(Shard { index: 0, count: 4 }));
        assert_eq!(parse_shard(" 3 / 4 "), Ok(Shard { index: 3, count: 4 }));
        assert!(parse_shard("4/4").unwrap_err().contains("numbered 0 to 3"));
        assert!(parse_shard("0/0").unwrap_err().contains("at least 1"));
        assert!(parse_shard("1").unwrap_err().contains("expected K/N"));
        assert!(parse_shard("-1/4").unwrap_err().contains("expected K/N"));
        assert!(parse_shard("0/2000000").unwrap_err().contains("at most"));
    }
}
