//! Numbers as people read them: messages and JSON files show a value with
//! the fewest digits that still identify it, without the noise of binary
//! floating point (`903.5000000000001 ns`, `0.19999999999999996 m`).

/// Significant digits kept: enough for any measured or configured quantity,
/// few enough to drop the last-bit error of a unit conversion or a sum.
const SIGNIFICANT: usize = 12;

/// `x` rounded to 12 significant digits: the double nearest to its 12-digit
/// decimal form, so that printing it gives that form (`0.1`, not
/// `0.10000000000000002`). Non-finite values are returned unchanged.
pub fn round_sig(x: f64) -> f64 {
    if !x.is_finite() || x == 0.0 {
        return x;
    }
    // `{:.11e}` keeps 12 significant digits; parsing it back cannot fail.
    format!("{x:.prec$e}", prec = SIGNIFICANT - 1).parse().unwrap_or(x)
}

/// The shortest text that reads back as `x` rounded to 12 significant
/// digits: `903.5`, `0.2`, `1e300`, `5.3e-7`, `inf`. Plain notation from
/// 10⁻⁴ up to 10⁹ (`100000`), scientific notation outside (`1e9`), where
/// counting zeros gets hard.
pub fn fmt_num(x: f64) -> String {
    if x.is_nan() {
        return "nan".into();
    }
    if x.is_infinite() {
        return if x > 0.0 { "inf".into() } else { "-inf".into() };
    }
    let y = round_sig(x);
    if y == 0.0 {
        return "0".into();
    }
    let magnitude = y.abs();
    if (1e-4..1e9).contains(&magnitude) {
        format!("{y}")
    } else {
        format!("{y:e}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drops_floating_point_noise() {
        assert_eq!(fmt_num(903.5000000000001), "903.5");
        assert_eq!(fmt_num(0.19999999999999996), "0.2");
        assert_eq!(fmt_num(0.1 + 0.2), "0.3");
        assert_eq!(round_sig(1e-10 * 1e9), 0.1);
        assert_eq!(fmt_num(-0.0), "0");
        assert_eq!(fmt_num(-2.5), "-2.5");
    }

    #[test]
    fn large_and_small_values_use_exponents() {
        assert_eq!(fmt_num(1e300), "1e300");
        assert_eq!(fmt_num(5.318441696582901e-7), "5.31844169658e-7");
        assert_eq!(fmt_num(1e9), "1e9");
        assert_eq!(fmt_num(123456789012345.0), "1.23456789012e14");
        assert_eq!(fmt_num(123456789.0), "123456789");
        assert_eq!(fmt_num(0.0001), "0.0001");
        assert_eq!(fmt_num(f64::INFINITY), "inf");
        assert_eq!(fmt_num(f64::NAN), "nan");
    }

    #[test]
    fn what_it_prints_reads_back_as_the_rounded_value() {
        for x in [1.0 / 3.0, 2.0f64.sqrt() * 1e-9, 299792458.0, 6.02214076e23, -7.25e-300] {
            let printed: f64 = fmt_num(x).parse().unwrap();
            assert_eq!(printed, round_sig(x), "{x}");
            assert!(((printed - x) / x).abs() < 1e-11, "{x}");
        }
    }
}
