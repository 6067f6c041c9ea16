//! Turns the raw scene-file schema (`scene::spec`) into the validated model.
//!
//! Each table is converted to SI units by a small function that also fills
//! in its defaults and checks its constraints; cross-table checks (the range
//! must contain the camera, clouds must lie inside the range and must not
//! overlap, targets must not reach the camera, the gate must overlap the
//! time window) run once the pieces they relate are known. Errors carry the
//! dotted path of the offending field and point at its value.

mod camera;
mod clouds;
mod phase;
mod sources;
mod targets;

use camera::{camera, gate};
use clouds::clouds;
use phase::PhaseContext;
use sources::{source, SourceDraft};
use targets::targets;
use super::file::{span_of, Ctx, Result, Rule, Span, FINITE, FRACTION, NON_NEGATIVE, POSITIVE};
use super::spec::*;
use super::*;

/// Refractive index of air at visible wavelengths.
const AIR_INDEX: f64 = 1.000293;
/// Refractive index of water at visible wavelengths.
const WATER_INDEX: f64 = 1.333;
/// Most primitives a scene may hold once patterned targets are expanded.
const MAX_PRIMITIVES: usize = 256;
const MAX_PIXELS: i64 = 4096;
const MAX_TIME_BINS: usize = 100_000;
/// Default number of time bins when `time_bin_ns` is not given.
const DEFAULT_TIME_BINS: usize = 256;
/// Default Gaussian pulse FWHM, s.
const DEFAULT_FWHM_S: f64 = 1e-9;
/// Relative slack on the degree of polarization, for rounding in the file.
const STOKES_TOLERANCE: f64 = 1e-9;
/// Below this |sin| two directions count as parallel.
const PARALLEL_SIN: f64 = 1e-9;
const NS: f64 = 1e-9;
const NM: f64 = 1e-9;

pub(super) fn build_scene(ctx: &Ctx, spec: &SceneSpec, default_name: &str) -> Result<Scene> {
    check_counts(ctx, spec)?;
    let medium = medium(ctx, spec.medium.as_ref())?;
    let mut camera = camera(ctx, &spec.camera)?;
    let mut drafts = Vec::with_capacity(spec.source.len());
    for (i, s) in spec.source.iter().enumerate() {
        drafts.push(source(ctx, s, &format!("source[{i}]"), &camera)?);
    }
    let range = range(ctx, spec, &camera, &drafts)?;
    let background = background(ctx, spec.background.as_ref(), range.background_m)?;
    let phase_context = PhaseContext {
        wavelengths: drafts
            .iter()
            .enumerate()
            .map(|(i, d)| (d.source.wavelength_m, format!("source[{i}].wavelength_nm")))
            .collect(),
        medium_index: medium.refractive_index,
        scene_dir: ctx.file.parent().unwrap_or(std::path::Path::new("")),
    };
    let clouds = clouds(ctx, &spec.cloud, &range, &phase_context)?;
    let targets = targets(ctx, &spec.target, range.background_m - camera.position.z)?;
    let time_bins = time_bins(ctx, spec.output.as_ref(), &range, &medium, &drafts)?;
    camera.gate = gate(ctx, spec.camera.get_ref().gate.as_ref(), &time_bins)?;
    let sources = drafts.into_iter().map(|d| d.finish(&time_bins)).collect();
    let name = spec.name.as_ref().map_or_else(|| default_name.to_string(), |n| n.get_ref().clone());
    Ok(Scene {
        name,
        medium,
        sources,
        camera,
        clouds,
        targets,
        background,
        time_bins,
        variance_reduction: variance_reduction(ctx, spec.variance_reduction.as_ref())?,
        hash: String::new(),
    })
}

/// Table counts: at least one source, at most `MAX_CLOUDS` clouds and
/// `MAX_TARGETS` targets (pointing at the first header too many).
fn check_counts(ctx: &Ctx, spec: &SceneSpec) -> Result<()> {
    if spec.source.is_empty() {
        return Err(ctx.err(0..0, "source", "the scene needs at least one [[source]]"));
    }
    if let Some(c) = spec.cloud.get(MAX_CLOUDS) {
        let msg = format!("at most {MAX_CLOUDS} clouds are allowed");
        return Err(ctx.err(c.span(), &format!("cloud[{MAX_CLOUDS}]"), msg));
    }
    if let Some(t) = spec.target.get(MAX_TARGETS) {
        let msg = format!("at most {MAX_TARGETS} targets are allowed");
        return Err(ctx.err(t.span(), &format!("target[{MAX_TARGETS}]"), msg));
    }
    Ok(())
}

fn medium(ctx: &Ctx, spec: Option<&S<MediumSpec>>) -> Result<Medium> {
    let Some(spec) = spec.map(|s| s.get_ref()) else {
        return Ok(Medium { name: "air".into(), refractive_index: AIR_INDEX });
    };
    let kind = spec.kind.as_ref().map_or(MediumKind::Air, |k| *k.get_ref());
    let (name, index) = match kind {
        MediumKind::Air => ("air", AIR_INDEX),
        MediumKind::Water => ("water", WATER_INDEX),
    };
    match &spec.refractive_index {
        None => Ok(Medium { name: name.into(), refractive_index: index }),
        Some(n) => {
            let rule = Rule { ok: |n| n >= 1.0, text: ">= 1" };
            let n = ctx.num(n, "medium.refractive_index", rule)?;
            Ok(Medium { name: "custom".into(), refractive_index: n })
        }
    }
}

// ---------------------------------------------------------------- range

struct RangeLimits {
    start_m: f64,
    background_m: f64,
}

fn range(
    ctx: &Ctx,
    spec: &SceneSpec,
    camera: &Camera,
    sources: &[SourceDraft],
) -> Result<RangeLimits> {
    let r = spec.range.get_ref();
    let background_m = ctx.num(&r.background_m, "range.background_m", FINITE)?;
    let lowest = sources.iter().map(|s| s.z_m).fold(camera.position.z, f64::min);
    let start_m = ctx.opt_num(&r.start_m, "range.start_m", FINITE, lowest)?;
    let start_span = r.start_m.as_ref().map_or(spec.range.span(), |s| s.span());
    if start_m >= background_m {
        let msg = format!("must be less than range.background_m ({background_m} m), got {start_m}");
        return Err(ctx.err(start_span, "range.start_m", msg));
    }
    let camera_span = span_of(&spec.camera.get_ref().position_m).unwrap_or(spec.camera.span());
    check_in_range(
        ctx,
        camera.position.z,
        camera_span,
        "camera.position_m",
        start_m,
        background_m,
        false,
    )?;
    for s in sources {
        let pattern = matches!(s.source.emitter, Emitter::Pattern { .. });
        check_in_range(ctx, s.z_m, s.z_span.clone(), &s.z_field, start_m, background_m, pattern)?;
    }
    Ok(RangeLimits { start_m, background_m })
}

/// Emitters and the camera must lie in [start, background); a pattern may
/// lie on the background plane itself (a pattern painted on it).
fn check_in_range(
    ctx: &Ctx,
    z: f64,
    span: Span,
    field: &str,
    start: f64,
    background: f64,
    on_background_ok: bool,
) -> Result<()> {
    let beyond = if on_background_ok { z > background } else { z >= background };
    if z < start || beyond {
        let msg = format!(
            "z = {z} m is outside the range [{start} m, {background} m) \
             (range.start_m .. range.background_m)"
        );
        return Err(ctx.err(span, field, msg));
    }
    Ok(())
}

fn background(ctx: &Ctx, spec: Option<&S<SurfaceSpec>>, z_m: f64) -> Result<Background> {
    let surface = match spec {
        Some(s) => surface(ctx, s.get_ref(), "background", 0.1)?,
        None => Surface { albedo: 0.1, brdf: Brdf::Lambertian },
    };
    Ok(Background { z_m, surface })
}

fn surface(ctx: &Ctx, s: &SurfaceSpec, prefix: &str, default_albedo: f64) -> Result<Surface> {
    let albedo = ctx.opt_num(&s.albedo, &format!("{prefix}.albedo"), FRACTION, default_albedo)?;
    let brdf = brdf(s.brdf.as_ref());
    Ok(Surface { albedo, brdf })
}

fn brdf(b: Option<&S<BrdfKind>>) -> Brdf {
    match b.map(|b| *b.get_ref()) {
        None | Some(BrdfKind::Lambertian) => Brdf::Lambertian,
    }
}

// ---------------------------------------------------------------- variance reduction

fn variance_reduction(ctx: &Ctx, spec: Option<&S<VarianceReductionSpec>>) -> Result<VarianceReduction> {
    let d = VarianceReduction::default();
    let Some(spec) = spec else { return Ok(d) };
    let v = spec.get_ref();
    let f = "variance_reduction";
    let roulette_below = ctx.opt_num(&v.roulette_below, &format!("{f}.roulette_below"), NON_NEGATIVE, d.roulette_below)?;
    let survival_weight = ctx.opt_num(&v.survival_weight, &format!("{f}.survival_weight"), POSITIVE, d.survival_weight)?;
    let split_above = match &v.split_above {
        // `inf` turns splitting off; TOML spells it `inf`.
        Some(x) if x.get_ref().is_infinite() && *x.get_ref() > 0.0 => f64::INFINITY,
        other => ctx.opt_num(other, &format!("{f}.split_above"), POSITIVE, d.split_above)?,
    };
    let receiver_bias = ctx.opt_num(&v.receiver_bias, &format!("{f}.receiver_bias"), UNIT_INTERVAL_OPEN, d.receiver_bias)?;
    let cone_deg = ctx.opt_num(&v.receiver_cone_deg, &format!("{f}.receiver_cone_deg"), CONE_DEG, d.receiver_cone_half_angle_rad.to_degrees())?;
    if survival_weight < roulette_below {
        let span = v.survival_weight.as_ref().map_or(spec.span(), |s| s.span());
        return Err(ctx.err(span, &format!("{f}.survival_weight"), format!("must be >= roulette_below ({roulette_below})")));
    }
    // Copies of a split photon must not fall back under the roulette line.
    if split_above < 2.0 * survival_weight {
        let span = v.split_above.as_ref().map_or(spec.span(), |s| s.span());
        return Err(ctx.err(span, &format!("{f}.split_above"), format!("must be >= 2 x survival_weight ({})", 2.0 * survival_weight)));
    }
    let volume_aperture_samples = match &v.volume_aperture_samples {
        Some(k) => ctx.int(k, &format!("{f}.volume_aperture_samples"), 1, 64)? as u32,
        None => d.volume_aperture_samples,
    };
    Ok(VarianceReduction {
        forced_collision: v.forced_collision.as_ref().map_or(d.forced_collision, |x| *x.get_ref()),
        roulette_below,
        survival_weight,
        split_above,
        receiver_bias,
        receiver_cone_half_angle_rad: cone_deg.to_radians(),
        surface_estimate: v.surface_estimate.as_ref().map_or(d.surface_estimate, |x| *x.get_ref()),
        volume_estimate: v.volume_estimate.as_ref().map_or(d.volume_estimate, |x| *x.get_ref()),
        stratified_emission: v.stratified_emission.as_ref().map_or(d.stratified_emission, |x| *x.get_ref()),
        volume_aperture_samples,
    })
}

const UNIT_INTERVAL_OPEN: Rule = Rule { ok: |x| (0.0..1.0).contains(&x), text: "in [0, 1)" };
const CONE_DEG: Rule = Rule { ok: |x| x > 0.0 && x <= 90.0, text: "in (0, 90]" };

// ---------------------------------------------------------------- time

fn time_bins(
    ctx: &Ctx,
    spec: Option<&S<OutputSpec>>,
    range: &RangeLimits,
    medium: &Medium,
    sources: &[SourceDraft],
) -> Result<TimeBinning> {
    let empty = OutputSpec { time_start_ns: None, time_bin_ns: None, time_span_ns: None };
    let o = spec.map_or(&empty, |s| s.get_ref());
    let start_s = ctx.opt_num(&o.time_start_ns, "output.time_start_ns", FINITE, 0.0)? * NS;
    let span_s = match &o.time_span_ns {
        Some(s) => ctx.num(s, "output.time_span_ns", POSITIVE)? * NS,
        None => default_span_s(range, medium, sources),
    };
    let (bin_width_s, bins) = match &o.time_bin_ns {
        None => (span_s / DEFAULT_TIME_BINS as f64, DEFAULT_TIME_BINS),
        Some(b) => {
            let width_s = ctx.num(b, "output.time_bin_ns", POSITIVE)? * NS;
            // Round up to whole bins; the slack absorbs decimal rounding (800/0.1).
            let n = (span_s / width_s * (1.0 - 1e-12)).ceil();
            if !(1.0..=MAX_TIME_BINS as f64).contains(&n) {
                let msg = format!(
                    "gives {n} time bins over {} ns; 1..={MAX_TIME_BINS} allowed",
                    span_s / NS
                );
                return Err(ctx.err(b.span(), "output.time_bin_ns", msg));
            }
            (width_s, n as usize)
        }
    };
    if !(bin_width_s > 0.0 && bin_width_s.is_finite()) {
        let span = spec.map_or(0..0, |s| s.span());
        return Err(ctx.err(span, "output", "the time bins have zero width"));
    }
    Ok(TimeBinning { start_s, bin_width_s, bins })
}

/// Round trip across the range with 10 % margin, plus three pulse lengths
/// and the latest pulse delay, so every first-order return fits.
fn default_span_s(range: &RangeLimits, medium: &Medium, sources: &[SourceDraft]) -> f64 {
    let depth_m = range.background_m - range.start_m;
    let pulse_s = sources.iter().map(SourceDraft::pulse_length_s).fold(0.0, f64::max);
    let delay_s = sources.iter().map(|s| s.source.delay_s).fold(0.0, f64::max);
    2.2 * depth_m / medium.speed_m_per_s() + 3.0 * pulse_s + delay_s
}
