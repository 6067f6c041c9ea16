//! The `[camera]` table: pose, thin lens, detector, analyzer optics and gate.

use super::super::file::{span_of, Ctx, Result, Rule};
use super::super::rules::{
    Bound, ANGLE_DEG, COORDINATE_M, DURATION_NS, MAX_DISTANCE_M, MAX_F_NUMBER, MIN_F_NUMBER, TIME_NS,
};
use crate::numbers::fmt_num;
use super::super::spec::*;
use super::*;
use glam::DVec3;
use std::f64::consts::PI;

pub(super) fn camera(ctx: &Ctx, spec: &S<CameraSpec>) -> Result<Camera> {
    let c = spec.get_ref();
    let position = ctx.opt_vec3(&c.position_m, "camera.position_m", COORDINATE_M, DVec3::ZERO)?;
    let forward = ctx.opt_unit(&c.direction, "camera.direction", DVec3::Z)?;
    let up_raw = ctx.opt_unit(&c.up, "camera.up", DVec3::Y)?;
    let up = perpendicular_part(up_raw, forward).ok_or_else(|| {
        let span = c.up.as_ref().map_or(spec.span(), |u| u.span());
        ctx.err(span, "camera.up", "must not be parallel to the camera direction")
    })?;
    let focal_length_m = ctx.num(&c.focal_length_mm, "camera.focal_length_mm", FOCAL_LENGTH_MM)? * 1e-3;
    let aperture_diameter_m = aperture(ctx, &c.aperture_diameter_m, focal_length_m)?;
    let focus_distance_m = focus_distance(ctx, &c.focus_distance_m, focal_length_m)?;
    let pixels = ctx.int(&c.pixels, "camera.pixels", 1, MAX_PIXELS)? as usize;
    let mut camera = Camera {
        position,
        forward,
        up,
        right: up.cross(forward),
        aperture_diameter_m,
        focal_length_m,
        focus_distance_m,
        pixels,
        pixel_pitch_m: 0.0,
        analyzer: analyzer(ctx, c)?,
        gate: Gate { delay_s: 0.0, width_s: 0.0 }, // set once the time window is known
    };
    camera.pixel_pitch_m = pixel_pitch(ctx, spec, &camera)?;
    Ok(camera)
}

/// A phone camera's 1 mm to a 10 m telescope.
const FOCAL_LENGTH_MM: Rule = Rule::closed(1.0, 1e4);
const PIXEL_PITCH_UM: Rule = Rule::closed(0.1, 1e3);

/// The pupil diameter, between f/`MAX_F_NUMBER` and f/`MIN_F_NUMBER` for
/// the focal length (checked first, so the message can give both).
fn aperture(ctx: &Ctx, v: &S<f64>, focal_length_m: f64) -> Result<f64> {
    let rule = Rule::closed(focal_length_m / MAX_F_NUMBER, focal_length_m / MIN_F_NUMBER);
    let d = *v.get_ref();
    if rule.ok(d) {
        return Ok(d);
    }
    let msg = format!(
        "must be {} m (f-number {} to {} for the focal length of {} mm, camera.focal_length_mm), got {}",
        rule.describe(None),
        fmt_num(MIN_F_NUMBER),
        fmt_num(MAX_F_NUMBER),
        fmt_num(focal_length_m * 1e3),
        fmt_num(d)
    );
    Err(ctx.err(v.span(), "camera.aperture_diameter_m", msg))
}

/// The component of `v` perpendicular to unit `axis`, normalized; `None`
/// when `v` is (numerically) parallel to it.
pub(super) fn perpendicular_part(v: DVec3, axis: DVec3) -> Option<DVec3> {
    let p = v - v.dot(axis) * axis;
    let len = p.length();
    (len > PARALLEL_SIN * v.length()).then(|| p / len)
}

pub(super) fn focus_distance(ctx: &Ctx, v: &Opt<f64>, focal_length_m: f64) -> Result<f64> {
    let Some(v) = v else { return Ok(f64::INFINITY) };
    let d = *v.get_ref();
    let rule = Rule::new(Bound::Open(focal_length_m), Bound::Closed(MAX_DISTANCE_M));
    if d == f64::INFINITY || rule.ok(d) {
        Ok(d)
    } else {
        let msg = format!(
            "must be {} m (beyond the focal length, camera.focal_length_mm) or inf, got {}",
            rule.describe(None),
            fmt_num(d)
        );
        Err(ctx.err(v.span(), "camera.focus_distance_m", msg))
    }
}

pub(super) fn pixel_pitch(ctx: &Ctx, spec: &S<CameraSpec>, camera: &Camera) -> Result<f64> {
    let c = spec.get_ref();
    let pitch_given = ctx.exactly_one(
        spec.span(),
        "camera",
        ("pixel_pitch_um", span_of(&c.pixel_pitch_um)),
        ("fov_mrad", span_of(&c.fov_mrad)),
    )?;
    if let (true, Some(p)) = (pitch_given, &c.pixel_pitch_um) {
        return Ok(ctx.num(p, "camera.pixel_pitch_um", PIXEL_PITCH_UM)? * 1e-6);
    }
    let Some(fov) = &c.fov_mrad else {
        return Err(ctx.err(spec.span(), "camera", "no field of view"));
    };
    let rule = Rule::new(Bound::Open(0.0), Bound::Open(PI * 1000.0));
    let fov_rad = ctx.num(fov, "camera.fov_mrad", rule)? * 1e-3;
    Ok(2.0 * camera.image_distance_m() * (0.5 * fov_rad).tan() / camera.pixels as f64)
}

pub(super) fn analyzer(ctx: &Ctx, c: &CameraSpec) -> Result<Analyzer> {
    let polarizer = match &c.polarizer_axis_deg {
        Some(a) => Some(Polarizer {
            axis_rad: ctx.num(a, "camera.polarizer_axis_deg", ANGLE_DEG)?.to_radians(),
        }),
        None => None,
    };
    let retarder = match &c.retarder {
        Some(r) => {
            let r = r.get_ref();
            Some(Retarder {
                fast_axis_rad: ctx
                    .num(&r.fast_axis_deg, "camera.retarder.fast_axis_deg", ANGLE_DEG)?
                    .to_radians(),
                retardance_rad: ctx
                    .num(&r.retardance_deg, "camera.retarder.retardance_deg", ANGLE_DEG)?
                    .to_radians(),
            })
        }
        None => None,
    };
    Ok(Analyzer { retarder, polarizer })
}

pub(super) fn gate(ctx: &Ctx, spec: Option<&S<GateSpec>>, bins: &TimeBinning) -> Result<Gate> {
    let Some(spec) = spec else {
        return Ok(Gate { delay_s: bins.start_s, width_s: bins.end_s() - bins.start_s });
    };
    let g = spec.get_ref();
    let delay_s = ctx.num(&g.delay_ns, "camera.gate.delay_ns", TIME_NS)? * NS;
    let width_s = ctx.num(&g.width_ns, "camera.gate.width_ns", DURATION_NS)? * NS;
    if delay_s >= bins.end_s() || delay_s + width_s <= bins.start_s {
        let msg = format!(
            "the gate [{} ns, {} ns) does not overlap the time window [{} ns, {} ns) \
             (output.time_start_ns, output.time_span_ns)",
            fmt_num(delay_s / NS),
            fmt_num((delay_s + width_s) / NS),
            fmt_num(bins.start_s / NS),
            fmt_num(bins.end_s() / NS)
        );
        return Err(ctx.err(spec.span(), "camera.gate", msg));
    }
    Ok(Gate { delay_s, width_s })
}
