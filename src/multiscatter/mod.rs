//! Lidar multiple scattering: the ratio of the total return to the singly
//! scattered return, versus penetration depth into a cloud, for several
//! circular receiver fields of view cut out of one rendered detector.
//!
//! [`FovTally`] is an [`OutputSink`]: it sees every detection of a
//! semi-analytic render, sorts it by the field of view its pixel lies in and
//! by range cell, and keeps per-history sums of the single-scattering energy
//! S (order 1) and the total energy T (all orders) of each cell, with their
//! squares and cross products. [`FovTally::table`] turns them into estimates
//! with standard errors; the ratio's error follows from the delta method with
//! the S–T covariance, which matters because S and T share every
//! single-scattering contribution. The doubly scattered energy D is kept
//! the same way, for comparison with the small-angle double-scattering
//! approximation of [`SmallAngleDouble`]. [`PvcModel`] (Hogan's
//! photon variance–covariance model, all orders) and [`GaussianOrders`]
//! (the same small-angle physics summed order by order, Eloranta's
//! formulation) are the analytic all-orders references; their curves ride
//! along in [`RatioTable::models`]. `write_files` writes the CSV, SVG and
//! JSON outputs of `undique multiscatter` (docs/multiple-scattering.md).

mod orders;
mod pvc;
mod small_angle;
mod svg;

pub use orders::GaussianOrders;
pub use pvc::{lobe_width_rad, NearBackscatter, PvcModel, PvcProfile};
pub use small_angle::SmallAngleDouble;
pub use svg::ratio_plot_svg;

use crate::engine::estimator::Detection;
use crate::engine::runner::OutputSink;
use crate::output::{write_bytes_atomic, OutputError};
use crate::scene::Scene;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// At most this many fields of view per run (they share a plot).
pub const MAX_FOVS: usize = 8;
/// A field of view must hold at least this many pixel centres, so that its
/// circle is resolved to a few per cent in area.
pub const MIN_FOV_PIXELS: usize = 50;

/// File names `write_files` produces.
pub const RATIO_CSV: &str = "ms_ratio.csv";
pub const RATIO_SVG: &str = "ms_ratio.svg";
pub const SUMMARY_JSON: &str = "ms_summary.json";

/// Why a multiple-scattering tally cannot be set up.
#[derive(Debug, thiserror::Error)]
pub enum MultiscatterError {
    #[error("no fields of view given")]
    NoFov,
    #[error("at most {MAX_FOVS} fields of view, got {0}")]
    TooManyFovs(usize),
    #[error("field of view {0} mrad: a half-angle must be finite and > 0")]
    BadFov(f64),
    #[error("field of view {0} mrad is given twice")]
    DuplicateFov(f64),
    #[error("field of view {fov_mrad} mrad is wider than the camera's detector (half-angle {max_mrad:.4} mrad across)")]
    FovTooWide { fov_mrad: f64, max_mrad: f64 },
    #[error("field of view {fov_mrad} mrad holds only {pixels} pixel centres (at least {MIN_FOV_PIXELS} needed): use finer pixels")]
    FovTooNarrow { fov_mrad: f64, pixels: usize },
    #[error("the scene has no cloud to measure a penetration depth in")]
    NoCloud,
    #[error("the receiver must look along +z into the cloud (camera direction z component {0:.3})")]
    NotLookingUp(f64),
    #[error("range cells must hold at least one time bin")]
    NoBinsPerCell,
}

/// Per-history sums of one (field of view, range cell): single-scattering
/// energy S and total energy T of each history, J.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct PairTally {
    pub single: f64,
    pub total: f64,
    pub single_sq: f64,
    pub total_sq: f64,
    pub cross: f64,
}

/// An estimate with its standard error.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Estimate {
    pub value: f64,
    pub stderr: f64,
}

impl Estimate {
    /// Effective number of independent events behind the estimate, (value/σ)².
    pub fn effective_events(&self) -> f64 {
        if self.stderr > 0.0 {
            (self.value / self.stderr).powi(2)
        } else {
            0.0
        }
    }
}

impl PairTally {
    /// Folds in one history's (S, T).
    #[inline]
    pub fn add(&mut self, single: f64, total: f64) {
        self.single += single;
        self.total += total;
        self.single_sq += single * single;
        self.total_sq += total * total;
        self.cross += single * total;
    }

    /// Single, total and their ratio over `n` histories. The ratio's error
    /// is the delta method: Var(T/S) ≈ (Var T − 2R Cov(S,T) + R² Var S)/S².
    pub fn estimates(&self, n: u64) -> (Estimate, Estimate, Estimate) {
        let nf = n as f64;
        let scale = if n > 1 { nf / (nf - 1.0) } else { 0.0 };
        let var_s = ((self.single_sq - self.single * self.single / nf) * scale).max(0.0);
        let var_t = ((self.total_sq - self.total * self.total / nf) * scale).max(0.0);
        let cov = (self.cross - self.single * self.total / nf) * scale;
        let single = Estimate { value: self.single, stderr: var_s.sqrt() };
        let total = Estimate { value: self.total, stderr: var_t.sqrt() };
        let ratio = if self.single > 0.0 {
            let r = self.total / self.single;
            let var_r = ((var_t - 2.0 * r * cov + r * r * var_s) / (self.single * self.single)).max(0.0);
            Estimate { value: r, stderr: var_r.sqrt() }
        } else {
            Estimate { value: f64::NAN, stderr: f64::NAN }
        };
        (single, total, ratio)
    }
}

/// Receiver geometry and range cells shared by the tally and its table.
#[derive(Clone, Debug, Serialize)]
pub struct Layout {
    /// Nominal half-angles, ascending, mrad.
    pub fov_mrad: Vec<f64>,
    /// Half-angle of the circle with the area of the pixels kept, mrad.
    pub fov_equivalent_mrad: Vec<f64>,
    /// Pixels inside each field of view.
    pub fov_pixels: Vec<usize>,
    /// Time bins per range cell.
    pub bins_per_cell: usize,
    /// Range of each cell's limits from the receiver, m (cells + 1 values).
    pub cell_edges_range_m: Vec<f64>,
    /// Range of the cloud base and top from the receiver, m.
    pub cloud_base_range_m: f64,
    pub cloud_top_range_m: f64,
}

impl Layout {
    pub fn cells(&self) -> usize {
        self.cell_edges_range_m.len() - 1
    }

    /// Penetration depth of cell `k`'s centre past the cloud base, m.
    pub fn cell_depth_m(&self, k: usize) -> f64 {
        0.5 * (self.cell_edges_range_m[k] + self.cell_edges_range_m[k + 1]) - self.cloud_base_range_m
    }

    /// Whether cell `k` lies wholly inside the cloud (within a ppm of its limits).
    pub fn cell_in_cloud(&self, k: usize) -> bool {
        let tol = 1e-6 * self.cloud_top_range_m;
        self.cell_edges_range_m[k] >= self.cloud_base_range_m - tol && self.cell_edges_range_m[k + 1] <= self.cloud_top_range_m + tol
    }

    /// The in-cloud cell that ends nearest to penetration depth `depth_m`.
    pub fn cell_ending_at(&self, depth_m: f64) -> Option<usize> {
        (0..self.cells())
            .filter(|&k| self.cell_in_cloud(k))
            .min_by(|&a, &b| {
                let da = (self.cell_edges_range_m[a + 1] - self.cloud_base_range_m - depth_m).abs();
                let db = (self.cell_edges_range_m[b + 1] - self.cloud_base_range_m - depth_m).abs();
                da.total_cmp(&db)
            })
    }
}

const OUTSIDE: u8 = u8::MAX;

/// The sink: per-history S and T for every field of view and range cell.
pub struct FovTally {
    layout: Layout,
    /// Detector side, pixels.
    pixels: usize,
    /// Innermost field of view holding each pixel (they are nested), or OUTSIDE.
    ring_of_pixel: Vec<u8>,
    cells: usize,
    /// This history's energy per (ring, cell): single, double, total.
    current: Vec<[f64; 3]>,
    touched: Vec<u32>,
    is_touched: Vec<bool>,
    /// Sums per (field of view, cell), row-major by field of view.
    sums: Vec<PairTally>,
    /// Per (field of view k, cell): S inside field k and T in its outermost
    /// ring alone (between fields k − 1 and k), see `ring_excess`.
    ring_sums: Vec<PairTally>,
    /// Per (field of view, cell): S and the double-scattering energy D.
    double_sums: Vec<PairTally>,
}

impl FovTally {
    /// Sets up the tally for `scene`'s camera and time bins, circular fields
    /// of view of the given half-angles (mrad, any order) and range cells of
    /// `bins_per_cell` time bins each (a last partial cell is dropped).
    pub fn new(scene: &Scene, fov_mrad: &[f64], bins_per_cell: usize) -> Result<Self, MultiscatterError> {
        if fov_mrad.is_empty() {
            return Err(MultiscatterError::NoFov);
        }
        if fov_mrad.len() > MAX_FOVS {
            return Err(MultiscatterError::TooManyFovs(fov_mrad.len()));
        }
        if bins_per_cell == 0 {
            return Err(MultiscatterError::NoBinsPerCell);
        }
        let mut fovs = fov_mrad.to_vec();
        if let Some(&bad) = fovs.iter().find(|f| !(f.is_finite() && **f > 0.0)) {
            return Err(MultiscatterError::BadFov(bad));
        }
        fovs.sort_by(f64::total_cmp);
        if let Some(w) = fovs.windows(2).find(|w| w[0] == w[1]) {
            return Err(MultiscatterError::DuplicateFov(w[0]));
        }
        let cam = &scene.camera;
        if cam.forward.z <= 0.0 {
            return Err(MultiscatterError::NotLookingUp(cam.forward.z));
        }
        let cloud = scene
            .clouds
            .iter()
            .filter(|c| c.z_end_m > cam.position.z)
            .min_by(|a, b| a.z_start_m.total_cmp(&b.z_start_m))
            .ok_or(MultiscatterError::NoCloud)?;

        // Pixel-centre angles from the axis: the chief ray through the lens centre.
        let n = cam.pixels;
        let s_i = cam.image_distance_m();
        let half_across_mrad = 1e3 * (0.5 * n as f64 * cam.pixel_pitch_m / s_i).atan();
        if let Some(&wide) = fovs.iter().find(|&&f| f > half_across_mrad * (1.0 + 1e-9)) {
            return Err(MultiscatterError::FovTooWide { fov_mrad: wide, max_mrad: half_across_mrad });
        }
        let mut ring_of_pixel = vec![OUTSIDE; n * n];
        let mut in_ring = vec![0usize; fovs.len()];
        for row in 0..n {
            for col in 0..n {
                let x = (col as f64 + 0.5 - 0.5 * n as f64) * cam.pixel_pitch_m;
                let y = (0.5 * n as f64 - row as f64 - 0.5) * cam.pixel_pitch_m;
                let theta_mrad = 1e3 * (x.hypot(y) / s_i).atan();
                if let Some(k) = fovs.iter().position(|&f| theta_mrad <= f) {
                    ring_of_pixel[row * n + col] = k as u8;
                    in_ring[k] += 1;
                }
            }
        }
        let fov_pixels: Vec<usize> = in_ring.iter().scan(0, |acc, &c| {
            *acc += c;
            Some(*acc)
        }).collect();
        for (f, &p) in fovs.iter().zip(&fov_pixels) {
            if p < MIN_FOV_PIXELS {
                return Err(MultiscatterError::FovTooNarrow { fov_mrad: *f, pixels: p });
            }
        }
        // Equivalent half-angle: the circle of the same solid angle, pixels
        // taken as squares of their angular pitch at the axis.
        let pitch_mrad = 1e3 * cam.pixel_pitch_m / s_i;
        let fov_equivalent_mrad = fov_pixels.iter().map(|&p| pitch_mrad * (p as f64 / std::f64::consts::PI).sqrt()).collect();

        let tb = scene.time_bins;
        let cells = tb.bins / bins_per_cell;
        let v = scene.medium.speed_m_per_s();
        let cell_edges_range_m = (0..=cells)
            .map(|k| 0.5 * v * (tb.start_s + (k * bins_per_cell) as f64 * tb.bin_width_s))
            .collect();
        let along = cam.forward.z;
        let layout = Layout {
            fov_mrad: fovs.clone(),
            fov_equivalent_mrad,
            fov_pixels,
            bins_per_cell,
            cell_edges_range_m,
            cloud_base_range_m: (cloud.z_start_m - cam.position.z).max(0.0) / along,
            cloud_top_range_m: (cloud.z_end_m - cam.position.z) / along,
        };
        Ok(Self {
            layout,
            pixels: n,
            ring_of_pixel,
            cells,
            current: vec![[0.0; 3]; fovs.len() * cells],
            touched: Vec::new(),
            is_touched: vec![false; cells],
            sums: vec![PairTally::default(); fovs.len() * cells],
            ring_sums: vec![PairTally::default(); fovs.len() * cells],
            double_sums: vec![PairTally::default(); fovs.len() * cells],
        })
    }

    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// Raw sums of field of view `fov` (index in ascending order) and cell `cell`.
    pub fn sums(&self, fov: usize, cell: usize) -> PairTally {
        self.sums[fov * self.cells + cell]
    }

    /// Sums behind the part of field `fov`'s ratio that its outermost ring
    /// adds: `single` is S inside field `fov`, `total` the energy in the ring
    /// between fields `fov − 1` and `fov` alone (the inner disk for 0). When
    /// the single scattering lies inside the narrower field, as for a beam
    /// narrower than every field, its ratio is R(fov) − R(fov − 1), with the
    /// covariance that a difference of the two ratios would lose.
    pub fn ring_excess(&self, fov: usize, cell: usize) -> PairTally {
        self.ring_sums[fov * self.cells + cell]
    }

    /// Sums of S (in `single`) and of the doubly scattered energy D (in
    /// `total`) of field `fov` and cell `cell`: their "ratio" is D/S.
    pub fn double_sums(&self, fov: usize, cell: usize) -> PairTally {
        self.double_sums[fov * self.cells + cell]
    }

    /// Estimates for every field of view and cell, over `histories` photons.
    pub fn table(&self, histories: u64) -> RatioTable {
        let fovs = (0..self.layout.fov_mrad.len())
            .map(|f| {
                let (mut single, mut total, mut ratio, mut double) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
                for c in 0..self.cells {
                    let (s, t, r) = self.sums(f, c).estimates(histories);
                    single.push(s);
                    total.push(t);
                    ratio.push(r);
                    double.push(self.double_sums(f, c).estimates(histories).2);
                }
                FovCurves { single_j: single, total_j: total, ratio, double_ratio: double }
            })
            .collect();
        RatioTable { layout: self.layout.clone(), histories, fovs, models: Vec::new() }
    }
}

impl OutputSink for FovTally {
    fn record(&mut self, d: &Detection) {
        let ring = self.ring_of_pixel.get(d.pixel as usize).copied().unwrap_or(OUTSIDE);
        let cell = d.bin as usize / self.layout.bins_per_cell;
        if ring == OUTSIDE || cell >= self.cells {
            return;
        }
        let slot = &mut self.current[ring as usize * self.cells + cell];
        match d.order {
            1 => slot[0] += d.stokes_j[0],
            2 => slot[1] += d.stokes_j[0],
            _ => {}
        }
        slot[2] += d.stokes_j[0];
        if !self.is_touched[cell] {
            self.is_touched[cell] = true;
            self.touched.push(cell as u32);
        }
    }

    fn end_history(&mut self) {
        let rings = self.layout.fov_mrad.len();
        for &cell in &self.touched {
            let cell = cell as usize;
            // The fields of view are nested: field k holds rings 0..=k.
            let (mut s, mut d, mut t) = (0.0, 0.0, 0.0);
            for k in 0..rings {
                let i = k * self.cells + cell;
                let [ring_s, ring_d, ring_t] = std::mem::take(&mut self.current[i]);
                s += ring_s;
                d += ring_d;
                t += ring_t;
                if s != 0.0 || t != 0.0 {
                    self.sums[i].add(s, t);
                    self.ring_sums[i].add(s, ring_t);
                    self.double_sums[i].add(s, d);
                }
            }
            self.is_touched[cell] = false;
        }
        self.touched.clear();
    }
}

impl std::fmt::Debug for FovTally {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FovTally").field("layout", &self.layout).field("pixels", &self.pixels).finish_non_exhaustive()
    }
}

/// One field of view's curves, one value per range cell.
#[derive(Clone, Debug, Serialize)]
pub struct FovCurves {
    pub single_j: Vec<Estimate>,
    pub total_j: Vec<Estimate>,
    /// Total over single; NaN where there is no single scattering.
    pub ratio: Vec<Estimate>,
    /// Double (order 2) over single scattering.
    pub double_ratio: Vec<Estimate>,
}

/// An analytic model's curves on the table's cells (NaN outside the cloud).
#[derive(Clone, Debug, Serialize)]
pub struct ModelCurves {
    /// Column and JSON key prefix, e.g. `pvc`.
    pub key: String,
    /// Legend text.
    pub label: String,
    /// `ratio[fov][cell]`: the model's total over single scattering.
    pub ratio: Vec<Vec<f64>>,
    /// The model's double-scattering part, where it has one.
    pub double_ratio: Option<Vec<Vec<f64>>>,
}

/// The result: curves for every field of view over the range cells.
#[derive(Clone, Debug, Serialize)]
pub struct RatioTable {
    pub layout: Layout,
    pub histories: u64,
    /// In the order of `layout.fov_mrad`.
    pub fovs: Vec<FovCurves>,
    /// Analytic models to write and plot next to the Monte Carlo (empty from
    /// [`FovTally::table`]; `undique multiscatter` adds them).
    pub models: Vec<ModelCurves>,
}

impl RatioTable {
    /// Cells wholly inside the cloud, in range order.
    pub fn cloud_cells(&self) -> Vec<usize> {
        (0..self.layout.cells()).filter(|&k| self.layout.cell_in_cloud(k)).collect()
    }

    /// CSV text: penetration depth of each in-cloud cell, then per field of
    /// view its single and total energies (J), the ratio and its error; then,
    /// per model and field of view, the model's ratio (`<key>_ratio_<fov>mrad`).
    pub fn to_csv(&self) -> String {
        let mut out = String::from("depth_m");
        for f in &self.layout.fov_mrad {
            for col in ["single_j", "total_j", "ratio", "ratio_stderr"] {
                out.push_str(&format!(",{col}_{f}mrad"));
            }
        }
        for m in &self.models {
            for f in &self.layout.fov_mrad {
                out.push_str(&format!(",{}_ratio_{f}mrad", m.key));
            }
        }
        out.push('\n');
        for k in self.cloud_cells() {
            // 0.1 mm is far below any cell; it hides float noise of the time-to-range conversion.
            out.push_str(&format!("{:.4}", self.layout.cell_depth_m(k)));
            for c in &self.fovs {
                let r = c.ratio[k];
                out.push_str(&format!(",{:e},{:e},{},{}", c.single_j[k].value, c.total_j[k].value, finite_or_empty(r.value), finite_or_empty(r.stderr)));
            }
            for m in &self.models {
                for curve in &m.ratio {
                    out.push_str(&format!(",{}", finite_or_empty(curve.get(k).copied().unwrap_or(f64::NAN))));
                }
            }
            out.push('\n');
        }
        out
    }

    /// The ratio of each field of view in the in-cloud cells that end nearest
    /// to each of `depths_m`, as JSON rows; `model[f][cell]`, when given, is a
    /// model's double/single ratio to list next to the Monte Carlo one. Each
    /// of `self.models` adds `<key>_ratio` (and `<key>_double_ratio`).
    pub fn rows_at(&self, depths_m: &[f64], model: Option<&[Vec<f64>]>) -> Vec<serde_json::Value> {
        let mut rows = Vec::new();
        for &d in depths_m {
            let Some(k) = self.layout.cell_ending_at(d) else { continue };
            let fovs: Vec<_> = self
                .layout
                .fov_mrad
                .iter()
                .zip(&self.fovs)
                .enumerate()
                .map(|(i, (f, c))| {
                    let model_value = model.and_then(|m| m.get(i)).and_then(|m| m.get(k)).copied().unwrap_or(f64::NAN);
                    let at = |curves: &[Vec<f64>]| json_number(curves.get(i).and_then(|c| c.get(k)).copied().unwrap_or(f64::NAN));
                    let mut row = serde_json::json!({
                        "fov_mrad": f,
                        "ratio": json_number(c.ratio[k].value),
                        "ratio_stderr": json_number(c.ratio[k].stderr),
                        "double_ratio": json_number(c.double_ratio[k].value),
                        "double_ratio_stderr": json_number(c.double_ratio[k].stderr),
                        "small_angle_double_ratio": json_number(model_value),
                        "single_j": c.single_j[k].value,
                        "total_j": c.total_j[k].value,
                        "total_effective_events": c.total_j[k].effective_events(),
                    });
                    for m in &self.models {
                        row[format!("{}_ratio", m.key)] = at(&m.ratio);
                        if let Some(d) = &m.double_ratio {
                            row[format!("{}_double_ratio", m.key)] = at(d);
                        }
                    }
                    row
                })
                .collect();
            rows.push(serde_json::json!({
                "requested_depth_m": d,
                "cell_depth_m": self.layout.cell_depth_m(k),
                "cell_from_m": self.layout.cell_edges_range_m[k] - self.layout.cloud_base_range_m,
                "cell_to_m": self.layout.cell_edges_range_m[k + 1] - self.layout.cloud_base_range_m,
                "fovs": fovs,
            }));
        }
        rows
    }
}

fn finite_or_empty(x: f64) -> String {
    if x.is_finite() {
        format!("{x}")
    } else {
        String::new()
    }
}

fn json_number(x: f64) -> serde_json::Value {
    if x.is_finite() {
        serde_json::json!(x)
    } else {
        serde_json::Value::Null
    }
}

/// Where `write_files` put the outputs.
#[derive(Clone, Debug, PartialEq)]
pub struct MultiscatterFiles {
    pub csv: PathBuf,
    pub svg: PathBuf,
    pub json: PathBuf,
}

/// Writes `ms_ratio.csv`, `ms_ratio.svg` and `ms_summary.json` (the given
/// summary) into `dir`, creating it; each file is written atomically.
pub fn write_files(dir: &Path, table: &RatioTable, title: &str, summary: &serde_json::Value) -> Result<MultiscatterFiles, OutputError> {
    std::fs::create_dir_all(dir).map_err(OutputError::io("create directory", dir))?;
    let files = MultiscatterFiles { csv: dir.join(RATIO_CSV), svg: dir.join(RATIO_SVG), json: dir.join(SUMMARY_JSON) };
    write_bytes_atomic(&files.csv, table.to_csv().as_bytes())?;
    write_bytes_atomic(&files.svg, ratio_plot_svg(table, title).as_bytes())?;
    let mut json = serde_json::to_string_pretty(summary).expect("summary serializes");
    json.push('\n');
    write_bytes_atomic(&files.json, json.as_bytes())?;
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ratio_error_uses_the_covariance() {
        // Histories (S, T): T = S exactly in every history gives R = 1 with
        // no error, although S and T each vary.
        let mut t = PairTally::default();
        for x in [1.0, 2.0, 0.5, 3.0] {
            t.add(x, x);
        }
        let (s, tot, r) = t.estimates(4);
        assert!(s.stderr > 0.0 && tot.stderr > 0.0);
        assert!((r.value - 1.0).abs() < 1e-15 && r.stderr < 1e-7, "{r:?}");
    }

    #[test]
    fn no_single_scattering_gives_no_ratio() {
        let t = PairTally { total: 1.0, total_sq: 1.0, ..Default::default() };
        assert!(t.estimates(10).2.value.is_nan());
    }
}
