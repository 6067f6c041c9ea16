//! The flash-ladar range image, computed once per scene from the cube
//! (it does not depend on the gate or the analyzer, so no frame pays for it).
//!
//! Per pixel, on the time profile of Stokes I (before the analyzer):
//! 1. the pixel is invalid when its total energy is below `min_energy_j`
//!    (default: one detected photon, h·c/λ / QE) or nothing was received;
//! 2. the return bin k*: the global peak (`Peak`), or the first local
//!    maximum at or above `fraction` × the peak (`FirstReturn`: the first bin
//!    reaching the threshold, then uphill while the next bin is larger);
//! 3. the arrival time is the energy centroid of bins k* − 1, k*, k* + 1
//!    (bin centres; arrivals uniform inside a bin), which refines the peak
//!    to a fraction of a bin;
//! 4. range = v·(t − t_pulse)/2 with v = c/n and t_pulse the emission time
//!    of the pulse centroid, in mm, encoded as
//!    `round((range_mm − offset_mm) / scale_mm)`; codes outside 0…65534
//!    (negative ranges, ranges beyond 65.534 m at 1 mm/LSB) are invalid,
//!    `RANGE_INVALID_MM` = 0xFFFF. The sensor's default scale is the
//!    smallest of 1, 2, 5, 10, … mm that holds the whole time window
//!    ([`scale_for_max_range`]), so no return in the cube is lost to the
//!    encoding.
//!
//! The intensity of a valid pixel is the energy of those (up to) three bins, J.

use super::{ConfigError, DetectorConfig, OpticalParams, RANGE_INVALID_MM};
use crate::scene::TimeBinning;

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RangeMethod {
    /// The strongest return.
    Peak,
    /// The first return whose peak reaches `fraction` of the strongest (0 < fraction ≤ 1).
    FirstReturn { fraction: f64 },
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RangeConfig {
    pub method: RangeMethod,
    /// Pixels whose total energy (Stokes I, J) is below this are invalid;
    /// `None`: the energy of one detected photon, h·c/λ / QE.
    pub min_energy_j: Option<f64>,
    /// Millimetres per code (GenICam Scan3dCoordinateScale), > 0.
    pub scale_mm: f64,
    /// Range of code 0, mm (GenICam Scan3dCoordinateOffset).
    pub offset_mm: f64,
}

impl Default for RangeConfig {
    fn default() -> Self {
        RangeConfig { method: RangeMethod::Peak, min_energy_j: None, scale_mm: 1.0, offset_mm: 0.0 }
    }
}

impl RangeConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        if let RangeMethod::FirstReturn { fraction } = self.method {
            if !(fraction > 0.0 && fraction <= 1.0) {
                return Err(ConfigError::Range { field: "fraction", value: fraction });
            }
        }
        if let Some(e) = self.min_energy_j {
            if !(e >= 0.0) {
                return Err(ConfigError::Range { field: "min_energy_j", value: e });
            }
        }
        if !(self.scale_mm > 0.0 && self.scale_mm.is_finite()) {
            return Err(ConfigError::Range { field: "scale_mm", value: self.scale_mm });
        }
        if !self.offset_mm.is_finite() {
            return Err(ConfigError::Range { field: "offset_mm", value: self.offset_mm });
        }
        Ok(())
    }
}

#[derive(Clone, Debug, Default)]
pub struct RangeImage {
    pub mm: Vec<u16>,
    pub m: Vec<f64>,
    pub intensity_j: Vec<f64>,
}

/// Range image from the first-order cumulative planes (Stokes I): bin
/// energies are differences of consecutive cumulative sums (exact zeros stay
/// zero).
pub fn compute(
    planes: &[f64],
    pixels: usize,
    tb: &TimeBinning,
    optics: &OpticalParams,
    detector: &DetectorConfig,
    cfg: &RangeConfig,
) -> RangeImage {
    let bins = tb.bins;
    let threshold = cfg.min_energy_j.unwrap_or_else(|| {
        let qe = detector.quantum_efficiency;
        if qe > 0.0 {
            optics.photon_energy_j() / qe
        } else {
            f64::INFINITY
        }
    });
    let v = crate::scene::C_VACUUM_M_PER_S / optics.refractive_index;
    let mut out = RangeImage {
        mm: vec![RANGE_INVALID_MM; pixels],
        m: vec![f64::NAN; pixels],
        intensity_j: vec![0.0; pixels],
    };
    let mut profile = vec![0.0f64; bins];
    // Stokes I of first-order edge j (1…=bins) is at planes[(j − 1)·4·pixels + p].
    let plane = 4 * pixels;
    for p in 0..pixels {
        let mut before = 0.0;
        for (k, c) in profile.iter_mut().enumerate() {
            let after = planes[k * plane + p];
            *c = after - before;
            before = after;
        }
        let total = before;
        if !(total > 0.0) || total < threshold {
            continue;
        }
        let (peak_bin, peak) = profile
            .iter()
            .enumerate()
            .fold((0, f64::NEG_INFINITY), |(bi, bv), (i, &c)| if c > bv { (i, c) } else { (bi, bv) });
        if !(peak > 0.0) {
            continue;
        }
        let k = match cfg.method {
            RangeMethod::Peak => peak_bin,
            RangeMethod::FirstReturn { fraction } => {
                let thr = fraction * peak;
                let mut k = profile.iter().position(|&c| c >= thr).unwrap_or(peak_bin);
                while k + 1 < bins && profile[k + 1] > profile[k] {
                    k += 1;
                }
                k
            }
        };
        let lo = k.saturating_sub(1);
        let hi = (k + 1).min(bins - 1);
        let (mut sw, mut st) = (0.0, 0.0);
        for (j, &c) in profile.iter().enumerate().take(hi + 1).skip(lo) {
            let c = c.max(0.0);
            sw += c;
            st += c * (j as f64 + 0.5);
        }
        if !(sw > 0.0) {
            continue;
        }
        let t = tb.start_s + st / sw * tb.bin_width_s;
        let range_m = 0.5 * v * (t - optics.pulse_center_s);
        out.intensity_j[p] = sw;
        out.m[p] = range_m;
    }
    encode(&out.m, cfg, &mut out.mm);
    out
}

/// Range codes of `range_m` (NaN: no return) with the scale and offset of
/// `cfg`: O(pixels), so a host can change the encoding at any time.
pub fn encode(range_m: &[f64], cfg: &RangeConfig, codes: &mut [u16]) {
    for (c, &r) in codes.iter_mut().zip(range_m) {
        let code = ((r * 1000.0 - cfg.offset_mm) / cfg.scale_mm).round();
        *c = if r >= 0.0 && (0.0..(RANGE_INVALID_MM as f64)).contains(&code) { code as u16 } else { RANGE_INVALID_MM };
    }
}

/// The smallest scale of the 1-2-5 series, mm per code, whose codes 0…65534
/// hold every range up to `max_range_m` (1 mm up to 65.534 m).
pub fn scale_for_max_range(max_range_m: f64) -> f64 {
    let need = max_range_m * 1000.0 / (RANGE_INVALID_MM as f64 - 1.0);
    let mut decade = 1.0;
    loop {
        for step in [1.0, 2.0, 5.0] {
            if step * decade >= need || decade >= 1e9 {
                return step * decade;
            }
        }
        decade *= 10.0;
    }
}
