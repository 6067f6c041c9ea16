//! Reading the text files a scene names (the scene itself, tabulated phase
//! functions) with a size limit.
//!
//! A path to `/dev/zero`, a FIFO or a multi-gigabyte file must not make the
//! loader read without end: the file is checked to be a regular file before
//! it is opened (opening a FIFO would block), at most `limit + 1` bytes are
//! read from it (a file may grow, and `/proc` files report size 0), and text
//! that is not UTF-8 is reported with where it stops being text.

use std::io::Read;
use std::path::Path;

/// Why a text file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("cannot read {what}: {source}")]
    Io {
        what: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("{kind}, not a {what}; give the path of a regular file")]
    NotAFile { what: &'static str, kind: &'static str },
    #[error(
        "{what} is larger than the {} limit for {purpose}; {why}",
        fmt_bytes(*limit_bytes)
    )]
    TooLarge { what: &'static str, purpose: &'static str, why: &'static str, limit_bytes: u64 },
    #[error("not a text file (invalid UTF-8 at byte {byte}, line {line}); a {what} is UTF-8 text")]
    NotText { what: &'static str, byte: usize, line: usize },
}

/// What a file is for, worded for [`ReadError`]s, and how large it may be.
#[derive(Clone, Copy, Debug)]
pub struct TextLimit {
    /// `scene file`, `phase table`.
    pub what: &'static str,
    /// `a scene`: completes "the 1 MiB limit for ...".
    pub purpose: &'static str,
    /// Why the limit is where it is, for the user who hits it.
    pub why: &'static str,
    pub limit_bytes: u64,
}

/// Reads the UTF-8 text of the regular file at `path`, refusing files
/// larger than `limit.limit_bytes`.
pub fn read_text(path: &Path, limit: TextLimit) -> Result<String, ReadError> {
    let what = limit.what;
    let io = |source| ReadError::Io { what, source };
    let meta = std::fs::metadata(path).map_err(io)?;
    if !meta.is_file() {
        return Err(ReadError::NotAFile { what, kind: file_kind(&meta.file_type()) });
    }
    let mut bytes = Vec::new();
    std::fs::File::open(path).map_err(io)?.take(limit.limit_bytes + 1).read_to_end(&mut bytes).map_err(io)?;
    if bytes.len() as u64 > limit.limit_bytes {
        return Err(ReadError::TooLarge {
            what,
            purpose: limit.purpose,
            why: limit.why,
            limit_bytes: limit.limit_bytes,
        });
    }
    String::from_utf8(bytes).map_err(|e| {
        let byte = e.utf8_error().valid_up_to();
        let line = e.as_bytes()[..byte].iter().filter(|&&b| b == b'\n').count() + 1;
        ReadError::NotText { what, byte, line }
    })
}

fn file_kind(t: &std::fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return "a FIFO (named pipe)";
        }
        if t.is_char_device() {
            return "a character device";
        }
        if t.is_block_device() {
            return "a block device";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    if t.is_dir() {
        "a directory"
    } else {
        "not a regular file"
    }
}

/// `1 MiB`, `16 MiB`, `512 KiB`, `100 bytes`.
fn fmt_bytes(n: u64) -> String {
    const KIB: u64 = 1 << 10;
    const MIB: u64 = 1 << 20;
    if n >= MIB && n.is_multiple_of(MIB) {
        format!("{} MiB", n / MIB)
    } else if n >= KIB && n.is_multiple_of(KIB) {
        format!("{} KiB", n / KIB)
    } else {
        format!("{n} bytes")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMIT: TextLimit = TextLimit { what: "test file", purpose: "a test", why: "tests are small", limit_bytes: 16 };

    #[test]
    fn reads_up_to_the_limit_and_not_past_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.txt");
        std::fs::write(&path, "0123456789abcdef").unwrap();
        assert_eq!(read_text(&path, LIMIT).unwrap().len(), 16);
        std::fs::write(&path, "0123456789abcdefg").unwrap();
        let e = read_text(&path, LIMIT).unwrap_err();
        assert_eq!(e.to_string(), "test file is larger than the 16 bytes limit for a test; tests are small");
    }

    #[test]
    fn devices_and_directories_are_not_read() {
        let e = read_text(Path::new("/dev/zero"), LIMIT).unwrap_err();
        assert!(e.to_string().starts_with("a character device, not a test file"), "{e}");
        let e = read_text(Path::new("/"), LIMIT).unwrap_err();
        assert!(e.to_string().starts_with("a directory, not a test file"), "{e}");
    }

    #[test]
    fn binary_is_located() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("b.bin");
        std::fs::write(&path, b"ab\ncd\xff").unwrap();
        let e = read_text(&path, LIMIT).unwrap_err();
        assert!(e.to_string().starts_with("not a text file (invalid UTF-8 at byte 5, line 2)"), "{e}");
        assert_eq!(fmt_bytes(1 << 20), "1 MiB");
    }
}
