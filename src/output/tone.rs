//! Tone mapping: how an image's values become colours, and the numbers that
//! keep a picture quantitative (the value at the top of the map, the floor).
//!
//! A Monte Carlo image at a few thousand photons is a dim field with a few
//! bright outliers; scaling to the single brightest pixel leaves it black.
//! The default here is a robust scale: linear from 0 to a high percentile of
//! the positive pixels (pixels above clip to the top colour).

use std::fmt;

/// What an image's values are, which decides the colour map.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Tone {
    /// Energies or any non-negative signal: sequential map (inferno).
    Intensity,
    /// Ranges in metres from `min_m` to `max_m` (viridis); NaN is "no range".
    Range { min_m: f64, max_m: f64 },
    /// A signed quantity about 0: diverging map (blue–white–red).
    Signed,
}

/// How the top (and bottom) of the colour map are chosen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Scale {
    /// Linear from 0 to the `percentile`-th percentile of the positive finite
    /// values (of |v| for a signed image).
    Percentile(f64),
    /// Logarithmic over `decades` below the largest value; the floor is
    /// `max × 10^−decades`, and values at or below it get the bottom colour.
    Log { decades: f64 },
    /// Linear from 0 to the largest value.
    Max,
}

/// The default scale: the 98th percentile of the positive pixels, so that 1
/// in 50 may clip. At 2000 photons the bright outliers of a semi-analytic
/// image (rare large local-estimate scores) are about 1 % of its positive
/// pixels: the 99.5th percentile left the default scene's targets dim.
pub const DEFAULT_PERCENTILE: f64 = 98.0;

impl Default for Scale {
    fn default() -> Self {
        Scale::Percentile(DEFAULT_PERCENTILE)
    }
}

/// The colour map of a tone.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ColourMap {
    Inferno,
    Viridis,
    BlueWhiteRed,
}

impl ColourMap {
    pub fn of(tone: &Tone) -> ColourMap {
        match tone {
            Tone::Intensity => ColourMap::Inferno,
            Tone::Range { .. } => ColourMap::Viridis,
            Tone::Signed => ColourMap::BlueWhiteRed,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            ColourMap::Inferno => "inferno",
            ColourMap::Viridis => "viridis",
            ColourMap::BlueWhiteRed => "blue-white-red",
        }
    }

    fn anchors(self) -> &'static [[u8; 3]] {
        // Evenly spaced samples of matplotlib's inferno and viridis (CC0) and
        // of ColorBrewer's RdBu reversed (Apache 2.0); interpolated linearly.
        const INFERNO: [[u8; 3]; 10] = [
            [0, 0, 4],
            [27, 12, 65],
            [74, 12, 107],
            [120, 28, 109],
            [165, 44, 96],
            [207, 68, 70],
            [237, 105, 37],
            [251, 155, 6],
            [247, 209, 61],
            [252, 255, 164],
        ];
        const VIRIDIS: [[u8; 3]; 11] = [
            [68, 1, 84],
            [72, 36, 117],
            [65, 68, 135],
            [53, 95, 141],
            [42, 120, 142],
            [33, 145, 140],
            [34, 168, 132],
            [68, 191, 112],
            [122, 209, 81],
            [189, 223, 38],
            [253, 231, 37],
        ];
        const BWR: [[u8; 3]; 9] = [
            [33, 102, 172],
            [67, 147, 195],
            [146, 197, 222],
            [209, 229, 240],
            [247, 247, 247],
            [253, 219, 199],
            [244, 165, 130],
            [214, 96, 77],
            [178, 24, 43],
        ];
        match self {
            ColourMap::Inferno => &INFERNO,
            ColourMap::Viridis => &VIRIDIS,
            ColourMap::BlueWhiteRed => &BWR,
        }
    }

    /// Colour at position `t` ∈ [0, 1] along the map (clamped), in
    /// [`MAP_STEPS`] steps: a picture's palette (256 colours) then holds the
    /// whole map with room for the text's greys.
    pub fn at(self, t: f64) -> [u8; 3] {
        let a = self.anchors();
        let t = if t.is_finite() { t.clamp(0.0, 1.0) } else { 0.0 };
        let x = (t * MAP_STEPS as f64).round() / MAP_STEPS as f64 * (a.len() - 1) as f64;
        let i = (x.floor() as usize).min(a.len() - 2);
        let f = x - i as f64;
        let mut out = [0u8; 3];
        for (c, o) in out.iter_mut().enumerate() {
            *o = (a[i][c] as f64 + f * (a[i + 1][c] as f64 - a[i][c] as f64)).round() as u8;
        }
        out
    }
}

/// Steps of a colour map (129 colours; 0.5, a diverging map's centre, is one).
pub const MAP_STEPS: usize = 128;

/// Colour of a pixel without a value (NaN: no range, no estimate).
pub const NO_VALUE_RGB: [u8; 3] = [150, 150, 150];

/// A colour scale fixed from the data: value → position on the map.
#[derive(Clone, Debug, PartialEq)]
pub struct ToneScale {
    pub tone: Tone,
    pub scale: Scale,
    pub map: ColourMap,
    /// Value at the bottom of the map (0; the floor on a log scale; −`high` when signed).
    pub low: f64,
    /// Value at the top of the map.
    pub high: f64,
    /// Pixels that carry a value (finite), and those above `high` (clipped).
    pub finite_pixels: usize,
    pub clipped_pixels: usize,
}

impl ToneScale {
    /// The scale for `values` (NaN and infinities ignored).
    pub fn fit(values: &[f64], tone: Tone, scale: Scale) -> ToneScale {
        let finite = || values.iter().copied().filter(|v| v.is_finite());
        let (low, high) = match tone {
            Tone::Range { min_m, max_m } => (min_m, max_m),
            Tone::Intensity => {
                let positive: Vec<f64> = finite().filter(|&v| v > 0.0).collect();
                let max = positive.iter().copied().fold(0.0, f64::max);
                match scale {
                    Scale::Percentile(p) => (0.0, percentile(positive, p)),
                    Scale::Log { decades } => (max * 10f64.powf(-decades.max(0.1)), max),
                    Scale::Max => (0.0, max),
                }
            }
            Tone::Signed => {
                let magnitude: Vec<f64> = finite().map(f64::abs).filter(|&v| v > 0.0).collect();
                let top = match scale {
                    Scale::Percentile(p) => percentile(magnitude, p),
                    Scale::Log { .. } | Scale::Max => magnitude.iter().copied().fold(0.0, f64::max),
                };
                (-top, top)
            }
        };
        let finite_pixels = finite().count();
        let clipped_pixels = finite().filter(|&v| v > high).count();
        ToneScale { tone, scale, map: ColourMap::of(&tone), low, high, finite_pixels, clipped_pixels }
    }

    fn is_log(&self) -> bool {
        matches!(self.scale, Scale::Log { .. }) && self.tone == Tone::Intensity
    }

    /// Whether the map spans a range at all (an all-zero image does not).
    pub fn has_range(&self) -> bool {
        self.high > self.low && self.high.is_finite() && self.low.is_finite()
    }

    /// Position of `v` on the map, in [0, 1]; `None` for a pixel without value.
    pub fn position(&self, v: f64) -> Option<f64> {
        if !v.is_finite() {
            return None;
        }
        if !self.has_range() {
            // All pixels equal (an all-black image): the bottom colour, or the
            // middle of a diverging map.
            return Some(if self.tone == Tone::Signed { 0.5 } else { 0.0 });
        }
        let t = if self.is_log() {
            if v <= self.low {
                0.0
            } else {
                (v / self.low).log10() / (self.high / self.low).log10()
            }
        } else {
            (v - self.low) / (self.high - self.low)
        };
        Some(t.clamp(0.0, 1.0))
    }

    pub fn rgb(&self, v: f64) -> [u8; 3] {
        match self.position(v) {
            Some(t) => self.map.at(t),
            None => NO_VALUE_RGB,
        }
    }

    /// The value at position `t` on the map (inverse of `position`).
    pub fn value_at(&self, t: f64) -> f64 {
        if self.is_log() && self.low > 0.0 {
            self.low * (self.high / self.low).powf(t)
        } else {
            self.low + t * (self.high - self.low)
        }
    }

    /// The scale in words, with its numbers (for a PNG text chunk).
    pub fn describe(&self, unit: &str) -> String {
        let clip = format!("{} of {} pixels above the top clip", self.clipped_pixels, self.finite_pixels);
        match (self.tone, self.scale) {
            (Tone::Range { .. }, _) => {
                format!("{} colour map, linear from {} {unit} to {} {unit}; NaN (no range) grey", self.map.name(), self.low, self.high)
            }
            (_, Scale::Percentile(p)) => format!(
                "{} colour map, linear from {} {unit} to {:e} {unit} (the {p}th percentile of the {}); {clip}",
                self.map.name(),
                if self.low == 0.0 { "0".to_string() } else { format!("{:e}", self.low) },
                self.high,
                if self.tone == Tone::Signed { "non-zero magnitudes" } else { "positive pixels" }
            ),
            (Tone::Intensity, Scale::Log { decades }) => format!(
                "{} colour map, logarithmic over {decades} decades from a floor of {:e} {unit} to the largest pixel, {:e} {unit}",
                self.map.name(),
                self.low,
                self.high
            ),
            _ => format!("{} colour map, linear from {:e} {unit} to the largest pixel, {:e} {unit}", self.map.name(), self.low, self.high),
        }
    }
}

/// The `p`-th percentile (nearest rank, p in (0, 100]) of `values`; 0 for none.
pub fn percentile(mut values: Vec<f64>, p: f64) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    let p = if p.is_finite() { p.clamp(0.0, 100.0) } else { 100.0 };
    let rank = ((p / 100.0 * values.len() as f64).ceil() as usize).clamp(1, values.len());
    let (_, v, _) = values.select_nth_unstable_by(rank - 1, f64::total_cmp);
    *v
}

impl fmt::Display for Scale {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Scale::Percentile(p) => write!(f, "percentile:{p}"),
            Scale::Log { decades } => write!(f, "log:{decades}"),
            Scale::Max => write!(f, "max"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentile_maps_to_the_top_of_the_map() {
        // 1..=200 J: the 99.5th percentile by nearest rank is the 199th value.
        let values: Vec<f64> = (1..=200).map(f64::from).collect();
        let s = ToneScale::fit(&values, Tone::Intensity, Scale::Percentile(99.5));
        assert_eq!(s.high, 199.0);
        assert_eq!(s.position(199.0), Some(1.0));
        assert_eq!(s.rgb(199.0), [252, 255, 164]);
        assert_eq!(s.rgb(200.0), [252, 255, 164], "above the percentile clips to the top");
        assert_eq!(s.clipped_pixels, 1);
        assert_eq!(s.rgb(0.0), [0, 0, 4]);
        assert!((s.value_at(0.5) - 99.5).abs() < 1e-12);
    }

    #[test]
    fn one_bright_pixel_does_not_hide_a_dim_field() {
        // A field of 1e-18 J with 10 % noise and one pixel 1e6 times brighter.
        let mut values: Vec<f64> = (0..64 * 64).map(|i| 1e-18 * (1.0 + 0.1 * ((i * 7919 % 101) as f64 / 101.0 - 0.5))).collect();
        values[100] = 1e-12;
        let s = ToneScale::fit(&values, Tone::Intensity, Scale::default());
        let field_t = s.position(1e-18).unwrap();
        assert!(field_t > 0.8, "the field sits near the top of the map, not black: t = {field_t}");
        // The old scale (to the maximum) puts the field at 1e-6 of the map: black.
        let old = ToneScale::fit(&values, Tone::Intensity, Scale::Max);
        assert_eq!(old.map.at(old.position(1e-18).unwrap()), old.map.at(0.0));
        let log = ToneScale::fit(&values, Tone::Intensity, Scale::Log { decades: 8.0 });
        assert!((log.position(1e-18).unwrap() - 0.25).abs() < 1e-9, "6 of 8 decades below the max");
    }

    #[test]
    fn all_zero_and_nan_images_have_a_scale() {
        for values in [vec![0.0; 16], vec![f64::NAN; 16], vec![], vec![-1.0, f64::INFINITY, 0.0]] {
            for tone in [Tone::Intensity, Tone::Signed, Tone::Range { min_m: 0.0, max_m: 0.0 }] {
                for scale in [Scale::default(), Scale::Log { decades: 3.0 }, Scale::Max] {
                    let s = ToneScale::fit(&values, tone, scale);
                    for &v in &values {
                        let _ = s.rgb(v);
                    }
                    let _ = s.describe("J");
                    assert!(s.value_at(1.0).is_finite());
                }
            }
        }
        let s = ToneScale::fit(&[f64::NAN, 5.0], Tone::Range { min_m: 0.0, max_m: 10.0 }, Scale::default());
        assert_eq!(s.rgb(f64::NAN), NO_VALUE_RGB);
        assert_eq!(s.position(5.0), Some(0.5));
    }

    #[test]
    fn signed_scale_is_symmetric_about_zero() {
        let s = ToneScale::fit(&[-2.0, -1.0, 0.0, 1.0, 4.0], Tone::Signed, Scale::Max);
        assert_eq!((s.low, s.high), (-4.0, 4.0));
        assert_eq!(s.rgb(0.0), [247, 247, 247]);
        assert_eq!(s.position(-4.0), Some(0.0));
    }
}
