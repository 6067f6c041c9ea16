//! Where frames come from: the [`FrameSource`] trait, implemented by the
//! virtual sensor ([`SensorSource`]) and by a synthetic [`TestPattern`]
//! whose pixels are a cheap, exact function of the gate (for tests of the
//! protocol that do not need a rendered scene).

use crate::scene::{Analyzer, Scene};
use crate::sensor::{DetectorConfig, GateSpec, PixelFormat, Roi, Sensor, SensorControls, SensorError};

#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    #[error(transparent)]
    Sensor(#[from] SensorError),
    #[error("output buffer holds {got} bytes, the frame needs {need}")]
    BufferSize { got: usize, need: usize },
}

/// A scene the server can take frames of.
pub trait FrameSource: Send {
    fn name(&self) -> &str;
    /// Width of a frame: the region of interest.
    fn width(&self) -> usize;
    /// Height of a frame: the region of interest.
    fn height(&self) -> usize;
    /// Width of the whole sensor.
    fn sensor_width(&self) -> usize;
    /// Height of the whole sensor.
    fn sensor_height(&self) -> usize;
    fn roi(&self) -> Roi;
    /// Sets the region of interest (never per frame); refused when it
    /// leaves the sensor.
    fn set_roi(&mut self, roi: Roi) -> Result<(), String>;
    fn payload_len(&self, format: PixelFormat) -> usize {
        self.width() * self.height() * format.bytes_per_pixel()
    }
    /// The analyzer the scene file specifies (the power-up analyzer setting).
    fn default_analyzer(&self) -> Analyzer;
    /// The gate the scene file specifies, if any (the power-up gate setting).
    fn default_gate(&self) -> Option<GateSpec> {
        None
    }
    /// Prepares frames through `analyzer` (a host changed it; never per
    /// frame): the sensor folds it into its planes once.
    fn prepare_analyzer(&mut self, _analyzer: &Analyzer) {}
    /// The detector settings and range encoding a host reads and writes.
    fn controls(&self) -> SensorControls;
    /// Applies a host's settings (never per frame); on error nothing changes.
    fn set_controls(&mut self, controls: &SensorControls) -> Result<(), String>;
    /// Writes the frame for `gate` into `out` (exactly `payload_len(format)` bytes), without allocating.
    fn render_frame(
        &mut self,
        gate: &GateSpec,
        analyzer: &Analyzer,
        frame_id: u64,
        format: PixelFormat,
        out: &mut [u8],
    ) -> Result<(), SourceError>;
}

/// The virtual sensor of a rendered scene.
pub struct SensorSource {
    pub sensor: Sensor,
    name: String,
    analyzer: Analyzer,
}

impl SensorSource {
    pub fn new(scene: &Scene, sensor: Sensor) -> Self {
        SensorSource { sensor, name: scene.name.clone(), analyzer: scene.camera.analyzer }
    }

    /// A scene of the sensor's scene library.
    pub fn from_loaded(loaded: crate::sensor::LoadedScene) -> Self {
        let analyzer = loaded.sensor.default_analyzer();
        SensorSource { sensor: loaded.sensor, name: loaded.name, analyzer }
    }
}

impl FrameSource for SensorSource {
    fn name(&self) -> &str {
        &self.name
    }
    fn width(&self) -> usize {
        self.sensor.roi().width
    }
    fn height(&self) -> usize {
        self.sensor.roi().height
    }
    fn sensor_width(&self) -> usize {
        self.sensor.width()
    }
    fn sensor_height(&self) -> usize {
        self.sensor.height()
    }
    fn roi(&self) -> Roi {
        self.sensor.roi()
    }
    fn set_roi(&mut self, roi: Roi) -> Result<(), String> {
        self.sensor.set_roi(roi).map_err(|e| e.to_string())
    }
    fn payload_len(&self, format: PixelFormat) -> usize {
        self.sensor.payload_len(format)
    }
    fn default_analyzer(&self) -> Analyzer {
        self.analyzer
    }
    fn default_gate(&self) -> Option<GateSpec> {
        Some(self.sensor.default_gate()).filter(|g| g.width_ps > 0)
    }
    fn prepare_analyzer(&mut self, analyzer: &Analyzer) {
        self.sensor.prepare_analyzer(analyzer);
    }
    fn controls(&self) -> SensorControls {
        self.sensor.controls()
    }
    fn set_controls(&mut self, controls: &SensorControls) -> Result<(), String> {
        self.sensor.set_controls(controls).map_err(|e| e.to_string())
    }
    fn render_frame(
        &mut self,
        gate: &GateSpec,
        analyzer: &Analyzer,
        frame_id: u64,
        format: PixelFormat,
        out: &mut [u8],
    ) -> Result<(), SourceError> {
        Ok(self.sensor.render_frame(gate, analyzer, frame_id, format, out)?)
    }
}

/// Synthetic frames: pixel (x, y) of gate (delay d ps, width w ps, rise r,
/// fall f) has the value `v = d / 1000 + 3·(w / 1000) + r + f + 7x + 13y`
/// (wrapping), written in the requested format (Mono8: low byte; Mono12:
/// low 12 bits; Float32: `v as f32`; Coord3D_C16: as Mono16). Detector
/// settings are kept and read back but change no pixel; a region of
/// interest crops the pattern (pixel values stay those of sensor (x, y)).
pub struct TestPattern {
    pub width: usize,
    pub height: usize,
    pub name: String,
    controls: SensorControls,
    roi: Roi,
}

impl TestPattern {
    pub fn new(width: usize, height: usize) -> Self {
        let controls = SensorControls { detector: DetectorConfig::default().controls(), range_scale_mm: 1.0, range_offset_mm: 0.0 };
        let roi = Roi { offset_x: 0, offset_y: 0, width, height };
        TestPattern { width, height, name: format!("test pattern {width}x{height}"), controls, roi }
    }

    pub fn value(gate: &GateSpec, x: usize, y: usize) -> u32 {
        ((gate.delay_ps / 1000) as u32)
            .wrapping_add(3u32.wrapping_mul((gate.width_ps / 1000) as u32))
            .wrapping_add(gate.rise_ps)
            .wrapping_add(gate.fall_ps)
            .wrapping_add(7 * x as u32)
            .wrapping_add(13 * y as u32)
    }
}

impl FrameSource for TestPattern {
    fn name(&self) -> &str {
        &self.name
    }
    fn width(&self) -> usize {
        self.roi.width
    }
    fn height(&self) -> usize {
        self.roi.height
    }
    fn sensor_width(&self) -> usize {
        self.width
    }
    fn sensor_height(&self) -> usize {
        self.height
    }
    fn roi(&self) -> Roi {
        self.roi
    }
    fn set_roi(&mut self, roi: Roi) -> Result<(), String> {
        if !roi.fits(self.width, self.height) {
            return Err(format!("region {}x{} at ({}, {}) leaves the {}x{} sensor", roi.width, roi.height, roi.offset_x, roi.offset_y, self.width, self.height));
        }
        self.roi = roi;
        Ok(())
    }
    fn default_analyzer(&self) -> Analyzer {
        Analyzer::default()
    }
    fn controls(&self) -> SensorControls {
        self.controls
    }
    fn set_controls(&mut self, controls: &SensorControls) -> Result<(), String> {
        self.controls = *controls;
        Ok(())
    }
    fn render_frame(
        &mut self,
        gate: &GateSpec,
        _analyzer: &Analyzer,
        _frame_id: u64,
        format: PixelFormat,
        out: &mut [u8],
    ) -> Result<(), SourceError> {
        let need = self.payload_len(format);
        if out.len() != need {
            return Err(SourceError::BufferSize { got: out.len(), need });
        }
        let bpp = format.bytes_per_pixel();
        let Roi { offset_x, offset_y, width, height } = self.roi;
        for y in 0..height {
            for x in 0..width {
                let v = Self::value(gate, offset_x + x, offset_y + y);
                let o = &mut out[(y * width + x) * bpp..][..bpp];
                match format {
                    PixelFormat::Mono8 => o[0] = v as u8,
                    PixelFormat::Mono12 => o.copy_from_slice(&((v & 0x0FFF) as u16).to_le_bytes()),
                    PixelFormat::Mono16 | PixelFormat::Coord3dC16 => o.copy_from_slice(&(v as u16).to_le_bytes()),
                    PixelFormat::Float32 => o.copy_from_slice(&(v as f32).to_le_bytes()),
                }
            }
        }
        Ok(())
    }
}
