//! `[[source]]` tables: beams and emitting patterns, pulses, energy and
//! polarization.

use super::super::file::{span_of, Ctx, Result, Rule, Span};
use super::super::rules::{
    Bound, COORDINATE_M, DURATION_NS, ENERGY_J, LENGTH_M, POWER_W, TIME_NS, WAVELENGTH_NM,
};
use crate::numbers::fmt_num;
use super::super::spec::*;
use super::*;
use super::camera::perpendicular_part;
use glam::DVec3;
use std::f64::consts::PI;

/// A source whose emission timing may still depend on the time window
/// (continuous emission covers the whole window).
pub(super) struct SourceDraft {
    pub(super) source: Source,
    pub(super) continuous: bool,
    /// Continuous sources given by power rather than energy.
    pub(super) power_w: Option<f64>,
    /// z of the emitter, for the range checks.
    pub(super) z_m: f64,
    pub(super) z_span: Span,
    pub(super) z_field: String,
    /// Whether the position was written (a beam defaults to the camera's).
    pub(super) z_written: bool,
}

impl SourceDraft {
    /// Pulse duration used to size the default time window, s.
    pub(super) fn pulse_length_s(&self) -> f64 {
        match (self.continuous, self.source.pulse) {
            (true, _) => 0.0,
            (false, PulseShape::Gaussian { fwhm_s }) => fwhm_s,
            (false, PulseShape::Rectangular { width_s }) => width_s,
        }
    }

    pub(super) fn finish(mut self, bins: &TimeBinning) -> Source {
        if self.continuous {
            let width_s = bins.end_s() - bins.start_s;
            self.source.pulse = PulseShape::Rectangular { width_s };
            self.source.delay_s = bins.start_s;
            if let Some(p) = self.power_w {
                self.source.energy_j = p * width_s;
            }
        }
        self.source
    }
}

pub(super) fn source(ctx: &Ctx, spec: &S<SourceSpec>, prefix: &str, camera: &Camera) -> Result<SourceDraft> {
    let s = spec.get_ref();
    let f = |k: &str| format!("{prefix}.{k}");
    let wavelength_m = ctx.num(&s.wavelength_nm, &f("wavelength_nm"), WAVELENGTH_NM)? * NM;
    let (pulse, continuous) = pulse(ctx, s.pulse.as_ref(), prefix)?;
    let (energy_j, power_w) = energy(ctx, spec, prefix, continuous)?;
    let delay_s = match (&s.delay_ns, continuous) {
        (Some(d), true) => {
            return Err(ctx.err(
                d.span(),
                &f("delay_ns"),
                "continuous emission covers the whole time window; remove `delay_ns`",
            ))
        }
        (d, false) => ctx.opt_num(d, &f("delay_ns"), TIME_NS, 0.0)? * NS,
        (None, true) => 0.0,
    };
    let stokes = stokes(ctx, &s.stokes, &f("stokes"))?;
    let polarization_axis =
        ctx.opt_unit(&s.polarization_axis, &f("polarization_axis"), DVec3::X)?;
    let (emitter, z_key, z_name) = match s.kind.get_ref() {
        SourceKind::Beam => (beam(ctx, spec, prefix, camera)?, &s.position_m, "position_m"),
        SourceKind::Pattern => (pattern(ctx, spec, prefix)?, &s.center_m, "center_m"),
    };
    let z_m = match &emitter {
        Emitter::Beam { position, .. } => position.z,
        Emitter::Pattern { center, .. } => center.z,
    };
    let z_span = span_of(z_key).unwrap_or(spec.span());
    let z_field = f(z_name);
    let z_written = z_key.is_some();
    check_polarization_axis(ctx, spec, prefix, &emitter, polarization_axis)?;
    Ok(SourceDraft {
        source: Source {
            wavelength_m,
            energy_j,
            emitter,
            pulse,
            delay_s,
            stokes,
            polarization_axis,
        },
        continuous,
        power_w,
        z_m,
        z_span,
        z_field,
        z_written,
    })
}

/// A beam leaves its laser through at most a 10 m disk (a beam expander
/// of the largest telescopes); 0 is a point source.
const BEAM_DIAMETER_M: Rule = Rule::closed(0.0, 10.0);

/// The pulse shape and whether emission is continuous (the shape of a
/// continuous source is filled in once the time window is known).
pub(super) fn pulse(ctx: &Ctx, spec: Option<&S<PulseSpec>>, prefix: &str) -> Result<(PulseShape, bool)> {
    let Some(spec) = spec else {
        return Ok((PulseShape::Gaussian { fwhm_s: DEFAULT_FWHM_S }, false));
    };
    let p = spec.get_ref();
    let prefix = format!("{prefix}.pulse");
    let fwhm = ("fwhm_ns", span_of(&p.fwhm_ns));
    let width = ("width_ns", span_of(&p.width_ns));
    match p.shape.get_ref() {
        PulseShapeKind::Gaussian => {
            ctx.reject(&prefix, "Gaussian pulses", &[width])?;
            let fwhm_s = ctx.opt_num(&p.fwhm_ns, &format!("{prefix}.fwhm_ns"), DURATION_NS, 1.0)? * NS;
            Ok((PulseShape::Gaussian { fwhm_s }, false))
        }
        PulseShapeKind::Rectangular => {
            ctx.reject(&prefix, "rectangular pulses", &[fwhm])?;
            let w = p.width_ns.as_ref().ok_or_else(|| {
                ctx.missing(spec.span(), &prefix, "width_ns", "rectangular pulses")
            })?;
            let width_s = ctx.num(w, &format!("{prefix}.width_ns"), DURATION_NS)? * NS;
            Ok((PulseShape::Rectangular { width_s }, false))
        }
        PulseShapeKind::Continuous => {
            ctx.reject(&prefix, "continuous emission", &[fwhm, width])?;
            Ok((PulseShape::Rectangular { width_s: 0.0 }, true))
        }
    }
}

/// (energy in J, power in W): exactly one of `pulse_energy_j` / `power_w`,
/// and power only for continuous emission.
pub(super) fn energy(
    ctx: &Ctx,
    spec: &S<SourceSpec>,
    prefix: &str,
    continuous: bool,
) -> Result<(f64, Option<f64>)> {
    let s = spec.get_ref();
    let by_energy = ctx.exactly_one(
        spec.span(),
        prefix,
        ("pulse_energy_j", span_of(&s.pulse_energy_j)),
        ("power_w", span_of(&s.power_w)),
    )?;
    match (&s.pulse_energy_j, &s.power_w) {
        (Some(e), _) if by_energy => {
            Ok((ctx.num(e, &format!("{prefix}.pulse_energy_j"), ENERGY_J)?, None))
        }
        (_, Some(p)) if continuous => {
            Ok((0.0, Some(ctx.num(p, &format!("{prefix}.power_w"), POWER_W)?)))
        }
        (_, Some(p)) => Err(ctx.err(
            p.span(),
            &format!("{prefix}.power_w"),
            "`power_w` needs pulse = { shape = \"continuous\" }; use `pulse_energy_j` for pulses",
        )),
        _ => {
            Err(ctx.err(spec.span(), prefix, "needs exactly one of `pulse_energy_j` or `power_w`"))
        }
    }
}

/// Normalized Stokes vector [1, q, u, v]; the degree of polarization may
/// exceed 1 by rounding only, and is then clamped to 1.
pub(super) fn stokes(ctx: &Ctx, v: &Opt<Vec<f64>>, field: &str) -> Result<[f64; 4]> {
    let Some(v) = v else {
        return Ok([1.0, 0.0, 0.0, 0.0]);
    };
    let raw = ctx.array::<4>(v, field, "[I, Q, U, V]")?;
    // Only the ratios count: scaling by the largest component keeps
    // Q² + U² + V² from overflowing for huge (but valid) values.
    let largest = raw.iter().fold(0.0f64, |m, c| m.max(c.abs()));
    let [i, q, u, w] = if largest > 0.0 { raw.map(|c| c / largest) } else { raw };
    let dop_abs = (q * q + u * u + w * w).sqrt();
    if !(i > 0.0 && dop_abs <= i * (1.0 + STOKES_TOLERANCE)) {
        let shown: Vec<String> = raw.iter().map(|c| fmt_num(*c)).collect();
        let msg = format!(
            "non-normalisable Stokes vector [{}]: needs I > 0 and sqrt(Q²+U²+V²) <= I",
            shown.join(", ")
        );
        return Err(ctx.err(v.span(), field, msg));
    }
    let scale = if dop_abs > i { 1.0 / dop_abs } else { 1.0 / i };
    Ok([1.0, q * scale, u * scale, w * scale])
}

pub(super) fn beam(ctx: &Ctx, spec: &S<SourceSpec>, prefix: &str, camera: &Camera) -> Result<Emitter> {
    let s = spec.get_ref();
    let f = |k: &str| format!("{prefix}.{k}");
    ctx.reject(
        prefix,
        "beam sources",
        &[
            ("center_m", span_of(&s.center_m)),
            ("normal", span_of(&s.normal)),
            ("axis_u", span_of(&s.axis_u)),
            ("size_m", span_of(&s.size_m)),
            ("pattern", span_of(&s.pattern)),
            ("period_m", span_of(&s.period_m)),
            ("spokes", span_of(&s.spokes)),
            ("emission_half_angle_deg", span_of(&s.emission_half_angle_deg)),
        ],
    )?;
    // Unset position/direction/divergence make a coaxial flash that fills the FOV.
    let position = ctx.opt_vec3(&s.position_m, &f("position_m"), COORDINATE_M, camera.position)?;
    let direction = ctx.opt_unit(&s.direction, &f("direction"), camera.forward)?;
    let diameter_m = ctx.opt_num(&s.diameter_m, &f("diameter_m"), BEAM_DIAMETER_M, 0.0)?;
    let rule = Rule::new(Bound::Closed(0.0), Bound::Open(PI * 1000.0));
    let divergence_rad = match &s.divergence_mrad {
        Some(d) => ctx.num(d, &f("divergence_mrad"), rule)? * 1e-3,
        None => camera.fov_rad(),
    };
    let profile = match s.profile.as_ref().map(|p| *p.get_ref()) {
        None | Some(BeamProfileKind::TopHat) => BeamProfile::TopHat,
        Some(BeamProfileKind::Gaussian) => BeamProfile::Gaussian,
    };
    Ok(Emitter::Beam { position, direction, diameter_m, divergence_rad, profile })
}

pub(super) fn pattern(ctx: &Ctx, spec: &S<SourceSpec>, prefix: &str) -> Result<Emitter> {
    let s = spec.get_ref();
    let f = |k: &str| format!("{prefix}.{k}");
    ctx.reject(
        prefix,
        "pattern sources",
        &[
            ("position_m", span_of(&s.position_m)),
            ("direction", span_of(&s.direction)),
            ("diameter_m", span_of(&s.diameter_m)),
            ("divergence_mrad", span_of(&s.divergence_mrad)),
            ("profile", span_of(&s.profile)),
        ],
    )?;
    let what = "pattern sources";
    let c =
        s.center_m.as_ref().ok_or_else(|| ctx.missing(spec.span(), prefix, "center_m", what))?;
    let center = ctx.vec3(c, &f("center_m"), COORDINATE_M)?;
    let normal = ctx.opt_unit(&s.normal, &f("normal"), DVec3::NEG_Z)?;
    let axis_raw = ctx.opt_unit(&s.axis_u, &f("axis_u"), DVec3::X)?;
    let axis_u = perpendicular_part(axis_raw, normal).ok_or_else(|| {
        let span = span_of(&s.axis_u).unwrap_or(spec.span());
        ctx.err(span, &f("axis_u"), "must not be parallel to the pattern normal")
    })?;
    let size = s.size_m.as_ref().ok_or_else(|| ctx.missing(spec.span(), prefix, "size_m", what))?;
    let size_m = ctx.num(size, &f("size_m"), LENGTH_M)?;
    let pattern = pattern_kind(ctx, s, prefix)?;
    let rule = Rule::positive_up_to(90.0);
    let half =
        ctx.opt_num(&s.emission_half_angle_deg, &f("emission_half_angle_deg"), rule, 90.0)?;
    Ok(Emitter::Pattern {
        center,
        normal,
        axis_u,
        size_m,
        pattern,
        emission_half_angle_rad: half.to_radians(),
    })
}

pub(super) fn pattern_kind(ctx: &Ctx, s: &SourceSpec, prefix: &str) -> Result<PatternKind> {
    let f = |k: &str| format!("{prefix}.{k}");
    let name = s.pattern.as_ref().map_or(PatternName::Uniform, |p| *p.get_ref());
    let table = s.pattern.as_ref().map_or(0..0, |p| p.span());
    let period = ("period_m", span_of(&s.period_m));
    let spokes = ("spokes", span_of(&s.spokes));
    match name {
        PatternName::Uniform => {
            ctx.reject(prefix, "the uniform pattern", &[period, spokes])?;
            Ok(PatternKind::Uniform)
        }
        PatternName::Bars => {
            ctx.reject(prefix, "the bars pattern", &[spokes])?;
            let p = s
                .period_m
                .as_ref()
                .ok_or_else(|| ctx.missing(table, prefix, "period_m", "bar patterns"))?;
            Ok(PatternKind::Bars { period_m: ctx.num(p, &f("period_m"), LENGTH_M)? })
        }
        PatternName::Radial => {
            ctx.reject(prefix, "the radial pattern", &[period])?;
            let n = s
                .spokes
                .as_ref()
                .ok_or_else(|| ctx.missing(table, prefix, "spokes", "radial patterns"))?;
            Ok(PatternKind::Radial { spokes: ctx.int(n, &f("spokes"), 2, 100_000)? as u32 })
        }
    }
}

/// The polarization reference must have a component perpendicular to the
/// beam axis or pattern normal, or Q and U would be undefined on that axis.
pub(super) fn check_polarization_axis(
    ctx: &Ctx,
    spec: &S<SourceSpec>,
    prefix: &str,
    e: &Emitter,
    axis: DVec3,
) -> Result<()> {
    let along = match e {
        Emitter::Beam { direction, .. } => *direction,
        Emitter::Pattern { normal, .. } => *normal,
    };
    if perpendicular_part(axis, along).is_some() {
        return Ok(());
    }
    let span = span_of(&spec.get_ref().polarization_axis).unwrap_or(spec.span());
    Err(ctx.err(
        span,
        &format!("{prefix}.polarization_axis"),
        "must not be parallel to the emission axis",
    ))
}
