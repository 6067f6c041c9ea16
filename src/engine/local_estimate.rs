//! The semi-analytic (expected-value, local) estimate (Poole et al. 1981;
//! paper, section 2.2). At every interaction inside the receiver's view, a
//! sub-photon is sent to a real point of the aperture. It carries:
//!
//! * the probability that the phase function (or the BRDF) sends the photon
//!   into the aperture;
//! * the attenuation exp(−τ) along its path, with targets occluding it;
//! * the Stokes vector given by the phase matrix, with its frame rotations;
//! * its path length, for the time bin.
//!
//! The thin lens then images it from that aperture point, so defocus and
//! engulfed receivers come out right. A photon that reaches the aperture with
//! no interaction at all (a source seen directly) is scored as in direct
//! mode. Photons that cross the aperture after an interaction end there
//! unscored: the estimates at their earlier interactions already count them.
//!
//! With variance reduction on (`[variance_reduction] surface_estimate`), each
//! scattering also gets a double local estimate through a surface point the
//! camera sees (Marchuk et al.'s double local estimate, here with the point
//! drawn from the camera side). Light that flies from a scattering straight
//! to such a point is shared between it and the photon's own reflection
//! estimate by the balance heuristic.
//!
//! `volume_estimate` swaps the roles: each reflection (and, with `"all"`,
//! each scattering) sends its light to a scattering point drawn on a camera
//! ray, and from there into the aperture. Without it, the light a target
//! sends back through the fog and the fog scatters forward into the lens
//! arrives in rare, heavy scores (Lambertian directions seldom point at the
//! lens), and a typical run of the benchmark misses a third of it per pixel.
//! The photon's own next scattering shares those paths, again by the
//! balance heuristic.

use super::aperture::{self, ApertureSample};
use super::estimator::{Estimator, HistorySink, Interaction};
use super::phase_lut::PhaseLut;
use super::ray_distance::RayDistance;
use super::source::Uniform;
use super::transport::{Photon, World};
use crate::optics::stokes;
use crate::scene::{Brdf, Surface, VolumeEstimate};
use glam::DVec3;
use std::f64::consts::PI;

/// How sub-photons are placed on the aperture.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ApertureSampling {
    /// Eq. 1 (uniform point, F·πr² cos α/d²) when the aperture is small as
    /// seen from the interaction and the phase function is flat across it;
    /// the 24 slices of eq. 2 otherwise.
    Auto,
    /// Always the paper's 24 slices (eq. 2 with the look-up table).
    Slices,
    /// Always a uniform point on the aperture: the exact-mapping reference.
    UniformArea,
}

/// Eq. 1 is used below this angular radius of the aperture (rad) ...
pub const SMALL_APERTURE_RAD: f64 = 0.01;
/// ... when F changes by less than this fraction across the aperture.
pub const FLAT_PHASE_TOLERANCE: f64 = 0.02;

pub struct SemiAnalytic {
    luts: Vec<PhaseLut>,
    rim: aperture::Rim,
    pub sampling: ApertureSampling,
    /// Half-width of the detector as a tangent of the angle off axis.
    tangent_half_width: f64,
    /// Lowest cloud base and highest cloud top, m (None without clouds).
    cloud_z_span_m: Option<(f64, f64)>,
}

impl SemiAnalytic {
    pub fn new(world_layers: &[super::medium::Layer], camera: &super::camera::CameraModel, sampling: ApertureSampling) -> Self {
        Self {
            luts: world_layers.iter().map(|l| PhaseLut::new(l.phase.as_ref())).collect(),
            rim: aperture::Rim::new(camera),
            sampling,
            tangent_half_width: 0.5 * camera.pixels as f64 * camera.pixel_pitch_m / camera.image_distance_m,
            cloud_z_span_m: (!world_layers.is_empty()).then(|| {
                let lo = world_layers.iter().map(|l| l.z_start_m).fold(f64::INFINITY, f64::min);
                let hi = world_layers.iter().map(|l| l.z_end_m).fold(f64::NEG_INFINITY, f64::max);
                (lo, hi)
            }),
        }
    }

    /// Whether eq. 1 is accurate enough for an interaction at `a` scattering
    /// a photon moving along `d`.
    fn small_aperture(&self, world: &World, layer: usize, a: DVec3, d: DVec3) -> bool {
        let to = world.camera.position - a;
        let dist = to.length();
        let half_angle = world.camera.aperture_radius_m / dist;
        if half_angle >= SMALL_APERTURE_RAD {
            return false;
        }
        let phase = world.medium.layers[layer].phase.as_ref();
        let theta = d.dot(to / dist).clamp(-1.0, 1.0).acos();
        let f0 = phase.matrix(theta.cos()).f11;
        let lo = phase.matrix((theta - half_angle).max(0.0).cos()).f11;
        let hi = phase.matrix((theta + half_angle).min(PI).cos()).f11;
        f0 > 0.0 && (lo - f0).abs() <= FLAT_PHASE_TOLERANCE * f0 && (hi - f0).abs() <= FLAT_PHASE_TOLERANCE * f0
    }

    /// Aperture points for the local estimate of a scattering of `photon`
    /// in `layer`: `samples` of them, each with its density (eq. 1 or the 24
    /// slices, see `ApertureSampling`). Several uniform points are
    /// stratified over the disk; the slices are built once.
    fn sample_for_scatter(&self, world: &World, photon: &Photon, layer: usize, samples: u32, rng: &mut dyn Uniform, mut each: impl FnMut(&ApertureSample)) {
        let (a, d) = (photon.position, photon.direction);
        let mut rng = DynUniform(rng);
        let use_slices = match self.sampling {
            ApertureSampling::UniformArea => false,
            ApertureSampling::Slices => true,
            ApertureSampling::Auto => !self.small_aperture(world, layer, a, d),
        };
        let slices = if use_slices { aperture::build_slices(world.camera, &self.rim, &self.luts[layer], a, d) } else { None };
        for k in 0..samples {
            let sample = match &slices {
                Some(slices) => aperture::sample_slices(world.camera, &self.luts[layer], slices, a, &mut rng),
                None if samples > 1 => aperture::stratified_area(world.camera, a, k, samples, &mut rng),
                None => aperture::uniform_area(world.camera, a, &mut rng),
            };
            if let Some(sample) = sample {
                each(&sample);
            }
        }
    }

    /// The double local estimate at a scattering at `photon.position`: a
    /// surface point s is drawn by a ray from the lens centre through a
    /// uniform point of the detector's tangent rectangle (area density
    /// p_ω·cos θ_c/r_c²), the scattered light that would reach s unscattered
    /// is weighted by F·e^−τ·cos θ_s/r², and s's reflection estimate sends
    /// it into the aperture. Photons that really fly from a scattering to a
    /// point this sampler can draw (`camera_sees_first`) share their own
    /// reflection estimate with it (`camera_share`), so every path counts once.
    fn surface_estimate(&self, world: &World, photon: &Photon, layer: usize, rng: &mut dyn Uniform, sink: &mut HistorySink) {
        let d = photon.direction;
        let plane_normal = d.cross(photon.reference);
        let l = &world.medium.layers[layer];
        let intensity_j_per_sr = |u: DVec3| {
            let (cp, sp) = stokes::azimuth_cs(u, photon.reference, plane_normal);
            let f = l.phase.matrix(d.dot(u).clamp(-1.0, 1.0));
            photon.weight_j * l.single_scattering_albedo * f.apply(stokes::rotate_reference_cs(photon.stokes, cp, sp))[0]
        };
        let natural_density = |s: DVec3, n: DVec3| self.natural_area_density(world, photon.position, d, layer, s, n);
        self.via_surface(world, photon, intensity_j_per_sr, natural_density, photon.scatterings + 1, rng, sink);
    }

    /// Area density (m⁻²) with which a photon scattered at `a` (arriving
    /// along `d`, in `layer`) itself flies straight to surface point `s` of
    /// normal `n`: F11·cos θ_s/r². It only weighs the two estimates of that
    /// path against each other (the weights must just sum to one), so F11
    /// stands in for the polarized density.
    fn natural_area_density(&self, world: &World, a: DVec3, d: DVec3, layer: usize, s: DVec3, n: DVec3) -> f64 {
        let to_s = s - a;
        let dist2 = to_s.length_squared();
        let u = to_s / dist2.sqrt();
        let f11 = world.medium.layers[layer].phase.matrix(d.dot(u).clamp(-1.0, 1.0)).f11;
        f11 * (-n.dot(u)).max(0.0) / dist2
    }

    /// Area density (m⁻²) with which `via_surface` draws surface point `s`
    /// of normal `n` (camera side): p_ω·cos θ_c/r_c², where a uniform point
    /// of the tangent rectangle (side 2t) gives p_ω = 1/(4t²·cos³ θ_off).
    fn camera_area_density(&self, world: &World, s: DVec3, n: DVec3) -> f64 {
        let cam = world.camera;
        let rel = s - cam.position;
        let r2 = rel.length_squared();
        let omega = rel / r2.sqrt();
        self.direction_density(world, omega) * (-n.dot(omega)).max(0.0) / r2
    }

    /// A ray from the lens centre through a uniform point of the detector's
    /// tangent rectangle (side 2t): the camera-side samplers' direction.
    fn camera_ray(&self, world: &World, rng: &mut dyn Uniform) -> DVec3 {
        let cam = world.camera;
        let t = self.tangent_half_width;
        let (x, y) = (t * (2.0 * rng.uniform() - 1.0), t * (2.0 * rng.uniform() - 1.0));
        (cam.forward + cam.right * x + cam.up * y).normalize()
    }

    /// Solid-angle density of `camera_ray` at unit `omega`:
    /// p_ω = 1/(4t²·cos³ θ_off).
    fn direction_density(&self, world: &World, omega: DVec3) -> f64 {
        let depth = omega.dot(world.camera.forward);
        let t = self.tangent_half_width;
        1.0 / (depth * depth * depth * 4.0 * t * t)
    }

    /// Whether `rel` (from the lens centre) lies inside the cone of the
    /// detector's tangent rectangle, where the camera-side samplers reach.
    fn in_tangent_rectangle(&self, world: &World, rel: DVec3) -> bool {
        let cam = world.camera;
        let depth = rel.dot(cam.forward);
        let t = self.tangent_half_width;
        depth > 0.0 && rel.dot(cam.right).abs() <= t * depth && rel.dot(cam.up).abs() <= t * depth
    }

    /// Reflection estimate from a surface point `at.position` (normal `n`
    /// toward the incoming light) that receives `energy_j`: a uniform
    /// aperture point, the BRDF·cos toward it, and the score. The uncollided
    /// light's estimate (order 0, first interaction) takes its aperture
    /// point from the history's stratum.
    #[allow(clippy::too_many_arguments)]
    fn reflect_into_aperture(&self, world: &World, at: &Photon, surface: Surface, n: DVec3, energy_j: f64, order: u32, rng: &mut dyn Uniform, sink: &mut HistorySink) {
        let mut rng = DynUniform(rng);
        let stratum = if order == 0 && at.interactions == 0 { sink.stratum.take() } else { None };
        let sample = match stratum {
            Some(st) => aperture::area_point(world.camera, at.position, st.aperture_point(&mut rng)),
            None => aperture::uniform_area(world.camera, at.position, &mut rng),
        };
        let Some(sample) = sample else { return };
        let cos_out = n.dot(sample.direction);
        if cos_out <= 0.0 {
            return;
        }
        let brdf_cos = match surface.brdf {
            Brdf::Lambertian => cos_out / PI,
        };
        let energy = energy_j * surface.albedo * brdf_cos * sample.inv_pdf_sr;
        let m = stokes::any_perpendicular(sample.direction);
        self.score(world, at, &sample, [1.0, 0.0, 0.0, 0.0], m, energy, order, sink);
    }

    /// Light leaving `photon.position` with `intensity_j_per_sr(u)` toward
    /// unit `u`, reaching unscattered a surface point s drawn by a ray from
    /// the lens centre through a uniform point of the detector's tangent
    /// rectangle (area density p_ω·cos θ_c/r_c²), and reflected by s into
    /// the aperture: the double local estimate.
    #[allow(clippy::too_many_arguments)]
    fn via_surface(
        &self,
        world: &World,
        photon: &Photon,
        intensity_j_per_sr: impl FnOnce(DVec3) -> f64,
        natural_density: impl FnOnce(DVec3, DVec3) -> f64,
        order: u32,
        rng: &mut dyn Uniform,
        sink: &mut HistorySink,
    ) {
        let cam = world.camera;
        let omega = self.camera_ray(world, rng);
        let reach_m = (world.max_time_s - photon.time_s) * world.speed_m_per_s;
        let Some(hit) = world.geometry.intersect(cam.position, omega, reach_m) else { return };
        let surface = world.geometry.surface(hit.surface);
        if surface.albedo <= 0.0 {
            return; // a black surface sends nothing on
        }
        let s = cam.position + omega * hit.distance_m;
        let n = if hit.normal.dot(omega) > 0.0 { -hit.normal } else { hit.normal };
        let a = photon.position;
        let to_s = s - a;
        let dist = to_s.length();
        let u = to_s / dist;
        let cos_s = -n.dot(u);
        if cos_s <= 0.0 || dist + hit.distance_m - cam.aperture_radius_m > reach_m {
            return;
        }
        if world.geometry.intersect(a, u, dist * (1.0 - 1e-9)).is_some() {
            return; // something hides s from `a`
        }
        let intensity = intensity_j_per_sr(u);
        if intensity <= 0.0 {
            return;
        }
        let tau = world.medium.optical_depth(a, u, dist);
        let p_cam = self.camera_area_density(world, s, n);
        let at_s_j = intensity * (-tau).exp() * cos_s / (dist * dist * p_cam);
        let share = camera_share(p_cam, natural_density(s, n));
        let at_surface = Photon { position: s, time_s: photon.time_s + dist / world.speed_m_per_s, ..*photon };
        self.reflect_into_aperture(world, &at_surface, surface, n, share * at_s_j, order, rng, sink);
    }

    /// The local estimate of a scattering at `photon.position` in `layer`,
    /// its energy scaled by `share` and split over `samples` aperture points.
    #[allow(clippy::too_many_arguments)]
    fn scatter_into_aperture(&self, world: &World, photon: &Photon, layer: usize, share: f64, samples: u32, rng: &mut dyn Uniform, sink: &mut HistorySink) {
        let d = photon.direction;
        let l = &world.medium.layers[layer];
        let n = d.cross(photon.reference);
        let energy_j = share * photon.weight_j * l.single_scattering_albedo / samples as f64;
        self.sample_for_scatter(world, photon, layer, samples, rng, |sample| {
            // Scattering plane rotation, then the phase matrix (in sr⁻¹).
            let w = sample.direction;
            let (cp, sp) = stokes::azimuth_cs(w, photon.reference, n);
            let mu = d.dot(w).clamp(-1.0, 1.0);
            let f = l.phase.matrix(mu);
            let s = f.apply(stokes::rotate_reference_cs(photon.stokes, cp, sp));
            let m_plane = photon.reference * cp + n * sp;
            let sin_t = (1.0 - mu * mu).max(0.0).sqrt();
            let m_new = stokes::perpendicular_part(m_plane * mu - d * sin_t, w);
            self.score(world, photon, sample, s, m_new, energy_j * sample.inv_pdf_sr, photon.scatterings + 1, sink);
        });
    }

    /// Distances [t₀, t₁] along the camera-centre ray `omega` inside the
    /// clouds and before the first surface: where the volume estimate
    /// draws its scattering points.
    fn camera_ray_cloud_span(&self, world: &World, omega: DVec3) -> Option<(f64, f64)> {
        let (z_lo, z_hi) = self.cloud_z_span_m?;
        let cam = world.camera.position;
        let (t0, t1) = if omega.z.abs() < 1e-12 {
            if cam.z < z_lo || cam.z >= z_hi {
                return None;
            }
            (0.0, f64::INFINITY)
        } else {
            let (ta, tb) = ((z_lo - cam.z) / omega.z, (z_hi - cam.z) / omega.z);
            (ta.min(tb).max(0.0), ta.max(tb))
        };
        let surface_m = world.geometry.intersect(cam, omega, VOLUME_REACH_M).map_or(VOLUME_REACH_M, |h| h.distance_m);
        let t1 = t1.min(surface_m);
        (t1 > t0).then_some((t0, t1))
    }

    /// Volume density (m⁻³) with which the volume estimate of a photon at
    /// `x` draws point `y`: p_ω(ω)·p_t(t)/t² for y at distance t on a
    /// camera-centre ray through the detector's tangent rectangle, p_t the
    /// distance density about x (`RayDistance`); 0 where it cannot draw y.
    fn camera_volume_density(&self, world: &World, x: DVec3, y: DVec3) -> f64 {
        let rel = y - world.camera.position;
        if !self.in_tangent_rectangle(world, rel) {
            return 0.0;
        }
        let t = rel.length();
        let omega = rel / t;
        let Some((t0, t1)) = self.camera_ray_cloud_span(world, omega) else { return 0.0 };
        let p_t = RayDistance::new(world.camera.position, omega, x, t0, t1).density(t);
        self.direction_density(world, omega) * p_t / (t * t)
    }

    /// The volume estimate at a reflection at `photon.position` (normal `n`
    /// on the photon's side): a scattering point y is drawn on a ray from
    /// the lens centre (`camera_volume_density`), the reflected light that
    /// reaches y unscattered is weighted by ρ·cos θ_x/π·e^−τ/r²·σ(y), and
    /// y's local estimate sends it into the aperture. It is the double local
    /// estimate with the roles of surface and volume swapped: the light a
    /// target sends back through the fog and that the fog forward-scatters
    /// into the lens, which photons leaving a Lambertian surface in random
    /// directions find only rarely. The photon's own first scattering after
    /// the reflection shares that path by the balance heuristic.
    fn volume_estimate(&self, world: &World, photon: &Photon, surface: Surface, n: DVec3, rng: &mut dyn Uniform, sink: &mut HistorySink) {
        if surface.albedo <= 0.0 {
            return;
        }
        let Some(link) = self.link_to_camera_volume(world, photon, photon.position + n * 1e-7, |u| n.dot(u) > 0.0, rng) else { return };
        let u = link.direction;
        let p_nat = n.dot(u) / PI * link.attenuation;
        // ρ·(cos θ_x/π)·e^−τ/r²·σ(y) per unit volume over the density of y,
        // shared by the balance heuristic with the photon's own flight.
        let weight_j = photon.weight_j * surface.albedo * p_nat / (p_nat + link.p_cam);
        let at_y = Photon {
            position: link.point,
            direction: u,
            reference: stokes::any_perpendicular(u),
            stokes: [1.0, 0.0, 0.0, 0.0],
            weight_j,
            time_s: photon.time_s + link.distance_m / world.speed_m_per_s,
            path_m: photon.path_m + link.distance_m,
            ..*photon
        };
        self.scatter_into_aperture(world, &at_y, link.layer, 1.0, volume_aperture_samples(world), rng, sink);
    }

    /// The volume estimate at a scattering: light scattered at
    /// `photon.position` toward a point y drawn on a camera ray, weighted
    /// by F·e^−τ·σ(y)/r², then y's local estimate. The photon's own next
    /// scattering shares that path by the balance heuristic
    /// (`scattered_volume_density`).
    fn volume_estimate_from_scatter(&self, world: &World, photon: &Photon, layer: usize, rng: &mut dyn Uniform, sink: &mut HistorySink) {
        let Some(link) = self.link_to_camera_volume(world, photon, photon.position, |_| true, rng) else { return };
        let u = link.direction;
        let l = &world.medium.layers[layer];
        let p_nat = l.phase.matrix(photon.direction.dot(u).clamp(-1.0, 1.0)).f11 * link.attenuation;
        let mut at_y = Photon { time_s: photon.time_s + link.distance_m / world.speed_m_per_s, path_m: photon.path_m + link.distance_m, ..*photon };
        let intensity = super::transport::scatter_into(&mut at_y, l.phase.as_ref(), u);
        at_y.position = link.point;
        // I′·e^−τ·σ(y)/r² over p_cam, times the camera share p_cam/(p_cam + p_nat).
        at_y.weight_j = photon.weight_j * l.single_scattering_albedo * intensity * link.attenuation / (link.p_cam + p_nat);
        self.scatter_into_aperture(world, &at_y, link.layer, 1.0, volume_aperture_samples(world), rng, sink);
    }

    /// Draws a scattering point y on a camera ray (uniform tangent point,
    /// then about the photon in distance over the clouds on that ray) and links the
    /// photon at `photon.position` to it: unoccluded from `occlusion_origin`,
    /// `leaves(u)` true for the direction u toward y, and reachable within
    /// the time window. None when the link carries nothing.
    fn link_to_camera_volume(
        &self,
        world: &World,
        photon: &Photon,
        occlusion_origin: DVec3,
        leaves: impl FnOnce(DVec3) -> bool,
        rng: &mut dyn Uniform,
    ) -> Option<VolumeLink> {
        let omega = self.camera_ray(world, rng);
        let (t0, t1) = self.camera_ray_cloud_span(world, omega)?;
        let distances = RayDistance::new(world.camera.position, omega, photon.position, t0, t1);
        let t = distances.sample(rng.uniform(), rng.uniform());
        let point = world.camera.position + omega * t;
        let layer = world.medium.layer_at(point.z)?;
        let sigma = world.medium.sigma_at(point.z);
        let a = photon.position;
        let to_y = point - a;
        let r = to_y.length();
        let reach_m = (world.max_time_s - photon.time_s) * world.speed_m_per_s;
        if sigma <= 0.0 || r <= 0.0 || r + t - world.camera.aperture_radius_m > reach_m {
            return None;
        }
        let u = to_y / r;
        if !leaves(u) || world.geometry.intersect(occlusion_origin, u, r).is_some() {
            return None;
        }
        let (_, attenuation) = flight_attenuation(world, a, point);
        let p_cam = self.direction_density(world, omega) * distances.density(t) / (t * t);
        Some(VolumeLink { point, layer, direction: u, distance_m: r, attenuation, p_cam })
    }

    /// Whether `s` is a point the surface estimate can draw: inside the
    /// detector's tangent rectangle and the first surface on the ray from
    /// the lens centre.
    fn camera_sees_first(&self, world: &World, s: DVec3) -> bool {
        let cam = world.camera;
        let rel = s - cam.position;
        if !self.in_tangent_rectangle(world, rel) {
            return false;
        }
        let dist = rel.length();
        world.geometry.intersect(cam.position, rel / dist, dist * (1.0 - 1e-9)).is_none()
    }

    /// Whether light from `a` can land on the detector: its chief-ray image,
    /// widened by the blur circle, must overlap the detector.
    fn in_view(&self, world: &World, a: DVec3) -> bool {
        let cam = world.camera;
        let rel = a - cam.position;
        let depth = rel.dot(cam.forward);
        if depth <= 0.0 {
            return false;
        }
        let x = cam.image_distance_m * rel.dot(cam.right) / depth;
        let y = cam.image_distance_m * rel.dot(cam.up) / depth;
        let blur = cam.image_distance_m * cam.aperture_radius_m * (cam.inv_focus_distance - 1.0 / depth).abs();
        let half = 0.5 * cam.pixels as f64 * cam.pixel_pitch_m + blur + cam.pixel_pitch_m;
        x.abs() <= half && y.abs() <= half
    }

    /// Scores a sub-photon of Stokes `s` (detector-independent frame `m`)
    /// travelling along `sample.direction` with energy factor `energy_j`.
    // The inputs of one local-estimate term; bundling them would only rename them.
    #[allow(clippy::too_many_arguments)]
    fn score(&self, world: &World, photon: &Photon, sample: &ApertureSample, s: [f64; 4], m: DVec3, energy_j: f64, order: u32, sink: &mut HistorySink) {
        let dir = sample.direction;
        if world.geometry.intersect(photon.position, dir, sample.distance_m).is_some() {
            return; // a target hides the aperture point
        }
        let tau = world.medium.optical_depth(photon.position, dir, sample.distance_m);
        let arrival_s = photon.time_s + sample.distance_m / world.speed_m_per_s;
        let e = energy_j * (-tau).exp();
        super::estimator::score_arrival(world, sample.point, dir, arrival_s, s, m, e, order, sink);
    }
}

impl Estimator for SemiAnalytic {
    fn on_flight(&self, world: &World, photon: &Photon, flight_m: f64, sink: &mut HistorySink) -> bool {
        if photon.interactions == 0 {
            return super::estimator::DirectCapture.on_flight(world, photon, flight_m, sink);
        }
        world.camera.aperture_crossing(photon.position, photon.direction, flight_m).is_some()
    }

    fn on_interaction(&self, world: &World, photon: &Photon, event: Interaction, rng: &mut dyn Uniform, sink: &mut HistorySink) {
        let a = photon.position;
        let surface_estimates = world.window.is_some_and(|w| w.surface_estimate);
        if let (true, Interaction::Scatter { layer }) = (surface_estimates, event) {
            self.surface_estimate(world, photon, layer, rng, sink);
        }
        // The volume estimates start where the photon is, seen or not: the
        // photon's own next scattering, which may be in view, shares them.
        let volume = world.window.map_or(VolumeEstimate::Off, |w| w.volume_estimate);
        match (volume, event) {
            (VolumeEstimate::All, Interaction::Scatter { layer }) => self.volume_estimate_from_scatter(world, photon, layer, rng, sink),
            (VolumeEstimate::Reflections | VolumeEstimate::All, Interaction::Reflect { surface, normal }) => {
                self.volume_estimate(world, photon, surface, normal, rng, sink)
            }
            _ => {}
        }
        if !self.in_view(world, a) {
            return;
        }
        // Light that flies straight here from the last scattering is shared
        // with the surface estimate made there (balance heuristic).
        let mut natural_share = 1.0;
        if let (true, Some(origin), Interaction::Reflect { normal, .. }) = (surface_estimates, photon.last_scatter, event) {
            if self.camera_sees_first(world, a) {
                let p_nat = self.natural_area_density(world, origin.position, origin.arrival_direction, origin.layer, a, normal);
                natural_share = 1.0 - camera_share(self.camera_area_density(world, a, normal), p_nat);
            }
        }
        if let (VolumeEstimate::Reflections | VolumeEstimate::All, Interaction::Scatter { .. }) = (volume, event) {
            let natural = match (photon.last_reflection, photon.last_scatter, volume) {
                (Some(origin), _, _) => Some((origin.position, natural_volume_density(world, origin.position, origin.normal, a))),
                (None, Some(origin), VolumeEstimate::All) => {
                    Some((origin.position, scattered_volume_density(world, origin.position, origin.arrival_direction, origin.layer, a)))
                }
                _ => None,
            };
            if let Some((x, p_nat)) = natural {
                let p_cam = self.camera_volume_density(world, x, a);
                if p_cam > 0.0 {
                    natural_share = 1.0 - camera_share(p_cam, p_nat);
                }
            }
        }
        match event {
            Interaction::Scatter { layer } => self.scatter_into_aperture(world, photon, layer, natural_share, 1, rng, sink),
            Interaction::Reflect { surface, normal } => {
                self.reflect_into_aperture(world, photon, surface, normal, natural_share * photon.weight_j, photon.scatterings, rng, sink);
            }
        }
    }

    fn name(&self) -> &'static str {
        match self.sampling {
            ApertureSampling::Auto => "semi-analytic",
            ApertureSampling::Slices => "semi-analytic (24 slices)",
            ApertureSampling::UniformArea => "semi-analytic (exact mapping)",
        }
    }
}

/// A link from a photon to a scattering point drawn from the camera side.
struct VolumeLink {
    point: DVec3,
    layer: usize,
    /// Unit direction from the photon to `point`, and the distance.
    direction: DVec3,
    distance_m: f64,
    /// σ(y)·e^−τ/r², m⁻³ per unit of angular density.
    attenuation: f64,
    /// Density of `point` under the camera-side sampler, m⁻³.
    p_cam: f64,
}

/// How far the volume estimate looks along a camera ray for the first surface, m.
const VOLUME_REACH_M: f64 = 1e7;

/// Volume density (m⁻³) with which a photon reflected at `x` (Lambertian,
/// normal `n` on its side) has its next interaction at `y`:
/// (cos θ_x/π)·σ(y)·e^−τ(x→y)/r². Forced collisions change the density and
/// the weight together, so their product, which the balance heuristic
/// needs, is the same.
fn natural_volume_density(world: &World, x: DVec3, n: DVec3, y: DVec3) -> f64 {
    let (u, attenuation) = flight_attenuation(world, x, y);
    n.dot(u).max(0.0) / PI * attenuation
}

/// The balance-heuristic density of a photon scattered at `x` (arriving
/// along `d`, in `layer`) having its next interaction at `y`:
/// F11·σ(y)·e^−τ/r². As for the surface estimate, F11 stands in for the
/// polarized density; both sides of the heuristic use this same function.
fn scattered_volume_density(world: &World, x: DVec3, d: DVec3, layer: usize, y: DVec3) -> f64 {
    let (u, attenuation) = flight_attenuation(world, x, y);
    world.medium.layers[layer].phase.matrix(d.dot(u).clamp(-1.0, 1.0)).f11 * attenuation
}

/// The unit direction from `x` to `y` and σ(y)·e^−τ/r², the density per
/// unit volume and per unit angular density of a flight from `x` ending
/// in an interaction at `y`. The camera-side link (`VolumeLink`) uses the
/// same expression, as the balance heuristic needs.
fn flight_attenuation(world: &World, x: DVec3, y: DVec3) -> (DVec3, f64) {
    let to_y = y - x;
    let r = to_y.length();
    let u = to_y / r;
    let tau = world.medium.optical_depth(x, u, r);
    (u, world.medium.sigma_at(y.z) * (-tau).exp() / (r * r))
}

/// Aperture points for each volume-estimate point (1 without variance reduction).
fn volume_aperture_samples(world: &World) -> u32 {
    world.window.map_or(1, |w| w.volume_aperture_samples)
}

/// Balance-heuristic share p_cam/(p_cam + p_nat) of the camera-side
/// sampler for a path that the photon could also have flown itself.
fn camera_share(p_cam: f64, p_nat: f64) -> f64 {
    if p_cam + p_nat > 0.0 {
        p_cam / (p_cam + p_nat)
    } else {
        0.0
    }
}


/// Adapts a `&mut dyn Uniform` to the generic samplers.
struct DynUniform<'a>(&'a mut dyn Uniform);

impl Uniform for DynUniform<'_> {
    fn uniform(&mut self) -> f64 {
        self.0.uniform()
    }
}
