//! GigE Vision (issue #16): the emulator on the camera world's own wire.
//! GVCP (control, UDP port 3956) and GVSP (streaming) packet formats, the
//! device's register map and the GenICam XML that describes it, generated
//! from `protocols/features.toml` so the feature table stays the single
//! source of truth.
//!
//! - [`regmap`]: bootstrap registers of the standard, and where each UGCP
//!   feature lives in the device's register space.
//! - [`genicam`]: the GenICam XML of the device, generated from the table.

pub mod genicam;
pub mod regmap;
