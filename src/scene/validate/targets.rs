//! `[[target]]` tables: cylinders, boxes and the patterned kinds, expanded
//! into primitives.

use super::super::file::{span_of, Ctx, Result, Span, FRACTION};
use super::super::rules::{ANGLE_DEG, COORDINATE_M, LENGTH_M};
use crate::numbers::fmt_num;
use super::super::spec::*;
use super::*;

/// The targets, which must stay in front of the camera at `camera_z_m`.
pub(super) fn targets(ctx: &Ctx, specs: &[S<TargetSpec>], background_m: f64, camera_z_m: f64) -> Result<Vec<Target>> {
    let mut targets = Vec::with_capacity(specs.len());
    let mut primitives = 0usize;
    for (i, spec) in specs.iter().enumerate() {
        let prefix = format!("target[{i}]");
        let target = target(ctx, spec, &prefix, background_m, camera_z_m)?;
        primitives += target.primitives.len();
        if primitives > MAX_PRIMITIVES {
            let (field, span) = count_field(spec, &prefix);
            let msg = format!(
                "the targets expand to {primitives} primitives; at most {MAX_PRIMITIVES} allowed"
            );
            return Err(ctx.err(span, &field, msg));
        }
        targets.push(target);
    }
    Ok(targets)
}

/// The key that sets how many primitives a target expands to.
pub(super) fn count_field(spec: &S<TargetSpec>, prefix: &str) -> (String, Span) {
    let t = spec.get_ref();
    match (&t.rings, &t.count) {
        (Some(r), _) => (format!("{prefix}.rings"), r.span()),
        (_, Some(c)) => (format!("{prefix}.count"), c.span()),
        _ => (prefix.to_string(), spec.span()),
    }
}

/// A key, its span when present, and which target kinds use it.
type KindKey = (&'static str, Option<Span>, [bool; 4]);

/// The keys each target kind uses besides the common ones.
pub(super) fn target_keys(t: &TargetSpec) -> [KindKey; 12] {
    // Columns: cylinder, box, concentric_cylinders, bars.
    [
        ("radius_m", span_of(&t.radius_m), [true, false, false, false]),
        ("height_m", span_of(&t.height_m), [true, true, false, true]),
        ("size_m", span_of(&t.size_m), [false, true, false, false]),
        ("yaw_deg", span_of(&t.yaw_deg), [false, true, false, false]),
        ("rings", span_of(&t.rings), [false, false, true, false]),
        ("radius_step_m", span_of(&t.radius_step_m), [false, false, true, false]),
        ("height_step_m", span_of(&t.height_step_m), [false, false, true, true]),
        ("count", span_of(&t.count), [false, false, false, true]),
        ("width_m", span_of(&t.width_m), [false, false, false, true]),
        ("period_m", span_of(&t.period_m), [false, false, false, true]),
        ("length_m", span_of(&t.length_m), [false, false, false, true]),
        ("orientation_deg", span_of(&t.orientation_deg), [false, false, false, true]),
    ]
}

pub(super) fn target(
    ctx: &Ctx,
    spec: &S<TargetSpec>,
    prefix: &str,
    background_m: f64,
    camera_z_m: f64,
) -> Result<Target> {
    let t = spec.get_ref();
    let kind = *t.kind.get_ref();
    let (column, what) = match kind {
        TargetKind::Cylinder => (0, "cylinder targets"),
        TargetKind::Box => (1, "box targets"),
        TargetKind::ConcentricCylinders => (2, "concentric_cylinders targets"),
        TargetKind::Bars => (3, "bars targets"),
    };
    let foreign: Vec<_> =
        target_keys(t).into_iter().filter(|k| !k.2[column]).map(|k| (k.0, k.1)).collect();
    ctx.reject(prefix, what, &foreign)?;
    let g = TargetGeometry { ctx, spec, prefix, what, background_m, camera_z_m };
    let primitives = match kind {
        TargetKind::Cylinder => vec![g.cylinder()?],
        TargetKind::Box => vec![g.box_()?],
        TargetKind::ConcentricCylinders => g.concentric()?,
        TargetKind::Bars => g.bars()?,
    };
    let surface = Surface {
        albedo: ctx.opt_num(&t.albedo, &format!("{prefix}.albedo"), FRACTION, 0.5)?,
        brdf: brdf(t.brdf.as_ref()),
    };
    let name = t.name.as_ref().map_or_else(|| prefix.to_string(), |n| n.get_ref().clone());
    Ok(Target { name, primitives, surface })
}

/// Builds the primitives of one target.
pub(super) struct TargetGeometry<'a> {
    ctx: &'a Ctx<'a>,
    spec: &'a S<TargetSpec>,
    prefix: &'a str,
    what: &'a str,
    /// z of the background plane the targets stand on.
    background_m: f64,
    /// z of the camera: no target may reach it.
    camera_z_m: f64,
}

impl TargetGeometry<'_> {
    fn t(&self) -> &TargetSpec {
        self.spec.get_ref()
    }

    fn field(&self, key: &str) -> String {
        format!("{}.{key}", self.prefix)
    }

    fn required<'v, T>(&self, v: &'v Opt<T>, key: &str) -> Result<&'v S<T>> {
        v.as_ref().ok_or_else(|| self.ctx.missing(self.spec.span(), self.prefix, key, self.what))
    }

    /// A required length: radius, width, period, step.
    fn positive(&self, v: &Opt<f64>, key: &str) -> Result<f64> {
        self.ctx.num(self.required(v, key)?, &self.field(key), LENGTH_M)
    }

    fn angle(&self, v: &Opt<f64>, key: &str) -> Result<f64> {
        Ok(self.ctx.opt_num(v, &self.field(key), ANGLE_DEG, 0.0)?.to_radians())
    }

    fn center(&self) -> Result<(f64, f64)> {
        let Some(c) = &self.t().center_m else {
            return Ok((0.0, 0.0));
        };
        let [x, y] = self.ctx.vec2(c, &self.field("center_m"), COORDINATE_M)?;
        Ok((x, y))
    }

    /// Heights must stay below the camera (measured from the background).
    fn check_height(&self, h: f64, v: &Opt<f64>, key: &str) -> Result<()> {
        let max_height_m = self.background_m - self.camera_z_m;
        if h > 0.0 && h < max_height_m {
            return Ok(());
        }
        let span = span_of(v).unwrap_or(self.spec.span());
        let msg = if h <= 0.0 {
            format!("gives a primitive of height {} m; heights must be > 0", fmt_num(h))
        } else {
            format!(
                "gives a target {} m tall, rising from the background at {} m (range.background_m) \
                 to z = {} m, up to the camera at z = {} m (camera.position_m); heights must be < {} m",
                fmt_num(h),
                fmt_num(self.background_m),
                fmt_num(self.background_m - h),
                fmt_num(self.camera_z_m),
                fmt_num(max_height_m)
            )
        };
        Err(self.ctx.err(span, &self.field(key), msg))
    }

    fn count(&self, v: &Opt<i64>, key: &str) -> Result<usize> {
        let n = self.required(v, key)?;
        Ok(self.ctx.int(n, &self.field(key), 1, MAX_PRIMITIVES as i64)? as usize)
    }

    fn cylinder(&self) -> Result<Primitive> {
        let t = self.t();
        let (center_x_m, center_y_m) = self.center()?;
        let radius_m = self.positive(&t.radius_m, "radius_m")?;
        let height_m = self.positive(&t.height_m, "height_m")?;
        self.check_height(height_m, &t.height_m, "height_m")?;
        Ok(Primitive::Cylinder { center_x_m, center_y_m, radius_m, height_m })
    }

    fn box_(&self) -> Result<Primitive> {
        let t = self.t();
        let (center_x_m, center_y_m) = self.center()?;
        let size = self.required(&t.size_m, "size_m")?;
        let [size_x_m, size_y_m] = self.ctx.vec2(size, &self.field("size_m"), LENGTH_M)?;
        let height_m = self.positive(&t.height_m, "height_m")?;
        self.check_height(height_m, &t.height_m, "height_m")?;
        let yaw_rad = self.angle(&t.yaw_deg, "yaw_deg")?;
        Ok(Primitive::Box { center_x_m, center_y_m, size_x_m, size_y_m, height_m, yaw_rad })
    }

    /// Ring k = 1..=rings: radius k·step, height (rings − k + 1)·height step.
    fn concentric(&self) -> Result<Vec<Primitive>> {
        let t = self.t();
        let (center_x_m, center_y_m) = self.center()?;
        let rings = self.count(&t.rings, "rings")?;
        let radius_step = self.positive(&t.radius_step_m, "radius_step_m")?;
        let height_step = self.positive(&t.height_step_m, "height_step_m")?;
        self.check_height(rings as f64 * height_step, &t.height_step_m, "height_step_m")?;
        Ok((1..=rings)
            .map(|k| Primitive::Cylinder {
                center_x_m,
                center_y_m,
                radius_m: k as f64 * radius_step,
                height_m: (rings - k + 1) as f64 * height_step,
            })
            .collect())
    }

    /// `count` bars centred on `center_m`, long side along the rotated y,
    /// repeated along the rotated x; bar k is `height_m + k·height_step_m` tall.
    fn bars(&self) -> Result<Vec<Primitive>> {
        let t = self.t();
        let (cx, cy) = self.center()?;
        let count = self.count(&t.count, "count")?;
        let width = self.positive(&t.width_m, "width_m")?;
        let period_v = self.required(&t.period_m, "period_m")?;
        let period = self.ctx.num(period_v, &self.field("period_m"), LENGTH_M)?;
        if period < width {
            let msg = format!("must be at least width_m ({} m), got {}", fmt_num(width), fmt_num(period));
            return Err(self.ctx.err(period_v.span(), &self.field("period_m"), msg));
        }
        let length = self.positive(&t.length_m, "length_m")?;
        let height = self.positive(&t.height_m, "height_m")?;
        self.check_height(height, &t.height_m, "height_m")?;
        // A step may be negative (bars that get shorter); its bars are checked below.
        let step = self.ctx.opt_num(&t.height_step_m, &self.field("height_step_m"), COORDINATE_M, 0.0)?;
        let last = height + (count - 1) as f64 * step;
        self.check_height(last, &t.height_step_m, "height_step_m")?;
        let yaw_rad = self.angle(&t.orientation_deg, "orientation_deg")?;
        let (sin, cos) = yaw_rad.sin_cos();
        Ok((0..count)
            .map(|k| {
                let offset = (k as f64 - 0.5 * (count - 1) as f64) * period;
                Primitive::Box {
                    center_x_m: cx + offset * cos,
                    center_y_m: cy + offset * sin,
                    size_x_m: width,
                    size_y_m: length,
                    height_m: height + k as f64 * step,
                    yaw_rad,
                }
            })
            .collect())
    }
}
