//! The virtual sensor: turns the simulated image cube into the frame a real
//! gated camera / flash ladar would output for a gate command, in O(pixels)
//! per frame (all per-scene work is done in `Sensor::new`).
//!
//! CONTRACT (used by the protocol/server layer):
//! - `Sensor::new` precomputes everything (prefix sums over time, the range
//!   image, …); `Sensor::try_new` is the same with configuration errors
//!   returned instead of a panic.
//! - `render_frame` writes `payload_len(format)` bytes into `out` without
//!   allocating.
//!
//! See `docs/sensor.md` for the model, its parameters and their units.
//!
//! Pipeline of one frame (`render_frame`):
//! 1. gate → *taps*: a short list of weights on whole planes of first- and
//!    second-order cumulative sums over time (`gate::taps`, exact for any
//!    picosecond delay, width, rise and fall; independent of the gate width);
//! 2. analyzer → first row of its Mueller matrix, folded into the tap weights
//!    (gating and the analyzer are both linear, so their order does not matter);
//! 3. per pixel: gated energy (J) = Σ weight · plane value, read as
//!    contiguous streams over the pixels;
//! 4. detector model (photoelectrons, shot noise, gain with excess noise,
//!    dark current, full well, read noise, counts, ADC; the exact noise four
//!    pixels at a time, see `chain`) and pixel encoding.
//!
//! Step 3's energies are kept for the next frame: while the gate, the
//! analyzer and the rows stay (a fixed gate, as `serve` runs by default),
//! a frame costs its noise and encoding only.
//!
//! The laser pulse's time profile is already inside the cube (the engine
//! emits each photon at a time drawn from the pulse shape), so the gated
//! energy is by construction the gate convolved with the pulse-broadened
//! return; nothing is convolved here.

#![allow(clippy::neg_cmp_op_on_partial_ord)] // `!(x > 0.0)` is meant: it is true for NaN.

pub mod bench;
pub mod cache;
mod chain;
pub mod detector;
pub mod gate;
mod lanes;
pub mod library;
pub mod noise;
mod planes;
mod poisson_table;
pub mod range;
pub mod sweep;
pub mod synthetic;

pub use cache::{load_or_render, load_or_render_report, CacheError, CacheOutcome};
pub use library::{LibraryError, LoadedScene, SceneLibrary};
pub use detector::{DetectorConfig, DetectorControls, NoiseModel};
pub use range::{RangeConfig, RangeMethod};
pub use sweep::{sweep, GateSweep, SweepError};

use crate::engine::result::analyzer_mueller;
use crate::engine::RenderResult;
use crate::scene::{Analyzer, PulseShape, Scene, TimeBinning};
use detector::DetectorModel;
use gate::{PlaneKind, Taps};
use planes::{accumulate, build_planes, combine, Stream, Streams, BLOCK_PIXELS, MAX_STREAMS};

/// A detection gate on the wire: picosecond resolution, optional linear
/// rise and fall (trapezoidal gate); `delay_ps` is measured from the laser
/// emission reference (time 0 of the cube).
///
/// `delay_ps` and `delay_ps + width_ps` are the 50 % points of the gate: the
/// weight rises linearly from 0 at `delay − rise/2` to 1 at `delay + rise/2`
/// and falls from 1 at `delay + width − fall/2` to 0 at `delay + width +
/// fall/2` (see `gate`). With rise = fall = 0 it is the rectangle
/// `[delay, delay + width)`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GateSpec {
    pub delay_ps: u64,
    pub width_ps: u64,
    pub rise_ps: u32,
    pub fall_ps: u32,
}

/// Pixel formats (GenICam PFNC names).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PixelFormat {
    Mono8,
    /// 12-bit values in 16-bit little-endian words.
    Mono12,
    Mono16,
    /// Little-endian f32, in detector counts (or J when the detector model is off).
    Float32,
    /// Range image: u16 little-endian millimetres per pixel, `RANGE_INVALID_MM` when no return.
    Coord3dC16,
}

impl PixelFormat {
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Mono8 => 1,
            PixelFormat::Mono12 | PixelFormat::Mono16 | PixelFormat::Coord3dC16 => 2,
            PixelFormat::Float32 => 4,
        }
    }

    /// Bits of the integer formats (Float32 and Coord3dC16: `None`).
    pub fn mono_bits(self) -> Option<u32> {
        match self {
            PixelFormat::Mono8 => Some(8),
            PixelFormat::Mono12 => Some(12),
            PixelFormat::Mono16 => Some(16),
            PixelFormat::Float32 | PixelFormat::Coord3dC16 => None,
        }
    }
}

/// Value of a range pixel without a valid return.
pub const RANGE_INVALID_MM: u16 = 0xFFFF;


/// The optical facts the sensor needs besides the cube.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OpticalParams {
    /// Wavelength that sets the photon energy h·c/λ, m (the scene's first source).
    pub wavelength_m: f64,
    /// Refractive index of the medium (range = c·t / (2n)).
    pub refractive_index: f64,
    /// Emission time of the pulse centroid, s: the zero of the range clock.
    pub pulse_center_s: f64,
}

impl OpticalParams {
    /// Wavelength and pulse of the scene's first source (532 nm and time 0
    /// when the scene has none), refractive index of its medium.
    pub fn from_scene(scene: &Scene) -> Self {
        let (wavelength_m, pulse_center_s) = match scene.sources.first() {
            Some(s) => {
                let c = match s.pulse {
                    PulseShape::Gaussian { .. } => s.delay_s,
                    PulseShape::Rectangular { width_s } => s.delay_s + 0.5 * width_s,
                };
                (s.wavelength_m, c)
            }
            None => (532e-9, 0.0),
        };
        OpticalParams { wavelength_m, refractive_index: scene.medium.refractive_index, pulse_center_s }
    }

    /// Photon energy h·c/λ, J.
    pub fn photon_energy_j(&self) -> f64 {
        PLANCK_J_S * crate::scene::C_VACUUM_M_PER_S / self.wavelength_m
    }
}

/// A region of interest: the pixels that frames cover, in sensor pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Roi {
    pub offset_x: usize,
    pub offset_y: usize,
    pub width: usize,
    pub height: usize,
}

impl Roi {
    /// Whether the region is non-empty and lies on a `width` × `height` sensor.
    pub fn fits(&self, width: usize, height: usize) -> bool {
        let fits = |o: usize, n: usize, max: usize| n >= 1 && o.checked_add(n).is_some_and(|end| end <= max);
        fits(self.offset_x, self.width, width) && fits(self.offset_y, self.height, height)
    }
}

/// What a host sets on the wire besides the gate and the analyzer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorControls {
    pub detector: DetectorControls,
    /// Millimetres per code of the range image (Scan3dCoordinateScale).
    pub range_scale_mm: f64,
    /// Range of code 0, mm (Scan3dCoordinateOffset).
    pub range_offset_mm: f64,
}

/// The pixel a chosen gain was set by.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Percentile {
    /// The 99th-percentile pixel.
    P99,
    /// Fewer than 1 % of the pixels see light: the brightest.
    Brightest,
    /// No pixel sees light in the default gate: the gain was left alone.
    NoLight,
}

/// The outcome of [`Sensor::choose_gain`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GainChoice {
    pub gain: f64,
    pub neutral_density_od: f64,
    /// Where that pixel sits, noise-free, as a fraction of full scale.
    pub fraction_of_full_scale: f64,
    pub by: Percentile,
    /// The target could not be met within the allowed gain and filter.
    pub clamped: bool,
}

/// Densest neutral-density filter the gain choice uses (and a host may set).
pub const NEUTRAL_DENSITY_MAX_OD: f64 = 12.0;

/// Planck constant, J·s (exact, SI 2019).
pub const PLANCK_J_S: f64 = 6.626_070_15e-34;

/// What `Float32` frames carry.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Float32Units {
    /// Detector counts before quantization (noise, gains, full well and
    /// black level applied;
    /// no rounding, no ADC clipping: read noise can make values negative).
    #[default]
    Counts,
    /// The detector model is off: gated energy through the analyzer, J.
    Joules,
}

#[derive(Debug, thiserror::Error)]
pub enum SensorError {
    #[error("output buffer holds {got} bytes, the frame needs {need}")]
    BufferSize { got: usize, need: usize },
}

/// Why a sensor could not be built or reconfigured.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("detector parameter {field} = {value} is out of range (expected {expected})")]
    Parameter { field: &'static str, value: f64, expected: &'static str },
    #[error("cube holds {got} values, {width}×{height} pixels × {bins} bins × 4 Stokes needs {need}")]
    CubeSize { got: usize, need: usize, width: usize, height: usize, bins: usize },
    #[error("time binning is invalid (bins {bins}, bin width {bin_width_s} s)")]
    TimeBinning { bins: usize, bin_width_s: f64 },
    #[error("optical parameter {field} = {value} is out of range")]
    Optics { field: &'static str, value: f64 },
    #[error("region of interest {}x{} at ({}, {}) leaves the {width}x{height} sensor", roi.width, roi.height, roi.offset_x, roi.offset_y)]
    Roi { roi: Roi, width: usize, height: usize },
    #[error("range parameter {field} = {value} is out of range")]
    Range { field: &'static str, value: f64 },
}

pub struct Sensor {
    width: usize,
    height: usize,
    time_bins: TimeBinning,
    /// Cumulative sums, `[kind][edge − 1][stokes][pixel]`: first the
    /// first-order planes F (J) for edges 1…=bins, then the second-order
    /// planes G (J·bins). Each plane is contiguous over pixels, so a frame
    /// reads a few whole planes as sequential streams.
    planes: Vec<f64>,
    detector: DetectorConfig,
    optics: OpticalParams,
    float_units: Float32Units,
    noise_model: NoiseModel,
    range_config: RangeConfig,
    range: range::RangeImage,
    default_gate: GateSpec,
    default_analyzer: Analyzer,
    /// Gated energies (J) of the last frame's gate on the rows of its region
    /// of interest, reused while the gate stays (the frames of a fixed gate
    /// differ by their noise only).
    energy: Vec<f64>,
    energy_key: Option<EnergyKey>,
    /// Counts of one row.
    row_counts: Vec<f64>,
    roi: Roi,
    /// The planes of the prepared analyzer (see [`Sensor::prepare_analyzer`]).
    analyzed: Option<AnalyzedPlanes>,
}

/// Planes combined for one analyzer, `[kind][edge − 1][pixel]`.
struct AnalyzedPlanes {
    mueller_bits: [u64; 4],
    planes: Vec<f64>,
}

/// What the cached energies were computed for.
#[derive(Clone, Copy, Debug, PartialEq)]
struct EnergyKey {
    gate: GateSpec,
    /// First row of the analyzer's Mueller matrix, as bits (exact equality).
    mueller_bits: [u64; 4],
    /// First row and number of rows.
    rows: (usize, usize),
}

impl Sensor {
    /// Builds the sensor of a rendered scene. Panics when `detector` is
    /// invalid or `result` is inconsistent; see [`Sensor::try_new`].
    pub fn new(scene: &Scene, result: &RenderResult, detector: DetectorConfig) -> Self {
        match Self::try_new(scene, result, detector) {
            Ok(s) => s,
            Err(e) => panic!("cannot build the sensor: {e}"),
        }
    }

    /// Builds the sensor of a rendered scene: optics from `scene` (first
    /// source's wavelength and pulse, medium), cube from `result`, default
    /// gate and analyzer from the scene camera.
    pub fn try_new(scene: &Scene, result: &RenderResult, detector: DetectorConfig) -> Result<Self, ConfigError> {
        let mut optics = OpticalParams::from_scene(scene);
        optics.refractive_index = result.refractive_index;
        let mut s = Self::from_cube(&result.cube, result.width, result.height, result.time_bins, optics, detector)?;
        s.default_gate = GateSpec::from_gate(&scene.camera.gate);
        s.default_analyzer = scene.camera.analyzer;
        s.prepare_analyzer(&scene.camera.analyzer);
        Ok(s)
    }

    /// Builds a sensor from a bare cube laid out `[bin][row][col][stokes]` (J).
    pub fn from_cube(
        cube: &[f64],
        width: usize,
        height: usize,
        time_bins: TimeBinning,
        optics: OpticalParams,
        detector: DetectorConfig,
    ) -> Result<Self, ConfigError> {
        detector.validate()?;
        let bins = time_bins.bins;
        if bins == 0 || !(time_bins.bin_width_s > 0.0) || !time_bins.bin_width_s.is_finite() || !time_bins.start_s.is_finite() {
            return Err(ConfigError::TimeBinning { bins, bin_width_s: time_bins.bin_width_s });
        }
        let pixels = width * height;
        let need = bins * pixels * 4;
        if cube.len() != need || pixels == 0 {
            return Err(ConfigError::CubeSize { got: cube.len(), need, width, height, bins });
        }
        if !(optics.wavelength_m > 0.0 && optics.wavelength_m.is_finite()) {
            return Err(ConfigError::Optics { field: "wavelength_m", value: optics.wavelength_m });
        }
        if !(optics.refractive_index > 0.0 && optics.refractive_index.is_finite()) {
            return Err(ConfigError::Optics { field: "refractive_index", value: optics.refractive_index });
        }
        if !optics.pulse_center_s.is_finite() {
            return Err(ConfigError::Optics { field: "pulse_center_s", value: optics.pulse_center_s });
        }
        let planes = build_planes(cube, pixels, bins);
        let v = crate::scene::C_VACUUM_M_PER_S / optics.refractive_index;
        let window_end_s = time_bins.start_s + bins as f64 * time_bins.bin_width_s;
        let max_range_m = 0.5 * v * (window_end_s - optics.pulse_center_s);
        let range_config = RangeConfig { scale_mm: range::scale_for_max_range(max_range_m), ..RangeConfig::default() };
        let range = range::compute(&planes, pixels, &time_bins, &optics, &detector, &range_config);
        noise::warm_up();
        let _ = poisson_table::tables();
        Ok(Sensor {
            width,
            height,
            time_bins,
            planes,
            detector,
            optics,
            float_units: Float32Units::Counts,
            noise_model: NoiseModel::Exact,
            range_config,
            range,
            default_gate: GateSpec::default(),
            default_analyzer: Analyzer::default(),
            energy: vec![0.0; pixels],
            energy_key: None,
            row_counts: vec![0.0; width],
            roi: Roi { offset_x: 0, offset_y: 0, width, height },
            analyzed: None,
        })
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    /// Bytes of a frame of the region of interest.
    pub fn payload_len(&self, format: PixelFormat) -> usize {
        self.roi.width * self.roi.height * format.bytes_per_pixel()
    }

    /// Bytes of a full-sensor image (the range and range-intensity images).
    pub fn full_frame_len(&self, format: PixelFormat) -> usize {
        self.width * self.height * format.bytes_per_pixel()
    }

    /// The region of interest that frames cover (the full sensor at first).
    pub fn roi(&self) -> Roi {
        self.roi
    }

    /// Sets the region of interest; refused when it leaves the sensor.
    pub fn set_roi(&mut self, roi: Roi) -> Result<(), ConfigError> {
        if !roi.fits(self.width, self.height) {
            return Err(ConfigError::Roi { roi, width: self.width, height: self.height });
        }
        self.roi = roi;
        Ok(())
    }

    pub fn time_bins(&self) -> TimeBinning {
        self.time_bins
    }

    pub fn optics(&self) -> &OpticalParams {
        &self.optics
    }

    pub fn detector(&self) -> &DetectorConfig {
        &self.detector
    }

    /// Changes the detector model (no re-simulation). The range image's
    /// default energy threshold follows the new QE.
    pub fn set_detector(&mut self, detector: DetectorConfig) -> Result<(), ConfigError> {
        detector.validate()?;
        let threshold_changes = self.range_config.min_energy_j.is_none()
            && detector.quantum_efficiency != self.detector.quantum_efficiency;
        self.detector = detector;
        if threshold_changes {
            self.recompute_range();
        }
        Ok(())
    }

    pub fn float32_units(&self) -> Float32Units {
        self.float_units
    }

    pub fn set_float32_units(&mut self, units: Float32Units) {
        self.float_units = units;
    }

    pub fn noise_model(&self) -> NoiseModel {
        self.noise_model
    }

    pub fn set_noise_model(&mut self, model: NoiseModel) -> Result<(), ConfigError> {
        if let NoiseModel::Gaussian { min_mean_e } = model {
            if min_mean_e.is_nan() || min_mean_e < 0.0 {
                return Err(ConfigError::Parameter { field: "min_mean_e", value: min_mean_e, expected: "≥ 0" });
            }
        }
        self.noise_model = model;
        Ok(())
    }

    /// The scene camera's gate (rounded to ps) and analyzer: sensible defaults.
    pub fn default_gate(&self) -> GateSpec {
        self.default_gate
    }

    pub fn default_analyzer(&self) -> Analyzer {
        self.default_analyzer
    }

    /// Sets the gate that [`Sensor::choose_gain`] and hosts start from.
    pub fn set_default_gate(&mut self, gate: GateSpec) {
        self.default_gate = gate;
    }

    /// Bytes held by the precomputed cumulative sums.
    pub fn memory_bytes(&self) -> usize {
        self.planes.len() * std::mem::size_of::<f64>()
            + self.range.mm.len() * 2
            + (self.range.m.len() + self.range.intensity_j.len() + self.energy.len() + self.row_counts.len()) * 8
            + self.analyzed.as_ref().map_or(0, |a| a.planes.len() * 8)
    }

    /// Noise-free energy per pixel (J) received in `gate` through `analyzer`.
    pub fn gated_energy(&self, gate: &GateSpec, analyzer: &Analyzer, out: &mut [f64]) -> Result<(), SensorError> {
        let pixels = self.width * self.height;
        if out.len() != pixels {
            return Err(SensorError::BufferSize { got: out.len() * 8, need: pixels * 8 });
        }
        let (planes, streams) = self.streams(&gate::taps(gate, &self.time_bins), analyzer);
        for (b, chunk) in out.chunks_mut(BLOCK_PIXELS).enumerate() {
            accumulate(planes, &streams, b * BLOCK_PIXELS, chunk);
        }
        Ok(())
    }

    /// Renders frame `frame_id` of the region of interest into `out`
    /// (exactly `payload_len(format)` bytes). A region's frame is the crop of
    /// the full frame, noise included (rows draw their noise by sensor row).
    ///
    /// `Coord3dC16` writes the range image precomputed at load (independent
    /// of gate and analyzer; see [`range`]).
    pub fn render_frame(
        &mut self,
        gate: &GateSpec,
        analyzer: &Analyzer,
        frame_id: u64,
        format: PixelFormat,
        out: &mut [u8],
    ) -> Result<(), SensorError> {
        let need = self.payload_len(format);
        if out.len() != need {
            return Err(SensorError::BufferSize { got: out.len(), need });
        }
        let w = self.width;
        let Roi { offset_x: ox, offset_y: oy, width: rw, height: rh } = self.roi;
        let bpp = format.bytes_per_pixel();
        if format == PixelFormat::Coord3dC16 {
            for (r, dst) in out.chunks_exact_mut(rw * bpp).enumerate() {
                let src = &self.range.mm[(oy + r) * w + ox..][..rw];
                for (o, &v) in dst.chunks_exact_mut(2).zip(src) {
                    o.copy_from_slice(&v.to_le_bytes());
                }
            }
            return Ok(());
        }
        self.update_energy(gate, analyzer);
        let model = DetectorModel::new(&self.detector, &self.optics, gate.integral_s(), self.noise_model);
        let joules = format == PixelFormat::Float32 && self.float_units == Float32Units::Joules;
        for row in oy..oy + rh {
            let energy = &self.energy[row * w..(row + 1) * w];
            let dst = &mut out[(row - oy) * rw * bpp..(row - oy + 1) * rw * bpp];
            if joules {
                model.encode(format, &energy[ox..ox + rw], dst);
            } else {
                model.apply(energy, &mut self.row_counts, frame_id, row as u64);
                model.encode(format, &self.row_counts[ox..ox + rw], dst);
            }
        }
        Ok(())
    }

    /// Makes `self.energy` hold the gated energies of `gate` through
    /// `analyzer` on the rows of the region of interest; nothing to do when
    /// the last frame had the same gate, analyzer and rows (a fixed gate).
    fn update_energy(&mut self, gate: &GateSpec, analyzer: &Analyzer) {
        let m = analyzer_mueller(analyzer)[0];
        let key = EnergyKey { gate: *gate, mueller_bits: m.map(f64::to_bits), rows: (self.roi.offset_y, self.roi.height) };
        if self.energy_key == Some(key) {
            return;
        }
        let mut energy = std::mem::take(&mut self.energy);
        let (planes, streams) = self.streams(&gate::taps(gate, &self.time_bins), analyzer);
        let w = self.width;
        let p0 = key.rows.0 * w;
        for (b, chunk) in energy[p0..p0 + key.rows.1 * w].chunks_mut(BLOCK_PIXELS).enumerate() {
            accumulate(planes, &streams, p0 + b * BLOCK_PIXELS, chunk);
        }
        self.energy = energy;
        self.energy_key = Some(key);
    }

    /// Writes the range image (`Coord3dC16` layout) into `out`.
    pub fn render_range(&self, out: &mut [u8]) -> Result<(), SensorError> {
        let need = self.full_frame_len(PixelFormat::Coord3dC16);
        if out.len() != need {
            return Err(SensorError::BufferSize { got: out.len(), need });
        }
        for (o, &v) in out.chunks_exact_mut(2).zip(&self.range.mm) {
            o.copy_from_slice(&v.to_le_bytes());
        }
        Ok(())
    }

    /// Range image codes, row-major (`RANGE_INVALID_MM` where no return).
    pub fn range_mm(&self) -> &[u16] {
        &self.range.mm
    }

    /// Range per pixel, m, before quantization: NaN where there is no valid
    /// return; a return outside the code range (negative, or beyond 65 534
    /// codes) keeps its range here while its code is `RANGE_INVALID_MM`.
    pub fn range_m(&self) -> &[f64] {
        &self.range.m
    }

    /// Return intensity per pixel, J (Stokes I, no analyzer): the energy of
    /// the bins that the range centroid used; 0 where no valid return.
    pub fn range_intensity_j(&self) -> &[f64] {
        &self.range.intensity_j
    }

    /// The range intensity through the detector as a noise-free image in
    /// `format` (Mono8/12/16 codes; Float32 counts, or J in Joules units).
    /// Not a real-time path: use it once per scene and cache the bytes.
    pub fn render_range_intensity(&self, format: PixelFormat, out: &mut [u8]) -> Result<(), SensorError> {
        let need = self.full_frame_len(format);
        if out.len() != need {
            return Err(SensorError::BufferSize { got: out.len(), need });
        }
        if format == PixelFormat::Coord3dC16 {
            return self.render_range(out);
        }
        let mut det = self.detector.clone();
        det.noise = false;
        det.dark_current_e_per_s = 0.0;
        let model = DetectorModel::new(&det, &self.optics, 0.0, NoiseModel::Exact);
        let joules = format == PixelFormat::Float32 && self.float_units == Float32Units::Joules;
        let mut buf = self.range.intensity_j.clone();
        if !joules {
            model.expected_counts(&mut buf);
        }
        model.encode(format, &buf, out);
        Ok(())
    }

    pub fn range_config(&self) -> &RangeConfig {
        &self.range_config
    }

    /// The settings a host changes on the wire: detector and range encoding.
    pub fn controls(&self) -> SensorControls {
        SensorControls {
            detector: self.detector.controls(),
            range_scale_mm: self.range_config.scale_mm,
            range_offset_mm: self.range_config.offset_mm,
        }
    }

    /// Applies a host's settings: O(pixels) at most (a new range encoding),
    /// nothing that a frame pays for. On error nothing changes.
    pub fn set_controls(&mut self, c: &SensorControls) -> Result<(), ConfigError> {
        let detector = self.detector.with_controls(&c.detector);
        detector.validate()?;
        let range_config = RangeConfig { scale_mm: c.range_scale_mm, offset_mm: c.range_offset_mm, ..self.range_config };
        range_config.validate()?;
        self.detector = detector;
        if range_config != self.range_config {
            self.range_config = range_config;
            range::encode(&self.range.m, &self.range_config, &mut self.range.mm);
        }
        Ok(())
    }

    /// Sets the gain of the gain stage (`UndIntensifierGain`) so that the
    /// 99th-percentile pixel of the default gate, through the default
    /// analyzer and without noise, sits at `target` × full scale (full scale:
    /// the largest code above the black level, or the full well if that
    /// comes first). The gain stays inside `allowed`; when even its lowest
    /// value is too bright, a neutral-density filter (`UndNeutralDensity`)
    /// takes the rest. Not a real-time path.
    pub fn choose_gain(&mut self, target: f64, allowed: std::ops::RangeInclusive<f64>) -> GainChoice {
        let gate = self.default_gate;
        let mut e = vec![0.0; self.width * self.height];
        self.gated_energy(&gate, &self.default_analyzer, &mut e).expect("one energy per pixel");
        e.sort_by(f64::total_cmp);
        let p99 = e[((e.len() - 1) as f64 * 0.99).round() as usize];
        let (reference_j, by) = if p99 > 0.0 { (p99, Percentile::P99) } else { (e[e.len() - 1], Percentile::Brightest) };
        let d = &mut self.detector;
        if !(reference_j > 0.0) {
            return GainChoice { gain: d.gain, neutral_density_od: d.neutral_density_od, fraction_of_full_scale: 0.0, by: Percentile::NoLight, clamped: false };
        }
        d.neutral_density_od = 0.0;
        let dark_e = d.dark_current_e_per_s * gate.integral_s();
        let mu = |d: &DetectorConfig| reference_j * d.photoelectrons_per_j(&self.optics) + dark_e;
        let cpe = d.counts_per_e();
        let full_scale_counts = (d.adc_max() as f64 - d.black_level_counts).min(d.full_well_e * cpe);
        let wanted = target * full_scale_counts / (mu(d) * cpe);
        let (lo, hi) = (*allowed.start(), *allowed.end());
        d.gain = wanted.clamp(lo, hi);
        if wanted < lo {
            // Transmission T with lo · (T·μ_light + μ_dark) = wanted · μ.
            let light_e = mu(d) - dark_e;
            let t = (wanted * mu(d) / lo - dark_e) / light_e;
            d.neutral_density_od = if t > 0.0 { (-t.log10()).clamp(0.0, NEUTRAL_DENSITY_MAX_OD) } else { NEUTRAL_DENSITY_MAX_OD };
        }
        let counts = (d.gain * mu(d)).min(d.full_well_e) * cpe;
        let fraction = counts / full_scale_counts;
        GainChoice {
            gain: d.gain,
            neutral_density_od: d.neutral_density_od,
            fraction_of_full_scale: fraction,
            by,
            clamped: (fraction - target).abs() > 1e-6 * target,
        }
    }

    /// Recomputes the range image with new settings (O(pixels × bins); not real time).
    pub fn set_range_config(&mut self, config: RangeConfig) -> Result<(), ConfigError> {
        config.validate()?;
        self.range_config = config;
        self.recompute_range();
        Ok(())
    }

    fn recompute_range(&mut self) {
        self.range = range::compute(
            &self.planes,
            self.width * self.height,
            &self.time_bins,
            &self.optics,
            &self.detector,
            &self.range_config,
        );
    }

    /// Prepares frames through `analyzer` (not a real-time operation:
    /// O(bins × pixels), and 2 × bins × pixels f64 of memory unless the
    /// analyzer passes Stokes I alone): its Mueller row is folded into the
    /// planes once, so that its frames read one plane per gate tap instead
    /// of up to four. One analyzer is prepared at a time (`try_new`
    /// prepares the scene's); frames through any other read the Stokes
    /// planes. The two ways agree to rounding (≈ 1e-16 relative), and which
    /// one a frame takes depends on the prepared analyzer only, so frames
    /// stay a pure function of their inputs between two calls of this.
    pub fn prepare_analyzer(&mut self, analyzer: &Analyzer) {
        let m = analyzer_mueller(analyzer)[0];
        let floor = m[0].abs() * 1e-14;
        self.energy_key = None;
        if m[1..].iter().all(|x| x.abs() <= floor) {
            self.analyzed = None;
            return;
        }
        let mut planes = self.analyzed.take().map(|a| a.planes).unwrap_or_default();
        combine(&self.planes, self.width * self.height, self.time_bins.bins, &m, &mut planes);
        self.analyzed = Some(AnalyzedPlanes { mueller_bits: m.map(f64::to_bits), planes });
    }

    /// The planes and weighted streams of a gate seen through an analyzer.
    fn streams(&self, taps: &Taps, analyzer: &Analyzer) -> (&[f64], Streams) {
        let m = analyzer_mueller(analyzer)[0];
        let pixels = self.width * self.height;
        let bins = self.time_bins.bins;
        let mut st = Streams { s: [Stream::default(); MAX_STREAMS], len: 0 };
        let base = |t: &gate::Tap| {
            (match t.kind {
                PlaneKind::First => 0,
                PlaneKind::Second => bins,
            }) + (t.edge as usize - 1)
        };
        if let Some(a) = self.analyzed.as_ref().filter(|a| a.mueller_bits == m.map(f64::to_bits)) {
            for t in taps.as_slice() {
                st.s[st.len] = Stream { offset: base(t) * pixels, weight: t.coef };
                st.len += 1;
            }
            return (&a.planes, st);
        }
        // Components that cannot matter (|m_s| ≤ 1e-14 · |m_0|, e.g. the
        // cos 90° = 6e-17 of a polarizer at 45°) are skipped; since
        // |Q|, |U|, |V| ≤ I this changes a result by at most 1e-14 relative.
        let floor = m[0].abs() * 1e-14;
        for t in taps.as_slice() {
            for (s, &ms) in m.iter().enumerate() {
                if ms.abs() <= floor || ms == 0.0 {
                    continue;
                }
                st.s[st.len] = Stream { offset: (base(t) * 4 + s) * pixels, weight: t.coef * ms };
                st.len += 1;
            }
        }
        (&self.planes, st)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sensor_is_send_and_sync() {
        fn check<T: Send + Sync>() {}
        check::<Sensor>();
        check::<SceneLibrary>();
    }

    #[test]
    fn photon_energy_532() {
        let o = OpticalParams { wavelength_m: 532e-9, refractive_index: 1.0, pulse_center_s: 0.0 };
        assert!((o.photon_energy_j() - 3.734e-19).abs() < 1e-22);
    }
}
