//! DescribeFeature / FeatureInfo (UGCP 1.2, `protocols/ugcp.md` §5.5): the
//! device lists its own feature table, one feature per request, so that a
//! host without `features.toml` builds its feature tree from the wire as a
//! GenICam host does from the device's XML.
//!
//! The wire form of [`FeatureInfoRepr`] is parsed without copying; its
//! enumeration entries stay a byte slice that [`Entries::iter`] walks.

use super::features::{Access, EnumEntry, Feature, FeatureType};

/// Codes of a feature's type on the wire (the value tags, and 6 for commands).
pub fn type_code(ty: FeatureType) -> u8 {
    match ty {
        FeatureType::Integer => 1,
        FeatureType::Float => 2,
        FeatureType::Boolean => 3,
        FeatureType::Enumeration => 4,
        FeatureType::String => 5,
        FeatureType::Command => 6,
    }
}

pub fn type_from_code(code: u8) -> Option<FeatureType> {
    Some(match code {
        1 => FeatureType::Integer,
        2 => FeatureType::Float,
        3 => FeatureType::Boolean,
        4 => FeatureType::Enumeration,
        5 => FeatureType::String,
        6 => FeatureType::Command,
        _ => return None,
    })
}

pub fn access_code(a: Access) -> u8 {
    match a {
        Access::RO => 1,
        Access::RW => 2,
        Access::WO => 3,
    }
}

pub fn access_from_code(code: u8) -> Option<Access> {
    Some(match code {
        1 => Access::RO,
        2 => Access::RW,
        3 => Access::WO,
        _ => return None,
    })
}

/// The inclusive range of an Integer or Float feature.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum InfoRange {
    None,
    Integer { min: i64, max: i64 },
    Float { min: f64, max: f64 },
}

/// Enumeration entries: from the device's table, or as received.
#[derive(Clone, Copy, Debug)]
pub enum Entries<'a> {
    Table(&'a [EnumEntry]),
    /// `count` entries of (`value: u32`, `name: str8`), already validated.
    Wire { count: u8, bytes: &'a [u8] },
}

impl<'a> Entries<'a> {
    pub fn len(&self) -> usize {
        match self {
            Entries::Table(t) => t.len().min(u8::MAX as usize),
            Entries::Wire { count, .. } => *count as usize,
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// (value, name) of each entry, in order.
    pub fn iter(&self) -> impl Iterator<Item = (u32, &'a str)> + 'a {
        let (table, mut bytes, n) = match *self {
            Entries::Table(t) => (t, &[][..], t.len().min(u8::MAX as usize)),
            Entries::Wire { count, bytes } => (&[][..], bytes, count as usize),
        };
        (0..n).map(move |i| {
            if let Some(e) = table.get(i) {
                return (e.value, e.name.as_str());
            }
            // Validated at parse time: 4 bytes of value, a length, that many UTF-8 bytes.
            let value = u32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]);
            let len = bytes[4] as usize;
            let name = std::str::from_utf8(&bytes[5..5 + len]).unwrap_or("");
            bytes = &bytes[5 + len..];
            (value, name)
        })
    }
}

impl PartialEq for Entries<'_> {
    fn eq(&self, other: &Self) -> bool {
        self.len() == other.len() && self.iter().eq(other.iter())
    }
}

/// One feature of the device's table, as DescribeFeature answers it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FeatureInfoRepr<'a> {
    /// Position in the table (the request's index).
    pub index: u16,
    /// Features in the table: indices 0 … count − 1 exist.
    pub count: u16,
    pub id: u16,
    pub ty: FeatureType,
    pub access: Access,
    /// The name and meaning follow GenICam SFNC.
    pub sfnc: bool,
    pub name: &'a str,
    pub unit: &'a str,
    pub range: InfoRange,
    pub entries: Entries<'a>,
    /// For people; cut at 255 bytes on the wire.
    pub description: &'a str,
}

impl<'a> FeatureInfoRepr<'a> {
    /// Feature `index` of a table of `count`.
    pub fn of(f: &'a Feature, index: u16, count: u16) -> Self {
        let range = match f.ty {
            FeatureType::Integer => {
                let (min, max) = f.int_range();
                InfoRange::Integer { min, max }
            }
            FeatureType::Float => {
                let (min, max) = f.float_range();
                InfoRange::Float { min, max }
            }
            _ => InfoRange::None,
        };
        FeatureInfoRepr {
            index,
            count,
            id: f.id,
            ty: f.ty,
            access: f.access,
            sfnc: f.sfnc,
            name: &f.name,
            unit: &f.unit,
            range,
            entries: Entries::Table(&f.entries),
            description: &f.description,
        }
    }
}
