//! Every pane of the TUI rendered from a known state with ratatui's TestBackend, at 80×24 and
//! 160×48, and each pane's widget alone into a buffer: what a user must be able to read is on
//! screen. Live and replay modes answer their own keys.

use ppybench::control::Estimate;
use ppybench::experiment::guard::GuardStats;
use ppybench::experiment::log::Record;
use ppybench::experiment::metrics::Checkpoint;
use ppybench::experiment::pacer::Speed;
use ppybench::experiment::runner::{Live, Observer, RunInfo};
use ppybench::experiment::stop::{StopReason, StopRequest};
use ppybench::session::feed::{lock, new_feed, FeedObserver};
use ppybench::tui::app::{Action, App, Snapshot, KEYS};
use ppybench::tui::mode::Mode;
use ppybench::tui::panes::{
    EstimatesPane, HelpPopup, MetricsPane, ModeLine, SafetyPane, Sparklines, StatusLine, TracePane,
    VoltagePane, WarningBanner,
};
use ppybench::tui::replay::{Player, REPLAY_KEYS};
use ppybench::tui::theme::THEME;
use ratatui::backend::TestBackend;
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::Style;
use ratatui::widgets::Widget;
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
        metric_window_s: 100.0,
        checkpoint_every_s: 1800.0,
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
    for (keys, _) in KEYS {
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

/// A pane alone in a `width` × `height` buffer: the buffer and its text, a line per row.
fn pane(width: u16, height: u16, widget: impl Widget) -> (Buffer, String) {
    let mut buf = Buffer::empty(Rect::new(0, 0, width, height));
    widget.render(buf.area, &mut buf);
    let mut text = String::new();
    for y in 0..height {
        for x in 0..width {
            text.push_str(buf[(x, y)].symbol());
        }
        text.push('\n');
    }
    (buf, text)
}

fn assert_shows(text: &str, wants: &[&str]) {
    for want in wants {
        assert!(text.contains(want), "missing '{want}':\n{text}");
    }
}

/// Whether some non-blank cell is drawn in `style`'s colour.
fn drawn_in(buf: &Buffer, style: Style) -> bool {
    buf.content()
        .iter()
        .any(|c| c.symbol() != " " && Some(c.fg) == style.fg)
}

#[test]
fn trace_pane_alone() {
    let snap = known_state(false);
    let trace = |show_r| TracePane {
        view: &snap.view,
        window_s: 20.0,
        show_r,
        braille: true,
    };
    let (buf, text) = pane(60, 14, trace(false));
    assert_shows(
        &text,
        &[
            "┌ displacement [mm]  window 20s ─",
            "0.55 mm",
            "-0.55",
            "0:10.0",
            "0:30.0 [t]",
        ],
    );
    assert!(
        drawn_in(&buf, THEME.y) && drawn_in(&buf, THEME.y_m),
        "{text}"
    );
    assert!(!drawn_in(&buf, THEME.r), "r drawn unasked:\n{text}");
    let (buf, text) = pane(60, 14, trace(true));
    assert!(drawn_in(&buf, THEME.r), "r not drawn:\n{text}");
}

#[test]
fn voltage_pane_alone() {
    let snap = known_state(false);
    // Tall enough that the limit and the warning level are on rows of their own.
    let (buf, text) = pane(
        60,
        30,
        VoltagePane {
            view: &snap.view,
            info: &snap.shared.info,
            braille: false,
        },
    );
    // The axis spans the limit ±1.6 V and a tenth more.
    assert_shows(&text, &["┌ voltage [V] ─", "1.76 V", "-1.76", "0:30.0 [t]"]);
    for style in [THEME.v_limit, THEME.v_warn, THEME.voltage] {
        assert!(drawn_in(&buf, style), "{style:?} missing:\n{text}");
    }
}

#[test]
fn estimates_pane_alone() {
    let snap = known_state(false);
    let (_, text) = pane(
        44,
        8,
        EstimatesPane {
            shared: &snap.shared,
        },
    );
    assert_shows(
        &text,
        &[
            "estimates θ̂ (log scale m…M)",
            " â1    4.2195 [",
            " â2 10000.0000 [",
            "●] PINNED",
            " b̂1    2.2919 [",
            " b̂2    6.2729 [",
            " poles -2.110+99.978j, -2.110-99.978j",
            " zero -2.737 rad/s  gain 0.001 mm/V",
        ],
    );
    assert!(!text.contains("P BOUND"), "{text}");
    // The bound on P is on the border, however short the pane.
    let sat = known_state(true);
    let (_, text) = pane(
        44,
        3,
        EstimatesPane {
            shared: &sat.shared,
        },
    );
    assert!(text.lines().next().unwrap().contains("P BOUND"), "{text}");
    // Replay --reestimate: both estimates, each under its label.
    let mut re = known_state(false);
    re.shared.reestimate = Some((
        "re-estimated (estimator.beta=2)".into(),
        Estimate {
            theta: [1.5, 2.5, 3.5, 4.5],
            trace_p: 7.0,
            p_bound: true,
        },
    ));
    let (_, text) = pane(70, 16, EstimatesPane { shared: &re.shared });
    assert_shows(
        &text,
        &[
            "estimates: logged vs re-estimated",
            "P BOUND",
            "│logged",
            " â1    4.2195 [",
            "│re-estimated (estimator.beta=2)",
            " â1    1.5000 [",
            "tr P 7.000e0",
        ],
    );
    // A controller without an estimate (PID) says so.
    let empty = new_feed(snap.shared.info.clone());
    let (_, text) = pane(
        44,
        8,
        EstimatesPane {
            shared: &lock(&empty),
        },
    );
    assert_shows(&text, &["(this controller has no estimate)"]);
}

#[test]
fn metrics_pane_alone() {
    let snap = known_state(false);
    let (buf, text) = pane(
        44,
        7,
        MetricsPane {
            shared: &snap.shared,
        },
    );
    assert_shows(
        &text,
        &[
            "┌ e_a, e_m (34-35) every 30 min ─",
            "│t0 [h]  e_a [%]  e_m [%]  max|V|",
            "│0.00    2.20     18.41    0.228",
            "│last T  1.23     4.56",
        ],
    );
    assert!(drawn_in(&buf, THEME.rolling), "{text}");
}

#[test]
fn safety_pane_alone() {
    let snap = known_state(false);
    let safety = |short| SafetyPane {
        shared: &snap.shared,
        short,
    };
    let (buf, text) = pane(44, 7, safety(false));
    assert_shows(
        &text,
        &[
            "┌ voltage safety (limit ±1.6 V) ─",
            "│V now +0.2000 V   max |V| 0.2000 V",
            "│saturated samples 0",
            "│above 1.5 V: 0.00 s (longest 0.00 s)",
            "│link: crc 0 gaps 0 late 0",
        ],
    );
    assert!(!drawn_in(&buf, THEME.danger), "{text}");
    let (_, text) = pane(44, 5, safety(true));
    assert!(!text.contains("link:"), "{text}");
    // Above the warning level, the voltage now is in the danger style.
    let mut hot = known_state(false);
    hot.shared.last.as_mut().unwrap().v_V = 1.55;
    let (buf, text) = pane(
        44,
        7,
        SafetyPane {
            shared: &hot.shared,
            short: false,
        },
    );
    assert_shows(&text, &["V now +1.5500 V"]);
    assert!(drawn_in(&buf, THEME.danger), "{text}");
}

#[test]
fn status_line_alone() {
    let snap = known_state(false);
    let (_, text) = pane(
        160,
        1,
        StatusLine {
            shared: &snap.shared,
            frozen: false,
        },
    );
    assert!(
        text.starts_with(
            " ppybench  sim trilayer 'batch-one' | adaptive | batch-one | 0:30.0 / 4:00:00.0 \
             | 0.0 Hz | jitter p99 0.00 ms | dropped 0 | logs/run.csv"
        ),
        "{text}"
    );
    // The markers come first, so a narrow terminal keeps them.
    let mut ended = known_state(false);
    ended.shared.ended = Some(StopReason::Requested(StopRequest::User));
    let (_, text) = pane(
        50,
        1,
        StatusLine {
            shared: &ended.shared,
            frozen: true,
        },
    );
    assert!(
        text.starts_with(" ppybench  FROZEN  ENDED: stopped by user "),
        "{text}"
    );
}

#[test]
fn sparklines_alone() {
    let snap = known_state(false);
    let (buf, text) = pane(80, 4, Sparklines { view: &snap.view });
    // |y - y_m| peaks at 2 % of 0.5 mm.
    assert_shows(&text, &[" |e| (max 0.0100 mm) ─", " |V| ─", "█"]);
    assert!(drawn_in(&buf, THEME.error) && drawn_in(&buf, THEME.voltage));
}

#[test]
fn help_popup_alone() {
    let (_, text) = pane(
        80,
        16,
        HelpPopup {
            tables: &[KEYS, REPLAY_KEYS],
        },
    );
    assert_shows(&text, &["┌ keys ─"]);
    for (keys, what) in KEYS.iter().chain(REPLAY_KEYS) {
        let line = text
            .lines()
            .find(|l| l.contains(&format!(" {keys:<14}{what}")));
        assert!(line.is_some(), "help lacks '{keys}  {what}':\n{text}");
    }
    // Centred, and cut to a screen too small for it rather than drawn outside.
    let (_, text) = pane(40, 5, HelpPopup { tables: &[KEYS] });
    assert!(
        text.lines().next().unwrap().starts_with("┌ keys ─"),
        "{text}"
    );
}

#[test]
fn warning_banner_alone() {
    assert!(WarningBanner::of(&known_state(false).shared).is_none());
    let sat = known_state(true);
    let banner = WarningBanner::of(&sat.shared).expect("a saturation warning");
    let (buf, text) = pane(90, 1, &banner);
    assert!(
        text.starts_with(
            " ⚠ SATURATING: controller asks +2.300 V, clipped to ±1.6 V (42 samples so far) "
        ),
        "{text}"
    );
    // The whole row, blanks too, is in the warning's colours.
    assert!(buf.content().iter().all(|c| Some(c.bg) == THEME.warning.bg));
    let mut hot = known_state(false);
    hot.shared.last.as_mut().unwrap().v_V = 1.55;
    let banner = WarningBanner::of(&hot.shared).expect("a high-voltage warning");
    let (_, text) = pane(90, 1, &banner);
    assert!(
        text.starts_with(" ⚠ ABOVE 1.5 V for 0.00 s: sustained high voltage damages the actuator "),
        "{text}"
    );
}

fn player(reestimate: Option<&str>) -> Player {
    let recorded = chrono::DateTime::from_timestamp(1_735_732_800, 0).unwrap();
    Player::new(
        recorded,
        Speed::Factor(10.0),
        1800.0,
        reestimate.map(String::from),
    )
}

#[test]
fn mode_line_alone() {
    let p = player(Some("re-estimated (log's settings)"));
    let line = p.line();
    assert_eq!(
        line,
        " REPLAY playing  recorded 2025-01-01 12:00:00 UTC  speed 10×  at 0:00.0   \
         re-estimated (log's settings)   (? for keys)"
    );
    let (buf, text) = pane(120, 1, ModeLine { text: &line });
    assert!(text.starts_with(&line), "{text}");
    assert!(buf
        .content()
        .iter()
        .all(|c| c.modifier == THEME.mode_line.add_modifier));
}

#[test]
fn replay_mode_answers_its_keys_and_live_mode_ignores_them() {
    use crossterm::event::{KeyCode, KeyEvent};
    let snap = known_state(false);
    let key = |app: &mut App, code| app.on_key(KeyEvent::from(code), &snap);
    let mut app = App::with_mode(true, Mode::Replay(player(None)));
    assert!(app.mode.line().starts_with(" REPLAY playing "));
    assert_eq!(key(&mut app, KeyCode::Char('p')), Action::None);
    assert!(app.mode.line().starts_with(" REPLAY paused "));
    key(&mut app, KeyCode::Char('s'));
    assert!(
        app.mode.line().contains("speed 100×"),
        "{}",
        app.mode.line()
    );
    for _ in 0..2 {
        key(&mut app, KeyCode::Char('S'));
    }
    assert!(app.mode.line().contains("speed 1×"), "{}", app.mode.line());
    key(&mut app, KeyCode::Char('S'));
    assert!(app.mode.line().contains("speed max"), "{}", app.mode.line());
    // The common keys still come first.
    key(&mut app, KeyCode::Char('?'));
    assert!(app.help);
    let screen = render(160, 48, &app, &snap.clone().with_mode_line(app.mode.line()));
    assert!(
        screen
            .lines()
            .nth(1)
            .unwrap()
            .starts_with(" REPLAY paused "),
        "{screen}"
    );
    for (keys, _) in KEYS.iter().chain(REPLAY_KEYS) {
        assert!(screen.contains(keys), "help lacks {keys}:\n{screen}");
    }
    assert_eq!(key(&mut app, KeyCode::Char('q')), Action::Quit);
    // Live: no mode line, its own quit keys in the help, the player's keys do nothing.
    let mut live = App::new(true);
    assert_eq!(live.mode.line(), "");
    assert_eq!(key(&mut live, KeyCode::Char('p')), Action::None);
    assert!(!live.mode.keys().iter().any(|(k, _)| *k == "p"));
    assert_eq!(key(&mut live, KeyCode::Esc), Action::Quit);
    // Ctrl-C is SIGINT's, in every mode.
    let ctrl_c = KeyEvent::new(KeyCode::Char('c'), crossterm::event::KeyModifiers::CONTROL);
    assert_eq!(live.on_key(ctrl_c, &snap), Action::Interrupt);
}
