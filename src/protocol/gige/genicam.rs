//! The GenICam XML (GenApi schema 1.1) of the emulator's GigE Vision
//! device, generated from the feature table so that the table stays the one
//! place a feature is defined: every UGCP feature becomes the GenApi node of
//! its type over a register at [`regmap::feature_address`], and a few
//! transport nodes that GigE Vision hosts expect (`GevSCPSPacketSize`,
//! `TLParamsLocked`, ...) sit over the bootstrap registers of [`regmap`].
//! Hosts fetch the text from device memory at [`regmap::XML_ADDRESS`].
//!
//! Elements are written in the order of the schema's sequences (strict
//! parsers check it), and every name and text is escaped.

use super::regmap;
use crate::protocol::features::{Access, Feature, FeatureTable, FeatureType};
use std::collections::HashSet;
use std::fmt::Write as _;
use std::sync::OnceLock;

/// Name of the Port node every register reads through.
pub const PORT: &str = "Device";

/// Name of the register node behind feature `name` (String features have
/// none: their StringReg is the feature).
pub fn register_name(name: &str) -> String {
    format!("{name}Reg")
}

/// Why a table cannot be described.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum GenicamError {
    #[error("`{0}` is not a GenICam node name (a C identifier)")]
    BadName(String),
    #[error("GenICam node name `{0}` is used twice")]
    Duplicate(String),
}

/// The XML of the embedded feature table, generated on first use.
pub fn genicam_xml() -> Result<&'static str, GenicamError> {
    static XML: OnceLock<Result<String, GenicamError>> = OnceLock::new();
    XML.get_or_init(|| render(crate::protocol::table())).as_deref().map_err(Clone::clone)
}

// --- Node model -------------------------------------------------------------

/// The register a feature's value lives in.
#[derive(Clone, Copy, Debug)]
enum Reg {
    /// Big-endian integer of 4 or 8 bytes.
    Int { address: u32, len: u32, signed: bool },
    /// Bits of a big-endian u32; GenICam numbers the bits of a big-endian
    /// register from the most significant (bit 0), so the standard's
    /// "bits 15..0" are LSB 31, MSB 16.
    Masked { address: u32, lsb: u32, msb: u32 },
    /// Big-endian IEEE-754 double.
    Float { address: u32 },
    /// NUL-padded text.
    Text { address: u32, len: u32 },
}

#[derive(Clone, Debug)]
enum Kind {
    Integer { min: i64, max: i64, unit: String, representation: Option<&'static str> },
    Float { min: f64, max: f64, unit: String },
    Boolean,
    Enumeration { entries: Vec<(String, u32)> },
    Command { value: u32 },
    String,
}

/// One feature: its node, and the register node behind it.
#[derive(Clone, Debug)]
struct Node {
    name: String,
    tooltip: String,
    description: String,
    /// SFNC names are in the Standard namespace, ours in Custom.
    standard: bool,
    visibility: Option<&'static str>,
    kind: Kind,
    reg: Reg,
    access: Access,
}

fn feature_node(f: &Feature) -> Node {
    let address = regmap::feature_address(f.id);
    let len = regmap::register_len(f.ty);
    let (kind, reg) = match f.ty {
        FeatureType::Integer => {
            let (min, max) = f.int_range();
            let kind = Kind::Integer { min, max, unit: f.unit.clone(), representation: None };
            (kind, Reg::Int { address, len, signed: true })
        }
        FeatureType::Float => {
            let (min, max) = f.float_range();
            (Kind::Float { min, max, unit: f.unit.clone() }, Reg::Float { address })
        }
        FeatureType::Boolean => (Kind::Boolean, Reg::Int { address, len, signed: false }),
        FeatureType::Enumeration => {
            let entries = f.entries.iter().map(|e| (e.name.clone(), e.value)).collect();
            (Kind::Enumeration { entries }, Reg::Int { address, len, signed: false })
        }
        FeatureType::Command => (Kind::Command { value: 1 }, Reg::Int { address, len, signed: false }),
        FeatureType::String => (Kind::String, Reg::Text { address, len }),
    };
    Node {
        name: f.name.clone(),
        tooltip: f.description.clone(),
        description: format!("{} UGCP feature 0x{:04X}, register 0x{address:08X}.", f.description, f.id),
        standard: f.sfnc,
        visibility: if f.sfnc { None } else { Some("Expert") },
        kind,
        reg,
        access: f.access,
    }
}

/// The GigE Vision transport nodes over bootstrap registers.
fn transport_nodes() -> Vec<Node> {
    let int = |min: i64, max: i64, unit: &str| Kind::Integer { min, max, unit: unit.to_string(), representation: None };
    let u32_reg = |address| Reg::Int { address, len: 4, signed: false };
    let node = |name: &str, tooltip: &str, kind, reg, access| Node {
        name: name.to_string(),
        tooltip: tooltip.to_string(),
        description: tooltip.to_string(),
        standard: true,
        visibility: Some("Expert"),
        kind,
        reg,
        access,
    };
    let u32_max = i64::from(u32::MAX);
    let (user_address, user_len) = regmap::USER_NAME;
    let mut nodes = vec![
        node(
            "GevSCPHostPort",
            "UDP port of the host that stream channel 0 sends to (0 closes the channel).",
            int(0, 65535, ""),
            Reg::Masked { address: regmap::SCP0, lsb: 31, msb: 16 },
            Access::RW,
        ),
        node(
            "GevSCPSPacketSize",
            "Size in bytes of the stream packets of channel 0, IP and UDP headers included.",
            int(576, 9000, "B"),
            Reg::Masked { address: regmap::SCPS0, lsb: 31, msb: 16 },
            Access::RW,
        ),
        node(
            "GevSCPD",
            "Delay between the stream packets of channel 0, in timestamp ticks.",
            int(0, u32_max, ""),
            u32_reg(regmap::SCPD0),
            Access::RW,
        ),
        node(
            "GevSCDA",
            "IPv4 address stream channel 0 sends to.",
            Kind::Integer { min: 0, max: u32_max, unit: String::new(), representation: Some("IPV4Address") },
            u32_reg(regmap::SCDA0),
            Access::RW,
        ),
        node(
            "GevHeartbeatTimeout",
            "Time without a control packet after which the device ends the control privilege.",
            // The standard's smallest heartbeat timeout is 500 ms.
            int(500, u32_max, "ms"),
            u32_reg(regmap::HEARTBEAT_TIMEOUT),
            Access::RW,
        ),
        node(
            "GevCCP",
            "Control channel privilege of the host that writes it.",
            Kind::Enumeration {
                entries: vec![
                    ("OpenAccess".to_string(), 0),
                    ("ExclusiveAccess".to_string(), 1),
                    ("ControlAccess".to_string(), 2),
                ],
            },
            u32_reg(regmap::CCP),
            Access::RW,
        ),
        node(
            "GevTimestampTickFrequency",
            "Ticks per second of the device's timestamp counter.",
            int(0, i64::MAX, "Hz"),
            // High word first: the 8 bytes read as one big-endian u64.
            Reg::Int { address: regmap::TIMESTAMP_TICK_FREQUENCY_HIGH, len: 8, signed: false },
            Access::RO,
        ),
        node(
            "GevTimestampControlLatch",
            "Latches the timestamp counter into GevTimestampValue.",
            // TIMESTAMP_CONTROL: bit 1 (value 2) latches, bit 0 (value 1) resets.
            Kind::Command { value: 2 },
            u32_reg(regmap::TIMESTAMP_CONTROL),
            Access::WO,
        ),
        node(
            "GevTimestampControlReset",
            "Resets the timestamp counter to 0.",
            Kind::Command { value: 1 },
            u32_reg(regmap::TIMESTAMP_CONTROL),
            Access::WO,
        ),
        node(
            "GevTimestampValue",
            "Timestamp counter as last latched by GevTimestampControlLatch.",
            int(0, i64::MAX, ""),
            Reg::Int { address: regmap::TIMESTAMP_VALUE_HIGH, len: 8, signed: false },
            Access::RO,
        ),
        node(
            "DeviceUserID",
            "Name the user gives the device (kept in the bootstrap user-defined name).",
            Kind::String,
            Reg::Text { address: user_address, len: user_len },
            Access::RW,
        ),
    ];
    let mut locked = node(
        "TLParamsLocked",
        "Set by the host while it streams: the device then refuses changes to the stream's parameters.",
        int(0, 1, ""),
        u32_reg(regmap::TL_PARAMS_LOCKED),
        Access::RW,
    );
    locked.visibility = Some("Invisible");
    nodes.push(locked);
    nodes
}

// --- Categories -------------------------------------------------------------

/// Categories under Root: (name, tooltip, name prefixes of their features),
/// tried in order; a feature no prefix matches goes to [`OTHER_CATEGORY`].
const CATEGORIES: &[(&str, &str, &[&str])] = &[
    ("DeviceControl", "Identity and state of the device, timestamps.", &["Device", "Timestamp"]),
    ("ImageFormatControl", "Size and pixel format of the images.", &["Width", "Height", "PixelFormat"]),
    ("AcquisitionControl", "Acquisition, triggers and exposure.", &["Acquisition", "Trigger", "Exposure"]),
    ("ChunkDataControl", "Data sent with each frame.", &["Chunk"]),
    ("TransportLayerControl", "GigE Vision transport.", &["PayloadSize", "Gev", "TLParams"]),
    ("UndGateControl", "Range gate of the emulated sensor and its sweep.", &["UndGate", "UndReadout"]),
    ("UndAnalyzerControl", "Polarization analyzer in front of the sensor.", &["UndAnalyzer"]),
    ("UndSceneControl", "Scenes the emulator renders.", &["UndScene"]),
    ("UndStatistics", "Counters of frames sent, dropped and lost.", &["UndFrames", "UndOvertrigger", "UndRx"]),
];
const OTHER_CATEGORY: (&str, &str) = ("UndOtherControl", "Features of no other category.");

fn category_of(name: &str) -> &'static str {
    CATEGORIES
        .iter()
        .find(|(_, _, prefixes)| prefixes.iter().any(|p| name.starts_with(p)))
        .map_or(OTHER_CATEGORY.0, |c| c.0)
}

// --- Text ---------------------------------------------------------------------

/// Escapes text for an element or a double-quoted attribute; characters
/// XML 1.0 does not allow at all become spaces.
pub fn escape(text: &str) -> String {
    let mut s = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => s.push_str("&amp;"),
            '<' => s.push_str("&lt;"),
            '>' => s.push_str("&gt;"),
            '"' => s.push_str("&quot;"),
            '\'' => s.push_str("&apos;"),
            '\t' | '\n' | '\r' => s.push(c),
            c if c < ' ' || c == '\u{FFFE}' || c == '\u{FFFF}' => s.push(' '),
            c => s.push(c),
        }
    }
    s
}

/// "AcquisitionFrameRate" -> "Acquisition Frame Rate", "ChunkFrameID" ->
/// "Chunk Frame ID"; the vendor prefix `Und` is left out.
fn display_name(name: &str) -> String {
    let base = name.strip_prefix("Und").filter(|b| b.starts_with(|c: char| c.is_ascii_uppercase())).unwrap_or(name);
    let chars: Vec<char> = base.chars().collect();
    let mut s = String::new();
    for (i, &c) in chars.iter().enumerate() {
        let prev = i.checked_sub(1).and_then(|j| chars.get(j)).copied();
        let next = chars.get(i + 1).copied();
        let starts_word = c.is_ascii_uppercase()
            && prev.is_some_and(|p| {
                p.is_ascii_lowercase() || (p.is_ascii_uppercase() && next.is_some_and(|n| n.is_ascii_lowercase()))
            });
        if starts_word {
            s.push(' ');
        }
        s.push(c);
    }
    s
}

fn is_c_name(name: &str) -> bool {
    let mut chars = name.chars();
    chars.next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// A float as both GenApi parsers and C's strtod read it.
fn float_text(x: f64) -> String {
    format!("{x:?}")
}

/// 128 bits of FNV-1a over `text`, as a GUID: the XML's VersionGuid changes
/// whenever the text does.
fn guid_of(text: &str) -> String {
    let fnv = |seed: u64| text.bytes().fold(seed, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01B3));
    let (a, b) = (fnv(0xCBF2_9CE4_8422_2325), fnv(0x6C62_272E_07BB_0142));
    format!(
        "{:08x}-{:04x}-{:04x}-{:04x}-{:012x}",
        a >> 32,
        (a >> 16) & 0xFFFF,
        a & 0xFFFF,
        b >> 48,
        b & 0xFFFF_FFFF_FFFF
    )
}

// --- Writer -------------------------------------------------------------------

struct Out(String);

impl Out {
    fn line(&mut self, depth: usize, text: &str) {
        let _ = writeln!(self.0, "{:w$}{text}", "", w = 2 * depth);
    }

    fn leaf(&mut self, depth: usize, tag: &str, text: &str) {
        self.line(depth, &format!("<{tag}>{}</{tag}>", escape(text)));
    }

    fn open(&mut self, depth: usize, tag: &str, name: &str, standard: bool) {
        let ns = if standard { " NameSpace=\"Standard\"" } else { "" };
        self.line(depth, &format!("<{tag} Name=\"{}\"{ns}>", escape(name)));
    }

    fn close(&mut self, depth: usize, tag: &str) {
        self.line(depth, &format!("</{tag}>"));
    }

    /// ToolTip, Description, DisplayName, Visibility: the schema's order.
    fn common(&mut self, node: &Node) {
        if !node.tooltip.is_empty() {
            self.leaf(2, "ToolTip", &node.tooltip);
        }
        if !node.description.is_empty() {
            self.leaf(2, "Description", &node.description);
        }
        self.leaf(2, "DisplayName", &display_name(&node.name));
        if let Some(v) = node.visibility {
            self.leaf(2, "Visibility", v);
        }
    }

    /// Address .. pInvalidator, shared by all register nodes.
    fn register_base(&mut self, address: u32, len: u32, access: Access) {
        self.leaf(2, "Address", &format!("0x{address:08X}"));
        self.leaf(2, "Length", &len.to_string());
        self.leaf(2, "AccessMode", access.name());
        self.leaf(2, "pPort", PORT);
        // The emulator changes values behind the host's back (statistics,
        // the sweep index, PayloadSize after PixelFormat): never cache.
        self.leaf(2, "Cachable", "NoCache");
    }

    fn register(&mut self, name: &str, reg: Reg, access: Access) {
        let big = |o: &mut Out| o.leaf(2, "Endianess", "BigEndian");
        match reg {
            Reg::Int { address, len, signed } => {
                self.open(1, "IntReg", name, false);
                self.register_base(address, len, access);
                self.leaf(2, "Sign", if signed { "Signed" } else { "Unsigned" });
                big(self);
                self.close(1, "IntReg");
            }
            Reg::Masked { address, lsb, msb } => {
                self.open(1, "MaskedIntReg", name, false);
                self.register_base(address, 4, access);
                self.leaf(2, "LSB", &lsb.to_string());
                self.leaf(2, "MSB", &msb.to_string());
                self.leaf(2, "Sign", "Unsigned");
                big(self);
                self.close(1, "MaskedIntReg");
            }
            Reg::Float { address } => {
                self.open(1, "FloatReg", name, false);
                self.register_base(address, 8, access);
                big(self);
                self.close(1, "FloatReg");
            }
            Reg::Text { address, len } => {
                self.open(1, "StringReg", name, false);
                self.register_base(address, len, access);
                self.close(1, "StringReg");
            }
        }
    }

    fn node(&mut self, node: &Node) {
        let reg_name = register_name(&node.name);
        let tag = match node.kind {
            Kind::Integer { .. } => "Integer",
            Kind::Float { .. } => "Float",
            Kind::Boolean => "Boolean",
            Kind::Enumeration { .. } => "Enumeration",
            Kind::Command { .. } => "Command",
            Kind::String => "StringReg",
        };
        self.open(1, tag, &node.name, node.standard);
        self.common(node);
        match &node.kind {
            Kind::Integer { min, max, unit, representation } => {
                self.leaf(2, "pValue", &reg_name);
                self.leaf(2, "Min", &min.to_string());
                self.leaf(2, "Max", &max.to_string());
                if !unit.is_empty() {
                    self.leaf(2, "Unit", unit);
                }
                if let Some(r) = representation {
                    self.leaf(2, "Representation", r);
                }
            }
            Kind::Float { min, max, unit } => {
                self.leaf(2, "pValue", &reg_name);
                self.leaf(2, "Min", &float_text(*min));
                self.leaf(2, "Max", &float_text(*max));
                if !unit.is_empty() {
                    self.leaf(2, "Unit", unit);
                }
            }
            Kind::Boolean => {
                self.leaf(2, "pValue", &reg_name);
                self.leaf(2, "OnValue", "1");
                self.leaf(2, "OffValue", "0");
            }
            Kind::Enumeration { entries } => {
                for (entry, value) in entries {
                    self.line(2, &format!("<EnumEntry Name=\"{}\">", escape(entry)));
                    self.leaf(3, "DisplayName", entry);
                    // Codes like PFNC's read better in hex.
                    let text = if *value > 0xFFFF { format!("0x{value:08X}") } else { value.to_string() };
                    self.leaf(3, "Value", &text);
                    self.line(2, "</EnumEntry>");
                }
                self.leaf(2, "pValue", &reg_name);
            }
            Kind::Command { value } => {
                self.leaf(2, "pValue", &reg_name);
                self.leaf(2, "CommandValue", &value.to_string());
            }
            Kind::String => {
                // The StringReg is the feature: finish it here.
                if let Reg::Text { address, len } = node.reg {
                    self.register_base(address, len, node.access);
                }
                self.close(1, tag);
                return;
            }
        }
        self.close(1, tag);
        self.register(&reg_name, node.reg, node.access);
    }
}

/// Checks names: C identifiers, unique among nodes; enumeration entries may
/// repeat between enumerations (`On`, `Off`) but must not shadow a node.
fn check_names(nodes: &[Node]) -> Result<(), GenicamError> {
    let mut names: HashSet<String> = HashSet::new();
    let fixed = ["Root", PORT, OTHER_CATEGORY.0].into_iter().chain(CATEGORIES.iter().map(|c| c.0));
    for name in fixed.map(str::to_string) {
        names.insert(name);
    }
    for n in nodes {
        let mut own = vec![n.name.clone()];
        if !matches!(n.kind, Kind::String) {
            own.push(register_name(&n.name));
        }
        for name in own {
            if !is_c_name(&name) {
                return Err(GenicamError::BadName(name));
            }
            if !names.insert(name.clone()) {
                return Err(GenicamError::Duplicate(name));
            }
        }
    }
    for n in nodes {
        if let Kind::Enumeration { entries } = &n.kind {
            let mut own = HashSet::new();
            for (entry, _) in entries {
                if !is_c_name(entry) {
                    return Err(GenicamError::BadName(entry.clone()));
                }
                if names.contains(entry) || !own.insert(entry) {
                    return Err(GenicamError::Duplicate(entry.clone()));
                }
            }
        }
    }
    Ok(())
}

/// The GenICam XML describing `table` (and the transport nodes).
pub fn render(table: &FeatureTable) -> Result<String, GenicamError> {
    let mut nodes: Vec<Node> = table.features.iter().map(feature_node).collect();
    nodes.extend(transport_nodes());
    check_names(&nodes)?;

    let mut body = Out(String::new());
    let mut used: Vec<(&str, &str)> = CATEGORIES.iter().map(|c| (c.0, c.1)).collect();
    used.push(OTHER_CATEGORY);
    used.retain(|(cat, _)| nodes.iter().any(|n| category_of(&n.name) == *cat));
    body.open(1, "Category", "Root", true);
    body.leaf(2, "ToolTip", "Every feature of the device, by category.");
    for (cat, _) in &used {
        body.leaf(2, "pFeature", cat);
    }
    body.close(1, "Category");
    for (cat, tip) in &used {
        body.open(1, "Category", cat, !cat.starts_with("Und"));
        body.leaf(2, "ToolTip", tip);
        body.leaf(2, "DisplayName", &display_name(cat));
        for n in nodes.iter().filter(|n| category_of(&n.name) == *cat) {
            body.leaf(2, "pFeature", &n.name);
        }
        body.close(1, "Category");
    }
    for n in &nodes {
        body.node(n);
    }
    body.open(1, "Port", PORT, true);
    body.leaf(2, "ToolTip", "The device's register space, read and written over GVCP.");
    body.close(1, "Port");

    let p = &table.protocol;
    let mut xml = String::with_capacity(body.0.len() + 1024);
    xml.push_str("<?xml version=\"1.0\" encoding=\"utf-8\"?>\n");
    xml.push_str("<!-- Generated from protocols/features.toml by src/protocol/gige/genicam.rs; do not edit. -->\n");
    let _ = writeln!(
        xml,
        "<RegisterDescription ModelName=\"UQ1\" VendorName=\"Undique\" ToolTip=\"{}\" StandardNameSpace=\"GEV\" \
         SchemaMajorVersion=\"1\" SchemaMinorVersion=\"1\" SchemaSubMinorVersion=\"0\" \
         MajorVersion=\"{}\" MinorVersion=\"{}\" SubMinorVersion=\"0\" \
         ProductGuid=\"a6a0f3c2-5d1e-4c8b-9e0f-55513100d1a0\" VersionGuid=\"{}\" \
         xmlns=\"http://www.genicam.org/GenApi/Version_1_1\" \
         xmlns:xsi=\"http://www.w3.org/2001/XMLSchema-instance\" \
         xsi:schemaLocation=\"http://www.genicam.org/GenApi/Version_1_1 \
         http://www.genicam.org/GenApi/GenApiSchema_Version_1_1.xsd\">",
        escape(&format!("Undique UQ1 flash-ladar emulator ({} {}.{})", p.name, p.version_major, p.version_minor)),
        p.version_major,
        p.version_minor,
        guid_of(&body.0),
    );
    xml.push_str(&body.0);
    xml.push_str("</RegisterDescription>\n");
    Ok(xml)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::features::FeatureTable;

    const HEAD: &str =
        "[protocol]\nname='x'\nshort_name='x'\nversion_major=1\nversion_minor=0\ntimestamp_frequency_hz=1\n";

    fn one(name: &str, ty: &str, desc: &str, extra: &str) -> String {
        let access = if ty == "Command" { "WO" } else { "RW" };
        format!("{HEAD}[[feature]]\nname='{name}'\nid=7\ntype='{ty}'\naccess='{access}'\nunit='a<b'\nsfnc=false\ndescription=\"{desc}\"\n{extra}")
    }

    #[test]
    fn the_embedded_table_renders() {
        let xml = genicam_xml().unwrap();
        assert!(xml.contains("<Integer Name=\"Width\" NameSpace=\"Standard\">"));
        assert!(xml.contains("<IntReg Name=\"WidthReg\">"));
        assert!(xml.contains(&format!("<Address>0x{:08X}</Address>", regmap::feature_address(0x10))));
        assert!(xml.contains("<MaskedIntReg Name=\"GevSCPSPacketSizeReg\">"));
    }

    #[test]
    fn text_is_escaped() {
        assert_eq!(escape("a&b<c>d\"e'f\u{1}g"), "a&amp;b&lt;c&gt;d&quot;e&apos;f g");
        let t = FeatureTable::parse(&one("UndX", "Integer", "1 < 2 & \\\"q\\\" \\u0007", "")).unwrap();
        let xml = render(&t).unwrap();
        assert!(xml.contains("<ToolTip>1 &lt; 2 &amp; &quot;q&quot;  </ToolTip>"), "{xml}");
        assert!(xml.contains("<Unit>a&lt;b</Unit>"));
    }

    #[test]
    fn clashing_or_bad_names_are_refused() {
        let t = FeatureTable::parse(&one("UndX Y", "Boolean", "d", "")).unwrap();
        assert_eq!(render(&t), Err(GenicamError::BadName("UndX Y".into())));
        // A table feature that a transport node already is.
        let t = FeatureTable::parse(&one("GevSCPD", "Boolean", "d", "").replace("sfnc=false", "sfnc=true")).unwrap();
        assert_eq!(render(&t), Err(GenicamError::Duplicate("GevSCPD".into())));
        // A feature named like another's register node.
        let two = format!(
            "{}[[feature]]\nname='UndXReg'\nid=8\ntype='Boolean'\naccess='RW'\nunit=''\nsfnc=false\ndescription=''\n",
            one("UndX", "Boolean", "d", "")
        );
        assert_eq!(render(&FeatureTable::parse(&two).unwrap()), Err(GenicamError::Duplicate("UndXReg".into())));
        // An entry that would shadow a node.
        let e = one("UndE", "Enumeration", "d", "entries=[{name='Root', value=0}]");
        assert_eq!(render(&FeatureTable::parse(&e).unwrap()), Err(GenicamError::Duplicate("Root".into())));
    }

    #[test]
    fn display_names_split_words() {
        assert_eq!(display_name("AcquisitionFrameRate"), "Acquisition Frame Rate");
        assert_eq!(display_name("ChunkFrameID"), "Chunk Frame ID");
        assert_eq!(display_name("GevSCPSPacketSize"), "Gev SCPS Packet Size");
        assert_eq!(display_name("UndGateDelay"), "Gate Delay");
        assert_eq!(display_name("Under"), "Under");
        assert_eq!(display_name("Coord3D_C16"), "Coord3D_C16");
    }

    #[test]
    fn categories_by_prefix() {
        assert_eq!(category_of("TriggerMode"), "AcquisitionControl");
        assert_eq!(category_of("UndGateSweepSteps"), "UndGateControl");
        assert_eq!(category_of("UndRxBytesDropped"), "UndStatistics");
        assert_eq!(category_of("UndSomethingNew"), OTHER_CATEGORY.0);
    }

    #[test]
    fn version_guid_follows_the_text() {
        assert_ne!(guid_of("a"), guid_of("b"));
        assert_eq!(guid_of("a").len(), 36);
    }
}
