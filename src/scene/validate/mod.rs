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
use super::file::{span_of, Ctx, Result, Rule, Span, FRACTION};
use super::rules::{COORDINATE_M, DURATION_NS, TIME_NS, UNIT_INTERVAL_OPEN};
use crate::numbers::fmt_num;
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
    // Targets before clouds: a camera inside a target is the mistake to
    // report, not the fog the target's camera position leaves behind it.
    let targets = targets(ctx, &spec.target, range.background_m, camera.position.z)?;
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
            // Gases and liquids up to dense glass; the index sets the speed of light.
            let n = ctx.num(n, "medium.refractive_index", Rule::closed(1.0, 3.0))?;
            Ok(Medium { name: "custom".into(), refractive_index: n })
        }
    }
}

// ---------------------------------------------------------------- range

struct RangeLimits {
    start_m: f64,
    background_m: f64,
    /// Who set the range start when `range.start_m` is not given: "the
    /// camera at z = 0 m (camera.position_m)".
    start_from: Option<String>,
}

/// Something that must lie inside the range: the camera or an emitter.
struct Placed<'a> {
    /// "the camera", "source[1]".
    what: String,
    z: f64,
    span: Span,
    field: &'a str,
    /// Whether the user wrote the position (else it is a default).
    written: bool,
    /// A pattern may lie on the background plane (a pattern painted on it).
    on_background_ok: bool,
}

fn range(
    ctx: &Ctx,
    spec: &SceneSpec,
    camera: &Camera,
    sources: &[SourceDraft],
) -> Result<RangeLimits> {
    let r = spec.range.get_ref();
    let background_m = ctx.num(&r.background_m, "range.background_m", COORDINATE_M)?;
    let camera_pos = &spec.camera.get_ref().position_m;
    let mut placed = vec![Placed {
        what: "the camera".into(),
        z: camera.position.z,
        span: span_of(camera_pos).unwrap_or(spec.camera.span()),
        field: "camera.position_m",
        written: camera_pos.is_some(),
        on_background_ok: false,
    }];
    for (i, s) in sources.iter().enumerate() {
        placed.push(Placed {
            what: format!("source[{i}]"),
            z: s.z_m,
            span: s.z_span.clone(),
            field: &s.z_field,
            written: s.z_written,
            on_background_ok: matches!(s.source.emitter, Emitter::Pattern { .. }),
        });
    }
    let (start_m, start_from) = match &r.start_m {
        Some(v) => {
            let start_m = ctx.num(v, "range.start_m", COORDINATE_M)?;
            if start_m >= background_m {
                let msg = format!(
                    "the range start at {} m must lie in front of the background at {} m (range.background_m)",
                    fmt_num(start_m),
                    fmt_num(background_m)
                );
                return Err(ctx.err(v.span(), "range.start_m", msg));
            }
            (start_m, None)
        }
        None => {
            // The range starts at the nearest of the camera and the emitters.
            let first = placed.iter().min_by(|a, b| a.z.total_cmp(&b.z)).expect("the camera");
            let from = format!("{} at z = {} m ({})", first.what, fmt_num(first.z), first.field);
            (first.z, Some(from))
        }
    };
    for p in &placed {
        check_in_range(ctx, spec, p, start_m, background_m)?;
    }
    Ok(RangeLimits { start_m, background_m, start_from })
}

/// The camera and emitters must lie in [start, background). The error
/// names the key the user wrote: the position when it was given, else the
/// range limit that leaves the default position outside.
fn check_in_range(ctx: &Ctx, spec: &SceneSpec, p: &Placed, start: f64, background: f64) -> Result<()> {
    let r = spec.range.get_ref();
    let (z, what, field) = (fmt_num(p.z), &p.what, p.field);
    let beyond = if p.on_background_ok { p.z > background } else { p.z >= background };
    if beyond {
        let bg = fmt_num(background);
        if !p.written {
            let msg = format!("the background at {bg} m must lie beyond {what} at z = {z} m ({field}, by default)");
            return Err(ctx.err(r.background_m.span(), "range.background_m", msg));
        }
        let msg = if p.z > background {
            format!("{what} at z = {z} m is beyond the background at {bg} m (range.background_m)")
        } else {
            format!("{what} at z = {z} m is on the background plane (range.background_m = {bg} m); it must be in front of it")
        };
        return Err(ctx.err(p.span.clone(), field, msg));
    }
    if p.z < start {
        // Only a written range.start_m can lie beyond the nearest emitter.
        let start_span = r.start_m.as_ref().map_or(spec.range.span(), |s| s.span());
        let s = fmt_num(start);
        if !p.written {
            let msg = format!("the range starts at {s} m, beyond {what} at z = {z} m ({field}, by default); start it at or before {z} m");
            return Err(ctx.err(start_span, "range.start_m", msg));
        }
        let msg = format!("{what} at z = {z} m is before the range start at {s} m (range.start_m); lower range.start_m to include it");
        return Err(ctx.err(p.span.clone(), field, msg));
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
    let roulette_below = ctx.opt_num(&v.roulette_below, &format!("{f}.roulette_below"), WEIGHT_FLOOR, d.roulette_below)?;
    let survival_weight = ctx.opt_num(&v.survival_weight, &format!("{f}.survival_weight"), WEIGHT, d.survival_weight)?;
    let split_above = match &v.split_above {
        // `inf` turns splitting off; TOML spells it `inf`.
        Some(x) if x.get_ref().is_infinite() && *x.get_ref() > 0.0 => f64::INFINITY,
        other => ctx.opt_num(other, &format!("{f}.split_above"), SPLIT_WEIGHT, d.split_above)?,
    };
    let receiver_bias = ctx.opt_num(&v.receiver_bias, &format!("{f}.receiver_bias"), UNIT_INTERVAL_OPEN, d.receiver_bias)?;
    let cone_deg = ctx.opt_num(&v.receiver_cone_deg, &format!("{f}.receiver_cone_deg"), CONE_DEG, d.receiver_cone_half_angle_rad.to_degrees())?;
    if survival_weight < roulette_below {
        let span = v.survival_weight.as_ref().map_or(spec.span(), |s| s.span());
        return Err(ctx.err(span, &format!("{f}.survival_weight"), format!("must be >= roulette_below ({})", fmt_num(roulette_below))));
    }
    // Copies of a split photon must not fall back under the roulette line.
    if split_above < 2.0 * survival_weight {
        let span = v.split_above.as_ref().map_or(spec.span(), |s| s.span());
        return Err(ctx.err(span, &format!("{f}.split_above"), format!("must be >= 2 x survival_weight ({})", fmt_num(2.0 * survival_weight))));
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

const CONE_DEG: Rule = Rule::positive_up_to(90.0);
/// Weights are relative to the launch weight 1 of a photon: a survivor
/// heavier than 100 photons, or a roulette line above it, only adds noise.
const WEIGHT: Rule = Rule::positive_up_to(100.0);
const WEIGHT_FLOOR: Rule = Rule::closed(0.0, 100.0);
const SPLIT_WEIGHT: Rule = Rule::positive_up_to(1e6);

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
    let start_s = ctx.opt_num(&o.time_start_ns, "output.time_start_ns", TIME_NS, 0.0)? * NS;
    let span_s = match &o.time_span_ns {
        Some(s) => ctx.num(s, "output.time_span_ns", DURATION_NS)? * NS,
        None => default_span_s(range, medium, sources),
    };
    let (bin_width_s, bins) = match &o.time_bin_ns {
        None => (span_s / DEFAULT_TIME_BINS as f64, DEFAULT_TIME_BINS),
        Some(b) => {
            let width_s = ctx.num(b, "output.time_bin_ns", DURATION_NS)? * NS;
            // Round up to whole bins; the slack absorbs decimal rounding (800/0.1).
            let n = (span_s / width_s * (1.0 - 1e-12)).ceil();
            if !(1.0..=MAX_TIME_BINS as f64).contains(&n) {
                let msg = format!(
                    "gives {} time bins over {} ns; 1..={MAX_TIME_BINS} allowed",
                    fmt_num(n),
                    fmt_num(span_s / NS)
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
