//! Direct (analog) transport for scenes whose light stays natural: every
//! source emits unpolarized light and no cloud's phase matrix has an F12
//! term (Henyey–Greenstein, two-term HG, Fournier–Forand, isotropic), and
//! Lambertian surfaces depolarize. The Stokes vector is then (1, 0, 0, 0)
//! at every step, so a photon needs no reference frame: a scattering turns
//! the direction alone, with φ uniform, and the detector-frame rotation is
//! the identity.
//!
//! Same physics as `transport::run_history` with `DirectCapture`, in a loop
//! that keeps the photon in a few scalars. Two changes of order, neither of
//! which changes a distribution: the free path is drawn against the medium
//! before the surfaces are tested, so a flight that ends in the fog never
//! tests the targets beyond it (τ is memoryless: the photon meets the
//! surface when the surface is nearer than the interaction point); and the
//! free path comes from the generator's exponential sampler.

use super::estimator::{Detection, HistorySink};
use super::geometry::{self, SurfaceId};
use super::medium::FreePath;
use super::result::{order_class, EnergyBudget};
use super::source::Uniform;
use super::transport::{HistoryCounts, World};
use glam::DVec3;

/// Lift off a surface after a reflection (as `transport` does).
const SURFACE_OFFSET_M: f64 = 1e-7;

/// Whether light in this world stays natural, so that direct mode may run
/// [`run_history`] instead of the polarized loop.
pub fn applies(world: &World) -> bool {
    world.window.is_none()
        && world.sources.all_unpolarized()
        && world.medium.layers.iter().all(|l| l.phase.keeps_natural_light())
}

/// The direction at angle θ (cos θ = `mu`) from `d` and azimuth φ about it,
/// in any frame around `d`: natural light has no preferred azimuth.
#[inline]
fn turn(d: DVec3, mu: f64, cos_phi: f64, sin_phi: f64) -> DVec3 {
    let (e1, e2) = geometry::orthonormal_basis(d);
    let sin_t = (1.0 - mu * mu).max(0.0).sqrt();
    let w = d * mu + (e1 * cos_phi + e2 * sin_phi) * sin_t;
    // One Newton step towards |w| = 1 keeps round-off from accumulating
    // over a history without a square root and a division.
    w * (1.5 - 0.5 * w.length_squared())
}

/// One photon history in direct mode for natural light, scored into `sink`.
pub fn run_history(world: &World, rng: &mut impl Uniform, sink: &mut HistorySink, budget: &mut EnergyBudget, counts: &mut HistoryCounts) {
    let (_, e) = world.sources.emit_ray(rng, None);
    let camera = world.camera;
    let weight_j = world.photon_weight_j;
    let speed = world.speed_m_per_s;
    let per_speed = 1.0 / speed;
    let aperture_r = camera.aperture_radius_m;
    let (mut position, mut direction, mut time_s) = (e.position, e.direction, e.time_s);
    let mut scatterings = 0u32;
    budget.launched_j += weight_j;
    loop {
        let time_left_m = (world.max_time_s - time_s) * speed;
        // Light from here needs at least the straight path to the aperture
        // rim; compared in squares (time_left + r ≤ distance).
        let reach_m = time_left_m + aperture_r;
        if time_left_m <= 0.0 || reach_m * reach_m <= position.distance_squared(camera.position) {
            budget.timed_out_j += weight_j;
            return;
        }
        let path = world.medium.free_path(position, direction, rng.exponential(), time_left_m);
        let interaction_m = match path {
            FreePath::Interaction { distance_m, .. } => distance_m,
            FreePath::Beyond => time_left_m,
        };
        let hit = world.geometry.intersect(position, direction, interaction_m);
        let flight_m = hit.map_or(interaction_m, |h| h.distance_m);
        if let Some((s, q)) = camera.aperture_crossing(position, direction, flight_m) {
            let arrival_s = time_s + s * per_speed;
            if let (Some(bin), Some(image)) = (world.time_bins.bin_of(arrival_s), camera.image(q, direction)) {
                sink.push(Detection {
                    bin: bin as u32,
                    pixel: (image.row * camera.pixels + image.col) as u32,
                    order: order_class(scatterings) as u8,
                    stokes_j: [weight_j, 0.0, 0.0, 0.0],
                });
            }
            budget.captured_j += weight_j;
            return;
        }
        position += direction * flight_m;
        time_s += flight_m * per_speed;
        match (hit, path) {
            (Some(h), _) => {
                counts.reflections += 1;
                let surface = world.geometry.surface(h.surface);
                let normal = if h.normal.dot(direction) > 0.0 { -h.normal } else { h.normal };
                match geometry::reflect(surface, normal, rng.uniform(), || rng.uniform()) {
                    Some(dir) => {
                        position += normal * SURFACE_OFFSET_M;
                        direction = dir;
                    }
                    None => {
                        match h.surface {
                            SurfaceId::Background => budget.absorbed_background_j += weight_j,
                            SurfaceId::Target(_) => budget.absorbed_targets_j += weight_j,
                        }
                        return;
                    }
                }
            }
            (None, FreePath::Interaction { layer, .. }) => {
                counts.scatterings += 1;
                let layer = &world.medium.layers[layer];
                // With ϖ = 1 no draw is needed to keep the photon.
                if layer.single_scattering_albedo < 1.0 && rng.uniform() >= layer.single_scattering_albedo {
                    budget.absorbed_medium_j += weight_j;
                    return;
                }
                let mu = layer.sample_cos_theta(rng.uniform());
                let (cos_phi, sin_phi) = rng.azimuth();
                direction = turn(direction, mu, cos_phi, sin_phi);
                scatterings += 1;
            }
            (None, FreePath::Beyond) => {
                // Reached the end of the time window in flight.
                let (z, dz) = (position.z, direction.z);
                if world.medium.any_cloud_ahead(z, dz) || world.geometry.any_surface_ahead(z, dz) {
                    budget.timed_out_j += weight_j;
                } else {
                    budget.escaped_j += weight_j;
                }
                return;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::source::test_rng::Lcg;
    use crate::optics::sampling::unit_circle;

    /// The turned direction is a unit vector at angle θ from the old one,
    /// and φ is uniform: its part perpendicular to the old direction has
    /// mean 0 and variance sin²θ/2 along any perpendicular axis.
    #[test]
    fn turn_keeps_the_angle_and_draws_the_azimuth_uniformly() {
        let mut rng = Lcg(3);
        let n = 40_000;
        for d in [DVec3::new(0.3, -0.5, 0.81).normalize(), DVec3::Z, -DVec3::Z, DVec3::new(1e-9, 0.0, -1.0).normalize()] {
            let (a, b) = geometry::orthonormal_basis(d);
            let mu = 0.6;
            let (mut sum_a, mut sum_b, mut sum_a2) = (0.0, 0.0, 0.0);
            for _ in 0..n {
                let (c, s) = unit_circle(|| rng.uniform());
                let w = turn(d, mu, c, s);
                assert!((w.length() - 1.0).abs() < 1e-12, "{}", w.length());
                assert!((w.dot(d) - mu).abs() < 1e-12, "{} against {mu}", w.dot(d));
                // Axes of the plane ⊥ d that are not the turn's own basis.
                let (pa, pb) = ((a + b).dot(w) / 2f64.sqrt(), (a - b).dot(w) / 2f64.sqrt());
                sum_a += pa;
                sum_b += pb;
                sum_a2 += pa * pa;
            }
            let var = (1.0 - mu * mu) / 2.0;
            let se_mean = (var / n as f64).sqrt();
            assert!((sum_a / n as f64).abs() < 4.0 * se_mean && (sum_b / n as f64).abs() < 4.0 * se_mean, "{d}");
            // Var of p² for p = sinθ·cos φ: sin⁴θ/8.
            let se_var = ((1.0 - mu * mu).powi(2) / 8.0 / n as f64).sqrt();
            assert!((sum_a2 / n as f64 - var).abs() < 4.0 * se_var, "{d}: {} against {var}", sum_a2 / n as f64);
        }
    }
}
