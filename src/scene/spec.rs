//! The raw scene-file schema, exactly as it appears in TOML.
//!
//! These structs only describe the *shape* of a scene file: serde rejects
//! unknown keys (`deny_unknown_fields`) and wrong types, and every value is
//! wrapped in [`Spanned`] so that the validation layer (`scene::validate`)
//! can point at the offending text. Units are the ones in the field names;
//! conversion to SI happens during validation.
//!
//! Fixed-length lists (`position_m = [x, y, z]`, `center_m = [x, y]`) are
//! read as lists of any length and counted during validation: serde's
//! fixed-size arrays silently drop extra elements of a TOML array.
//!
//! Variant-dependent tables (sources, targets, pulses, phase functions) are
//! flat structs with a `kind`/`shape` discriminator rather than tagged
//! enums, because `Spanned` does not survive inside internally-tagged enums;
//! validation rejects fields that do not belong to the chosen kind.

use serde::Deserialize;
use toml::Spanned;

pub type S<T> = Spanned<T>;
pub type Opt<T> = Option<Spanned<T>>;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneSpec {
    pub name: Opt<String>,
    pub medium: Opt<MediumSpec>,
    pub range: S<RangeSpec>,
    pub background: Opt<SurfaceSpec>,
    #[serde(default)]
    pub source: Vec<S<SourceSpec>>,
    pub camera: S<CameraSpec>,
    #[serde(default)]
    pub cloud: Vec<S<CloudSpec>>,
    #[serde(default)]
    pub target: Vec<S<TargetSpec>>,
    pub output: Opt<OutputSpec>,
    pub variance_reduction: Opt<VarianceReductionSpec>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MediumSpec {
    pub kind: Opt<MediumKind>,
    pub refractive_index: Opt<f64>,
}

#[derive(Clone, Copy, Debug, Default, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum MediumKind {
    #[default]
    Air,
    Water,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RangeSpec {
    pub start_m: Opt<f64>,
    pub background_m: S<f64>,
}

/// The `[background]` table; `albedo`/`brdf` also appear on targets.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SurfaceSpec {
    pub albedo: Opt<f64>,
    pub brdf: Opt<BrdfKind>,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum BrdfKind {
    Lambertian,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceSpec {
    pub kind: S<SourceKind>,
    pub wavelength_nm: S<f64>,
    pub pulse_energy_j: Opt<f64>,
    pub power_w: Opt<f64>,
    pub pulse: Opt<PulseSpec>,
    pub delay_ns: Opt<f64>,
    pub stokes: Opt<Vec<f64>>,
    pub polarization_axis: Opt<Vec<f64>>,
    // Beam fields.
    pub position_m: Opt<Vec<f64>>,
    pub direction: Opt<Vec<f64>>,
    pub diameter_m: Opt<f64>,
    pub divergence_mrad: Opt<f64>,
    pub profile: Opt<BeamProfileKind>,
    // Pattern fields.
    pub center_m: Opt<Vec<f64>>,
    pub normal: Opt<Vec<f64>>,
    pub axis_u: Opt<Vec<f64>>,
    pub size_m: Opt<f64>,
    pub pattern: Opt<PatternName>,
    pub period_m: Opt<f64>,
    pub spokes: Opt<i64>,
    pub emission_half_angle_deg: Opt<f64>,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum SourceKind {
    Beam,
    Pattern,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum BeamProfileKind {
    TopHat,
    Gaussian,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum PatternName {
    Uniform,
    Bars,
    Radial,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PulseSpec {
    pub shape: S<PulseShapeKind>,
    pub fwhm_ns: Opt<f64>,
    pub width_ns: Opt<f64>,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum PulseShapeKind {
    Gaussian,
    Rectangular,
    Continuous,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    pub position_m: Opt<Vec<f64>>,
    pub direction: Opt<Vec<f64>>,
    pub up: Opt<Vec<f64>>,
    pub aperture_diameter_m: S<f64>,
    pub focal_length_mm: S<f64>,
    pub focus_distance_m: Opt<f64>,
    pub pixels: S<i64>,
    pub pixel_pitch_um: Opt<f64>,
    pub fov_mrad: Opt<f64>,
    pub polarizer_axis_deg: Opt<f64>,
    pub retarder: Opt<RetarderSpec>,
    pub gate: Opt<GateSpec>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RetarderSpec {
    pub fast_axis_deg: S<f64>,
    pub retardance_deg: S<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GateSpec {
    pub delay_ns: S<f64>,
    pub width_ns: S<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CloudSpec {
    pub start_m: S<f64>,
    pub end_m: S<f64>,
    pub profile: Opt<ProfileKind>,
    pub start_weight: Opt<f64>,
    pub end_weight: Opt<f64>,
    pub edge_weight: Opt<f64>,
    pub center_weight: Opt<f64>,
    pub extinction_per_m: Opt<f64>,
    pub optical_depth: Opt<f64>,
    /// Mie and spheroid clouds only: mean number density, m⁻³.
    pub number_density_per_m3: Opt<f64>,
    pub single_scattering_albedo: Opt<f64>,
    pub phase: Opt<PhaseSpecRaw>,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum ProfileKind {
    Uniform,
    Linear,
    Parabolic,
}

/// The `phase = { kind = ... }` table of a cloud; which keys apply depends
/// on `kind` (see `docs/phase-functions.md`).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhaseSpecRaw {
    pub kind: S<PhaseKind>,
    pub g: Opt<f64>,
    pub depolarization: Opt<f64>,
    // Two-term Henyey–Greenstein.
    pub g_forward: Opt<f64>,
    pub g_backward: Opt<f64>,
    pub forward_weight: Opt<f64>,
    // Fournier–Forand.
    pub particle_index: Opt<f64>,
    pub junge_slope: Opt<f64>,
    pub backscatter_fraction: Opt<f64>,
    // Mie spheres and spheroids.
    pub index: Opt<String>,
    pub wavelength_nm: Opt<f64>,
    pub aspect_ratio: Opt<f64>,
    pub distribution: Opt<DistributionKind>,
    pub radius_um: Opt<f64>,
    pub mean_radius_um: Opt<f64>,
    pub std_dev_um: Opt<f64>,
    pub median_radius_um: Opt<f64>,
    pub sigma: Opt<f64>,
    pub modes: Opt<Vec<S<ModeSpec>>>,
    pub effective_radius_um: Opt<f64>,
    pub effective_variance: Opt<f64>,
    pub mode_radius_um: Opt<f64>,
    pub alpha: Opt<f64>,
    pub gamma: Opt<f64>,
    // Tabulated.
    pub file: Opt<String>,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum PhaseKind {
    Isotropic,
    HenyeyGreenstein,
    TwoTermHenyeyGreenstein,
    Rayleigh,
    FournierForand,
    PureWater,
    Mie,
    Spheroid,
    Tabulated,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum DistributionKind {
    Monodisperse,
    Normal,
    Lognormal,
    Bilognormal,
    Gamma,
    ModifiedGamma,
}

/// One mode of a bi-log-normal distribution.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModeSpec {
    pub weight: S<f64>,
    pub median_radius_um: S<f64>,
    pub sigma: S<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetSpec {
    pub kind: S<TargetKind>,
    pub name: Opt<String>,
    pub albedo: Opt<f64>,
    pub brdf: Opt<BrdfKind>,
    pub center_m: Opt<Vec<f64>>,
    pub radius_m: Opt<f64>,
    pub height_m: Opt<f64>,
    pub size_m: Opt<Vec<f64>>,
    pub yaw_deg: Opt<f64>,
    pub rings: Opt<i64>,
    pub radius_step_m: Opt<f64>,
    pub height_step_m: Opt<f64>,
    pub count: Opt<i64>,
    pub width_m: Opt<f64>,
    pub period_m: Opt<f64>,
    pub length_m: Opt<f64>,
    pub orientation_deg: Opt<f64>,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum TargetKind {
    Cylinder,
    Box,
    ConcentricCylinders,
    Bars,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputSpec {
    pub time_start_ns: Opt<f64>,
    pub time_bin_ns: Opt<f64>,
    pub time_span_ns: Opt<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VarianceReductionSpec {
    pub forced_collision: Opt<crate::scene::ForcedCollision>,
    pub roulette_below: Opt<f64>,
    pub survival_weight: Opt<f64>,
    pub split_above: Opt<f64>,
    pub receiver_bias: Opt<f64>,
    pub receiver_cone_deg: Opt<f64>,
    pub surface_estimate: Opt<bool>,
    pub volume_estimate: Opt<crate::scene::VolumeEstimate>,
    pub stratified_emission: Opt<bool>,
    pub volume_aperture_samples: Opt<i64>,
}
