//! The device's feature registers: every feature of the table maps to a
//! [`Key`]; [`Settings`] holds the writable values and applies writes after
//! the table's type and range checks.

use crate::protocol::features::{table, Feature, FeatureType};
use crate::protocol::{pixel_format_code, pixel_format_from_code, ErrorCode, Value};
use crate::scene::{Analyzer, Polarizer, Retarder};
use crate::sensor::{GateSpec, PixelFormat, Roi, SensorControls};

macro_rules! keys {
    ($($k:ident),* $(,)?) => {
        /// One variant per feature of `protocols/features.toml`, named alike.
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
        pub enum Key { $($k),* }
        impl Key {
            pub const ALL: &'static [Key] = &[$(Key::$k),*];
            pub fn from_name(name: &str) -> Option<Key> {
                match name { $(stringify!($k) => Some(Key::$k),)* _ => None }
            }
            pub fn name(self) -> &'static str {
                match self { $(Key::$k => stringify!($k)),* }
            }
        }
    };
}

keys!(
    DeviceVendorName, DeviceModelName, DeviceSerialNumber, DeviceFirmwareVersion, DeviceTemperature,
    Width, Height, PixelFormat, PayloadSize, SensorWidth, SensorHeight, OffsetX, OffsetY, WidthMax, HeightMax,
    GainSelector, Gain, BlackLevel, ComponentSelector, Scan3dDistanceUnit, Scan3dCoordinateSelector,
    Scan3dCoordinateScale, Scan3dCoordinateOffset, Scan3dInvalidDataFlag, Scan3dInvalidDataValue,
    AcquisitionMode, AcquisitionStart, AcquisitionStop, AcquisitionFrameRate, AcquisitionFrameCount, AcquisitionStatus,
    TriggerSelector, TriggerMode, TriggerSource, TriggerSoftware,
    ExposureTime, TimestampLatch, TimestampLatchValue, TimestampReset, ChunkFrameID, ChunkTimestamp,
    UndGateDelay, UndGateWidth, UndGateRise, UndGateFall, UndReadoutTime,
    UndGateSweepEnable, UndGateSweepFirstDelay, UndGateSweepLastDelay, UndGateSweepSteps, UndGateSweepIndex,
    UndAnalyzerPolarizerEnable, UndAnalyzerPolarizerAngle, UndAnalyzerRetarderEnable, UndAnalyzerRetarderAngle,
    UndAnalyzerRetardance,
    UndIntensifierGain, UndNeutralDensity, UndAdcBitDepth, UndFullWellCapacity, UndNoiseEnable,
    UndSceneSelector, UndSceneCount, UndSceneName,
    UndFramesSent, UndOvertriggerCount, UndFramesDroppedCount, UndRxFramesDropped, UndRxBytesDropped, UndRxSequenceGaps,
    UndFramesLostOnLinkCount, UndFramesLateCount,
);

impl Key {
    /// Features held by the frame source: the selected scene's detector
    /// settings and range encoding (each scene powers up with its own).
    pub fn is_sensor_control(self) -> bool {
        matches!(
            self,
            Key::Gain
                | Key::BlackLevel
                | Key::UndIntensifierGain
                | Key::UndNeutralDensity
                | Key::UndAdcBitDepth
                | Key::UndFullWellCapacity
                | Key::UndNoiseEnable
                | Key::Scan3dCoordinateScale
                | Key::Scan3dCoordinateOffset
        )
    }
}

impl Key {
    /// The analyzer in front of the detector (the frame source prepares it when written).
    pub fn is_analyzer(self) -> bool {
        matches!(
            self,
            Key::UndAnalyzerPolarizerEnable
                | Key::UndAnalyzerPolarizerAngle
                | Key::UndAnalyzerRetarderEnable
                | Key::UndAnalyzerRetarderAngle
                | Key::UndAnalyzerRetardance
        )
    }

    /// The region of interest, held by the frame source (each scene its own).
    pub fn is_roi(self) -> bool {
        matches!(self, Key::Width | Key::Height | Key::OffsetX | Key::OffsetY)
    }
}

/// `roi` with a write of one of its features applied (the source checks
/// that it stays on the sensor).
pub fn write_roi(roi: Roi, key: Key, value: i64) -> Roi {
    let v = value.max(0) as usize;
    match key {
        Key::Width => Roi { width: v, ..roi },
        Key::Height => Roi { height: v, ..roi },
        Key::OffsetX => Roi { offset_x: v, ..roi },
        Key::OffsetY => Roi { offset_y: v, ..roi },
        _ => roi,
    }
}

/// Largest full well the wire shows; a larger (or infinite) one reads as it.
const FULL_WELL_MAX_E: f64 = 1e12;

/// Reads a sensor control (None for other keys).
pub fn read_control(c: &SensorControls, key: Key) -> Option<Value<'static>> {
    let d = &c.detector;
    Some(match key {
        Key::Gain => Value::Float(d.gain_db),
        Key::BlackLevel => Value::Float(d.black_level_counts),
        Key::UndIntensifierGain => Value::Float(d.intensifier_gain),
        Key::UndNeutralDensity => Value::Float(d.neutral_density_od),
        Key::UndAdcBitDepth => Value::Integer(d.adc_bits as i64),
        Key::UndFullWellCapacity => Value::Float(d.full_well_e.min(FULL_WELL_MAX_E)),
        Key::UndNoiseEnable => Value::Boolean(d.noise),
        Key::Scan3dCoordinateScale => Value::Float(c.range_scale_mm),
        Key::Scan3dCoordinateOffset => Value::Float(c.range_offset_mm),
        _ => return None,
    })
}

/// `c` with a write that passed the table's checks applied, or the refusal
/// when it contradicts another setting.
pub fn write_control(c: &SensorControls, key: Key, value: &Value<'_>) -> Result<SensorControls, (ErrorCode, String)> {
    let mut n = *c;
    let d = &mut n.detector;
    match (key, value) {
        (Key::Gain, Value::Float(x)) => d.gain_db = *x,
        (Key::BlackLevel, Value::Float(x)) => d.black_level_counts = *x,
        (Key::UndIntensifierGain, Value::Float(x)) => d.intensifier_gain = *x,
        (Key::UndNeutralDensity, Value::Float(x)) => d.neutral_density_od = *x,
        (Key::UndAdcBitDepth, Value::Integer(i)) => d.adc_bits = *i as u32,
        (Key::UndFullWellCapacity, Value::Float(x)) => d.full_well_e = *x,
        (Key::UndNoiseEnable, Value::Boolean(b)) => d.noise = *b,
        (Key::Scan3dCoordinateScale, Value::Float(x)) => n.range_scale_mm = *x,
        (Key::Scan3dCoordinateOffset, Value::Float(x)) => n.range_offset_mm = *x,
        _ => return Err((ErrorCode::Internal, format!("{} is not a sensor control", key.name()))),
    }
    let largest = (1u64 << n.detector.adc_bits) - 1;
    if n.detector.black_level_counts > largest as f64 {
        let bl = n.detector.black_level_counts;
        let bits = n.detector.adc_bits;
        let m = if key == Key::BlackLevel {
            format!("BlackLevel {bl} DN is above the largest code {largest} of UndAdcBitDepth {bits}")
        } else {
            format!("UndAdcBitDepth {bits} leaves BlackLevel {bl} DN above its largest code {largest}; lower BlackLevel first")
        };
        return Err((ErrorCode::OutOfRange, m));
    }
    Ok(n)
}

/// Feature id → key, for every id of the table (ids are small).
pub struct KeyMap {
    by_id: Vec<Option<(Key, &'static Feature)>>,
}

impl KeyMap {
    pub fn new() -> KeyMap {
        let t = table();
        let max = t.features.iter().map(|f| f.id as usize).max().unwrap_or(0);
        let mut by_id = vec![None; max + 1];
        for f in &t.features {
            let key = Key::from_name(&f.name).unwrap_or_else(|| panic!("server has no handler for feature {}", f.name));
            by_id[f.id as usize] = Some((key, f));
        }
        KeyMap { by_id }
    }

    pub fn get(&self, id: u16) -> Option<(Key, &'static Feature)> {
        self.by_id.get(id as usize).copied().flatten()
    }
}

impl Default for KeyMap {
    fn default() -> Self {
        Self::new()
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AcquisitionMode {
    SingleFrame = 0,
    MultiFrame = 1,
    Continuous = 2,
}

/// ComponentSelector codes (GenDC component ids).
pub const COMPONENT_INTENSITY: u32 = 1;
pub const COMPONENT_RANGE: u32 = 4;
/// Scan3dCoordinateSelector's only entry: the range along the line of sight.
pub const COORDINATE_C: u32 = 2;

/// Writable settings.
#[derive(Clone, Debug)]
pub struct Settings {
    pub pixel_format: PixelFormat,
    pub acquisition_mode: AcquisitionMode,
    pub frame_rate_hz: f64,
    pub frame_count: u64,
    pub trigger_on: bool,
    pub exposure_us: f64,
    pub readout_us: f64,
    pub gate: GateSpec,
    pub sweep_enable: bool,
    pub sweep_first_ps: u64,
    pub sweep_last_ps: u64,
    pub sweep_steps: u64,
    pub sweep_index: u64,
    pub analyzer: Analyzer,
    pub scene: usize,
}

fn def_int(name: &str) -> i64 {
    match table().by_name(name).and_then(|f| f.default.clone()) {
        Some(crate::protocol::features::DefaultValue::Int(i)) => i,
        _ => 0,
    }
}

fn def_float(name: &str) -> f64 {
    match table().by_name(name).and_then(|f| f.default.clone()) {
        Some(crate::protocol::features::DefaultValue::Float(x)) => x,
        Some(crate::protocol::features::DefaultValue::Int(i)) => i as f64,
        _ => 0.0,
    }
}

impl Settings {
    /// Power-up values: the table's defaults, the analyzer of scene 0.
    pub fn new(analyzer: Analyzer) -> Settings {
        Settings {
            pixel_format: PixelFormat::Mono16,
            acquisition_mode: AcquisitionMode::Continuous,
            frame_rate_hz: def_float("AcquisitionFrameRate"),
            frame_count: def_int("AcquisitionFrameCount") as u64,
            trigger_on: false,
            exposure_us: def_float("ExposureTime"),
            readout_us: def_float("UndReadoutTime"),
            gate: GateSpec {
                delay_ps: def_int("UndGateDelay") as u64,
                width_ps: def_int("UndGateWidth") as u64,
                rise_ps: def_int("UndGateRise") as u32,
                fall_ps: def_int("UndGateFall") as u32,
            },
            sweep_enable: false,
            sweep_first_ps: def_int("UndGateSweepFirstDelay") as u64,
            sweep_last_ps: def_int("UndGateSweepLastDelay") as u64,
            sweep_steps: def_int("UndGateSweepSteps") as u64,
            sweep_index: 0,
            analyzer,
            scene: 0,
        }
    }

    /// Gate delay of sweep step `i` (the sensor's `sweep` rounding; a
    /// one-step sweep stays at the first delay).
    pub fn sweep_delay(&self, i: u64) -> u64 {
        let steps = self.sweep_steps.clamp(1, u32::MAX as u64) as u32;
        match crate::sensor::sweep(self.sweep_first_ps, self.sweep_last_ps, steps, 1) {
            Ok(sw) => sw.gate((i as u32).min(steps - 1)).delay_ps,
            Err(_) => self.sweep_first_ps,
        }
    }

    /// Reads a writable setting (None for keys the server computes).
    pub fn read(&self, key: Key) -> Option<Value<'static>> {
        let deg = f64::to_degrees;
        Some(match key {
            Key::PixelFormat => Value::Enumeration(pixel_format_code(self.pixel_format)),
            Key::GainSelector | Key::Scan3dDistanceUnit => Value::Enumeration(0),
            Key::Scan3dCoordinateSelector => Value::Enumeration(COORDINATE_C),
            Key::ComponentSelector => Value::Enumeration(match self.pixel_format {
                PixelFormat::Coord3dC16 => COMPONENT_RANGE,
                _ => COMPONENT_INTENSITY,
            }),
            Key::AcquisitionMode => Value::Enumeration(self.acquisition_mode as u32),
            Key::AcquisitionFrameRate => Value::Float(self.frame_rate_hz),
            Key::AcquisitionFrameCount => Value::Integer(self.frame_count as i64),
            Key::TriggerSelector | Key::TriggerSource => Value::Enumeration(0),
            Key::TriggerMode => Value::Enumeration(u32::from(self.trigger_on)),
            Key::ExposureTime => Value::Float(self.exposure_us),
            Key::UndReadoutTime => Value::Float(self.readout_us),
            Key::UndGateDelay => Value::Integer(self.gate.delay_ps as i64),
            Key::UndGateWidth => Value::Integer(self.gate.width_ps as i64),
            Key::UndGateRise => Value::Integer(self.gate.rise_ps as i64),
            Key::UndGateFall => Value::Integer(self.gate.fall_ps as i64),
            Key::UndGateSweepEnable => Value::Boolean(self.sweep_enable),
            Key::UndGateSweepFirstDelay => Value::Integer(self.sweep_first_ps as i64),
            Key::UndGateSweepLastDelay => Value::Integer(self.sweep_last_ps as i64),
            Key::UndGateSweepSteps => Value::Integer(self.sweep_steps as i64),
            Key::UndGateSweepIndex => Value::Integer(self.sweep_index as i64),
            Key::UndAnalyzerPolarizerEnable => Value::Boolean(self.analyzer.polarizer.is_some()),
            Key::UndAnalyzerPolarizerAngle => Value::Float(self.analyzer.polarizer.map_or(0.0, |p| deg(p.axis_rad))),
            Key::UndAnalyzerRetarderEnable => Value::Boolean(self.analyzer.retarder.is_some()),
            Key::UndAnalyzerRetarderAngle => Value::Float(self.analyzer.retarder.map_or(0.0, |r| deg(r.fast_axis_rad))),
            Key::UndAnalyzerRetardance => Value::Float(self.analyzer.retarder.map_or(90.0, |r| deg(r.retardance_rad))),
            Key::UndSceneSelector => Value::Integer(self.scene as i64),
            _ => return None,
        })
    }

    /// Applies a write that passed the table's checks. `acquiring` and
    /// `scenes` give the state that some writes depend on. Returns the error
    /// code and message when the write is refused.
    pub fn write(
        &mut self,
        key: Key,
        f: &Feature,
        value: &Value<'_>,
        acquiring: bool,
        scenes: usize,
    ) -> Result<(), (ErrorCode, String)> {
        let int = |v: &Value<'_>| if let Value::Integer(i) = v { *i } else { 0 };
        let float = |v: &Value<'_>| if let Value::Float(x) = v { *x } else { 0.0 };
        let boolean = |v: &Value<'_>| matches!(v, Value::Boolean(true));
        let code = |v: &Value<'_>| if let Value::Enumeration(e) = v { *e } else { 0 };
        let locked = || Err((ErrorCode::WrongState, format!("{} cannot change during an acquisition", f.name)));
        debug_assert!(f.ty != FeatureType::Command);
        let rad = f64::to_radians;
        match key {
            Key::PixelFormat => {
                if acquiring {
                    return locked();
                }
                self.pixel_format = pixel_format_from_code(code(value)).ok_or((ErrorCode::OutOfRange, "no such pixel format".into()))?;
            }
            Key::ComponentSelector => {
                if acquiring {
                    return locked();
                }
                let range = code(value) == COMPONENT_RANGE;
                if range {
                    self.pixel_format = PixelFormat::Coord3dC16;
                } else if self.pixel_format == PixelFormat::Coord3dC16 {
                    self.pixel_format = PixelFormat::Mono16;
                }
            }
            Key::GainSelector | Key::Scan3dCoordinateSelector => {}
            Key::AcquisitionMode => {
                if acquiring {
                    return locked();
                }
                self.acquisition_mode = match code(value) {
                    0 => AcquisitionMode::SingleFrame,
                    1 => AcquisitionMode::MultiFrame,
                    _ => AcquisitionMode::Continuous,
                };
            }
            Key::AcquisitionFrameRate => self.frame_rate_hz = float(value),
            Key::AcquisitionFrameCount => self.frame_count = int(value) as u64,
            Key::TriggerSelector | Key::TriggerSource => {}
            Key::TriggerMode => self.trigger_on = code(value) == 1,
            Key::ExposureTime => self.exposure_us = float(value),
            Key::UndReadoutTime => self.readout_us = float(value),
            Key::UndGateDelay => self.gate.delay_ps = int(value) as u64,
            Key::UndGateWidth => self.gate.width_ps = int(value) as u64,
            Key::UndGateRise => self.gate.rise_ps = int(value) as u32,
            Key::UndGateFall => self.gate.fall_ps = int(value) as u32,
            Key::UndGateSweepEnable => self.sweep_enable = boolean(value),
            Key::UndGateSweepFirstDelay => self.sweep_first_ps = int(value) as u64,
            Key::UndGateSweepLastDelay => self.sweep_last_ps = int(value) as u64,
            Key::UndGateSweepSteps => {
                self.sweep_steps = int(value) as u64;
                self.sweep_index %= self.sweep_steps.max(1);
            }
            Key::UndGateSweepIndex => {
                let i = int(value) as u64;
                if i >= self.sweep_steps {
                    return Err((ErrorCode::OutOfRange, format!("UndGateSweepIndex {i} >= UndGateSweepSteps {}", self.sweep_steps)));
                }
                self.sweep_index = i;
            }
            Key::UndAnalyzerPolarizerEnable => {
                self.analyzer.polarizer = if boolean(value) { Some(self.analyzer.polarizer.unwrap_or(Polarizer { axis_rad: 0.0 })) } else { None };
            }
            Key::UndAnalyzerPolarizerAngle => {
                let p = self.analyzer.polarizer.get_or_insert(Polarizer { axis_rad: 0.0 });
                p.axis_rad = rad(float(value));
            }
            Key::UndAnalyzerRetarderEnable => {
                let quarter = Retarder { fast_axis_rad: 0.0, retardance_rad: std::f64::consts::FRAC_PI_2 };
                self.analyzer.retarder = if boolean(value) { Some(self.analyzer.retarder.unwrap_or(quarter)) } else { None };
            }
            Key::UndAnalyzerRetarderAngle | Key::UndAnalyzerRetardance => {
                let r = self.analyzer.retarder.get_or_insert(Retarder { fast_axis_rad: 0.0, retardance_rad: std::f64::consts::FRAC_PI_2 });
                if key == Key::UndAnalyzerRetardance {
                    r.retardance_rad = rad(float(value));
                } else {
                    r.fast_axis_rad = rad(float(value));
                }
            }
            Key::UndSceneSelector => {
                let i = int(value) as usize;
                if i >= scenes {
                    return Err((ErrorCode::OutOfRange, format!("UndSceneSelector {i}: only {scenes} scenes are loaded")));
                }
                self.scene = i;
            }
            _ => return Err((ErrorCode::AccessDenied, format!("{} is not writable", f.name))),
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_table_feature_has_a_key_and_back() {
        let _ = KeyMap::new();
        for k in Key::ALL {
            assert!(table().by_name(k.name()).is_some(), "{} not in the table", k.name());
        }
        assert_eq!(Key::ALL.len(), table().features.len());
    }

    #[test]
    fn writable_features_round_trip_their_defaults() {
        let s = Settings::new(Analyzer::default());
        for f in &table().features {
            let k = Key::from_name(&f.name).unwrap();
            if f.access == crate::protocol::Access::RW && !k.is_sensor_control() && !k.is_roi() {
                let v = s.read(k).unwrap_or_else(|| panic!("{} has no stored value", f.name));
                f.check(&v).unwrap_or_else(|e| panic!("default of {}: {e}", f.name));
            }
        }
    }

    #[test]
    fn sweep_steps() {
        let mut s = Settings::new(Analyzer::default());
        s.sweep_first_ps = 1000;
        s.sweep_last_ps = 0;
        s.sweep_steps = 3;
        assert_eq!([s.sweep_delay(0), s.sweep_delay(1), s.sweep_delay(2)], [1000, 500, 0]);
    }
}
