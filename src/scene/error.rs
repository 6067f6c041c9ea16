//! Errors for scene files: every one names the file, the line:column and the
//! field, so a user can go straight to the mistake.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The file could not be read: missing, not a regular file, larger than
    /// the limit for a scene, or not UTF-8 text.
    #[error("{file}: {source}")]
    Io {
        file: PathBuf,
        #[source]
        source: super::read::ReadError,
    },
    /// A syntax or schema error found by the TOML parser (malformed TOML,
    /// unknown key, missing field) that no field can be named for.
    #[error("{file}:{line}:{column}: {message}")]
    Syntax { file: PathBuf, line: usize, column: usize, message: String },
    /// A value of the wrong kind (text for a number, a key given twice) or
    /// one that is physically or logically invalid, with its field.
    #[error("{file}:{line}:{column}: field `{field}`: {message}")]
    Invalid { file: PathBuf, line: usize, column: usize, field: String, message: String },
}

impl SceneError {
    /// (line, column), 1-based, where the error points; `None` for I/O errors.
    pub fn location(&self) -> Option<(usize, usize)> {
        match self {
            SceneError::Io { .. } => None,
            SceneError::Syntax { line, column, .. } | SceneError::Invalid { line, column, .. } => {
                Some((*line, *column))
            }
        }
    }

    /// The dotted field path for validation errors, e.g. `clouds[1].optical_depth`.
    pub fn field(&self) -> Option<&str> {
        match self {
            SceneError::Invalid { field, .. } => Some(field),
            _ => None,
        }
    }
}

/// Converts a byte offset into a 1-based (line, column) pair, counting
/// columns in characters.
pub fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let column = before[line_start..].chars().count() + 1;
    (line, column)
}
