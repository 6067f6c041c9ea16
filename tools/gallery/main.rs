//! The gallery: the paper's three examples (section 4, figures 5 to 7) run
//! at full size, drawn, and written up in `docs/gallery.md` with their
//! pictures, the command that made them, their run time and the comparison
//! with the expected physics.
//!
//! ```text
//! cargo run --release --example gallery                  # all three, remakes docs/gallery.md
//! cargo run --release --example gallery -- --only fig6   # one figure (the page keeps the others)
//! ```
//!
//! The examples only simulate and analyse (`fig5.rs`, `fig6.rs`, `fig7.rs`,
//! run small by `tests/paper_fig*.rs`); this program draws their numbers
//! through the library's picture code (`undique::output::{picture, plot}`)
//! and writes the page. Each figure's section of the page is kept between
//! markers, so a run of one figure leaves the others' sections as they were.

mod fig5;
mod fig6;
mod fig7;
mod figure;

use clap::Parser;
use figure::{FigureReport, ImagePanel};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;
use undique::output::picture::{draw_sheet_png, ImageSpec};
use undique::output::plot::draw_plot_png;

const FIGURES: [&str; 3] = ["fig5", "fig6", "fig7"];

#[derive(Parser, Debug)]
#[command(about = "Run the paper's examples at full size and write docs/gallery.md with their pictures")]
struct Args {
    /// Figures to run, comma-separated (fig5, fig6, fig7) [default: all].
    #[arg(long, value_delimiter = ',')]
    only: Vec<String>,
    /// Run at the tests' small size instead (quick look; not for the committed page).
    #[arg(long)]
    small: bool,
    /// Directory of the pictures.
    #[arg(long, default_value = "docs/gallery")]
    pictures: PathBuf,
    /// The page to write.
    #[arg(long, default_value = "docs/gallery.md")]
    page: PathBuf,
}

fn main() -> ExitCode {
    let args = Args::parse();
    for f in &args.only {
        if !FIGURES.contains(&f.as_str()) {
            eprintln!("error: --only {f}: the figures are {}", FIGURES.join(", "));
            return ExitCode::from(2);
        }
    }
    let wanted = |id: &str| args.only.is_empty() || args.only.iter().any(|f| f == id);
    if let Err(e) = std::fs::create_dir_all(&args.pictures) {
        eprintln!("error: cannot create {}: {e}", args.pictures.display());
        return ExitCode::FAILURE;
    }
    let mut sections = Vec::new();
    let mut failed = false;
    for id in FIGURES.into_iter().filter(|id| wanted(id)) {
        eprintln!("gallery: running {id} ({} size) ...", if args.small { "test" } else { "gallery" });
        let t0 = Instant::now();
        let report = match (id, args.small) {
            ("fig5", false) => fig5::run(&fig5::Size::gallery()),
            ("fig5", true) => fig5::run(&fig5::Size::test()),
            ("fig6", false) => fig6::run(&fig6::gallery()),
            ("fig6", true) => fig6::run(&fig6::test()),
            ("fig7", false) => fig7::run(&fig7::Size::gallery()),
            _ => fig7::run(&fig7::Size::test()),
        };
        let report = match report {
            Ok(r) => r,
            Err(e) => {
                eprintln!("error: {id}: {e}");
                failed = true;
                continue;
            }
        };
        eprintln!("gallery: {id} done in {:.0} s", t0.elapsed().as_secs_f64());
        match draw(&report, &args.pictures, &args.page) {
            Ok(section) => sections.push((id, section)),
            Err(e) => {
                eprintln!("error: {id}: drawing: {e}");
                failed = true;
            }
        }
        for c in report.checks.iter().filter(|c| !c.holds) {
            eprintln!("warning: {id}: check does not hold: {}: expected {}, measured {}", c.what, c.expected, c.measured);
        }
    }
    if let Err(e) = write_page(&args.page, &sections) {
        eprintln!("error: {}: {e}", args.page.display());
        return ExitCode::FAILURE;
    }
    eprintln!("gallery: wrote {} and its pictures in {}", args.page.display(), args.pictures.display());
    if failed { ExitCode::FAILURE } else { ExitCode::SUCCESS }
}

fn spec(p: &ImagePanel) -> ImageSpec<'_> {
    let mut s = ImageSpec::new(&p.values, p.width, p.height);
    s.tone = p.tone;
    s.unit = p.unit.clone();
    s.title = p.name.replace('_', " ");
    s.fov_mrad = p.fov_mrad;
    s.target_px = 200;
    // A sheet's tiles are as wide as their widest caption: wrap captions to
    // about the drawn image and its colour bar (some 6.5 pixels a character).
    let drawn_px = p.width.max(p.height) * (s.target_px / p.width.max(p.height)).max(1);
    s.caption = p.caption.split('\n').flat_map(|line| wrap(line, (drawn_px + 100) * 2 / 13)).collect();
    s
}

/// `line` broken at spaces into lines of at most `width` characters (a
/// longer word stays whole).
fn wrap(line: &str, width: usize) -> Vec<String> {
    let mut lines = vec![String::new()];
    for word in line.split_whitespace() {
        let last = lines.last_mut().expect("never empty");
        if !last.is_empty() && last.chars().count() + 1 + word.chars().count() > width {
            lines.push(word.to_string());
        } else {
            if !last.is_empty() {
                last.push(' ');
            }
            last.push_str(word);
        }
    }
    lines
}

/// One picture of several of a figure's images side by side.
struct SheetLayout {
    /// File stem of the picture.
    stem: &'static str,
    /// One colour scale for all its images, so that they can be compared by
    /// eye (channels of one polarization measurement); otherwise each has its own.
    common_scale: bool,
    /// Which images (by `ImagePanel::name`) it holds; an image goes on the
    /// first sheet that takes it.
    takes: fn(&str) -> bool,
}

/// How each figure's images are grouped into pictures.
fn layout(id: &str) -> Vec<SheetLayout> {
    let sheet = |stem, common_scale, takes| SheetLayout { stem, common_scale, takes };
    match id {
        "fig5" => vec![
            sheet("fig5_gated", false, |n| n.ends_with("_gated")),
            sheet("fig5_range", false, |n| n.ends_with("_range")),
        ],
        "fig6" => vec![sheet("fig6_star", false, |_| true)],
        "fig7" => vec![
            sheet("fig7_single", true, |n| n.starts_with("fig7_single_")),
            sheet("fig7_predicted", true, |n| n.starts_with("fig7_predicted_")),
            sheet("fig7_all_orders", true, |n| n.starts_with("fig7_multiple_") && !n.contains("only") && !n.contains("anisotropy")),
            sheet("fig7_halo", false, |_| true),
        ],
        _ => Vec::new(),
    }
}

/// The report's images in their sheets, in the order of [`layout`]; images
/// no sheet takes go on a last one of their own.
fn sheets(report: &FigureReport) -> Vec<(String, bool, Vec<&ImagePanel>)> {
    let layouts = layout(report.id);
    let mut out: Vec<(String, bool, Vec<&ImagePanel>)> = layouts.iter().map(|l| (l.stem.to_string(), l.common_scale, Vec::new())).collect();
    let mut rest = Vec::new();
    for p in &report.images {
        match layouts.iter().position(|l| (l.takes)(&p.name)) {
            Some(k) => out[k].2.push(p),
            None => rest.push(p),
        }
    }
    out.push((format!("{}_other", report.id), false, rest));
    out.retain(|s| !s.2.is_empty());
    out
}

/// Draws the report's pictures and returns its section of the page.
fn draw(report: &FigureReport, dir: &Path, page: &Path) -> Result<String, String> {
    let rel = relative(dir, page);
    let mut md = String::new();
    md.push_str(&format!("## {}\n\n{}\n\n", report.title, report.notes.trim()));
    let scenes: Vec<String> = report.scenes.iter().map(|s| format!("[`{0}`](../{0})", s.display())).collect();
    md.push_str(&format!(
        "Made by `cargo run --release --example gallery -- --only {}` from {}: {} photons in all, {:.0} CPU s ({:.0} s wall) on this machine.\n\n",
        report.id,
        scenes.join(", "),
        report.photons,
        report.cpu_s,
        report.wall_s
    ));
    for (stem, common_scale, panels) in sheets(report) {
        let name = format!("{stem}.png");
        let specs: Vec<ImageSpec> = panels.iter().map(|p| spec(p)).collect();
        // Up to five in a row (a truth and four optical depths), else rows of four.
        let columns = if specs.len() <= 5 { specs.len() } else { 4 };
        draw_sheet_png(&dir.join(&name), "", &specs, columns, common_scale).map_err(|e| e.to_string())?;
        md.push_str(&format!("![{stem}]({rel}/{name})\n\n"));
    }
    for p in &report.plots {
        let name = format!("{}.png", p.name);
        draw_plot_png(&dir.join(&name), &p.plot).map_err(|e| e.to_string())?;
        md.push_str(&format!("![{}]({rel}/{name})\n\n", p.plot.title));
    }
    md.push_str("| check | expected | measured | holds |\n|---|---|---|---|\n");
    for c in &report.checks {
        let cell = |t: &str| t.replace('|', "\\|");
        md.push_str(&format!("| {} | {} | {} | {} |\n", cell(&c.what), cell(&c.expected), cell(&c.measured), if c.holds { "yes" } else { "**no**" }));
    }
    md.push('\n');
    Ok(md)
}

/// `dir` as seen from the page's directory (both relative to the working directory).
fn relative(dir: &Path, page: &Path) -> String {
    let page_dir = page.parent().unwrap_or(Path::new(""));
    dir.strip_prefix(page_dir).unwrap_or(dir).display().to_string()
}

const HEAD: &str = "# Gallery: the paper's examples

The three examples of the Undique paper (section 4, figures 5 to 7), rerun by
this code at full size. Each section gives the pictures, the command that made
them, the run time, and the comparison with the physics the example is meant
to show. The same code runs small in `cargo test --release`
(`tests/paper_fig5.rs`, `tests/paper_fig6.rs`, `tests/paper_fig7.rs`), where
the comparisons are asserted with their statistical margins.

Everything on this page (text between the markers included) is written by

```sh
cargo run --release --example gallery
```

(`tools/gallery/`); `-- --only fig6` reruns one figure and keeps the others.
";

/// The CPU model and core count, for the run times.
fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| t.lines().find(|l| l.starts_with("model name")).and_then(|l| l.split_once(':')).map(|(_, m)| m.trim().to_string()))
        .unwrap_or_else(|| "an unknown CPU".into());
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    format!("{cores} cores of {cpu} (a shared development machine; CPU s are the process's user + system time)")
}

fn marker(id: &str, end: bool) -> String {
    format!("<!-- gallery:{id}:{} -->", if end { "end" } else { "begin" })
}

/// Writes the page: the new sections, and for the figures not rerun, their
/// sections from the existing page.
fn write_page(page: &Path, sections: &[(&str, String)]) -> std::io::Result<()> {
    let old = std::fs::read_to_string(page).unwrap_or_default();
    let mut out = String::from(HEAD);
    out.push_str(&format!("Times are those of the last run, on {}.\n\n", machine()));
    for id in FIGURES {
        let body = match sections.iter().find(|(i, _)| *i == id) {
            Some((_, s)) => Some(s.clone()),
            None => {
                let (b, e) = (marker(id, false), marker(id, true));
                old.find(&b).and_then(|i| old[i + b.len()..].find(&e).map(|j| old[i + b.len()..i + b.len() + j].trim().to_string() + "\n"))
            }
        };
        if let Some(body) = body {
            out.push_str(&format!("{}\n{}\n{}\n\n", marker(id, false), body.trim_end(), marker(id, true)));
        }
    }
    std::fs::write(page, out)
}
