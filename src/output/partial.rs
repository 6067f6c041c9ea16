//! Partial results: what one shard of a split render writes
//! (`undique render --shard K/N`) and `undique merge` adds up into the
//! outputs of the whole run, bit-identical to one process.
//!
//! A partial holds the order-independent integer sums of its chunks
//! ([`RunSums`]) and a header that says which run they belong to: the
//! scene's hash and text, the seed, the photon count, the mode, the crate
//! version, the shard and its chunks. File layout, little-endian:
//!
//! ```text
//! magic   8 bytes  "UNDQPART"
//! format  u32      FORMAT
//! header  u32 length + JSON (PartialHeader)
//! body    u64 length, then
//!         cube: bins × pixels × 4 i128, each zigzag LEB128 (a zero cell,
//!         most of them, takes one byte); waveform: 4 × bins tallies;
//!         waveform_total: bins tallies; received: 4 tallies;
//!         received_by_order: 4 × 4 tallies; budget: 8 wide sums;
//!         statistics: batches × 6 × (Σx, Σx²) wide sums, batches × u64
//!         photons, 6 × (Σx³, Σx⁴) wide sums, 6 × (u8 count + the largest
//!         scores as f64) (a tally = sum, sum of squares; a wide sum = 48
//!         bytes, little-endian)
//! crc     u64      CRC-64/XZ of every byte before it
//! ```
//!
//! Written atomically (temporary file, sync, rename). On reading, the
//! header length, then the body length implied by the header, are checked
//! against the file size before anything is allocated, and the CRC must
//! agree: a truncated, corrupt or foreign file is refused with the reason.

use super::{write_atomic, OutputError};
use crate::engine::exact_sum::{WideSum, WIDE_BYTES};
use crate::engine::result::ORDER_CLASSES;
use crate::engine::runner::{ChunkSet, CHUNK_PHOTONS};
use crate::engine::statistics::{StatSums, STAT_TALLIES, TOP_SCORES};
use crate::engine::sums::{RunSums, WideTally, BUDGET_FIELDS, ENGINE_REVISION};
use crate::scene::Scene;
use crate::engine::variance_reduction::VrCounts;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

pub const MAGIC: &[u8; 8] = b"UNDQPART";
/// 2: 384-bit wide sums, the engine revision in the header; 3: the history
/// statistics (batches, high moments, largest scores).
pub const FORMAT: u32 = 3;
/// Most shards of one run.
pub const MAX_SHARDS: u64 = 1_000_000;
/// File name extension of partial results.
pub const EXTENSION: &str = "undqpart";
/// Longest header accepted (it carries the scene text, itself at most 1 MiB).
const MAX_HEADER_BYTES: u64 = 4 << 20;
static CRC: crc::Crc<u64> = crc::Crc::<u64>::new(&crc::CRC_64_XZ);

/// Which run a partial belongs to, and which part of it it is.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PartialHeader {
    /// Version of undique that rendered it, and its engine revision: parts
    /// of different ones are not merged (the bits a seed gives may differ).
    pub version: String,
    pub engine_revision: u32,
    pub scene_name: String,
    pub scene_hash: String,
    /// Where the scene was read from (its tabulated files are found next to it).
    pub scene_file: String,
    /// The scene file's text.
    pub scene_toml: String,
    pub seed: u64,
    /// Photons of the whole run.
    pub photons: u64,
    /// Photons per chunk (part of what a seed means).
    pub chunk_photons: u64,
    /// `Mode::name` of the estimator.
    pub mode: String,
    pub shard: u64,
    pub shards: u64,
    pub chunks: ChunkRange,
    pub bins: usize,
    pub pixels: usize,
    /// Bits of the photon weight (J), the unit of the sums.
    pub photon_weight_bits: u64,
    /// What the part holds: chunks and photons done, events.
    pub chunks_done: u64,
    pub photons_done: u64,
    pub scatterings: u64,
    pub reflections: u64,
    pub variance_reduction: VrCounts,
    /// How it ran (not part of the result).
    pub threads: usize,
    pub wall_s: f64,
}

impl PartialHeader {
    /// Why `other` is not a part of the same run as `self`, if it is not.
    pub fn check_same_run(&self, other: &PartialHeader) -> Result<(), String> {
        let differs = |what: &str, a: &dyn std::fmt::Display, b: &dyn std::fmt::Display| Err(format!("{what} {a} against {b}"));
        if other.scene_hash != self.scene_hash {
            return differs("scene hash", &other.scene_hash, &self.scene_hash);
        }
        if other.seed != self.seed {
            return differs("seed", &other.seed, &self.seed);
        }
        if other.photons != self.photons {
            return differs("photon count", &other.photons, &self.photons);
        }
        if other.mode != self.mode {
            return differs("mode", &other.mode, &self.mode);
        }
        if other.version != self.version {
            return differs("undique version", &other.version, &self.version);
        }
        if other.engine_revision != self.engine_revision {
            return differs("engine revision", &other.engine_revision, &self.engine_revision);
        }
        if other.chunk_photons != self.chunk_photons {
            return differs("photons per chunk", &other.chunk_photons, &self.chunk_photons);
        }
        Ok(())
    }

    /// Why these parts cannot be merged by this build, if they cannot.
    pub fn check_this_build(&self) -> Result<(), String> {
        if self.engine_revision != ENGINE_REVISION || self.chunk_photons != CHUNK_PHOTONS {
            return Err(format!(
                "rendered by another engine (revision {}, {} photons per chunk; this undique: revision {ENGINE_REVISION}, {CHUNK_PHOTONS})",
                self.engine_revision, self.chunk_photons
            ));
        }
        Ok(())
    }

    /// Why the sums cannot be `scene`'s, if they cannot: their shape and
    /// photon weight must be what a render of the scene gives.
    pub fn check_fits(&self, scene: &Scene) -> Result<(), String> {
        let expected = RunSums::for_scene(scene, self.photons);
        if (self.bins, self.pixels) != (expected.bins, expected.pixels) {
            return Err(format!(
                "{} bins × {} pixels, the scene has {} × {}",
                self.bins, self.pixels, expected.bins, expected.pixels
            ));
        }
        if self.photon_weight_bits != expected.photon_weight_j.to_bits() {
            return Err(format!(
                "photon weight {:e} J, the scene's is {:e} J",
                f64::from_bits(self.photon_weight_bits),
                expected.photon_weight_j
            ));
        }
        Ok(())
    }

    /// The sums this header describes, from their encoded `body`.
    pub fn sums_from_body(&self, body: &[u8]) -> Result<RunSums, String> {
        let mut sums = RunSums::new(self.bins, self.pixels, f64::from_bits(self.photon_weight_bits), self.photons);
        decode_sums(&mut sums, body)?;
        sums.scatterings = self.scatterings;
        sums.reflections = self.reflections;
        sums.vr = self.variance_reduction;
        sums.chunks = self.chunks_done;
        sums.photons = self.photons_done;
        Ok(sums)
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ChunkRange {
    pub first: u64,
    pub end: u64,
    pub step: u64,
}

impl From<ChunkSet> for ChunkRange {
    fn from(c: ChunkSet) -> Self {
        Self { first: c.first, end: c.end, step: c.step }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum PartialError {
    #[error("{}: {message}", path.display())]
    Unreadable { path: PathBuf, message: String },
    #[error("{0}")]
    Mismatch(String),
    #[error(transparent)]
    Output(#[from] OutputError),
}

/// The partial results in `dir` (its `*.undqpart` files), in name order.
pub fn partial_files_in(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut found: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == EXTENSION) && p.is_file())
        .collect();
    found.sort();
    Ok(found)
}

/// The file name of shard `k` of `n`: `partial-0003-of-0010.undqpart`.
pub fn file_name(k: u64, n: u64) -> String {
    let digits = n.to_string().len().max(4);
    format!("partial-{k:0digits$}-of-{n:0digits$}.{EXTENSION}")
}

/// Longest LEB128 encoding of a 128-bit value.
const MAX_VARINT_BYTES: u64 = 19;

/// Bytes of the fixed-size part of a body (everything but the cube).
fn tally_bytes(bins: usize) -> Option<u64> {
    let tallies = (ORDER_CLASSES as u64 + 1).checked_mul(bins as u64)? + 4 + 4 * ORDER_CLASSES as u64;
    tallies.checked_mul(2 * WIDE_BYTES as u64)?.checked_add((BUDGET_FIELDS * WIDE_BYTES) as u64)
}

/// Bytes of the statistics of `batches` batches: (fewest, most).
fn stats_bytes(batches: usize) -> (u64, u64) {
    let (b, t, w) = (batches as u64, STAT_TALLIES as u64, WIDE_BYTES as u64);
    let fixed = b * t * 2 * w + b * 8 + t * 2 * w + t;
    (fixed, fixed + t * TOP_SCORES as u64 * 8)
}

/// Fewest and most bytes the body of sums of `bins` bins, `pixels` pixels
/// and `batches` statistics batches can take (a cube cell takes 1 to 19
/// bytes, the largest scores 0 to 100 per tally).
pub fn body_len_range(bins: usize, pixels: usize, batches: usize) -> Option<(u64, u64)> {
    let cells = (bins as u64).checked_mul(pixels as u64)?.checked_mul(4)?;
    let fixed = tally_bytes(bins)?;
    let (s0, s1) = stats_bytes(batches);
    Some((cells.checked_add(fixed + s0)?, cells.checked_mul(MAX_VARINT_BYTES)?.checked_add(fixed + s1)?))
}

fn put_varint(out: &mut Vec<u8>, x: i128) {
    let mut z = ((x << 1) ^ (x >> 127)) as u128;
    while z >= 0x80 {
        out.push((z as u8) | 0x80);
        z >>= 7;
    }
    out.push(z as u8);
}

fn get_varint(bytes: &[u8], at: &mut usize) -> Result<i128, String> {
    let mut z: u128 = 0;
    for shift in (0..MAX_VARINT_BYTES as u32 * 7).step_by(7) {
        let Some(&b) = bytes.get(*at) else { return Err("the cube ends inside a value".into()) };
        *at += 1;
        if shift == 126 && b > 0x03 {
            return Err("a cube value overflows 128 bits".into());
        }
        z |= ((b & 0x7f) as u128) << shift;
        if b & 0x80 == 0 {
            return Ok(((z >> 1) as i128) ^ -((z & 1) as i128));
        }
    }
    Err("a cube value overflows 128 bits".into())
}

/// The sums as bytes (the body of a partial file; also what MPI ranks send).
pub fn encode_sums(s: &RunSums, out: &mut Vec<u8>) {
    for &c in &s.cube {
        put_varint(out, c);
    }
    let tally = |out: &mut Vec<u8>, t: &WideTally| {
        out.extend_from_slice(&t.sum.to_le_bytes());
        out.extend_from_slice(&t.sum_sq.to_le_bytes());
    };
    for t in s.waveform.iter().chain(&s.waveform_total).chain(&s.received).chain(s.received_by_order.iter().flatten()) {
        tally(out, t);
    }
    for b in &s.budget {
        out.extend_from_slice(&b.to_le_bytes());
    }
    let st = &s.stats;
    for batch in &st.batches {
        for m in batch.iter().flatten() {
            out.extend_from_slice(&m.to_le_bytes());
        }
    }
    for n in &st.batch_photons {
        out.extend_from_slice(&n.to_le_bytes());
    }
    for m in st.high_moments.iter().flatten() {
        out.extend_from_slice(&m.to_le_bytes());
    }
    for top in &st.top {
        out.push(top.len() as u8);
        for x in top {
            out.extend_from_slice(&x.to_bits().to_le_bytes());
        }
    }
}

/// Reads sums encoded by [`encode_sums`] into `s` (of the right shape),
/// replacing its arrays; every byte of `bytes` must be used.
pub fn decode_sums(s: &mut RunSums, bytes: &[u8]) -> Result<(), String> {
    let mut at = 0;
    for c in s.cube.iter_mut() {
        *c = get_varint(bytes, &mut at)?;
    }
    let fixed = tally_bytes(s.bins).ok_or("size overflows")?;
    let (least, most) = stats_bytes(s.stats.batches.len());
    let mut rest = &bytes[at..];
    if (rest.len() as u64) < fixed + least || rest.len() as u64 > fixed + most {
        return Err(format!("{} bytes after the cube, {} to {} expected", rest.len(), fixed + least, fixed + most));
    }
    let mut take = |n: usize| -> Result<&[u8], String> {
        if rest.len() < n {
            return Err("the statistics end early".into());
        }
        let (b, r) = rest.split_at(n);
        rest = r;
        Ok(b)
    };
    let mut wide = || take(WIDE_BYTES).map(|b| WideSum::from_le_bytes(b.try_into().expect("WIDE_BYTES bytes")));
    let tallies = s
        .waveform
        .iter_mut()
        .chain(s.waveform_total.iter_mut())
        .chain(s.received.iter_mut())
        .chain(s.received_by_order.iter_mut().flatten());
    for t in tallies {
        t.sum = wide()?;
        t.sum_sq = wide()?;
    }
    for b in s.budget.iter_mut() {
        *b = wide()?;
    }
    let st = &mut s.stats;
    for m in st.batches.iter_mut().flatten().flatten() {
        *m = wide()?;
    }
    for n in st.batch_photons.iter_mut() {
        *n = u64::from_le_bytes(take(8)?.try_into().expect("8 bytes"));
    }
    for m in st.high_moments.iter_mut().flatten() {
        *m = take(WIDE_BYTES).map(|b| WideSum::from_le_bytes(b.try_into().expect("WIDE_BYTES bytes")))?;
    }
    for top in st.top.iter_mut() {
        let count = take(1)?[0] as usize;
        if count > TOP_SCORES {
            return Err(format!("{count} largest scores, at most {TOP_SCORES}"));
        }
        top.clear();
        for _ in 0..count {
            top.push(f64::from_bits(u64::from_le_bytes(take(8)?.try_into().expect("8 bytes"))));
        }
        if top.windows(2).any(|p| p[0] < p[1]) || top.iter().any(|x| !x.is_finite()) {
            return Err("the largest scores are not a descending list of numbers".into());
        }
    }
    if !rest.is_empty() {
        return Err(format!("{} bytes left after the statistics", rest.len()));
    }
    Ok(())
}

/// Writes a partial result to `path`.
pub fn write_partial(path: &Path, header: &PartialHeader, sums: &RunSums) -> Result<(), OutputError> {
    let json = serde_json::to_vec(header).expect("header serializes");
    let mut bytes = Vec::new();
    bytes.extend_from_slice(MAGIC);
    bytes.extend_from_slice(&FORMAT.to_le_bytes());
    bytes.extend_from_slice(&(json.len() as u32).to_le_bytes());
    bytes.extend_from_slice(&json);
    let mut body = Vec::new();
    encode_sums(sums, &mut body);
    bytes.extend_from_slice(&(body.len() as u64).to_le_bytes());
    bytes.extend_from_slice(&body);
    drop(body);
    let crc = CRC.checksum(&bytes);
    write_atomic(path, |w| {
        w.write_all(&bytes)?;
        w.write_all(&crc.to_le_bytes())
    })
}

/// Reads and checks the header of a partial result (not its body).
pub fn read_partial_header(path: &Path) -> Result<PartialHeader, PartialError> {
    Ok(open_partial(path)?.1)
}

/// Opens a partial result: the reader positioned at the body, the header,
/// the bytes before the body (for the checksum) and the body length, all
/// checked against the file size.
fn open_partial(path: &Path) -> Result<(std::io::BufReader<std::fs::File>, PartialHeader, Vec<u8>, u64), PartialError> {
    let bad = |message: String| PartialError::Unreadable { path: path.to_path_buf(), message };
    let meta = std::fs::metadata(path).map_err(|e| bad(e.to_string()))?;
    if !meta.is_file() {
        return Err(bad("not a regular file".into()));
    }
    let size = meta.len();
    let mut file = std::io::BufReader::new(std::fs::File::open(path).map_err(|e| bad(e.to_string()))?);
    let mut head = vec![0u8; 16];
    file.read_exact(&mut head).map_err(|_| bad("too short to be a partial result".into()))?;
    if &head[..8] != MAGIC {
        return Err(bad("not a partial result (no UNDQPART magic)".into()));
    }
    let format = u32::from_le_bytes(head[8..12].try_into().expect("4 bytes"));
    if format != FORMAT {
        return Err(bad(format!("partial-result format {format}, this undique reads format {FORMAT}")));
    }
    let header_len = u32::from_le_bytes(head[12..16].try_into().expect("4 bytes")) as u64;
    if header_len > MAX_HEADER_BYTES || 16 + header_len + 16 > size {
        return Err(bad(format!("header of {header_len} bytes does not fit a file of {size} bytes (truncated?)")));
    }
    head.resize(16 + header_len as usize, 0);
    file.read_exact(&mut head[16..]).map_err(|e| bad(e.to_string()))?;
    let header: PartialHeader =
        serde_json::from_slice(&head[16..]).map_err(|e| bad(format!("header is not a partial-result header: {e}")))?;
    let mut len = [0u8; 8];
    file.read_exact(&mut len).map_err(|_| bad("truncated before its body".into()))?;
    head.extend_from_slice(&len);
    let body = u64::from_le_bytes(len);
    let batches = StatSums::batch_count(header.photons);
    let (least, most) =
        body_len_range(header.bins, header.pixels, batches).ok_or_else(|| bad("header gives an impossible size".into()))?;
    // The body's length bounds the cube the header may claim, before anything is allocated.
    if body < least || body > most || size != 16 + header_len + 8 + body + 8 {
        return Err(bad(format!(
            "{size} bytes, which its header ({} bins × {} pixels, body of {body} bytes) does not account for (truncated or damaged)",
            header.bins, header.pixels
        )));
    }
    Ok((file, header, head, body))
}

/// Reads a partial result: its header and its sums.
pub fn read_partial(path: &Path) -> Result<(PartialHeader, RunSums), PartialError> {
    let bad = |message: String| PartialError::Unreadable { path: path.to_path_buf(), message };
    let (mut file, header, head, body) = open_partial(path)?;
    let mut rest = vec![0u8; (body + 8) as usize];
    file.read_exact(&mut rest).map_err(|e| bad(e.to_string()))?;
    let (body_bytes, crc_bytes) = rest.split_at(body as usize);
    let mut digest = CRC.digest();
    digest.update(&head);
    digest.update(body_bytes);
    if digest.finalize() != u64::from_le_bytes(crc_bytes.try_into().expect("8 bytes")) {
        return Err(bad("checksum mismatch (damaged file)".into()));
    }
    let sums = header.sums_from_body(body_bytes).map_err(bad)?;
    Ok((header, sums))
}

/// The parts of one run, checked and added up.
pub struct Merged {
    /// The first part's header (the run's identity).
    pub header: PartialHeader,
    pub sums: RunSums,
    /// Largest thread count and wall time of one part.
    pub threads: usize,
    pub wall_s: f64,
}

/// Checks that the files `paths` are the shards of one run, each once and
/// none missing (from their headers, before any body is read; only the
/// first header is kept), then adds them up one file at a time (in any
/// order: the sums are exact).
pub fn merge_partials(paths: &[PathBuf]) -> Result<Merged, PartialError> {
    let mismatch = |m: String| Err(PartialError::Mismatch(m));
    let Some(first_path) = paths.first() else {
        return mismatch("no partial results given".into());
    };
    let first = read_partial_header(first_path)?;
    first.check_this_build().map_err(|e| PartialError::Mismatch(format!("{}: {e}", first_path.display())))?;
    if first.shards == 0 || first.shards > MAX_SHARDS {
        return mismatch(format!("{}: {} shards (1 to {MAX_SHARDS})", first_path.display(), first.shards));
    }
    // Shard → (file, digest of its header): the bodies are read against these.
    let mut seen: BTreeMap<u64, (PathBuf, u64)> = BTreeMap::new();
    for path in paths {
        let h = if path == first_path { first.clone() } else { read_partial_header(path)? };
        first.check_same_run(&h).map_err(|e| {
            PartialError::Mismatch(format!("{} is not a part of the same run as {}: {e}", path.display(), first_path.display()))
        })?;
        if h.shards != first.shards {
            return mismatch(format!(
                "{} is not a part of the same run as {}: shard count {} against {}",
                path.display(),
                first_path.display(),
                h.shards,
                first.shards
            ));
        }
        if h.shard >= h.shards {
            return mismatch(format!("{}: shard {} of {} does not exist", path.display(), h.shard, h.shards));
        }
        let set = ChunkSet::shard(h.photons, h.shard, h.shards);
        let expected: ChunkRange = set.into();
        if h.chunks != expected || h.chunks_done != set.len() || h.photons_done != set.photons(h.photons) {
            return mismatch(format!(
                "{}: shard {} of {} should hold chunks {}..{}, it holds {}..{} ({} done)",
                path.display(),
                h.shard,
                h.shards,
                expected.first,
                expected.end,
                h.chunks.first,
                h.chunks.end,
                h.chunks_done
            ));
        }
        let shard = h.shard;
        if let Some((other, _)) = seen.insert(shard, (path.clone(), header_digest(&h))) {
            return mismatch(format!("shard {shard} of {} is given twice: {} and {}", first.shards, other.display(), path.display()));
        }
    }
    let missing = first.shards - seen.len() as u64;
    if missing > 0 {
        let absent = (0..first.shards).filter(|k| !seen.contains_key(k));
        let list: Vec<String> = absent.clone().take(10).map(|k| k.to_string()).collect();
        let more = if missing > 10 { format!(" and {} more", missing - 10) } else { String::new() };
        let example = absent.clone().next().expect("a missing shard");
        return mismatch(format!(
            "{missing} of {} shards missing: shard {}{more} (expected files like {})",
            first.shards,
            list.join(", "),
            file_name(example, first.shards)
        ));
    }
    let mut total: Option<RunSums> = None;
    let (mut threads, mut wall_s) = (0, 0.0f64);
    for (path, checked) in seen.values() {
        let (h, sums) = read_partial(path)?;
        if header_digest(&h) != *checked {
            return mismatch(format!("{} changed while it was being merged", path.display()));
        }
        match &mut total {
            None => total = Some(sums),
            Some(t) => t.merge(&sums).map_err(|e| PartialError::Mismatch(format!("{}: {e}", path.display())))?,
        }
        threads = threads.max(h.threads);
        wall_s = wall_s.max(h.wall_s);
    }
    let total = total.expect("at least one part");
    if total.photons != first.photons {
        return mismatch(format!("the parts hold {} photons, the run has {}", total.photons, first.photons));
    }
    Ok(Merged { header: first, sums: total, threads, wall_s })
}

/// A digest of a header, kept for each part between reading the headers
/// and reading the bodies instead of the header (whose scene text can be a
/// MiB).
fn header_digest(h: &PartialHeader) -> u64 {
    CRC.checksum(&serde_json::to_vec(h).expect("header serializes"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sample_sums() -> RunSums {
        let mut s = RunSums::new(3, 2, 1.5e-12, 10);
        for (i, c) in s.cube.iter_mut().enumerate() {
            *c = match i % 6 {
                0 => 0,
                1 => i128::MAX,
                2 => i128::MIN,
                3 => -1,
                4 => (i as i128) << 90,
                _ => -(i as i128) * 12345,
            };
        }
        s.waveform[4].sum.add_f64(3e-12, 1.5e-12);
        s.budget[7].add_f64(-2e-13, 1.5e-12);
        s.stats.batches[3][2][1].add_f64(7e-30, 1.0);
        s.stats.batch_photons = (0..s.stats.batches.len() as u64).map(|b| b * 3 + 1).collect();
        s.stats.high_moments[1][0].add_f64(-5e-40, 1.0);
        s.stats.top[2] = vec![3e-12, 2e-12, 2e-12, 1e-15];
        s
    }

    #[test]
    fn sums_round_trip_through_bytes() {
        let s = sample_sums();
        let mut bytes = Vec::new();
        encode_sums(&s, &mut bytes);
        let (least, most) = body_len_range(s.bins, s.pixels, s.stats.batches.len()).unwrap();
        assert!((least..=most).contains(&(bytes.len() as u64)));
        let mut back = RunSums::new(3, 2, 1.5e-12, 10);
        decode_sums(&mut back, &bytes).unwrap();
        assert_eq!(back, s);
        // One byte more or less is refused.
        bytes.push(0);
        assert!(decode_sums(&mut back, &bytes).is_err());
        bytes.truncate(bytes.len() - 2);
        assert!(decode_sums(&mut back, &bytes).is_err());
    }

    #[test]
    fn a_damaged_partial_file_is_refused_with_the_reason() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(file_name(0, 1));
        let sums = sample_sums();
        let header = sample_header();
        write_partial(&path, &header, &sums).unwrap();
        let (h, back) = read_partial(&path).unwrap();
        assert_eq!((h, back.cube), (header, sums.cube.clone()));
        damaged(&path);
    }

    fn sample_header() -> PartialHeader {
        PartialHeader {
            version: "x".into(),
            engine_revision: ENGINE_REVISION,
            scene_name: "s".into(),
            scene_hash: "h".into(),
            scene_file: "f".into(),
            scene_toml: String::new(),
            seed: 1,
            photons: 10,
            chunk_photons: CHUNK_PHOTONS,
            mode: "direct".into(),
            shard: 0,
            shards: 1,
            chunks: ChunkSet::shard(10, 0, 1).into(),
            bins: 3,
            pixels: 2,
            photon_weight_bits: 1.5e-12f64.to_bits(),
            chunks_done: 1,
            photons_done: 10,
            scatterings: 0,
            reflections: 0,
            variance_reduction: VrCounts::default(),
            threads: 1,
            wall_s: 0.0,
        }
    }

    fn damaged(path: &Path) {
        let good = std::fs::read(path).unwrap();
        let reason = |bytes: &[u8]| {
            std::fs::write(path, bytes).unwrap();
            read_partial(path).unwrap_err().to_string()
        };
        assert!(reason(&good[..good.len() - 1]).contains("truncated"), "{}", reason(&good[..good.len() - 1]));
        let mut flipped = good.clone();
        let at = flipped.len() - 20;
        flipped[at] ^= 1;
        assert!(reason(&flipped).contains("checksum"));
        assert!(reason(b"not a partial at all").contains("magic"));
        assert!(reason(b"UND").contains("too short"));
    }

    /// A file with a good checksum whose header lies about the shape or the split.
    fn write_with_header(path: &Path, header: &PartialHeader, body: &[u8]) {
        let json = serde_json::to_vec(header).unwrap();
        let mut bytes = MAGIC.to_vec();
        bytes.extend_from_slice(&FORMAT.to_le_bytes());
        bytes.extend_from_slice(&(json.len() as u32).to_le_bytes());
        bytes.extend_from_slice(&json);
        bytes.extend_from_slice(&(body.len() as u64).to_le_bytes());
        bytes.extend_from_slice(body);
        let crc = CRC.checksum(&bytes);
        bytes.extend_from_slice(&crc.to_le_bytes());
        std::fs::write(path, bytes).unwrap();
    }

    #[test]
    fn a_lying_header_is_refused_before_anything_is_allocated() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("lie.undqpart");
        let mut h = sample_header();
        let mut body = Vec::new();
        encode_sums(&sample_sums(), &mut body);
        // A cube of 10¹² cells in a file of a few hundred bytes.
        h.bins = 1_000_000;
        h.pixels = 1_000_000;
        write_with_header(&path, &h, &body);
        let e = read_partial(&path).unwrap_err().to_string();
        assert!(e.contains("does not account for"), "{e}");
        // 10¹⁸ shards: refused, not counted.
        let mut h = sample_header();
        h.shards = 1_000_000_000_000_000_000;
        write_with_header(&path, &h, &body);
        let e = merge_partials(std::slice::from_ref(&path)).err().unwrap().to_string();
        assert!(e.contains("shards (1 to 1000000)"), "{e}");
        // Another engine's parts.
        let mut h = sample_header();
        h.engine_revision += 1;
        write_with_header(&path, &h, &body);
        let e = merge_partials(&[path]).err().unwrap().to_string();
        assert!(e.contains("another engine"), "{e}");
    }

    proptest! {
        #[test]
        fn decoding_any_bytes_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
            let mut s = RunSums::new(2, 3, 1.0, 10);
            let _ = decode_sums(&mut s, &bytes);
        }

        #[test]
        fn reading_any_file_never_panics(tail in proptest::collection::vec(any::<u8>(), 0..300), len in 0u32..400) {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("x.undqpart");
            let mut bytes = MAGIC.to_vec();
            bytes.extend_from_slice(&FORMAT.to_le_bytes());
            bytes.extend_from_slice(&len.to_le_bytes());
            bytes.extend_from_slice(&tail);
            std::fs::write(&path, &bytes).unwrap();
            let _ = read_partial(&path);
        }
    }
}
