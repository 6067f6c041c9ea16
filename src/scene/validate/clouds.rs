//! `[[cloud]]` tables: slab limits, extinction profiles, single-scattering
//! albedo and phase functions (the phase table itself is `validate::phase`).
//! A Mie or spheroid cloud takes its albedo from the particles and may give
//! its extinction as a number density of them.

use super::super::file::{span_of, Ctx, Result, Span, FRACTION, NON_NEGATIVE};
use super::super::rules::{COORDINATE_M, MAX_OPTICAL_DEPTH};
use crate::numbers::fmt_num;
use super::super::spec::*;
use super::phase::{phase, PhaseContext};
use super::*;
use crate::optics::mie::ParticleOptics;

pub(super) fn clouds(
    ctx: &Ctx,
    specs: &[S<CloudSpec>],
    range: &RangeLimits,
    pc: &PhaseContext,
) -> Result<Vec<Cloud>> {
    let mut clouds: Vec<Cloud> = Vec::with_capacity(specs.len());
    for (i, spec) in specs.iter().enumerate() {
        let prefix = format!("cloud[{i}]");
        let cloud = cloud(ctx, spec, &prefix, range, pc)?;
        if let Some(j) =
            clouds.iter().position(|c| cloud.z_start_m < c.z_end_m && c.z_start_m < cloud.z_end_m)
        {
            let msg = format!(
                "overlaps cloud[{j}] ({} m .. {} m)",
                fmt_num(clouds[j].z_start_m),
                fmt_num(clouds[j].z_end_m)
            );
            return Err(ctx.err(spec.get_ref().start_m.span(), &format!("{prefix}.start_m"), msg));
        }
        clouds.push(cloud);
    }
    Ok(clouds)
}

pub(super) fn cloud(
    ctx: &Ctx,
    spec: &S<CloudSpec>,
    prefix: &str,
    range: &RangeLimits,
    pc: &PhaseContext,
) -> Result<Cloud> {
    let c = spec.get_ref();
    let f = |k: &str| format!("{prefix}.{k}");
    let z_start_m = ctx.num(&c.start_m, &f("start_m"), COORDINATE_M)?;
    let z_end_m = ctx.num(&c.end_m, &f("end_m"), COORDINATE_M)?;
    if z_end_m <= z_start_m {
        let msg = format!("must be greater than start_m ({} m), got {}", fmt_num(z_start_m), fmt_num(z_end_m));
        return Err(ctx.err(c.end_m.span(), &f("end_m"), msg));
    }
    if z_start_m < range.start_m {
        let (start, z) = (fmt_num(range.start_m), fmt_num(z_start_m));
        let msg = match &range.start_from {
            None => format!("the cloud starts at {z} m, before the range start at {start} m (range.start_m)"),
            // The user gave no range start: name what set it.
            Some(from) => format!(
                "the cloud starts at {z} m, behind {from}, where the range starts; \
                 give range.start_m to let a cloud reach behind the camera"
            ),
        };
        return Err(ctx.err(c.start_m.span(), &f("start_m"), msg));
    }
    if z_end_m > range.background_m {
        let msg = format!(
            "the cloud ends at {} m, beyond the background at {} m (range.background_m)",
            fmt_num(z_end_m),
            fmt_num(range.background_m)
        );
        return Err(ctx.err(c.end_m.span(), &f("end_m"), msg));
    }
    let thickness_m = z_end_m - z_start_m;
    let profile = match &c.number_density_per_m3 {
        None => Some(extinction_profile(ctx, spec, prefix, thickness_m, None)?),
        Some(_) => None,
    };
    let albedo = ctx.opt_num(&c.single_scattering_albedo, &f("single_scattering_albedo"), FRACTION, 1.0)?;
    let (phase, particles) = phase(ctx, c.phase.as_ref(), prefix, pc)?;
    let single_scattering_albedo = match (&particles, &c.single_scattering_albedo) {
        (None, _) => albedo,
        (Some(p), None) => p.ssa,
        (Some(p), Some(v)) => {
            let msg = format!(
                "Mie and spheroid clouds take their albedo from the particles (here {}); remove this key",
                fmt_num(p.ssa)
            );
            return Err(ctx.err(v.span(), &f("single_scattering_albedo"), msg));
        }
    };
    let profile = match profile {
        Some(p) => p,
        None => extinction_profile(ctx, spec, prefix, thickness_m, particles.as_deref())?,
    };
    Ok(Cloud { z_start_m, z_end_m, profile, single_scattering_albedo, phase })
}

/// The profile shape from its relative weights, scaled so that its mean
/// extinction, its total optical depth, or the mean number density of its
/// particles times their extinction cross section matches the amplitude
/// given.
pub(super) fn extinction_profile(
    ctx: &Ctx,
    spec: &S<CloudSpec>,
    prefix: &str,
    thickness_m: f64,
    particles: Option<&ParticleOptics>,
) -> Result<ExtinctionProfile> {
    let c = spec.get_ref();
    let f = |k: &str| format!("{prefix}.{k}");
    let (amplitude, key, tau_per_value) = match &c.number_density_per_m3 {
        Some(n) => {
            let Some(p) = particles else {
                return Err(ctx.err(
                    n.span(),
                    &f("number_density_per_m3"),
                    "`number_density_per_m3` applies to Mie and spheroid clouds only (phase kind \"mie\" or \"spheroid\")",
                ));
            };
            let others = [("extinction_per_m", span_of(&c.extinction_per_m)), ("optical_depth", span_of(&c.optical_depth))];
            if let Some((k, s)) = others.iter().find_map(|(k, s)| s.clone().map(|s| (*k, s))) {
                let (key, span) = if s.start >= n.span().start { (k, s) } else { ("number_density_per_m3", n.span()) };
                return Err(ctx.err(
                    span,
                    &f(key),
                    format!("give only one of `{k}` or `number_density_per_m3`, not both"),
                ));
            }
            (n, "number_density_per_m3", p.c_ext_m2 * thickness_m)
        }
        None => {
            let by_mean = ctx.exactly_one(
                spec.span(),
                prefix,
                ("extinction_per_m", span_of(&c.extinction_per_m)),
                ("optical_depth", span_of(&c.optical_depth)),
            )?;
            match (&c.extinction_per_m, &c.optical_depth) {
                (Some(e), _) if by_mean => (e, "extinction_per_m", thickness_m),
                (_, Some(t)) => (t, "optical_depth", 1.0),
                _ => {
                    return Err(ctx.err(
                        spec.span(),
                        prefix,
                        "needs exactly one of `extinction_per_m` or `optical_depth`",
                    ))
                }
            }
        }
    };
    let value = ctx.num(amplitude, &f(key), NON_NEGATIVE)?;
    let tau = value * tau_per_value;
    if tau.is_nan() || tau > MAX_OPTICAL_DEPTH {
        // The bound on the value itself, for this cloud's thickness (and particles).
        let most = MAX_OPTICAL_DEPTH / tau_per_value;
        let unit = super::super::rules::symbol_of(&f(key)).map_or(String::new(), |u| format!(" {u}"));
        let msg = format!(
            "must be in [0, {}]{unit} (optical depth at most {} over the cloud's {} m), got {}",
            fmt_num(most),
            fmt_num(MAX_OPTICAL_DEPTH),
            fmt_num(thickness_m),
            fmt_num(value)
        );
        return Err(ctx.err(amplitude.span(), &f(key), msg));
    }
    let shape = profile_shape(ctx, c, prefix)?;
    let unit = shape(1.0, thickness_m);
    let scale = tau / unit.optical_depth(thickness_m);
    let profile = shape(scale, thickness_m);
    if !profile.coeffs_per_m.iter().all(|x| x.is_finite()) {
        return Err(ctx.err(amplitude.span(), &f(key), "is too large"));
    }
    Ok(profile)
}

/// (key, span) pairs for presence checks.
pub(super) fn present<'k>(w: &[(&'k str, &Opt<f64>)]) -> Vec<(&'k str, Option<Span>)> {
    w.iter().map(|(k, v)| (*k, span_of(v))).collect()
}

/// A constructor `(scale, thickness) -> profile` for the cloud's shape with
/// its (validated) relative weights.
pub(super) fn profile_shape(
    ctx: &Ctx,
    c: &CloudSpec,
    prefix: &str,
) -> Result<Box<dyn Fn(f64, f64) -> ExtinctionProfile>> {
    let kind = c.profile.as_ref().map_or(ProfileKind::Uniform, |p| *p.get_ref());
    let start = ("start_weight", &c.start_weight);
    let end = ("end_weight", &c.end_weight);
    let edge = ("edge_weight", &c.edge_weight);
    let center = ("center_weight", &c.center_weight);
    match kind {
        ProfileKind::Uniform => {
            ctx.reject(prefix, "uniform profiles", &present(&[start, end, edge, center]))?;
            Ok(Box::new(|k, _| ExtinctionProfile::uniform(k)))
        }
        ProfileKind::Linear => {
            ctx.reject(prefix, "linear profiles", &present(&[edge, center]))?;
            let (a, b) = weights(ctx, prefix, start, end, (1.0, 0.0))?;
            Ok(Box::new(move |k, l| ExtinctionProfile::linear(k * a, k * b, l)))
        }
        ProfileKind::Parabolic => {
            ctx.reject(prefix, "parabolic profiles", &present(&[start, end]))?;
            let (a, b) = weights(ctx, prefix, edge, center, (0.0, 1.0))?;
            Ok(Box::new(move |k, l| ExtinctionProfile::parabolic(k * a, k * b, l)))
        }
    }
}

/// Two relative weights, each >= 0 and not both zero, scaled to a maximum of 1.
pub(super) fn weights(
    ctx: &Ctx,
    prefix: &str,
    (ka, a): (&str, &Opt<f64>),
    (kb, b): (&str, &Opt<f64>),
    (da, db): (f64, f64),
) -> Result<(f64, f64)> {
    let wa = ctx.opt_num(a, &format!("{prefix}.{ka}"), NON_NEGATIVE, da)?;
    let wb = ctx.opt_num(b, &format!("{prefix}.{kb}"), NON_NEGATIVE, db)?;
    let max = wa.max(wb);
    if max > 0.0 {
        // Only the ratio matters; normalizing keeps huge weights from overflowing.
        return Ok((wa / max, wb / max));
    }
    // Defaults are never both zero, so at least one weight was written.
    let (key, span) = match (span_of(a), span_of(b)) {
        (Some(sa), Some(sb)) if sa.start > sb.start => (ka, sa),
        (_, Some(sb)) => (kb, sb),
        (Some(sa), None) => (ka, sa),
        (None, None) => (ka, 0..0),
    };
    Err(ctx.err(
        span,
        &format!("{prefix}.{key}"),
        format!("`{ka}` and `{kb}` must not both be zero"),
    ))
}
