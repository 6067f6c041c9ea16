//! The pictures `render` writes (image.png as a colour picture, waveform.png,
//! contact_sheet.png) and the drawing API the gallery calls: the files exist,
//! decode as 8-bit palette PNGs of modest size, say their scale in words and in
//! summary.json, and the command line refuses bad picture options clearly.

use std::fs;
use std::io::BufReader;
use std::path::{Path, PathBuf};
use std::process::Command;
use undique::engine::{self, ApertureSampling, Mode, RenderOptions};
use undique::output::picture::{draw_image_png, draw_sheet_png, ImageSpec};
use undique::output::plot::{draw_plot_png, draw_plot_svg, LinePlot, Series};
use undique::output::tone::{percentile, Scale, Tone, DEFAULT_PERCENTILE};
use undique::output::{write_outputs_with, GateSweep, ImageScale, OutputOptions};

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

/// (width, height, colour type, bit depth, pixel bytes, Comment text).
fn decode(path: &Path) -> (u32, u32, png::ColorType, png::BitDepth, Vec<u8>, Option<String>) {
    let mut decoder = png::Decoder::new(BufReader::new(fs::File::open(path).unwrap()));
    decoder.set_ignore_text_chunk(false);
    // Palette pictures come back as RGB.
    decoder.set_transformations(png::Transformations::EXPAND);
    let mut reader = decoder.read_info().unwrap();
    let comment = {
        let info = reader.info();
        info.utf8_text
            .iter()
            .find(|t| t.keyword == "Comment")
            .map(|t| t.get_text().unwrap())
            .or_else(|| info.uncompressed_latin1_text.iter().find(|t| t.keyword == "Comment").map(|t| t.text.clone()))
    };
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    (info.width, info.height, info.color_type, info.bit_depth, buf, comment)
}

fn assert_picture(path: &Path, max_bytes: u64) -> (u32, u32, Vec<u8>, Option<String>) {
    let (w, h, colour, depth, data, comment) = decode(path);
    assert_eq!((colour, depth), (png::ColorType::Rgb, png::BitDepth::Eight), "{}", path.display());
    let raw = png::Decoder::new(BufReader::new(fs::File::open(path).unwrap())).read_info().unwrap();
    assert_eq!(raw.info().color_type, png::ColorType::Indexed, "{}: a palette PNG", path.display());
    let bytes = fs::metadata(path).unwrap().len();
    assert!(bytes <= max_bytes, "{}: {bytes} bytes > {max_bytes}", path.display());
    (w, h, data, comment)
}

/// The range-gated scene at 2000 photons (semi-analytic, 0.1 s): its image,
/// waveform and a 4-frame gate sweep, written with the default scale.
#[test]
fn render_pictures_of_a_real_scene() {
    let scene = undique::scene::load_scene_file(&repo("scenes/range_gated_3d.toml")).unwrap();
    let opts = RenderOptions { photons: 2000, seed: 1, threads: Some(1) };
    let result = engine::render_with(&scene, &opts, Mode::SemiAnalytic(ApertureSampling::Auto), &mut [], None).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let options = OutputOptions { image_scale: ImageScale::default(), gate_sweep: Some(GateSweep::parse("175:190:4").unwrap()) };
    let files = write_outputs_with(tmp.path(), &scene, &result, &options).unwrap();

    let (w, h, data, comment) = assert_picture(&files.image_png, 150_000);
    assert!(w as usize >= 3 * result.width && h as usize >= 3 * result.height, "{w}×{h}: enlarged to be seen");
    let comment = comment.expect("image.png says its scale");
    assert!(comment.contains("98th percentile"), "{comment}");
    // Something is visible: many pixels are neither white (page) nor the
    // bottom of the map (inferno's near-black).
    let bright = data.chunks_exact(3).filter(|p| p[0] > 150 && p[1] < 200).count();
    assert!(bright > 1000, "{bright} bright-coloured pixels");

    let s: serde_json::Value = serde_json::from_str(&fs::read_to_string(&files.summary_json).unwrap()).unwrap();
    let scale = &s["image_scale"];
    assert_eq!(scale["scale"], "percentile");
    assert_eq!(scale["percentile"], DEFAULT_PERCENTILE);
    assert_eq!(scale["colour_map"], "inferno");
    assert!(s["image_j_per_count"].is_null(), "no counts in a colour picture");
    // The top of the map is the 98th percentile of the gated image's positive pixels.
    let gated = result.gated_image(scene.camera.gate, &scene.camera.analyzer);
    let expected = percentile(gated.iter().copied().filter(|v| v.is_finite() && *v > 0.0).collect(), DEFAULT_PERCENTILE);
    assert_eq!(scale["top_j"].as_f64().unwrap(), expected);
    assert!(expected > 0.0 && expected <= scale["max_j"].as_f64().unwrap());
    assert_eq!(s["gate_sweep_ns"]["delays_ns"], serde_json::json!([175.0, 180.0, 185.0, 190.0]));
    let listed: Vec<&str> = s["files"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
    assert_eq!(listed, ["cube.npy", "image.png", "waveform.csv", "waveform.png", "contact_sheet.png", "cube.json", "summary.json"]);

    assert_picture(&files.waveform_png, 150_000);
    let sheet = files.contact_sheet_png.as_ref().expect("a sweep writes a contact sheet");
    let (_, _, _, comment) = assert_picture(sheet, 150_000);
    assert!(comment.unwrap().starts_with("one scale for all 4 images"));

    // The same result draws the same bytes (shards and MPI ranks compare files).
    let again = tempfile::tempdir().unwrap();
    let files2 = write_outputs_with(again.path(), &scene, &result, &options).unwrap();
    for (a, b) in [(&files.image_png, &files2.image_png), (&files.waveform_png, &files2.waveform_png)] {
        assert_eq!(fs::read(a).unwrap(), fs::read(b).unwrap(), "{}", a.display());
    }

    // A log scale records its floor: 3 decades below the brightest pixel.
    let log = OutputOptions { image_scale: ImageScale::parse("log").unwrap(), gate_sweep: None };
    let files3 = write_outputs_with(again.path(), &scene, &result, &log).unwrap();
    assert_eq!(files3.image.scale, "log");
    assert!((files3.image.floor_j / (files3.image.max_j * 1e-3) - 1.0).abs() < 1e-12);
    assert!(files3.contact_sheet_png.is_none(), "no sweep, no contact sheet");
}

/// The gallery's calls: range images with no-range pixels, signed images,
/// all-zero images, a sheet, a plot to PNG and SVG.
#[test]
fn gallery_drawing_api() {
    let tmp = tempfile::tempdir().unwrap();
    let (w, h) = (40, 30);
    let range: Vec<f64> = (0..w * h).map(|i| if i % 7 == 0 { f64::NAN } else { 10.0 + (i % w) as f64 * 0.1 }).collect();
    let signed: Vec<f64> = (0..w * h).map(|i| ((i % w) as f64 - 20.0) / 20.0).collect();
    let zeros = vec![0.0; w * h];
    let nans = vec![f64::NAN; w * h];
    let specs = [
        ImageSpec { tone: Tone::Range { min_m: 10.0, max_m: 14.0 }, unit: "m".into(), title: "range".into(), fov_mrad: 50.0, ..ImageSpec::new(&range, w, h) },
        ImageSpec { tone: Tone::Signed, unit: String::new(), caption: vec!["contrast".into()], ..ImageSpec::new(&signed, w, h) },
        ImageSpec { caption: vec!["all zero".into()], ..ImageSpec::new(&zeros, w, h) },
        ImageSpec { scale: Scale::Log { decades: 4.0 }, caption: vec!["all NaN".into()], ..ImageSpec::new(&nans, w, h) },
    ];
    for (i, spec) in specs.iter().enumerate() {
        let path = tmp.path().join(format!("image{i}.png"));
        let scale = draw_image_png(&path, spec).unwrap();
        let (pw, ph, _, comment) = assert_picture(&path, 60_000);
        assert!(pw as usize > w && ph as usize > h);
        assert!(comment.unwrap().contains(scale.map.name()));
    }
    let range_scale = draw_image_png(&tmp.path().join("r.png"), &specs[0]).unwrap();
    assert_eq!((range_scale.low, range_scale.high), (10.0, 14.0));
    let sheet = tmp.path().join("sheet.png");
    draw_sheet_png(&sheet, "four panels", &specs, 2, false).unwrap();
    assert_picture(&sheet, 150_000);

    let x: Vec<f64> = (0..50).map(f64::from).collect();
    let plot = LinePlot {
        title: "two series".into(),
        x_label: "x, m".into(),
        y_label: "y, J".into(),
        log_y: true,
        y_from_zero: false,
        series: vec![
            Series { label: "a".into(), x: x.clone(), y: x.iter().map(|v| (-v / 10.0).exp()).collect(), y_err: Some(vec![0.01; 50]) },
            Series { label: "b (zeros)".into(), x: x.clone(), y: vec![0.0; 50], y_err: None },
        ],
        markers: vec![(25.0, "predicted".into())],
    };
    draw_plot_png(&tmp.path().join("plot.png"), &plot).unwrap();
    assert_picture(&tmp.path().join("plot.png"), 100_000);
    draw_plot_svg(&tmp.path().join("plot.svg"), &LinePlot { log_y: false, ..plot }).unwrap();
    let svg = fs::read_to_string(tmp.path().join("plot.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("predicted"));
}

/// `render`'s picture options: bad values are refused before any rendering,
/// with exit code 2 and a message that says what is wrong.
#[test]
fn bad_picture_options_are_refused_clearly() {
    let tmp = tempfile::tempdir().unwrap();
    for (args, says) in [
        (&["--gate-sweep", "200:100:5"][..], "before start"),
        (&["--gate-sweep", "100:200"][..], "START_NS:END_NS:STEPS"),
        (&["--gate-sweep", "100:200:0"][..], "0 steps"),
        (&["--gate-sweep", "x:200:3"][..], "start `x`"),
        (&["--image-scale", "gamma"][..], "unknown image scale"),
        (&["--image-scale", "percentile:150"][..], "percentile must be"),
        (&["--image-scale", "linear:2"][..], "takes no"),
        (&["--image-scale", "linear", "--shard", "0/2"][..], "cannot be used with"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_undique"))
            .current_dir(tmp.path())
            .args(["render", "-n", "10", "-q"])
            .args(args)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(says), "{args:?}: {stderr}");
    }
    assert_eq!(fs::read_dir(tmp.path()).unwrap().count(), 0, "nothing written");
}
