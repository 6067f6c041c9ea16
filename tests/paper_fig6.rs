//! The paper's Figure 6 as a test: a defocused Siemens star inverts its
//! contrast where geometric optics says (tools/gallery/fig6.rs does the
//! work; this asserts its checks at small photon counts).

#[path = "../tools/gallery/figure.rs"]
mod figure;
#[path = "../tools/gallery/fig6.rs"]
mod fig6;

fn print(report: &figure::FigureReport) {
    println!("{}: {:.3e} photons, {:.1} s CPU, {:.1} s wall", report.id, report.photons as f64, report.cpu_s, report.wall_s);
    for c in &report.checks {
        println!("[{}] {}\n    expected: {}\n    measured: {}", if c.holds { "ok" } else { "FAILED" }, c.what, c.expected, c.measured);
    }
}

#[test]
fn bessel_zeros_are_where_the_prediction_puts_them() {
    // The constants the prediction uses are the zeros of J1 and J2, and the
    // quadrature J_n matches tabulated values (Abramowitz & Stegun table 9.1).
    assert!(fig6::bessel_j(1, fig6::J1_ZERO).abs() < 1e-13);
    assert!(fig6::bessel_j(2, fig6::J2_ZERO).abs() < 1e-13);
    assert!((fig6::bessel_j(1, 1.0) - 0.440_050_585_744_933_5).abs() < 1e-14);
    assert!((fig6::bessel_j(0, 2.0) - 0.223_890_779_141_235_7).abs() < 1e-14);
    assert!((fig6::disk_mtf(fig6::J2_ZERO) + 0.132_279).abs() < 1e-5);
}

/// Each radius check allows 3 jackknife sigma (16 batches) plus half a
/// pixel plus the local fit's bias on the ideal curve; the depth check 3
/// sigma plus its fit bias; in focus, every ring beyond the Nyquist radius
/// must keep a positive N-th component (its smallest value is about 0.8
/// against a noise of a few hundredths); the defocused centroid must stay
/// within 4 sigma + 0.02 px of the in-focus one; the modes must agree bit
/// for bit. Over six seeds at this size the first zero came out at
/// 53.34 ± 0.40 px (prediction 53.44) and the inversion at 40.51 ± 0.85 px
/// (prediction 39.87, + 0.26 fit bias, + 0.13 from the exact disk average).
#[test]
fn defocus_inverts_the_star_where_geometric_optics_says() {
    let report = fig6::run(&fig6::test()).unwrap_or_else(|e| panic!("fig6: {e}"));
    print(&report);
    assert_eq!(report.checks.len(), 6);
    for c in &report.checks {
        assert!(c.holds, "{}: expected {}, measured {}", c.what, c.expected, c.measured);
    }
    assert_eq!(report.images.len(), 2);
    assert_eq!(report.plots.len(), 1);
    for s in &report.plots[0].plot.series {
        assert!(s.y.iter().all(|v| v.is_finite()), "{}: non-finite values", s.label);
    }
}

/// The gallery's size, by hand: `cargo test --release --test paper_fig6 -- --ignored --nocapture`.
#[test]
#[ignore]
fn gallery_size() {
    let report = fig6::run(&fig6::gallery()).unwrap_or_else(|e| panic!("fig6: {e}"));
    print(&report);
}
