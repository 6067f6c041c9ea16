//! Saving received frames: PNG and PGM for viewing, NumPy `.npy` and raw
//! `.bin` with the frame's values untouched.
//!
//! A converter of `UndAdcBitDepth` bits (12 by default) fills only the low
//! bits of a Mono12 or Mono16 pixel, so a 16-bit PNG of the raw codes looks
//! black; the PNG is therefore scaled to the converter's range (12-bit codes
//! × 16), and the scaling is returned, printed by the client and written in
//! the PNG's `Comment` text chunk. PGM keeps the codes and says their range
//! in its maxval instead. Float32 frames are scaled so that their maximum
//! maps to 65535; Coord3D_C16 (range in the device's range units) is written
//! as it is. `.npy` is in the frame's own dtype (`|u1`, `<u2` or `<f4`),
//! shape `(height, width)`; `.bin` is the payload as received (little-endian).

use super::ReceivedFrame;
use crate::protocol::pixel_format_from_code;
use crate::sensor::PixelFormat;
use std::fmt;
use std::fs;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// The file kinds [`save_frame`] writes, by extension.
pub const FILE_EXTENSIONS: [&str; 4] = ["png", "pgm", "npy", "bin"];

fn format_of(frame: &ReceivedFrame) -> io::Result<PixelFormat> {
    pixel_format_from_code(frame.header.pixel_format)
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidData, format!("unknown pixel format 0x{:08x}", frame.header.pixel_format)))
}

/// File stem for a frame: `frame_000042_d9000ps_w3500ps`.
pub fn frame_stem(frame: &ReceivedFrame) -> String {
    format!("frame_{:06}_d{}ps_w{}ps", frame.header.frame_id, frame.header.gate.delay_ps, frame.header.gate.width_ps)
}

/// The file kind `out` names by its extension (case-insensitive), or None
/// when `out` is a directory.
pub fn file_kind(out: &Path) -> Option<&'static str> {
    let ext = out.extension()?.to_str()?.to_ascii_lowercase();
    FILE_EXTENSIONS.into_iter().find(|&k| k == ext)
}

/// How the pixel values were mapped to those of the picture.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Scaling {
    /// Written as they are (Mono8, Coord3D_C16, a 16-bit converter).
    None,
    /// `bits`-bit codes multiplied by 2^`shift` to fill the picture's depth.
    Codes { bits: u32, shift: u32 },
    /// Float values multiplied by 65535 / `max`.
    FloatMax { max: f32 },
    /// A PGM's codes as received, with their range as its maxval (which
    /// viewers stretch to white).
    Maxval { maxval: u32 },
}

impl fmt::Display for Scaling {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Scaling::None => write!(f, "values as received"),
            Scaling::Codes { bits, shift } => write!(f, "{bits}-bit codes x {} (0 ... {} shown as 0 ... {})", 1u32 << shift, (1u32 << bits) - 1, ((1u32 << bits) - 1) << shift),
            Scaling::FloatMax { max } => write!(f, "float values x 65535 / {max} (the frame's maximum)"),
            Scaling::Maxval { maxval } => write!(f, "codes as received, maxval {maxval}"),
        }
    }
}

/// Significant bits of a pixel of `fmt` from a converter of `adc_bits`
/// (ugcp.md section 9: Mono8 and Mono12 carry the code's top bits).
fn code_bits(fmt: PixelFormat, adc_bits: u32) -> Option<u32> {
    let bits = adc_bits.clamp(1, 16);
    match fmt {
        PixelFormat::Mono8 => Some(bits.min(8)),
        PixelFormat::Mono12 => Some(bits.min(12)),
        PixelFormat::Mono16 => Some(bits),
        PixelFormat::Coord3dC16 | PixelFormat::Float32 => None,
    }
}

/// What was written.
#[derive(Clone, Debug, PartialEq)]
pub struct Saved {
    pub files: Vec<PathBuf>,
    /// The PNG's or PGM's scaling, where one was written.
    pub scaling: Option<Scaling>,
}

/// Writes a frame: to `out` itself when it ends in `.png`, `.pgm`, `.npy` or
/// `.bin`, else to `out/<stem>.png` and `out/<stem>.npy` (creating the
/// directory). `adc_bits` is the device's `UndAdcBitDepth`.
pub fn save_frame(out: &Path, frame: &ReceivedFrame, adc_bits: u32) -> io::Result<Saved> {
    let Some(kind) = file_kind(out) else {
        fs::create_dir_all(out)?;
        let stem = frame_stem(frame);
        let (png, npy) = (out.join(format!("{stem}.png")), out.join(format!("{stem}.npy")));
        let scaling = save_png(&png, frame, adc_bits)?;
        save_npy(&npy, frame)?;
        return Ok(Saved { files: vec![png, npy], scaling: Some(scaling) });
    };
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        fs::create_dir_all(parent)?;
    }
    let scaling = match kind {
        "png" => Some(save_png(out, frame, adc_bits)?),
        "pgm" => Some(save_pgm(out, frame, adc_bits)?),
        "npy" => save_npy(out, frame).map(|()| None)?,
        _ => fs::write(out, &frame.data).map(|()| None)?,
    };
    Ok(Saved { files: vec![out.to_path_buf()], scaling })
}

fn checked_format(frame: &ReceivedFrame) -> io::Result<PixelFormat> {
    let fmt = format_of(frame)?;
    let n = frame.header.width as usize * frame.header.height as usize;
    if frame.data.len() != n * fmt.bytes_per_pixel() {
        return Err(io::Error::new(io::ErrorKind::InvalidData, "payload length does not match the frame size"));
    }
    Ok(fmt)
}

fn u16s(data: &[u8]) -> impl Iterator<Item = u16> + '_ {
    data.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]]))
}

/// Big-endian 16-bit samples of a Float32 frame scaled so that its maximum is 65535.
fn float_to_u16_be(data: &[u8]) -> (Vec<u8>, f32) {
    let v: Vec<f32> = data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    let max = v.iter().copied().filter(|x| x.is_finite()).fold(0.0f32, f32::max);
    let scale = if max > 0.0 { 65535.0 / max } else { 0.0 };
    (v.iter().flat_map(|x| ((x.max(0.0) * scale).round().min(65535.0) as u16).to_be_bytes()).collect(), max)
}

/// Writes a PNG scaled for viewing; returns the scaling.
pub fn save_png(path: &Path, frame: &ReceivedFrame, adc_bits: u32) -> io::Result<Scaling> {
    let fmt = checked_format(frame)?;
    let (w, h) = (frame.header.width as u32, frame.header.height as u32);
    let (depth, data, scaling): (png::BitDepth, Vec<u8>, Scaling) = match (fmt, code_bits(fmt, adc_bits)) {
        (PixelFormat::Mono8, Some(bits)) => {
            let shift = 8 - bits;
            let d = frame.data.iter().map(|&b| b << shift).collect();
            (png::BitDepth::Eight, d, if shift == 0 { Scaling::None } else { Scaling::Codes { bits, shift } })
        }
        (PixelFormat::Float32, _) => {
            let (d, max) = float_to_u16_be(&frame.data);
            (png::BitDepth::Sixteen, d, Scaling::FloatMax { max })
        }
        (_, bits) => {
            let shift = bits.map_or(0, |b| 16 - b);
            let d = u16s(&frame.data).flat_map(|v| (v << shift).to_be_bytes()).collect();
            (png::BitDepth::Sixteen, d, match bits {
                Some(bits) if shift > 0 => Scaling::Codes { bits, shift },
                _ => Scaling::None,
            })
        }
    };
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, w, h);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(depth);
        // Whoever opens the file later can tell the picture from the codes.
        enc.add_text_chunk("Comment".into(), format!("Undique frame {}, {fmt:?}: {scaling}", frame.header.frame_id))
            .map_err(io::Error::other)?;
        let mut writer = enc.write_header().map_err(io::Error::other)?;
        writer.write_image_data(&data).map_err(io::Error::other)?;
        writer.finish().map_err(io::Error::other)?;
    }
    fs::write(path, bytes)?;
    Ok(scaling)
}

/// Writes a binary PGM (P5) whose maxval is the codes' range, so that
/// viewers stretch them while the file keeps the codes; Float32 is scaled as
/// for PNG, Coord3D_C16 written with maxval 65535.
pub fn save_pgm(path: &Path, frame: &ReceivedFrame, adc_bits: u32) -> io::Result<Scaling> {
    let fmt = checked_format(frame)?;
    let (data, maxval, scaling) = match (fmt, code_bits(fmt, adc_bits)) {
        (PixelFormat::Mono8, Some(bits)) => (frame.data.clone(), (1u32 << bits) - 1, Scaling::Maxval { maxval: (1u32 << bits) - 1 }),
        (PixelFormat::Float32, _) => {
            let (d, max) = float_to_u16_be(&frame.data);
            (d, 65535, Scaling::FloatMax { max })
        }
        (_, bits) => {
            let d = u16s(&frame.data).flat_map(u16::to_be_bytes).collect();
            let maxval = bits.map_or(65535, |b| (1u32 << b) - 1);
            (d, maxval, Scaling::Maxval { maxval })
        }
    };
    // A maxval below 256 means one byte per sample; 16-bit data keeps two.
    let data = if maxval < 256 && data.len() != frame.data.len() / fmt.bytes_per_pixel() {
        data.chunks_exact(2).map(|c| c[1]).collect()
    } else {
        data
    };
    let mut f = io::BufWriter::new(fs::File::create(path)?);
    write!(f, "P5\n# Undique frame {}, {fmt:?}\n{} {}\n{maxval}\n", frame.header.frame_id, frame.header.width, frame.header.height)?;
    f.write_all(&data)?;
    f.flush()?;
    Ok(scaling)
}

/// `.npy` v1.0 header for a C-order array of `descr` and `shape`.
pub fn npy_header(descr: &str, shape: &[usize]) -> Vec<u8> {
    let dims = shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ");
    let dims = if shape.len() == 1 { format!("({dims},)") } else { format!("({dims})") };
    let mut dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {dims}, }}");
    let pad = (64 - (10 + dict.len() + 1) % 64) % 64;
    dict.extend(std::iter::repeat_n(' ', pad));
    dict.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out
}

/// Writes the raw values as `.npy`.
pub fn save_npy(path: &Path, frame: &ReceivedFrame) -> io::Result<()> {
    let fmt = checked_format(frame)?;
    let descr = match fmt {
        PixelFormat::Mono8 => "|u1",
        PixelFormat::Mono12 | PixelFormat::Mono16 | PixelFormat::Coord3dC16 => "<u2",
        PixelFormat::Float32 => "<f4",
    };
    let mut f = io::BufWriter::new(fs::File::create(path)?);
    f.write_all(&npy_header(descr, &[frame.header.height as usize, frame.header.width as usize]))?;
    f.write_all(&frame.data)?;
    f.flush()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::pixel_format_code;

    fn frame(fmt: PixelFormat, data: Vec<u8>, width: u16) -> ReceivedFrame {
        let mut f = ReceivedFrame::default();
        f.header.pixel_format = pixel_format_code(fmt);
        f.header.width = width;
        f.header.height = (data.len() / fmt.bytes_per_pixel() / width as usize) as u16;
        f.header.payload_len = data.len() as u32;
        f.data = data;
        f
    }

    fn png_pixels(path: &Path) -> (Vec<u8>, String) {
        let dec = png::Decoder::new(io::BufReader::new(fs::File::open(path).unwrap()));
        let mut r = dec.read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size().unwrap()];
        let n = r.next_frame(&mut buf).unwrap().buffer_size();
        buf.truncate(n);
        let text = r.info().uncompressed_latin1_text.iter().map(|t| t.text.clone()).collect();
        (buf, text)
    }

    #[test]
    fn header_is_aligned() {
        let h = npy_header("<u2", &[64, 64]);
        assert_eq!(h.len() % 64, 0);
        assert!(std::str::from_utf8(&h[10..]).unwrap().contains("'shape': (64, 64)"));
    }

    #[test]
    fn out_names_a_file_by_its_extension() {
        assert_eq!(file_kind(Path::new("trig.png")), Some("png"));
        assert_eq!(file_kind(Path::new("a/b/T.NPY")), Some("npy"));
        assert_eq!(file_kind(Path::new("frames")), None);
        assert_eq!(file_kind(Path::new("frames.d")), None);
    }

    #[test]
    fn codes_of_a_12_bit_converter_are_scaled_for_viewing_only() {
        let dir = std::env::temp_dir().join(format!("undique_save_{}", std::process::id()));
        let raw: Vec<u8> = [0u16, 1, 4095, 2048].iter().flat_map(|v| v.to_le_bytes()).collect();
        for fmt in [PixelFormat::Mono12, PixelFormat::Mono16] {
            let f = frame(fmt, raw.clone(), 2);
            let png = dir.join(format!("{fmt:?}.png"));
            let saved = save_frame(&png, &f, 12).unwrap();
            assert_eq!(saved.files, vec![png.clone()]);
            assert_eq!(saved.scaling, Some(Scaling::Codes { bits: 12, shift: 4 }));
            let (px, text) = png_pixels(&png);
            let px: Vec<u16> = px.chunks_exact(2).map(|c| u16::from_be_bytes([c[0], c[1]])).collect();
            assert_eq!(px, [0, 16, 65520, 32768]);
            assert!(text.contains("12-bit codes x 16"), "{text}");
            // The raw codes stay raw in .npy and .bin.
            let npy = dir.join(format!("{fmt:?}.npy"));
            assert_eq!(save_frame(&npy, &f, 12).unwrap().scaling, None);
            assert!(fs::read(&npy).unwrap().ends_with(&raw));
            let bin = dir.join(format!("{fmt:?}.bin"));
            save_frame(&bin, &f, 12).unwrap();
            assert_eq!(fs::read(&bin).unwrap(), raw);
            let pgm = dir.join(format!("{fmt:?}.pgm"));
            assert_eq!(save_frame(&pgm, &f, 12).unwrap().scaling, Some(Scaling::Maxval { maxval: 4095 }));
            let p = fs::read(&pgm).unwrap();
            assert!(p.starts_with(b"P5\n") && p.windows(6).any(|w| w == b"\n4095\n"));
            assert!(p.ends_with(&[0, 0, 0, 1, 0x0f, 0xff, 0x08, 0x00]));
        }
        // A 16-bit converter fills Mono16: nothing to scale.
        let f = frame(PixelFormat::Mono16, raw.clone(), 2);
        assert_eq!(save_png(&dir.join("m16.png"), &f, 16).unwrap(), Scaling::None);
        // A directory gets both a PNG and a .npy.
        let saved = save_frame(&dir.join("frames"), &f, 12).unwrap();
        assert_eq!(saved.files.len(), 2);
        assert!(saved.files.iter().all(|p| p.is_file()));
        let _ = fs::remove_dir_all(&dir);
    }
}
