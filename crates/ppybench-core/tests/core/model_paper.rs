//! The paper's Section III numbers and the model identities of eq. (16)–(18).

use nalgebra::Complex;
use ppybench_core::model::full::series_tf;
use ppybench_core::model::network::{choose_branches, max_relative_error, Network};
use ppybench_core::model::reduced::separation_ratio;
use ppybench_core::model::{full_tf, Actuator, ThirdOrder};

fn close(x: f64, want: f64, digits_rel: f64) -> bool {
    ((x - want) / want).abs() <= digits_rel
}

#[test]
fn third_order_coefficients_match_the_paper() {
    let p = Actuator::table_one();
    let t = ThirdOrder::from_actuator(&p);
    // Printed as 2.32e3, 9.79e3, 3.38e3 and 0.0667, 71.48, 195.1 (× C_m).
    assert_eq!(format!("{:.3e}", t.a1), "2.323e3");
    assert!(close(t.a1, 2.32e3, 0.5 / 232.0), "a1' {}", t.a1);
    assert!(close(t.a2, 9.79e3, 0.5 / 979.0), "a2' {}", t.a2);
    assert!(close(t.a3, 3.38e3, 0.5 / 338.0), "a3' {}", t.a3);
    assert!(
        close(t.b1 / p.cm, 0.0667, 0.5 / 667.0),
        "b1' {}",
        t.b1 / p.cm
    );
    assert!(
        close(t.b2 / p.cm, 71.48, 0.5 / 7148.0),
        "b2' {}",
        t.b2 / p.cm
    );
    assert!(
        close(t.b3 / p.cm, 195.1, 0.5 / 1951.0),
        "b3' {}",
        t.b3 / p.cm
    );
}

#[test]
fn poles_and_zeros_match_the_paper_and_each_other() {
    let t = ThirdOrder::from_actuator(&Actuator::table_one());
    let closed = t.poles_closed_form();
    let numeric = t.poles_numeric();
    for (c, n) in closed.iter().zip(numeric.iter()) {
        assert!(n.im.abs() < 1e-9);
        assert!(((c - n.re) / n.re).abs() < 1e-9, "{c} vs {}", n.re);
    }
    assert_eq!(format!("{:.2}", closed[0]), "-0.38");
    assert_eq!(format!("{:.0}", closed[1]), "-2319");
    assert_eq!(format!("{:.2}", closed[2]), "-3.84");
    let z = t.zeros();
    assert_eq!(format!("{:.0}", z[0]), "-1069");
    assert_eq!(format!("{:.2}", z[1]), "-2.74");
}

#[test]
fn full_model_static_gain_is_cm_c_one_plus_h_over_delta() {
    let p = Actuator::table_one();
    let want = p.cm * p.c * (1.0 + p.h / p.delta);
    for s in [0.0, 1e-9, 1e-6] {
        let g = full_tf(&p, Complex::new(0.0, s));
        assert!(((g.re - want) / want).abs() < 1e-6, "s={s}: {g} vs {want}");
    }
    // and still for a nearly dry actuator
    let dry = p.with_d(1e-14);
    let g = full_tf(&dry, Complex::new(0.0, 1e-10));
    assert!(((g.re - want) / want).abs() < 1e-4);
}

#[test]
fn series_converges_to_the_closed_form() {
    let p = Actuator::table_one();
    for w in [1e-3, 0.1, 1.0, 10.0, 300.0] {
        let s = Complex::new(0.0, w);
        let exact = full_tf(&p, s);
        let err = |n| (series_tf(&p, s, n) - exact).norm() / exact.norm();
        assert!(err(20_000) < 1e-4, "w={w}: {}", err(20_000));
        assert!(err(20_000) < err(20));
    }
}

#[test]
fn full_model_is_finite_over_the_whole_range() {
    for d in [2e-10, 1e-12, 1e-14] {
        let p = Actuator::table_one().with_d(d);
        for k in -12..=12 {
            let w = 10f64.powf(k as f64 / 2.0);
            let g = full_tf(&p, Complex::new(0.0, w));
            assert!(g.re.is_finite() && g.im.is_finite(), "D={d} w={w}: {g}");
            assert!(g.norm() > 0.0);
        }
    }
}

#[test]
fn high_frequency_behaves_like_cm_c_over_one_plus_src() {
    // Footnote 1: both models tend to C·C_m/(1 + sRC) at very high frequency.
    let p = Actuator::table_one();
    let s = Complex::new(0.0, 1e6);
    let asymptote = Complex::new(p.c * p.cm, 0.0) / (s * (p.r * p.c) + 1.0);
    let g = full_tf(&p, s);
    assert!((g - asymptote).norm() / asymptote.norm() < 0.05);
}

#[test]
fn network_matches_eq16_with_the_chosen_branches() {
    for d in [2e-10, 4e-11, 1e-12] {
        let p = Actuator::table_one().with_d(d);
        let n = choose_branches(&p, 1e-3, 100.0, 0.005, 2000);
        let net = Network::new(&p, n);
        assert!(max_relative_error(&p, &net, 1e-3, 100.0) <= 0.005);
        let exact = p.static_gain_m_per_v();
        assert!(((net.static_gain() - exact) / exact).abs() < 1e-12);
        eprintln!("D = {d:e}: {n} branches");
    }
}

#[test]
fn fig5_ratio_stays_large_as_d_falls() {
    let p = Actuator::table_one();
    for k in 0..=50 {
        let d = 1e-14 * 10f64.powf(k as f64 / 10.0);
        let ratio = separation_ratio(&p.with_d(d));
        assert!(ratio > 100.0, "D={d:e}: ratio {ratio}");
    }
}

#[test]
fn reduced_model_keeps_the_third_order_static_gain() {
    let t = ThirdOrder::from_actuator(&Actuator::table_one());
    let r = t.reduce();
    assert!(((r.static_gain() - t.static_gain()) / t.static_gain()).abs() < 1e-12);
    assert!(((r.zero() - t.zeros()[1]) / r.zero()).abs() < 1e-12);
    let poles = r.poles();
    assert!((poles[0].re + 0.38).abs() < 0.005 && (poles[1].re + 3.84).abs() < 0.005);
}
