//! `undique bench --scaling`: strong scaling measured on this machine's
//! cores, the cost of adding up the parts of a run measured on the scene's
//! own cube, and from both a model of a run over 1 to 1000+ MPI ranks or
//! shards (docs/scale-out.md):
//!
//! ```text
//! T(R)      = N / (R · rate₁) + ⌈log₂ R⌉ · (t_encode + t_decode + t_add + bytes / bandwidth)
//! N₁%(R)    = 99 · rate₁ · R · T_reduce(R)      (photons at which the reduction is 1 % of the run)
//! ```
//!
//! with rate₁ the one-core photon rate and the reduction a binomial tree of
//! ⌈log₂ R⌉ steps (what `render --mpi` does; `merge` of R shard files does
//! R − 1 additions in one process instead).

use plotters::prelude::*;
use std::path::Path;
use std::time::Instant;
use undique::engine::runner::{render_part, ChunkSet};
use undique::engine::sums::RunSums;
use undique::engine::{self, ApertureSampling, EngineError, RenderOptions};
use undique::output::partial::{decode_sums, encode_sums};
use undique::scene::Scene;

/// Rank counts of the model.
const MODEL_RANKS: [u64; 11] = [1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024];
/// Photon counts of the model's curves.
const MODEL_PHOTONS: [f64; 4] = [1e7, 1e8, 1e9, 1e10];

pub struct Measured {
    /// (threads, wall s) of the same run.
    pub threads: Vec<(usize, f64)>,
    pub photons: u64,
    pub cells: usize,
    pub bytes: usize,
    pub encode_s: f64,
    pub decode_s: f64,
    pub add_s: f64,
}

impl Measured {
    fn rate1(&self) -> f64 {
        self.photons as f64 / self.threads[0].1
    }

    /// One step of the reduction tree over a link of `bandwidth_b_per_s`.
    fn step_s(&self, bandwidth_b_per_s: f64) -> f64 {
        self.encode_s + self.decode_s + self.add_s + self.bytes as f64 / bandwidth_b_per_s
    }

    fn reduce_s(&self, ranks: u64, bandwidth: f64) -> f64 {
        let steps = 64 - (ranks.max(1) - 1).leading_zeros() as u64;
        steps as f64 * self.step_s(bandwidth)
    }

    /// Parallel efficiency of `photons` photons on `ranks` one-core ranks.
    fn efficiency(&self, photons: f64, ranks: u64, bandwidth: f64) -> f64 {
        let work = photons / self.rate1();
        let t = work / ranks as f64 + self.reduce_s(ranks, bandwidth);
        work / (ranks as f64 * t)
    }

    fn photons_for_one_percent(&self, ranks: u64, bandwidth: f64) -> f64 {
        99.0 * self.rate1() * ranks as f64 * self.reduce_s(ranks, bandwidth)
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Times the render at 1 … `cores` threads and the reduction of its sums.
pub fn measure(scene: &Scene, photons: u64, cores: usize) -> Result<Measured, EngineError> {
    let mode = engine::Mode::SemiAnalytic(ApertureSampling::Auto);
    let all = ChunkSet::all(photons);
    // Warm-up (page faults, lazy tables) is not timed.
    render_part(scene, &RenderOptions { photons: photons.min(20_000), seed: 1, threads: Some(1) }, mode, ChunkSet::all(photons.min(20_000)), &mut [], None)?;
    let mut threads = Vec::new();
    let mut sums = None;
    let mut counts: Vec<usize> = vec![1];
    let mut t = 2;
    while t <= cores {
        counts.push(t);
        t *= 2;
    }
    if *counts.last().expect("one count") != cores {
        counts.push(cores);
    }
    for &t in &counts {
        let t0 = Instant::now();
        let (s, _) = render_part(scene, &RenderOptions { photons, seed: 1, threads: Some(t) }, mode, all, &mut [], None)?;
        threads.push((t, t0.elapsed().as_secs_f64()));
        sums = Some(s);
    }
    let sums: RunSums = sums.expect("at least one run");
    let (mut enc, mut dec, mut add) = (Vec::new(), Vec::new(), Vec::new());
    let mut bytes = Vec::new();
    let mut other = sums.clone();
    for _ in 0..5 {
        bytes.clear();
        let t0 = Instant::now();
        encode_sums(&sums, &mut bytes);
        enc.push(t0.elapsed().as_secs_f64());
        let t0 = Instant::now();
        decode_sums(&mut other, &bytes).expect("own encoding decodes");
        dec.push(t0.elapsed().as_secs_f64());
        let mut total = sums.clone();
        let t0 = Instant::now();
        total.merge(&other).expect("same shape");
        add.push(t0.elapsed().as_secs_f64());
    }
    Ok(Measured {
        threads,
        photons,
        cells: sums.cube.len(),
        bytes: bytes.len(),
        encode_s: median(enc),
        decode_s: median(dec),
        add_s: median(add),
    })
}

pub fn report(m: &Measured, scene: &Scene, bandwidth_gbit: f64) -> serde_json::Value {
    let bw = bandwidth_gbit * 1e9 / 8.0;
    let t1 = m.threads[0].1;
    serde_json::json!({
        "scene": scene.name,
        "mode": "semi-analytic",
        "photons": m.photons,
        "measured": m.threads.iter().map(|&(t, s)| serde_json::json!({
            "threads": t, "wall_s": s, "speedup": t1 / s, "efficiency": t1 / s / t as f64,
        })).collect::<Vec<_>>(),
        "photons_per_s_one_core": m.rate1(),
        "reduction": {
            "cube_cells": m.cells,
            "message_bytes": m.bytes,
            "encode_s": m.encode_s,
            "decode_s": m.decode_s,
            "add_s": m.add_s,
            "link_gbit_per_s": bandwidth_gbit,
            "step_s": m.step_s(bw),
        },
        "model": MODEL_RANKS.iter().map(|&r| serde_json::json!({
            "ranks": r,
            "reduce_s": m.reduce_s(r, bw),
            "photons_for_reduce_1_percent": m.photons_for_one_percent(r, bw),
            "efficiency": MODEL_PHOTONS.iter().map(|&n| (format!("{n:e}"), serde_json::json!(m.efficiency(n, r, bw)))).collect::<serde_json::Map<_, _>>(),
        })).collect::<Vec<_>>(),
    })
}

pub fn print(m: &Measured, bandwidth_gbit: f64) {
    let bw = bandwidth_gbit * 1e9 / 8.0;
    let t1 = m.threads[0].1;
    println!("strong scaling, {} photons, semi-analytic, measured on this machine:", m.photons);
    println!("{:>8} {:>10} {:>9} {:>11}", "threads", "wall_s", "speedup", "efficiency");
    for &(t, s) in &m.threads {
        println!("{t:>8} {s:>10.3} {:>9.2} {:>10.0} %", t1 / s, 100.0 * t1 / s / t as f64);
    }
    println!(
        "reduction step: {} cells, {:.2} MB message; encode {:.1} ms, decode {:.1} ms, add {:.1} ms, {:.1} ms on a {bandwidth_gbit} Gbit/s link",
        m.cells,
        m.bytes as f64 / 1e6,
        m.encode_s * 1e3,
        m.decode_s * 1e3,
        m.add_s * 1e3,
        m.bytes as f64 / bw * 1e3
    );
    println!("model ({:.3e} photons/s per core):", m.rate1());
    print!("{:>6} {:>11} {:>15}", "ranks", "reduce_s", "N for 1 %");
    for n in MODEL_PHOTONS {
        print!(" {:>12}", format!("eff. N={n:.0e}"));
    }
    println!();
    for r in MODEL_RANKS {
        print!("{r:>6} {:>11.3} {:>15.3e}", m.reduce_s(r, bw), m.photons_for_one_percent(r, bw));
        for n in MODEL_PHOTONS {
            print!(" {:>11.1} %", 100.0 * m.efficiency(n, r, bw));
        }
        println!();
    }
}

/// The figure: measured speedup against threads, and the model's
/// efficiency against ranks for several photon counts.
pub fn draw(m: &Measured, bandwidth_gbit: f64, path: &Path) -> Result<(), String> {
    let bw = bandwidth_gbit * 1e9 / 8.0;
    // plotters draws text with the font undique embeds (no system fonts).
    undique::output::picture::register_fonts();
    let root = SVGBackend::new(path, (960, 400)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let (left, right) = root.split_horizontally(400);
    let t1 = m.threads[0].1;
    let most = m.threads.iter().map(|t| t.0).max().unwrap_or(1) as f64;
    let mut c = ChartBuilder::on(&left)
        .caption("measured: speedup on this machine", ("sans-serif", 16))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(44)
        .build_cartesian_2d(0.5..most + 0.5, 0.0..most + 0.5)
        .map_err(|e| e.to_string())?;
    c.configure_mesh()
        .x_desc("threads")
        .y_desc("speedup")
        .x_labels(most as usize + 2)
        .x_label_formatter(&|x| if x.fract() == 0.0 { format!("{x:.0}") } else { String::new() })
        .y_label_formatter(&|y| format!("{y:.1}"))
        .draw()
        .map_err(|e| e.to_string())?;
    c.draw_series(LineSeries::new([(1.0, 1.0), (most, most)], BLACK.mix(0.4)))
        .map_err(|e| e.to_string())?
        .label("ideal")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], BLACK.mix(0.4)));
    let points: Vec<(f64, f64)> = m.threads.iter().map(|&(t, s)| (t as f64, t1 / s)).collect();
    c.draw_series(LineSeries::new(points.clone(), BLUE)).map_err(|e| e.to_string())?.label("undique render -t T").legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], BLUE));
    c.draw_series(points.iter().map(|&p| Circle::new(p, 4, BLUE.filled()))).map_err(|e| e.to_string())?;
    c.configure_series_labels().position(SeriesLabelPosition::UpperLeft).border_style(BLACK.mix(0.3)).background_style(WHITE).draw().map_err(|e| e.to_string())?;

    let mut c = ChartBuilder::on(&right)
        .caption(format!("model: efficiency over MPI ranks ({bandwidth_gbit} Gbit/s links)"), ("sans-serif", 16))
        .margin(12)
        .margin_right(28)
        .x_label_area_size(36)
        .y_label_area_size(44)
        .build_cartesian_2d((1.0f64..1024.0).log_scale(), 0.0..105.0)
        .map_err(|e| e.to_string())?;
    c.configure_mesh()
        .x_desc("ranks (one core each)")
        .y_desc("parallel efficiency, %")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| format!("{y:.0}"))
        .draw()
        .map_err(|e| e.to_string())?;
    let colours = [RED, MAGENTA, GREEN, BLUE];
    for (n, colour) in MODEL_PHOTONS.iter().zip(colours) {
        let curve: Vec<(f64, f64)> = (0..=100).map(|i| 1024f64.powf(i as f64 / 100.0)).map(|r| (r, 100.0 * m.efficiency(*n, r.round() as u64, bw))).collect();
        c.draw_series(LineSeries::new(curve, colour.stroke_width(2)))
            .map_err(|e| e.to_string())?
            .label(format!("{n:.0e} photons"))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], colour.stroke_width(2)));
    }
    let measured: Vec<(f64, f64)> = m.threads.iter().map(|&(t, s)| (t as f64, 100.0 * t1 / s / t as f64)).collect();
    c.draw_series(measured.iter().map(|&p| Circle::new(p, 4, BLACK.filled())))
        .map_err(|e| e.to_string())?
        .label("measured here (threads)")
        .legend(|(x, y)| Circle::new((x + 8, y), 4, BLACK.filled()));
    c.configure_series_labels().position(SeriesLabelPosition::LowerLeft).border_style(BLACK.mix(0.3)).background_style(WHITE).draw().map_err(|e| e.to_string())?;
    root.present().map_err(|e| e.to_string())
}
