//! Lidar multiple scattering in the Bissonnette et al. (1995) water-cloud
//! case (scenes/lidar_c1_cloud.toml, `undique multiscatter`, issue 4):
//!
//! * the singly scattered return in every receiver field of view follows
//!   the single-scattering lidar equation P1 ∝ β_π exp(−2σ(z − z_base))/z²
//!   bin by bin, with β_π = σ_s F11(180°) from the cloud's Mie phase matrix;
//! * the ratio of total to single scattering starts at 1 at the cloud base
//!   and grows with penetration depth and with the field of view;
//! * in the first 60 m the doubly scattered return matches the small-angle
//!   double-scattering approximation (the second-order term of the
//!   Eloranta-type models), evaluated with the same phase function.
//!
//! * Hogan's small-angle PVC model (all orders), evaluated here with the
//!   cloud's own phase function, starts at 1, grows with the field of view,
//!   has a double-scattering part close to the small-angle approximation
//!   near the base, and lies below the Monte Carlo there by what its
//!   Gaussian forward lobe leaves out.
//!
//! No comparison with a published number is made: none could be
//! established well enough to test against (docs/multiple-scattering.md);
//! the published models are re-implemented instead.
//! One semi-analytic render (fixed seed) feeds all checks; tolerances come
//! from the estimator's standard errors, at most 4σ (plus, for the
//! approximation, an allowance for what it neglects).

mod common;
use std::f64::consts::PI;
use std::process::Command;
use std::sync::OnceLock;
use undique::engine::{render_with, ApertureSampling, Mode, RenderOptions};
use undique::multiscatter::{Estimate, FovTally, GaussianOrders, MultiscatterError, PvcModel, RatioTable, SmallAngleDouble};
use undique::optics::phase;
use undique::scene::{Emitter, PulseShape, Scene};

const SCENE_TOML: &str = include_str!("../scenes/lidar_c1_cloud.toml");
const PHOTONS: u64 = 3_000_000;
const FOVS_MRAD: [f64; 4] = [0.5, 1.0, 2.5, 5.0];
/// 30 m cells (10 bins of 3 m) for the depth and field-of-view trends.
const COARSE_BINS: usize = 10;

struct Run {
    scene: Scene,
    /// One cell per time bin (3 m).
    fine: RatioTable,
    coarse_tally: FovTally,
    coarse: RatioTable,
}

fn run() -> &'static Run {
    static RUN: OnceLock<Run> = OnceLock::new();
    RUN.get_or_init(|| {
        let scene = common::scene(SCENE_TOML);
        let mut fine = FovTally::new(&scene, &FOVS_MRAD, 1).expect("fine tally");
        let mut coarse = FovTally::new(&scene, &FOVS_MRAD, COARSE_BINS).expect("coarse tally");
        let opts = RenderOptions { photons: PHOTONS, seed: 2024, threads: None };
        let r = render_with(&scene, &opts, Mode::SemiAnalytic(ApertureSampling::Auto), &mut [&mut fine, &mut coarse], None)
            .expect("render");
        eprintln!("{} photons in {:.1} s on {} threads", r.photons, r.wall_s, r.threads);
        Run { fine: fine.table(r.photons), coarse: coarse.table(r.photons), coarse_tally: coarse, scene }
    })
}

/// Length of the overlap of [a0, a1] and [b0, b1].
fn overlap(a0: f64, a1: f64, b0: f64, b1: f64) -> f64 {
    (a1.min(b1) - a0.max(b0)).max(0.0)
}

/// Expected single-scattering energy in each time bin, J: the lidar equation
/// E0 σ_s F11(π) A ∫ exp(−2σ(h − h0))/h² P(h) dh, with P(h) the fraction of
/// the rectangular pulse whose echo from range h arrives inside the bin.
fn lidar_equation_j(scene: &Scene) -> Vec<f64> {
    let cloud = &scene.clouds[0];
    let sigma = cloud.profile.coeffs_per_m[0];
    let f11_back = phase::build(&cloud.phase).matrix(-1.0).f11;
    let beta_back = sigma * cloud.single_scattering_albedo * f11_back;
    let source = &scene.sources[0];
    assert!(matches!(source.emitter, Emitter::Beam { .. }));
    let PulseShape::Rectangular { width_s } = source.pulse else { panic!("the case has a rectangular pulse") };
    let area = PI * (0.5 * scene.camera.aperture_diameter_m).powi(2);
    let v = scene.medium.speed_m_per_s();
    let (h0, h1) = (cloud.z_start_m, cloud.z_end_m);
    let tb = scene.time_bins;
    (0..tb.bins)
        .map(|b| {
            let t1 = tb.start_s + b as f64 * tb.bin_width_s - source.delay_s;
            let t2 = t1 + tb.bin_width_s;
            // Echoes from h arrive over [2h/v, 2h/v + width].
            let lo = h0.max(0.5 * v * (t1 - width_s));
            let hi = h1.min(0.5 * v * t2);
            if hi <= lo {
                return 0.0;
            }
            let steps = 4000;
            let dh = (hi - lo) / steps as f64;
            let integral: f64 = (0..steps)
                .map(|i| {
                    let h = lo + (i as f64 + 0.5) * dh;
                    let arrive = 2.0 * h / v;
                    let p = overlap(t1 - arrive, t2 - arrive, 0.0, width_s) / width_s;
                    (-2.0 * sigma * (h - h0)).exp() / (h * h) * p * dh
                })
                .sum();
            source.energy_j * beta_back * area * integral
        })
        .collect()
}

/// χ² limit at the 0.1 % upper quantile for `k` degrees of freedom (Wilson–Hilferty).
fn chi2_limit(k: usize) -> f64 {
    let k = k as f64;
    k * (1.0 - 2.0 / (9.0 * k) + 3.09 * (2.0 / (9.0 * k)).sqrt()).powi(3)
}

#[test]
fn single_scattering_follows_the_lidar_equation_bin_by_bin() {
    let run = run();
    let expected = lidar_equation_j(&run.scene);
    let table = &run.fine;
    // The beam (0.05 mrad) and the aperture's parallax at 1 km (0.05 mrad)
    // fit inside the narrowest field: every field sees the same single scattering.
    for c in &table.fovs[1..] {
        for (a, b) in c.single_j.iter().zip(&table.fovs[0].single_j) {
            assert!((a.value - b.value).abs() <= 1e-12 * b.value.abs(), "single scattering differs between fields: {a:?} vs {b:?}");
        }
    }
    let single = &table.fovs[0].single_j;
    let (mut chi2, mut checked, mut worst) = (0.0, 0, 0.0f64);
    for (b, (mc, &an)) in single.iter().zip(&expected).enumerate() {
        if an == 0.0 {
            assert_eq!(mc.value, 0.0, "bin {b}: single scattering outside the cloud");
            continue;
        }
        if !table.layout.cell_in_cloud(b) {
            // The two bins next to the cloud limits catch only the 1 ns
            // pulse's edge (a few events): too few for a normal error.
            continue;
        }
        assert!(mc.effective_events() > 100.0, "bin {b}: only {:.0} effective events", mc.effective_events());
        let z = (mc.value - an) / mc.stderr;
        assert!(z.abs() < 4.0, "bin {b}: single scattering {:.5e} J vs lidar equation {an:.5e} J ({z:.2} sigma)", mc.value);
        chi2 += z * z;
        checked += 1;
        worst = worst.max(z.abs());
    }
    eprintln!("single scattering vs lidar equation: {checked} bins, chi2/dof = {:.2}, worst {worst:.2} sigma", chi2 / checked as f64);
    assert!(checked >= 100, "only {checked} bins checked");
    assert!(chi2 < chi2_limit(checked), "chi2 = {chi2:.1} over {checked} bins exceeds {:.1}", chi2_limit(checked));
}

/// Difference `later − earlier` of two ratios, in units of σ₁ + σ₂ (an
/// upper bound on the difference's error whatever the two cells' correlation).
fn separation(later: Estimate, earlier: Estimate) -> f64 {
    (later.value - earlier.value) / (later.stderr + earlier.stderr)
}

#[test]
fn ratio_starts_at_one_and_grows_with_depth_and_field_of_view() {
    let run = run();
    let fine = &run.fine;
    let coarse = &run.coarse;
    let first = fine.cloud_cells()[0];
    assert!(fine.layout.cell_depth_m(first).abs() < 2.0, "first in-cloud cell at {} m", fine.layout.cell_depth_m(first));
    let cell_at = |t: &RatioTable, depth_m: f64| {
        let k = t.cloud_cells().into_iter().find(|&k| (t.layout.cell_depth_m(k) - depth_m).abs() < 1.0);
        k.unwrap_or_else(|| panic!("no cell centred at {depth_m} m"))
    };
    let (c15, c45, c75, c135) = (cell_at(coarse, 15.0), cell_at(coarse, 45.0), cell_at(coarse, 75.0), cell_at(coarse, 135.0));

    for (f, fov) in FOVS_MRAD.iter().enumerate() {
        let ratio = &fine.fovs[f].ratio;
        // Every history adds T ≥ S, so the ratio is never below 1; in the first
        // 3 m (optical depth 0.05) multiple scattering adds a few per cent.
        let base = ratio[first];
        eprintln!("{fov} mrad: ratio at {:.1} m = {:.4} ± {:.4}", fine.layout.cell_depth_m(first), base.value, base.stderr);
        assert!(base.value >= 1.0 && base.value < 1.05, "{fov} mrad: ratio {base:?} at the cloud base");

        let r = &coarse.fovs[f].ratio;
        for k in [c15, c45, c75, c135] {
            assert!(coarse.fovs[f].total_j[k].effective_events() >= 30.0, "{fov} mrad, cell {k}: too few effective events for a normal error");
            eprintln!("{fov} mrad: ratio at {:.0} m = {:.3} ± {:.3}", coarse.layout.cell_depth_m(k), r[k].value, r[k].stderr);
        }
        // Near the base the ratio's excess over 1 is a small fraction of what
        // it is 60-90 m in; by then every field sees a clear rise.
        assert!(base.value - 1.0 < 0.25 * (r[c75].value - 1.0), "{fov} mrad: excess at the base {base:?} vs {:?}", r[c75]);
        let s = separation(r[c75], r[c15]);
        assert!(s > 4.0, "{fov} mrad: ratio at 60-90 m {:?} not above 0-30 m {:?} ({s:.1} sigma)", r[c75], r[c15]);
        if *fov >= 2.5 {
            // Wide fields keep collecting forward-scattered light deeper in.
            let s = separation(r[c135], r[c45]);
            assert!(s > 4.0, "{fov} mrad: ratio at 120-150 m {:?} not above 30-60 m {:?} ({s:.1} sigma)", r[c135], r[c45]);
        }
    }

    // Each wider field adds the multiply scattered light of its outer ring:
    // that excess must be significant (the ring tally keeps the covariance
    // with the single scattering that a difference of two ratios would lose).
    for k in [c45, c75] {
        for f in 1..FOVS_MRAD.len() {
            let (_, _, excess) = run.coarse_tally.ring_excess(f, k).estimates(coarse.histories);
            let inner = coarse.fovs[f - 1].ratio[k].value;
            let outer = coarse.fovs[f].ratio[k].value;
            eprintln!("ring {}-{} mrad at {:.0} m: ratio excess {:.4} ± {:.4}", FOVS_MRAD[f - 1], FOVS_MRAD[f], coarse.layout.cell_depth_m(k), excess.value, excess.stderr);
            assert!((outer - inner - excess.value).abs() < 1e-9 * outer, "excess {} vs difference {}", excess.value, outer - inner);
            assert!(excess.value / excess.stderr > 4.0, "ring {}-{} mrad: excess {excess:?} not significant", FOVS_MRAD[f - 1], FOVS_MRAD[f]);
        }
    }
}

#[test]
fn double_scattering_matches_the_small_angle_approximation_near_the_base() {
    let run = run();
    let coarse = &run.coarse;
    let cloud = &run.scene.clouds[0];
    let sigma = cloud.profile.coeffs_per_m[0];
    let model = SmallAngleDouble::new(phase::build(&cloud.phase).as_ref(), false);
    let l = &coarse.layout;
    let mut checked = 0;
    for k in coarse.cloud_cells() {
        let (from, to) = (l.cell_edges_range_m[k] - l.cloud_base_range_m, l.cell_edges_range_m[k + 1] - l.cloud_base_range_m);
        if to > 61.0 {
            // Deeper in, the return-path forward scatterings that the local
            // estimate scores with the full forward peak make the Monte Carlo
            // error heavy-tailed (see docs/multiple-scattering.md).
            continue;
        }
        for (f, fov) in FOVS_MRAD.iter().enumerate() {
            let mc = coarse.fovs[f].double_ratio[k];
            assert!(mc.effective_events() >= 30.0, "{fov} mrad at {from}-{to} m: too few effective events");
            let expected = model.cell_ratio(sigma, sigma * cloud.single_scattering_albedo, l.cloud_base_range_m, 1e-3 * fov, from.max(0.0), to);
            // The approximation neglects the beam's and the aperture's widths
            // (0.05 mrad each, a tenth of the narrowest field) and path-length
            // differences: 10 % of its value, on top of the Monte Carlo's 4σ.
            let allowed = 4.0 * mc.stderr + 0.10 * expected;
            eprintln!("{fov} mrad, {from:.0}-{to:.0} m: double/single {:.4} ± {:.4}, small-angle approximation {expected:.4}", mc.value, mc.stderr);
            assert!((mc.value - expected).abs() <= allowed, "{fov} mrad, {from:.0}-{to:.0} m: Monte Carlo {mc:?} vs approximation {expected:.4} (allowed {allowed:.4})");
            checked += 1;
        }
    }
    assert_eq!(checked, 8, "two 30 m cells times four fields");
}

/// Penetration depths [from, to] of a table cell.
fn cell_depths(t: &RatioTable, k: usize) -> (f64, f64) {
    let l = &t.layout;
    ((l.cell_edges_range_m[k] - l.cloud_base_range_m).max(0.0), l.cell_edges_range_m[k + 1] - l.cloud_base_range_m)
}

#[test]
fn pvc_model_starts_at_one_and_grows_with_depth_and_field_of_view() {
    let scene = common::scene(SCENE_TOML);
    let model = PvcModel::for_scene(&scene).expect("a uniform Mie cloud lit by a beam");
    let fovs: Vec<f64> = FOVS_MRAD.iter().map(|f| 1e-3 * f).collect();
    let profiles: Vec<_> = fovs.iter().map(|&f| model.profile(f, 300.0)).collect();
    for (p, fov) in profiles.iter().zip(FOVS_MRAD) {
        let base = p.cell_average(model.extinction_per_m, model.base_range_m, 0.0, 3.0);
        eprintln!("PVC {fov} mrad: 0-3 m {base:.4}, 15 m {:.3}, 60 m {:.3}, 30 m {:.3}, 150 m {:.3}, 300 m {:.3}", p.at(15.0), p.at(60.0), p.at(30.0), p.at(150.0), p.at(300.0));
        assert!((1.0..1.03).contains(&base), "{fov} mrad: ratio {base} in the first 3 m");
        assert!(p.at(60.0) > p.at(15.0) + 0.02 && p.at(300.0) > p.at(60.0), "{fov} mrad: not growing with depth");
    }
    for d in [15.0, 30.0, 60.0, 90.0, 150.0, 210.0, 300.0] {
        for f in 1..fovs.len() {
            let (narrow, wide) = (profiles[f - 1].at(d), profiles[f].at(d));
            // The two widest fields see the same light until the photons
            // spread past the 2.5 mrad footprint (about 30 m in).
            let margin = if d > 40.0 { 0.02 * narrow } else { -1e-9 };
            assert!(wide > narrow + margin, "{d} m: {} mrad {wide:.4} not above {} mrad {narrow:.4}", FOVS_MRAD[f], FOVS_MRAD[f - 1]);
        }
    }
}

#[test]
fn pvc_double_scattering_part_is_close_to_the_small_angle_approximation_near_the_base() {
    // Both are the order-2 return of small-angle scattering followed by a
    // backscatter, weighted by the near-180° shape. PVC has a Gaussian lobe
    // of width λ/(π r_eff) carrying half the extinction; the approximation
    // integrates the whole Mie phase function (geometric-optics forward
    // scattering included), which the wide fields catch near the base.
    let scene = common::scene(SCENE_TOML);
    let model = PvcModel::for_scene(&scene).expect("model");
    let cloud = &scene.clouds[0];
    let sigma = cloud.profile.coeffs_per_m[0];
    let sad = SmallAngleDouble::new(phase::build(&cloud.phase).as_ref(), false);
    for (from, to) in [(0.0, 15.0), (15.0, 30.0)] {
        for fov in FOVS_MRAD {
            let pvc = model.second_order_cell_ratio(1e-3 * fov, from, to);
            let approx = sad.cell_ratio(sigma, sigma * cloud.single_scattering_albedo, model.base_range_m, 1e-3 * fov, from, to);
            eprintln!("{fov} mrad, {from:.0}-{to:.0} m: PVC double/single {pvc:.4}, small-angle approximation {approx:.4} ({:+.1} %)", 100.0 * (pvc / approx - 1.0));
            assert!((pvc / approx - 1.0).abs() < 0.25, "{fov} mrad, {from}-{to} m: PVC {pvc:.4} vs approximation {approx:.4}");
        }
    }
}

#[test]
fn small_angle_models_lie_below_the_monte_carlo_near_the_base_by_what_they_neglect() {
    // The models leave out the geometric-optics half of the forward
    // scattering and the wide-angle paths: their excess R − 1 may fall
    // short of the Monte Carlo's, by less than 35 % in the first 60 m (and
    // the Monte Carlo, 4σ aside, must not lie below them).
    let run = run();
    let coarse = &run.coarse;
    let pvc = PvcModel::for_scene(&run.scene).expect("model");
    let orders = GaussianOrders { droplet_shape: true, samples: 2048, ..GaussianOrders::new(pvc.extinction_per_m, pvc.base_range_m, pvc.divergence_rad, pvc.lobe_rad) };
    let mut checked = 0;
    for k in coarse.cloud_cells() {
        let (from, to) = cell_depths(coarse, k);
        if to > 61.0 {
            continue;
        }
        for (f, fov) in FOVS_MRAD.iter().enumerate() {
            let mc = coarse.fovs[f].ratio[k];
            let p = pvc.cell_ratio(1e-3 * fov, from, to);
            let o = orders.cell_ratio(1e-3 * fov, from, to, 6);
            eprintln!("{fov} mrad, {from:.0}-{to:.0} m: Monte Carlo {:.4} ± {:.4}, PVC {p:.4}, explicit orders {o:.4}", mc.value, mc.stderr);
            for (name, m) in [("PVC", p), ("explicit orders", o)] {
                let slack = 4.0 * mc.stderr;
                assert!(m - 1.0 <= mc.value - 1.0 + slack, "{fov} mrad, {from:.0}-{to:.0} m: {name} {m:.4} above the Monte Carlo {mc:?}");
                assert!(m - 1.0 >= 0.65 * (mc.value - 1.0) - slack, "{fov} mrad, {from:.0}-{to:.0} m: {name} {m:.4} far below the Monte Carlo {mc:?}");
            }
            checked += 1;
        }
    }
    assert_eq!(checked, 8, "two 30 m cells times four fields");
}

#[test]
fn bad_fields_of_view_are_clear_errors() {
    let scene = common::scene(SCENE_TOML);
    let err = |fovs: &[f64]| FovTally::new(&scene, fovs, 1).expect_err("must be rejected");
    assert!(matches!(err(&[]), MultiscatterError::NoFov));
    assert!(matches!(err(&[0.5, 1.0, 0.5]), MultiscatterError::DuplicateFov(f) if f == 0.5));
    assert!(matches!(err(&[-1.0]), MultiscatterError::BadFov(_)));
    assert!(matches!(err(&[f64::NAN]), MultiscatterError::BadFov(_)));
    assert!(matches!(err(&[6.0]), MultiscatterError::FovTooWide { .. }));
    assert!(matches!(err(&[0.2]), MultiscatterError::FovTooNarrow { pixels, .. } if pixels < 50));
    assert!(matches!(FovTally::new(&scene, &[1.0], 0), Err(MultiscatterError::NoBinsPerCell)));
    let cloudless = SCENE_TOML.split("[[cloud]]").next().expect("head").to_string()
        + "[output]\ntime_start_ns = 6473.039492\ntime_bin_ns = 20.019709769\ntime_span_ns = 2402.36\n";
    assert!(matches!(FovTally::new(&common::scene(&cloudless), &[1.0], 1), Err(MultiscatterError::NoCloud)));
}

#[test]
fn command_writes_csv_plot_and_summary_and_rejects_bad_input() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = Command::new(env!("CARGO_BIN_EXE_undique"))
        .args(["multiscatter", "-n", "20000", "-t", "1", "--cell-bins", "5", "--fov-mrad", "1,5", "--out"])
        .arg(dir.path())
        .output()
        .expect("run undique");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("ms_ratio.csv") && stdout.contains("ms_ratio.svg"), "{stdout}");
    let csv = std::fs::read_to_string(dir.path().join("ms_ratio.csv")).expect("csv");
    let header = csv.lines().next().expect("header");
    assert_eq!(
        header,
        "depth_m,single_j_1mrad,total_j_1mrad,ratio_1mrad,ratio_stderr_1mrad,single_j_5mrad,total_j_5mrad,ratio_5mrad,ratio_stderr_5mrad,\
         pvc_ratio_1mrad,pvc_ratio_5mrad,explicit_orders_ratio_1mrad,explicit_orders_ratio_5mrad"
    );
    assert_eq!(csv.lines().count(), 1 + 20, "20 cells of 15 m in the 300 m cloud");
    let svg = std::fs::read_to_string(dir.path().join("ms_ratio.svg")).expect("svg");
    assert!(svg.contains("<svg") && svg.trim_end().ends_with("</svg>"), "{svg}");
    assert!(!svg.contains("plot failed"), "{svg}");
    // A Monte Carlo curve per field of view and its legend entry.
    assert!(svg.matches("<polyline").count() >= 2, "{svg}");
    assert!(svg.contains("\n1 mrad\n") && svg.contains("\n5 mrad\n") && svg.contains("\n20000 photons\n"), "{svg}");
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.path().join("ms_summary.json")).expect("json")).expect("valid json");
    assert_eq!(summary["photons"], 20000);
    assert!((summary["case"]["optical_depth"].as_f64().unwrap() - 5.25).abs() < 1e-9);
    let row = &summary["ratio_at_depths"][3]["fovs"][1];
    assert_eq!(summary["ratio_at_depths"][3]["requested_depth_m"], 150.0);
    let pvc = row["pvc_ratio"].as_f64().expect("PVC ratio at 150 m");
    let orders = row["explicit_orders_ratio"].as_f64().expect("explicit-orders ratio at 150 m");
    assert!(row["pvc_double_ratio"].as_f64().is_some());
    assert!((3.0..8.0).contains(&pvc) && (3.0..8.0).contains(&orders), "5 mrad at 150 m: PVC {pvc}, orders {orders}");

    for bad in [&["--fov-mrad", "1,1"][..], &["--fov-mrad", "0.5,50"], &["--fov-mrad", "x"], &["--cell-bins", "0"]] {
        let out = Command::new(env!("CARGO_BIN_EXE_undique")).args(["multiscatter", "-n", "10"]).args(bad).output().expect("run undique");
        assert_eq!(out.status.code(), Some(2), "{bad:?}: {}", String::from_utf8_lossy(&out.stderr));
        assert!(!out.stderr.is_empty());
    }
}
