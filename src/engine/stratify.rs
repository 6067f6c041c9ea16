//! Stratified emission for the semi-analytic mode. The N photons of a render
//! share the unit square that a beam's directions are mapped from: photon i
//! draws its point uniformly inside stratum i, one of N strata of equal area.
//! Each stratum is a run of cells along a Hilbert curve, so it is a compact
//! patch, and the photons land evenly over the beam instead of in Poisson
//! clumps: the uncollided light on a target (order 0) then carries almost no
//! sampling noise from where the photons hit.
//!
//! Sampling one point per stratum of equal measure (proportional allocation)
//! is unbiased and never has a larger variance than independent sampling.
//! The per-history variance estimate of a stratified run stays valid as an
//! upper bound: it also counts the spread between strata, which the
//! stratified estimate does not have.

use super::source::{splitmix64, Uniform};

/// Photon `index` of a render of `count` photons.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Stratum {
    pub index: u64,
    pub count: u64,
}

/// Histories whose aperture points are stratified together: consecutive
/// strata, so their uncollided light lands close together on the target.
pub const APERTURE_GROUP: u64 = 16;

/// A history's stratum and the render's key for its random permutations.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HistoryStratum {
    pub stratum: Stratum,
    pub key: u64,
}

impl HistoryStratum {
    /// A unit-disk point for the aperture sample of the history's
    /// uncollided reflection. Out of focus, where on the aperture the
    /// sub-photon lands moves its pixel within the blur circle, so that
    /// choice is stratified too: each group of `APERTURE_GROUP` consecutive
    /// histories (whose emission strata are neighbours) shares one set of
    /// aperture strata, dealt out by a random permutation keyed by the
    /// group. Each history's point is then uniform on the disk and
    /// independent of its emission stratum, and nearby photons spread their
    /// blur evenly instead of at random.
    pub fn aperture_point(&self, rng: &mut impl Uniform) -> (f64, f64) {
        let (u, v) = self.aperture_stratum().point(rng);
        concentric_disk(u, v)
    }

    /// The stratum of the aperture square that this history takes among
    /// those of its group.
    fn aperture_stratum(&self) -> Stratum {
        let Stratum { index, count } = self.stratum;
        let group = index / APERTURE_GROUP;
        let first = group * APERTURE_GROUP;
        let size = APERTURE_GROUP.min(count - first);
        let slot = permute(index - first, size, splitmix64(self.key ^ group.wrapping_mul(0xd1b5_4a32_d192_ed03)));
        Stratum { index: slot, count: size }
    }
}

/// A keyed bijection of [0, count): a 4-round Feistel network on the
/// smallest even number of bits that covers `count`, cycle-walking until
/// the image falls inside (fewer than 4 rounds of the network on average).
pub fn permute(index: u64, count: u64, key: u64) -> u64 {
    debug_assert!(index < count);
    let bits = (64 - (count.max(2) - 1).leading_zeros()).div_ceil(2) * 2;
    let half = bits / 2;
    let mask = (1u64 << half) - 1;
    let mut x = index;
    loop {
        let (mut l, mut r) = (x >> half, x & mask);
        for round in 0..4u64 {
            let f = splitmix64(r ^ key ^ round.wrapping_mul(0x9e37_79b9_7f4a_7c15)) & mask;
            (l, r) = (r, l ^ f);
        }
        x = (l << half) | r;
        if x < count {
            return x;
        }
    }
}

/// At least this many Hilbert cells per stratum, so that strata are made of
/// several cells and keep the curve's compact shape.
const CELLS_PER_STRATUM: u64 = 16;
/// Finest Hilbert order: 4^30 cells, far more than any photon count needs.
const MAX_ORDER: u32 = 30;

impl Stratum {
    /// A point of [0, 1)² uniform within this stratum (three uniforms).
    ///
    /// The stratum is the interval [i/N, (i+1)/N) of the curve parameter. A
    /// uniform parameter in it picks a cell of the order-k curve (each cell
    /// with the probability of its overlap with the interval), and a point
    /// uniform within the cell follows; over the N strata the cells are hit
    /// in proportion to their area, so the point is uniform on the square.
    pub fn point(&self, rng: &mut impl Uniform) -> (f64, f64) {
        debug_assert!(self.index < self.count);
        let order = hilbert_order(self.count);
        let cells = 1u128 << (2 * order);
        let offset = ((rng.uniform() * cells as f64) as u128).min(cells - 1);
        let h = (self.index as u128 * cells + offset) / self.count as u128;
        let (x, y) = hilbert_cell(order, h as u64);
        let side = (1u64 << order) as f64;
        ((x as f64 + rng.uniform()) / side, (y as f64 + rng.uniform()) / side)
    }
}

/// Smallest order k with 4^k ≥ CELLS_PER_STRATUM · count.
fn hilbert_order(count: u64) -> u32 {
    let need = (count.max(1) as u128) * CELLS_PER_STRATUM as u128;
    // Bits of need − 1, halved and rounded up: 4^k ≥ need.
    (128 - (need - 1).leading_zeros()).div_ceil(2).min(MAX_ORDER)
}

/// Cell (x, y) of the order-`order` Hilbert curve at distance `h` along it.
fn hilbert_cell(order: u32, h: u64) -> (u64, u64) {
    let (mut x, mut y) = (0u64, 0u64);
    let mut t = h;
    let mut s = 1u64;
    for _ in 0..order {
        let rx = 1 & (t / 2);
        let ry = 1 & (t ^ rx);
        if ry == 0 {
            if rx == 1 {
                x = s - 1 - x;
                y = s - 1 - y;
            }
            std::mem::swap(&mut x, &mut y);
        }
        x += s * rx;
        y += s * ry;
        t /= 4;
        s *= 2;
    }
    (x, y)
}

/// Shirley and Chiu's concentric map of the unit square onto the unit disk:
/// area-preserving, and squares go to compact patches of the disk, so
/// stratified square points stay stratified on the disk.
pub fn concentric_disk(u: f64, v: f64) -> (f64, f64) {
    use std::f64::consts::FRAC_PI_4;
    let a = 2.0 * u - 1.0;
    let b = 2.0 * v - 1.0;
    if a == 0.0 && b == 0.0 {
        return (0.0, 0.0);
    }
    let (r, phi) = if a.abs() > b.abs() { (a, FRAC_PI_4 * (b / a)) } else { (b, 2.0 * FRAC_PI_4 - FRAC_PI_4 * (a / b)) };
    let (s, c) = phi.sin_cos();
    (r * c, r * s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::source::test_rng::Lcg;

    /// χ² of counts against equal expected counts.
    fn chi2(counts: &[u32]) -> f64 {
        let e = counts.iter().sum::<u32>() as f64 / counts.len() as f64;
        counts.iter().map(|&k| (k as f64 - e).powi(2) / e).sum()
    }

    #[test]
    fn permutation_is_a_bijection() {
        for count in [1u64, 2, 3, 7, 16, 1000, 4097] {
            let mut seen = vec![false; count as usize];
            for i in 0..count {
                let j = permute(i, count, 0x1234_5678);
                assert!(j < count && !seen[j as usize], "count {count}: {i} → {j}");
                seen[j as usize] = true;
            }
        }
        assert!((0..1000).any(|i| permute(i, 1000, 1) != permute(i, 1000, 2)), "keys must matter");
    }

    /// Aperture points are uniform on the disk over all histories (rings and
    /// sectors, as for the concentric map), and each group of 16 puts one
    /// point in each of its 16 strata: no two in the same quarter-ring cell.
    #[test]
    fn aperture_points_are_uniform_and_spread_within_groups() {
        let mut rng = Lcg(21);
        let count = 40_003;
        let (mut rings, mut sectors) = ([0u32; 8], [0u32; 16]);
        for index in 0..count {
            let (x, y) = HistoryStratum { stratum: Stratum { index, count }, key: 99 }.aperture_point(&mut rng);
            let r2 = x * x + y * y;
            assert!(r2 <= 1.0 + 1e-12);
            rings[((r2 * 8.0) as usize).min(7)] += 1;
            sectors[(((y.atan2(x) + std::f64::consts::PI) / std::f64::consts::TAU * 16.0) as usize).min(15)] += 1;
        }
        assert!(chi2(&rings) < 24.3, "rings χ² {}", chi2(&rings));
        assert!(chi2(&sectors) < 37.7, "sectors χ² {}", chi2(&sectors));
        // Within a group the 16 points fill the 4 × 4 cells of the square
        // they come from once each.
        let mut cells = [0u32; 16];
        for index in 160..176 {
            let (u, v) = HistoryStratum { stratum: Stratum { index, count }, key: 99 }.aperture_stratum().point(&mut rng);
            cells[(v * 4.0) as usize * 4 + (u * 4.0) as usize] += 1;
        }
        assert!(cells.iter().all(|&c| c == 1), "{cells:?}");
    }

    #[test]
    fn hilbert_curve_visits_every_cell_once_in_unit_steps() {
        for order in 1..=5 {
            let side = 1u64 << order;
            let mut seen = vec![false; (side * side) as usize];
            let mut last = hilbert_cell(order, 0);
            for h in 0..side * side {
                let (x, y) = hilbert_cell(order, h);
                assert!(x < side && y < side);
                assert!(!seen[(y * side + x) as usize], "cell visited twice");
                seen[(y * side + x) as usize] = true;
                if h > 0 {
                    assert_eq!(x.abs_diff(last.0) + y.abs_diff(last.1), 1, "curve jumps at {h}");
                }
                last = (x, y);
            }
        }
    }

    /// Over all strata the points are uniform on the square: χ² over a 16 × 16
    /// grid (255 dof, 99.9 % limit 330), for a count that is not a power of 2.
    #[test]
    fn stratified_points_are_uniform_over_all_strata() {
        let mut rng = Lcg(11);
        let count = 51_203;
        let mut grid = [0u32; 256];
        for index in 0..count {
            let (x, y) = Stratum { index, count }.point(&mut rng);
            assert!((0.0..1.0).contains(&x) && (0.0..1.0).contains(&y));
            grid[(y * 16.0) as usize * 16 + (x * 16.0) as usize] += 1;
        }
        assert!(chi2(&grid) < 330.0, "χ² {}", chi2(&grid));
    }

    /// Stratification is what it is for: with one point per stratum, the
    /// count in each of 64 cells varies far less than Poisson (which would
    /// give a variance equal to the mean, 800).
    #[test]
    fn stratified_counts_are_far_less_noisy_than_poisson() {
        let mut rng = Lcg(5);
        let count = 51_200;
        let mut grid = [0u32; 64];
        for index in 0..count {
            let (x, y) = Stratum { index, count }.point(&mut rng);
            grid[(y * 8.0) as usize * 8 + (x * 8.0) as usize] += 1;
        }
        let e = count as f64 / 64.0;
        let var = grid.iter().map(|&c| (c as f64 - e).powi(2)).sum::<f64>() / 64.0;
        assert!(var < 0.05 * e, "variance {var} against Poisson {e}");
    }

    /// The concentric map is area-preserving: uniform square points give
    /// uniform radii² in 8 rings and angles in 16 sectors.
    #[test]
    fn concentric_map_is_uniform_on_the_disk() {
        let mut rng = Lcg(9);
        let n = 160_000;
        let (mut rings, mut sectors) = ([0u32; 8], [0u32; 16]);
        for _ in 0..n {
            let (x, y) = concentric_disk(rng.uniform(), rng.uniform());
            let r2 = x * x + y * y;
            assert!(r2 <= 1.0 + 1e-12);
            rings[((r2 * 8.0) as usize).min(7)] += 1;
            let s = ((y.atan2(x) + std::f64::consts::PI) / std::f64::consts::TAU * 16.0) as usize;
            sectors[s.min(15)] += 1;
        }
        assert!(chi2(&rings) < 24.3, "rings χ² {}", chi2(&rings));
        assert!(chi2(&sectors) < 37.7, "sectors χ² {}", chi2(&sectors));
    }
}
