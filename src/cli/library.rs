//! `undique library`: a library of scenes (a parameter sweep of one base
//! scene) rendered as shards on many machines and merged into the scene
//! cache that `undique serve --library` loads.
//!
//! * `library plan SWEEP.toml --out LIB` writes one scene file per grid
//!   point (`LIB/scenes/0000.toml`, …) and `LIB/library.json`;
//! * `library render LIB --shard K/N` renders shard K of N of every scene
//!   into `LIB/parts/0000/`, … (N batch tasks share every scene alike);
//! * `library merge LIB` checks and adds up each scene's shards and writes
//!   its cache file into `LIB/cache/`, bit-identical to a one-process
//!   render of that scene (what `serve` would have rendered itself).
//!
//! The sweep file (docs/scale-out.md):
//!
//! ```toml
//! base = "../default.toml"      # the scene varied, relative to this file
//! photons = 1e6                 # per scene, semi-analytic (what serve uses)
//! seed = 1
//! [[sweep]]
//! key = "cloud.0.optical_depth" # a dotted path into the scene file; arrays by index
//! values = [0.5, 1.0, 2.0]
//! ```

use super::shard::{load_scene_source, render_shard, Shard};
use clap::{Args, Subcommand};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use undique::engine::{self, ApertureSampling, RenderOptions};
use undique::output::partial;
use undique::sensor::cache;

/// The estimator of every library scene: the one `serve` renders with.
const MODE: engine::Mode = engine::Mode::SemiAnalytic(ApertureSampling::Auto);
/// Most scenes in one library.
const MAX_SCENES: usize = 100_000;
pub const MANIFEST: &str = "library.json";

#[derive(Args, Debug)]
pub struct LibraryArgs {
    #[command(subcommand)]
    command: LibraryCommand,
}

#[derive(Subcommand, Debug)]
enum LibraryCommand {
    /// Write the scene files of a sweep and the library manifest.
    Plan {
        /// The sweep file (TOML: base, photons, seed, [[sweep]] key/values).
        sweep: PathBuf,
        /// The library directory to create.
        #[arg(long, short = 'o', value_name = "LIB")]
        out: PathBuf,
    },
    /// Render shard K of N of every scene of the library (all of it without --shard).
    Render {
        library: PathBuf,
        #[arg(long, value_name = "K/N", value_parser = super::shard::parse_shard)]
        shard: Option<Shard>,
        /// Worker threads [default: all cores].
        #[arg(long, short = 't', value_name = "T", value_parser = crate::parse_threads)]
        threads: Option<usize>,
    },
    /// Merge every scene's shards into the scene cache `serve --library` loads.
    Merge {
        library: PathBuf,
        /// Where to write the cache files [default: LIB/cache].
        #[arg(long, value_name = "DIR")]
        cache_dir: Option<PathBuf>,
        /// Also write each scene's render outputs (cube, image, waveform,
        /// summary) into LIB/out/NNNN/.
        #[arg(long)]
        outputs: bool,
    },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepSpec {
    base: String,
    name: Option<String>,
    photons: toml::Value,
    #[serde(default = "one")]
    seed: u64,
    sweep: Vec<Axis>,
}

fn one() -> u64 {
    1
}

#[derive(Debug, Deserialize, Serialize, Clone)]
#[serde(deny_unknown_fields)]
struct Axis {
    key: String,
    values: Vec<toml::Value>,
}

/// `LIB/library.json`.
#[derive(Debug, Deserialize, Serialize)]
pub struct Manifest {
    pub format: u32,
    pub name: String,
    pub photons: u64,
    pub seed: u64,
    pub mode: String,
    pub scenes: Vec<ManifestScene>,
}

#[derive(Debug, Deserialize, Serialize)]
pub struct ManifestScene {
    /// Relative to the library directory.
    pub file: String,
    pub name: String,
    pub hash: String,
    /// The swept keys and their values at this point.
    pub values: Vec<(String, String)>,
}

pub fn run(args: LibraryArgs) -> ExitCode {
    let result = match args.command {
        LibraryCommand::Plan { sweep, out } => plan(&sweep, &out),
        LibraryCommand::Render { library, shard, threads } => render(&library, shard, threads),
        LibraryCommand::Merge { library, cache_dir, outputs } => merge(&library, cache_dir.as_deref(), outputs),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err((code, message)) => {
            eprintln!("error: {message}");
            ExitCode::from(code)
        }
    }
}

type Failure = (u8, String);

fn input(message: String) -> Failure {
    (2, message)
}

fn io_error(path: &Path, e: impl std::fmt::Display) -> Failure {
    (1, format!("{}: {e}", path.display()))
}

/// Sets `key` (dotted; array elements by index) in `table` to `value`.
fn set_key(table: &mut toml::Table, key: &str, value: toml::Value) -> Result<(), String> {
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(format!("`{key}` is not a dotted key like cloud.0.optical_depth"));
    }
    let mut here: &mut toml::Value = table.get_mut(parts[0]).ok_or_else(|| format!("`{key}`: the base scene has no `{}`", parts[0]))?;
    if parts.len() == 1 {
        *here = value;
        return Ok(());
    }
    for (i, part) in parts.iter().enumerate().skip(1) {
        let last = i == parts.len() - 1;
        let path = parts[..i].join(".");
        here = match here {
            toml::Value::Array(items) => {
                let n = items.len();
                let index: usize = part.parse().map_err(|_| format!("`{key}`: `{path}` is a list, `{part}` is not an index"))?;
                items.get_mut(index).ok_or_else(|| format!("`{key}`: `{path}` has {n} entries (0 to {})", n.saturating_sub(1)))?
            }
            toml::Value::Table(t) if last => {
                t.insert(part.to_string(), value);
                return Ok(());
            }
            toml::Value::Table(t) => t.get_mut(*part).ok_or_else(|| format!("`{key}`: the base scene has no `{path}.{part}`"))?,
            _ => return Err(format!("`{key}`: `{path}` is a value, not a table or list")),
        };
        if last {
            *here = value;
            return Ok(());
        }
    }
    unreachable!("the loop returns at the last part")
}

/// Makes relative `file` paths (tabulated phase functions) absolute, as
/// seen from `dir`, so that scene files written elsewhere still find them.
fn absolute_files(value: &mut toml::Value, dir: &Path) {
    match value {
        toml::Value::Table(t) => {
            for (k, v) in t.iter_mut() {
                match v {
                    toml::Value::String(s) if k == "file" && Path::new(s.as_str()).is_relative() => {
                        *s = dir.join(s.as_str()).display().to_string();
                    }
                    _ => absolute_files(v, dir),
                }
            }
        }
        toml::Value::Array(items) => items.iter_mut().for_each(|v| absolute_files(v, dir)),
        _ => {}
    }
}

fn photons_of(v: &toml::Value) -> Result<u64, String> {
    let text = match v {
        toml::Value::Integer(i) => i.to_string(),
        toml::Value::Float(f) => f.to_string(),
        toml::Value::String(s) => s.clone(),
        other => return Err(format!("photons: expected a count like 1e6, found {other}")),
    };
    crate::parse_photons(&text).map_err(|e| format!("photons: {e}"))
}

fn show(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

fn plan(sweep_path: &Path, out: &Path) -> Result<(), Failure> {
    let text = undique::scene::read::read_text(sweep_path, undique::scene::read::TextLimit {
        what: "sweep file",
        purpose: "a library sweep",
        why: "a sweep is a short TOML text: is this the right file?",
        limit_bytes: 1 << 20,
    })
    .map_err(|e| input(format!("{}: {e}", sweep_path.display())))?;
    let spec: SweepSpec = toml::from_str(&text).map_err(|e| input(format!("{}: {e}", sweep_path.display())))?;
    let photons = photons_of(&spec.photons).map_err(|e| input(format!("{}: {e}", sweep_path.display())))?;
    let sweep_dir = sweep_path.parent().unwrap_or(Path::new(""));
    let base_path = sweep_dir.join(&spec.base);
    let base_text = undique::scene::read::read_text(&base_path, undique::scene::read::TextLimit {
        what: "scene file",
        purpose: "a scene",
        why: "a scene is a short TOML text: is this the right file?",
        limit_bytes: undique::scene::file::MAX_SCENE_BYTES,
    })
    .map_err(|e| input(format!("{} (base of {}): {e}", base_path.display(), sweep_path.display())))?;
    // The base must be a valid scene on its own.
    let base_scene = undique::scene::load_scene_file(&base_path).map_err(|e| input(e.to_string()))?;
    let mut base: toml::Table = toml::from_str(&base_text).map_err(|e| input(format!("{}: {e}", base_path.display())))?;
    let base_parent = base_path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let base_dir = std::fs::canonicalize(base_parent).map_err(|e| io_error(base_parent, e))?;
    let mut base_value = toml::Value::Table(std::mem::take(&mut base));
    absolute_files(&mut base_value, &base_dir);
    let toml::Value::Table(base) = base_value else { unreachable!("a table stays a table") };

    for (i, axis) in spec.sweep.iter().enumerate() {
        if spec.sweep[..i].iter().any(|a| a.key == axis.key) {
            return Err(input(format!("{}: `{}` is swept twice", sweep_path.display(), axis.key)));
        }
    }
    let count = spec.sweep.iter().try_fold(1usize, |n, a| n.checked_mul(a.values.len())).unwrap_or(usize::MAX);
    if spec.sweep.is_empty() || count == 0 {
        return Err(input(format!("{}: the sweep needs at least one [[sweep]] with values", sweep_path.display())));
    }
    if count > MAX_SCENES {
        return Err(input(format!("{}: {count} scenes; a library holds at most {MAX_SCENES}", sweep_path.display())));
    }
    if out.join(MANIFEST).exists() {
        return Err(input(format!("{} already holds a library; plan into a new directory", out.display())));
    }
    let scenes_dir = out.join("scenes");
    std::fs::create_dir_all(&scenes_dir).map_err(|e| io_error(&scenes_dir, e))?;
    let library_name = spec.name.clone().unwrap_or_else(|| base_scene.name.clone());
    let mut manifest = Manifest { format: 1, name: library_name, photons, seed: spec.seed, mode: MODE.name().into(), scenes: Vec::new() };
    for index in 0..count {
        // Mixed radix: the last axis varies fastest.
        let mut rest = index;
        let mut point = vec![0usize; spec.sweep.len()];
        for (i, axis) in spec.sweep.iter().enumerate().rev() {
            point[i] = rest % axis.values.len();
            rest /= axis.values.len();
        }
        let mut table = base.clone();
        let mut values = Vec::new();
        for (axis, &at) in spec.sweep.iter().zip(&point) {
            let v = axis.values[at].clone();
            values.push((axis.key.clone(), show(&v)));
            set_key(&mut table, &axis.key, v).map_err(|e| input(format!("{}: {e}", sweep_path.display())))?;
        }
        let label: Vec<String> = values.iter().map(|(k, v)| format!("{k}={v}")).collect();
        let name = format!("{}: {}", base_scene.name, label.join(", "));
        table.insert("name".into(), toml::Value::String(name.clone()));
        let file = format!("scenes/{index:04}.toml");
        let body = format!(
            "# Scene {index} of library `{}`, from {} with {}\n{}",
            manifest.name,
            base_path.display(),
            label.join(", "),
            toml::to_string(&table).map_err(|e| input(e.to_string()))?
        );
        let path = out.join(&file);
        std::fs::write(&path, body).map_err(|e| io_error(&path, e))?;
        let scene = undique::scene::load_scene_file(&path).map_err(|e| input(format!("sweep point {}: {e}", label.join(", "))))?;
        manifest.scenes.push(ManifestScene { file, name, hash: scene.hash, values });
    }
    write_manifest(out, &manifest)?;
    println!("library:     {} ({} scenes of {} photons, seed {})", out.display(), manifest.scenes.len(), photons, manifest.seed);
    println!("next:        undique library render {} --shard K/N   (K = 0 … N-1, one task each)", out.display());
    println!("then:        undique library merge {}", out.display());
    Ok(())
}

fn write_manifest(dir: &Path, m: &Manifest) -> Result<(), Failure> {
    let path = dir.join(MANIFEST);
    let json = serde_json::to_vec_pretty(m).expect("manifest serializes");
    std::fs::write(&path, json).map_err(|e| io_error(&path, e))
}

pub fn read_manifest(dir: &Path) -> Result<Manifest, String> {
    let path = dir.join(MANIFEST);
    let text = std::fs::read(&path).map_err(|e| format!("{}: {e} (is {} a library made by `undique library plan`?)", path.display(), dir.display()))?;
    let m: Manifest = serde_json::from_slice(&text).map_err(|e| format!("{}: not a library manifest: {e}", path.display()))?;
    if m.format != 1 {
        return Err(format!("{}: library format {}, this undique reads format 1", path.display(), m.format));
    }
    crate::parse_photons(&m.photons.to_string()).map_err(|e| format!("{}: photons: {e}", path.display()))?;
    if m.scenes.is_empty() || m.scenes.len() > MAX_SCENES {
        return Err(format!("{}: {} scenes (1 to {MAX_SCENES})", path.display(), m.scenes.len()));
    }
    Ok(m)
}

/// The scene of manifest entry `index`, checked against its recorded hash.
fn load_entry(dir: &Path, m: &Manifest, index: usize) -> Result<super::shard::SceneSource, Failure> {
    let entry = &m.scenes[index];
    let path = dir.join(&entry.file);
    let source = load_scene_source(Some(&path), true).map_err(|e| input(e.to_string()))?;
    if source.scene.hash != entry.hash {
        return Err(input(format!(
            "{}: the scene changed since the library was planned (hash {} against {}); plan the library again",
            path.display(),
            source.scene.hash,
            entry.hash
        )));
    }
    Ok(source)
}

fn parts_dir(dir: &Path, index: usize) -> PathBuf {
    dir.join("parts").join(format!("{index:04}"))
}

fn render(dir: &Path, shard: Option<Shard>, threads: Option<usize>) -> Result<(), Failure> {
    let m = read_manifest(dir).map_err(input)?;
    let shard = shard.unwrap_or(Shard { index: 0, count: 1 });
    // Every scene is checked before any is rendered.
    let sources = (0..m.scenes.len()).map(|i| load_entry(dir, &m, i)).collect::<Result<Vec<_>, _>>()?;
    let opts = RenderOptions { photons: m.photons, seed: m.seed, threads };
    for (i, source) in sources.iter().enumerate() {
        eprintln!("scene {}/{}: {}", i + 1, sources.len(), source.scene.name);
        render_shard(source, &opts, MODE, shard, &parts_dir(dir, i), false).map_err(|e| (e.exit_code(), e.to_string()))?;
    }
    Ok(())
}

fn merge(dir: &Path, cache_dir: Option<&Path>, outputs: bool) -> Result<(), Failure> {
    let m = read_manifest(dir).map_err(input)?;
    let cache_dir = cache_dir.map_or_else(|| dir.join("cache"), Path::to_path_buf);
    std::fs::create_dir_all(&cache_dir).map_err(|e| io_error(&cache_dir, e))?;
    for i in 0..m.scenes.len() {
        let source = load_entry(dir, &m, i)?;
        let scene = &source.scene;
        let parts_dir = parts_dir(dir, i);
        let files = partial::partial_files_in(&parts_dir)
            .map_err(|e| input(format!("{}: {e} (has `library render` run?)", parts_dir.display())))?;
        let merged = partial::merge_partials(&files).map_err(|e| input(format!("scene {i} ({}): {e}", scene.name)))?;
        let h = &merged.header;
        h.check_fits(scene).map_err(|e| input(format!("scene {i} ({}): the parts do not fit the scene: {e}", scene.name)))?;
        if (h.scene_hash.as_str(), h.photons, h.seed, h.mode.as_str()) != (scene.hash.as_str(), m.photons, m.seed, MODE.name()) {
            return Err(input(format!(
                "{}: the parts are of another run (scene {}, {} photons, seed {}, {}) than the library's",
                parts_dir.display(),
                h.scene_hash,
                h.photons,
                h.seed,
                h.mode
            )));
        }
        let result = merged.sums.to_result(scene, &h.mode, h.seed, merged.threads, merged.wall_s);
        let path = cache::cache_path(scene, m.photons, m.seed, &cache_dir);
        cache::write_file(&path, &scene.hash, m.photons, m.seed, &result).map_err(|e| io_error(&path, e))?;
        if outputs {
            let out = dir.join("out").join(format!("{i:04}"));
            undique::output::write_outputs(&out, scene, &result).map_err(|e| (1, e.to_string()))?;
        }
        println!("scene {i:04}: {} shards merged into {}", h.shards, path.display());
    }
    println!("cache:       {} ({} scenes); serve them with `undique serve --library {}`", cache_dir.display(), m.scenes.len(), dir.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dotted_keys_reach_tables_and_list_entries_and_say_what_is_wrong() {
        let mut t: toml::Table = toml::from_str("[range]\nbackground_m = 2.0\n[[cloud]]\noptical_depth = 1.0\n[[cloud]]\noptical_depth = 2.0").unwrap();
        set_key(&mut t, "cloud.1.optical_depth", toml::Value::Float(5.0)).unwrap();
        set_key(&mut t, "range.background_m", toml::Value::Float(3.0)).unwrap();
        set_key(&mut t, "cloud.0.start_m", toml::Value::Float(0.5)).unwrap();
        assert_eq!(t["cloud"][1]["optical_depth"].as_float(), Some(5.0));
        assert_eq!(t["range"]["background_m"].as_float(), Some(3.0));
        assert_eq!(t["cloud"][0]["start_m"].as_float(), Some(0.5));
        let err = |k: &str| set_key(&mut t.clone(), k, toml::Value::Float(1.0)).unwrap_err();
        assert!(err("cloud.2.optical_depth").contains("has 2 entries"), "{}", err("cloud.2.optical_depth"));
        assert!(err("cloud.x").contains("not an index"));
        assert!(err("fog.depth").contains("no `fog`"));
        assert!(err("range.background_m.x").contains("is a value"));
        assert!(err("range..x").contains("dotted key"));
    }
}
