//! On-disk cache of render results, keyed by scene hash, photon count and
//! seed, so that a restarted emulator loads its scenes instantly.
//!
//! File `<cache_dir>/<scene hash>-<photons>-<seed>.undqcube`, little-endian:
//!
//! ```text
//! magic      8 bytes  "UNDQCUBE"
//! version    u32      FORMAT_VERSION
//! crate      str      version of undique that rendered it (a different one re-renders)
//! key        str hash, u64 photons, u64 seed
//! result     every field of RenderResult in declaration order
//!            (str = u64 length + UTF-8; f64 as IEEE bits; vectors = u64 length + items)
//! crc        u64      CRC-64/XZ of every byte before it
//! ```
//!
//! Written to a temporary file in the same directory, flushed, synced and
//! renamed into place, so a reader never sees a partial file. On load every
//! length is checked against the file size before anything is allocated,
//! the shape must match (cube = bins × height × width × 4, waveform =
//! order classes × bins), the key must match and the CRC must agree; any
//! failure means the file is rendered again and replaced (never a panic).

use crate::engine::result::{EnergyBudget, RenderResult, Tally, ORDER_CLASSES};
use crate::engine::statistics::{Statistics, TallyStatistics};
use crate::engine::variance_reduction::VrCounts;
use crate::engine::{self, EngineError, Progress, RenderOptions};
use crate::scene::{Scene, TimeBinning};
use std::fs::{self, File};
use std::io::{self, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

pub const MAGIC: &[u8; 8] = b"UNDQCUBE";
/// 4: the engine's sums became exact fixed point (the last bits of results
/// changed); 5: the statistical checks of the tallies.
pub const FORMAT_VERSION: u32 = 5;
static CRC: crc::Crc<u64> = crc::Crc::<u64>::new(&crc::CRC_64_XZ);

#[derive(Debug, thiserror::Error)]
pub enum CacheError {
    #[error("render failed: {0}")]
    Engine(#[from] EngineError),
    #[error("cache directory {path}: {source}")]
    Dir { path: PathBuf, source: io::Error },
}

/// What `load_or_render_report` did.
#[derive(Debug)]
pub enum CacheOutcome {
    /// Loaded from the cache file.
    Hit,
    /// No cache file: rendered (and written unless `write_error`).
    Rendered { write_error: Option<io::Error> },
    /// A cache file existed but was unusable (reason); rendered again.
    Replaced { reason: String, write_error: Option<io::Error> },
}

impl CacheOutcome {
    pub fn is_hit(&self) -> bool {
        matches!(self, CacheOutcome::Hit)
    }
}

/// The cache file of a scene, photon count and seed.
pub fn cache_path(scene: &Scene, photons: u64, seed: u64, cache_dir: &Path) -> PathBuf {
    cache_dir.join(format!("{}-{photons}-{seed}-semi-analytic.undqcube", scene_key(scene)))
}

fn scene_key(scene: &Scene) -> String {
    if scene.hash.is_empty() {
        scene.compute_hash()
    } else {
        scene.hash.clone()
    }
}

/// Loads the render of `scene` from `cache_dir`, or renders it (all cores;
/// the result does not depend on the thread count) and stores it. A cache
/// file that cannot be written is reported on stderr and otherwise ignored.
pub fn load_or_render(
    scene: &Scene,
    photons: u64,
    seed: u64,
    cache_dir: &Path,
    progress: Option<Progress>,
) -> Result<RenderResult, CacheError> {
    let (result, outcome) = load_or_render_report(scene, photons, seed, cache_dir, progress)?;
    if let CacheOutcome::Rendered { write_error: Some(e) } | CacheOutcome::Replaced { write_error: Some(e), .. } = &outcome {
        eprintln!("warning: cannot write the scene cache in {}: {e}", cache_dir.display());
    }
    Ok(result)
}

/// [`load_or_render`], also saying whether the cache was used.
pub fn load_or_render_report(
    scene: &Scene,
    photons: u64,
    seed: u64,
    cache_dir: &Path,
    progress: Option<Progress>,
) -> Result<(RenderResult, CacheOutcome), CacheError> {
    fs::create_dir_all(cache_dir).map_err(|source| CacheError::Dir { path: cache_dir.to_path_buf(), source })?;
    let path = cache_path(scene, photons, seed, cache_dir);
    let key = scene_key(scene);
    let mut reason = None;
    match read_file(&path, &key, photons, seed) {
        Ok(r) => {
            if let Some(p) = progress {
                p(photons, photons);
            }
            return Ok((r, CacheOutcome::Hit));
        }
        Err(e) if e.kind() == io::ErrorKind::NotFound => {}
        Err(e) => reason = Some(e.to_string()),
    }
    // The semi-analytic estimator, as `undique render` uses by default.
    let mode = engine::Mode::SemiAnalytic(engine::ApertureSampling::Auto);
    let result = engine::render_with(scene, &RenderOptions { photons, seed, threads: None }, mode, &mut [], progress)?;
    let write_error = write_file(&path, &key, photons, seed, &result).err();
    let outcome = match reason {
        None => CacheOutcome::Rendered { write_error },
        Some(reason) => CacheOutcome::Replaced { reason, write_error },
    };
    Ok((result, outcome))
}

// ---------------------------------------------------------------- writing

struct Out<W: Write> {
    w: W,
    crc: crc::Digest<'static, u64>,
}

impl<W: Write> Out<W> {
    fn bytes(&mut self, b: &[u8]) -> io::Result<()> {
        self.crc.update(b);
        self.w.write_all(b)
    }
    fn u64(&mut self, v: u64) -> io::Result<()> {
        self.bytes(&v.to_le_bytes())
    }
    fn f64(&mut self, v: f64) -> io::Result<()> {
        self.u64(v.to_bits())
    }
    fn str(&mut self, s: &str) -> io::Result<()> {
        self.u64(s.len() as u64)?;
        self.bytes(s.as_bytes())
    }
    fn tally(&mut self, t: &Tally) -> io::Result<()> {
        self.f64(t.sum)?;
        self.f64(t.sum_sq)
    }
    fn f64s(&mut self, v: &[f64]) -> io::Result<()> {
        self.u64(v.len() as u64)?;
        let mut buf = [0u8; 8 * 1024];
        for chunk in v.chunks(1024) {
            for (o, x) in buf.chunks_exact_mut(8).zip(chunk) {
                o.copy_from_slice(&x.to_bits().to_le_bytes());
            }
            self.bytes(&buf[..chunk.len() * 8])?;
        }
        Ok(())
    }
    fn tallies(&mut self, v: &[Tally]) -> io::Result<()> {
        self.u64(v.len() as u64)?;
        v.iter().try_for_each(|t| self.tally(t))
    }
}

fn encode<W: Write>(o: &mut Out<W>, key: &str, photons: u64, seed: u64, r: &RenderResult) -> io::Result<()> {
    o.bytes(MAGIC)?;
    o.bytes(&FORMAT_VERSION.to_le_bytes())?;
    o.str(env!("CARGO_PKG_VERSION"))?;
    o.str(key)?;
    o.u64(photons)?;
    o.u64(seed)?;
    o.str(&r.scene_name)?;
    o.str(&r.scene_hash)?;
    o.u64(r.seed)?;
    o.u64(r.photons)?;
    o.u64(r.interactions)?;
    o.u64(r.scatterings)?;
    o.str(&r.mode)?;
    o.f64(r.wall_s)?;
    o.u64(r.threads as u64)?;
    o.f64(r.time_bins.start_s)?;
    o.f64(r.time_bins.bin_width_s)?;
    o.u64(r.time_bins.bins as u64)?;
    o.u64(r.width as u64)?;
    o.u64(r.height as u64)?;
    o.f64(r.pixel_pitch_m)?;
    o.f64s(&r.cube)?;
    o.u64(r.waveform.len() as u64)?;
    for w in &r.waveform {
        o.tallies(w)?;
    }
    o.tallies(&r.waveform_total)?;
    r.received.iter().try_for_each(|t| o.tally(t))?;
    for row in &r.received_by_order {
        row.iter().try_for_each(|t| o.tally(t))?;
    }
    let b = &r.budget;
    for v in [b.launched_j, b.captured_j, b.absorbed_medium_j, b.absorbed_background_j, b.absorbed_targets_j, b.escaped_j, b.timed_out_j, b.vr_weight_change_j] {
        o.f64(v)?;
    }
    o.f64(r.refractive_index)?;
    let v = &r.variance_reduction;
    for n in [v.forced_splits, v.window_splits, v.roulette_killed, v.roulette_survived, v.receiver_biased] {
        o.u64(n)?;
    }
    // The statistical checks: a flag, then batches, photons and per tally its figures.
    match &r.statistics {
        None => o.u64(0)?,
        Some(st) => {
            o.u64(1)?;
            o.u64(st.batches as u64)?;
            o.u64(st.photons)?;
            o.u64(st.tallies.len() as u64)?;
            for t in &st.tallies {
                o.str(&t.tally)?;
                for x in [t.sum_j, t.share, t.relative_error, t.batch_relative_error, t.vov, t.fom_ratio, t.tail_slope.unwrap_or(f64::NAN), t.largest_history_share] {
                    o.f64(x)?;
                }
                o.u64(t.checked as u64)?;
                o.u64(t.failed.len() as u64)?;
                for f in &t.failed {
                    o.str(f)?;
                }
            }
        }
    }
    let crc = std::mem::replace(&mut o.crc, CRC.digest()).finalize();
    o.w.write_all(&crc.to_le_bytes())
}

/// Writes the cache file atomically (temporary file + rename).
pub fn write_file(path: &Path, key: &str, photons: u64, seed: u64, r: &RenderResult) -> io::Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.subsec_nanos());
    let tmp = dir.join(format!(".{name}.tmp{}.{nanos}", std::process::id()));
    let result = (|| {
        let file = File::create(&tmp)?;
        let mut o = Out { w: BufWriter::with_capacity(1 << 20, file), crc: CRC.digest() };
        encode(&mut o, key, photons, seed, r)?;
        let file = o.w.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        drop(file);
        fs::rename(&tmp, path)?;
        // Make the rename durable where the platform allows it.
        if let Ok(d) = File::open(dir) {
            let _ = d.sync_all();
        }
        Ok(())
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

// ---------------------------------------------------------------- reading

struct In<R: Read> {
    r: R,
    remaining: u64,
    crc: crc::Digest<'static, u64>,
}

fn bad(msg: impl Into<String>) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidData, msg.into())
}

impl<R: Read> In<R> {
    fn bytes(&mut self, buf: &mut [u8]) -> io::Result<()> {
        if (buf.len() as u64) > self.remaining {
            return Err(bad("cache file is truncated"));
        }
        self.r.read_exact(buf)?;
        self.remaining -= buf.len() as u64;
        self.crc.update(buf);
        Ok(())
    }
    fn u64(&mut self) -> io::Result<u64> {
        let mut b = [0u8; 8];
        self.bytes(&mut b)?;
        Ok(u64::from_le_bytes(b))
    }
    fn f64(&mut self) -> io::Result<f64> {
        Ok(f64::from_bits(self.u64()?))
    }
    fn usize(&mut self) -> io::Result<usize> {
        usize::try_from(self.u64()?).map_err(|_| bad("size does not fit in memory"))
    }
    /// A count of items of `item_bytes` each, checked against what is left.
    fn len(&mut self, item_bytes: u64) -> io::Result<usize> {
        let n = self.u64()?;
        if n.checked_mul(item_bytes).is_none_or(|b| b > self.remaining) {
            return Err(bad(format!("length {n} exceeds the file")));
        }
        usize::try_from(n).map_err(|_| bad("size does not fit in memory"))
    }
    fn str(&mut self) -> io::Result<String> {
        let n = self.len(1)?;
        let mut b = vec![0u8; n];
        self.bytes(&mut b)?;
        String::from_utf8(b).map_err(|_| bad("string is not UTF-8"))
    }
    fn tally(&mut self) -> io::Result<Tally> {
        Ok(Tally { sum: self.f64()?, sum_sq: self.f64()? })
    }
    fn f64s(&mut self) -> io::Result<Vec<f64>> {
        let n = self.len(8)?;
        let mut v = Vec::with_capacity(n);
        let mut buf = [0u8; 8 * 1024];
        while v.len() < n {
            let k = (n - v.len()).min(1024);
            self.bytes(&mut buf[..k * 8])?;
            v.extend(buf[..k * 8].chunks_exact(8).map(|b| f64::from_bits(u64::from_le_bytes(b.try_into().expect("8 bytes")))));
        }
        Ok(v)
    }
    fn tallies(&mut self) -> io::Result<Vec<Tally>> {
        let n = self.len(16)?;
        (0..n).map(|_| self.tally()).collect()
    }
}

/// Reads and validates a cache file (see the module doc).
pub fn read_file(path: &Path, key: &str, photons: u64, seed: u64) -> io::Result<RenderResult> {
    let file = File::open(path)?;
    let size = file.metadata()?.len();
    let mut i = In { r: BufReader::with_capacity(1 << 20, file), remaining: size.saturating_sub(8), crc: CRC.digest() };
    if size < 8 {
        return Err(bad("cache file is truncated"));
    }
    let mut magic = [0u8; 8];
    i.bytes(&mut magic)?;
    if &magic != MAGIC {
        return Err(bad("not an undique cache file"));
    }
    let mut v = [0u8; 4];
    i.bytes(&mut v)?;
    let version = u32::from_le_bytes(v);
    if version != FORMAT_VERSION {
        return Err(bad(format!("cache format version {version}, expected {FORMAT_VERSION}")));
    }
    let crate_version = i.str()?;
    if crate_version != env!("CARGO_PKG_VERSION") {
        return Err(bad(format!("rendered by undique {crate_version}")));
    }
    let (k, p, s) = (i.str()?, i.u64()?, i.u64()?);
    if k != key || p != photons || s != seed {
        return Err(bad("cache file is for another scene, photon count or seed"));
    }
    let scene_name = i.str()?;
    let scene_hash = i.str()?;
    let r_seed = i.u64()?;
    let r_photons = i.u64()?;
    let interactions = i.u64()?;
    let scatterings = i.u64()?;
    let mode = i.str()?;
    let wall_s = i.f64()?;
    let threads = i.usize()?;
    let time_bins = TimeBinning { start_s: i.f64()?, bin_width_s: i.f64()?, bins: i.usize()? };
    let width = i.usize()?;
    let height = i.usize()?;
    let pixel_pitch_m = i.f64()?;
    let expected = time_bins.bins.checked_mul(width).and_then(|x| x.checked_mul(height)).and_then(|x| x.checked_mul(4));
    let cube = i.f64s()?;
    if Some(cube.len()) != expected {
        return Err(bad("cube size does not match its shape"));
    }
    let orders = i.len(8)?;
    if orders != ORDER_CLASSES {
        return Err(bad("waveform has the wrong number of order classes"));
    }
    let mut waveform = Vec::with_capacity(orders);
    for _ in 0..orders {
        let w = i.tallies()?;
        if w.len() != time_bins.bins {
            return Err(bad("waveform length does not match the bins"));
        }
        waveform.push(w);
    }
    let waveform_total = i.tallies()?;
    if waveform_total.len() != time_bins.bins {
        return Err(bad("waveform length does not match the bins"));
    }
    let mut received = [Tally::default(); 4];
    for t in &mut received {
        *t = i.tally()?;
    }
    let mut received_by_order = [[Tally::default(); 4]; ORDER_CLASSES];
    for row in &mut received_by_order {
        for t in row.iter_mut() {
            *t = i.tally()?;
        }
    }
    let budget = EnergyBudget {
        launched_j: i.f64()?,
        captured_j: i.f64()?,
        absorbed_medium_j: i.f64()?,
        absorbed_background_j: i.f64()?,
        absorbed_targets_j: i.f64()?,
        escaped_j: i.f64()?,
        timed_out_j: i.f64()?,
        vr_weight_change_j: i.f64()?,
    };
    let refractive_index = i.f64()?;
    let variance_reduction = VrCounts {
        forced_splits: i.u64()?,
        window_splits: i.u64()?,
        roulette_killed: i.u64()?,
        roulette_survived: i.u64()?,
        receiver_biased: i.u64()?,
    };
    let statistics = match i.u64()? {
        0 => None,
        1 => {
            let batches = i.usize()?;
            let photons = i.u64()?;
            let count = i.usize()?;
            if count > 64 {
                return Err(bad("too many statistics tallies"));
            }
            let mut tallies = Vec::with_capacity(count);
            for _ in 0..count {
                let tally = i.str()?;
                let mut x = [0.0; 8];
                for v in x.iter_mut() {
                    *v = i.f64()?;
                }
                let checked = i.u64()? == 1;
                let n = i.usize()?;
                if n > 64 {
                    return Err(bad("too many failed checks"));
                }
                let failed = (0..n).map(|_| i.str()).collect::<io::Result<Vec<_>>>()?;
                tallies.push(TallyStatistics {
                    tally,
                    sum_j: x[0],
                    share: x[1],
                    relative_error: x[2],
                    batch_relative_error: x[3],
                    vov: x[4],
                    fom_ratio: x[5],
                    tail_slope: (!x[6].is_nan()).then_some(x[6]),
                    largest_history_share: x[7],
                    checked,
                    failed,
                });
            }
            Some(Statistics { batches, photons, tallies })
        }
        _ => return Err(bad("bad statistics flag")),
    };
    if i.remaining != 0 {
        return Err(bad("trailing bytes after the result"));
    }
    let computed = i.crc.finalize();
    let mut c = [0u8; 8];
    i.r.read_exact(&mut c)?;
    if u64::from_le_bytes(c) != computed {
        return Err(bad("checksum mismatch"));
    }
    Ok(RenderResult {
        scene_name,
        scene_hash,
        seed: r_seed,
        photons: r_photons,
        interactions,
        scatterings,
        mode,
        wall_s,
        threads,
        time_bins,
        width,
        height,
        pixel_pitch_m,
        cube,
        waveform,
        waveform_total,
        received,
        received_by_order,
        budget,
        refractive_index,
        variance_reduction,
        statistics,
    })
}
