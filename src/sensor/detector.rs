//! The detector chain of the virtual sensor: its parameters
//! ([`DetectorConfig`]), the noise model, and the per-frame model that turns
//! gated energies into counts and pixel codes (see `docs/sensor.md`).

#![allow(clippy::neg_cmp_op_on_partial_ord)] // `!(x > 0.0)` is meant: it is true for NaN.

use super::chain::{self, ChainParams};
use super::noise::RowRng;
use super::{ConfigError, OpticalParams, PixelFormat};

/// Detector model parameters (see `docs/sensor.md`).
#[derive(Clone, Debug, PartialEq)]
pub struct DetectorConfig {
    /// Photoelectrons per incident photon, 0…1.
    pub quantum_efficiency: f64,
    /// Optical density of a neutral-density filter in front of the lens
    /// (transmission 10^−OD): how a bright scene is brought into range
    /// without an unphysical gain below 1.
    pub neutral_density_od: f64,
    /// Electron multiplication gain (intensifier / APD); 1 for a plain sensor.
    pub gain: f64,
    /// Excess noise factor F of the gain stage (≥ 1).
    pub excess_noise_factor: f64,
    /// Dark electrons per second of open gate, before the gain (they are
    /// multiplied like photoelectrons), e⁻/s per pixel.
    pub dark_current_e_per_s: f64,
    /// RMS read noise after the gain, e⁻.
    pub read_noise_e: f64,
    /// Electrons per ADC count at 0 dB of analog gain.
    pub conversion_e_per_count: f64,
    /// Analog gain in front of the converter, dB (SFNC `Gain`): the counts
    /// of a charge are charge / conversion × 10^(dB/20). It acts after the
    /// full well and on the read noise, as a video amplifier does.
    pub analog_gain_db: f64,
    /// Offset added to every pixel before quantization, counts (SFNC
    /// `BlackLevel`); it keeps read noise on a dark pixel from clipping at 0.
    pub black_level_counts: f64,
    /// ADC resolution, 1…16 bits; codes 0…2^bits − 1.
    pub adc_bits: u32,
    /// Charge capacity of a pixel after the gain, e⁻ (may be infinite).
    pub full_well_e: f64,
    /// When false, frames are the noise-free expected values.
    pub noise: bool,
    /// Noise is a deterministic function of (seed, frame id).
    pub seed: u64,
}

impl Default for DetectorConfig {
    /// A generic gated intensified camera (ICCD): QE 0.25, gain 200 with
    /// F = 1.6, 12-bit ADC at 25 e⁻/count, full well 100 000 e⁻, 8 e⁻ read noise.
    fn default() -> Self {
        DetectorConfig {
            quantum_efficiency: 0.25,
            neutral_density_od: 0.0,
            gain: 200.0,
            excess_noise_factor: 1.6,
            dark_current_e_per_s: 1.0e3,
            read_noise_e: 8.0,
            conversion_e_per_count: 25.0,
            analog_gain_db: 0.0,
            black_level_counts: 0.0,
            adc_bits: 12,
            full_well_e: 100_000.0,
            noise: true,
            seed: 0,
        }
    }
}

impl DetectorConfig {
    /// A perfect, noise-free counter: one count per photon, 16 bits, no saturation.
    pub fn ideal() -> Self {
        DetectorConfig {
            quantum_efficiency: 1.0,
            neutral_density_od: 0.0,
            gain: 1.0,
            excess_noise_factor: 1.0,
            dark_current_e_per_s: 0.0,
            read_noise_e: 0.0,
            conversion_e_per_count: 1.0,
            analog_gain_db: 0.0,
            black_level_counts: 0.0,
            adc_bits: 16,
            full_well_e: f64::INFINITY,
            noise: false,
            seed: 0,
        }
    }

    /// Checks every parameter's range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let check = |field: &'static str, value: f64, ok: bool, expected: &'static str| {
            if ok {
                Ok(())
            } else {
                Err(ConfigError::Parameter { field, value, expected })
            }
        };
        let q = self.quantum_efficiency;
        check("quantum_efficiency", q, q.is_finite() && (0.0..=1.0).contains(&q), "0 ≤ QE ≤ 1")?;
        check("gain", self.gain, self.gain.is_finite() && self.gain > 0.0, "finite and > 0")?;
        let f = self.excess_noise_factor;
        check("excess_noise_factor", f, f.is_finite() && f >= 1.0, "finite and ≥ 1")?;
        let d = self.dark_current_e_per_s;
        check("dark_current_e_per_s", d, d.is_finite() && d >= 0.0, "finite and ≥ 0")?;
        let r = self.read_noise_e;
        check("read_noise_e", r, r.is_finite() && r >= 0.0, "finite and ≥ 0")?;
        let c = self.conversion_e_per_count;
        check("conversion_e_per_count", c, c.is_finite() && c > 0.0, "finite and > 0")?;
        check("adc_bits", self.adc_bits as f64, (1..=16).contains(&self.adc_bits), "1 to 16")?;
        let nd = self.neutral_density_od;
        check("neutral_density_od", nd, (0.0..=20.0).contains(&nd), "0 to 20")?;
        let a = self.analog_gain_db;
        check("analog_gain_db", a, (-60.0..=60.0).contains(&a), "-60 dB to 60 dB")?;
        let b = self.black_level_counts;
        check("black_level_counts", b, (0.0..=self.adc_max() as f64).contains(&b), "0 to the largest ADC code")?;
        let w = self.full_well_e;
        check("full_well_e", w, !w.is_nan() && w > 0.0, "> 0 (may be infinite)")?;
        Ok(())
    }

    /// Largest ADC code, 2^bits − 1.
    pub fn adc_max(&self) -> u32 {
        (1u32 << self.adc_bits.clamp(1, 16)) - 1
    }

    /// Photoelectrons per joule at the lens: QE · 10^−OD / (h c / λ).
    pub fn photoelectrons_per_j(&self, optics: &OpticalParams) -> f64 {
        let t = if self.neutral_density_od == 0.0 { 1.0 } else { 10f64.powf(-self.neutral_density_od) };
        self.quantum_efficiency * t / optics.photon_energy_j()
    }

    /// Counts per electron after the gain: 10^(dB/20) / conversion.
    pub fn counts_per_e(&self) -> f64 {
        if self.analog_gain_db == 0.0 {
            1.0 / self.conversion_e_per_count
        } else {
            10f64.powf(self.analog_gain_db / 20.0) / self.conversion_e_per_count
        }
    }

    /// The settings a host can change on the wire, read from this config.
    pub fn controls(&self) -> DetectorControls {
        DetectorControls {
            gain_db: self.analog_gain_db,
            black_level_counts: self.black_level_counts,
            intensifier_gain: self.gain,
            neutral_density_od: self.neutral_density_od,
            adc_bits: self.adc_bits,
            full_well_e: self.full_well_e,
            noise: self.noise,
        }
    }

    /// This config with the host's settings applied (validate it after).
    pub fn with_controls(&self, c: &DetectorControls) -> DetectorConfig {
        DetectorConfig {
            analog_gain_db: c.gain_db,
            black_level_counts: c.black_level_counts,
            gain: c.intensifier_gain,
            neutral_density_od: c.neutral_density_od,
            adc_bits: c.adc_bits,
            full_well_e: c.full_well_e,
            noise: c.noise,
            ..self.clone()
        }
    }
}


/// The detector settings of a camera that a host changes on the wire
/// (features `Gain`, `BlackLevel`, `UndIntensifierGain`, `UndNeutralDensity`, `UndAdcBitDepth`,
/// `UndFullWellCapacity`, `UndNoiseEnable`); the rest of [`DetectorConfig`]
/// is the hardware and stays as the scene was loaded.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DetectorControls {
    pub gain_db: f64,
    pub black_level_counts: f64,
    pub intensifier_gain: f64,
    pub neutral_density_od: f64,
    pub adc_bits: u32,
    pub full_well_e: f64,
    pub noise: bool,
}

/// How detector noise is drawn (the statistics are those of `docs/sensor.md`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum NoiseModel {
    /// Poisson photoelectrons, gamma-distributed gain, Gaussian read noise:
    /// exact at every signal level.
    #[default]
    Exact,
    /// Exact below `min_mean_e` expected primary electrons (photo + dark) in
    /// a pixel; from there on shot and gain noise are one Gaussian with the
    /// model's mean G·μ and variance F·G²·μ (clipped at 0 charge). Faster for
    /// bright pixels; the skewness (2F − 1)/√(F·μ) of the exact model is lost.
    Gaussian { min_mean_e: f64 },
}


/// The detector chain with its per-frame constants.
pub(super) struct DetectorModel {
    /// Photoelectrons per joule: QE / (h c / λ).
    pe_per_j: f64,
    /// Dark electrons in this gate (before gain).
    dark_e: f64,
    gain: f64,
    /// Gamma shape per primary electron, 1/(F − 1); 0 when F = 1 (noiseless gain).
    shape_per_e: f64,
    /// Gamma scale, G·(F − 1).
    gamma_scale: f64,
    full_well_e: f64,
    read_noise_e: f64,
    counts_per_e: f64,
    black_level_counts: f64,
    noise: bool,
    seed: u64,
    adc_max: u32,
    adc_bits: u32,
    /// Mean primary electrons from which the Gaussian approximation applies (∞: never).
    gauss_min_e: f64,
    excess_noise_factor: f64,
}

impl DetectorModel {
    pub(super) fn new(d: &DetectorConfig, optics: &OpticalParams, gate_open_s: f64, noise_model: NoiseModel) -> Self {
        let fm1 = d.excess_noise_factor - 1.0;
        DetectorModel {
            pe_per_j: d.photoelectrons_per_j(optics),
            dark_e: d.dark_current_e_per_s * gate_open_s,
            gain: d.gain,
            shape_per_e: if fm1 > 0.0 { 1.0 / fm1 } else { 0.0 },
            gamma_scale: d.gain * fm1,
            full_well_e: d.full_well_e,
            read_noise_e: d.read_noise_e,
            counts_per_e: d.counts_per_e(),
            black_level_counts: d.black_level_counts,
            noise: d.noise,
            seed: d.seed,
            adc_max: d.adc_max(),
            adc_bits: d.adc_bits,
            gauss_min_e: match noise_model {
                NoiseModel::Exact => f64::INFINITY,
                NoiseModel::Gaussian { min_mean_e } => min_mean_e,
            },
            excess_noise_factor: d.excess_noise_factor,
        }
    }

    /// The constants of the vectorized exact chain.
    fn chain_params(&self) -> ChainParams {
        ChainParams {
            pe_per_j: self.pe_per_j,
            dark_e: self.dark_e,
            gain: self.gain,
            shape_per_e: self.shape_per_e,
            gamma_scale: self.gamma_scale,
            full_well_e: self.full_well_e,
            read_noise_e: self.read_noise_e,
            counts_per_e: self.counts_per_e,
            black_level_counts: self.black_level_counts,
        }
    }

    /// Energies (J) of one row → detector counts (f64, before quantization) in `out`.
    #[inline]
    pub(super) fn apply(&self, energy: &[f64], out: &mut [f64], frame_id: u64, row: u64) {
        if !self.noise {
            out.copy_from_slice(energy);
            self.expected_counts(out);
        } else if self.gauss_min_e.is_infinite() {
            chain::exact_row(&self.chain_params(), energy, out, self.seed, frame_id, row);
        } else {
            self.gaussian_row(energy, out, frame_id, row);
        }
    }

    /// Energies (J) → noise-free counts, in place.
    pub(super) fn expected_counts(&self, row_vals: &mut [f64]) {
        for v in row_vals.iter_mut() {
            let e = self.gain * (*v * self.pe_per_j + self.dark_e);
            *v = if e < self.full_well_e { e } else { self.full_well_e } * self.counts_per_e + self.black_level_counts;
        }
    }

    /// `NoiseModel::Gaussian`: energies → counts, exact below the threshold.
    /// The pixels below it take the exact chain (four lanes at a time), in
    /// blocks copied to the stack with the bright pixels made dark; each
    /// block draws from its own stream, apart from the row's scalar stream
    /// that the bright pixels' Gaussians use.
    fn gaussian_row(&self, energy: &[f64], out: &mut [f64], frame_id: u64, row: u64) {
        const BLOCK: usize = 64;
        let params = self.chain_params();
        let mut rng = RowRng::new(self.seed, frame_id, row);
        let mut dim = [0.0f64; BLOCK];
        for (b, (e, o)) in energy.chunks(BLOCK).zip(out.chunks_mut(BLOCK)).enumerate() {
            let dim = &mut dim[..e.len()];
            let mut any_dim = false;
            for (d, &j) in dim.iter_mut().zip(e) {
                let bright = j * self.pe_per_j + self.dark_e >= self.gauss_min_e;
                *d = if bright { 0.0 } else { j };
                any_dim |= !bright;
            }
            if any_dim {
                // Rows are below 2³²; block keys lie above every row.
                chain::exact_row(&params, dim, o, self.seed, frame_id, row | ((b as u64 + 1) << 32));
            }
            for (v, &j) in o.iter_mut().zip(e) {
                let mu = j * self.pe_per_j + self.dark_e;
                if mu >= self.gauss_min_e {
                    *v = self.gaussian_pixel(&mut rng, mu);
                }
            }
        }
    }

    /// One pixel of mean `mu` primary electrons at or above the Gaussian
    /// threshold → counts.
    #[inline]
    fn gaussian_pixel(&self, rng: &mut RowRng, mu: f64) -> f64 {
        let mean = self.gain * mu;
        let var = self.gain * self.gain * self.excess_noise_factor * mu;
        let room = self.full_well_e - mean;
        if mean * mean > 36.0 * var && (room > 0.0 && room * room > 36.0 * var) {
            // Neither the clip at 0 nor the full well can act (beyond
            // 6σ): shot, gain and read noise as one Gaussian.
            let total = (var + self.read_noise_e * self.read_noise_e).sqrt();
            return (mean + total * rng.normal()) * self.counts_per_e + self.black_level_counts;
        }
        let x = mean + var.sqrt() * rng.normal();
        self.read_out(rng, if x > 0.0 { x } else { 0.0 })
    }

    /// Full well, read noise and conversion: electrons after the gain → counts.
    #[inline(always)]
    fn read_out(&self, rng: &mut RowRng, e: f64) -> f64 {
        let mut e = if e < self.full_well_e { e } else { self.full_well_e };
        if self.read_noise_e > 0.0 {
            e += self.read_noise_e * rng.normal();
        }
        e * self.counts_per_e + self.black_level_counts
    }

    /// Counts (or J) of one row → pixel bytes.
    #[inline]
    pub(super) fn encode(&self, format: PixelFormat, vals: &[f64], dst: &mut [u8]) {
        let max = self.adc_max as f64;
        #[inline(always)]
        fn code(c: f64, max: f64) -> u32 {
            // Written as selects (maxsd/minsd), NaN → 0.
            let c = if c > 0.0 { c } else { 0.0 };
            let c = if c < max { c } else { max };
            // SAFETY: 0.5 ≤ c + 0.5 ≤ 65535.5 and not NaN, so it fits an i32.
            unsafe { (c + 0.5).to_int_unchecked::<i32>() as u32 }
        }
        match format {
            PixelFormat::Mono8 => {
                let shift = self.adc_bits.saturating_sub(8);
                for (o, &c) in dst.iter_mut().zip(vals) {
                    *o = (code(c, max) >> shift) as u8;
                }
            }
            PixelFormat::Mono12 | PixelFormat::Mono16 => {
                let bits = if format == PixelFormat::Mono12 { 12 } else { 16 };
                let shift = self.adc_bits.saturating_sub(bits);
                for (o, &c) in dst.chunks_exact_mut(2).zip(vals) {
                    let v = code(c, max) >> shift;
                    o[0] = v as u8;
                    o[1] = (v >> 8) as u8;
                }
            }
            PixelFormat::Float32 => {
                for (o, &c) in dst.chunks_exact_mut(4).zip(vals) {
                    o.copy_from_slice(&(c as f32).to_le_bytes());
                }
            }
            PixelFormat::Coord3dC16 => unreachable!("range frames are copied, not encoded"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detector_validation() {
        assert!(DetectorConfig::default().validate().is_ok());
        assert!(DetectorConfig::ideal().validate().is_ok());
        let bad = |f: fn(&mut DetectorConfig)| {
            let mut d = DetectorConfig::default();
            f(&mut d);
            d.validate().is_err()
        };
        assert!(bad(|d| d.quantum_efficiency = 1.5));
        assert!(bad(|d| d.gain = 0.0));
        assert!(bad(|d| d.excess_noise_factor = 0.9));
        assert!(bad(|d| d.adc_bits = 17));
        assert!(bad(|d| d.adc_bits = 0));
        assert!(bad(|d| d.conversion_e_per_count = f64::NAN));
        assert!(bad(|d| d.full_well_e = -1.0));
        assert!(bad(|d| d.read_noise_e = -1.0));
    }
}
