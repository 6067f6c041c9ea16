//! GigE Vision (issue #16): the emulator on the camera world's own wire.
//! GVCP (control, UDP port 3956) and GVSP (streaming) packet formats, the
//! device's register map and the GenICam XML that describes it, generated
//! from `protocols/features.toml` so the feature table stays the single
//! source of truth.
//!
//! - [`regmap`]: bootstrap registers of the standard, and where each UGCP
//!   feature lives in the device's register space;
//! - [`genicam`]: the GenICam XML of the device, generated from the table;
//! - [`gvcp`]: control commands and acknowledges;
//! - [`gvsp`]: stream packets (leader, payload, trailer).

pub mod genicam;
pub mod gvcp;
pub mod gvsp;
pub mod regmap;

/// The GenICam XML the device serves (in device memory at
/// [`regmap::XML_ADDRESS`]), generated from the feature table once.
pub fn device_xml() -> Result<&'static [u8], genicam::GenicamError> {
    genicam::genicam_xml().map(str::as_bytes)
}
