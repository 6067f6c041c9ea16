//! The paper's Figure 7 (issue #13, example 3) at test size: a polarized
//! pencil beam backscattered by a water aerosol in four analyzer channels.
//! The checks themselves live in tools/gallery/fig7.rs (the gallery shows
//! the same ones at full size); this test asserts them with the margins
//! stated there: single scattering within 4 standard errors of the lidar
//! equation ring by ring, the crossed channel at exact backscatter within
//! 4σ of its (near-zero) prediction, and for multiple scattering a cos 4φ
//! crossed component negative beyond 4σ with sin 4φ, cos 2φ, sin 2φ within
//! 4σ of zero. Errors are per-history standard errors of one fixed-seed
//! render.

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
    assert_eq!(report.images.len(), 13);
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
