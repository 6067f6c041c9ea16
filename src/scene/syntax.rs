//! Errors of the TOML parser and of serde, said in the user's terms.
//!
//! serde words a wrong value in Rust types (`invalid type: string "0.8",
//! expected f64`, `integer ... as i128, expected i64`) and the parser
//! reports a repeated key as just `duplicate key`. Both carry the byte span
//! of the offending text, so the document is parsed once more into its
//! spanned tree (`toml::de::DeTable`) to find the dotted path of the value
//! (`cloud[0].start_m`), what it is (text, a whole number, a list) and, for
//! a repeated key, where it was first given. The field's unit suffix names
//! the unit the value should have been given in.

use super::error::line_column;
use super::rules::unit_of;
use super::SceneError;
use std::ops::Range;
use std::path::Path;
use toml::de::{DeTable, DeValue};
use toml::Spanned;

/// The [`SceneError`] for a TOML or serde error `e` in `text`.
pub(super) fn describe(text: &str, file: &Path, e: &toml::de::Error) -> SceneError {
    let message = e.message().trim_end();
    let span = e.span().unwrap_or(0..0);
    let (line, column) = line_column(text, span.start);
    let invalid = |field: String, message: String| SceneError::Invalid {
        file: file.to_path_buf(),
        line,
        column,
        field,
        message,
    };
    let syntax = |message: String| SceneError::Syntax { file: file.to_path_buf(), line, column, message };
    if message.starts_with("duplicate key") {
        let key = text.get(span.clone()).unwrap_or("").trim().trim_matches(|c| c == '"' || c == '\'');
        let (root, _) = DeTable::parse_recoverable(text);
        let first = first_key(root.get_ref(), "", key, span.start).or_else(|| first_header(text, span.start));
        return match first {
            Some((path, first)) => {
                let (l, c) = line_column(text, first.start);
                invalid(path, format!("key `{key}` given twice (first at {l}:{c})"))
            }
            None => syntax(format!("key `{key}` given twice")),
        };
    }
    let Some(rest) = message.strip_prefix("invalid type: ").or_else(|| message.strip_prefix("invalid length ")) else {
        return syntax(message.to_string());
    };
    let expected = rest.rsplit_once(", expected ").map_or("", |(_, x)| x);
    let Ok(root) = DeTable::parse(text) else {
        return syntax(message.to_string());
    };
    let mut best = None;
    find_value(root.get_ref(), "", span.start, &mut best);
    let Some((path, _, value)) = best else {
        return syntax(message.to_string());
    };
    let wanted = expectation(expected, &path);
    let message = match value {
        DeValue::Integer(i) if rest.contains(" as i128") => too_large(i.as_str(), &wanted),
        other => format!("expected {wanted}, got {}", what_it_is(other)),
    };
    invalid(path, message)
}

/// What serde's `expected ...` asks for, in words: `f64` in a field named
/// `start_m` is "a number in metres".
fn expectation(expected: &str, path: &str) -> String {
    let number = match unit_of(path) {
        Some((_, words)) => format!("a number in {words}"),
        None => "a number".to_string(),
    };
    match expected {
        "f64" => number,
        "i64" | "i32" | "u64" | "u32" | "usize" => "a whole number".into(),
        "a boolean" => "true or false".into(),
        "a string" => "text in quotes".into(),
        "a sequence" => match unit_of(path) {
            Some((_, words)) => format!("a list of numbers in {words}"),
            None => "a list".into(),
        },
        x if x.starts_with("an array of length ") => {
            format!("a list of {} numbers", x.trim_start_matches("an array of length "))
        }
        x if x.starts_with("struct ") || x == "a map" => "a table".into(),
        x if x.starts_with("variant identifier") || x.starts_with("enum ") => "one of the names listed in docs/scene-format.md".into(),
        other => other.to_string(),
    }
}

/// For an integer literal outside the 64-bit range of TOML integers.
fn too_large(literal: &str, wanted: &str) -> String {
    if wanted.starts_with("a whole number") {
        let bound = if literal.starts_with('-') { format!("down to {}", i64::MIN) } else { format!("up to {}", i64::MAX) };
        format!("expected {wanted} {bound}, got {literal}")
    } else {
        format!(
            "expected {wanted}, got the whole number {literal}, beyond the 64-bit range of TOML integers \
             (write a number this large with an exponent, e.g. 1e20)"
        )
    }
}

/// A TOML value described for a user: `the text "0.8"`, `the whole number 5`.
fn what_it_is(v: &DeValue) -> String {
    match v {
        DeValue::String(s) => format!("the text {s:?}"),
        DeValue::Integer(i) => format!("the whole number {}", i.as_str()),
        DeValue::Float(x) => format!("the number {}", x.as_str()),
        DeValue::Boolean(b) => format!("{b}"),
        DeValue::Datetime(d) => format!("the date-time {d}"),
        DeValue::Array(_) => "a list".into(),
        DeValue::Table(_) => "a table".into(),
    }
}

/// The innermost value whose span contains byte `at`, with its dotted path.
fn find_value<'t, 'i>(
    table: &'t DeTable<'i>,
    prefix: &str,
    at: usize,
    best: &mut Option<(String, Range<usize>, &'t DeValue<'i>)>,
) {
    for (key, value) in table.iter() {
        let path = join(prefix, key.get_ref());
        visit(value, path, at, best);
    }
}

fn visit<'t, 'i>(
    value: &'t Spanned<DeValue<'i>>,
    path: String,
    at: usize,
    best: &mut Option<(String, Range<usize>, &'t DeValue<'i>)>,
) {
    let span = value.span();
    if span.contains(&at) && best.as_ref().is_none_or(|b| span.len() <= b.1.len()) {
        *best = Some((path.clone(), span, value.get_ref()));
    }
    match value.get_ref() {
        DeValue::Table(t) => find_value(t, &path, at, best),
        DeValue::Array(a) => {
            for (i, item) in a.iter().enumerate() {
                visit(item, format!("{path}[{i}]"), at, best);
            }
        }
        _ => {}
    }
}

/// The dotted path and span of the last key named `key` that starts before
/// byte `before`: the first occurrence of a repeated key (the tree keeps the
/// first of two). Tables are contiguous in TOML text, so the nearest earlier
/// key of that name is the one in the same table.
fn first_key(table: &DeTable, prefix: &str, key: &str, before: usize) -> Option<(String, Range<usize>)> {
    let mut found: Option<(String, Range<usize>)> = None;
    let mut consider = |path: String, span: Range<usize>| {
        if span.start < before && found.as_ref().is_none_or(|f| span.start > f.1.start) {
            found = Some((path, span));
        }
    };
    for (k, v) in table.iter() {
        let path = join(prefix, k.get_ref());
        if k.get_ref() == key {
            consider(path.clone(), k.span());
        }
        for (p, s) in nested_first_keys(v.get_ref(), &path, key, before) {
            consider(p, s);
        }
    }
    found
}

/// For a table header given twice (`[camera]` ... `[camera]`), whose first
/// key the tree does not keep: the earlier header line of the same text,
/// pointing at its name.
fn first_header(text: &str, at: usize) -> Option<(String, Range<usize>)> {
    let line_start = text[..at.min(text.len())].rfind('\n').map_or(0, |i| i + 1);
    let line = text[line_start..].lines().next()?;
    let header = line.split('#').next()?.trim();
    let name = header.strip_prefix('[')?.strip_suffix(']')?.trim();
    let mut offset = 0;
    for l in text[..line_start].split_inclusive('\n') {
        if l.split('#').next().map(str::trim) == Some(header) {
            let name_at = offset + l.find(name)?;
            return Some((name.to_string(), name_at..name_at + name.len()));
        }
        offset += l.len();
    }
    None
}

fn nested_first_keys(value: &DeValue, path: &str, key: &str, before: usize) -> Vec<(String, Range<usize>)> {
    match value {
        DeValue::Table(t) => first_key(t, path, key, before).into_iter().collect(),
        DeValue::Array(a) => a
            .iter()
            .enumerate()
            .flat_map(|(i, item)| nested_first_keys(item.get_ref(), &format!("{path}[{i}]"), key, before))
            .collect(),
        _ => Vec::new(),
    }
}

fn join(prefix: &str, key: &str) -> String {
    if prefix.is_empty() {
        key.to_string()
    } else {
        format!("{prefix}.{key}")
    }
}
