//! `image.png`: the gated, analyzed energy image, either as a colour picture
//! a person can look at (robust tone scale, colour bar, scale bar, caption:
//! the default) or as exact 16-bit linear grayscale for reading values off.

use super::picture::{self, fmt_num, ImageSpec};
use super::tone::{Scale, Tone, DEFAULT_PERCENTILE};
use super::{write_bytes_atomic, OutputError};
use crate::engine::result::RenderResult;
use crate::scene::{Analyzer, Scene};
use serde::Serialize;
use std::fmt;
use std::path::Path;

/// How `image.png` is made (`render --image-scale`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ImageScale {
    /// Colour picture on a tone scale (percentile by default, or log).
    Picture(Scale),
    /// 16-bit grayscale, linear, the brightest pixel at 65535 (no decoration).
    Linear16,
}

impl Default for ImageScale {
    fn default() -> Self {
        ImageScale::Picture(Scale::Percentile(DEFAULT_PERCENTILE))
    }
}

impl ImageScale {
    /// `percentile[:P]` (0 < P ≤ 100, default 98), `log[:DECADES]`
    /// (default 3), `max` or `linear` (16-bit).
    pub fn parse(s: &str) -> Result<ImageScale, String> {
        let (kind, arg) = match s.trim().split_once(':') {
            Some((k, a)) => (k.trim(), Some(a.trim())),
            None => (s.trim(), None),
        };
        let number = |what: &str, lo_exclusive: f64, hi: f64, default: f64| -> Result<f64, String> {
            match arg {
                None => Ok(default),
                Some(a) => match a.parse::<f64>() {
                    Ok(v) if v.is_finite() && v > lo_exclusive && v <= hi => Ok(v),
                    _ => Err(format!("`{s}`: the {what} must be a number in ({lo_exclusive}, {hi}]")),
                },
            }
        };
        let no_arg = |scale: ImageScale| match arg {
            None => Ok(scale),
            Some(_) => Err(format!("`{s}`: `{kind}` takes no `:` value")),
        };
        match kind {
            "percentile" => Ok(ImageScale::Picture(Scale::Percentile(number("percentile", 0.0, 100.0, DEFAULT_PERCENTILE)?))),
            "log" => Ok(ImageScale::Picture(Scale::Log { decades: number("number of decades", 0.0, 30.0, 3.0)? })),
            "max" => no_arg(ImageScale::Picture(Scale::Max)),
            "linear" => no_arg(ImageScale::Linear16),
            _ => Err(format!(
                "unknown image scale `{s}` (expected percentile[:P], log[:DECADES], max or linear)"
            )),
        }
    }
}

impl fmt::Display for ImageScale {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ImageScale::Picture(s) => write!(f, "{s}"),
            ImageScale::Linear16 => write!(f, "linear"),
        }
    }
}

/// How `image.png` was scaled, with its numbers (for summary.json).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ImageReport {
    /// `percentile`, `log`, `max` or `linear` (16-bit grayscale).
    pub scale: &'static str,
    /// Energy at the top of the colour map (or at 65535), J.
    pub top_j: f64,
    /// Energy at the bottom of the colour map, J (0; the floor of a log scale).
    pub floor_j: f64,
    pub percentile: Option<f64>,
    pub decades: Option<f64>,
    /// `inferno`, or null for the grayscale image.
    pub colour_map: Option<&'static str>,
    /// Pixels above `top_j`, shown in the top colour.
    pub clipped_pixels: usize,
    /// Energy of one count of the 16-bit image, J; null for the colour picture.
    pub j_per_count: Option<f64>,
    /// The brightest pixel of the gated image, J.
    pub max_j: f64,
    /// The scale in words, as in the PNG's Comment chunk.
    pub description: String,
}

/// Writes `image.png` in the chosen scale.
pub(super) fn write_image(path: &Path, scene: &Scene, result: &RenderResult, scale: ImageScale) -> Result<ImageReport, OutputError> {
    let energy = result.gated_image(scene.camera.gate, &scene.camera.analyzer);
    let gray = to_counts(&energy, result.width, result.height);
    match scale {
        ImageScale::Linear16 => {
            write_png16(path, &gray)?;
            Ok(ImageReport {
                scale: "linear",
                top_j: gray.max_j,
                floor_j: 0.0,
                percentile: None,
                decades: None,
                colour_map: None,
                clipped_pixels: 0,
                j_per_count: Some(gray.j_per_count),
                max_j: gray.max_j,
                description: linear_comment(&gray),
            })
        }
        ImageScale::Picture(tone_scale) => {
            let spec = ImageSpec {
                tone: Tone::Intensity,
                scale: tone_scale,
                title: scene.name.clone(),
                caption: caption(scene, result),
                fov_mrad: scene.camera.fov_rad() * 1e3,
                scale_bar_at_m: Some(scene.camera.focus_distance_m).filter(|d| d.is_finite()),
                ..ImageSpec::new(&energy, result.width, result.height)
            };
            let fitted = picture::draw_image_png(path, &spec)?;
            Ok(ImageReport {
                scale: match tone_scale {
                    Scale::Percentile(_) => "percentile",
                    Scale::Log { .. } => "log",
                    Scale::Max => "max",
                },
                top_j: fitted.high,
                floor_j: fitted.low,
                percentile: match tone_scale {
                    Scale::Percentile(p) => Some(p),
                    _ => None,
                },
                decades: match tone_scale {
                    Scale::Log { decades } => Some(decades),
                    _ => None,
                },
                colour_map: Some(fitted.map.name()),
                clipped_pixels: fitted.clipped_pixels,
                j_per_count: None,
                max_j: gray.max_j,
                description: fitted.describe("J"),
            })
        }
    }
}

/// The caption lines of `image.png`: gate, analyzer, photons and mode.
pub(super) fn caption(scene: &Scene, r: &RenderResult) -> Vec<String> {
    let g = scene.camera.gate;
    let range = |t: f64| super::csv::range_of_time_m(t, r.refractive_index);
    vec![
        format!(
            "gate {} ns + {} ns (range {}–{} m), analyzer: {}",
            fmt_num(g.delay_s * 1e9),
            fmt_num(g.width_s * 1e9),
            fmt_num(range(g.delay_s)),
            fmt_num(range(g.delay_s + g.width_s)),
            analyzer_words(&scene.camera.analyzer)
        ),
        format!("{} photons, {}, seed {}; energy per pixel in the gate, J", r.photons, r.mode, r.seed),
    ]
}

fn analyzer_words(a: &Analyzer) -> String {
    let mut parts = Vec::new();
    if let Some(r) = a.retarder {
        parts.push(format!(
            "retarder {}° at {}°",
            fmt_num(r.retardance_rad.to_degrees()),
            fmt_num(r.fast_axis_rad.to_degrees())
        ));
    }
    if let Some(p) = a.polarizer {
        parts.push(format!("polarizer at {}°", fmt_num(p.axis_rad.to_degrees())));
    }
    if parts.is_empty() {
        "none".into()
    } else {
        parts.join(", then ")
    }
}

fn linear_comment(img: &GrayImage16) -> String {
    format!("linear scale, {:e} J per count", img.j_per_count)
}

/// A 16-bit grayscale image with its linear energy scale.
#[derive(Clone, Debug, PartialEq)]
pub struct GrayImage16 {
    pub width: usize,
    pub height: usize,
    /// Row-major counts, row 0 at the top.
    pub counts: Vec<u16>,
    /// Energy of one count, J: pixel energy ≈ count × `j_per_count`. Zero for
    /// an all-black image (no positive energy anywhere).
    pub j_per_count: f64,
    /// Largest pixel energy, J (the one mapped to 65535); 0 when all black.
    pub max_j: f64,
}

/// The scene's gated image (`RenderResult::gated_image` with the camera's
/// gate and analyzer), scaled linearly so the brightest pixel is 65535.
/// Negative or non-finite pixel energies map to 0.
pub fn gated_image_counts(result: &RenderResult, scene: &Scene) -> GrayImage16 {
    let energy = result.gated_image(scene.camera.gate, &scene.camera.analyzer);
    to_counts(&energy, result.width, result.height)
}

fn to_counts(energy: &[f64], width: usize, height: usize) -> GrayImage16 {
    let max_j = energy.iter().copied().filter(|v| v.is_finite() && *v > 0.0).fold(0.0f64, f64::max);
    let j_per_count = if max_j > 0.0 { max_j / 65535.0 } else { 0.0 };
    let counts = energy
        .iter()
        .map(|&v| {
            if j_per_count > 0.0 && v.is_finite() && v > 0.0 {
                (v / j_per_count).round().min(65535.0) as u16
            } else {
                0
            }
        })
        .collect();
    GrayImage16 { width, height, counts, j_per_count, max_j }
}

/// Encodes `img` as a 16-bit grayscale PNG (big-endian samples, as PNG
/// requires) and writes it atomically.
pub(super) fn write_png16(path: &Path, img: &GrayImage16) -> Result<(), OutputError> {
    let mut bytes = Vec::new();
    encode(&mut bytes, img).map_err(|source| OutputError::Png { path: path.to_path_buf(), source })?;
    write_bytes_atomic(path, &bytes)
}

fn encode(out: &mut Vec<u8>, img: &GrayImage16) -> Result<(), ::png::EncodingError> {
    let mut enc = ::png::Encoder::new(out, img.width as u32, img.height as u32);
    enc.set_color(::png::ColorType::Grayscale);
    enc.set_depth(::png::BitDepth::Sixteen);
    enc.add_text_chunk("Software".into(), format!("undique {}", env!("CARGO_PKG_VERSION")))?;
    enc.add_text_chunk("Comment".into(), linear_comment(img))?;
    let mut writer = enc.write_header()?;
    let data: Vec<u8> = img.counts.iter().flat_map(|c| c.to_be_bytes()).collect();
    writer.write_image_data(&data)?;
    writer.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scale_maps_max_to_65535() {
        let img = to_counts(&[0.0, 100e-15, 65535e-15, -1e-15, f64::NAN, 3e-15], 3, 2);
        assert_eq!(img.counts, vec![0, 100, 65535, 0, 0, 3]);
        assert!((img.j_per_count / 1e-15 - 1.0).abs() < 1e-12);
        assert_eq!(img.max_j, 65535e-15);
        let black = to_counts(&[0.0; 6], 3, 2);
        assert_eq!(black.counts, vec![0; 6]);
        assert_eq!(black.j_per_count, 0.0);
    }
}
