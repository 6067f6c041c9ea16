//! Reading TOML scene files into a validated [`Scene`].
//!
//! Parsing happens in two passes. First serde and the `toml` crate map the
//! text onto the raw schema in `scene::spec`, which rejects syntax errors,
//! unknown keys and wrong types with the position the parser reports. Then
//! `scene::validate` converts the raw values to SI units, fills in the
//! defaults and checks every physical and logical constraint, reporting the
//! line:column of the offending value and its dotted field path
//! (`cloud[1].extinction_per_m`). Nothing here panics on user input: every
//! failure is a [`SceneError`]. The format is documented in
//! `docs/scene-format.md`.

use super::error::line_column;
use super::read::{read_text, TextLimit};
pub(super) use super::rules::{Rule, FRACTION, NON_NEGATIVE, POSITIVE};
use super::rules::symbol_of;
use super::spec::{Opt, SceneSpec, S};
use super::{validate, Scene, SceneError};
use crate::numbers::fmt_num;
use glam::DVec3;
use std::ops::Range;
use std::path::{Path, PathBuf};

/// Largest scene file. The example scenes are under 8 KiB; the limit stops a
/// wrong path (a log, a disk image) from being read and parsed at length.
pub const MAX_SCENE_BYTES: u64 = 1 << 20;

const SCENE_LIMIT: TextLimit = TextLimit {
    what: "scene file",
    purpose: "a scene",
    why: "a scene is a short TOML text (the examples are under 8 KiB): is this the right file?",
    limit_bytes: MAX_SCENE_BYTES,
};

/// Reads and validates the scene file at `path`. The scene name defaults to
/// the file stem.
pub fn load_scene_file(path: &Path) -> std::result::Result<Scene, SceneError> {
    let text = read_text(path, SCENE_LIMIT).map_err(|source| SceneError::Io { file: path.to_path_buf(), source })?;
    parse(&text, path)
}

/// As [`load_scene_file`], also returning the text read (what a partial
/// result carries so that the merge needs no copy of the file).
pub fn load_scene_file_with_text(path: &Path) -> std::result::Result<(Scene, String), SceneError> {
    let text = read_text(path, SCENE_LIMIT).map_err(|source| SceneError::Io { file: path.to_path_buf(), source })?;
    let scene = parse(&text, path)?;
    Ok((scene, text))
}

/// Parses and validates scene-file `text`; `file_name` is used in error
/// messages and its stem is the default scene name.
pub fn parse_scene_str(text: &str, file_name: &str) -> std::result::Result<Scene, SceneError> {
    parse(text, Path::new(file_name))
}

fn parse(text: &str, file: &Path) -> std::result::Result<Scene, SceneError> {
    let ctx = Ctx { text, file };
    let spec: SceneSpec = toml::from_str(text).map_err(|e| super::syntax::describe(text, file, &e))?;
    let default_name = file
        .file_stem()
        .map_or_else(|| file.display().to_string(), |s| s.to_string_lossy().into_owned());
    let mut scene = validate::build_scene(&ctx, &spec, &default_name)?;
    scene.hash = scene.compute_hash();
    Ok(scene)
}

pub(super) type Result<T> = std::result::Result<T, SceneError>;
/// A byte range in the scene text.
pub(super) type Span = Range<usize>;

/// The text being parsed and its file name: everything an error needs.
pub(super) struct Ctx<'a> {
    pub text: &'a str,
    pub file: &'a Path,
}

impl Ctx<'_> {
    /// A validation error pointing at the start of `span`.
    pub fn err(&self, span: Span, field: &str, message: impl Into<String>) -> SceneError {
        let (line, column) = line_column(self.text, span.start);
        SceneError::Invalid {
            file: PathBuf::from(self.file),
            line,
            column,
            field: field.to_string(),
            message: message.into(),
        }
    }

    /// A finite number that satisfies `rule`.
    pub fn num(&self, v: &S<f64>, field: &str, rule: Rule) -> Result<f64> {
        let x = *v.get_ref();
        if rule.ok(x) {
            Ok(x)
        } else {
            Err(self.err(v.span(), field, out_of_range(field, rule, x)))
        }
    }

    /// Like [`Ctx::num`], with `default` when the key is absent.
    pub fn opt_num(&self, v: &Opt<f64>, field: &str, rule: Rule, default: f64) -> Result<f64> {
        v.as_ref().map_or(Ok(default), |v| self.num(v, field, rule))
    }

    /// A list of exactly `N` finite numbers, named `names` (`[x, y]`) in
    /// the message when the count is wrong.
    pub fn array<const N: usize>(&self, v: &S<Vec<f64>>, field: &str, names: &str) -> Result<[f64; N]> {
        let list = v.get_ref();
        let a: [f64; N] = list.as_slice().try_into().map_err(|_| {
            self.err(v.span(), field, format!("needs {N} numbers {names}, got {}", list.len()))
        })?;
        if let Some(c) = a.iter().find(|c| !c.is_finite()) {
            return Err(self.err(v.span(), field, format!("components must be finite, got {}", fmt_num(*c))));
        }
        Ok(a)
    }

    /// `[x, y]` with each component satisfying `rule`.
    pub fn vec2(&self, v: &S<Vec<f64>>, field: &str, rule: Rule) -> Result<[f64; 2]> {
        let a = self.array::<2>(v, field, "[x, y]")?;
        self.components(v, field, rule, &a, &["x", "y"])?;
        Ok(a)
    }

    /// A point `[x, y, z]` with each component satisfying `rule`.
    pub fn vec3(&self, v: &S<Vec<f64>>, field: &str, rule: Rule) -> Result<DVec3> {
        let a = self.array::<3>(v, field, "[x, y, z]")?;
        self.components(v, field, rule, &a, &["x", "y", "z"])?;
        Ok(DVec3::from_array(a))
    }

    fn components(&self, v: &S<Vec<f64>>, field: &str, rule: Rule, a: &[f64], names: &[&str]) -> Result<()> {
        match a.iter().zip(names).find(|(c, _)| !rule.ok(**c)) {
            Some((c, name)) => {
                let unit = symbol_of(field);
                let msg = format!("{name} must be {}, got {}", rule.describe(unit), fmt_num(*c));
                Err(self.err(v.span(), field, msg))
            }
            None => Ok(()),
        }
    }

    pub fn opt_vec3(&self, v: &Opt<Vec<f64>>, field: &str, rule: Rule, default: DVec3) -> Result<DVec3> {
        v.as_ref().map_or(Ok(default), |v| self.vec3(v, field, rule))
    }

    /// A direction: finite, non-zero, returned normalized. Only the
    /// direction counts, so the components are scaled before the length is
    /// taken (`[1e300, 0, 0]` must not overflow to an infinite length).
    pub fn unit(&self, v: &S<Vec<f64>>, field: &str) -> Result<DVec3> {
        let d = DVec3::from_array(self.array::<3>(v, field, "[x, y, z]")?);
        let largest = d.abs().max_element();
        let d = if largest > 0.0 { d / largest } else { d };
        let len = d.length();
        if len > 0.0 && len.is_finite() {
            Ok(d / len)
        } else {
            Err(self.err(v.span(), field, "must be a non-zero vector"))
        }
    }

    pub fn opt_unit(&self, v: &Opt<Vec<f64>>, field: &str, default: DVec3) -> Result<DVec3> {
        v.as_ref().map_or(Ok(default), |v| self.unit(v, field))
    }

    /// An integer in `lo..=hi`.
    pub fn int(&self, v: &S<i64>, field: &str, lo: i64, hi: i64) -> Result<i64> {
        let n = *v.get_ref();
        if (lo..=hi).contains(&n) {
            Ok(n)
        } else {
            Err(self.err(v.span(), field, format!("must be a whole number in {lo}..={hi}, got {n}")))
        }
    }

    /// Rejects the first present key in `keys`, which do not apply to `what`.
    pub fn reject(&self, prefix: &str, what: &str, keys: &[(&str, Option<Span>)]) -> Result<()> {
        match keys.iter().find_map(|(k, s)| s.clone().map(|s| (k, s))) {
            Some((key, span)) => Err(self.err(
                span,
                &format!("{prefix}.{key}"),
                format!("`{key}` does not apply to {what}"),
            )),
            None => Ok(()),
        }
    }

    /// Error for a key that `what` requires, pointed at the enclosing table.
    pub fn missing(&self, table: Span, prefix: &str, key: &str, what: &str) -> SceneError {
        self.err(table, &format!("{prefix}.{key}"), format!("{what} need `{key}`"))
    }

    /// Checks that exactly one of two mutually exclusive keys is present and
    /// says whether it is the first. When both are given, the error points at
    /// whichever comes later in the text, the redundant one.
    pub fn exactly_one(
        &self,
        table: Span,
        prefix: &str,
        (a, a_span): (&str, Option<Span>),
        (b, b_span): (&str, Option<Span>),
    ) -> Result<bool> {
        match (a_span, b_span) {
            (Some(_), None) => Ok(true),
            (None, Some(_)) => Ok(false),
            (None, None) => {
                Err(self.err(table, prefix, format!("needs exactly one of `{a}` or `{b}`")))
            }
            (Some(sa), Some(sb)) => {
                let (key, span) = if sb.start >= sa.start { (b, sb) } else { (a, sa) };
                Err(self.err(
                    span,
                    &format!("{prefix}.{key}"),
                    format!("give only one of `{a}` or `{b}`, not both"),
                ))
            }
        }
    }
}

/// "must be in [200, 20000] nm, got 1e308" for `x` outside `rule` in `field`.
pub(super) fn out_of_range(field: &str, rule: Rule, x: f64) -> String {
    format!("must be {}, got {}", rule.describe(symbol_of(field)), fmt_num(x))
}

/// The span of an optional value, for presence checks.
pub(super) fn span_of<T>(v: &Opt<T>) -> Option<Span> {
    v.as_ref().map(|s| s.span())
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"
[range]
background_m = 20.0
[[source]]
kind = "beam"
wavelength_nm = 532.0
pulse_energy_j = 1e-3
[camera]
aperture_diameter_m = 0.05
focal_length_mm = 50.0
pixels = 8
fov_mrad = 100.0
"#;

    #[test]
    fn minimal_scene_gets_defaults() {
        let s = parse_scene_str(MINIMAL, "dir/minimal.toml").expect("valid");
        assert_eq!(s.name, "minimal");
        assert_eq!(s.medium.name, "air");
        assert_eq!(s.time_bins.bins, 256);
        assert!((s.background.surface.albedo - 0.1).abs() < 1e-12);
        assert_eq!(s.sources.len(), 1);
        assert!(s.camera.focus_distance_m.is_infinite());
        assert!((s.camera.fov_rad() - 0.1).abs() < 1e-12);
        assert_eq!(s.camera.gate.width_s, s.time_bins.bin_width_s * 256.0);
        assert_eq!(s.hash, s.compute_hash());
    }

    #[test]
    fn pixel_pitch_from_fov_uses_image_distance() {
        let text = MINIMAL.replace("pixels = 8", "pixels = 8\nfocus_distance_m = 10.0");
        let s = parse_scene_str(&text, "f.toml").expect("valid");
        assert!((s.camera.fov_rad() - 0.1).abs() < 1e-12);
        assert!(s.camera.image_distance_m() > s.camera.focal_length_m);
    }

    #[test]
    fn infinite_focus_is_legal_toml() {
        let text = MINIMAL.replace("pixels = 8", "pixels = 8\nfocus_distance_m = inf");
        assert!(parse_scene_str(&text, "f.toml").is_ok());
    }

    #[test]
    fn nan_is_rejected() {
        let text = MINIMAL.replace("wavelength_nm = 532.0", "wavelength_nm = nan");
        let e = parse_scene_str(&text, "f.toml").unwrap_err();
        assert_eq!(e.field(), Some("source[0].wavelength_nm"));
    }

    #[test]
    fn extinction_mean_and_optical_depth_scale_profiles() {
        let cloud = "[[cloud]]\nstart_m = 2.0\nend_m = 12.0\nprofile = \"parabolic\"\noptical_depth = 3.0\n";
        let s = parse_scene_str(&format!("{MINIMAL}{cloud}"), "c.toml").expect("valid");
        let p = s.clouds[0].profile;
        assert!((p.optical_depth(10.0) - 3.0).abs() < 1e-12);
        assert!(p.sigma_per_m(0.0).abs() < 1e-12);
        let cloud = "[[cloud]]\nstart_m = 2.0\nend_m = 12.0\nprofile = \"linear\"\nstart_weight = 1.0\nend_weight = 3.0\nextinction_per_m = 0.5\n";
        let s = parse_scene_str(&format!("{MINIMAL}{cloud}"), "c.toml").expect("valid");
        let p = s.clouds[0].profile;
        assert!((p.optical_depth(10.0) / 10.0 - 0.5).abs() < 1e-12);
        assert!((p.sigma_per_m(10.0) / p.sigma_per_m(0.0) - 3.0).abs() < 1e-12);
    }

    /// serde_json writes non-finite floats as null: only the optional
    /// analyzer parts and an infinite focus distance may be null.
    fn assert_all_finite(v: &serde_json::Value, key: &str) {
        match v {
            serde_json::Value::Null => {
                assert!(matches!(key, "focus_distance_m" | "retarder" | "polarizer"), "{key}")
            }
            serde_json::Value::Array(a) => a.iter().for_each(|x| assert_all_finite(x, key)),
            serde_json::Value::Object(m) => m.iter().for_each(|(k, x)| assert_all_finite(x, k)),
            _ => {}
        }
    }

    /// Every number of every example scene, replaced by hostile values.
    #[test]
    fn hostile_numbers_never_panic() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes");
        let mut texts = vec![crate::scene::DEFAULT_SCENE_TOML.to_string(), MINIMAL.to_string()];
        for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            texts.extend(std::fs::read_to_string(entry.path()));
        }
        let is_num = |c: char| c.is_ascii_digit() || matches!(c, '.' | 'e' | 'E' | '+' | '-');
        for text in &texts {
            let mut i = 0;
            while let Some(start) = text[i..].find(|c: char| c.is_ascii_digit()).map(|k| k + i) {
                let end = text[start..].find(|c| !is_num(c)).map_or(text.len(), |k| k + start);
                for bad in ["0", "-1", "-1e300", "1e300", "nan", "inf", "-inf", "3", "0.5"] {
                    let mutated = format!("{}{bad}{}", &text[..start], &text[end..]);
                    if let Ok(scene) = parse_scene_str(&mutated, "m.toml") {
                        assert_all_finite(&serde_json::to_value(&scene).expect("json"), "");
                    }
                }
                i = end;
            }
        }
    }

    #[test]
    fn truncated_files_never_panic() {
        let text = crate::scene::DEFAULT_SCENE_TOML;
        for (i, _) in text.char_indices() {
            let _ = parse_scene_str(&text[..i], "t.toml");
        }
    }
}
