//! NumPy `.npy` (format version 1.0) for float32 arrays, written by hand.
//!
//! Layout: the magic `\x93NUMPY`, version bytes `1 0`, a little-endian u16
//! header length, then an ASCII Python dict literal
//! `{'descr': '<f4', 'fortran_order': False, 'shape': (…), }` padded with
//! spaces and ended by `\n` so that magic + version + length + header is a
//! multiple of 64 bytes; then the data in C order.

use super::{write_atomic, OutputError};
use crate::engine::result::RenderResult;
use std::io::Write;
use std::path::Path;

const MAGIC: &[u8; 6] = b"\x93NUMPY";
/// Prefix before the dict: magic, 2 version bytes, 2 header-length bytes.
const PREFIX_V1: usize = 6 + 2 + 2;

/// The complete v1.0 header (magic through the trailing `\n`) for a
/// little-endian float32 C-order array of `shape`.
pub fn npy_header(shape: &[usize]) -> Vec<u8> {
    let dims = match shape {
        [d] => format!("({d},)"),
        _ => format!("({})", shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")),
    };
    let mut dict = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {dims}, }}");
    // Pad with spaces so that PREFIX + dict + '\n' is a multiple of 64.
    let unpadded = PREFIX_V1 + dict.len() + 1;
    let pad = (64 - unpadded % 64) % 64;
    dict.extend(std::iter::repeat_n(' ', pad));
    dict.push('\n');
    let len = u16::try_from(dict.len()).expect("npy v1.0 header fits in 64 KiB");
    let mut out = Vec::with_capacity(PREFIX_V1 + dict.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&len.to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out
}

/// Writes the cube as `(bins, height, width, 4)` float32.
pub(super) fn write_cube(path: &Path, r: &RenderResult) -> Result<(), OutputError> {
    let header = npy_header(&[r.time_bins.bins, r.height, r.width, 4]);
    write_atomic(path, |w| {
        w.write_all(&header)?;
        let mut buf = Vec::with_capacity(4 * 16384);
        for chunk in r.cube.chunks(16384) {
            buf.clear();
            for &v in chunk {
                buf.extend_from_slice(&(v as f32).to_le_bytes());
            }
            w.write_all(&buf)?;
        }
        Ok(())
    })
}

/// Reads a little-endian float32, C-order `.npy` file (format 1.x, 2.x or
/// 3.x), returning its shape and data. The header is validated: magic,
/// version, `descr` = `'<f4'`, `fortran_order` = `False`, and the data
/// length must match the shape.
pub fn read_npy_f32(path: impl AsRef<Path>) -> Result<(Vec<usize>, Vec<f32>), OutputError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(OutputError::io("read", path))?;
    parse_npy_f32(&bytes).map_err(|message| OutputError::Npy { path: path.to_path_buf(), message })
}

fn parse_npy_f32(bytes: &[u8]) -> Result<(Vec<usize>, Vec<f32>), String> {
    if bytes.len() < PREFIX_V1 || &bytes[..6] != MAGIC {
        return Err("missing \\x93NUMPY magic".into());
    }
    let (major, minor) = (bytes[6], bytes[7]);
    let (header_len, prefix) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, PREFIX_V1),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err("truncated header length".into());
            }
            (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12)
        }
        _ => return Err(format!("unsupported format version {major}.{minor}")),
    };
    let data_start = prefix.checked_add(header_len).ok_or("header length overflows")?;
    if bytes.len() < data_start {
        return Err(format!("header claims {header_len} bytes but the file is shorter"));
    }
    let header = std::str::from_utf8(&bytes[prefix..data_start]).map_err(|_| "header is not text")?;
    if !header.ends_with('\n') {
        return Err("header does not end with a newline".into());
    }
    if data_start % 16 != 0 {
        return Err(format!("data offset {data_start} is not aligned (header not padded)"));
    }
    let header = header.trim();
    if !(header.starts_with('{') && header.ends_with('}')) {
        return Err(format!("header is not a dict: {header}"));
    }
    let descr = dict_value(header, "descr")?;
    let descr = descr.trim_matches(|c| c == '\'' || c == '"');
    if descr != "<f4" {
        return Err(format!("descr is {descr:?}, expected '<f4' (little-endian float32)"));
    }
    match dict_value(header, "fortran_order")? {
        "False" => {}
        other => return Err(format!("fortran_order is {other}, expected False")),
    }
    let shape_text = dict_value(header, "shape")?;
    let inner = shape_text
        .strip_prefix('(')
        .and_then(|s| s.strip_suffix(')'))
        .ok_or_else(|| format!("shape is not a tuple: {shape_text}"))?;
    let shape = inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.trim_end_matches('L').parse::<usize>().map_err(|_| format!("bad shape entry {s:?}")))
        .collect::<Result<Vec<_>, _>>()?;
    let needed = shape
        .iter()
        .try_fold(4usize, |acc, &d| acc.checked_mul(d))
        .ok_or("shape product overflows")?;
    let data = &bytes[data_start..];
    if data.len() != needed {
        return Err(format!("shape {shape:?} needs {needed} data bytes but the file has {}", data.len()));
    }
    let values = data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    Ok((shape, values))
}

/// The raw text of the value of `key` in a Python dict literal (as NumPy
/// writes it: string keys, values that are strings, booleans or tuples).
fn dict_value<'a>(dict: &'a str, key: &str) -> Result<&'a str, String> {
    let start = [format!("'{key}'"), format!("\"{key}\"")]
        .iter()
        .find_map(|k| dict.find(k.as_str()).map(|i| i + k.len()))
        .ok_or_else(|| format!("header has no '{key}' key"))?;
    let rest = dict[start..].trim_start();
    let rest = rest.strip_prefix(':').ok_or_else(|| format!("no ':' after '{key}'"))?.trim_start();
    let end = if rest.starts_with('(') {
        rest.find(')').map(|i| i + 1)
    } else if let Some(q) = rest.chars().next().filter(|&c| c == '\'' || c == '"') {
        rest[1..].find(q).map(|i| i + 2)
    } else {
        rest.find([',', '}'])
    }
    .ok_or_else(|| format!("unterminated value for '{key}'"))?;
    Ok(rest[..end].trim())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_is_padded_to_64() {
        for shape in [&[3usize][..], &[2, 2, 3, 4], &[100000, 1024, 1024, 4], &[0]] {
            let h = npy_header(shape);
            assert_eq!(h.len() % 64, 0, "{shape:?}");
            assert_eq!(*h.last().unwrap(), b'\n');
            assert_eq!(u16::from_le_bytes([h[8], h[9]]) as usize, h.len() - 10);
        }
        let h = npy_header(&[5]);
        assert!(std::str::from_utf8(&h[10..]).unwrap().contains("'shape': (5,)"));
    }

    #[test]
    fn round_trip_and_validation() {
        let mut bytes = npy_header(&[2, 3]);
        for v in [1.0f32, 2.0, 3.0, 4.0, 5.0, -6.5] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        let (shape, data) = parse_npy_f32(&bytes).unwrap();
        assert_eq!(shape, vec![2, 3]);
        assert_eq!(data, vec![1.0, 2.0, 3.0, 4.0, 5.0, -6.5]);

        assert!(parse_npy_f32(&bytes[..bytes.len() - 1]).unwrap_err().contains("data bytes"));
        let patched = |from: &[u8], to: &[u8]| {
            let mut b = bytes.clone();
            let i = b.windows(from.len()).position(|w| w == from).unwrap();
            b[i..i + to.len()].copy_from_slice(to);
            b
        };
        assert!(parse_npy_f32(&patched(b"<f4", b">f4")).unwrap_err().contains("descr"));
        assert!(parse_npy_f32(&patched(b"False", b"True ")).unwrap_err().contains("fortran_order"));
        assert!(parse_npy_f32(b"not an npy file").is_err());
        // 2⁶² floats fit a usize, their bytes do not.
        assert!(parse_npy_f32(&npy_header(&[1 << 62])).unwrap_err().contains("overflows"));
    }
}
