//! Solid surfaces: the infinite background plane and the targets standing on
//! it (cylinders and boxes whose axes are parallel to the range axis), with
//! ray intersection and outward normals.

use crate::scene::{Brdf, Primitive, Scene, Surface};
use glam::{DVec2, DVec3};

/// Which surface a ray hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SurfaceId {
    Background,
    Target(usize),
}

#[derive(Debug, Clone, Copy)]
pub struct Hit {
    pub distance_m: f64,
    /// Outward unit normal at the hit point (facing the incoming photon).
    pub normal: DVec3,
    pub surface: SurfaceId,
}

#[derive(Debug, Clone, Copy)]
struct Solid {
    target: usize,
    shape: Shape,
    /// z of the top face (toward the camera); the bottom is the background.
    z_top_m: f64,
}

#[derive(Debug, Clone, Copy)]
enum Shape {
    Cylinder { center: DVec2, radius_m: f64 },
    /// Box in its own frame: centre, unit axes (u along size_x), half sizes.
    Box { center: DVec2, axis_u: DVec2, half_u_m: f64, half_v_m: f64 },
}

#[derive(Debug, Clone)]
pub struct Geometry {
    pub background_z_m: f64,
    pub background: Surface,
    pub target_surfaces: Vec<Surface>,
    solids: Vec<Solid>,
    /// Lowest z of any target top: rays that stay above it miss all targets.
    targets_top_z_m: f64,
}

impl Geometry {
    pub fn new(scene: &Scene) -> Self {
        let z_bg = scene.background.z_m;
        let mut solids = Vec::new();
        for (index, target) in scene.targets.iter().enumerate() {
            for p in &target.primitives {
                let (shape, height) = match *p {
                    Primitive::Cylinder { center_x_m, center_y_m, radius_m, height_m } => {
                        (Shape::Cylinder { center: DVec2::new(center_x_m, center_y_m), radius_m }, height_m)
                    }
                    Primitive::Box { center_x_m, center_y_m, size_x_m, size_y_m, height_m, yaw_rad } => (
                        Shape::Box {
                            center: DVec2::new(center_x_m, center_y_m),
                            axis_u: DVec2::new(yaw_rad.cos(), yaw_rad.sin()),
                            half_u_m: 0.5 * size_x_m,
                            half_v_m: 0.5 * size_y_m,
                        },
                        height_m,
                    ),
                };
                solids.push(Solid { target: index, shape, z_top_m: z_bg - height });
            }
        }
        let targets_top_z_m = solids.iter().map(|s| s.z_top_m).fold(z_bg, f64::min);
        Self {
            background_z_m: z_bg,
            background: scene.background.surface,
            target_surfaces: scene.targets.iter().map(|t| t.surface).collect(),
            solids,
            targets_top_z_m,
        }
    }

    pub fn surface(&self, id: SurfaceId) -> Surface {
        match id {
            SurfaceId::Background => self.background,
            SurfaceId::Target(i) => self.target_surfaces[i],
        }
    }

    /// Whether a photon at height `z` moving with direction cosine `dz` can
    /// still reach any surface.
    pub fn any_surface_ahead(&self, z: f64, dz: f64) -> bool {
        dz > 0.0 || (z > self.targets_top_z_m && !self.solids.is_empty())
    }

    /// First surface hit by the ray `p + s d`, 0 < s ≤ max_distance_m.
    #[inline]
    pub fn intersect(&self, p: DVec3, d: DVec3, max_distance_m: f64) -> Option<Hit> {
        // A segment that stays above every target top (and so above the
        // background) meets nothing: most flights inside a cloud. Inlined,
        // so that this test costs no call.
        if p.z.max(p.z + d.z * max_distance_m) < self.targets_top_z_m {
            return None;
        }
        self.intersect_surfaces(p, d, max_distance_m)
    }

    fn intersect_surfaces(&self, p: DVec3, d: DVec3, max_distance_m: f64) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        let mut limit = max_distance_m;
        if d.z > 0.0 {
            let s = (self.background_z_m - p.z) / d.z;
            if s > 0.0 && s <= limit {
                limit = s;
                best = Some(Hit { distance_m: s, normal: -DVec3::Z, surface: SurfaceId::Background });
            }
        }
        // Rays that never get below the highest target top cannot hit one.
        let z_reach = p.z.max(p.z + d.z * limit);
        if z_reach < self.targets_top_z_m {
            return best;
        }
        for solid in &self.solids {
            if let Some((s, normal)) = solid.intersect(p, d, limit, self.background_z_m) {
                limit = s;
                best = Some(Hit { distance_m: s, normal, surface: SurfaceId::Target(solid.target) });
            }
        }
        best
    }
}

/// Surfaces closer than this are the one the photon just left.
const SELF_HIT_M: f64 = 1e-9;

impl Solid {
    fn intersect(&self, p: DVec3, d: DVec3, limit: f64, z_bottom: f64) -> Option<(f64, DVec3)> {
        match self.shape {
            Shape::Cylinder { center, radius_m } => intersect_cylinder(p, d, limit, center, radius_m, self.z_top_m, z_bottom),
            Shape::Box { center, axis_u, half_u_m, half_v_m } => {
                // Into the box frame: u along axis_u, v = z × u.
                let axis_v = DVec2::new(-axis_u.y, axis_u.x);
                let rel = p.truncate() - center;
                let pl = DVec3::new(rel.dot(axis_u), rel.dot(axis_v), p.z);
                let dl = DVec3::new(d.truncate().dot(axis_u), d.truncate().dot(axis_v), d.z);
                let lo = DVec3::new(-half_u_m, -half_v_m, self.z_top_m);
                let hi = DVec3::new(half_u_m, half_v_m, z_bottom);
                let (s, local_normal) = intersect_aabb(pl, dl, limit, lo, hi)?;
                let world_xy = axis_u * local_normal.x + axis_v * local_normal.y;
                Some((s, DVec3::new(world_xy.x, world_xy.y, local_normal.z)))
            }
        }
    }
}

/// Entry into a vertical cylinder of radius r spanning z ∈ [z_top, z_bottom]
/// through its side or its top face (its bottom rests on the background).
fn intersect_cylinder(p: DVec3, d: DVec3, limit: f64, c: DVec2, r: f64, z_top: f64, z_bottom: f64) -> Option<(f64, DVec3)> {
    let mut best: Option<(f64, DVec3)> = None;
    let consider = |s: f64, n: DVec3, best: &mut Option<(f64, DVec3)>| {
        if s > SELF_HIT_M && s <= limit && best.is_none_or(|(b, _)| s < b) {
            *best = Some((s, n));
        }
    };
    // Top face, approached from above (−z side).
    if d.z > 0.0 && p.z <= z_top {
        let s = (z_top - p.z) / d.z;
        let q = p + d * s;
        if (q.truncate() - c).length_squared() <= r * r {
            consider(s, -DVec3::Z, &mut best);
        }
    }
    // Side: |(p + s d)_xy − c|² = r², entering from outside.
    let o = p.truncate() - c;
    let dxy = d.truncate();
    let a = dxy.length_squared();
    if a > 0.0 {
        let b = o.dot(dxy);
        let cc = o.length_squared() - r * r;
        let disc = b * b - a * cc;
        if disc >= 0.0 && cc >= 0.0 {
            let s = (-b - disc.sqrt()) / a;
            let q = p + d * s;
            if q.z >= z_top && q.z <= z_bottom {
                let n = (q.truncate() - c) / r;
                consider(s, DVec3::new(n.x, n.y, 0.0), &mut best);
            }
        }
    }
    best
}

/// Slab test for an axis-aligned box hit from outside; returns the entry
/// distance and the outward normal of the entry face. Along each axis the
/// ray enters through the face it moves towards last (its near plane is the
/// lower one when it moves up the axis), so one reciprocal per axis gives
/// both planes' distances.
fn intersect_aabb(p: DVec3, d: DVec3, limit: f64, lo: DVec3, hi: DVec3) -> Option<(f64, DVec3)> {
    let (p, d, lo, hi) = (p.to_array(), d.to_array(), lo.to_array(), hi.to_array());
    let mut t_enter = f64::NEG_INFINITY;
    let mut t_exit = limit;
    let mut entry_axis = 0;
    for axis in 0..3 {
        let (o, v) = (p[axis], d[axis]);
        if v.abs() < 1e-300 {
            if o < lo[axis] || o > hi[axis] {
                return None;
            }
            continue;
        }
        let inv = 1.0 / v;
        let (near_plane, far_plane) = if v > 0.0 { (lo[axis], hi[axis]) } else { (hi[axis], lo[axis]) };
        let near = (near_plane - o) * inv;
        if near > t_enter {
            t_enter = near;
            entry_axis = axis;
        }
        t_exit = t_exit.min((far_plane - o) * inv);
    }
    if t_enter > t_exit || t_enter <= SELF_HIT_M {
        return None;
    }
    let mut normal = [0.0; 3];
    normal[entry_axis] = if d[entry_axis] > 0.0 { -1.0 } else { 1.0 };
    Some((t_enter, DVec3::from_array(normal)))
}

/// Reflection off a surface by its BRDF. Returns the outgoing direction,
/// drawn with density BRDF·cos θ_o / albedo (so the photon weight is
/// multiplied by the albedo alone), or `None` for absorption when
/// `absorb_u` ≥ albedo. Lambertian reflection fully depolarizes.
pub fn reflect(surface: Surface, normal: DVec3, absorb_u: f64, uniform: impl FnMut() -> f64) -> Option<DVec3> {
    if absorb_u >= surface.albedo {
        return None;
    }
    match surface.brdf {
        Brdf::Lambertian => Some(cosine_hemisphere(normal, uniform)),
    }
}

/// Direction drawn with density cos θ / π about `normal`: a uniform disk
/// point lifted onto the hemisphere (Malley's method).
pub fn cosine_hemisphere(normal: DVec3, uniform: impl FnMut() -> f64) -> DVec3 {
    let (t1, t2) = orthonormal_basis(normal);
    let (x, y) = crate::optics::sampling::unit_disk(uniform);
    (t1 * x + t2 * y + normal * (1.0 - x * x - y * y).max(0.0).sqrt()).normalize()
}

/// Two unit vectors completing `n` to a right-handed orthonormal basis
/// (Duff et al. 2017).
pub fn orthonormal_basis(n: DVec3) -> (DVec3, DVec3) {
    let sign = 1.0f64.copysign(n.z);
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    (DVec3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x), DVec3::new(b, sign + n.y * n.y * a, -n.y))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cylinder_top_and_side() {
        let c = DVec2::ZERO;
        let (s, n) = intersect_cylinder(DVec3::new(0.2, 0.0, 0.0), DVec3::Z, 100.0, c, 1.0, 8.0, 10.0).unwrap();
        assert!((s - 8.0).abs() < 1e-12 && n == -DVec3::Z);
        let (s, n) = intersect_cylinder(DVec3::new(-5.0, 0.0, 9.0), DVec3::X, 100.0, c, 1.0, 8.0, 10.0).unwrap();
        assert!((s - 4.0).abs() < 1e-12 && (n - -DVec3::X).length() < 1e-12);
        assert!(intersect_cylinder(DVec3::new(-5.0, 0.0, 7.0), DVec3::X, 100.0, c, 1.0, 8.0, 10.0).is_none());
    }

    #[test]
    fn box_faces() {
        let lo = DVec3::new(-1.0, -1.0, 8.0);
        let hi = DVec3::new(1.0, 1.0, 10.0);
        let (s, n) = intersect_aabb(DVec3::new(0.5, 0.5, 0.0), DVec3::Z, 100.0, lo, hi).unwrap();
        assert!((s - 8.0).abs() < 1e-12 && n == -DVec3::Z);
        let (s, n) = intersect_aabb(DVec3::new(3.0, 0.0, 9.0), -DVec3::X, 100.0, lo, hi).unwrap();
        assert!((s - 2.0).abs() < 1e-12 && n == DVec3::X);
    }

    #[test]
    fn basis_is_orthonormal() {
        for n in [DVec3::Z, -DVec3::Z, DVec3::new(0.3, -0.4, 0.866).normalize()] {
            let (a, b) = orthonormal_basis(n);
            assert!(a.dot(b).abs() < 1e-12 && a.dot(n).abs() < 1e-12 && (a.cross(b) - n).length() < 1e-12);
        }
    }
}
