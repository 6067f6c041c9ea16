//! The sensor's precomputed planes (first- and second-order cumulative sums
//! of the cube over time) and the weighted sum over them that gives a
//! frame's gated energies in a few sequential passes.

use super::gate;

/// Pixels accumulated per block (the block's energies stay in L1).
pub(super) const BLOCK_PIXELS: usize = 1024;
/// Most weighted plane streams of one frame (taps × Stokes components).
pub(super) const MAX_STREAMS: usize = gate::MAX_TAPS * 4;

#[derive(Clone, Copy, Default)]
pub(super) struct Stream {
    pub(super) offset: usize,
    pub(super) weight: f64,
}

/// Weighted planes of one frame; fixed capacity, on the stack.
pub(super) struct Streams {
    pub(super) s: [Stream; MAX_STREAMS],
    pub(super) len: usize,
}

/// First- and second-order cumulative sums over time, `[kind][edge−1][stokes][pixel]`.
pub(super) fn build_planes(cube: &[f64], pixels: usize, bins: usize) -> Vec<f64> {
    let plane = 4 * pixels;
    let mut planes = vec![0.0; 2 * bins * plane];
    let (first, second) = planes.split_at_mut(bins * plane);
    let mut f = vec![0.0f64; plane];
    let mut g = vec![0.0f64; plane];
    for k in 0..bins {
        let src = &cube[k * plane..(k + 1) * plane];
        let fd = &mut first[k * plane..(k + 1) * plane];
        let gd = &mut second[k * plane..(k + 1) * plane];
        for p in 0..pixels {
            for s in 0..4 {
                let i = s * pixels + p;
                let before = f[i];
                let after = before + src[p * 4 + s];
                f[i] = after;
                g[i] += 0.5 * (before + after);
                fd[i] = after;
                gd[i] = g[i];
            }
        }
    }
    planes
}

/// The planes of one analyzer, `[kind][edge−1][pixel]`: `Σ_s m_s ·
/// planes[kind][edge−1][s]` with `m` the first row of its Mueller matrix
/// (components below 1e-14 of `m_0` skipped, as `Sensor::streams` does).
/// A frame through that analyzer then reads one plane per tap instead of
/// up to four. Reuses `out`'s allocation.
pub(super) fn combine(planes: &[f64], pixels: usize, bins: usize, m: &[f64; 4], out: &mut Vec<f64>) {
    out.clear();
    out.resize(2 * bins * pixels, 0.0);
    let floor = m[0].abs() * 1e-14;
    for (plane, dst) in out.chunks_exact_mut(pixels).enumerate() {
        for (s, &ms) in m.iter().enumerate() {
            if ms.abs() <= floor || ms == 0.0 {
                continue;
            }
            let src = &planes[(plane * 4 + s) * pixels..][..pixels];
            for (d, &x) in dst.iter_mut().zip(src) {
                *d += ms * x;
            }
        }
    }
}

/// `e[i] = Σ_streams weight · plane[offset + p0 + i]`, four streams per pass.
/// On x86-64 with AVX2 the same code runs with 256-bit vectors (no FMA
/// contraction, so the results are bit-identical to the baseline build).
pub(super) fn accumulate(planes: &[f64], st: &Streams, p0: usize, e: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2 (checked just above).
        unsafe { accumulate_avx2(planes, st, p0, e) };
        return;
    }
    accumulate_generic(planes, st, p0, e)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn accumulate_avx2(planes: &[f64], st: &Streams, p0: usize, e: &mut [f64]) {
    accumulate_generic(planes, st, p0, e)
}

#[inline(always)]
fn accumulate_generic(planes: &[f64], st: &Streams, p0: usize, e: &mut [f64]) {
    let n = e.len();
    let streams = &st.s[..st.len];
    if streams.is_empty() {
        e.fill(0.0);
        return;
    }
    let sl = |s: &Stream| &planes[s.offset + p0..s.offset + p0 + n];
    for (ci, c) in streams.chunks(4).enumerate() {
        let first = ci == 0;
        match c.len() {
            4 => {
                let (a, b, cc, d) = (sl(&c[0]), sl(&c[1]), sl(&c[2]), sl(&c[3]));
                let (wa, wb, wc, wd) = (c[0].weight, c[1].weight, c[2].weight, c[3].weight);
                if first {
                    for ((((o, a), b), cc), d) in e.iter_mut().zip(a).zip(b).zip(cc).zip(d) {
                        *o = wa * a + wb * b + wc * cc + wd * d;
                    }
                } else {
                    for ((((o, a), b), cc), d) in e.iter_mut().zip(a).zip(b).zip(cc).zip(d) {
                        *o += wa * a + wb * b + wc * cc + wd * d;
                    }
                }
            }
            3 => {
                let (a, b, cc) = (sl(&c[0]), sl(&c[1]), sl(&c[2]));
                let (wa, wb, wc) = (c[0].weight, c[1].weight, c[2].weight);
                if first {
                    for (((o, a), b), cc) in e.iter_mut().zip(a).zip(b).zip(cc) {
                        *o = wa * a + wb * b + wc * cc;
                    }
                } else {
                    for (((o, a), b), cc) in e.iter_mut().zip(a).zip(b).zip(cc) {
                        *o += wa * a + wb * b + wc * cc;
                    }
                }
            }
            2 => {
                let (a, b) = (sl(&c[0]), sl(&c[1]));
                let (wa, wb) = (c[0].weight, c[1].weight);
                if first {
                    for ((o, a), b) in e.iter_mut().zip(a).zip(b) {
                        *o = wa * a + wb * b;
                    }
                } else {
                    for ((o, a), b) in e.iter_mut().zip(a).zip(b) {
                        *o += wa * a + wb * b;
                    }
                }
            }
            _ => {
                let a = sl(&c[0]);
                let wa = c[0].weight;
                if first {
                    for (o, a) in e.iter_mut().zip(a) {
                        *o = wa * a;
                    }
                } else {
                    for (o, a) in e.iter_mut().zip(a) {
                        *o += wa * a;
                    }
                }
            }
        }
    }
}

