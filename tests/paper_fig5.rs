//! The paper's Figure 5 (issue #13, example 1): the fraction of pixels whose
//! gate-sweep range is right within one range step falls with the optical
//! depth of a 10 µm water-droplet cloud, and is ≥ 99 % without the cloud.
//! The scene, the sweep and the analysis are in tools/gallery/fig5.rs.

#[path = "../tools/gallery/figure.rs"]
mod figure;
#[path = "../tools/gallery/fig5.rs"]
mod fig5;

fn print(report: &figure::FigureReport) {
    for c in &report.checks {
        println!("[{}] {}: expected {}, measured {}", if c.holds { "ok" } else { "FAIL" }, c.what, c.expected, c.measured);
    }
    println!("photons {}, cpu {:.1} s, wall {:.1} s", report.photons, report.cpu_s, report.wall_s);
    println!("{}", report.notes);
}

/// Small run (48 × 48 pixels, 6·10⁴ photons per optical depth). The checks
/// carry their own statistics: OD 0 must reach 99 % (a fixed level: every
/// counted pixel sees one flat face there, so only a pixel with no
/// photoelectron or a Monte Carlo spike can be wrong), and each step in OD
/// may raise the fraction by at most 3 binomial standard errors of the
/// difference, σ = √(p(1 − p)/n) per fraction with p = (k + ½)/(n + 1).
/// Beside them, the unscattered (order-0) return at OD 1, 3 and 5 must match
/// the OD 0 image × exp(−2·OD/cos θ) within 4 standard errors of the two
/// tallies (their per-history errors, upper bounds under stratified emission).
#[test]
fn information_content_falls_with_optical_depth() {
    let report = fig5::run(&fig5::Size::test()).expect("fig5 runs");
    print(&report);
    assert_eq!(report.checks.len(), 1 + 2 * (fig5::OPTICAL_DEPTHS.len() - 1));
    for c in &report.checks {
        assert!(c.holds, "{}: expected {}, measured {}", c.what, c.expected, c.measured);
    }
    assert_eq!(report.images.len(), 1 + 2 * fig5::OPTICAL_DEPTHS.len());
    for im in &report.images {
        assert_eq!(im.values.len(), im.width * im.height, "{}", im.name);
    }
}

/// The gallery's run, by hand:
/// `cargo test --release --test paper_fig5 -- --ignored --nocapture`.
#[test]
#[ignore]
fn gallery_size() {
    let report = fig5::run(&fig5::Size::gallery()).expect("fig5 runs");
    print(&report);
    assert!(report.checks.iter().all(|c| c.holds));
}
