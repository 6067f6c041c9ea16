//! Output writers: turn a [`RenderResult`] into files on disk.
//!
//! `write_outputs` writes, into one directory:
//!
//! * `cube.npy` — the image cube `[bin][row][col][stokes]`, float32, J;
//! * `cube.json` — the cube's axes, units and polarization reference;
//! * `image.png` — the gated, analyzed energy image: a tone-mapped colour
//!   picture with a caption (default), or 16-bit linear grayscale;
//! * `waveform.csv` — the detector-integrated waveform per scattering order;
//! * `waveform.png` — the same, plotted on a log scale with ±1σ bands;
//! * `contact_sheet.png` — with a gate sweep only: the gated frames;
//! * `summary.json` — run statistics, received energy, energy budget.
//!
//! Every file is written under a temporary name in the same directory and
//! renamed into place once complete (after `fsync`), so an interrupted run
//! never leaves a truncated file behind under a final name. The formats are
//! documented in `docs/outputs.md`.

mod csv;
mod json;
mod npy;
pub mod partial;
pub mod picture;
pub mod plot;
mod png;
mod run_pictures;
pub mod tone;

pub use self::npy::{npy_header, read_npy_f32};
pub use self::png::{gated_image_counts, GrayImage16, ImageReport, ImageScale};
pub use self::run_pictures::{GateSweep, MAX_SWEEP_STEPS};

use crate::engine::result::{RenderResult, ORDER_CLASSES};
use crate::scene::Scene;
use std::fs::{self, File};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

/// File names inside the output directory.
pub const CUBE_NPY: &str = "cube.npy";
pub const CUBE_JSON: &str = "cube.json";
pub const IMAGE_PNG: &str = "image.png";
pub const WAVEFORM_CSV: &str = "waveform.csv";
pub const WAVEFORM_PNG: &str = "waveform.png";
pub const CONTACT_SHEET_PNG: &str = "contact_sheet.png";
pub const SUMMARY_JSON: &str = "summary.json";

/// The files `write_outputs` always produces, in the order they are written
/// (`contact_sheet.png`, with a gate sweep, comes before `cube.json`).
pub const ALL_FILES: [&str; 6] = [CUBE_NPY, IMAGE_PNG, WAVEFORM_CSV, WAVEFORM_PNG, CUBE_JSON, SUMMARY_JSON];

/// Choices about the pictures (the numbers files do not depend on them).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct OutputOptions {
    /// How `image.png` is scaled.
    pub image_scale: ImageScale,
    /// Gate delays for `contact_sheet.png`; none: no contact sheet.
    pub gate_sweep: Option<GateSweep>,
}

#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// A file-system operation failed; `action` says which ("create directory", "write", …).
    #[error("cannot {action} {}: {source}", path.display())]
    Io {
        action: &'static str,
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    /// The PNG encoder refused the image.
    #[error("cannot encode {}: {source}", path.display())]
    Png {
        path: PathBuf,
        #[source]
        source: ::png::EncodingError,
    },
    /// A `.npy` file that is not a float32 C-order array this reader understands.
    #[error("{}: not a readable float32 .npy file: {message}", path.display())]
    Npy { path: PathBuf, message: String },
    /// The render result's arrays disagree with its own dimensions.
    #[error("inconsistent render result: {0}")]
    Inconsistent(String),
}

impl OutputError {
    pub(crate) fn io(action: &'static str, path: &Path) -> impl FnOnce(io::Error) -> OutputError {
        let path = path.to_path_buf();
        move |source| OutputError::Io { action, path, source }
    }
}

/// Where `write_outputs` put everything.
#[derive(Clone, Debug, PartialEq)]
pub struct OutputFiles {
    pub dir: PathBuf,
    pub cube_npy: PathBuf,
    pub cube_json: PathBuf,
    pub image_png: PathBuf,
    pub waveform_csv: PathBuf,
    pub waveform_png: PathBuf,
    /// Written only with a gate sweep.
    pub contact_sheet_png: Option<PathBuf>,
    pub summary_json: PathBuf,
    /// How `image.png` was scaled, with its numbers.
    pub image: ImageReport,
    /// Energy of one count in `image.png`, J, for the linear 16-bit image
    /// (0 when it is all black); `None` for the default colour picture.
    pub image_j_per_count: Option<f64>,
}

impl OutputFiles {
    /// Every file written, in writing order.
    pub fn all(&self) -> Vec<&Path> {
        let mut v: Vec<&Path> = vec![&self.cube_npy, &self.image_png, &self.waveform_csv, &self.waveform_png];
        v.extend(self.contact_sheet_png.as_deref());
        v.extend([self.cube_json.as_path(), self.summary_json.as_path()]);
        v
    }

    /// The names of the files written, in writing order.
    pub fn names(&self) -> Vec<String> {
        self.all().iter().filter_map(|p| p.file_name()).map(|n| n.to_string_lossy().into_owned()).collect()
    }
}

/// Writes all output files for `result` (rendered from `scene`) into `dir`,
/// creating it (and its parents) if missing. The scene supplies the camera
/// gate and analyzer for `image.png`; everything else comes from `result`.
/// The pictures are drawn with the default [`OutputOptions`].
pub fn write_outputs(dir: &Path, scene: &Scene, result: &RenderResult) -> Result<OutputFiles, OutputError> {
    write_outputs_with(dir, scene, result, &OutputOptions::default())
}

/// [`write_outputs`] with a choice of image scale and an optional gate sweep.
pub fn write_outputs_with(dir: &Path, scene: &Scene, result: &RenderResult, options: &OutputOptions) -> Result<OutputFiles, OutputError> {
    check_consistency(result)?;
    if let Some(sweep) = &options.gate_sweep {
        sweep.check()?;
    }
    fs::create_dir_all(dir).map_err(OutputError::io("create directory", dir))?;

    let cube_npy = dir.join(CUBE_NPY);
    npy::write_cube(&cube_npy, result)?;
    let image_png = dir.join(IMAGE_PNG);
    let image = self::png::write_image(&image_png, scene, result, options.image_scale)?;
    let waveform_csv = dir.join(WAVEFORM_CSV);
    csv::write_waveform(&waveform_csv, result)?;
    let waveform_png = dir.join(WAVEFORM_PNG);
    run_pictures::write_waveform_png(&waveform_png, scene, result)?;
    let contact_sheet_png = match &options.gate_sweep {
        Some(sweep) => {
            let path = dir.join(CONTACT_SHEET_PNG);
            run_pictures::write_contact_sheet(&path, scene, result, sweep)?;
            Some(path)
        }
        None => None,
    };
    let files = OutputFiles {
        dir: dir.to_path_buf(),
        cube_npy,
        cube_json: dir.join(CUBE_JSON),
        image_png,
        waveform_csv,
        waveform_png,
        contact_sheet_png,
        summary_json: dir.join(SUMMARY_JSON),
        image_j_per_count: image.j_per_count,
        image,
    };
    json::write_cube_json(&files.cube_json, result, &files.image)?;
    json::write_summary_json(&files.summary_json, scene, result, &files.image, &files.names(), options)?;
    Ok(files)
}

fn check_consistency(r: &RenderResult) -> Result<(), OutputError> {
    let bins = r.time_bins.bins;
    let expected = bins
        .checked_mul(r.height)
        .and_then(|x| x.checked_mul(r.width))
        .and_then(|x| x.checked_mul(4))
        .ok_or_else(|| OutputError::Inconsistent("cube dimensions overflow".into()))?;
    if r.cube.len() != expected {
        return Err(OutputError::Inconsistent(format!(
            "cube has {} values, expected bins×height×width×4 = {bins}×{}×{}×4 = {expected}",
            r.cube.len(),
            r.height,
            r.width
        )));
    }
    if r.waveform.len() != ORDER_CLASSES {
        return Err(OutputError::Inconsistent(format!(
            "waveform has {} order classes, expected {ORDER_CLASSES}",
            r.waveform.len()
        )));
    }
    for (k, w) in r.waveform.iter().enumerate() {
        if w.len() != bins {
            return Err(OutputError::Inconsistent(format!(
                "waveform of order class {k} has {} bins, expected {bins}",
                w.len()
            )));
        }
    }
    if r.waveform_total.len() != bins {
        return Err(OutputError::Inconsistent(format!(
            "total waveform has {} bins, expected {bins}",
            r.waveform_total.len()
        )));
    }
    if r.width > u32::MAX as usize || r.height > u32::MAX as usize {
        return Err(OutputError::Inconsistent("image too large for PNG".into()));
    }
    Ok(())
}

/// Writes `path` atomically: `fill` writes into a temporary file next to it,
/// which is flushed, synced and renamed over `path`. On failure the temporary
/// file is removed and `path` is left as it was.
pub(crate) fn write_atomic(
    path: &Path,
    fill: impl FnOnce(&mut BufWriter<File>) -> io::Result<()>,
) -> Result<(), OutputError> {
    let tmp = temp_path(path);
    let result = (|| -> Result<(), OutputError> {
        let file = File::create(&tmp).map_err(OutputError::io("create", &tmp))?;
        let mut w = BufWriter::with_capacity(1 << 20, file);
        fill(&mut w).map_err(OutputError::io("write", &tmp))?;
        let file = w.into_inner().map_err(|e| OutputError::Io {
            action: "write",
            path: tmp.clone(),
            source: e.into_error(),
        })?;
        file.sync_all().map_err(OutputError::io("sync", &tmp))?;
        drop(file);
        fs::rename(&tmp, path).map_err(OutputError::io("rename into place", path))
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// `dir/.name.tmp<pid>`: hidden, in the same directory (so `rename` is atomic).
fn temp_path(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp{}", std::process::id()))
}

/// Writes a byte buffer atomically.
pub(crate) fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<(), OutputError> {
    write_atomic(path, |w| w.write_all(bytes))
}
