//! The paper's Figure 7 (issue #13, example 3) at test size: a polarized
//! pencil beam backscattered by a water aerosol in four analyzer channels.
//! The checks themselves live in tools/gallery/fig7.rs (the gallery shows
//! the same ones at full size); this test asserts them with the margins
//! stated there: single scattering within 4 standard errors of the lidar
//! equation ring by ring (and pixel by pixel: χ² within 4σ of its degrees
//! of freedom, no |z| ≥ 5), the crossed channel at exact backscatter within
//! 4σ of its (near-zero) prediction, and for multiple scattering a cos 4φ
//! crossed component negative beyond 4σ with sin 4φ, cos 2φ, sin 2φ within
//! 4σ of zero. Errors are per-history standard errors of one fixed-seed
//! render (1e6 photons, about 10 s on one core).
//!
//! Broken once each: with the sign of F33 flipped in `PhaseMatrix::apply`
//! the ring sums miss by up to 280σ and the centre pixel's crossed/total
//! is 0.56; without the rotation into the scattering plane in transport
//! (single scattering untouched) the cos 4φ term vanishes (z = 0.6) and a
//! cos 2φ term appears at z = −12.

#[path = "../tools/gallery/figure.rs"]
mod figure;
#[path = "../tools/gallery/fig7.rs"]
mod fig7;

fn print(report: &figure::FigureReport) {
    eprintln!("{}: {} photons, {:.1} s CPU, {:.1} s wall", report.id, report.photons, report.cpu_s, report.wall_s);
    for c in &report.checks {
        eprintln!("[{}] {}\n    expected {}\n    measured {}", if c.holds { "ok" } else { "FAIL" }, c.what, c.expected, c.measured);
    }
}

#[test]
fn figure7_polarized_backscatter() {
    let report = fig7::run(&fig7::Size::test()).expect("figure 7 runs");
    print(&report);
    assert_eq!(report.images.len(), 14);
    assert!(report.images.iter().all(|i| i.values.len() == i.width * i.height && i.values.iter().all(|v| v.is_finite())));
    for c in &report.checks {
        assert!(c.holds, "{}: expected {}, measured {}", c.what, c.expected, c.measured);
    }
}

#[test]
#[ignore = "the gallery size: run by hand with --ignored --nocapture"]
fn gallery_size() {
    let report = fig7::run(&fig7::Size::gallery()).expect("figure 7 runs");
    print(&report);
}
