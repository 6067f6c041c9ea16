//! The feature table: `protocols/features.toml`, embedded at compile time and
//! parsed once, is the single source of truth for each feature's name, wire
//! id, type, unit, range and access. The codec checks values against it, the
//! server resolves the features it implements through it, the client looks
//! names up in it, and [`markdown_table`] renders the table that
//! `protocols/ugcp.md` contains.

use super::message::Value;
use serde::Deserialize;
use std::collections::HashMap;
use std::fmt::Write as _;
use std::sync::OnceLock;

/// Text of `protocols/features.toml`.
pub const FEATURES_TOML: &str = include_str!("../../protocols/features.toml");

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Deserialize)]
pub enum FeatureType {
    Integer,
    Float,
    Boolean,
    Enumeration,
    String,
    Command,
}

impl FeatureType {
    pub fn name(self) -> &'static str {
        match self {
            FeatureType::Integer => "Integer",
            FeatureType::Float => "Float",
            FeatureType::Boolean => "Boolean",
            FeatureType::Enumeration => "Enumeration",
            FeatureType::String => "String",
            FeatureType::Command => "Command",
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
pub enum Access {
    RO,
    RW,
    WO,
}

impl Access {
    pub fn readable(self) -> bool {
        matches!(self, Access::RO | Access::RW)
    }
    pub fn writable(self) -> bool {
        matches!(self, Access::RW | Access::WO)
    }
    pub fn name(self) -> &'static str {
        match self {
            Access::RO => "RO",
            Access::RW => "RW",
            Access::WO => "WO",
        }
    }
}

#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnumEntry {
    pub name: String,
    pub value: u32,
}

#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum Bound {
    Int(i64),
    Float(f64),
}

impl Bound {
    pub fn as_f64(&self) -> f64 {
        match *self {
            Bound::Int(i) => i as f64,
            Bound::Float(f) => f,
        }
    }
    pub fn as_i64(&self) -> i64 {
        match *self {
            Bound::Int(i) => i,
            Bound::Float(f) => f as i64,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum DefaultValue {
    Bool(bool),
    Int(i64),
    Float(f64),
    Text(String),
}

#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Feature {
    pub name: String,
    pub id: u16,
    #[serde(rename = "type")]
    pub ty: FeatureType,
    pub access: Access,
    pub unit: String,
    pub min: Option<Bound>,
    pub max: Option<Bound>,
    pub default: Option<DefaultValue>,
    #[serde(default)]
    pub entries: Vec<EnumEntry>,
    pub sfnc: bool,
    pub description: String,
}

/// Why a value does not fit a feature.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ValueError {
    #[error("{feature} takes a {expected} value, got {got}")]
    WrongType { feature: String, expected: &'static str, got: &'static str },
    #[error("{feature} = {value} is outside [{min}, {max}]")]
    OutOfRange { feature: String, value: String, min: String, max: String },
    /// `entries` lists the valid names, so that the user need not look them up.
    #[error("{feature} has no entry {value} (entries: {entries})")]
    NoSuchEntry { feature: String, value: String, entries: String },
    /// A command executed that is not one; names the way to write it instead.
    #[error("{feature} is {article} {ty} feature, not a command: use `{instead}`")]
    NotACommand { feature: String, article: &'static str, ty: &'static str, instead: String },
    #[error("`{text}` is not a valid {expected} for {feature}")]
    Parse { feature: String, expected: &'static str, text: String },
}

impl Feature {
    /// Range of an Integer feature (type range where the table gives none).
    pub fn int_range(&self) -> (i64, i64) {
        (self.min.as_ref().map_or(i64::MIN, Bound::as_i64), self.max.as_ref().map_or(i64::MAX, Bound::as_i64))
    }

    /// Range of a Float feature.
    pub fn float_range(&self) -> (f64, f64) {
        (self.min.as_ref().map_or(f64::MIN, Bound::as_f64), self.max.as_ref().map_or(f64::MAX, Bound::as_f64))
    }

    pub fn entry_by_name(&self, name: &str) -> Option<&EnumEntry> {
        self.entries.iter().find(|e| e.name == name)
    }

    pub fn entry_by_value(&self, value: u32) -> Option<&EnumEntry> {
        self.entries.iter().find(|e| e.value == value)
    }

    /// The entry a person meant: the exact name, else the one name equal to
    /// `text` ignoring case, `_`, `-` and spaces, with or without the vendor
    /// `Und` prefix (`Float32` and `float32` find `UndFloat32`, `mono16`
    /// finds `Mono16`, `coord3d-c16` finds `Coord3D_C16`). None when no entry
    /// or more than one matches, so that a guess is never silently wrong.
    pub fn entry_by_user_name(&self, text: &str) -> Option<&EnumEntry> {
        if let Some(e) = self.entry_by_name(text) {
            return Some(e);
        }
        let fold = |s: &str| -> String { s.chars().filter(|c| !matches!(c, '_' | '-' | ' ')).flat_map(char::to_lowercase).collect() };
        let want = fold(text);
        let mut found = self.entries.iter().filter(|e| {
            let have = fold(&e.name);
            have == want || have.strip_prefix("und") == Some(want.as_str())
        });
        match (found.next(), found.next()) {
            (Some(e), None) => Some(e),
            _ => None,
        }
    }

    /// The entry names, comma-separated (for error messages).
    pub fn entry_names(&self) -> String {
        self.entries.iter().map(|e| e.name.as_str()).collect::<Vec<_>>().join(", ")
    }

    fn no_such_entry(&self, value: String) -> ValueError {
        ValueError::NoSuchEntry { feature: self.name.clone(), value, entries: self.entry_names() }
    }

    /// Refusal of executing this feature when it is not a command.
    pub fn not_a_command(&self) -> ValueError {
        let ty = self.ty.name();
        let article = if ty.starts_with(['A', 'E', 'I', 'O', 'U']) { "an" } else { "a" };
        // A read-only feature cannot be set; point at what can be done with it.
        let instead = if self.access.writable() { format!("set {} VALUE", self.name) } else { format!("get {}", self.name) };
        ValueError::NotACommand { feature: self.name.clone(), article, ty, instead }
    }

    /// Checks type and range of a value written to this feature.
    pub fn check(&self, value: &Value<'_>) -> Result<(), ValueError> {
        let wrong = |got| ValueError::WrongType { feature: self.name.clone(), expected: self.ty.name(), got };
        match (self.ty, value) {
            (FeatureType::Integer, Value::Integer(v)) => {
                let (lo, hi) = self.int_range();
                if *v < lo || *v > hi {
                    return Err(ValueError::OutOfRange {
                        feature: self.name.clone(),
                        value: v.to_string(),
                        min: lo.to_string(),
                        max: hi.to_string(),
                    });
                }
                Ok(())
            }
            (FeatureType::Float, Value::Float(v)) => {
                let (lo, hi) = self.float_range();
                if !v.is_finite() || *v < lo || *v > hi {
                    return Err(ValueError::OutOfRange {
                        feature: self.name.clone(),
                        value: v.to_string(),
                        min: lo.to_string(),
                        max: hi.to_string(),
                    });
                }
                Ok(())
            }
            (FeatureType::Boolean, Value::Boolean(_)) | (FeatureType::String, Value::String(_)) => Ok(()),
            (FeatureType::Enumeration, Value::Enumeration(v)) => match self.entry_by_value(*v) {
                Some(_) => Ok(()),
                None => Err(self.no_such_entry(format!("{v:#x}"))),
            },
            (_, v) => Err(wrong(v.type_name())),
        }
    }

    /// Parses a value from text as a person types it: integers (with `_`,
    /// `0x`, or a trailing unit-free exponent like `9e3`), floats, `true` /
    /// `false` / `1` / `0`, enumeration entry names as [`entry_by_user_name`]
    /// finds them (or numeric codes).
    ///
    /// [`entry_by_user_name`]: Feature::entry_by_user_name
    pub fn parse_value<'a>(&self, text: &'a str) -> Result<Value<'a>, ValueError> {
        let bad = |expected| ValueError::Parse { feature: self.name.clone(), expected, text: text.to_string() };
        let t = text.trim();
        let cleaned: String = t.chars().filter(|&c| c != '_').collect();
        let v = match self.ty {
            FeatureType::Integer => {
                let parsed = if let Some(hex) = cleaned.strip_prefix("0x") {
                    i64::from_str_radix(hex, 16).ok()
                } else {
                    cleaned.parse::<i64>().ok().or_else(|| {
                        cleaned.parse::<f64>().ok().filter(|x| x.fract() == 0.0 && x.abs() < 9.2e18).map(|x| x as i64)
                    })
                };
                Value::Integer(parsed.ok_or_else(|| bad("integer"))?)
            }
            FeatureType::Float => Value::Float(cleaned.parse::<f64>().map_err(|_| bad("number"))?),
            FeatureType::Boolean => match t.to_ascii_lowercase().as_str() {
                "true" | "1" | "on" => Value::Boolean(true),
                "false" | "0" | "off" => Value::Boolean(false),
                _ => return Err(bad("boolean")),
            },
            FeatureType::Enumeration => match self.entry_by_user_name(t) {
                Some(e) => Value::Enumeration(e.value),
                None => match cleaned.parse::<u32>() {
                    Ok(v) => Value::Enumeration(v),
                    Err(_) => return Err(self.no_such_entry(t.to_string())),
                },
            },
            FeatureType::String => Value::String(text),
            FeatureType::Command => return Err(bad("value (commands take none)")),
        };
        self.check(&v)?;
        Ok(v)
    }

    /// Formats a value for people with the feature's unit (`9000 ps`, `Mono16`).
    pub fn format_with_unit(&self, value: &Value<'_>) -> String {
        let s = self.format_value(value);
        if self.unit.is_empty() {
            s
        } else {
            format!("{s} {}", self.unit)
        }
    }

    /// Formats a value for people (enumerations by entry name).
    pub fn format_value(&self, value: &Value<'_>) -> String {
        match value {
            Value::Enumeration(v) => match self.entry_by_value(*v) {
                Some(e) => e.name.clone(),
                None => format!("{v:#x}"),
            },
            other => other.to_string(),
        }
    }
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProtocolInfo {
    pub name: String,
    pub short_name: String,
    pub version_major: u8,
    pub version_minor: u8,
    pub timestamp_frequency_hz: u64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TableFile {
    protocol: ProtocolInfo,
    feature: Vec<Feature>,
}

/// The parsed, validated feature table.
#[derive(Debug)]
pub struct FeatureTable {
    pub protocol: ProtocolInfo,
    pub features: Vec<Feature>,
    by_name: HashMap<String, usize>,
    by_id: HashMap<u16, usize>,
}

#[derive(Debug, thiserror::Error)]
pub enum TableError {
    #[error("feature table does not parse: {0}")]
    Toml(#[from] toml::de::Error),
    #[error("feature table: {0}")]
    Invalid(String),
}

impl FeatureTable {
    /// Parses and validates a table (unique names and ids, entries only on
    /// enumerations, ranges only on numbers, commands write-only).
    pub fn parse(text: &str) -> Result<FeatureTable, TableError> {
        let file: TableFile = toml::from_str(text)?;
        let mut by_name = HashMap::new();
        let mut by_id = HashMap::new();
        for (i, f) in file.feature.iter().enumerate() {
            let bad = |m: &str| Err(TableError::Invalid(format!("{}: {m}", f.name)));
            if by_name.insert(f.name.clone(), i).is_some() {
                return bad("duplicate name");
            }
            if by_id.insert(f.id, i).is_some() {
                return bad("duplicate id");
            }
            if (f.ty == FeatureType::Enumeration) == f.entries.is_empty() {
                return bad("entries belong to (and only to) enumerations");
            }
            if (f.min.is_some() || f.max.is_some()) && !matches!(f.ty, FeatureType::Integer | FeatureType::Float) {
                return bad("min/max only on Integer and Float");
            }
            if (f.ty == FeatureType::Command) != (f.access == Access::WO) {
                return bad("commands are WO and only commands are WO");
            }
            if f.ty == FeatureType::Integer && f.int_range().0 > f.int_range().1
                || f.ty == FeatureType::Float && f.float_range().0 > f.float_range().1
            {
                return bad("min > max");
            }
            if !f.sfnc && !f.name.starts_with("Und") {
                return bad("vendor features carry the `Und` prefix");
            }
        }
        Ok(FeatureTable { protocol: file.protocol, features: file.feature, by_name, by_id })
    }

    pub fn by_name(&self, name: &str) -> Option<&Feature> {
        self.by_name.get(name).map(|&i| &self.features[i])
    }

    pub fn by_id(&self, id: u16) -> Option<&Feature> {
        self.by_id.get(&id).map(|&i| &self.features[i])
    }

    /// Id of a feature the code relies on; panics if the table lacks it
    /// (the table is embedded, so a test catches that).
    pub fn id(&self, name: &str) -> u16 {
        match self.by_name(name) {
            Some(f) => f.id,
            None => panic!("feature {name} missing from protocols/features.toml"),
        }
    }

    /// 32-bit digest of the table text, reported by Identify so that a client
    /// can tell whether it was built from the same table.
    pub fn digest(&self) -> u32 {
        super::framing::CRC32C.checksum(FEATURES_TOML.as_bytes())
    }
}

/// The embedded table, parsed on first use.
pub fn table() -> &'static FeatureTable {
    static TABLE: OnceLock<FeatureTable> = OnceLock::new();
    TABLE.get_or_init(|| FeatureTable::parse(FEATURES_TOML).expect("protocols/features.toml is valid"))
}

fn fmt_bound(f: &Feature, b: &Option<Bound>) -> String {
    match (f.ty, b) {
        (_, None) => String::new(),
        (FeatureType::Float, Some(b)) => {
            let x = b.as_f64();
            if x.fract() == 0.0 {
                format!("{x:.1}")
            } else {
                format!("{x}")
            }
        }
        (_, Some(b)) => b.as_i64().to_string(),
    }
}

/// The feature table as Markdown, exactly as `protocols/ugcp.md` holds it
/// between its `<!-- BEGIN FEATURES -->` and `<!-- END FEATURES -->` marks.
pub fn markdown_table(t: &FeatureTable) -> String {
    let mut s = String::new();
    s.push_str("| Name | Id | Type | Access | Unit | Min | Max | SFNC | Description |\n");
    s.push_str("|---|---|---|---|---|---|---|---|---|\n");
    for f in &t.features {
        let mut desc = f.description.clone();
        if !f.entries.is_empty() {
            let e: Vec<String> = f.entries.iter().map(|e| format!("`{}` = 0x{:08X}", e.name, e.value)).collect();
            let _ = write!(desc, " Entries: {}.", e.join(", "));
        }
        let _ = writeln!(
            s,
            "| `{}` | 0x{:04X} | {} | {} | {} | {} | {} | {} | {} |",
            f.name,
            f.id,
            f.ty.name(),
            f.access.name(),
            f.unit,
            fmt_bound(f, &f.min),
            fmt_bound(f, &f.max),
            if f.sfnc { "yes" } else { "vendor" },
            desc.replace('|', "\\|"),
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_table_is_valid() {
        let t = table();
        assert!(t.features.len() > 30);
        assert_eq!(t.by_name("Width").unwrap().id, 0x0010);
        assert_eq!(t.by_id(0x0012).unwrap().name, "PixelFormat");
    }

    #[test]
    fn values_are_checked() {
        let t = table();
        let rate = t.by_name("AcquisitionFrameRate").unwrap();
        assert!(rate.check(&Value::Float(10.0)).is_ok());
        assert!(matches!(rate.check(&Value::Float(1e9)), Err(ValueError::OutOfRange { .. })));
        assert!(matches!(rate.check(&Value::Float(f64::NAN)), Err(ValueError::OutOfRange { .. })));
        assert!(matches!(rate.check(&Value::Integer(1)), Err(ValueError::WrongType { .. })));
        let pf = t.by_name("PixelFormat").unwrap();
        assert_eq!(pf.parse_value("Mono8").unwrap(), Value::Enumeration(0x0108_0001));
        let e = pf.parse_value("Mono7").unwrap_err();
        assert_eq!(
            e.to_string(),
            "PixelFormat has no entry Mono7 (entries: Mono8, Mono12, Mono16, Coord3D_C16, UndFloat32)"
        );
        // The names a person types: case, separators and the vendor prefix do not matter.
        for (typed, entry) in [("Float32", "UndFloat32"), ("float32", "UndFloat32"), ("mono16", "Mono16"), ("MONO12", "Mono12"),
            ("Coord3D_C16", "Coord3D_C16"), ("coord3d-c16", "Coord3D_C16"), ("undfloat32", "UndFloat32")]
        {
            let want = pf.entry_by_name(entry).unwrap().value;
            assert_eq!(pf.parse_value(typed).unwrap(), Value::Enumeration(want), "{typed}");
        }
        assert!(matches!(pf.parse_value("Mono"), Err(ValueError::NoSuchEntry { .. })));
        assert!(matches!(pf.check(&Value::Enumeration(7)), Err(ValueError::NoSuchEntry { ref entries, .. }) if entries.contains("Mono8")));
        let d = t.by_name("UndGateDelay").unwrap();
        assert_eq!(d.parse_value("9_000").unwrap(), Value::Integer(9000));
        assert_eq!(d.parse_value("9e3").unwrap(), Value::Integer(9000));
        assert!(d.parse_value("-1").is_err());
        assert_eq!(d.not_a_command().to_string(), "UndGateDelay is an Integer feature, not a command: use `set UndGateDelay VALUE`");
        assert_eq!(t.by_name("PayloadSize").unwrap().not_a_command().to_string(), "PayloadSize is an Integer feature, not a command: use `get PayloadSize`");
    }

    #[test]
    fn invalid_tables_are_refused() {
        let head = "[protocol]\nname='x'\nshort_name='x'\nversion_major=1\nversion_minor=0\ntimestamp_frequency_hz=1\n";
        let dup = format!("{head}[[feature]]\nname='Width'\nid=1\ntype='Integer'\naccess='RO'\nunit=''\nsfnc=true\ndescription=''\n[[feature]]\nname='Height'\nid=1\ntype='Integer'\naccess='RO'\nunit=''\nsfnc=true\ndescription=''\n");
        assert!(FeatureTable::parse(&dup).is_err());
        let vendor = format!("{head}[[feature]]\nname='GateDelay'\nid=1\ntype='Integer'\naccess='RO'\nunit=''\nsfnc=false\ndescription=''\n");
        assert!(FeatureTable::parse(&vendor).is_err());
    }
}
