//! A cloud's `phase = { kind = ... }` table: the scatterer and its
//! parameters, checked and converted to SI (`docs/phase-functions.md`).
//! Mie and spheroid clouds are computed here (and cached for the engine),
//! since their cross sections and single-scattering albedo feed the cloud.

use super::super::file::{span_of, Ctx, Result, Rule, Span, FRACTION, POSITIVE};
use super::super::rules::{Bound, RADIUS_UM, SHAPE_PARAMETER, WAVELENGTH_NM};
use crate::numbers::fmt_num;
use super::super::spec::*;
use super::*;
use crate::optics::fournier_forand::FournierForand;
use crate::optics::mie::{self, ParticleOptics};
use crate::optics::{tabulated, water_index};
use std::path::Path;
use std::sync::Arc;

const G_RULE: Rule = Rule::new(Bound::Open(-1.0), Bound::Open(1.0));
const OPEN_UNIT: Rule = Rule::new(Bound::Open(0.0), Bound::Open(1.0));
/// scatrs' T-matrix is validated for aspect ratios 1/5 to 5.
const ASPECT_RATIO: Rule = Rule::closed(0.2, 5.0);
/// A geometric standard deviation: 1 is monodisperse; 10 spans 4 decades.
const SIGMA: Rule = Rule::new(Bound::Open(1.0), Bound::Closed(10.0));
const STD_DEV_UM: Rule = Rule::positive_up_to(1e3);

/// What a phase table needs from the rest of the scene.
pub(super) struct PhaseContext<'a> {
    /// (vacuum wavelength in m, its field path) of every source.
    pub wavelengths: Vec<(f64, String)>,
    pub medium_index: f64,
    /// Directory that relative CSV paths start from.
    pub scene_dir: &'a Path,
}

/// The validated phase function, with the particle optics for Mie and
/// spheroid clouds.
pub(super) fn phase(
    ctx: &Ctx,
    spec: Option<&S<PhaseSpecRaw>>,
    prefix: &str,
    pc: &PhaseContext,
) -> Result<(PhaseSpec, Option<Arc<ParticleOptics>>)> {
    let Some(spec) = spec else {
        return Ok((PhaseSpec::Isotropic, None));
    };
    let p = spec.get_ref();
    let prefix = format!("{prefix}.phase");
    let f = |k: &str| format!("{prefix}.{k}");
    let kind = *p.kind.get_ref();
    let (column, what) = match kind {
        PhaseKind::Isotropic => (0, "the isotropic phase function"),
        PhaseKind::HenyeyGreenstein => (1, "the Henyey-Greenstein phase function"),
        PhaseKind::TwoTermHenyeyGreenstein => (2, "the two-term Henyey-Greenstein phase function"),
        PhaseKind::Rayleigh => (3, "the Rayleigh phase function"),
        PhaseKind::FournierForand => (4, "the Fournier-Forand phase function"),
        PhaseKind::PureWater => (5, "the pure-water phase function"),
        PhaseKind::Mie => (6, "Mie spheres"),
        PhaseKind::Spheroid => (7, "spheroids"),
        PhaseKind::Tabulated => (8, "tabulated phase functions"),
    };
    let foreign: Vec<_> = keys(p).into_iter().filter(|k| !k.2[column]).map(|k| (k.0, k.1)).collect();
    ctx.reject(&prefix, what, &foreign)?;
    let need = |v: &Opt<f64>, key: &str, rule: Rule| -> Result<f64> {
        let v =
            v.as_ref().ok_or_else(|| ctx.missing(spec.span(), &prefix, key, &format!("{what} (phase functions)")))?;
        ctx.num(v, &f(key), rule)
    };
    let spec_out = match kind {
        PhaseKind::Isotropic => PhaseSpec::Isotropic,
        PhaseKind::PureWater => PhaseSpec::PureWater,
        PhaseKind::HenyeyGreenstein => {
            let v =
                p.g.as_ref()
                    .ok_or_else(|| ctx.missing(spec.span(), &prefix, "g", "Henyey-Greenstein phase functions"))?;
            PhaseSpec::HenyeyGreenstein { g: ctx.num(v, &f("g"), G_RULE)? }
        }
        PhaseKind::TwoTermHenyeyGreenstein => PhaseSpec::TwoTermHenyeyGreenstein {
            g_forward: need(&p.g_forward, "g_forward", G_RULE)?,
            g_backward: need(&p.g_backward, "g_backward", G_RULE)?,
            forward_weight: need(&p.forward_weight, "forward_weight", FRACTION)?,
        },
        PhaseKind::Rayleigh => {
            let rule = Rule::new(Bound::Closed(0.0), Bound::Open(0.5));
            PhaseSpec::Rayleigh { depolarization: ctx.opt_num(&p.depolarization, &f("depolarization"), rule, 0.0)? }
        }
        PhaseKind::FournierForand => fournier_forand(ctx, spec, &prefix)?,
        PhaseKind::Tabulated => {
            let file = p
                .file
                .as_ref()
                .ok_or_else(|| ctx.missing(spec.span(), &prefix, "file", "tabulated phase functions"))?;
            let name = file.get_ref();
            let path = pc.scene_dir.join(name);
            let table =
                tabulated::load(&path, name).map_err(|e| ctx.err(file.span(), &f("file"), format!("{name}: {e}")))?;
            PhaseSpec::Tabulated(table)
        }
        PhaseKind::Mie | PhaseKind::Spheroid => {
            let particles = particles(ctx, spec, &prefix, pc, kind == PhaseKind::Spheroid)?;
            let optics = mie::particle_optics(&particles).map_err(|e| ctx.err(spec.span(), &prefix, e.to_string()))?;
            return Ok((PhaseSpec::Particles(particles), Some(optics)));
        }
    };
    Ok((spec_out, None))
}

/// A key, its span when present, and the phase kinds it applies to, in the
/// order isotropic, HG, two-term HG, Rayleigh, FF, pure water, Mie,
/// spheroid, tabulated.
type PhaseKey = (&'static str, Option<Span>, [bool; 9]);

fn keys(p: &PhaseSpecRaw) -> Vec<PhaseKey> {
    const HG: [bool; 9] = [false, true, false, false, false, false, false, false, false];
    const TT: [bool; 9] = [false, false, true, false, false, false, false, false, false];
    const RAY: [bool; 9] = [false, false, false, true, false, false, false, false, false];
    const FF: [bool; 9] = [false, false, false, false, true, false, false, false, false];
    const PART: [bool; 9] = [false, false, false, false, false, false, true, true, false];
    const SPH: [bool; 9] = [false, false, false, false, false, false, false, true, false];
    const TAB: [bool; 9] = [false, false, false, false, false, false, false, false, true];
    vec![
        ("g", span_of(&p.g), HG),
        ("depolarization", span_of(&p.depolarization), RAY),
        ("g_forward", span_of(&p.g_forward), TT),
        ("g_backward", span_of(&p.g_backward), TT),
        ("forward_weight", span_of(&p.forward_weight), TT),
        ("particle_index", span_of(&p.particle_index), FF),
        ("junge_slope", span_of(&p.junge_slope), FF),
        ("backscatter_fraction", span_of(&p.backscatter_fraction), FF),
        ("index", span_of(&p.index), PART),
        ("wavelength_nm", span_of(&p.wavelength_nm), PART),
        ("aspect_ratio", span_of(&p.aspect_ratio), SPH),
        ("distribution", span_of(&p.distribution), PART),
        ("radius_um", span_of(&p.radius_um), PART),
        ("mean_radius_um", span_of(&p.mean_radius_um), PART),
        ("std_dev_um", span_of(&p.std_dev_um), PART),
        ("median_radius_um", span_of(&p.median_radius_um), PART),
        ("sigma", span_of(&p.sigma), PART),
        ("modes", span_of(&p.modes), PART),
        ("effective_radius_um", span_of(&p.effective_radius_um), PART),
        ("effective_variance", span_of(&p.effective_variance), PART),
        ("mode_radius_um", span_of(&p.mode_radius_um), PART),
        ("alpha", span_of(&p.alpha), PART),
        ("gamma", span_of(&p.gamma), PART),
        ("file", span_of(&p.file), TAB),
    ]
}

/// (n, μ) given directly, or from a backscatter fraction on Mobley's line.
fn fournier_forand(ctx: &Ctx, spec: &S<PhaseSpecRaw>, prefix: &str) -> Result<PhaseSpec> {
    let p = spec.get_ref();
    let f = |k: &str| format!("{prefix}.{k}");
    if let Some(b) = &p.backscatter_fraction {
        let pair = [("particle_index", span_of(&p.particle_index)), ("junge_slope", span_of(&p.junge_slope))];
        if let Some((key, span)) = pair.iter().find_map(|(k, s)| s.clone().map(|s| (k, s))) {
            return Err(ctx.err(
                span,
                &f(key),
                "give either `backscatter_fraction` or `particle_index` and `junge_slope`, not both",
            ));
        }
        let value = ctx.num(b, &f("backscatter_fraction"), OPEN_UNIT)?;
        let (n, mu) = FournierForand::from_backscatter_fraction(value).ok_or_else(|| {
            let top = FournierForand::new(FournierForand::mobley_index(5.0), 5.0).backscatter_fraction();
            ctx.err(b.span(), &f("backscatter_fraction"), format!("must be in (0, {top:.4}], the range of junge_slope 3..5 on n = 1.01 + 0.1542 (mu - 3), got {}", fmt_num(value)))
        })?;
        return Ok(PhaseSpec::FournierForand { particle_index: n, junge_slope: mu });
    }
    let what = "Fournier-Forand phase functions without backscatter_fraction";
    let n = p.particle_index.as_ref().ok_or_else(|| ctx.missing(spec.span(), prefix, "particle_index", what))?;
    let mu = p.junge_slope.as_ref().ok_or_else(|| ctx.missing(spec.span(), prefix, "junge_slope", what))?;
    let particle_index = ctx.num(n, &f("particle_index"), Rule::new(Bound::Open(1.0), Bound::Closed(1.5)))?;
    let junge_slope = ctx.num(mu, &f("junge_slope"), Rule::new(Bound::Open(3.0), Bound::Closed(5.0)))?;
    Ok(PhaseSpec::FournierForand { particle_index, junge_slope })
}

/// The particle spec of a Mie or spheroid table.
fn particles(
    ctx: &Ctx,
    spec: &S<PhaseSpecRaw>,
    prefix: &str,
    pc: &PhaseContext,
    spheroid: bool,
) -> Result<ParticleSpec> {
    let p = spec.get_ref();
    let f = |k: &str| format!("{prefix}.{k}");
    let wavelength_m = match &p.wavelength_nm {
        Some(w) => ctx.num(w, &f("wavelength_nm"), WAVELENGTH_NM)? * 1e-9,
        None => {
            let first = pc.wavelengths.first().map_or(0.0, |w| w.0);
            if let Some(other) = pc.wavelengths.iter().find(|w| w.0 != first) {
                let msg = format!(
                    "the sources have different wavelengths ({} nm, {} nm at {}); give `wavelength_nm` for the particles",
                    fmt_num(first * 1e9),
                    fmt_num(other.0 * 1e9),
                    other.1
                );
                return Err(ctx.err(spec.span(), prefix, msg));
            }
            first
        }
    };
    let (index, index_source) = match &p.index {
        None => water_index::parse_index("water", wavelength_m),
        Some(text) => water_index::parse_index(text.get_ref(), wavelength_m),
    }
    .map_err(|e| {
        let span = span_of(&p.index).unwrap_or(spec.span());
        ctx.err(span, &f("index"), e)
    })?;
    let shape = if spheroid {
        let a = p.aspect_ratio.as_ref().ok_or_else(|| ctx.missing(spec.span(), prefix, "aspect_ratio", "spheroids"))?;
        ParticleShape::Spheroid { aspect_ratio: ctx.num(a, &f("aspect_ratio"), ASPECT_RATIO)? }
    } else {
        ParticleShape::Sphere
    };
    let distribution = distribution(ctx, spec, prefix)?;
    Ok(ParticleSpec {
        shape,
        distribution,
        wavelength_m,
        medium_index: pc.medium_index,
        index_re: index.re,
        index_im: index.im,
        index_source,
    })
}

fn distribution(ctx: &Ctx, spec: &S<PhaseSpecRaw>, prefix: &str) -> Result<SizeDistribution> {
    let p = spec.get_ref();
    let f = |k: &str| format!("{prefix}.{k}");
    let kind = p.distribution.as_ref().map_or(DistributionKind::Monodisperse, |d| *d.get_ref());
    // Columns: monodisperse, normal, lognormal, bilognormal, gamma, modified gamma.
    let all: [(&str, Option<Span>, usize); 10] = [
        ("radius_um", span_of(&p.radius_um), 0),
        ("mean_radius_um", span_of(&p.mean_radius_um), 1),
        ("std_dev_um", span_of(&p.std_dev_um), 1),
        ("median_radius_um", span_of(&p.median_radius_um), 2),
        ("sigma", span_of(&p.sigma), 2),
        ("modes", span_of(&p.modes), 3),
        ("effective_radius_um", span_of(&p.effective_radius_um), 4),
        ("effective_variance", span_of(&p.effective_variance), 4),
        ("mode_radius_um", span_of(&p.mode_radius_um), 5),
        ("alpha", span_of(&p.alpha), 5),
    ];
    let mut foreign: Vec<(&str, Option<Span>)> = Vec::new();
    let (column, what) = match kind {
        DistributionKind::Monodisperse => (0, "monodisperse distributions"),
        DistributionKind::Normal => (1, "normal distributions"),
        DistributionKind::Lognormal => (2, "lognormal distributions"),
        DistributionKind::Bilognormal => (3, "bilognormal distributions"),
        DistributionKind::Gamma => (4, "gamma distributions"),
        DistributionKind::ModifiedGamma => (5, "modified_gamma distributions"),
    };
    foreign.extend(all.iter().filter(|k| k.2 != column).map(|k| (k.0, k.1.clone())));
    if column != 5 {
        foreign.push(("gamma", span_of(&p.gamma)));
    }
    ctx.reject(prefix, what, &foreign)?;
    let need = |v: &Opt<f64>, key: &str, rule: Rule| -> Result<f64> {
        let v = v.as_ref().ok_or_else(|| ctx.missing(spec.span(), prefix, key, what))?;
        ctx.num(v, &f(key), rule)
    };
    Ok(match kind {
        DistributionKind::Monodisperse => {
            SizeDistribution::Monodisperse { radius_m: need(&p.radius_um, "radius_um", RADIUS_UM)? / 1e6 }
        }
        DistributionKind::Normal => SizeDistribution::Normal {
            mean_radius_m: need(&p.mean_radius_um, "mean_radius_um", RADIUS_UM)? / 1e6,
            std_dev_m: need(&p.std_dev_um, "std_dev_um", STD_DEV_UM)? / 1e6,
        },
        DistributionKind::Lognormal => SizeDistribution::LogNormal {
            median_radius_m: need(&p.median_radius_um, "median_radius_um", RADIUS_UM)? / 1e6,
            sigma: need(&p.sigma, "sigma", SIGMA)?,
        },
        DistributionKind::Gamma => SizeDistribution::Gamma {
            effective_radius_m: need(&p.effective_radius_um, "effective_radius_um", RADIUS_UM)? / 1e6,
            effective_variance: need(
                &p.effective_variance,
                "effective_variance",
                Rule::new(Bound::Open(0.0), Bound::Open(0.5)),
            )?,
        },
        DistributionKind::ModifiedGamma => SizeDistribution::ModifiedGamma {
            mode_radius_m: need(&p.mode_radius_um, "mode_radius_um", RADIUS_UM)? / 1e6,
            alpha: need(&p.alpha, "alpha", SHAPE_PARAMETER)?,
            gamma: need(&p.gamma, "gamma", SHAPE_PARAMETER)?,
        },
        DistributionKind::Bilognormal => {
            let modes = p.modes.as_ref().ok_or_else(|| ctx.missing(spec.span(), prefix, "modes", what))?;
            let list = modes.get_ref();
            if list.len() != 2 {
                return Err(ctx.err(modes.span(), &f("modes"), format!("needs exactly 2 modes, got {}", list.len())));
            }
            let mode = |j: usize| -> Result<LogNormalMode> {
                let m = list[j].get_ref();
                let g = |k: &str| format!("{prefix}.modes[{j}].{k}");
                Ok(LogNormalMode {
                    weight: ctx.num(&m.weight, &g("weight"), POSITIVE)?,
                    median_radius_m: ctx.num(&m.median_radius_um, &g("median_radius_um"), RADIUS_UM)? / 1e6,
                    sigma: ctx.num(&m.sigma, &g("sigma"), SIGMA)?,
                })
            };
            let (mut a, mut b) = (mode(0)?, mode(1)?);
            let total = a.weight + b.weight;
            if !total.is_finite() {
                return Err(ctx.err(modes.span(), &f("modes"), "the mode weights must have a finite sum"));
            }
            a.weight /= total;
            b.weight /= total;
            SizeDistribution::BiLogNormal { modes: [a, b] }
        }
    })
}
