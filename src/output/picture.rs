//! Pictures of images for people: an image tone-mapped to colour (see
//! [`super::tone`]), enlarged to a readable size, with a colour bar and its
//! values, a scale bar in mrad and caption lines; and sheets of several such
//! images side by side. `image.png`, `contact_sheet.png` and the gallery
//! (tools/gallery) all draw through here.
//!
//! Pictures are 8-bit palette PNGs of a few hundred pixels (tens of kB):
//! text is drawn by plotters from the embedded DejaVu Sans (no system font
//! library).

use super::tone::{Scale, Tone, ToneScale};
use super::{write_bytes_atomic, OutputError};
use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};
use std::path::Path;
use std::sync::Once;

/// Registers the embedded font under the family names plotters is asked for
/// ("sans-serif", "serif", "monospace"). Every drawing entry point calls it;
/// plotters built with `ab_glyph` has no font until this runs.
pub fn register_fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        for family in ["sans-serif", "serif", "monospace"] {
            // DejaVu Sans is a valid font: registration cannot fail.
            let _ = register_font(family, FontStyle::Normal, dejavu::sans::regular());
            let _ = register_font(family, FontStyle::Bold, dejavu::sans::bold());
        }
    });
}

/// One image to draw.
#[derive(Clone, Debug)]
pub struct ImageSpec<'a> {
    /// Row-major values, row 0 at the top; `width × height` of them.
    pub values: &'a [f64],
    pub width: usize,
    pub height: usize,
    pub tone: Tone,
    pub scale: Scale,
    /// Unit of the values (`J`, `m`, or empty).
    pub unit: String,
    /// Bold line above the image (empty for none).
    pub title: String,
    /// Lines under the image.
    pub caption: Vec<String>,
    /// Full field of view across the image, mrad, for the scale bar (0: none).
    pub fov_mrad: f64,
    /// Distance at which the scale bar also gives metres (the focus), if any.
    pub scale_bar_at_m: Option<f64>,
    /// Longer side of the drawn image, pixels (the image is enlarged by a
    /// whole factor up to it; never shrunk).
    pub target_px: usize,
}

impl<'a> ImageSpec<'a> {
    /// An intensity image with the default scale and no text.
    pub fn new(values: &'a [f64], width: usize, height: usize) -> Self {
        ImageSpec {
            values,
            width,
            height,
            tone: Tone::Intensity,
            scale: Scale::default(),
            unit: "J".into(),
            title: String::new(),
            caption: Vec::new(),
            fov_mrad: 0.0,
            scale_bar_at_m: None,
            target_px: 384,
        }
    }
}

/// An RGB raster, 3 bytes a pixel, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Rgb {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

impl Rgb {
    fn white(width: usize, height: usize) -> Rgb {
        Rgb { width, height, data: vec![255; width * height * 3] }
    }

    fn blit(&mut self, src: &Rgb, x0: usize, y0: usize) {
        for y in 0..src.height.min(self.height.saturating_sub(y0)) {
            let w = src.width.min(self.width.saturating_sub(x0));
            let d = ((y0 + y) * self.width + x0) * 3;
            let s = y * src.width * 3;
            self.data[d..d + w * 3].copy_from_slice(&src.data[s..s + w * 3]);
        }
    }
}

const MARGIN: usize = 10;
const TITLE_H: usize = 22;
const LINE_H: usize = 16;
const BAR_W: usize = 16;
const BAR_LABELS_W: usize = 78;
const TEXT: RGBColor = RGBColor(20, 20, 20);

fn check_dims(spec: &ImageSpec) -> Result<(), OutputError> {
    let n = spec.width.checked_mul(spec.height);
    if spec.width == 0 || spec.height == 0 || n != Some(spec.values.len()) || spec.width > 8192 || spec.height > 8192 {
        return Err(OutputError::Inconsistent(format!(
            "image of {} values cannot be {}×{} pixels (1 to 8192 a side)",
            spec.values.len(),
            spec.width,
            spec.height
        )));
    }
    Ok(())
}

fn zoom(spec: &ImageSpec) -> usize {
    (spec.target_px / spec.width.max(spec.height)).max(1)
}

/// Draws `spec` with its own colour bar; returns the picture and its scale.
pub fn render_image(spec: &ImageSpec) -> Result<(Rgb, ToneScale), OutputError> {
    check_dims(spec)?;
    let scale = ToneScale::fit(spec.values, spec.tone, spec.scale);
    let pic = render_with_scale(spec, &scale, true)?;
    Ok((pic, scale))
}

/// Draws `spec` on a given scale, with or without a colour bar beside it.
pub fn render_with_scale(spec: &ImageSpec, scale: &ToneScale, colour_bar: bool) -> Result<Rgb, OutputError> {
    check_dims(spec)?;
    register_fonts();
    let k = zoom(spec);
    let (img_w, img_h) = (spec.width * k, spec.height * k);
    let title_h = if spec.title.is_empty() { 0 } else { TITLE_H };
    let bar_w = if colour_bar { MARGIN + BAR_W + BAR_LABELS_W } else { 0 };
    let width = (MARGIN + img_w + bar_w + MARGIN).max(caption_width(spec) + 2 * MARGIN);
    let height = MARGIN + title_h + img_h + 4 + caption_gap(spec, colour_bar) + spec.caption.len() * LINE_H + MARGIN;
    let mut pic = Rgb::white(width, height);
    let (x0, y0) = (MARGIN, MARGIN + title_h);
    for row in 0..spec.height {
        for col in 0..spec.width {
            let c = scale.rgb(spec.values[row * spec.width + col]);
            for dy in 0..k {
                let line = ((y0 + row * k + dy) * width + x0 + col * k) * 3;
                for dx in 0..k {
                    pic.data[line + dx * 3..line + dx * 3 + 3].copy_from_slice(&c);
                }
            }
        }
    }
    draw_decorations(&mut pic, spec, scale, (x0, y0, img_w, img_h), colour_bar).map_err(drawing_error)?;
    Ok(pic)
}

/// Room between the image and its caption: the "no range" swatch sits under
/// the colour bar, where the caption would otherwise run into it.
fn caption_gap(spec: &ImageSpec, colour_bar: bool) -> usize {
    if colour_bar && has_no_range(spec) { LINE_H } else { 0 }
}

fn has_no_range(spec: &ImageSpec) -> bool {
    matches!(spec.tone, Tone::Range { .. }) && spec.values.iter().any(|v| v.is_nan())
}

fn caption_width(spec: &ImageSpec) -> usize {
    // DejaVu Sans at 12 px averages about 6.5 px a character.
    spec.caption.iter().chain(std::iter::once(&spec.title)).map(|l| l.chars().count() * 13 / 2).max().unwrap_or(0)
}

fn drawing_error<E: std::fmt::Display>(e: E) -> OutputError {
    OutputError::Inconsistent(format!("drawing failed: {e}"))
}

type Area<'b> = DrawingArea<BitMapBackend<'b>, plotters::coord::Shift>;

fn draw_decorations(
    pic: &mut Rgb,
    spec: &ImageSpec,
    scale: &ToneScale,
    (x0, y0, img_w, img_h): (usize, usize, usize, usize),
    colour_bar: bool,
) -> Result<(), Box<dyn std::error::Error>> {
    let (w, h) = (pic.width as u32, pic.height as u32);
    let root: Area = BitMapBackend::with_buffer(&mut pic.data, (w, h)).into_drawing_area();
    let font = |size: u32| ("sans-serif", size).into_font().color(&TEXT);
    if !spec.title.is_empty() {
        root.draw_text(&spec.title, &("sans-serif", 15, FontStyle::Bold).into_font().color(&TEXT), (x0 as i32, (MARGIN + 2) as i32))?;
    }
    let (xi, yi, wi, hi) = (x0 as i32, y0 as i32, img_w as i32, img_h as i32);
    root.draw(&Rectangle::new([(xi - 1, yi - 1), (xi + wi, yi + hi)], TEXT.stroke_width(1)))?;
    for (i, line) in spec.caption.iter().enumerate() {
        root.draw_text(line, &font(12), (xi, yi + hi + 6 + (caption_gap(spec, colour_bar) + i * LINE_H) as i32))?;
    }
    if spec.fov_mrad > 0.0 && spec.fov_mrad.is_finite() {
        draw_scale_bar(&root, spec, (xi, yi, wi, hi))?;
    }
    if colour_bar {
        draw_colour_bar(&root, spec, scale, (xi + wi + MARGIN as i32, yi, hi))?;
    }
    root.present()?;
    Ok(())
}

/// A "nice" length (1, 2 or 5 × 10^k) not above `max`.
fn nice_below(max: f64) -> f64 {
    let p = 10f64.powf(max.log10().floor());
    [5.0, 2.0, 1.0].into_iter().map(|m| m * p).find(|&v| v <= max).unwrap_or(p)
}

fn draw_scale_bar(root: &Area, spec: &ImageSpec, (xi, yi, wi, hi): (i32, i32, i32, i32)) -> Result<(), Box<dyn std::error::Error>> {
    let mrad_per_px = spec.fov_mrad / wi as f64;
    let len_mrad = nice_below(spec.fov_mrad / 4.0);
    let len_px = (len_mrad / mrad_per_px).round() as i32;
    if len_px < 4 {
        return Ok(());
    }
    let mut label = format!("{} mrad", fmt_num(len_mrad));
    if let Some(d) = spec.scale_bar_at_m.filter(|d| d.is_finite() && *d > 0.0) {
        label += &format!(" = {} m at {} m", fmt_num(len_mrad * 1e-3 * d), fmt_num(d));
    }
    let (bx, by) = (xi + 8, yi + hi - 10);
    let text_w = label.chars().count() as i32 * 7;
    // An opaque backdrop: a translucent one blends with every pixel under it
    // into colours the palette does not hold.
    root.draw(&Rectangle::new([(bx - 4, by - 20), (bx + len_px.max(text_w) + 4, by + 6)], RGBColor(45, 45, 45).filled()))?;
    root.draw(&Rectangle::new([(bx, by), (bx + len_px, by + 3)], WHITE.filled()))?;
    root.draw_text(&label, &("sans-serif", 11).into_font().color(&WHITE), (bx, by - 17))?;
    Ok(())
}

fn draw_colour_bar(root: &Area, spec: &ImageSpec, scale: &ToneScale, (bx, by, bh): (i32, i32, i32)) -> Result<(), Box<dyn std::error::Error>> {
    let font = ("sans-serif", 11).into_font().color(&TEXT);
    for y in 0..bh {
        let t = 1.0 - (y as f64 + 0.5) / bh as f64;
        let c = scale.map.at(t);
        root.draw(&Rectangle::new([(bx, by + y), (bx + BAR_W as i32, by + y + 1)], RGBColor(c[0], c[1], c[2]).filled()))?;
    }
    root.draw(&Rectangle::new([(bx - 1, by - 1), (bx + BAR_W as i32, by + bh)], TEXT.stroke_width(1)))?;
    let unit = if spec.unit.is_empty() { String::new() } else { format!(" {}", spec.unit) };
    if !scale.has_range() {
        root.draw_text(&format!("all {}{unit}", fmt_num(scale.low)), &font, (bx + BAR_W as i32 + 4, by + bh - 12))?;
        return Ok(());
    }
    for i in 0..=4 {
        let t = i as f64 / 4.0;
        let y = by + ((1.0 - t) * (bh - 1) as f64).round() as i32;
        root.draw(&PathElement::new(vec![(bx + BAR_W as i32, y), (bx + BAR_W as i32 + 3, y)], TEXT))?;
        let mut label = fmt_num(scale.value_at(t));
        if i == 4 {
            label += &unit;
            if scale.clipped_pixels > 0 && matches!(scale.scale, Scale::Percentile(_)) {
                label = format!("≥ {label}");
            }
        }
        root.draw_text(&label, &font, (bx + BAR_W as i32 + 7, (y - 6).clamp(by - 2, by + bh - 12)))?;
    }
    if has_no_range(spec) {
        let y = by + bh + 6;
        let g = super::tone::NO_VALUE_RGB;
        root.draw(&Rectangle::new([(bx, y), (bx + BAR_W as i32, y + 10)], RGBColor(g[0], g[1], g[2]).filled()))?;
        root.draw_text("no range", &font, (bx + BAR_W as i32 + 5, y - 1))?;
    }
    Ok(())
}

/// A number for a label: 3 significant digits, exponent form outside 0.01…9999.
pub fn fmt_num(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let a = v.abs();
    if (0.01..10000.0).contains(&a) {
        let digits = (2 - a.log10().floor() as i32).max(0) as usize;
        let s = format!("{v:.digits$}");
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    } else {
        let s = format!("{v:.2e}");
        // 1.00e-15 → 1e-15, 2.50e-15 → 2.5e-15
        match s.split_once('e') {
            Some((m, e)) => {
                let m = if m.contains('.') { m.trim_end_matches('0').trim_end_matches('.') } else { m };
                format!("{m}e{e}")
            }
            None => s,
        }
    }
}

/// Draws one image to an 8-bit RGB PNG; returns the scale used.
pub fn draw_image_png(path: &Path, spec: &ImageSpec) -> Result<ToneScale, OutputError> {
    let (pic, scale) = render_image(spec)?;
    let text = vec![("Comment".to_string(), scale.describe(&spec.unit))];
    write_rgb_png(path, &pic, &text)?;
    Ok(scale)
}

/// Several images side by side, `columns` to a row, under a title.
/// With `common_scale`, one scale is fitted to all their values together
/// (their tone and scale are the first image's) and one colour bar is drawn
/// at the right; otherwise each image has its own. Returns the scales.
pub fn render_sheet(title: &str, cells: &[ImageSpec], columns: usize, common_scale: bool) -> Result<(Rgb, Vec<ToneScale>), OutputError> {
    register_fonts();
    let first = cells.first().ok_or_else(|| OutputError::Inconsistent("a sheet needs at least one image".into()))?;
    let scales: Vec<ToneScale> = if common_scale {
        let all: Vec<f64> = cells.iter().flat_map(|c| c.values.iter().copied()).collect();
        vec![ToneScale::fit(&all, first.tone, first.scale); cells.len()]
    } else {
        cells.iter().map(|c| ToneScale::fit(c.values, c.tone, c.scale)).collect()
    };
    let tiles: Vec<Rgb> =
        cells.iter().zip(&scales).map(|(c, s)| render_with_scale(c, s, !common_scale)).collect::<Result<_, _>>()?;
    let columns = columns.clamp(1, tiles.len());
    let rows = tiles.len().div_ceil(columns);
    let tile_w = tiles.iter().map(|t| t.width).max().unwrap_or(0);
    let tile_h = tiles.iter().map(|t| t.height).max().unwrap_or(0);
    let title_h = if title.is_empty() { 0 } else { TITLE_H + 4 };
    let bar_w = if common_scale { BAR_W + BAR_LABELS_W + MARGIN } else { 0 };
    let width = (columns * tile_w + bar_w + MARGIN).max(title.chars().count() * 17 / 2 + 2 * MARGIN);
    let height = title_h + rows * tile_h + MARGIN;
    let mut sheet = Rgb::white(width, height);
    for (i, t) in tiles.iter().enumerate() {
        sheet.blit(t, (i % columns) * tile_w, title_h + (i / columns) * tile_h);
    }
    let (w, h) = (width as u32, height as u32);
    (|| -> Result<(), Box<dyn std::error::Error>> {
        let root: Area = BitMapBackend::with_buffer(&mut sheet.data, (w, h)).into_drawing_area();
        if !title.is_empty() {
            root.draw_text(title, &("sans-serif", 15, FontStyle::Bold).into_font().color(&TEXT), (MARGIN as i32, MARGIN as i32))?;
        }
        if common_scale {
            let k = zoom(first);
            let bh = (first.height * k) as i32;
            let by = (title_h + MARGIN + if first.title.is_empty() { 0 } else { TITLE_H }) as i32;
            draw_colour_bar(&root, first, &scales[0], ((columns * tile_w) as i32, by, bh))?;
        }
        root.present()?;
        Ok(())
    })()
    .map_err(drawing_error)?;
    Ok((sheet, scales))
}

/// [`render_sheet`] to an 8-bit RGB PNG.
pub fn draw_sheet_png(path: &Path, title: &str, cells: &[ImageSpec], columns: usize, common_scale: bool) -> Result<Vec<ToneScale>, OutputError> {
    let (sheet, scales) = render_sheet(title, cells, columns, common_scale)?;
    let unit = cells.first().map(|c| c.unit.as_str()).unwrap_or("");
    let comment = if common_scale {
        format!("one scale for all {} images: {}", cells.len(), scales[0].describe(unit))
    } else {
        "each image on its own scale (its colour bar)".to_string()
    };
    write_rgb_png(path, &sheet, &[("Comment".into(), comment)])?;
    Ok(scales)
}

/// Encodes an RGB raster as an 8-bit palette PNG with text chunks (key,
/// text) and writes it atomically. A picture has few colours but thousands
/// of rare blends (antialiased text, translucent bands over each other):
/// the 256 most frequent colours make the palette and every other colour is
/// drawn in its nearest one (RGB distance), which a reader does not see and
/// which makes the file 2 to 3 times smaller than RGB.
pub fn write_rgb_png(path: &Path, pic: &Rgb, text: &[(String, String)]) -> Result<(), OutputError> {
    let png_err = |source| OutputError::Png { path: path.to_path_buf(), source };
    let (palette, indices) = to_palette(pic);
    let mut bytes = Vec::new();
    {
        let mut enc = ::png::Encoder::new(&mut bytes, pic.width as u32, pic.height as u32);
        enc.set_color(::png::ColorType::Indexed);
        enc.set_depth(::png::BitDepth::Eight);
        enc.set_palette(palette);
        enc.set_compression(::png::Compression::High);
        enc.add_text_chunk("Software".into(), format!("undique {}", env!("CARGO_PKG_VERSION"))).map_err(png_err)?;
        for (key, value) in text {
            // tEXt is Latin-1; iTXt carries the µ and ≥ of our units as UTF-8.
            enc.add_itxt_chunk(key.clone(), value.clone()).map_err(png_err)?;
        }
        let mut writer = enc.write_header().map_err(png_err)?;
        writer.write_image_data(&indices).map_err(png_err)?;
        writer.finish().map_err(png_err)?;
    }
    write_bytes_atomic(path, &bytes)
}

/// (palette as RGB triplets, one index a pixel); deterministic.
fn to_palette(pic: &Rgb) -> (Vec<u8>, Vec<u8>) {
    use std::collections::HashMap;
    let mut counts: HashMap<[u8; 3], usize> = HashMap::new();
    for p in pic.data.chunks_exact(3) {
        *counts.entry([p[0], p[1], p[2]]).or_default() += 1;
    }
    let mut by_count: Vec<([u8; 3], usize)> = counts.into_iter().collect();
    by_count.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    let palette: Vec<[u8; 3]> = by_count.iter().take(256).map(|c| c.0).collect();
    let mut index_of: HashMap<[u8; 3], u8> = palette.iter().enumerate().map(|(i, c)| (*c, i as u8)).collect();
    for (colour, _) in by_count.iter().skip(256) {
        let d2 = |p: &[u8; 3]| (0..3).map(|k| (p[k] as i32 - colour[k] as i32).pow(2)).sum::<i32>();
        let nearest = (0..palette.len()).min_by_key(|&i| d2(&palette[i])).unwrap_or(0);
        index_of.insert(*colour, nearest as u8);
    }
    let indices = pic.data.chunks_exact(3).map(|p| index_of[&[p[0], p[1], p[2]]]).collect();
    (palette.concat(), indices)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_are_short() {
        assert_eq!(fmt_num(1.5e-15), "1.5e-15");
        assert_eq!(fmt_num(1e-15), "1e-15");
        assert_eq!(fmt_num(12.5), "12.5");
        assert_eq!(fmt_num(100.0), "100");
        assert_eq!(fmt_num(0.25), "0.25");
        assert_eq!(nice_below(26.0), 20.0);
        assert_eq!(nice_below(5.0), 5.0);
    }

    #[test]
    fn degenerate_images_draw() {
        for values in [vec![0.0; 4], vec![f64::NAN; 4]] {
            for tone in [Tone::Intensity, Tone::Signed, Tone::Range { min_m: 1.0, max_m: 2.0 }] {
                let spec = ImageSpec { tone, fov_mrad: 10.0, caption: vec!["x".into()], ..ImageSpec::new(&values, 2, 2) };
                let (pic, _) = render_image(&spec).unwrap();
                assert_eq!(pic.data.len(), pic.width * pic.height * 3);
            }
        }
        assert!(render_image(&ImageSpec::new(&[1.0; 3], 2, 2)).is_err());
    }

    #[test]
    fn palette_keeps_frequent_colours_exactly() {
        // 300 colours: the 256 most frequent are kept, the rare ones snap to a neighbour.
        let mut data = Vec::new();
        for i in 0..300u32 {
            let n = if i < 256 { 10 } else { 1 };
            for _ in 0..n {
                data.extend_from_slice(&[(i % 256) as u8, (i / 256) as u8 * 100, 7]);
            }
        }
        let pic = Rgb { width: data.len() / 3, height: 1, data };
        let (palette, idx) = to_palette(&pic);
        assert_eq!(palette.len(), 256 * 3);
        for (p, &i) in pic.data.chunks_exact(3).zip(&idx).take(2560) {
            assert_eq!(p, &palette[3 * i as usize..3 * i as usize + 3]);
        }
    }
}
