//! The allowed interval of every kind of numeric scene value, and the units
//! that field names carry, worded for error messages.
//!
//! Every number in a scene file has a finite interval, so that no value the
//! engine cannot use (a wavelength of 10³⁰⁸ nm, a background 10³⁰ m away)
//! passes silently; the limits are generous physical ones, listed in
//! `docs/scene-format.md`.

use crate::numbers::fmt_num;

/// One end of an interval.
#[derive(Clone, Copy, Debug)]
pub(super) enum Bound {
    Unbounded,
    Open(f64),
    Closed(f64),
}

use Bound::{Closed, Open, Unbounded};

/// A numeric constraint: a finite value between `lo` and `hi`.
#[derive(Clone, Copy, Debug)]
pub(super) struct Rule {
    pub lo: Bound,
    pub hi: Bound,
}

impl Rule {
    pub const fn new(lo: Bound, hi: Bound) -> Self {
        Rule { lo, hi }
    }

    /// `[lo, hi]`.
    pub const fn closed(lo: f64, hi: f64) -> Self {
        Rule { lo: Closed(lo), hi: Closed(hi) }
    }

    /// `(0, hi]`: a size or duration.
    pub const fn positive_up_to(hi: f64) -> Self {
        Rule { lo: Open(0.0), hi: Closed(hi) }
    }

    /// Whether finite `x` lies in the interval (non-finite values never do).
    pub fn ok(&self, x: f64) -> bool {
        let above = match self.lo {
            Unbounded => true,
            Open(lo) => x > lo,
            Closed(lo) => x >= lo,
        };
        let below = match self.hi {
            Unbounded => true,
            Open(hi) => x < hi,
            Closed(hi) => x <= hi,
        };
        x.is_finite() && above && below
    }

    /// The interval in words, with `unit` after it: `in [200, 20000] nm`,
    /// `> 0`, `in (0, 1)`, `a finite number`.
    pub fn describe(&self, unit: Option<&str>) -> String {
        let text = match (self.lo, self.hi) {
            (Unbounded, Unbounded) => return "a finite number".into(),
            (Open(lo), Unbounded) => format!("> {}", fmt_num(lo)),
            (Closed(lo), Unbounded) => format!(">= {}", fmt_num(lo)),
            (Unbounded, Open(hi)) => format!("< {}", fmt_num(hi)),
            (Unbounded, Closed(hi)) => format!("<= {}", fmt_num(hi)),
            (lo, hi) => {
                let (open, lo) = match lo {
                    Open(x) => ('(', x),
                    Closed(x) => ('[', x),
                    Unbounded => unreachable!("handled above"),
                };
                let (close, hi) = match hi {
                    Open(x) => (')', x),
                    Closed(x) => (']', x),
                    Unbounded => unreachable!("handled above"),
                };
                format!("in {open}{}, {}{close}", fmt_num(lo), fmt_num(hi))
            }
        };
        match unit {
            Some(u) => format!("{text} {u}"),
            None => text,
        }
    }
}

/// Largest coordinate or length, m. 100 km is beyond the range of any
/// ladar and keeps round trips (0.7 ms in air, 1 ms in water) far inside
/// the time limits below.
pub(super) const MAX_DISTANCE_M: f64 = 1e5;
/// Largest time or duration, ns: 10 ms, ten times the longest round trip.
pub(super) const MAX_TIME_NS: f64 = 1e7;
/// Largest optical depth of one cloud. At 1000 no photon crosses the
/// cloud (e⁻¹⁰⁰⁰ underflows) and the scattering count per photon, which
/// grows with the optical depth, is already beyond any useful run.
pub(super) const MAX_OPTICAL_DEPTH: f64 = 1000.0;
/// Smallest f-number (focal length / aperture diameter). Real lenses stop
/// near f/0.5; the ideal thin lens of the engine has no such limit, and the
/// compact demo scenes use f/0.125, so the bound only catches pupils that are
/// no lens at all (a 50 m pupil on a 100 mm lens).
pub(super) const MIN_F_NUMBER: f64 = 0.1;
/// Largest f-number: a pinhole of f/10 000 still images; beyond it no
/// photon of any practical run enters.
pub(super) const MAX_F_NUMBER: f64 = 1e4;

pub(super) const POSITIVE: Rule = Rule::new(Open(0.0), Unbounded);
pub(super) const NON_NEGATIVE: Rule = Rule::new(Closed(0.0), Unbounded);
pub(super) const FRACTION: Rule = Rule::closed(0.0, 1.0);
pub(super) const UNIT_INTERVAL_OPEN: Rule = Rule::new(Closed(0.0), Open(1.0));
/// A coordinate (`position_m`, `background_m`, a cloud limit), m.
pub(super) const COORDINATE_M: Rule = Rule::closed(-MAX_DISTANCE_M, MAX_DISTANCE_M);
/// A size (`radius_m`, `size_m`, `period_m`), m.
pub(super) const LENGTH_M: Rule = Rule::positive_up_to(MAX_DISTANCE_M);
/// Ultraviolet to thermal infrared: 200 nm to 20 µm.
pub(super) const WAVELENGTH_NM: Rule = Rule::closed(200.0, 20_000.0);
/// A time (`delay_ns`, `time_start_ns`), ns.
pub(super) const TIME_NS: Rule = Rule::closed(-MAX_TIME_NS, MAX_TIME_NS);
/// A duration (`fwhm_ns`, `width_ns`, `time_span_ns`), ns.
pub(super) const DURATION_NS: Rule = Rule::positive_up_to(MAX_TIME_NS);
/// An orientation (`yaw_deg`, `polarizer_axis_deg`), deg: one turn either way.
pub(super) const ANGLE_DEG: Rule = Rule::closed(-360.0, 360.0);
/// Energy of all pulses of one source, J: a kilojoule is beyond any ladar.
pub(super) const ENERGY_J: Rule = Rule::positive_up_to(1e3);
/// Power of a continuous source, W.
pub(super) const POWER_W: Rule = Rule::positive_up_to(1e6);
/// A particle radius, µm: 1 nm (molecular clusters) to 1 cm (beyond the
/// largest raindrops); the size-parameter limit of the phase tables comes
/// on top.
pub(super) const RADIUS_UM: Rule = Rule::closed(1e-3, 1e4);
/// A dimensionless shape parameter of a size distribution.
pub(super) const SHAPE_PARAMETER: Rule = Rule::positive_up_to(100.0);

/// The unit symbol and its name in words that the suffix of `field`
/// (`cloud[0].start_m`, `camera.position_m[2]`) stands for.
pub(super) fn unit_of(field: &str) -> Option<(&'static str, &'static str)> {
    let key = field.rsplit('.').next().unwrap_or(field);
    let key = key.split('[').next().unwrap_or(key);
    // Longest suffixes first: `_per_m` and `_mm` also end in `m`.
    const UNITS: [(&str, &str, &str); 11] = [
        ("_per_m3", "m⁻³", "per cubic metre"),
        ("_per_m", "m⁻¹", "per metre"),
        ("_mrad", "mrad", "milliradians"),
        ("_deg", "deg", "degrees"),
        ("_mm", "mm", "millimetres"),
        ("_um", "µm", "micrometres"),
        ("_nm", "nm", "nanometres"),
        ("_ns", "ns", "nanoseconds"),
        ("_m", "m", "metres"),
        ("_j", "J", "joules"),
        ("_w", "W", "watts"),
    ];
    UNITS.iter().find(|(suffix, _, _)| key.ends_with(suffix)).map(|&(_, symbol, words)| (symbol, words))
}

/// The unit symbol of `field`, for "must be in [0, 100] m".
pub(super) fn symbol_of(field: &str) -> Option<&'static str> {
    unit_of(field).map(|u| u.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intervals_in_words() {
        assert_eq!(WAVELENGTH_NM.describe(Some("nm")), "in [200, 20000] nm");
        assert_eq!(POSITIVE.describe(None), "> 0");
        assert_eq!(UNIT_INTERVAL_OPEN.describe(None), "in [0, 1)");
        assert_eq!(Rule::new(Unbounded, Unbounded).describe(Some("m")), "a finite number");
        assert!(!COORDINATE_M.ok(f64::NAN) && !POSITIVE.ok(f64::INFINITY) && FRACTION.ok(1.0));
    }

    #[test]
    fn units_from_field_names() {
        assert_eq!(unit_of("camera.position_m[2]"), Some(("m", "metres")));
        assert_eq!(unit_of("cloud[0].extinction_per_m"), Some(("m⁻¹", "per metre")));
        assert_eq!(unit_of("cloud[0].number_density_per_m3").map(|u| u.0), Some("m⁻³"));
        assert_eq!(unit_of("camera.focal_length_mm").map(|u| u.1), Some("millimetres"));
        assert_eq!(unit_of("camera.fov_mrad").map(|u| u.0), Some("mrad"));
        assert_eq!(unit_of("cloud[0].phase.g"), None);
        assert_eq!(unit_of("camera.pixels"), None);
    }
}
