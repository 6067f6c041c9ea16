//! The GenICam XML of the GigE Vision device against the feature table:
//! it is well-formed XML (a small checking parser below, no XML crate),
//! every feature is there as the GenApi node of its type over the register
//! of the register map, the categories list everything, text survives
//! escaping; and Aravis, a GenApi implementation that is not ours, loads it
//! and agrees (`tools/genicam_check.py`; skipped, saying why, where Aravis
//! is not installed, unless `UNDIQUE_REQUIRE_ARAVIS=1`).

use std::collections::{HashMap, HashSet};
use std::process::Command;
use undique::protocol::features::{FeatureTable, FeatureType};
use undique::protocol::gige::genicam::{self, register_name};
use undique::protocol::gige::regmap;
use undique::protocol::table;

// --- A small well-formedness checking parser ---------------------------------

#[derive(Debug, Default)]
struct Element {
    tag: String,
    attrs: Vec<(String, String)>,
    children: Vec<Element>,
    text: String,
}

impl Element {
    fn attr(&self, name: &str) -> Option<&str> {
        self.attrs.iter().find(|(k, _)| k == name).map(|(_, v)| v.as_str())
    }
    fn child(&self, tag: &str) -> Option<&Element> {
        self.children.iter().find(|c| c.tag == tag)
    }
    fn child_text(&self, tag: &str) -> Option<&str> {
        self.child(tag).map(|c| c.text.as_str())
    }
}

struct Parser<'a> {
    s: &'a str,
    pos: usize,
}

impl<'a> Parser<'a> {
    fn rest(&self) -> &'a str {
        &self.s[self.pos..]
    }
    fn err<T>(&self, what: &str) -> Result<T, String> {
        let line = self.s[..self.pos].matches('\n').count() + 1;
        Err(format!("line {line}: {what}"))
    }
    fn skip_ws(&mut self) {
        let n = self.rest().len() - self.rest().trim_start_matches([' ', '\t', '\r', '\n']).len();
        self.pos += n;
    }
    fn skip_past(&mut self, end: &str) -> Result<&'a str, String> {
        match self.rest().find(end) {
            Some(i) => {
                let body = &self.rest()[..i];
                self.pos += i + end.len();
                Ok(body)
            }
            None => self.err(&format!("no closing {end}")),
        }
    }
    /// Comments and whitespace between markup.
    fn skip_misc(&mut self) -> Result<(), String> {
        loop {
            self.skip_ws();
            if self.rest().starts_with("<!--") {
                self.pos += 4;
                let body = self.skip_past("-->")?;
                if body.contains("--") {
                    return self.err("`--` inside a comment");
                }
            } else {
                return Ok(());
            }
        }
    }
    fn name(&mut self) -> Result<String, String> {
        let r = self.rest();
        let n = r.find(|c: char| !(c.is_ascii_alphanumeric() || "_:.-".contains(c))).unwrap_or(r.len());
        if n == 0 || !r.starts_with(|c: char| c.is_ascii_alphabetic() || c == '_' || c == ':') {
            return self.err("expected a name");
        }
        self.pos += n;
        Ok(r[..n].to_string())
    }
    /// Character data with its entity references resolved.
    fn decode(&self, raw: &str) -> Result<String, String> {
        let mut out = String::new();
        let mut rest = raw;
        while let Some(i) = rest.find('&') {
            out.push_str(&rest[..i]);
            let end = match rest[i..].find(';') {
                Some(e) => i + e,
                None => return self.err("`&` without `;`"),
            };
            let c = match &rest[i + 1..end] {
                "amp" => '&',
                "lt" => '<',
                "gt" => '>',
                "quot" => '"',
                "apos" => '\'',
                r => {
                    let code = r
                        .strip_prefix("#x")
                        .map(|h| u32::from_str_radix(h, 16))
                        .or_else(|| r.strip_prefix('#').map(str::parse::<u32>));
                    match code.and_then(Result::ok).and_then(char::from_u32) {
                        Some(c) => c,
                        None => return self.err(&format!("unknown entity &{r};")),
                    }
                }
            };
            out.push(c);
            rest = &rest[end + 1..];
        }
        out.push_str(rest);
        if out.chars().any(|c| c < ' ' && !"\t\r\n".contains(c)) {
            return self.err("control character in text");
        }
        Ok(out)
    }
    fn element(&mut self) -> Result<Element, String> {
        if !self.rest().starts_with('<') {
            return self.err("expected `<`");
        }
        self.pos += 1;
        let mut el = Element { tag: self.name()?, ..Default::default() };
        loop {
            let before = self.pos;
            self.skip_ws();
            if self.rest().starts_with("/>") {
                self.pos += 2;
                return Ok(el);
            }
            if self.rest().starts_with('>') {
                self.pos += 1;
                break;
            }
            if self.pos == before {
                return self.err("expected whitespace before an attribute");
            }
            let key = self.name()?;
            self.skip_ws();
            if !self.rest().starts_with('=') {
                return self.err("expected `=`");
            }
            self.pos += 1;
            self.skip_ws();
            let quote = match self.rest().chars().next() {
                Some(q @ ('"' | '\'')) => q,
                _ => return self.err("expected a quoted value"),
            };
            self.pos += 1;
            let raw = self.skip_past(&quote.to_string())?;
            if raw.contains('<') {
                return self.err("`<` in an attribute value");
            }
            if el.attr(&key).is_some() {
                return self.err(&format!("attribute {key} twice"));
            }
            let value = self.decode(raw)?;
            el.attrs.push((key, value));
        }
        loop {
            let i = match self.rest().find('<') {
                Some(i) => i,
                None => return self.err(&format!("<{}> is not closed", el.tag)),
            };
            let raw = &self.rest()[..i];
            if raw.contains("]]>") {
                return self.err("`]]>` in text");
            }
            el.text.push_str(&self.decode(raw)?);
            self.pos += i;
            if self.rest().starts_with("<!--") {
                self.skip_misc()?;
            } else if self.rest().starts_with("</") {
                self.pos += 2;
                let end = self.name()?;
                self.skip_ws();
                if end != el.tag || !self.rest().starts_with('>') {
                    return self.err(&format!("</{end}> closes <{}>", el.tag));
                }
                self.pos += 1;
                return Ok(el);
            } else {
                el.children.push(self.element()?);
            }
        }
    }
}

/// Parses a whole document: prolog, one root element, nothing after it.
fn parse_xml(s: &str) -> Result<Element, String> {
    let mut p = Parser { s, pos: 0 };
    if p.rest().starts_with("<?xml") {
        p.skip_past("?>")?;
    }
    p.skip_misc()?;
    let root = p.element()?;
    p.skip_misc()?;
    if !p.rest().is_empty() {
        return p.err("content after the root element");
    }
    Ok(root)
}

#[test]
fn the_checking_parser_refuses_broken_xml() {
    assert!(parse_xml("<a><b>x</b></a>").is_ok());
    for bad in
        ["<a><b></a>", "<a>x &y</a>", "<a>1 < 2</a>", "<a x='1' x='2'/>", "<a/><b/>", "<a", "<a x=1/>", "<a>\u{1}</a>"]
    {
        assert!(parse_xml(bad).is_err(), "{bad}");
    }
}

// --- The XML against the table -------------------------------------------------

fn nodes_by_name(root: &Element) -> HashMap<&str, &Element> {
    root.children.iter().filter_map(|e| e.attr("Name").map(|n| (n, e))).collect()
}

fn hex(text: &str) -> Option<u32> {
    u32::from_str_radix(text.strip_prefix("0x")?, 16).ok()
}

#[test]
fn every_feature_is_its_node_over_its_register() {
    let xml = genicam::genicam_xml().expect("the embedded table renders");
    let root = parse_xml(xml).unwrap_or_else(|e| panic!("not well-formed: {e}"));
    assert_eq!(root.tag, "RegisterDescription");
    assert_eq!(root.attr("xmlns"), Some("http://www.genicam.org/GenApi/Version_1_1"));
    for (k, v) in
        [("SchemaMajorVersion", "1"), ("SchemaMinorVersion", "1"), ("ModelName", "UQ1"), ("StandardNameSpace", "GEV")]
    {
        assert_eq!(root.attr(k), Some(v), "{k}");
    }
    let nodes = nodes_by_name(&root);
    assert_eq!(nodes.len(), root.children.len(), "every node has a unique Name");
    assert_eq!(nodes.get(genicam::PORT).map(|p| p.tag.as_str()), Some("Port"));

    for f in &table().features {
        let node = nodes.get(f.name.as_str()).unwrap_or_else(|| panic!("{} missing", f.name));
        let want_tag = match f.ty {
            FeatureType::Integer => "Integer",
            FeatureType::Float => "Float",
            FeatureType::Boolean => "Boolean",
            FeatureType::Enumeration => "Enumeration",
            FeatureType::Command => "Command",
            FeatureType::String => "StringReg",
        };
        assert_eq!(node.tag, want_tag, "{}", f.name);
        assert_eq!(node.child_text("ToolTip"), Some(f.description.as_str()), "{}", f.name);
        let reg = if f.ty == FeatureType::String {
            *node
        } else {
            let p = node.child_text("pValue").unwrap_or_else(|| panic!("{}: no pValue", f.name));
            assert_eq!(p, register_name(&f.name));
            nodes.get(p).unwrap_or_else(|| panic!("{}: pValue {p} names no node", f.name))
        };
        let want_reg = match f.ty {
            FeatureType::Float => "FloatReg",
            FeatureType::String => "StringReg",
            _ => "IntReg",
        };
        assert_eq!(reg.tag, want_reg, "{}", f.name);
        let address = reg.child_text("Address").and_then(hex);
        assert_eq!(address, Some(regmap::feature_address(f.id)), "{}: Address in 0x hex", f.name);
        assert_eq!(reg.child_text("Length"), Some(regmap::register_len(f.ty).to_string().as_str()), "{}", f.name);
        assert_eq!(reg.child_text("AccessMode"), Some(f.access.name()), "{}", f.name);
        assert_eq!(reg.child_text("pPort"), Some(genicam::PORT), "{}", f.name);
        if f.ty != FeatureType::String {
            assert_eq!(reg.child_text("Endianess"), Some("BigEndian"), "{}", f.name);
        }
        match f.ty {
            FeatureType::Integer => {
                let (lo, hi) = f.int_range();
                assert_eq!(reg.child_text("Sign"), Some("Signed"));
                assert_eq!(node.child_text("Min"), Some(lo.to_string().as_str()), "{}", f.name);
                assert_eq!(node.child_text("Max"), Some(hi.to_string().as_str()), "{}", f.name);
                assert_eq!(node.child_text("Unit").unwrap_or(""), f.unit, "{}", f.name);
            }
            FeatureType::Float => {
                let (lo, hi) = f.float_range();
                let num = |t: &str| node.child_text(t).and_then(|x| x.parse::<f64>().ok());
                assert_eq!((num("Min"), num("Max")), (Some(lo), Some(hi)), "{}", f.name);
                assert_eq!(node.child_text("Unit").unwrap_or(""), f.unit, "{}", f.name);
            }
            FeatureType::Boolean => {
                assert_eq!((node.child_text("OnValue"), node.child_text("OffValue")), (Some("1"), Some("0")));
            }
            FeatureType::Enumeration => {
                let got: Vec<(&str, u32)> = node
                    .children
                    .iter()
                    .filter(|c| c.tag == "EnumEntry")
                    .map(|e| {
                        let v = e.child_text("Value").unwrap_or("");
                        (e.attr("Name").unwrap_or(""), hex(v).or_else(|| v.parse().ok()).unwrap_or(u32::MAX))
                    })
                    .collect();
                let want: Vec<(&str, u32)> = f.entries.iter().map(|e| (e.name.as_str(), e.value)).collect();
                assert_eq!(got, want, "{}", f.name);
            }
            FeatureType::Command => assert_eq!(node.child_text("CommandValue"), Some("1")),
            FeatureType::String => {}
        }
    }
}

#[test]
fn categories_under_root_list_every_feature_once() {
    let xml = genicam::genicam_xml().unwrap();
    let root = parse_xml(xml).unwrap();
    let nodes = nodes_by_name(&root);
    let category = |name: &str| nodes.get(name).filter(|c| c.tag == "Category").copied();
    let mut listed = Vec::new();
    let top = category("Root").expect("Root category");
    for sub in top.children.iter().filter(|c| c.tag == "pFeature") {
        let cat = category(&sub.text).unwrap_or_else(|| panic!("{} is not a category", sub.text));
        listed.extend(cat.children.iter().filter(|c| c.tag == "pFeature").map(|c| c.text.clone()));
    }
    let unique: HashSet<&String> = listed.iter().collect();
    assert_eq!(unique.len(), listed.len(), "a feature in two categories");
    for f in &table().features {
        assert!(unique.contains(&f.name), "{} in no category", f.name);
    }
    for name in ["GevSCPSPacketSize", "GevCCP", "GevTimestampTickFrequency", "GevHeartbeatTimeout", "TLParamsLocked"] {
        assert!(unique.contains(&name.to_string()), "{name} in no category");
        assert!(table().by_name(name).is_none(), "{name} is also a table feature");
    }
    for name in &listed {
        assert!(nodes.contains_key(name.as_str()), "category lists {name}, which is no node");
    }
}

#[test]
fn transport_nodes_sit_on_the_bootstrap_registers() {
    let xml = genicam::genicam_xml().unwrap();
    let root = parse_xml(xml).unwrap();
    let nodes = nodes_by_name(&root);
    for (name, tag, address, len) in [
        ("GevSCPSPacketSize", "MaskedIntReg", regmap::SCPS0, 4),
        ("GevSCPHostPort", "MaskedIntReg", regmap::SCP0, 4),
        ("GevSCPD", "IntReg", regmap::SCPD0, 4),
        ("GevSCDA", "IntReg", regmap::SCDA0, 4),
        ("GevHeartbeatTimeout", "IntReg", regmap::HEARTBEAT_TIMEOUT, 4),
        ("GevCCP", "IntReg", regmap::CCP, 4),
        ("GevTimestampTickFrequency", "IntReg", regmap::TIMESTAMP_TICK_FREQUENCY_HIGH, 8),
        ("TLParamsLocked", "IntReg", regmap::TL_PARAMS_LOCKED, 4),
    ] {
        let reg = nodes[register_name(name).as_str()];
        assert_eq!(reg.tag, tag, "{name}");
        assert_eq!(reg.child_text("Address").and_then(hex), Some(address), "{name}");
        assert_eq!(reg.child_text("Length"), Some(len.to_string().as_str()), "{name}");
    }
    let size = nodes["GevSCPSPacketSize"];
    assert_eq!((size.child_text("Min"), size.child_text("Max")), (Some("576"), Some("9000")));
    // Bits 15..0 of a big-endian register, in GenICam's numbering.
    let reg = nodes["GevSCPSPacketSizeReg"];
    assert_eq!((reg.child_text("LSB"), reg.child_text("MSB")), (Some("31"), Some("16")));
}

#[test]
fn awkward_text_survives_escaping() {
    let desc = r#"Gate < 5 & width > 2 \"ps\" 'q'"#;
    let toml = format!(
        "[protocol]\nname='A & B <x>'\nshort_name='x'\nversion_major=1\nversion_minor=0\ntimestamp_frequency_hz=1\n\
         [[feature]]\nname='UndOdd'\nid=3\ntype='Float'\naccess='RW'\nunit='\"<&>\"'\nsfnc=false\ndescription=\"{desc}\"\n"
    );
    let t = FeatureTable::parse(&toml).unwrap();
    let xml = genicam::render(&t).unwrap();
    let root = parse_xml(&xml).unwrap_or_else(|e| panic!("not well-formed: {e}\n{xml}"));
    let nodes = nodes_by_name(&root);
    let node = nodes["UndOdd"];
    assert_eq!(node.child_text("ToolTip"), Some(r#"Gate < 5 & width > 2 "ps" 'q'"#));
    assert_eq!(node.child_text("Unit"), Some("\"<&>\""));
    assert!(root.attr("ToolTip").is_some_and(|t| t.contains("A & B <x>")));
    // No range in the table: the type's.
    assert_eq!(node.child_text("Max").and_then(|m| m.parse::<f64>().ok()), Some(f64::MAX));
}

// --- Aravis ------------------------------------------------------------------------

fn python() -> Option<String> {
    if let Ok(p) = std::env::var("UNDIQUE_PYTHON") {
        return Some(p);
    }
    // Aravis's bindings come with the system's python3 (python3-gi).
    ["/usr/bin/python3", "python3"]
        .into_iter()
        .find(|p| Command::new(p).arg("--version").output().is_ok_and(|o| o.status.success()))
        .map(str::to_string)
}

fn skip(why: &str) {
    if std::env::var("UNDIQUE_REQUIRE_ARAVIS").as_deref() == Ok("1") {
        panic!("UNDIQUE_REQUIRE_ARAVIS=1 but {why}");
    }
    eprintln!("skipped: {why} (install python3-gi and gir1.2-aravis-0.8)");
}

#[test]
fn aravis_loads_the_xml_and_agrees_with_the_table() {
    let Some(py) = python() else {
        return skip("no python3");
    };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(regmap::XML_FILE_NAME);
    std::fs::write(&path, genicam::genicam_xml().unwrap()).unwrap();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tools/genicam_check.py");
    let out = Command::new(&py).arg(script).arg(&path).output().expect("run tools/genicam_check.py");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    match out.status.code() {
        Some(0) => println!("{stdout}"),
        Some(77) => skip(&format!("{py} cannot import Aravis 0.8: {}", stdout.trim())),
        other => panic!("genicam_check.py exited with {other:?}:\n{stdout}\n{stderr}"),
    }
}
