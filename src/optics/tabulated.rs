//! User-defined phase matrices read from CSV files.
//!
//! Format: one row per scattering angle, comma-separated; blank lines and
//! lines starting with `#` are ignored. An optional header row names the
//! columns: `angle_deg` (or `theta_deg`), `f11`, and any of `f22`, `f12`,
//! `f33`, `f34`, `f44`, in any order (case-insensitive). Without a header
//! the columns are `angle_deg, f11` or all seven,
//! `angle_deg, f11, f22, f12, f33, f34, f44`. Angles are in degrees, from
//! exactly 0 to exactly 180, increasing. Values are in any common unit (the
//! table is normalized to ∫F11 dΩ = 1). Missing elements: F22 = F11,
//! F12 = F34 = 0, F44 = F33, and F33 = F11 when neither F12 nor F34 is
//! given (a non-polarizing table); with F12 or F34, F33 is required.
//!
//! Each row must be a physically possible phase matrix (Hovenier & van der
//! Mee 1983): F11 ≥ 0, |Fij| ≤ F11, |F33 − F44| ≤ F11 − F22 and
//! (F11 + F22)² − 4F12² ≥ (F33 + F44)² + 4F34². Violations beyond 10⁻³ of
//! F11 are errors (with the line number); smaller ones, the rounding of a
//! printed table, are removed by scaling F12, F33, F34 and F44 toward 0.
//! The phase function interpolates and samples the rows as `PhaseTable`
//! does.

use super::phase::{PhaseFunction, PhaseMatrix};
use super::table::PhaseTable;
use crate::scene::read::{read_text, TextLimit};
use crate::scene::TabulatedPhase;
use std::path::Path;

/// Largest relative violation of a realizability inequality that is
/// treated as rounding.
const ROUNDING: f64 = 1e-3;
const MAX_ROWS: usize = 1_000_000;

/// A CSV problem, with the 1-based line it is on (0: the file as a whole).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}{message}", if *line > 0 { format!("line {line}: ") } else { String::new() })]
pub struct CsvError {
    pub line: usize,
    pub message: String,
}

fn err(line: usize, message: impl Into<String>) -> CsvError {
    CsvError { line, message: message.into() }
}

/// Column order of the stored elements.
const NAMES: [&str; 6] = ["f11", "f12", "f22", "f33", "f34", "f44"];

/// Largest table file: `MAX_ROWS` rows of the seven columns, printed with
/// a few digits each, fit in it; a wrong path (`/dev/zero`, a log) is
/// refused after reading at most this much.
pub const MAX_FILE_BYTES: u64 = 64 << 20;

const FILE_LIMIT: TextLimit = TextLimit {
    what: "phase table",
    purpose: "a tabulated phase function",
    why: "a table has at most 1000000 rows of angle_deg and up to six elements",
    limit_bytes: MAX_FILE_BYTES,
};

/// Reads and checks a CSV phase table; `file` is recorded for messages.
pub fn load(path: &Path, file: &str) -> Result<TabulatedPhase, CsvError> {
    let text = read_text(path, FILE_LIMIT).map_err(|e| err(0, e.to_string()))?;
    parse(&text, file)
}

/// Parses CSV text (see the module documentation).
pub fn parse(text: &str, file: &str) -> Result<TabulatedPhase, CsvError> {
    // Column index (in the row) of angle and of each element, if present.
    let mut columns: Option<(usize, [Option<usize>; 6], usize)> = None;
    let mut angles = Vec::new();
    let mut elements = Vec::new();
    let mut last_line = 0;
    for (k, raw) in text.lines().enumerate() {
        let line = k + 1;
        let row = raw.trim();
        if row.is_empty() || row.starts_with('#') {
            continue;
        }
        last_line = line;
        let fields: Vec<&str> = row.split(',').map(str::trim).collect();
        if columns.is_none() {
            if fields[0].parse::<f64>().is_err() {
                columns = Some(header(&fields, line)?);
                continue;
            }
            columns = Some(match fields.len() {
                2 => (0, [Some(1), None, None, None, None, None], 2),
                // angle, F11, F22, F12, F33, F34, F44.
                7 => (0, [Some(1), Some(3), Some(2), Some(4), Some(5), Some(6)], 7),
                n => {
                    return Err(err(
                        line,
                        format!("{n} columns without a header: give angle_deg,f11 or all seven (angle_deg,f11,f22,f12,f33,f34,f44), or a header row"),
                    ))
                }
            });
        }
        let (angle_col, cols, width) = columns.expect("set above");
        if fields.len() != width {
            return Err(err(line, format!("{} columns, expected {width}", fields.len())));
        }
        let num = |i: usize| -> Result<f64, CsvError> {
            let v: f64 = fields[i].parse().map_err(|_| err(line, format!("`{}` is not a number", fields[i])))?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(err(line, format!("`{}` is not finite", fields[i])))
            }
        };
        let angle = num(angle_col)?;
        let mut values = [f64::NAN; 6];
        for (e, c) in cols.iter().enumerate() {
            if let Some(c) = c {
                values[e] = num(*c)?;
            }
        }
        let m = complete(values, &cols, line)?;
        if angles.len() >= MAX_ROWS {
            return Err(err(line, format!("more than {MAX_ROWS} rows")));
        }
        if let Some(&prev) = angles.last() {
            if angle <= prev {
                return Err(err(line, format!("angle {angle} deg does not increase (previous {prev} deg)")));
            }
        } else if angle != 0.0 {
            return Err(err(line, format!("the first angle must be 0 deg, got {angle}")));
        }
        angles.push(angle);
        elements.push(m);
    }
    match angles.last() {
        None => return Err(err(0, "no data rows")),
        Some(&a) if a != 180.0 => return Err(err(last_line, format!("the last angle must be 180 deg, got {a}"))),
        _ => {}
    }
    if angles.len() < 2 {
        return Err(err(last_line, "at least two rows (0 and 180 deg) are needed"));
    }
    if elements.iter().all(|e| e[0] == 0.0) {
        return Err(err(0, "F11 is zero at every angle"));
    }
    Ok(TabulatedPhase { file: file.to_string(), angles_deg: angles, elements })
}

/// Column positions from a header row.
fn header(fields: &[&str], line: usize) -> Result<(usize, [Option<usize>; 6], usize), CsvError> {
    let mut angle = None;
    let mut cols = [None; 6];
    for (i, f) in fields.iter().enumerate() {
        let name = f.to_ascii_lowercase();
        let slot = match name.as_str() {
            "angle_deg" | "theta_deg" | "angle" | "theta" => &mut angle,
            other => match NAMES.iter().position(|n| *n == other) {
                Some(e) => &mut cols[e],
                None => {
                    return Err(err(
                        line,
                        format!("unknown column `{f}`; expected angle_deg, f11, f22, f12, f33, f34, f44"),
                    ))
                }
            },
        };
        if slot.is_some() {
            return Err(err(line, format!("column `{f}` appears twice")));
        }
        *slot = Some(i);
    }
    let angle = angle.ok_or_else(|| err(line, "the header has no angle_deg column"))?;
    if cols[0].is_none() {
        return Err(err(line, "the header has no f11 column"));
    }
    if (cols[1].is_some() || cols[4].is_some()) && cols[3].is_none() {
        return Err(err(line, "a table with f12 or f34 needs f33"));
    }
    Ok((angle, cols, fields.len()))
}

/// Fills in missing elements and checks (or repairs rounding in) the
/// realizability inequalities. `v` is in `NAMES` order.
fn complete(mut v: [f64; 6], cols: &[Option<usize>; 6], line: usize) -> Result<[f64; 6], CsvError> {
    let [f11, ..] = v;
    if f11 < 0.0 {
        return Err(err(line, format!("F11 must be >= 0, got {f11}")));
    }
    if cols[1].is_none() {
        v[1] = 0.0;
    }
    if cols[2].is_none() {
        v[2] = f11;
    }
    if cols[3].is_none() {
        v[3] = f11;
    }
    if cols[4].is_none() {
        v[4] = 0.0;
    }
    if cols[5].is_none() {
        v[5] = v[3];
    }
    let tol = ROUNDING * f11;
    for (e, name) in NAMES.iter().enumerate().skip(1) {
        if v[e].abs() > f11 + tol {
            return Err(err(line, format!("|{}| = {} exceeds F11 = {f11}", name.to_uppercase(), v[e].abs())));
        }
    }
    v[2] = v[2].clamp(-f11, f11);
    let [_, f12, f22, f33, f34, f44] = v;
    let lhs = (f11 + f22).powi(2) - 4.0 * f12 * f12;
    let rhs = (f33 + f44).powi(2) + 4.0 * f34 * f34;
    let spread = (f33 - f44).abs();
    if rhs > lhs + 4.0 * tol * f11 || spread > f11 - f22 + tol {
        return Err(err(
            line,
            format!("not a physical phase matrix (F11={f11}, F12={f12}, F22={f22}, F33={f33}, F34={f34}, F44={f44}): needs (F11+F22)^2 - 4F12^2 >= (F33+F44)^2 + 4F34^2 and |F33-F44| <= F11-F22"),
        ));
    }
    // Scale the polarization elements by c ≤ 1 until both hold.
    let mut c: f64 = 1.0;
    let denom = 4.0 * f12 * f12 + rhs;
    if denom > 0.0 && (f11 + f22).powi(2) < denom {
        c = c.min((f11 + f22) / denom.sqrt());
    }
    if spread > 0.0 && spread > f11 - f22 {
        c = c.min((f11 - f22).max(0.0) / spread);
    }
    if c < 1.0 {
        for e in [1, 3, 4, 5] {
            v[e] *= c;
        }
    }
    Ok(v)
}

/// The engine's view of a tabulated phase matrix.
#[derive(Debug, Clone)]
pub struct TabulatedPhaseFunction {
    table: PhaseTable,
    name: String,
}

impl TabulatedPhaseFunction {
    pub fn from_spec(spec: &TabulatedPhase) -> Result<Self, String> {
        let theta: Vec<f64> = spec.angles_deg.iter().map(|a| a.to_radians()).collect();
        let m: Vec<PhaseMatrix> = spec
            .elements
            .iter()
            .map(|e| PhaseMatrix { f11: e[0], f12: e[1], f22: e[2], f33: e[3], f34: e[4], f44: e[5] })
            .collect();
        let table = PhaseTable::new(&theta, &m).map_err(|e| e.to_string())?;
        Ok(Self { table, name: format!("tabulated({}, {} angles)", spec.file, spec.angles_deg.len()) })
    }
}

impl PhaseFunction for TabulatedPhaseFunction {
    /// True when the file's F12 is 0 at every angle (or not given).
    fn keeps_natural_light(&self) -> bool {
        self.table.f12_vanishes()
    }
    fn matrix(&self, cos_theta: f64) -> PhaseMatrix {
        self.table.matrix(cos_theta)
    }
    fn sample_cos_theta(&self, u: f64) -> f64 {
        self.table.cos_theta_at(u)
    }
    fn asymmetry(&self) -> f64 {
        self.table.asymmetry()
    }
    fn name(&self) -> String {
        self.name.clone()
    }
    fn table(&self) -> Option<&PhaseTable> {
        Some(&self.table)
    }
    fn cumulative(&self, cos_theta: f64) -> f64 {
        self.table.cumulative(cos_theta)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn headerless_two_and_seven_columns() {
        let t = parse("# comment\n0, 2\n90, 1\n180, 2\n", "a.csv").unwrap();
        assert_eq!(t.angles_deg, vec![0.0, 90.0, 180.0]);
        assert_eq!(t.elements[1], [1.0, 0.0, 1.0, 1.0, 0.0, 1.0]);
        // angle, F11, F22, F12, F33, F34, F44 → stored F11, F12, F22, F33, F34, F44.
        let t = parse("0,1,1,0,1,0,1\n90,1,1,-1,0,0,0\n180,1,1,0,-1,0,-1\n", "b.csv").unwrap();
        assert_eq!(t.elements[1], [1.0, -1.0, 1.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn header_in_any_order() {
        let t = parse("theta_deg,f12,f11,f33\n0,0,1,1\n180,0,1,-1\n", "c.csv").unwrap();
        assert_eq!(t.elements[1], [1.0, 0.0, 1.0, -1.0, 0.0, -1.0]);
    }

    #[test]
    fn errors_name_the_line() {
        let e = |s: &str| parse(s, "x.csv").unwrap_err();
        assert_eq!(e("0,1\n90,x\n180,1\n").line, 2);
        assert_eq!(e("0,1\n90,1\n80,1\n180,1\n").line, 3);
        assert!(e("1,1\n180,1\n").message.contains("first angle"));
        assert!(e("0,1\n170,1\n").message.contains("180"));
        assert!(e("0,1,2\n180,1,2\n").message.contains("columns"));
        assert!(e("angle_deg,f11,f12\n0,1,0\n180,1,0\n").message.contains("f33"));
        assert!(e("angle_deg,f11,f99\n").message.contains("unknown"));
        assert_eq!(e("angle_deg,f11,f12,f33\n0,1,0,1\n90,1,-0.8,0.8\n180,1,0,-1\n").line, 3);
        assert!(e("0,-1\n180,1\n").message.contains(">= 0"));
        assert!(e("# only comments\n").message.contains("no data"));
    }

    #[test]
    fn rounding_is_repaired() {
        // F12² + F33² slightly above F11² (printed to 3 digits).
        let t = parse("angle_deg,f11,f12,f33\n0,1,0,1\n90,1,-0.6,0.8004\n180,1,0,-1\n", "r.csv").unwrap();
        let [f11, f12, _, f33, f34, _] = t.elements[1];
        assert!(f12 * f12 + f33 * f33 + f34 * f34 <= f11 * f11 * (1.0 + 1e-12));
    }

    /// Only a table without F12 lets the engine drop the Stokes vector.
    #[test]
    fn natural_light_only_without_f12() {
        let natural = |csv: &str| TabulatedPhaseFunction::from_spec(&parse(csv, "n.csv").unwrap()).unwrap().keeps_natural_light();
        assert!(natural("0,2\n90,1\n180,2\n"));
        assert!(natural("angle_deg,f11,f12,f33\n0,1,0,1\n90,1,0,0.8\n180,1,0,-1\n"));
        assert!(!natural("angle_deg,f11,f12,f33\n0,1,0,1\n90,1,-0.6,0.8\n180,1,0,-1\n"));
        // F34 acts on U and V only, which natural light lacks.
        assert!(natural("angle_deg,f11,f33,f34\n0,1,1,0\n90,1,0.6,0.3\n180,1,-1,0\n"));
    }
}
