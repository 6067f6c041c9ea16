//! Complex refractive indices: the liquid-water table, and indices written
//! as text (`"water"`, `"1.334+1.5e-9i"`, `"1.5"`).
//!
//! Water: Hale, G. M. & Querry, M. R. (1973), "Optical constants of water in
//! the 200-nm to 200-µm wavelength region", Appl. Opt. 12, 555–563, Table 1
//! (25 °C), from 0.2 to 2.6 µm. Between the tabulated wavelengths n is
//! interpolated linearly and ln k linearly in λ; outside that range the
//! table gives no value. The index is m = n + ik (k ≥ 0 absorbs), absolute
//! (relative to vacuum), for the vacuum wavelength.

use crate::numbers::fmt_num;
use num_complex::Complex;

/// The citation recorded with indices taken from the table.
pub const WATER_SOURCE: &str = "water, Hale & Querry (1973), 25 C";

/// (λ µm, n, k), Hale & Querry (1973), Table 1.
const HALE_QUERRY: [(f64, f64, f64); 41] = [
    (0.200, 1.396, 1.10e-7),
    (0.225, 1.373, 4.90e-8),
    (0.250, 1.362, 3.35e-8),
    (0.275, 1.354, 2.35e-8),
    (0.300, 1.349, 1.60e-8),
    (0.325, 1.346, 1.08e-8),
    (0.350, 1.343, 6.50e-9),
    (0.375, 1.341, 3.50e-9),
    (0.400, 1.339, 1.86e-9),
    (0.425, 1.338, 1.30e-9),
    (0.450, 1.337, 1.02e-9),
    (0.475, 1.336, 9.35e-10),
    (0.500, 1.335, 1.00e-9),
    (0.525, 1.334, 1.32e-9),
    (0.550, 1.333, 1.96e-9),
    (0.575, 1.333, 3.60e-9),
    (0.600, 1.332, 1.09e-8),
    (0.625, 1.332, 1.39e-8),
    (0.650, 1.331, 1.64e-8),
    (0.675, 1.331, 2.23e-8),
    (0.700, 1.331, 3.35e-8),
    (0.725, 1.330, 9.15e-8),
    (0.750, 1.330, 1.56e-7),
    (0.775, 1.330, 1.48e-7),
    (0.800, 1.329, 1.25e-7),
    (0.825, 1.329, 1.82e-7),
    (0.850, 1.329, 2.93e-7),
    (0.875, 1.328, 3.91e-7),
    (0.900, 1.328, 4.86e-7),
    (0.925, 1.328, 1.06e-6),
    (0.950, 1.327, 2.93e-6),
    (0.975, 1.327, 3.48e-6),
    (1.000, 1.327, 2.89e-6),
    (1.200, 1.324, 9.89e-6),
    (1.400, 1.321, 1.38e-4),
    (1.600, 1.317, 8.55e-5),
    (1.800, 1.312, 1.15e-4),
    (2.000, 1.306, 1.10e-3),
    (2.200, 1.296, 2.89e-4),
    (2.400, 1.279, 9.56e-4),
    (2.600, 1.242, 3.17e-3),
];

/// The index of liquid water at vacuum wavelength `wavelength_m`, or an
/// error outside the table (0.2 to 2.6 µm).
pub fn water(wavelength_m: f64) -> Result<Complex<f64>, String> {
    let um = wavelength_m * 1e6;
    let (first, last) = (HALE_QUERRY[0].0, HALE_QUERRY[HALE_QUERRY.len() - 1].0);
    if !(um >= first && um <= last) {
        return Err(format!(
            "the water table (Hale & Querry 1973) covers {} to {} nm, not {} nm; give the index as n+ki",
            fmt_num(first * 1e3),
            fmt_num(last * 1e3),
            fmt_num(um * 1e3)
        ));
    }
    let j = HALE_QUERRY.partition_point(|p| p.0 <= um).clamp(1, HALE_QUERRY.len() - 1);
    let (a, b) = (HALE_QUERRY[j - 1], HALE_QUERRY[j]);
    let t = (um - a.0) / (b.0 - a.0);
    let n = a.1 + (b.1 - a.1) * t;
    let k = (a.2.ln() + (b.2.ln() - a.2.ln()) * t).exp();
    Ok(Complex::new(n, k))
}

/// Parses an index: `water` (from the table at `wavelength_m`), or
/// `n`, `n+ki`, `n-ki` (rejected: k < 0 is a gain medium). Returns the
/// index and where it came from.
pub fn parse_index(text: &str, wavelength_m: f64) -> Result<(Complex<f64>, String), String> {
    let s: String = text.chars().filter(|c| !c.is_whitespace()).collect();
    if s.eq_ignore_ascii_case("water") {
        return Ok((water(wavelength_m)?, WATER_SOURCE.to_string()));
    }
    let m = parse_complex(&s)
        .ok_or_else(|| format!("`{text}` is not a refractive index: write `water`, `1.5` or `1.334+1.5e-9i`"))?;
    if !(m.re.is_finite() && m.im.is_finite()) || m.re <= 0.0 {
        return Err(format!("the real part of the index must be finite and > 0, got `{text}`"));
    }
    if m.im < 0.0 {
        return Err(format!(
            "the imaginary part must be >= 0 (m = n + ki, k >= 0 absorbs; k < 0 would amplify), got `{text}`"
        ));
    }
    Ok((m, "user".to_string()))
}

/// `a`, `a+bi`, `a-bi` (also with `j`).
fn parse_complex(s: &str) -> Option<Complex<f64>> {
    let body = match s.strip_suffix(['i', 'j']) {
        Some(b) => b,
        None => return s.parse::<f64>().ok().map(|re| Complex::new(re, 0.0)),
    };
    // The sign of the imaginary part: the last + or − not opening the
    // number and not part of an exponent.
    let bytes = body.as_bytes();
    let split = (1..bytes.len())
        .rev()
        .find(|&i| (bytes[i] == b'+' || bytes[i] == b'-') && !matches!(bytes[i - 1], b'e' | b'E'))?;
    let re = body[..split].parse::<f64>().ok()?;
    let im_text = &body[split..];
    let im = if im_text == "+" || im_text == "-" { f64::NAN } else { im_text.parse::<f64>().ok()? };
    Some(Complex::new(re, im))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn water_at_532_nm() {
        let m = water(532e-9).unwrap();
        assert!((m.re - 1.3337).abs() < 1e-3, "{m}");
        assert!(m.im > 1.3e-9 && m.im < 1.6e-9, "{m}");
        assert!(water(150e-9).is_err() && water(3e-6).is_err());
        // Nodes are reproduced exactly.
        let m = water(0.55e-6).unwrap();
        assert!((m.re - 1.333).abs() < 1e-12 && (m.im / 1.96e-9 - 1.0).abs() < 1e-9);
    }

    #[test]
    fn indices_parse() {
        let p = |s: &str| parse_index(s, 532e-9).map(|x| x.0);
        assert_eq!(p("1.334+1.5e-9i").unwrap(), Complex::new(1.334, 1.5e-9));
        assert_eq!(p("1.5").unwrap(), Complex::new(1.5, 0.0));
        assert_eq!(p(" 1.5 + 0.1i ").unwrap(), Complex::new(1.5, 0.1));
        assert_eq!(p("1.5e0+1e-1j").unwrap(), Complex::new(1.5, 0.1));
        assert!(p("1.5-0.1i").unwrap_err().contains(">= 0"));
        assert!(p("abc").is_err() && p("1.5+i").is_err() && p("").is_err() && p("-1.5").is_err());
        assert!(p("water").unwrap().re > 1.33);
    }
}
