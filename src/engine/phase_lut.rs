//! The cumulative look-up table of the paper's section 3, C = ∫ F11 dΩ per
//! radian of azimuth, tabulated against x = 1 − cos θ measured from either
//! pole: from the forward direction (x = 1 − cos θ) or from the backward one
//! (x = 1 + cos θ). With it the probability of scattering into a wedge
//! x ∈ [x1, x2], φ ∈ [φ1, φ2] about a pole is (φ2 − φ1)·(C(x2) − C(x1))
//! (paper, eq. 2), and x can be drawn inside the wedge by inverting C.
//!
//! Working in x rather than θ: since dΩ = dx dφ, a slice bound needs only
//! the cosine of its elevation (no acos), a drawn direction needs only a
//! square root (no sin/cos of θ), and the sampler's density per steradian is
//! the table's slope dC/dx itself (no 1/sin θ).
//!
//! C is piecewise linear in x between grid nodes; every quantity derived from
//! it (probabilities, the sampler's density) uses that same piecewise-linear
//! C, so the sampler's density is known exactly and estimates built on it
//! stay unbiased whatever the grid. The grid, x = (i/N)⁴ out to x = 1 and
//! mirrored beyond, crowds toward both poles where the peaks live, and a
//! point's segment is found in O(1) from x^¼.

use crate::optics::phase::PhaseFunction;
use std::f64::consts::PI;

/// Which pole x is measured from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pole {
    /// x = 1 − cos θ, θ the scattering angle.
    Forward,
    /// x = 1 + cos θ = 1 − cos(π − θ).
    Backward,
}

/// One grid node of a pole's table: x, C(x) from the pole, and the slope
/// dC/dx of the segment that starts there.
#[derive(Debug, Clone, Copy)]
struct Node {
    x: f64,
    c: f64,
    slope: f64,
}

/// C from one pole: the grid nodes, 0 at x = 0 and the total at x = 2.
#[derive(Debug, Clone)]
pub struct PoleTable {
    nodes: Box<[Node; NODES]>,
}

#[derive(Debug, Clone)]
pub struct PhaseLut {
    forward: PoleTable,
    backward: PoleTable,
}

/// Segments on each side of x = 1. θ near the poles goes as x^½, i.e. as
/// (i/N)², so the first node sits at θ ≈ 3·10⁻⁷ rad; 4096 segments in all
/// resolve a 10 µm droplet's 0.5° diffraction lobe with ~80 nodes, and the
/// widest segment (at θ = 90°) spans 2·10⁻³ rad.
const HALF: usize = 2048;
const NODES: usize = 2 * HALF + 1;
const TWO_52: f64 = 4_503_599_627_370_496.0;
/// Sub-steps of Simpson's rule between two nodes.
const SUBSTEPS: usize = 8;

/// The node coordinate x_i, the same for both poles.
fn node_x(i: usize) -> f64 {
    if i <= HALF {
        (i as f64 / HALF as f64).powi(4)
    } else {
        2.0 - ((2 * HALF - i) as f64 / HALF as f64).powi(4)
    }
}

impl PhaseLut {
    pub fn new(phase: &dyn PhaseFunction) -> Self {
        // θ of each node from the forward pole, computed from the nearer
        // pole so that it keeps its precision there: 1 − cos θ = 2 sin²(θ/2).
        let theta: Vec<f64> = (0..NODES)
            .map(|i| {
                if i <= HALF {
                    2.0 * (0.5 * node_x(i)).sqrt().asin()
                } else {
                    let t = ((2 * HALF - i) as f64 / HALF as f64).powi(4);
                    PI - 2.0 * (0.5 * t).sqrt().asin()
                }
            })
            .collect();
        let integrand = |t: f64| phase.matrix(t.cos()).f11 * t.sin();
        // ∫ F sin θ dθ over each segment, then summed from either end.
        let pieces: Vec<f64> = theta
            .windows(2)
            .map(|w| {
                let (a, b) = (w[0], w[1]);
                let h = (b - a) / SUBSTEPS as f64;
                let mut s = integrand(a) + integrand(b);
                for k in 1..SUBSTEPS {
                    s += integrand(a + k as f64 * h) * if k % 2 == 1 { 4.0 } else { 2.0 };
                }
                s * h / 3.0
            })
            .collect();
        let table = |pieces: &mut dyn Iterator<Item = f64>| {
            let mut nodes = Vec::with_capacity(NODES);
            let mut c = 0.0;
            for (i, p) in pieces.enumerate() {
                let (x0, x1) = (node_x(i), node_x(i + 1));
                nodes.push(Node { x: x0, c, slope: p / (x1 - x0) });
                c += p;
            }
            nodes.push(Node { x: 2.0, c, slope: 0.0 });
            PoleTable { nodes: nodes.into_boxed_slice().try_into().expect("NODES nodes") }
        };
        let forward = table(&mut pieces.iter().copied());
        let backward = table(&mut pieces.iter().rev().copied());
        Self { forward, backward }
    }

    /// The table measured from `pole`.
    #[inline]
    pub fn pole(&self, pole: Pole) -> &PoleTable {
        match pole {
            Pole::Forward => &self.forward,
            Pole::Backward => &self.backward,
        }
    }
}

impl PoleTable {
    /// ∫ over the whole sphere of F11, divided by 2π; 1/(2π) when F is normalized.
    pub fn total(&self) -> f64 {
        self.nodes[NODES - 1].c
    }

    /// The segment [x_i, x_i+1) holding x ∈ [0, 2]: x^¼ (or 2 − (2 − x)^¼
    /// beyond x = 1) times HALF gives it up to rounding, a comparison with
    /// the nodes settles it.
    #[inline]
    fn segment(&self, x: f64) -> usize {
        let u = if x <= 1.0 { x.sqrt().sqrt() } else { 2.0 - (2.0 - x).sqrt().sqrt() };
        // ⌊HALF·u⌋ by rounding HALF·u − ½ to an integer with 2⁵² added (it
        // lands in the low mantissa bits): cheaper than a saturating cast,
        // and the nodes correct the guess either way.
        let mut i = ((((u * HALF as f64 - 0.5).max(0.0) + TWO_52).to_bits() & 0xffff) as usize).min(NODES - 2);
        while i > 0 && x < self.nodes[i].x {
            i -= 1;
        }
        while i < NODES - 2 && x >= self.nodes[i + 1].x {
            i += 1;
        }
        i
    }

    /// C(x), piecewise linear; 0 at x = 0.
    #[inline]
    pub fn cdf(&self, x: f64) -> f64 {
        let x = x.clamp(0.0, 2.0);
        let n = &self.nodes[self.segment(x)];
        n.c + (x - n.x) * n.slope
    }

    /// x with C(x) = c, and the slope dC/dx there: the density (per unit x
    /// and per radian of φ, i.e. per steradian) with which a uniform c draws
    /// x, up to the wedge's normalization.
    #[inline]
    pub fn invert(&self, c: f64) -> (f64, f64) {
        let c = c.clamp(0.0, self.total());
        // The last node with C ≤ c: its segment rises past c, so it is not
        // flat (F = 0) unless c is the total.
        let i = self.nodes.partition_point(|n| n.c <= c).saturating_sub(1).min(NODES - 2);
        let n = &self.nodes[i];
        if n.slope <= 0.0 {
            return (n.x, 0.0);
        }
        let x = n.x + (c - n.c) / n.slope;
        (x.clamp(n.x, self.nodes[i + 1].x), n.slope)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optics::phase::build;
    use crate::scene::PhaseSpec;

    #[test]
    fn total_is_one_over_two_pi_and_inverse_round_trips() {
        for spec in [PhaseSpec::HenyeyGreenstein { g: 0.95 }, PhaseSpec::Rayleigh { depolarization: 0.0 }, PhaseSpec::Isotropic] {
            let lut = PhaseLut::new(build(&spec).as_ref());
            for pole in [Pole::Forward, Pole::Backward] {
                let table = lut.pole(pole);
                assert!((table.total() * 2.0 * PI - 1.0).abs() < 1e-7, "{spec:?} {pole:?}: {}", table.total() * 2.0 * PI);
                for &x in &[1e-12, 1e-8, 5e-5, 0.01, 0.3, 1.0, 1.5, 1.99, 2.0 - 1e-9] {
                    let (back, slope) = table.invert(table.cdf(x));
                    assert!((back - x).abs() < 1e-12 * x.max(1e-3), "{spec:?} {pole:?} x={x}: {back}");
                    assert!(slope > 0.0);
                }
            }
        }
    }

    /// The two poles tabulate the same C: C_forward(x) + C_backward(2 − x)
    /// is the total, and the slope follows F11 (per steradian, over 2π).
    #[test]
    fn poles_agree_and_slope_follows_the_phase_function() {
        let phase = build(&PhaseSpec::HenyeyGreenstein { g: 0.9 });
        let lut = PhaseLut::new(phase.as_ref());
        let (forward, backward) = (lut.pole(Pole::Forward), lut.pole(Pole::Backward));
        let total = forward.total();
        for &x in &[1e-9, 1e-6, 1e-3, 0.2, 1.0, 1.7, 2.0 - 1e-6] {
            let sum = forward.cdf(x) + backward.cdf(2.0 - x);
            assert!((sum - total).abs() < 1e-12 * total, "x={x}: {sum} vs {total}");
            let (_, slope) = forward.invert(forward.cdf(x));
            let f11 = phase.matrix(1.0 - x).f11;
            assert!((slope - f11).abs() < 2e-3 * f11, "x={x}: slope {slope} vs F11 {f11}");
        }
    }
}
