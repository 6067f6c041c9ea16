//! One photon history in direct (analog) propagation: free flight against
//! the stratified medium, scattering with the phase matrix and its frame
//! rotations, reflection on surfaces, until the photon is captured,
//! absorbed, escapes, or outlives the time window (paper, section 2.2).

use super::camera::CameraModel;
use super::estimator::{Estimator, HistorySink, Interaction};
use super::geometry::{self, Geometry, SurfaceId};
use super::medium::{FreePath, StratifiedMedium};
use super::result::EnergyBudget;
use super::source::{SourceSet, Uniform};
use super::variance_reduction::{mixture_weight, truncated_optical_depth, ReceiverCone, VrCounts, WeightWindow, MIN_FORCED_OPTICAL_DEPTH};
use crate::optics::phase::sample_azimuth;
use crate::optics::stokes::{self, Stokes};
use glam::DVec3;

/// A photon packet. Its Stokes vector is kept normalized (I = 1); the energy
/// it carries is `weight_j`.
#[derive(Debug, Clone, Copy)]
pub struct Photon {
    pub position: DVec3,
    pub direction: DVec3,
    /// Stokes reference axis `m`, unit and ⊥ `direction`.
    pub reference: DVec3,
    pub stokes: Stokes,
    pub weight_j: f64,
    pub time_s: f64,
    /// Total path length since emission, m.
    pub path_m: f64,
    /// Volume scatterings so far (surface reflections do not count).
    pub scatterings: u32,
    /// Scatterings and surface reflections so far.
    pub interactions: u32,
    /// Set when the last interaction was a volume scattering (not a
    /// reflection): where it happened, the direction the photon arrived
    /// along and the cloud layer (for the double local estimate's weights).
    pub last_scatter: Option<ScatterOrigin>,
    /// Set when the last interaction was a reflection: where, and the
    /// surface normal on the photon's side (for the volume estimate's weights).
    pub last_reflection: Option<ReflectionOrigin>,
}

#[derive(Debug, Clone, Copy)]
pub struct ReflectionOrigin {
    pub position: DVec3,
    pub normal: DVec3,
}

#[derive(Debug, Clone, Copy)]
pub struct ScatterOrigin {
    pub position: DVec3,
    pub arrival_direction: DVec3,
    pub layer: usize,
}

/// Everything a history needs, built once per render.
pub struct World<'a> {
    pub medium: &'a StratifiedMedium,
    pub geometry: &'a Geometry,
    pub camera: &'a CameraModel,
    pub sources: &'a SourceSet,
    pub speed_m_per_s: f64,
    pub max_time_s: f64,
    pub time_bins: crate::scene::TimeBinning,
    pub photon_weight_j: f64,
    /// Variance reduction (semi-analytic mode); `None` is analog transport.
    pub window: Option<WeightWindow>,
}

/// Counters a history adds to.
#[derive(Debug, Clone, Copy, Default)]
pub struct HistoryCounts {
    pub scatterings: u64,
    pub reflections: u64,
    pub vr: VrCounts,
}

/// Lift surfaces apart from reflected photons by this much to avoid
/// re-hitting the same face through round-off.
const SURFACE_OFFSET_M: f64 = 1e-7;

/// A photon waiting on the history's stack, and whether its next flight is
/// the uncollided branch of a forced collision (it flies to the surface).
#[derive(Debug, Clone, Copy)]
pub struct Branch {
    pub photon: Photon,
    pub uncollided: bool,
}

/// Runs one photon history: the launched photon and every branch that
/// forced collisions and splitting make of it, all scored into `sink`.
/// The sink's stratum, when set, stratifies the emitted direction.
pub fn run_history(
    world: &World,
    estimator: &dyn Estimator,
    rng: &mut impl Uniform,
    sink: &mut HistorySink,
    budget: &mut EnergyBudget,
    counts: &mut HistoryCounts,
    stack: &mut Vec<Branch>,
) {
    let e = world.sources.emit(rng, sink.stratum.map(|h| h.stratum));
    let photon = Photon {
        position: e.position,
        direction: e.direction,
        reference: e.reference,
        stokes: e.stokes,
        weight_j: world.photon_weight_j,
        time_s: e.time_s,
        path_m: 0.0,
        scatterings: 0,
        interactions: 0,
        last_scatter: None,
        last_reflection: None,
    };
    budget.launched_j += photon.weight_j;
    stack.clear();
    stack.push(Branch { photon, uncollided: false });
    while let Some(branch) = stack.pop() {
        run_branch(world, estimator, rng, sink, budget, counts, stack, branch);
    }
}

#[allow(clippy::too_many_arguments)]
fn run_branch(
    world: &World,
    estimator: &dyn Estimator,
    rng: &mut impl Uniform,
    sink: &mut HistorySink,
    budget: &mut EnergyBudget,
    counts: &mut HistoryCounts,
    stack: &mut Vec<Branch>,
    branch: Branch,
) {
    let Branch { mut photon, mut uncollided } = branch;
    loop {
        let time_left_m = (world.max_time_s - photon.time_s) * world.speed_m_per_s;
        // Light from here needs at least the straight path to the aperture,
        // so a photon without that much time left can never be detected.
        let to_receiver_m = (photon.position.distance(world.camera.position) - world.camera.aperture_radius_m).max(0.0);
        if time_left_m <= to_receiver_m {
            budget.timed_out_j += photon.weight_j;
            return;
        }
        let hit = world.geometry.intersect(photon.position, photon.direction, time_left_m);
        let flight_limit_m = hit.map_or(time_left_m, |h| h.distance_m);
        let path = if std::mem::take(&mut uncollided) {
            FreePath::Beyond
        } else {
            match (world.window, hit) {
                (Some(ww), Some(h)) if ww.forces(photon.interactions) => {
                    force_collision(world, &mut photon, h.distance_m, rng, counts, stack)
                }
                _ => {
                    let tau = rng.exponential();
                    world.medium.free_path(photon.position, photon.direction, tau, flight_limit_m)
                }
            }
        };
        let flight_m = match path {
            FreePath::Interaction { distance_m, .. } => distance_m,
            FreePath::Beyond => flight_limit_m,
        };
        if estimator.on_flight(world, &photon, flight_m, sink) {
            budget.captured_j += photon.weight_j;
            return;
        }
        advance(&mut photon, flight_m, world.speed_m_per_s);
        match (path, hit) {
            (FreePath::Interaction { layer, .. }, _) => {
                counts.scatterings += 1;
                estimator.on_interaction(world, &photon, Interaction::Scatter { layer }, rng, sink);
                photon.interactions += 1;
                photon.last_scatter = Some(ScatterOrigin { position: photon.position, arrival_direction: photon.direction, layer });
                photon.last_reflection = None;
                let layer = &world.medium.layers[layer];
                match world.window {
                    None => {
                        if rng.uniform() >= layer.single_scattering_albedo {
                            budget.absorbed_medium_j += photon.weight_j;
                            return;
                        }
                        scatter(&mut photon, layer.phase.as_ref(), rng);
                    }
                    Some(ww) => {
                        // Implicit absorption.
                        let kept = photon.weight_j * layer.single_scattering_albedo;
                        budget.absorbed_medium_j += photon.weight_j - kept;
                        photon.weight_j = kept;
                        let factor = biased_scatter(world, &ww, &mut photon, layer.phase.as_ref(), rng, &mut counts.vr);
                        if !reweight(&ww, &mut photon, factor, rng, budget, counts, stack) {
                            return;
                        }
                    }
                }
            }
            (FreePath::Beyond, Some(h)) => {
                counts.reflections += 1;
                let surface = world.geometry.surface(h.surface);
                let normal = if h.normal.dot(photon.direction) > 0.0 { -h.normal } else { h.normal };
                estimator.on_interaction(world, &photon, Interaction::Reflect { surface, normal }, rng, sink);
                photon.interactions += 1;
                photon.last_scatter = None;
                photon.last_reflection = Some(ReflectionOrigin { position: photon.position, normal });
                let absorb_u = if world.window.is_some() { 0.0 } else { rng.uniform() };
                match geometry::reflect(surface, normal, absorb_u, || rng.uniform()) {
                    Some(dir) => {
                        photon.position += normal * SURFACE_OFFSET_M;
                        photon.direction = dir;
                        photon.reference = stokes::any_perpendicular(dir);
                        // Lambertian reflection depolarizes completely.
                        photon.stokes = [1.0, 0.0, 0.0, 0.0];
                        if let Some(ww) = world.window {
                            let kept = photon.weight_j * surface.albedo;
                            absorbed_by(budget, h.surface, photon.weight_j - kept);
                            photon.weight_j = kept;
                            let factor = biased_reflection(world, &ww, &mut photon, normal, rng, &mut counts.vr);
                            if !reweight(&ww, &mut photon, factor, rng, budget, counts, stack) {
                                return;
                            }
                        }
                    }
                    None => {
                        absorbed_by(budget, h.surface, photon.weight_j);
                        return;
                    }
                }
            }
            (FreePath::Beyond, None) => {
                // Reached the end of the time window in flight.
                let z = photon.position.z;
                let dz = photon.direction.z;
                if world.medium.any_cloud_ahead(z, dz) || world.geometry.any_surface_ahead(z, dz) {
                    budget.timed_out_j += photon.weight_j;
                } else {
                    budget.escaped_j += photon.weight_j;
                }
                return;
            }
        }
    }
}

fn absorbed_by(budget: &mut EnergyBudget, surface: SurfaceId, energy_j: f64) {
    match surface {
        SurfaceId::Background => budget.absorbed_background_j += energy_j,
        SurfaceId::Target(_) => budget.absorbed_targets_j += energy_j,
    }
}

/// Forced collision on a flight that would end on a surface `hit_m` ahead:
/// pushes the uncollided branch (weight w·e^−τ) and turns `photon` into the
/// collided one (weight w·(1 − e^−τ)), whose free path is returned. Neither
/// branch meets roulette before its next interaction, so even a faint
/// uncollided branch gets its local estimate at the surface.
fn force_collision(world: &World, photon: &mut Photon, hit_m: f64, rng: &mut impl Uniform, counts: &mut HistoryCounts, stack: &mut Vec<Branch>) -> FreePath {
    let tau_hit = world.medium.optical_depth(photon.position, photon.direction, hit_m);
    if tau_hit < MIN_FORCED_OPTICAL_DEPTH {
        let tau = rng.exponential();
        return world.medium.free_path(photon.position, photon.direction, tau, hit_m);
    }
    let one_minus_t = -(-tau_hit).exp_m1();
    let mut through = Branch { photon: *photon, uncollided: true };
    through.photon.weight_j = photon.weight_j * (1.0 - one_minus_t);
    stack.push(through);
    counts.vr.forced_splits += 1;
    photon.weight_j *= one_minus_t;
    // Round-off can put the truncated path just past the surface; the
    // photon then reaches it, which moves no measurable weight.
    let tau = truncated_optical_depth(rng.uniform(), one_minus_t);
    world.medium.free_path(photon.position, photon.direction, tau, hit_m)
}

/// Applies an importance-sampling weight factor, then the weight window
/// (roulette or splitting into copies pushed on the stack). Returns false
/// when the photon is gone.
fn reweight(
    ww: &WeightWindow,
    photon: &mut Photon,
    factor: f64,
    rng: &mut impl Uniform,
    budget: &mut EnergyBudget,
    counts: &mut HistoryCounts,
    stack: &mut Vec<Branch>,
) -> bool {
    let w = photon.weight_j * factor;
    let kept = ww.roulette(w, rng, &mut counts.vr);
    budget.vr_weight_change_j += kept - photon.weight_j;
    photon.weight_j = kept;
    if kept == 0.0 {
        return false;
    }
    let copies = ww.copies(kept);
    if copies > 1 {
        photon.weight_j = kept / copies as f64;
        counts.vr.window_splits += (copies - 1) as u64;
        for _ in 1..copies {
            stack.push(Branch { photon: *photon, uncollided: false });
        }
    }
    true
}

/// Scatters with the one-sample mixture of the phase function and the
/// receiver cone; returns the weight factor p/((1 − q)·p + q·p_cone).
fn biased_scatter(
    world: &World,
    ww: &WeightWindow,
    photon: &mut Photon,
    phase: &dyn crate::optics::phase::PhaseFunction,
    rng: &mut impl Uniform,
    vr: &mut VrCounts,
) -> f64 {
    let cone = if ww.receiver_bias > 0.0 { ReceiverCone::toward(photon.position, world.camera.position, ww.cone_cos) } else { None };
    let Some(cone) = cone else {
        scatter(photon, phase, rng);
        return 1.0;
    };
    let p = if rng.uniform() < ww.receiver_bias {
        vr.receiver_biased += 1;
        let w = cone.sample(rng.uniform(), rng.uniform());
        scatter_into(photon, phase, w)
    } else {
        scatter(photon, phase, rng)
    };
    mixture_weight(p, cone.pdf(photon.direction), ww.receiver_bias)
}

/// The Lambertian direction already drawn in `photon`, or with probability
/// q one from the receiver cone; returns the mixture weight factor.
fn biased_reflection(world: &World, ww: &WeightWindow, photon: &mut Photon, normal: DVec3, rng: &mut impl Uniform, vr: &mut VrCounts) -> f64 {
    if ww.receiver_bias <= 0.0 {
        return 1.0;
    }
    let Some(cone) = ReceiverCone::toward(photon.position, world.camera.position, ww.cone_cos) else { return 1.0 };
    if rng.uniform() < ww.receiver_bias {
        vr.receiver_biased += 1;
        let w = cone.sample(rng.uniform(), rng.uniform());
        photon.direction = w;
        photon.reference = stokes::any_perpendicular(w);
    }
    let p = (normal.dot(photon.direction)).max(0.0) / std::f64::consts::PI;
    mixture_weight(p, cone.pdf(photon.direction), ww.receiver_bias)
}

#[inline]
fn advance(photon: &mut Photon, distance_m: f64, speed_m_per_s: f64) {
    photon.position += photon.direction * distance_m;
    photon.path_m += distance_m;
    photon.time_s += distance_m / speed_m_per_s;
}

/// Scatters the photon: θ from the F11 marginal, φ from its conditional
/// given the Stokes vector, then S′ = F(θ)·L(φ)·S renormalized to I′ = 1
/// (exact, because (θ, φ) were drawn with density ∝ I′), and the reference
/// frame carried into the new scattering plane. Returns the density of the
/// drawn direction, I′ (sr⁻¹).
pub fn scatter(photon: &mut Photon, phase: &dyn crate::optics::phase::PhaseFunction, rng: &mut impl Uniform) -> f64 {
    let mu = phase.sample_cos_theta(rng.uniform());
    let f = phase.matrix(mu);
    let (cp, sp) = sample_azimuth(&f, photon.stokes, || rng.uniform());
    turn(photon, &f, mu, cp, sp)
}

/// Scatters the photon into the given direction `w`; returns the density
/// the phase matrix gives that direction, I′ (sr⁻¹).
pub fn scatter_into(photon: &mut Photon, phase: &dyn crate::optics::phase::PhaseFunction, w: DVec3) -> f64 {
    let d = photon.direction;
    let n = d.cross(photon.reference);
    let (cp, sp) = stokes::azimuth_cs(w, photon.reference, n);
    let mu = d.dot(w).clamp(-1.0, 1.0);
    turn(photon, &phase.matrix(mu), mu, cp, sp)
}

/// S′ = F·L(φ)·S, the new direction at (θ, φ) and the reference frame in
/// the scattering plane; returns I′.
fn turn(photon: &mut Photon, f: &crate::optics::phase::PhaseMatrix, mu: f64, cp: f64, sp: f64) -> f64 {
    let rotated = stokes::rotate_reference_cs(photon.stokes, cp, sp);
    let scattered = f.apply(rotated);
    photon.stokes = if scattered[0] > 0.0 {
        scattered.map(|x| x / scattered[0])
    } else {
        [1.0, 0.0, 0.0, 0.0]
    };
    let d = photon.direction;
    let n = d.cross(photon.reference);
    let m_plane = photon.reference * cp + n * sp;
    let sin_t = (1.0 - mu * mu).max(0.0).sqrt();
    let new_dir = (d * mu + m_plane * sin_t).normalize();
    // The new reference stays in the scattering plane, ⊥ the new direction.
    let new_ref = m_plane * mu - d * sin_t;
    photon.direction = new_dir;
    photon.reference = stokes::perpendicular_part(new_ref, new_dir);
    photon.scatterings += 1;
    scattered[0]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optics::phase::{build, PhaseFunction};
    use crate::scene::PhaseSpec;

    use crate::engine::source::test_rng::Lcg;

    /// Repeated polarized scattering keeps I = 1, DoP ≤ 1 and an orthonormal
    /// (direction, reference) frame.
    #[test]
    fn scattering_keeps_stokes_normalized_and_frame_orthonormal() {
        let phases: Vec<std::sync::Arc<dyn PhaseFunction>> =
            vec![build(&PhaseSpec::Rayleigh { depolarization: 0.0 }), build(&PhaseSpec::HenyeyGreenstein { g: 0.7 })];
        let mut rng = Lcg(42);
        for phase in &phases {
            let mut p = Photon {
                position: DVec3::ZERO,
                direction: DVec3::Z,
                reference: DVec3::X,
                stokes: [1.0, 0.3, -0.4, 0.5],
                weight_j: 1.0,
                time_s: 0.0,
                path_m: 0.0,
                scatterings: 0,
                interactions: 0,
                last_scatter: None,
                last_reflection: None,
            };
            for _ in 0..10_000 {
                scatter(&mut p, phase.as_ref(), &mut rng);
                assert!((p.stokes[0] - 1.0).abs() < 1e-12);
                assert!(stokes::degree_of_polarization(p.stokes) <= 1.0 + 1e-9, "{:?}", p.stokes);
                assert!((p.direction.length() - 1.0).abs() < 1e-9);
                assert!((p.reference.length() - 1.0).abs() < 1e-9);
                assert!(p.direction.dot(p.reference).abs() < 1e-9);
            }
        }
    }

    /// Unpolarized light singly scattered by ideal Rayleigh dipoles at 90°
    /// comes out fully polarized perpendicular to the scattering plane.
    #[test]
    fn rayleigh_scattering_polarizes_perpendicular_to_the_plane() {
        let phase = build(&PhaseSpec::Rayleigh { depolarization: 0.0 });
        let mut rng = Lcg(7);
        let mut seen = 0;
        while seen < 200 {
            let mut p = Photon {
                position: DVec3::ZERO,
                direction: DVec3::X,
                reference: DVec3::Y,
                stokes: [1.0, 0.0, 0.0, 0.0],
                weight_j: 1.0,
                time_s: 0.0,
                path_m: 0.0,
                scatterings: 0,
                interactions: 0,
                last_scatter: None,
                last_reflection: None,
            };
            scatter(&mut p, phase.as_ref(), &mut rng);
            if p.direction.dot(DVec3::X).abs() < 0.02 {
                seen += 1;
                // Reference lies in the scattering plane, so Q < 0 is ⊥ polarization.
                assert!(p.stokes[1] < -0.998, "{:?}", p.stokes);
            }
        }
    }
}
