//! e_a (34) and e_m (35) on synthetic signals with known answers, the checkpoint schedule, early
//! stops, missing samples and the rolling window.

use std::f64::consts::PI;

use ppybench_core::experiment::metrics::{Checkpoint, Metrics};

const H: f64 = 1e-3;

/// Feed samples k = 0 .. n-1 (t = k·h) from `f(t) -> (ym, y, v)`.
fn feed(m: &mut Metrics, n: u64, f: impl Fn(f64) -> (f64, f64, f64)) {
    for k in 0..n {
        let t = k as f64 * H;
        let (ym, y, v) = f(t);
        m.push(t, ym, y, v);
    }
}

fn t0s(cps: &[Checkpoint]) -> Vec<f64> {
    cps.iter().map(|c| c.t0_s).collect()
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * b.abs().max(1e-300)
}

/// e_a, e_m, v_max, v_rms straight from the definitions over samples [start, end).
fn brute(samples: &[(f64, f64, f64)], start: usize, end: usize) -> (f64, f64, f64, f64) {
    let (mut se, mut sy, mut me, mut my, mut sv, mut mv) = (0.0, 0.0, 0.0f64, 0.0f64, 0.0, 0.0f64);
    for &(ym, y, v) in &samples[start..end] {
        if y.is_finite() {
            se += (y - ym).abs();
            sy += ym.abs();
            me = me.max((y - ym).abs());
            my = my.max(ym.abs());
        }
        sv += v * v;
        mv = mv.max(v.abs());
    }
    (se / sy, me / my, mv, (sv / (end - start) as f64).sqrt())
}

#[test]
fn ten_percent_gain_error_gives_e_a_e_m_of_ten_percent() {
    let mut m = Metrics::new(100.0, 300.0, 1000.0, H);
    feed(&mut m, 1_000_000, |t| {
        let ym = 0.8 * (PI * t).sin() + 0.3 * (0.2 * PI * t).sin();
        (ym, 1.1 * ym, 0.0)
    });
    // 900 s + T = 1000 s fits exactly, so the final window is that one, not repeated.
    assert_eq!(t0s(m.checkpoints()), vec![0.0, 300.0, 600.0, 900.0]);
    for c in m.checkpoints() {
        assert!(close(c.e_a, 0.1, 1e-12), "{c:?}");
        assert!(close(c.e_m, 0.1, 1e-12), "{c:?}");
        assert_eq!(c.samples, 100_000);
        assert_eq!(c.missing, 0);
    }
    let (ea, em) = m.rolling().unwrap();
    assert!(close(ea, 0.1, 1e-9) && close(em, 0.1, 1e-12), "{ea} {em}");
}

#[test]
fn sine_with_offset_has_the_known_errors() {
    // y_m = sin(πt), y = y_m + 0.05 over 50 whole periods: e_a = 0.05·T / ∫|sin| = 0.05·π/2,
    // e_m = 0.05 / 1. V = 2 sin(πt): max 2, RMS √2.
    let mut m = Metrics::new(100.0, 1800.0, 100.0, H);
    feed(&mut m, 100_000, |t| {
        let ym = (PI * t).sin();
        (ym, ym + 0.05, 2.0 * ym)
    });
    let c = m.checkpoints();
    assert_eq!(c.len(), 1);
    let c = c[0];
    assert_eq!(c.t0_s, 0.0);
    // The rectangle rule with 2000 samples per period is within 1e-6 of the integral.
    assert!(close(c.e_a, 0.05 * PI / 2.0, 1e-6), "{c:?}");
    assert!(close(c.e_m, 0.05, 1e-12), "{c:?}");
    assert!(close(c.v_max, 2.0, 1e-12), "{c:?}");
    assert!(close(c.v_rms, 2f64.sqrt(), 1e-9), "{c:?}");
}

#[test]
fn four_hour_run_has_nine_checkpoints_the_last_ending_with_the_run() {
    let d = 4.0 * 3600.0;
    let mut m = Metrics::new(100.0, 1800.0, d, H);
    let mut want: Vec<f64> = (0..8).map(|i| i as f64 * 1800.0).collect();
    want.push(d - 100.0);
    assert_eq!(m.planned_checkpoints(), want);
    // An error that grows by 1 % every 100 s tells the windows apart.
    feed(&mut m, 14_400_000, |t| {
        let ym = 2.0;
        (ym, ym * (1.0 + 0.01 * (t / 100.0).floor()), 1.0)
    });
    let cps = m.checkpoints();
    assert_eq!(t0s(cps), want);
    for c in cps {
        assert_eq!(c.samples, 100_000, "{c:?}");
        assert!(close(c.t_h, c.t0_s / 3600.0, 1e-15));
        let want_e = 0.01 * (c.t0_s / 100.0).round();
        assert!(
            close(c.e_a, want_e, 1e-9) && close(c.e_m, want_e, 1e-9),
            "{c:?}"
        );
    }
    assert_eq!(cps[8].t_h, 14_300.0 / 3600.0);
    assert_eq!(cps[8].t_end_s, d);
    assert_eq!(cps[3].t_end_s, 3.0 * 1800.0 + 100.0);
    // The summary JSON takes checkpoints as they are.
    let json = serde_json::to_string(&cps[8]).unwrap();
    assert!(
        json.contains("\"t_h\":3.97") && json.contains("\"e_a\":1.42999"),
        "{json}"
    );
    // Nothing left for finish to add.
    m.finish(d);
    assert_eq!(m.checkpoints().len(), 9);
}

#[test]
fn a_checkpoint_that_would_pass_the_end_is_replaced_by_the_final_window() {
    let d = 3.5 * 3600.0 + 50.0;
    let m = Metrics::new(100.0, 1800.0, d, H);
    let mut want: Vec<f64> = (0..7).map(|i| i as f64 * 1800.0).collect();
    want.push(d - 100.0);
    assert_eq!(m.planned_checkpoints(), want);
}

#[test]
fn final_window_may_overlap_the_last_regular_one() {
    let d = 3.5 * 3600.0 + 150.0;
    let mut m = Metrics::new(100.0, 1800.0, d, H);
    let n = (d / H).round() as u64;
    feed(&mut m, n, |t| (1.0, 1.0 + 0.001 * t, 0.5));
    let cps = m.checkpoints();
    assert_eq!(cps.len(), 9);
    assert_eq!(cps[7].t0_s, 12_600.0);
    assert_eq!(cps[8].t0_s, 12_650.0);
    // Mean of 0.001·t over [12650, 12750) s on the sample grid.
    let want = 0.001 * (12_650.0 + 50.0 - H / 2.0);
    assert!(close(cps[8].e_a, want, 1e-9), "{:?}", cps[8]);
}

#[test]
fn windows_longer_than_the_spacing_overlap_and_agree_with_the_definition() {
    let mut m = Metrics::new(100.0, 60.0, 400.0, H);
    let mut s = 0x2545_f491_4f6c_dd1du64;
    let mut samples = Vec::new();
    for k in 0..400_000u64 {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        let noise = (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
        let t = k as f64 * H;
        let ym = (0.3 * PI * t).sin() + 0.2;
        let y = ym + 0.1 * noise;
        let v = 1.5 * noise;
        samples.push((ym, y, v));
        m.push(t, ym, y, v);
    }
    let cps = m.checkpoints();
    assert_eq!(t0s(cps), vec![0.0, 60.0, 120.0, 180.0, 240.0, 300.0]);
    for c in cps {
        let start = (c.t0_s / H).round() as usize;
        let (ea, em, vmax, vrms) = brute(&samples, start, start + 100_000);
        assert!(close(c.e_a, ea, 1e-12), "{c:?} vs {ea}");
        assert_eq!(c.e_m, em);
        assert_eq!(c.v_max, vmax);
        assert!(close(c.v_rms, vrms, 1e-12));
    }
}

#[test]
fn early_stop_ends_with_the_window_before_the_stop() {
    let f = |t: f64| (2.0, 2.0 * (1.0 + 0.01 * (t / 50.0).floor()), 1.0);
    // Stopped at 70 min: 0, 30, 60 min, then [4100 s, 4200 s).
    let mut m = Metrics::new(100.0, 1800.0, 14_400.0, H);
    feed(&mut m, 4_200_000, f);
    assert_eq!(t0s(m.checkpoints()), vec![0.0, 1800.0, 3600.0]);
    m.finish(4200.0);
    let cps = m.checkpoints();
    assert_eq!(t0s(cps), vec![0.0, 1800.0, 3600.0, 4100.0]);
    assert_eq!(cps[3].t_end_s, 4200.0);
    assert_eq!(cps[3].samples, 100_000);
    // Factors 1.82 then 1.83, 50 s each.
    assert!(close(cps[3].e_a, 0.825, 1e-9), "{:?}", cps[3]);
    assert!(close(cps[3].e_m, 0.83, 1e-12), "{:?}", cps[3]);
    // Again, or a push afterwards, changes nothing.
    m.finish(5000.0);
    m.push(4200.0, 1.0, 5.0, 0.0);
    assert_eq!(m.checkpoints().len(), 4);
    assert_eq!(m.ignored(), 1);

    // Stopped in the middle of the 60-min window: that window is dropped as incomplete.
    let mut m = Metrics::new(100.0, 1800.0, 14_400.0, H);
    feed(&mut m, 3_650_000, f);
    m.finish(3650.0);
    assert_eq!(t0s(m.checkpoints()), vec![0.0, 1800.0, 3550.0]);

    // Stopped right at the end of a window: no duplicate.
    let mut m = Metrics::new(100.0, 1800.0, 14_400.0, H);
    feed(&mut m, 3_700_000, f);
    m.finish(3700.0);
    assert_eq!(t0s(m.checkpoints()), vec![0.0, 1800.0, 3600.0]);

    // The time of the last sample instead of the end of its period: the same.
    let mut m = Metrics::new(100.0, 1800.0, 14_400.0, H);
    feed(&mut m, 4_200_000, f);
    m.finish(4199.999);
    assert_eq!(t0s(m.checkpoints()), vec![0.0, 1800.0, 3600.0, 4100.0]);

    // Stopped before T: one shorter window from 0.
    let mut m = Metrics::new(100.0, 1800.0, 14_400.0, H);
    feed(&mut m, 30_000, f);
    m.finish(30.0);
    let cps = m.checkpoints();
    assert_eq!(t0s(cps), vec![0.0]);
    assert_eq!(cps[0].samples, 30_000);

    // Stopped before the first sample: nothing.
    let mut m = Metrics::new(100.0, 1800.0, 14_400.0, H);
    m.finish(0.0);
    assert!(m.checkpoints().is_empty());
}

#[test]
fn a_run_shorter_than_the_window_has_one_short_checkpoint() {
    let mut m = Metrics::new(100.0, 1800.0, 40.0, H);
    assert_eq!(m.planned_checkpoints(), vec![0.0]);
    feed(&mut m, 40_000, |_| (1.0, 1.25, 0.0));
    let cps = m.checkpoints();
    assert_eq!(cps.len(), 1);
    assert_eq!((cps[0].t0_s, cps[0].t_end_s), (0.0, 40.0));
    assert_eq!(cps[0].samples, 40_000);
    assert!(close(cps[0].e_a, 0.25, 1e-12));
}

#[test]
fn missing_samples_are_left_out() {
    // Every 7th sample is missing (y NaN); the rest carry a 10 % error.
    let f = |k: u64| {
        let t = k as f64 * H;
        let ym = 1.0 + 0.5 * (PI * t).sin();
        (t, ym, if k % 7 == 3 { f64::NAN } else { 1.1 * ym })
    };
    let mut with = Metrics::new(100.0, 1800.0, 100.0, H);
    let mut without = Metrics::new(100.0, 1800.0, 100.0, H);
    for k in 0..100_000 {
        let (t, ym, y) = f(k);
        with.push(t, ym, y, 1.0);
        if y.is_finite() {
            without.push(t, ym, y, 1.0);
        }
    }
    let (a, b) = (with.checkpoints()[0], without.checkpoints()[0]);
    assert_eq!(a.e_a.to_bits(), b.e_a.to_bits());
    assert_eq!(a.e_m.to_bits(), b.e_m.to_bits());
    assert!(close(a.e_a, 0.1, 1e-12));
    assert_eq!(a.missing, 100_000 / 7 + 1);
    assert_eq!(a.samples + a.missing, 100_000);
    assert_eq!(b.missing, 0);
    assert_eq!(with.rolling(), without.rolling());
}

#[test]
fn a_window_without_samples_is_reported_empty() {
    // The link delivered nothing between 90 s and 250 s.
    let mut m = Metrics::new(100.0, 100.0, 400.0, H);
    for k in (0..400_000u64).filter(|k| !(90_000..250_000).contains(k)) {
        m.push(k as f64 * H, 1.0, 1.5, 0.2);
    }
    let cps = m.checkpoints();
    assert_eq!(t0s(cps), vec![0.0, 100.0, 200.0, 300.0]);
    assert_eq!(cps[0].samples, 90_000);
    assert_eq!(cps[1].samples, 0);
    assert!(cps[1].e_a.is_nan() && cps[1].e_m.is_nan() && cps[1].v_max.is_nan());
    assert_eq!(cps[2].samples, 50_000);
    assert!(close(cps[2].e_a, 0.5, 1e-12));
}

#[test]
fn rolling_matches_the_definition_over_the_last_window() {
    let mut m = Metrics::new(2.0, 1800.0, 3600.0, H);
    assert_eq!(m.rolling(), None);
    let mut samples = Vec::new();
    let mut s = 0x9e37_79b9_7f4a_7c15u64;
    for k in 0..20_000u64 {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        let u = (s >> 11) as f64 / (1u64 << 53) as f64;
        let t = k as f64 * H;
        let ym = (3.0 * t).sin() * 2.0;
        let y = if k % 11 == 0 {
            f64::NAN
        } else {
            ym + (u - 0.5) * 0.2
        };
        samples.push((ym, y, 0.0));
        m.push(t, ym, y, 0.0);
        if k % 997 == 0 && k > 0 {
            // Buckets of 100 samples (100 ms): the bucket of k and the 19 before it.
            let start = ((k as usize / 100) * 100 + 100).saturating_sub(2000);
            let (ea, em, _, _) = brute(&samples, start, k as usize + 1);
            let (ra, rm) = m.rolling().unwrap();
            assert!(close(ra, ea, 1e-9), "k={k}: {ra} vs {ea}");
            assert_eq!(rm, em, "k={k}");
        }
    }
}

#[test]
fn rolling_window_edge_moves_a_bucket_at_a_time() {
    // T = 250 ms, buckets of 100 ms: two whole buckets in reach, the older edge on a bucket
    // boundary. y_m = 1 throughout; the error is k (mm) on sample k, so e_m names the newest
    // sample and e_a the oldest one still counted.
    let mut m = Metrics::new(0.25, 1.0, 1.0, H);
    for k in 0..=470u64 {
        m.push(k as f64 * H, 1.0, 1.0 + k as f64, 0.0);
        let first = (k / 100 * 100).saturating_sub(100);
        let n = (k - first + 1) as f64;
        let mean: f64 = (first..=k).map(|j| j as f64).sum::<f64>() / n;
        let (ea, em) = m.rolling().unwrap();
        assert_eq!(em, k as f64, "k={k}");
        assert!(close(ea, mean, 1e-12), "k={k}: {ea} vs {mean}");
    }
}

#[test]
fn rolling_is_none_while_the_reference_is_zero() {
    let mut m = Metrics::new(1.0, 10.0, 10.0, H);
    m.push(0.0, 0.0, 0.1, 0.0);
    assert_eq!(m.rolling(), None);
    m.push(H, 0.5, 0.6, 0.0);
    let (ea, em) = m.rolling().unwrap();
    assert!(
        close(ea, 0.2 / 0.5, 1e-12) && close(em, 0.2, 1e-12),
        "{ea} {em}"
    );
}

#[test]
fn times_that_do_not_advance_are_ignored() {
    let mut m = Metrics::new(1.0, 10.0, 10.0, H);
    m.push(0.0, 1.0, 1.0, 0.0);
    m.push(0.0, 1.0, 9.0, 0.0);
    m.push(f64::NAN, 1.0, 9.0, 0.0);
    m.push(0.002, 1.0, 1.1, 0.0);
    m.push(0.001, 1.0, 9.0, 0.0);
    assert_eq!(m.samples(), 2);
    assert_eq!(m.ignored(), 3);
    let (_, em) = m.rolling().unwrap();
    assert!(close(em, 0.1, 1e-12));
}

#[test]
fn bad_parameters_are_errors() {
    for (t, e, d, h) in [
        (0.0, 1800.0, 100.0, H),
        (100.0, -1.0, 100.0, H),
        (100.0, 1800.0, f64::NAN, H),
        (100.0, 1800.0, 100.0, 0.0),
    ] {
        let err = Metrics::try_new(t, e, d, h).unwrap_err().to_string();
        assert!(err.contains("must be a finite number > 0"), "{err}");
    }
    let err = Metrics::try_new(100.0, 0.01, 14_400.0, H)
        .unwrap_err()
        .to_string();
    assert!(err.contains("overlap"), "{err}");
    let err = Metrics::try_new(100.0, 1800.0, 1e300, H)
        .unwrap_err()
        .to_string();
    assert!(err.contains("too many samples"), "{err}");
    // Under one sample (these once spun for ever), and more checkpoints than a table holds.
    for (t, e) in [(1e-7, 1e-10), (1e-4, 1.0)] {
        let err = Metrics::try_new(t, e, 10.0, H).unwrap_err().to_string();
        assert!(err.contains("at least one sample"), "{err}");
    }
    let err = Metrics::try_new(0.5, 1.0, 1e7, H).unwrap_err().to_string();
    assert!(err.contains("checkpoints"), "{err}");
    let m = Metrics::new(100.0, 1800.0, 14_400.0, 1.0 / 3000.0);
    assert_eq!(m.window_samples(), 300_000);
}

#[test]
fn early_stop_window_is_exact_across_gaps_and_missing_samples() {
    // A 10 s window, stopped at 37.3 s of a 100 s run, with the link dropping stretches and
    // single samples: the final window is summed sample by sample, as the definition says.
    let mut m = Metrics::new(10.0, 30.0, 100.0, H);
    let mut kept = Vec::new();
    let mut s = 0x853c_49e6_748f_ea9bu64;
    for k in 0..37_300u64 {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        if (29_000..29_500).contains(&k) || s.is_multiple_of(13) {
            continue;
        }
        let t = k as f64 * H;
        let ym = (0.7 * t).sin() + 0.1;
        let y = if s.is_multiple_of(17) {
            f64::NAN
        } else {
            ym + ((s >> 20) as f64 / (1u64 << 44) as f64 - 0.5) * 0.05
        };
        let v = (1.3 * t).cos();
        kept.push((k, ym, y, v));
        m.push(t, ym, y, v);
    }
    m.finish(37.3);
    let last = *m.checkpoints().last().unwrap();
    assert!((last.t0_s - 27.3).abs() < 1e-9, "{last:?}");
    let (mut se, mut sy, mut me, mut my, mut sv, mut mv) = (0.0, 0.0, 0.0f64, 0.0f64, 0.0, 0.0f64);
    let (mut valid, mut missing, mut nv) = (0u64, 0u64, 0u64);
    for &(_, ym, y, v) in kept.iter().filter(|x| x.0 >= 27_300) {
        if y.is_finite() {
            se += (y - ym).abs();
            sy += ym.abs();
            me = me.max((y - ym).abs());
            my = my.max(ym.abs());
            valid += 1;
        } else {
            missing += 1;
        }
        sv += v * v;
        mv = mv.max(v.abs());
        nv += 1;
    }
    assert_eq!((last.samples, last.missing), (valid, missing));
    assert_eq!(last.e_a.to_bits(), (se / sy).to_bits());
    assert_eq!(last.e_m.to_bits(), (me / my).to_bits());
    assert_eq!(last.v_max.to_bits(), mv.to_bits());
    assert_eq!(last.v_rms.to_bits(), (sv / nv as f64).sqrt().to_bits());
}
