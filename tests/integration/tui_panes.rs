//! Every pane of the TUI rendered from a known state with ratatui's TestBackend, at 80×24 (a
//! first-class size) and 200×50, for a live run, a PID run, a serial plant, a replay and a
//! screen attached to a run in another process, and each pane's widget alone into a buffer:
//! what a user must be able to read is on screen, whole (no number or unit cut), and a warning
//! never moves a pane. The modes answer their own keys.

use ppybench::control::Estimate;
use ppybench::experiment::drying::{DryingGlance, DryingState, DryingStatus, Forecast};
use ppybench::experiment::guard::GuardStats;
use ppybench::experiment::log::Record;
use ppybench::experiment::metrics::Checkpoint;
use ppybench::experiment::pacer::{Speed, TimingStats};
use ppybench::experiment::runner::{Live, Observer, RunInfo};
use ppybench::experiment::stop::{StopReason, StopRequest};
use ppybench::plant::LinkCounters;
use ppybench::session::client::Link;
use ppybench::session::feed::{lock, new_feed, FeedObserver};
use ppybench::tui::app::{Action, App, Snapshot, KEYS};
use ppybench::tui::attached::{Attached, ATTACHED_KEYS};
use ppybench::tui::layout::Screen;
use ppybench::tui::live::LIVE_KEYS;
use ppybench::tui::mode::Mode;
use ppybench::tui::panes::{
    sig4, EstimatesPane, HelpPopup, InfoLine, MetricsPane, ModeLine, SafetyPane, Sparklines,
    StatusLine, TracePane, VoltagePane, WarningBanner,
};
use ppybench::tui::replay::{PlayerKeys, REPLAY_KEYS};
use ppybench::tui::theme::THEME;
use ratatui::backend::TestBackend;
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::Style;
use ratatui::widgets::Widget;
use ratatui::Terminal;

const SERIAL: &str = "serial DAQ on /dev/ttyACM0 (SN PPY-0042, firmware 1.2.3, protocol v1) at \
                      1000 Hz, -2.000…2.000 V, 10 nm/count, handshake round trip 250 µs";

/// What the known state is a state of.
#[derive(Clone)]
struct Setup {
    /// The last command saturating, the estimator's bound on P acting.
    saturating: bool,
    /// The voltage of the last 10 ms (0.2 V; 1.55 V is above the warning level).
    v_last: f64,
    controller: &'static str,
    plant: &'static str,
    counters: LinkCounters,
    checkpoint_every_s: f64,
    /// Seconds of plant time fed.
    seconds: u64,
    /// The drying observer's figures (None: before its first update).
    drying: Option<DryingGlance>,
}

impl Default for Setup {
    fn default() -> Setup {
        Setup {
            saturating: false,
            v_last: 0.2,
            controller: "adaptive",
            plant: "sim trilayer 'batch-one': details",
            counters: LinkCounters::default(),
            checkpoint_every_s: 1800.0,
            seconds: 30,
            drying: None,
        }
    }
}

fn info(setup: &Setup) -> RunInfo {
    RunInfo {
        profile: "batch-one".into(),
        controller: setup.controller.into(),
        plant: setup.plant.into(),
        seed: 1,
        h: 1e-3,
        duration_s: 14_400.0,
        v_limit: 1.6,
        v_warn: 1.5,
        theta_bounds: (1e-3, 1e4),
        log_path: Some("logs/run.csv".into()),
        metric_window_s: 100.0,
        checkpoint_every_s: setup.checkpoint_every_s,
    }
}

/// A run `seconds` in at 1 kHz, real time: 0.5 mm sines, â2 pinned at M (the adaptive
/// controller; PID has no estimate); checkpoints every `checkpoint_every_s` up to now.
// Every field given: the default only fills a column added later.
#[allow(clippy::needless_update)]
fn state(setup: &Setup) -> Snapshot {
    let feed = new_feed(info(setup));
    let mut obs = FeedObserver::new(feed.clone());
    let estimate = (setup.controller == "adaptive").then_some(Estimate {
        theta: [4.2195, 1e4, 2.2919, 6.2729],
        trace_p: 1234.0,
        p_bound: setup.saturating,
    });
    let mut guard = GuardStats {
        saturated_samples: if setup.saturating { 42 } else { 0 },
        ..GuardStats::default()
    };
    let n = setup.seconds * 1000;
    // One sample into a new 10 ms bucket publishes the one before.
    for k in 0..=n {
        let t = k as f64 * 1e-3;
        let ym = 0.5 * (std::f64::consts::PI * t).sin();
        let last = k + 10 > n;
        let rec = Record {
            t_s: t,
            r_mm: ym,
            ym_mm: ym,
            y_mm: 0.98 * ym,
            yraw_mm: 0.98 * ym,
            v_V: if last { setup.v_last } else { 0.2 * ym },
            theta: estimate.map_or([f64::NAN; 4], |e| e.theta),
            trace_p: estimate.map_or(f64::NAN, |e| e.trace_p),
            flags: 0,
            ..Record::default()
        };
        guard.record(rec.v_V, 0, 1.5, 1e-3);
        let live = Live {
            k: k + 1,
            total: 14_400_000,
            h: 1e-3,
            guard,
            v_requested: if setup.saturating && last {
                2.3
            } else {
                rec.v_V
            },
            rolling: Some((0.0123, 0.0456)),
            estimate,
            counters: setup.counters,
            dropped: 0,
            timing: TimingStats {
                achieved_hz: 1000.0,
                jitter_p99_s: 1.3e-4,
            },
            drying: setup.drying,
        };
        obs.sample(&rec, &|| live);
    }
    let mut t0 = 0.0;
    while t0 + 100.0 <= setup.seconds as f64 || t0 == 0.0 {
        obs.checkpoint(&Checkpoint {
            t0_s: t0,
            t_h: t0 / 3600.0,
            t_end_s: t0 + 100.0,
            e_a: 0.0220,
            e_m: 0.1841,
            v_max: 0.228,
            v_rms: 0.1,
            samples: 100_000,
            missing: 0,
            final_window: false,
        });
        t0 += setup.checkpoint_every_s;
    }
    let s = lock(&feed);
    let mut snap = Snapshot::take(&s, 20.0, 400);
    snap.wall = chrono::TimeZone::with_ymd_and_hms(&chrono::Local, 2025, 1, 1, 12, 0, 0).unwrap();
    snap
}

fn known_state(saturating: bool) -> Snapshot {
    state(&Setup {
        saturating,
        v_last: if saturating { 1.6 } else { 0.2 },
        ..Setup::default()
    })
}

/// The screen's cells, a line per row.
fn text_of(buf: &Buffer) -> String {
    let area = buf.area;
    let mut text = String::new();
    for y in 0..area.height {
        for x in 0..area.width {
            text.push_str(buf[(x, y)].symbol());
        }
        text.push('\n');
    }
    text
}

fn draw(width: u16, height: u16, app: &App, snap: &Snapshot) -> Buffer {
    let mut term = Terminal::new(TestBackend::new(width, height)).unwrap();
    term.draw(|f| f.render_widget(Screen::new(app, snap), f.area()))
        .unwrap();
    term.backend().buffer().clone()
}

fn render(width: u16, height: u16, app: &App, snap: &Snapshot) -> String {
    text_of(&draw(width, height, app, snap))
}

fn row(screen: &str, n: usize) -> &str {
    screen.lines().nth(n).unwrap()
}

fn assert_shows(text: &str, wants: &[&str]) {
    for want in wants {
        assert!(text.contains(want), "missing '{want}':\n{text}");
    }
}

/// A one-line pane ends in a blank: nothing ran past the edge and was cut.
fn assert_uncut(line: &str, what: &str, screen: &str) {
    assert!(line.ends_with(' '), "{what} runs to the edge:\n{screen}");
}

/// Where the panes' corners are: a warning must not move them.
fn corners(screen: &str) -> Vec<(usize, usize)> {
    screen
        .lines()
        .enumerate()
        .flat_map(|(y, l)| {
            l.chars()
                .enumerate()
                .filter(|(_, c)| "┌┐└┘".contains(*c))
                .map(move |(x, _)| (x, y))
        })
        .collect()
}

/// Whether some non-blank cell is drawn in `style`'s colour.
fn drawn_in(buf: &Buffer, style: Style) -> bool {
    buf.content()
        .iter()
        .any(|c| c.symbol() != " " && Some(c.fg) == style.fg)
}

const SIZES: [(u16, u16); 2] = [(80, 24), (200, 50)];

/// The row of the reserved line (warnings, the end, the mode's line).
fn reserved(height: u16) -> usize {
    if height >= 30 {
        2
    } else {
        1
    }
}

#[test]
fn a_live_run_shows_every_field_whole_at_80_by_24_and_200_by_50() {
    let app = App::new(true);
    let snap = known_state(false);
    for (w, h) in SIZES {
        let screen = render(w, h, &app, &snap);
        let wide = w >= 100;
        // The status line, by priority: state, elapsed / total and left, rate, dropped, log.
        let status = row(&screen, 0);
        assert_shows(
            status,
            &[
                " RUNNING ",
                " 0:30.0 / 4:00:00.0",
                "3:59:30 left",
                "1000.0 Hz",
                "dropped 0",
                "logs/run.csv",
            ],
        );
        assert_uncut(status, "status line", &screen);
        // Who runs what and how fast: the info line (the reserved row at 24 rows).
        let info = row(&screen, 1);
        assert_shows(
            info,
            &[" batch-one", " · adaptive", " · ×1.0", " · ETA 15:59"],
        );
        assert_uncut(info, "info line", &screen);
        if wide {
            assert_shows(info, &["sim trilayer 'batch-one'", "jitter p99 0.13 ms"]);
            assert!(!info.contains("details"), "{screen}");
        }
        let mut wants = vec![
            // The legend, always.
            "displacement [mm] 20s",
            "━y",
            "╍y_m",
            "voltage [V]",
            "━V",
            "━limit",
            "━1.5 V",
            // The axis fits the signal (0.2 V, not ±1.76 V); the limit is out of view.
            "0.22",
            "0:10.0",
            "0:30.0",
            // Estimates: every figure with its unit.
            " â1     4.2195 [",
            " â2 10000.0000 [",
            "] PINNED",
            " b̂2     6.2729 [",
            "rad/s",
            " mm/V",
            " tr P 1.23e3 ",
            // Metrics at the profile's spacing and window T, t0 as h:mm:ss; last T with its
            // max |V| and RMS (issue 27: 80×24 too).
            "every 30m, T = 100s",
            "0.071",
            // Safety: four whole lines and the way out on the border, at every size.
            "voltage safety (limit ±1.6 V)",
            " saturated samples 0",
            " above 1.5 V: 0.00 s",
            " longest above: 0.00 s",
            " q stop · d detach · ? keys ",
        ];
        if wide {
            // A short screen leaves the zero out (the checkpoint table keeps its rows).
            wants.push(" zero ");
            wants.extend([
                "e_a, e_m (34-35) every 30m",
                "t0       e_a [%] e_m [%] max [V] RMS [V]",
                "0:00:00  2.20    18.41   0.228   0.100",
                "last T   1.23    4.56    0.200   0.071",
            ]);
            wants.extend([
                " V now +0.2000 V   max |V| 0.2000 V",
                "|e| (max 0.0100 mm)",
                "|V| (max 0.200 V)",
            ]);
        } else {
            wants.extend([
                "t0       e_a%  e_m%  max V RMS V",
                "0:00:00  2.20  18.41 0.228 0.100",
                "last T   1.23  4.56  0.200 0.071",
                " V now +0.2000 V  max 0.2000 V",
                "|e|≤0.0100 mm",
                "|V|≤0.200 V",
            ]);
        }
        for want in wants {
            assert!(
                screen.contains(want),
                "{w}x{h}: missing '{want}':\n{screen}"
            );
        }
        assert!(!screen.contains("1.76"), "{screen}");
        assert!(!screen.contains("SATURATING"), "{screen}");
        assert!(!screen.contains("P BOUND"), "{screen}");
        assert!(!screen.contains("FROZEN"), "{screen}");
        // A simulated plant has no link to count.
        assert!(!screen.contains("link:"), "{screen}");
    }
}

#[test]
fn warnings_take_the_reserved_line_and_move_nothing() {
    let app = App::new(true);
    let calm = known_state(false);
    let sat = known_state(true);
    let hot = state(&Setup {
        v_last: 1.55,
        ..Setup::default()
    });
    for (w, h) in SIZES {
        let quiet = render(w, h, &app, &calm);
        for (snap, want) in [
            (
                &sat,
                " ⚠ SATURATING: controller asks +2.300 V, clipped to ±1.6 V (42 samples so far) ",
            ),
            (
                &hot,
                " ⚠ ABOVE 1.5 V for 0.01 s: sustained high voltage damages the actuator ",
            ),
        ] {
            let screen = render(w, h, &app, snap);
            assert!(
                row(&screen, reserved(h)).starts_with(want),
                "{w}x{h}:\n{screen}"
            );
            assert_eq!(
                corners(&screen),
                corners(&quiet),
                "{w}x{h}: a pane moved:\n{screen}"
            );
        }
        let screen = render(w, h, &app, &sat);
        assert_shows(&screen, &["saturated samples 42", "P BOUND"]);
    }
}

#[test]
fn the_voltage_axis_fits_the_signal_labels_the_levels_in_view_and_v_fixes_it() {
    let hot = state(&Setup {
        v_last: 1.55,
        ..Setup::default()
    });
    let mut app = App::new(true);
    let screen = render(200, 50, &app, &hot);
    // Up to 1.55 V: the limit and the warning level are in view, each labelled on its row.
    assert_shows(&screen, &["+1.60", "+1.50"]);
    assert!(!screen.contains("-1.50"), "{screen}");
    app.v_fixed = true;
    let screen = render(200, 50, &app, &known_state(false));
    assert_shows(
        &screen,
        &["voltage [V] ±limit", "+1.60", "+1.50", "-1.50", "-1.60"],
    );
    // The key toggles it.
    use crossterm::event::{KeyCode, KeyEvent};
    let snap = known_state(false);
    app.on_key(KeyEvent::from(KeyCode::Char('v')), &snap);
    assert!(!app.v_fixed);
}

#[test]
fn no_braille_draws_lines_in_half_blocks() {
    let app = App::new(false);
    let buf = draw(80, 24, &app, &known_state(false));
    let text = text_of(&buf);
    assert!(
        !text.chars().any(|c| ('\u{2800}'..='\u{28ff}').contains(&c)),
        "{text}"
    );
    // The voltage spans several rows of half blocks, not a row of dots.
    let rows_with_blocks = text
        .lines()
        .skip(14)
        .take(8)
        .filter(|l| l.chars().any(|c| "▀▄█".contains(c)))
        .count();
    assert!(rows_with_blocks >= 4, "{text}");
}

#[test]
fn freeze_keeps_the_clock_going_and_marks_the_screen() {
    let mut app = App::new(true);
    app.frozen = Some(state(&Setup {
        seconds: 20,
        ..Setup::default()
    }));
    for (w, h) in SIZES {
        let screen = render(w, h, &app, &known_state(false));
        let status = row(&screen, 0);
        assert_shows(status, &[" RUNNING ", " FROZEN ", " 0:30.0 / 4:00:00.0"]);
        // The panes show the frozen window (to 0:20.0), the status line the run now.
        assert!(screen.contains("0:20.0 ┘"), "{screen}");
        assert!(!screen.contains("0:30.0 ┘"), "{screen}");
    }
}

#[test]
fn a_controller_without_estimates_takes_two_lines_and_no_observer_figure() {
    let app = App::new(true);
    let pid = state(&Setup {
        controller: "pid",
        ..Setup::default()
    });
    for (w, h) in SIZES {
        let screen = render(w, h, &app, &pid);
        assert_shows(
            &screen,
            &[
                "┌ estimates ─",
                "│ none: pid has no estimator",
                "│ observer: unavailable",
                " · pid",
            ],
        );
        assert!(!screen.contains("(this controller"), "{screen}");
        assert!(!screen.contains("D/D0"), "{screen}");
        // The row under them is the metrics pane's border.
        let at = screen
            .lines()
            .position(|l| l.contains("none: pid"))
            .unwrap();
        assert!(row(&screen, at + 3).contains("┌ e_a"), "{w}x{h}:\n{screen}");
        assert_shows(&screen, &["0:00:00  2.20", "18.41", "last T   1.23"]);
    }
}

#[test]
fn a_serial_plant_keeps_the_status_line_and_shows_its_link() {
    let app = App::new(true);
    let serial = state(&Setup {
        plant: SERIAL,
        counters: LinkCounters {
            crc_errors: 2,
            sequence_gaps: 1,
            late_answers: 3,
            missing_samples: 0,
            ..LinkCounters::default()
        },
        ..Setup::default()
    });
    for (w, h) in SIZES {
        let screen = render(w, h, &app, &serial);
        let status = row(&screen, 0);
        assert_shows(
            status,
            &[
                " RUNNING ",
                " 0:30.0 / 4:00:00.0",
                "3:59:30 left",
                "logs/run.csv",
            ],
        );
        assert!(!status.contains("serial"), "{screen}");
        assert_shows(&screen, &[" link: crc 2 gaps 1 late 3 "]);
        if w >= 100 {
            assert_shows(row(&screen, 1), &[" · serial DAQ on /dev/ttyACM0 · "]);
        }
    }
    // The whole description is in the help.
    let mut app = App::new(true);
    app.help = true;
    let screen = render(200, 50, &app, &serial);
    assert_shows(
        &screen,
        &[
            "plant: serial DAQ on /dev/ttyACM0 (SN PPY-0042",
            "handshake round trip 250 µs",
        ],
    );
}

#[test]
fn checkpoints_follow_the_profiles_spacing() {
    let app = App::new(true);
    let snap = state(&Setup {
        checkpoint_every_s: 60.0,
        seconds: 200,
        ..Setup::default()
    });
    for (w, h) in SIZES {
        let screen = render(w, h, &app, &snap);
        assert_shows(&screen, &["every 1m", "0:01:00  2.20", "last T"]);
        if h >= 30 {
            assert_shows(&screen, &["0:00:00  2.20", "0:01:00  2.20"]);
        }
    }
}

#[test]
fn the_end_says_so_and_a_fault_is_a_red_banner_with_the_reason_in_full() {
    let app = App::new(true);
    let mut done = known_state(false);
    done.shared.ended = Some(StopReason::Completed);
    let mut fault = known_state(false);
    let reason = "serial stall: no sample for 0.100 s after sequence 123456 (3 retries; the port \
                  /dev/ttyACM0 is still open)";
    fault.shared.ended = Some(StopReason::PlantStopped(reason.into()));
    for (w, h) in SIZES {
        let screen = render(w, h, &app, &done);
        assert_shows(row(&screen, 0), &[" ENDED ", " 0:30.0 / 4:00:00.0"]);
        assert!(!row(&screen, 0).contains("left"), "{screen}");
        assert!(
            row(&screen, reserved(h)).starts_with(" ENDED: completed — q to quit"),
            "{screen}"
        );
        // Every way out commands 0 V.
        assert_shows(&screen, &[" V now +0.0000 V"]);
        let buf = draw(w, h, &app, &fault);
        let screen = text_of(&buf);
        assert_shows(row(&screen, 0), &[" FAULT "]);
        let line = row(&screen, reserved(h));
        if w < 100 {
            assert!(
                line.starts_with(" FAULT: the reason is below — q to quit"),
                "{screen}"
            );
        } else {
            assert!(
                line.starts_with(" FAULT: plant stopped: serial stall"),
                "{screen}"
            );
        }
        assert_uncut(line, "end line", &screen);
        // The popup holds the reason in full, wrapped: every word of it is on screen.
        assert_shows(&screen, &["┌ FAULT ─", "q to quit"]);
        let popup: String = screen
            .lines()
            .filter(|l| l.contains('│'))
            .collect::<Vec<_>>()
            .join(" ");
        for word in reason.split_whitespace() {
            assert!(popup.contains(word), "{w}x{h}: '{word}' missing:\n{screen}");
        }
        assert!(buf
            .content()
            .iter()
            .any(|c| c.symbol() == "F" && Some(c.bg) == THEME.warning.bg));
    }
}

/// Issue 20, D1: a log that could not be written ends the run as a fault, the file and the
/// error in full, and the popup does not claim a footer.
#[test]
fn a_log_that_could_not_be_written_is_a_fault_naming_the_file_and_the_error() {
    let app = App::new(true);
    let mut st = known_state(false);
    let why = "logs/run.csv: No space left on device (os error 28)";
    st.shared.ended = Some(StopReason::LogFailed(why.into()));
    for (w, h) in SIZES {
        let screen = render(w, h, &app, &st);
        assert_shows(row(&screen, 0), &[" FAULT "]);
        assert_uncut(row(&screen, reserved(h)), "end line", &screen);
        let popup: String = screen
            .lines()
            .filter(|l| l.contains('│'))
            .collect::<Vec<_>>()
            .join(" ");
        for word in [
            "log",
            "write",
            "failed:",
            "logs/run.csv:",
            "No",
            "space",
            "(os",
            "28)",
        ] {
            assert!(popup.contains(word), "{w}x{h}: '{word}' missing:\n{screen}");
        }
        assert!(popup.contains("only if it still"), "{w}x{h}:\n{screen}");
        assert!(!popup.contains("has its footer"), "{w}x{h}:\n{screen}");
        assert_shows(&screen, &[" V now +0.0000 V"]);
    }
}

#[test]
fn replay_shows_its_mode_line_and_its_own_help() {
    let mut app = App::with_mode(
        true,
        Mode::Replay(player(Some("re-estimated (estimator.beta=2)"))),
    );
    let snap = known_state(false).with_mode_line(app.mode.line());
    for (w, h) in SIZES {
        let screen = render(w, h, &app, &snap);
        // Issue 27: before the log's length is known the total is not guessed from the
        // profile (4 h planned): an ellipsis, and no time left.
        assert_shows(row(&screen, 0), &[" REPLAY ", " 0:30.0 / …"]);
        assert!(!row(&screen, 0).contains("4:00:00"), "{screen}");
        assert!(!row(&screen, 0).contains("left"), "{screen}");
        let line = row(&screen, reserved(h));
        assert_shows(
            line,
            &[
                " REPLAY playing",
                "  speed 10×",
                "  at 0:00.0",
                "   (? for keys)",
            ],
        );
        assert_uncut(line, "mode line", &screen);
        if w >= 100 {
            assert_shows(
                line,
                &[
                    "recorded 2025-01-01 12:00:00 UTC",
                    "re-estimated (estimator.beta=2)",
                ],
            );
        }
    }
    // The log's length once known (the scan, or the player at the end): 12:10.5 of a
    // 4-h profile, in the status line and the mode line alike.
    if let Mode::Replay(p) = &app.mode {
        p.set_log_length_s(730.5);
    }
    let snap = known_state(false).with_mode_line(app.mode.line());
    for (w, h) in SIZES {
        let screen = render(w, h, &app, &snap);
        assert_shows(
            row(&screen, 0),
            &[" REPLAY ", " 0:30.0 / 12:10.5", "  0:11:40 left"],
        );
        assert!(!screen.contains("4:00:00"), "{w}x{h}:\n{screen}");
        assert_shows(row(&screen, reserved(h)), &["  at 0:00.0 / 12:10.5"]);
    }
    app.help = true;
    let screen = render(80, 24, &app, &snap);
    assert_shows(
        &screen,
        &["q, Esc, Ctrl-C", "quit the player", "?, h", "Home / End"],
    );
    assert!(!screen.contains("footer"), "{screen}");
}

#[test]
fn replay_with_a_second_estimate_fits_at_80_by_24() {
    let app = App::with_mode(true, Mode::Replay(player(None)));
    let mut re = known_state(true);
    re.shared.reestimate = Some((
        "re-estimated (estimator.beta=2)".into(),
        Estimate {
            theta: [1.5, 2.5, 3.5, 4.5],
            trace_p: 7.0,
            p_bound: true,
        },
    ));
    for (w, h) in SIZES {
        let screen = render(w, h, &app, &re);
        assert_shows(
            &screen,
            &[
                "│logged  tr P 1.23e3",
                "│re-estimated (estimator.beta=2)",
                " b̂2     4.5000 [",
                "P BOUND",
                "last T",
            ],
        );
    }
}

#[test]
fn help_lists_every_key_of_the_mode_first() {
    let mut app = App::new(true);
    app.help = true;
    let snap = known_state(false);
    for (w, h) in SIZES {
        let screen = render(w, h, &app, &snap);
        for (keys, what) in LIVE_KEYS.iter().chain(KEYS) {
            assert!(screen.contains(keys), "help lacks {keys}:\n{screen}");
            assert!(screen.contains(what), "help lacks '{what}':\n{screen}");
        }
        let help = &screen[screen.find("┌ keys").unwrap()..];
        assert!(
            help.find("q, Esc").unwrap() < help.find("space").unwrap(),
            "{screen}"
        );
        assert_shows(
            &screen,
            &[
                "?, h",
                "plant: sim trilayer 'batch-one': details",
                "log: logs/run.csv",
            ],
        );
    }
}

/// A pane alone in a `width` × `height` buffer: the buffer and its text, a line per row.
fn pane(width: u16, height: u16, widget: impl Widget) -> (Buffer, String) {
    let mut buf = Buffer::empty(Rect::new(0, 0, width, height));
    widget.render(buf.area, &mut buf);
    let text = text_of(&buf);
    (buf, text)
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
            "┌ displacement [mm] 20s ─",
            " ━y ╍y_m ┐",
            "│ 0.55",
            "│-0.55",
            "└ 0:10.0 ─",
            "─ 0:30.0 ┘",
        ],
    );
    assert!(
        drawn_in(&buf, THEME.y) && drawn_in(&buf, THEME.y_m),
        "{text}"
    );
    assert!(!drawn_in(&buf, THEME.r), "r drawn unasked:\n{text}");
    let (buf, text) = pane(60, 14, trace(true));
    assert!(drawn_in(&buf, THEME.r), "r not drawn:\n{text}");
    assert_shows(&text, &[" ━y ╍y_m ━r ┐"]);
}

#[test]
fn voltage_pane_alone() {
    let snap = known_state(true);
    let volts = |fixed| VoltagePane {
        view: &snap.view,
        info: &snap.shared.info,
        braille: false,
        fixed,
    };
    // Fitted to a signal up to the limit: the limit and the warning level labelled.
    let (buf, text) = pane(60, 30, volts(false));
    assert_shows(&text, &["┌ voltage [V] ─", "+1.60", "+1.50", "─ 0:30.0 ┘"]);
    for style in [THEME.v_limit, THEME.v_warn, THEME.voltage] {
        assert!(drawn_in(&buf, style), "{style:?} missing:\n{text}");
    }
    let (_, text) = pane(60, 30, volts(true));
    assert_shows(
        &text,
        &["voltage [V] ±limit", "1.76", "-1.76", "-1.60", "-1.50"],
    );
}

#[test]
fn estimates_pane_alone() {
    let snap = known_state(false);
    for width in [34, 44, 56] {
        let (_, text) = pane(
            width,
            EstimatesPane::rows(&snap.shared, false),
            EstimatesPane {
                shared: &snap.shared,
                compact: false,
            },
        );
        assert_shows(
            &text,
            &[
                "estimates θ̂",
                " â1     4.2195 [",
                " â2 10000.0000 [",
                "●] PINNED",
                " b̂1     2.2919 [",
                " b̂2     6.2729 [",
                " poles -2.110 ± 99.98j rad/s",
                " zero -2.737 rad/s",
                " gain 0.0006273 mm/V",
                // Before the observer's first update.
                " observer: waiting",
                " tr P 1.23e3 ",
            ],
        );
        assert!(!text.contains("P BOUND"), "{text}");
    }
    // The bound on P is on the border, however short the pane.
    let sat = known_state(true);
    let (_, text) = pane(
        34,
        3,
        EstimatesPane {
            shared: &sat.shared,
            compact: false,
        },
    );
    assert!(text.lines().next().unwrap().contains(" P BOUND "), "{text}");
    // A controller without an estimate (PID) says so in one line.
    let pid = state(&Setup {
        controller: "pid",
        ..Setup::default()
    });
    assert_eq!(EstimatesPane::rows(&pid.shared, true), 4);
    let (_, text) = pane(
        34,
        4,
        EstimatesPane {
            shared: &pid.shared,
            compact: true,
        },
    );
    assert_shows(
        &text,
        &["│ none: pid has no estimator", "│ observer: unavailable"],
    );
}

#[test]
fn metrics_pane_alone() {
    let snap = known_state(false);
    let pane_of = |snap: &Snapshot, w, h| {
        pane(
            w,
            h,
            MetricsPane {
                shared: &snap.shared,
                v_max_last_t: snap.v_max_last_t,
                v_rms_last_t: snap.v_rms_last_t,
            },
        )
    };
    // Issue 27: at 80×24's side column too, the spacing T in the title and the RMS column,
    // the last T's RMS with it (0.1 sin πt V: 0.0707 V).
    let (buf, text) = pane_of(&snap, 34, 7);
    assert_shows(
        &text,
        &[
            "┌ e_a e_m every 30m, T = 100s ",
            "│t0       e_a%  e_m%  max V RMS V│",
            "│0:00:00  2.20  18.41 0.228 0.100│",
            "│last T   1.23  4.56  0.200 0.071│",
        ],
    );
    assert!(drawn_in(&buf, THEME.rolling), "{text}");
    let (_, text) = pane_of(&snap, 56, 7);
    assert_shows(
        &text,
        &[
            "e_a, e_m (34-35) every 30m, T = 100s",
            "RMS [V]",
            "0.100",
            "│last T   1.23    4.56    0.200   0.071",
        ],
    );
    // Issue 17: the last T before the end is labelled, with its start time under the label.
    let mut snap = known_state(false);
    let last = snap.shared.checkpoints.last_mut().unwrap();
    last.final_window = true;
    last.t0_s = 14_300.0;
    let (_, text) = pane_of(&snap, 34, 9);
    assert_shows(&text, &["│final T  2.20", "│3:58:20", "│last T"]);
}

#[test]
fn safety_pane_alone() {
    let snap = known_state(false);
    let (buf, text) = pane(
        34,
        SafetyPane::ROWS,
        SafetyPane {
            shared: &snap.shared,
            hint: " q stop · d detach · ? keys ",
        },
    );
    assert_shows(
        &text,
        &[
            "┌ voltage safety (limit ±1.6 V) ─",
            "│ V now +0.2000 V  max 0.2000 V  │",
            "│ saturated samples 0",
            "│ above 1.5 V: 0.00 s",
            "│ longest above: 0.00 s",
            "└ q stop · d detach · ? keys ─",
        ],
    );
    assert!(!drawn_in(&buf, THEME.danger), "{text}");
    // A loop on the device says so in the title, whole at every width.
    let device = state(&Setup {
        plant: "serial DAQ on /dev/ttyACM0 at 1000 Hz, loop on the device (capabilities 0x1)",
        ..Setup::default()
    });
    for (width, title) in [
        (34, "┌ loop on device (limit ±1.6 V) ─"),
        (60, "┌ voltage safety (limit ±1.6 V, loop on device) ─"),
    ] {
        let (_, text) = pane(
            width,
            SafetyPane::ROWS,
            SafetyPane {
                shared: &device.shared,
                hint: "",
            },
        );
        assert_shows(&text, &[title]);
    }
    // Above the warning level, the voltage now is in the danger style.
    let hot = state(&Setup {
        v_last: 1.55,
        ..Setup::default()
    });
    let (buf, text) = pane(
        44,
        SafetyPane::ROWS,
        SafetyPane {
            shared: &hot.shared,
            hint: "",
        },
    );
    assert_shows(
        &text,
        &["V now +1.5500 V   max |V| 1.5500 V", "above 1.5 V: 0.01 s"],
    );
    assert!(drawn_in(&buf, THEME.danger), "{text}");
}

#[test]
fn status_line_alone() {
    let snap = known_state(false);
    let state = App::new(true).mode.state(&snap.shared);
    let status = |shared, width, frozen| {
        pane(
            width,
            1,
            StatusLine {
                shared,
                state: &state,
                frozen,
            },
        )
        .1
    };
    assert_eq!(
        status(&snap.shared, 120, false).trim_end(),
        " ppybench   RUNNING  0:30.0 / 4:00:00.0  3:59:30 left  1000.0 Hz  dropped 0  logs/run.csv"
    );
    // Narrower: the name goes first, then the log's directory, then the log; never a field cut.
    assert_eq!(
        status(&snap.shared, 70, false).trim_end(),
        " RUNNING  0:30.0 / 4:00:00.0  3:59:30 left  1000.0 Hz  dropped 0"
    );
    let text = status(&snap.shared, 40, true);
    assert!(
        text.starts_with(" RUNNING   FROZEN  0:30.0 / 4:00:00.0"),
        "{text}"
    );
    // Issue 17: replay's player shows the replay's pace, not a sample rate (1000 samples/s
    // of a 1 kHz log is real time).
    let replay = ppybench::tui::mode::State {
        word: "REPLAY".into(),
        alarm: false,
        replay: true,
        log_length_s: None,
    };
    let (_, text) = pane(
        120,
        1,
        StatusLine {
            shared: &snap.shared,
            state: &replay,
            frozen: false,
        },
    );
    assert!(text.contains("  replay ×1.0  dropped 0"), "{text}");
    assert!(!text.contains("Hz"), "{text}");
}

#[test]
fn info_line_alone() {
    let snap = known_state(false);
    let (_, text) = pane(
        120,
        1,
        InfoLine {
            shared: &snap.shared,
            now: snap.wall,
        },
    );
    // 14 370 s left at 1000 samples a second: 15:59:30 after noon.
    assert_eq!(
        text.trim_end(),
        " batch-one · adaptive · sim trilayer 'batch-one' · ×1.0 · ETA 15:59 · jitter p99 0.13 ms"
    );
}

#[test]
fn sparklines_alone() {
    let snap = known_state(false);
    let (buf, text) = pane(
        80,
        4,
        Sparklines {
            view: &snap.view,
            compact: false,
            stacked: false,
        },
    );
    // |y - y_m| peaks at 2 % of 0.5 mm.
    assert_shows(
        &text,
        &[" |e| (max 0.0100 mm) ─", " |V| (max 0.200 V) ─", "█"],
    );
    assert!(drawn_in(&buf, THEME.error) && drawn_in(&buf, THEME.voltage));
    let (_, text) = pane(
        80,
        1,
        Sparklines {
            view: &snap.view,
            compact: true,
            stacked: false,
        },
    );
    assert_shows(&text, &[" |e|≤0.0100 mm ", " |V|≤0.200 V "]);
}

/// The help over the live panes, in every mode: a blank margin round its border (no pane's
/// border runs into it: no `┌┌`, `└│`), and no text against its border inside.
#[test]
fn the_help_is_drawn_on_a_cleared_area_with_its_text_inside_its_border() {
    let snap = known_state(false);
    let (attached_app, _link, _theirs) = attached();
    let mut apps = vec![
        App::new(true),
        App::with_mode(true, Mode::Replay(player(None))),
        attached_app,
    ];
    for app in &mut apps {
        app.help = true;
        for (w, h) in SIZES {
            let screen = render(w, h, app, &snap);
            let rows: Vec<Vec<char>> = screen.lines().map(|l| l.chars().collect()).collect();
            let top = rows
                .iter()
                .position(|r| r.iter().collect::<String>().contains("┌ keys "))
                .unwrap_or_else(|| panic!("no help at {w}x{h}:\n{screen}"));
            let left = rows[top].iter().position(|&c| c == '┌').unwrap();
            let right = left + rows[top][left..].iter().position(|&c| c == '┐').unwrap();
            let bottom = top + rows[top..].iter().position(|r| r[left] == '└').unwrap();
            let blank =
                |y: usize, x: usize| rows.get(y).and_then(|r| r.get(x)).is_none_or(|&c| c == ' ');
            for y in top.saturating_sub(1)..=bottom + 1 {
                for x in [left.wrapping_sub(1), right + 1] {
                    assert!(blank(y, x), "{w}x{h}: no margin at row {y}:\n{screen}");
                }
            }
            for x in left.saturating_sub(1)..=right + 1 {
                if top > 0 {
                    assert!(blank(top - 1, x), "{w}x{h}: no margin above:\n{screen}");
                }
                assert!(blank(bottom + 1, x), "{w}x{h}: no margin below:\n{screen}");
            }
            for y in top + 1..bottom {
                assert!(
                    blank(y, left + 1) && blank(y, right - 1),
                    "{w}x{h}: text against the border at row {y}:\n{screen}"
                );
            }
        }
    }
}

#[test]
fn help_popup_alone() {
    let (_, text) = pane(
        80,
        20,
        HelpPopup {
            tables: &[REPLAY_KEYS, KEYS],
            about: vec!["plant: a long description".into()],
        },
    );
    assert_shows(&text, &["┌ keys ─", " plant: a long description"]);
    for (keys, what) in REPLAY_KEYS.iter().chain(KEYS) {
        let line = text
            .lines()
            .find(|l| l.contains(&format!(" {keys:<15} {what}")));
        assert!(line.is_some(), "help lacks '{keys}  {what}':\n{text}");
    }
    // Centred, and cut to a screen too small for it rather than drawn outside.
    let (_, text) = pane(
        40,
        5,
        HelpPopup {
            tables: &[KEYS],
            about: Vec::new(),
        },
    );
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
    // None once the run has ended.
    let mut ended = known_state(true);
    ended.shared.ended = Some(StopReason::Requested(StopRequest::User));
    assert!(WarningBanner::of(&ended.shared).is_none());
}

fn player(reestimate: Option<&str>) -> PlayerKeys {
    let recorded = chrono::DateTime::from_timestamp(1_735_732_800, 0).unwrap();
    PlayerKeys::new(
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
        line.to_string(),
        " REPLAY playing  recorded 2025-01-01 12:00:00 UTC  speed 10×  at 0:00.0   \
         re-estimated (log's settings)   (? for keys)"
    );
    let (buf, text) = pane(120, 1, ModeLine { text: &line });
    assert!(text.starts_with(&line.to_string()), "{text}");
    assert!(buf
        .content()
        .iter()
        .all(|c| c.modifier == THEME.mode_line.add_modifier));
    // Narrow: the recording time and the label go, whole.
    let (_, text) = pane(60, 1, ModeLine { text: &line });
    assert_eq!(
        text.trim_end(),
        " REPLAY playing  speed 10×  at 0:00.0   (? for keys)"
    );
}

#[test]
fn numbers_keep_four_significant_digits() {
    assert_eq!(sig4(-2.1104), "-2.110");
    assert_eq!(sig4(99.978), "99.98");
    assert_eq!(sig4(1234.56), "1235");
    assert_eq!(sig4(0.0010234), "0.001023");
    assert_eq!(sig4(0.0), "0.000");
    assert_eq!(sig4(1.5e6), "1.500e6");
}

#[test]
fn modes_answer_their_own_keys() {
    use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
    let snap = known_state(false);
    let key = |app: &mut App, code| app.on_key(KeyEvent::from(code), &snap);
    let line = |app: &App| app.mode.line().to_string();
    let mut app = App::with_mode(true, Mode::Replay(player(None)));
    assert!(line(&app).starts_with(" REPLAY playing "));
    assert_eq!(key(&mut app, KeyCode::Char('p')), Action::None);
    assert!(line(&app).starts_with(" REPLAY paused "));
    key(&mut app, KeyCode::Char('s'));
    assert!(line(&app).contains("speed 100×"), "{}", line(&app));
    for _ in 0..2 {
        key(&mut app, KeyCode::Char('S'));
    }
    assert!(line(&app).contains("speed 1×"), "{}", line(&app));
    key(&mut app, KeyCode::Char('S'));
    assert!(line(&app).contains("speed max"), "{}", line(&app));
    // The common keys work in every mode.
    key(&mut app, KeyCode::Char('h'));
    assert!(app.help);
    key(&mut app, KeyCode::Char('?'));
    assert!(!app.help);
    assert_eq!(key(&mut app, KeyCode::Char('q')), Action::Quit);
    // Live: no mode line, its own quit keys in the help, the player's keys do nothing.
    let mut live = App::new(true);
    assert!(live.mode.line().is_empty());
    assert_eq!(key(&mut live, KeyCode::Char('p')), Action::None);
    assert!(!live.mode.keys().iter().any(|(k, _)| *k == "p"));
    // q or Esc on a running experiment asks; only y stops it.
    for (quit, answer, then) in [
        (KeyCode::Esc, 'n', Action::None),
        (KeyCode::Char('q'), 'q', Action::None),
        (KeyCode::Char('q'), 'y', Action::Quit),
    ] {
        assert_eq!(key(&mut live, quit), Action::None);
        let asked = live.mode.line().to_string();
        assert!(asked.contains("STOP the run? 3:59:30 left"), "{asked}");
        assert_eq!(key(&mut live, KeyCode::Char(answer)), then);
        assert!(live.mode.line().is_empty());
    }
    assert_eq!(key(&mut live, KeyCode::Char('d')), Action::Detach);
    // An ended run quits at once, and d has nothing to leave running.
    let mut ended = known_state(false);
    ended.shared.ended = Some(StopReason::Completed);
    assert_eq!(
        live.on_key(KeyEvent::from(KeyCode::Char('q')), &ended),
        Action::Quit
    );
    assert_eq!(
        live.on_key(KeyEvent::from(KeyCode::Char('d')), &ended),
        Action::None
    );
    // Ctrl-C is SIGINT's, in every mode.
    let ctrl_c = KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL);
    assert_eq!(live.on_key(ctrl_c, &snap), Action::Interrupt);
    assert_eq!(app.on_key(ctrl_c, &snap), Action::Interrupt);
}

/// A screen attached to run 1 of process 4242; the other end of its link.
fn attached() -> (App, std::sync::Arc<Link>, std::os::unix::net::UnixStream) {
    let (ours, theirs) = std::os::unix::net::UnixStream::pair().unwrap();
    let link = std::sync::Arc::new(Link::new("1".into(), 4242, ours));
    let app = App::with_mode(true, Mode::Attached(Attached::new(link.clone())));
    (app, link, theirs)
}

#[test]
fn an_attached_screen_shows_every_field_and_says_what_q_does() {
    use crossterm::event::{KeyCode, KeyEvent};
    let (mut app, link, mut theirs) = attached();
    let live = known_state(false);
    for (w, h) in SIZES {
        let snap = live.clone().with_mode_line(app.mode.line());
        let screen = render(w, h, &app, &snap);
        let status = row(&screen, 0);
        assert_shows(
            status,
            &[
                " ATTACHED ",
                " 0:30.0 / 4:00:00.0",
                "3:59:30 left",
                "1000.0 Hz",
                "dropped 0",
                "logs/run.csv",
            ],
        );
        let line = row(&screen, reserved(h));
        assert_shows(
            line,
            &[" ATTACHED to run 1 (pid 4242) · q detach · x stop the run"],
        );
        assert_uncut(line, "mode line", &screen);
        assert_shows(
            &screen,
            &[
                "━y",
                "╍y_m",
                "━limit",
                " â1     4.2195 [",
                " tr P 1.23e3 ",
                "0:00:00  2.20",
                "18.41",
                "last T   1.23",
                " saturated samples 0",
                " longest above: 0.00 s",
                " q detach · x stop · ? keys ",
            ],
        );
    }
    // Its help: q detaches, the run is stopped by x then y.
    app.help = true;
    let screen = render(80, 24, &app, &live);
    for (keys, what) in ATTACHED_KEYS.iter().chain(KEYS) {
        assert!(
            screen.contains(keys) && screen.contains(what),
            "help lacks {keys}:\n{screen}"
        );
    }
    app.help = false;
    // x asks; any other key keeps the run going; y stops it over the link.
    let key = |app: &mut App, c| app.on_key(KeyEvent::from(KeyCode::Char(c)), &live);
    assert_eq!(key(&mut app, 'x'), Action::None);
    assert!(app
        .mode
        .line()
        .to_string()
        .contains("STOP run 1? 0 V, log footer — y to stop"));
    assert_eq!(
        key(&mut app, 'q'),
        Action::None,
        "q answers the question, it does not quit"
    );
    assert!(app.mode.line().to_string().contains("q detach"));
    key(&mut app, 'x');
    key(&mut app, 'y');
    assert!(app.mode.line().to_string().contains("stop requested"));
    theirs
        .set_read_timeout(Some(std::time::Duration::from_secs(5)))
        .unwrap();
    let asked: Option<ppybench::session::wire::Request> =
        ppybench::session::wire::recv(&mut theirs).unwrap();
    assert_eq!(asked, Some(ppybench::session::wire::Request::Stop));
    assert_eq!(key(&mut app, 'q'), Action::Quit);
    // The end, as the run told it; then the link closing.
    let mut done = known_state(false);
    done.shared.ended = Some(StopReason::Requested(StopRequest::Request));
    for (w, h) in SIZES {
        let screen = render(w, h, &app, &done.clone().with_mode_line(app.mode.line()));
        assert!(
            row(&screen, reserved(h))
                .starts_with(" ENDED: stopped by request — q to close this screen"),
            "{screen}"
        );
        assert_shows(row(&screen, 0), &[" ENDED "]);
    }
    link.close("the run's process has exited".into());
    let screen = render(80, 24, &app, &live.clone().with_mode_line(app.mode.line()));
    assert_shows(
        row(&screen, 1),
        &["ATTACHED to run 1 (pid 4242) · the run's process has exited"],
    );
    assert_shows(row(&screen, 0), &[" LINK LOST "]);
}

/// The observer tracking: D at 44 %, C_m at 98 %, the limit `in_s` away (±10 min).
fn drying_glance(in_s: f64) -> DryingGlance {
    let mut state = DryingState::new(DryingStatus::Tracking);
    state.d_ratio = 0.4412;
    state.cm_ratio = 0.9796;
    state.d_rate_per_h = -0.392;
    state.forecast = Forecast::In {
        in_s,
        early_s: in_s - 600.0,
        late_s: in_s + 600.0,
    };
    DryingGlance {
        state,
        warn_horizon_s: 1800.0,
    }
}

#[test]
fn the_observer_line_fits_at_80_by_24_and_turns_red_under_the_horizon() {
    let app = App::new(true);
    for (w, h) in SIZES {
        let far = state(&Setup {
            drying: Some(drying_glance(2.0 * 3600.0 + 12.0 * 60.0)),
            ..Setup::default()
        });
        let buf = draw(w, h, &app, &far);
        let screen = text_of(&buf);
        assert_shows(
            &screen,
            &[
                "│ 1.5 V in 2 h 12 min ± 10 min",
                // The estimates above it stay whole.
                "│ b̂2",
                "┌ voltage safety",
            ],
        );
        if h >= 30 {
            assert_shows(&screen, &["│ D/D0 0.44  C_m/C0 0.98"]);
            assert!(
                screen.contains("-39 %/h") || screen.contains("-39%/h"),
                "{screen}"
            );
        } else {
            // Issue 27: a short screen shows C_m/C0 too (and the forecast's band).
            assert_shows(
                &screen,
                &[" tr P 1.23e3 ", "│ D/D0 0.44  C_m/C0 0.98", "± 10 min"],
            );
        }
        assert!(!forecast_in(&buf, THEME.danger), "{w}x{h}:\n{screen}");
        // Nearer than observer.warn_horizon_s: the same line in red, nothing moved.
        let near = state(&Setup {
            drying: Some(drying_glance(20.0 * 60.0)),
            ..Setup::default()
        });
        let near_buf = draw(w, h, &app, &near);
        let near_screen = text_of(&near_buf);
        assert_shows(&near_screen, &["│ 1.5 V in 20 min ± 10 min"]);
        assert!(
            forecast_in(&near_buf, THEME.danger),
            "{w}x{h}:\n{near_screen}"
        );
        assert_eq!(corners(&screen), corners(&near_screen));
        // An adaptive run whose observer is off says so, with no figure.
        let mut off = drying_glance(0.0);
        off.state = DryingState::new(DryingStatus::Unavailable("unavailable: observer off"));
        let off_screen = render(
            w,
            h,
            &app,
            &state(&Setup {
                drying: Some(off),
                ..Setup::default()
            }),
        );
        assert_shows(&off_screen, &["│ observer: unavailable"]);
        assert!(!off_screen.contains("D/D0"), "{off_screen}");
    }
}

/// Issue 30: while θ̂ cannot be read (here the loop saturates) the pane shows the last good
/// figures marked `held`, and why, in red; never as the actuator's state, never a forecast
/// fitted to the clipped stretch. The status crosses the session wire.
#[test]
fn a_held_observer_shows_its_last_figures_marked_held_and_why() {
    use ppybench::experiment::drying::HoldReason;
    use ppybench::session::wire::WireLive;
    let app = App::new(true);
    let mut held = drying_glance(0.0);
    held.state.status = DryingStatus::Held(HoldReason::Saturated);
    held.state.d_ratio = 0.3061;
    held.state.cm_ratio = 0.7689;
    held.state.forecast = Forecast::Saturated;
    for (w, h) in SIZES {
        let snap = state(&Setup {
            drying: Some(held),
            ..Setup::default()
        });
        let buf = draw(w, h, &app, &snap);
        let screen = text_of(&buf);
        assert!(!screen.contains("1.5 V in"), "{w}x{h}:\n{screen}");
        let (y, line) = screen
            .lines()
            .enumerate()
            .find(|(_, l)| l.contains("│ held: "))
            .unwrap_or_else(|| panic!("no reason:\n{screen}"));
        assert!(
            line.contains("held: the loop saturates") || line.contains("held: saturated"),
            "{line}"
        );
        let x = line.find("held: ").unwrap();
        let x = line[..x].chars().count() as u16;
        assert_eq!(
            Some(buf[(x, y as u16)].fg),
            THEME.danger.fg,
            "{w}x{h}:\n{screen}"
        );
        // Issue 27: every size shows C_m/C0 beside D/D0.
        assert_shows(&screen, &["│ D/D0 0.31  C_m/C0 0.77  held"]);
    }
    let live = state(&Setup {
        drying: Some(held),
        ..Setup::default()
    })
    .shared
    .live
    .unwrap();
    let json = serde_json::to_string(&WireLive::from(&live)).unwrap();
    let back: Live = serde_json::from_str::<WireLive>(&json).unwrap().into();
    assert_eq!(
        back.drying.unwrap().state.status,
        DryingStatus::Held(HoldReason::Saturated)
    );
}

#[test]
fn the_observer_crosses_the_session_wire_whole() {
    use ppybench::session::wire::WireLive;
    let snap = state(&Setup {
        drying: Some(drying_glance(7920.0)),
        ..Setup::default()
    });
    let live = snap.shared.live.unwrap();
    let json = serde_json::to_string(&WireLive::from(&live)).unwrap();
    let back: Live = serde_json::from_str::<WireLive>(&json).unwrap().into();
    assert_eq!(shown(back.drying), shown(live.drying));
    // An unbounded late edge (null on the wire) comes back unbounded.
    let mut open = drying_glance(7920.0);
    open.state.forecast = Forecast::In {
        in_s: 7920.0,
        early_s: 7000.0,
        late_s: f64::INFINITY,
    };
    let live = Live {
        drying: Some(open),
        ..live
    };
    let json = serde_json::to_string(&WireLive::from(&live)).unwrap();
    let back: Live = serde_json::from_str::<WireLive>(&json).unwrap().into();
    assert_eq!(shown(back.drying), shown(Some(open)));
    // A run from before the observer sends no `drying`: the screen shows none.
    let old = json.replace(&json[json.find(",\"drying\"").unwrap()..json.len() - 1], "");
    let back: Live = serde_json::from_str::<WireLive>(&old).unwrap().into();
    assert!(back.drying.is_none());
}

/// Whether the forecast's line (`1.5 V in …`) is drawn in `style`'s colour.
fn forecast_in(buf: &Buffer, style: Style) -> bool {
    let text = text_of(buf);
    let (y, line) = text
        .lines()
        .enumerate()
        .find(|(_, l)| l.contains("1.5 V in"))
        .expect("a forecast line");
    let x = line.chars().take_while(|&c| c != '1').count();
    Some(buf[(x as u16, y as u16)].fg) == style.fg
}

/// What the screen shows of a glance (NaN-free, so comparable).
fn shown(g: Option<DryingGlance>) -> Option<(String, String, String, f64)> {
    g.map(|g| {
        let s = g.state;
        (
            s.status.text().to_string(),
            format!("{:.4} {:.4} {:.4}", s.d_ratio, s.cm_ratio, s.d_rate_per_h),
            format!("{:?}", s.forecast),
            g.warn_horizon_s,
        )
    })
}

/// The rows of the box whose top border row contains `title`, in the columns from `x0`:
/// (its top row, its bottom row).
fn box_rows(screen: &str, x0: usize, title: &str) -> (usize, usize) {
    let lines: Vec<Vec<char>> = screen.lines().map(|l| l.chars().collect()).collect();
    let col = |l: &Vec<char>| l[x0..].iter().collect::<String>();
    let top = lines
        .iter()
        .position(|l| col(l).contains(title))
        .unwrap_or_else(|| panic!("no '{title}':\n{screen}"));
    let bottom = (top + 1..lines.len())
        .find(|&y| lines[y].get(x0) == Some(&'└'))
        .unwrap_or_else(|| panic!("'{title}' has no foot:\n{screen}"));
    (top, bottom)
}

/// Issue 27: what the README promises of the screen is there at 80×24 — C_m/C0, the
/// forecast with its band, the checkpoint spacing and T, the RMS column (the last T's too),
/// the jitter, the way out — and at 200×50 no pane of the side column is mostly empty: the
/// checkpoint table takes the rows its checkpoints need, the sparklines the rest.
#[test]
fn the_promised_figures_are_on_screen_at_80_by_24_and_no_pane_is_mostly_empty_at_200_by_50() {
    let app = App::new(true);
    let snap = state(&Setup {
        drying: Some(drying_glance(2.0 * 3600.0 + 12.0 * 60.0)),
        ..Setup::default()
    });
    let screen = render(80, 24, &app, &snap);
    assert_shows(
        &screen,
        &[
            "C_m/C0 0.98",
            "1.5 V in 2 h 12 min ± 10 min",
            "every 30m, T = 100s",
            "RMS V",
            "last T   1.23  4.56  0.200 0.071",
            "jitter p99 0.13 ms",
            " q stop · d detach · ? keys ",
            "logs/run.csv",
        ],
    );
    let screen = render(200, 50, &app, &snap);
    let side = 200 - ppybench::tui::layout::side_width(200) as usize;
    // One checkpoint so far: heading, its row, the last T.
    let (top, bottom) = box_rows(&screen, side, "e_a, e_m");
    let rows: Vec<&str> = screen.lines().collect();
    assert_eq!(bottom - top - 1, 3, "{screen}");
    assert_shows(
        &screen,
        &["RMS [V]", "last T   1.23    4.56    0.200   0.071"],
    );
    // The sparklines sit in the side column under it, one above the other.
    let e_row = rows
        .iter()
        .position(|l| l.contains("|e| (max"))
        .unwrap_or_else(|| panic!("no |e|:\n{screen}"));
    let v_row = rows.iter().position(|l| l.contains("|V| (max")).unwrap();
    assert!(e_row > bottom && v_row > e_row, "{screen}");
    let e_col = rows[e_row].chars().collect::<String>().find("|e|").unwrap();
    assert!(
        rows[e_row][..e_col].chars().count() >= side,
        "the sparklines are in the side column:\n{screen}"
    );
    // The plots take the rows the sparklines left: the voltage pane reaches the screen's foot.
    assert!(rows[49].starts_with('└'), "{}", rows[49]);
    // No box of the side column is more than half empty rows.
    for title in ["estimates", "e_a, e_m", "voltage safety"] {
        let (top, bottom) = box_rows(&screen, side, title);
        let empty = (top + 1..bottom)
            .filter(|&y| {
                let l: String = rows[y].chars().skip(side + 1).collect();
                l.trim_matches(|c| c == ' ' || c == '│').is_empty()
            })
            .count();
        assert!(
            2 * empty < bottom - top,
            "'{title}': {empty} of {} rows empty:\n{screen}",
            bottom - top - 1
        );
    }
}

/// Any terminal size draws without a panic: a terminal dragged down to a corner (a 12×4 one
/// panicked in the sparklines), then up again, in each state a screen has (live, attached,
/// saturating, PID without estimates, help open, ended with a fault, replay). Every size up
/// to 40×30, then a sample of larger ones.
#[test]
fn every_terminal_size_draws_without_a_panic() {
    let live = known_state(false);
    let saturating = known_state(true);
    let pid = state(&Setup {
        controller: "pid",
        ..Setup::default()
    });
    let mut fault = known_state(false);
    fault.shared.ended = Some(StopReason::PlantStopped("serial stall".into()));
    let mut help = App::new(true);
    help.help = true;
    let replay = App::with_mode(true, Mode::Replay(player(Some("re-estimated"))));
    let replay_snap = known_state(false).with_mode_line(replay.mode.line());
    let plain = App::new(false);
    let (attached, _link, _peer) = attached();
    let cases: [(&str, &App, &Snapshot); 7] = [
        ("live", &plain, &live),
        ("attached", &attached, &live),
        ("saturating", &plain, &saturating),
        ("pid", &plain, &pid),
        ("help", &help, &live),
        ("fault", &plain, &fault),
        ("replay", &replay, &replay_snap),
    ];
    let mut sizes: Vec<(u16, u16)> = (1..=40)
        .flat_map(|w| (1..=30).map(move |h| (w, h)))
        .collect();
    sizes.extend(
        (41..=260)
            .step_by(13)
            .flat_map(|w| (31..=80).step_by(7).map(move |h| (w, h))),
    );
    let mut panicked = Vec::new();
    for (name, app, snap) in cases {
        for &(w, h) in &sizes {
            let drawn = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                draw(w, h, app, snap);
            }));
            if drawn.is_err() {
                panicked.push(format!("{name} at {w}×{h}"));
            }
        }
    }
    assert!(panicked.is_empty(), "panicked: {}", panicked.join(", "));
}
