//! Every pane of the TUI rendered from a known state with ratatui's TestBackend, at 80×24 and
//! 160×48: what a user must be able to read is on screen.

use ppybench::control::Estimate;
use ppybench::experiment::guard::GuardStats;
use ppybench::experiment::log::Record;
use ppybench::experiment::metrics::Checkpoint;
use ppybench::experiment::runner::{Live, Observer, RunInfo};
use ppybench::tui::app::{App, Snapshot};
use ppybench::tui::feed::{lock, new_feed, FeedObserver};
use ratatui::backend::TestBackend;
use ratatui::Terminal;

/// A run 30 s in: 1 kHz sines, â2 pinned at M; with `saturating`, the last command saturating
/// and the estimator's bound on P acting.
fn known_state(saturating: bool) -> Snapshot {
    let info = RunInfo {
        profile: "batch-one".into(),
        controller: "adaptive".into(),
        plant: "sim trilayer 'batch-one': details".into(),
        seed: 1,
        h: 1e-3,
        duration_s: 14_400.0,
        v_limit: 1.6,
        v_warn: 1.5,
        theta_bounds: (1e-3, 1e4),
        log_path: Some("logs/run.csv".into()),
    };
    let feed = new_feed(info);
    let mut obs = FeedObserver::new(feed.clone());
    let estimate = Estimate {
        theta: [4.2195, 1e4, 2.2919, 6.2729],
        trace_p: 1234.0,
        p_bound: saturating,
    };
    let v_last = if saturating { 1.6 } else { 0.2 };
    let mut guard = GuardStats {
        saturated_samples: if saturating { 42 } else { 0 },
        ..GuardStats::default()
    };
    // One sample into a new 10 ms bucket publishes the one before: the feed is 30 s in.
    for k in 0..30_001u64 {
        let t = k as f64 * 1e-3;
        let ym = 0.5 * (std::f64::consts::PI * t).sin();
        let rec = Record {
            t_s: t,
            r_mm: ym,
            ym_mm: ym,
            y_mm: 0.98 * ym,
            yraw_mm: 0.98 * ym,
            v_V: if k >= 29_990 { v_last } else { 0.2 * ym },
            theta: estimate.theta,
            trace_p: estimate.trace_p,
            flags: 0,
        };
        guard.v_max_abs = guard.v_max_abs.max(rec.v_V.abs());
        let live = Live {
            k: k + 1,
            total: 14_400_000,
            h: 1e-3,
            guard,
            v_requested: if saturating && k >= 29_990 {
                2.3
            } else {
                rec.v_V
            },
            rolling: Some((0.0123, 0.0456)),
            estimate: Some(estimate),
            counters: Default::default(),
            dropped: 0,
            timing: Default::default(),
        };
        obs.sample(&rec, &|| live);
    }
    obs.checkpoint(&Checkpoint {
        t0_s: 0.0,
        t_h: 0.0,
        t_end_s: 100.0,
        e_a: 0.0220,
        e_m: 0.1841,
        v_max: 0.228,
        v_rms: 0.1,
        samples: 100_000,
        missing: 0,
    });
    let s = lock(&feed);
    Snapshot::take(&s, 20.0, 320)
}

fn render(width: u16, height: u16, app: &App, snap: &Snapshot) -> String {
    let mut term = Terminal::new(TestBackend::new(width, height)).unwrap();
    term.draw(|f| app.render(f, snap)).unwrap();
    let buf = term.backend().buffer().clone();
    let mut text = String::new();
    for y in 0..height {
        for x in 0..width {
            text.push_str(buf[(x, y)].symbol());
        }
        text.push('\n');
    }
    text
}

#[test]
fn every_pane_at_160_by_48() {
    let app = App::new(true);
    let screen = render(160, 48, &app, &known_state(false));
    for want in [
        "displacement [mm]",
        "voltage [V]",
        "|e| (max",
        "|V|",
        "estimates",
        "4.2195",
        "PINNED",
        "poles",
        "zero",
        "e_a, e_m (34-35) every 30 min",
        "18.41",
        "last T",
        "1.23",
        "voltage safety (limit ±1.6 V)",
        "saturated samples 0",
        "sim trilayer 'batch-one' | adaptive | batch-one | 0:30.0 / 4:00:00.0",
        "logs/run.csv",
    ] {
        assert!(
            screen.contains(want),
            "missing '{want}' at 160x48:\n{screen}"
        );
    }
    assert!(!screen.contains("SATURATING"), "{screen}");
    assert!(!screen.contains("P BOUND"), "{screen}");
}

#[test]
fn every_pane_at_80_by_24_degrades_but_stays_readable() {
    let app = App::new(false);
    let screen = render(80, 24, &app, &known_state(false));
    for want in [
        "displacement",
        "voltage [V]",
        "estimates",
        "4.2195",
        "e_a, e_m",
        "voltage safety",
        "adaptive",
    ] {
        assert!(
            screen.contains(want),
            "missing '{want}' at 80x24:\n{screen}"
        );
    }
}

#[test]
fn saturation_warning_cannot_be_missed() {
    let app = App::new(true);
    for (w, h) in [(80, 24), (160, 48)] {
        let screen = render(w, h, &app, &known_state(true));
        let banner = screen.lines().nth(1).unwrap();
        assert!(banner.contains("SATURATING"), "{w}x{h}:\n{screen}");
        assert!(screen.contains("saturated samples 42"), "{screen}");
    }
    // The bound on P shows on the estimates pane's border, at either size.
    for (w, h) in [(80, 24), (160, 48)] {
        let screen = render(w, h, &app, &known_state(true));
        assert!(screen.contains("P BOUND"), "{w}x{h}:\n{screen}");
    }
}

#[test]
fn help_lists_every_key_and_freeze_marks_the_status() {
    let mut app = App::new(true);
    app.help = true;
    let snap = known_state(false);
    let screen = render(160, 48, &app, &snap);
    for (keys, _) in ppybench::tui::app::KEYS {
        assert!(screen.contains(keys), "help lacks {keys}:\n{screen}");
    }
    app.help = false;
    app.frozen = Some(snap.clone());
    assert!(render(160, 48, &app, &snap)
        .lines()
        .next()
        .unwrap()
        .contains("FROZEN"));
}
