//! From command-line choices to a ready [`Runner`]: resolve the profile, build the plant and
//! the controller (identifying first for fixed model-following without a θ file), open the log.
//! Shared by `--batch`, the TUI, `identify` and `compare`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use crate::control::identify::{read_theta_file, Identified, Identifier};
use crate::control::{self, excitation::Excitation, BuiltController, Controller};
use crate::control::{ControllerKind, ControllerLocation};
use crate::experiment::log::{default_log_path, Backpressure, LogHeader, LogWriter, Record};
use crate::experiment::onboard::LoopConfig;
use crate::experiment::pacer::Pacer;
use crate::experiment::pacer::Speed;
use crate::experiment::profile::Override;
use crate::experiment::runner::{Live, Observer, RecordSink, Runner, StopFlag};
use crate::experiment::summary::Summary;
use crate::experiment::Profile;
use crate::outcome::as_bad_input;
use crate::plant::serial::emulator::EmulatorConfig;
use crate::plant::serial::model_plant::ModelPlant;
use crate::plant::serial::{LoopSetup, SerialPlant};
use crate::plant::sim::ahead::WorkAhead;
use crate::plant::sim::{PlantModel, SimPlant};
use crate::plant::PlantKind;
use crate::plant::{BuiltPlant, Plant};
use crate::signal::Signal;

/// Command-line choices that override a profile. Each becomes a `section.key=value` override,
/// so the resolved profile in the log header says exactly what ran; an error names each as
/// the user typed it (`--controller pid`, `--duration 10s`, `--set 'KEY=VALUE'`).
#[derive(Debug, Clone, Default)]
pub struct Overrides {
    pub controller: Option<ControllerKind>,
    pub duration_s: Option<f64>,
    pub seed: Option<u64>,
    pub speed: Option<String>,
    pub plant: Option<PlantKind>,
    pub port: Option<String>,
    pub baud: Option<u32>,
    pub theta_file: Option<PathBuf>,
    /// Other options, each as the override it makes and how it was typed (or implied: the
    /// speed `--batch` runs at), applied after the fields above and before `sets`.
    pub options: Vec<Override>,
    /// Free `--set section.key=value` overrides, applied last.
    pub sets: Vec<String>,
}

impl Overrides {
    /// Every override in the order applied, each with what the user typed for it.
    pub fn typed(&self) -> Vec<Override> {
        // A TOML string, escapes and all: Rust's `{:?}` wrote ESC as `\u{1b}`, which TOML
        // reads as those six characters, so a θ file with one in its name was not found.
        let quoted = |s: &str| toml::Value::String(s.to_string()).to_string();
        let mut all = Vec::new();
        let mut option = |set: String, typed: String| all.push(Override::option(set, typed));
        if let Some(c) = self.controller {
            option(
                format!("controller.kind={}", quoted(c.as_str())),
                format!("--controller {}", c.as_str()),
            );
        }
        if let Some(d) = self.duration_s {
            option(
                format!("experiment.duration_s={d:?}"),
                format!(
                    "--duration {}",
                    crate::units::format_duration(d, crate::units::DurationStyle::Typed)
                ),
            );
        }
        if let Some(s) = self.seed {
            option(format!("experiment.seed={s}"), format!("--seed {s}"));
        }
        if let Some(s) = &self.speed {
            option(
                format!("experiment.speed={}", quoted(s)),
                format!("--speed {s}"),
            );
        }
        if let Some(p) = self.plant {
            let name = match p {
                PlantKind::Sim => "sim",
                PlantKind::Serial => "serial",
            };
            option(
                format!("plant.kind={}", quoted(name)),
                format!("--plant {name}"),
            );
        }
        if let Some(p) = &self.port {
            option(format!("plant.port={}", quoted(p)), format!("--port {p}"));
        }
        if let Some(b) = self.baud {
            option(format!("plant.baud={b}"), format!("--baud {b}"));
        }
        if let Some(t) = &self.theta_file {
            let t = t.display().to_string();
            option(
                format!("controller.fixed_mf.theta_file={}", quoted(&t)),
                format!("--theta {t}"),
            );
        }
        all.extend(self.options.iter().cloned());
        all.extend(self.sets.iter().map(|s| Override::set(s)));
        all
    }

    /// An error where a `--set` sets a key that an option typed also sets (`--duration 5s
    /// --set experiment.duration_s=100`): the `--set`, applied last, won without a word, and a
    /// 5-s run ran 100 s (an audit). An option no one typed (the speed `--batch` implies) may be
    /// set otherwise.
    pub fn check_conflicts(&self) -> Result<()> {
        use crate::experiment::profile::set_key;
        let typed = self.typed();
        let (options, sets) = typed.split_at(typed.len() - self.sets.len());
        // One without `=` is the parser's to refuse ("expected SECTION.KEY=VALUE").
        for set in sets.iter().filter(|s| s.set.contains('=')) {
            let k = set_key(&set.set);
            let clash = options
                .iter()
                .find(|o| o.typed.is_some() && set_key(&o.set) == k);
            if let Some(option) = clash {
                return Err(crate::outcome::bad_input(format!(
                    "{} and {} both set {k}: give one of them",
                    option.typed.as_deref().unwrap_or_default(),
                    set.typed.as_deref().unwrap_or_default(),
                )));
            }
        }
        Ok(())
    }
}

/// Load a profile by name or path and apply the overrides (validated again). Every error is
/// about the user's input (exit 2): the profile, or an override, named as typed.
pub fn resolve_profile(name_or_path: &str, o: &Overrides) -> Result<Profile> {
    o.check_conflicts()?;
    load_profile(name_or_path)
        .and_then(|profile| profile.with_typed_overrides(&o.typed()))
        .map_err(as_bad_input)
}

/// A built-in profile's name, a TOML file, or a log (`*.csv`, `*.csv.zst`): the profile the log's run
/// resolved, from its header, so that `--profile LOG.csv` repeats it. A fixed model-following
/// run's θ file comes from the header too (`theta_file_contents`): the file it names is used
/// if it still holds the same text, else the text is written to a new file in the temporary
/// directory and the profile points there (said on stderr). Every error is about the user's
/// input (exit 2).
pub fn load_profile(name_or_path: &str) -> Result<Profile> {
    load_any_profile(name_or_path).map_err(as_bad_input)
}

fn load_any_profile(name_or_path: &str) -> Result<Profile> {
    if !crate::experiment::log::is_log_name(Path::new(name_or_path)) {
        return Profile::load(name_or_path);
    }
    let path = Path::new(name_or_path);
    let reader = crate::experiment::log::LogReader::open(path, false)?;
    let header = reader.header();
    let mut profile = crate::experiment::replay::log_profile(header)
        .with_context(|| format!("{name_or_path}: the profile in its header"))?;
    let theta = header
        .extra
        .iter()
        .find(|(k, _)| k == THETA_CONTENTS_KEY)
        .map(|(_, v)| serde_json::from_str::<String>(v))
        .transpose()
        .with_context(|| format!("{name_or_path}: header field '{THETA_CONTENTS_KEY}'"))?;
    let named = &profile.controller.fixed_mf.theta_file;
    if let (Some(text), false) = (theta, named.is_empty()) {
        let same = ppybench_core::config::read_text(named).is_ok_and(|now| now == text);
        if !same {
            let copy = std::env::temp_dir().join(format!(
                "ppybench-theta-{}-{}.toml",
                std::process::id(),
                chrono::Utc::now().format("%Y%m%dT%H%M%S%.6f")
            ));
            // A new file of its own (never one that is there already), written whole.
            crate::output::write_whole("the θ file's copy", &copy, false, text.as_bytes())?;
            crate::errln!(
                "{name_or_path}: θ file {named} is gone or changed; the header's copy is in {}",
                copy.display()
            );
            profile.controller.fixed_mf.theta_file = copy.display().to_string();
        }
    }
    Ok(profile)
}

/// The plant a profile names. A simulated trilayer is fresh for every call (same seed, same
/// actuator), so identification and the run that follows see the same starting actuator.
pub fn build_plant(profile: &Profile, work: WorkAhead) -> Result<BuiltPlant> {
    match profile.plant.kind {
        PlantKind::Sim => simulated_plant(profile, profile.experiment.seed, work),
        PlantKind::Serial => {
            if profile.plant.port.is_empty() {
                bail!(
                    "plant.kind = \"serial\" needs a port: give --port PATH (see `ppybench ports`)"
                );
            }
            open_serial(profile)
        }
    }
}

fn open_serial(profile: &Profile) -> Result<BuiltPlant> {
    let port = &profile.plant.port;
    if let Some(msg) = not_a_serial_port(port, false) {
        return Err(crate::outcome::bad_input(msg));
    }
    match SerialPlant::from_config(&profile.plant) {
        Ok(plant) => Ok(BuiltPlant::Other(Box::new(plant))),
        Err(e) => Err(match not_a_serial_port(port, true) {
            Some(msg) => crate::outcome::bad_input(msg),
            None => e,
        }),
    }
}

/// The serial DAQ of a profile with the loop on the device: the profile's controller (`host`,
/// as the host would run it: its θ for fixed model-following, its initial estimate), guard and
/// reference sent as the loop's parameters.
fn open_serial_loop(profile: &Profile, host: &dyn Controller) -> Result<BuiltPlant> {
    let port = &profile.plant.port;
    if port.is_empty() {
        bail!("plant.kind = \"serial\" needs a port: give --port PATH (see `ppybench ports`)");
    }
    if let Some(msg) = not_a_serial_port(port, false) {
        return Err(crate::outcome::bad_input(msg));
    }
    let estimate = host.estimate();
    let fixed_theta = match profile.controller.kind {
        ControllerKind::FixedMf => estimate.map(|e| e.theta),
        _ => None,
    };
    // What the device cannot take (a reference of more terms than it holds) is the
    // profile's fault: exit 2.
    let mut config = LoopConfig::from_profile(profile, fixed_theta).map_err(as_bad_input)?;
    config.link_loss_s = profile.controller.link_loss_s;
    let setup = LoopSetup {
        params: config.params(),
        theta0: estimate.map_or([f64::NAN; 4], |e| e.theta),
        trace0: estimate.map_or(f64::NAN, |e| e.trace_p),
        link_loss_s: profile.controller.link_loss_s,
    };
    match SerialPlant::from_config_loop(&profile.plant, setup) {
        Ok(plant) => Ok(BuiltPlant::Other(Box::new(plant))),
        Err(e) => Err(match not_a_serial_port(port, true) {
            Some(msg) => crate::outcome::bad_input(msg),
            None => e,
        }),
    }
}
/// Why `path` cannot be a serial port, in the user's terms (`regular.csv is not a serial port
/// (a regular file); see ppybench ports`), or None if it may be one. Without `probe` only
/// what the file system says is looked at (nothing is opened: opening a board's port may
/// reset it); with it, a character device is opened, without waiting, to ask whether it is a
/// terminal (for after an open failed: `/dev/null` is a character device too).
pub fn not_a_serial_port(path: &str, probe: bool) -> Option<String> {
    use std::io::IsTerminal;
    use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
    let see = "see `ppybench ports` for this machine's serial ports";
    let meta = match std::fs::metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Some(format!(
                "{path}: no such file or device (a board not plugged in, or an emulator not \
                 started?); {see}"
            ))
        }
        Err(e) => return Some(format!("{path}: {e}; {see}")),
    };
    let t = meta.file_type();
    let what = if t.is_char_device() {
        let tty = !probe
            || std::fs::OpenOptions::new()
                .read(true)
                .custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY)
                .open(path)
                .map_or(true, |f| f.is_terminal());
        if tty {
            return None;
        }
        "a character device that is not a terminal"
    } else if t.is_file() {
        "a regular file"
    } else if t.is_dir() {
        "a directory"
    } else if t.is_fifo() {
        "a FIFO"
    } else if t.is_socket() {
        "a socket"
    } else if t.is_block_device() {
        "a block device"
    } else {
        "not a device"
    };
    Some(format!("{path} is not a serial port ({what}); {see}"))
}

/// The simulated trilayer of a profile (its actuator, `sim.*`, `plant.sample_rate_hz`), named
/// after it; `ideal` switches every effect off.
pub fn sim_plant(profile: &Profile, seed: u64, ideal: bool) -> Result<SimPlant> {
    sim_plant_working(profile, seed, ideal, WorkAhead::default())
}

/// As [`sim_plant`], working ahead where `work` says.
fn sim_plant_working(
    profile: &Profile,
    seed: u64,
    ideal: bool,
    work: WorkAhead,
) -> Result<SimPlant> {
    SimPlant::new(
        &profile.name,
        &profile.actuator,
        &profile.sim,
        profile.plant.sample_rate_hz,
        seed,
        ideal,
        work,
    )
}

/// The emulated DAQ of a profile: ±`sim.input_limit_v`, faults seeded by `experiment.seed`.
pub fn emulator_config(profile: &Profile) -> EmulatorConfig {
    EmulatorConfig::new(profile.sim.input_limit_v, profile.experiment.seed)
}

/// Model (24) of a profile (`sim.second_order`, its actuator's own where unset) at
/// `sample_rate_hz`, clamped at `sim.input_limit_v`.
pub fn model_plant(profile: &Profile, sample_rate_hz: f64) -> Result<ModelPlant> {
    ModelPlant::new(
        profile.sim.second_order.resolve(&profile.actuator()),
        sample_rate_hz,
        profile.sim.input_limit_v,
    )
}

/// The simulated plant a profile names (`sim.model`): the trilayer, or model (24) alone.
pub fn simulated_plant(profile: &Profile, seed: u64, work: WorkAhead) -> Result<BuiltPlant> {
    Ok(match profile.sim.model {
        PlantModel::Trilayer => {
            BuiltPlant::Sim(Box::new(sim_plant_working(profile, seed, false, work)?))
        }
        PlantModel::SecondOrder => BuiltPlant::Other(Box::new(model_plant(
            profile,
            profile.plant.sample_rate_hz,
        )?)),
    })
}

/// Where θ for fixed model-following came from (for the log header and the summary).
#[derive(Debug, Clone)]
pub enum ThetaSource {
    File(PathBuf),
    Identified(Identified),
}

/// The controller a profile names. Fixed model-following reads its θ file or, without one,
/// identifies the plant first, as the paper did shortly before each run.
pub fn build_controller(
    profile: &Profile,
    h: f64,
    stop: &StopFlag,
) -> Result<(BuiltController, Option<ThetaSource>)> {
    let cfg = &profile.controller;
    let (theta, source) = match cfg.kind {
        ControllerKind::FixedMf if !cfg.fixed_mf.theta_file.is_empty() => {
            let path = PathBuf::from(&cfg.fixed_mf.theta_file);
            // The θ file is an input: one that does not read or is out of range is exit 2.
            let theta = read_theta_file(&path).map_err(as_bad_input)?;
            (Some(theta), Some(ThetaSource::File(path)))
        }
        ControllerKind::FixedMf => {
            let id = identify(profile, stop, None)?;
            (Some(id.theta), Some(ThetaSource::Identified(id)))
        }
        _ => (None, None),
    };
    // The controller sees y through the runner's output low-pass: the estimator filters V
    // the same way so it identifies the plant, not plant × filter.
    let controller = control::build_with_output_filter(
        cfg,
        profile.guard.v_limit,
        h,
        theta,
        Some(profile.experiment.output_filter_hz),
    )?;
    Ok((controller, source))
}

/// Feeds the applied voltage and filtered output of a run into an [`Identifier`], keeping
/// the first error (the runner's observers cannot fail).
struct Collect<'a> {
    identifier: &'a mut Identifier,
    error: Option<anyhow::Error>,
    v_prev: f64,
}

impl Observer for Collect<'_> {
    fn sample(&mut self, rec: &Record, _live: &dyn Fn() -> Live) {
        // The output at this sample answers the voltage held over the step before it.
        let v = std::mem::replace(&mut self.v_prev, rec.v_V);
        if self.error.is_none() && rec.y_mm.is_finite() {
            if let Err(e) = self.identifier.push(v, rec.y_mm) {
                self.error = Some(e);
            }
        }
    }
}

/// Identify θ of model (24): drive the profile's plant open loop with `controller.identify.input`
/// for `controller.identify.duration_s` (through the same runner and voltage guard), then fit.
pub fn identify(profile: &Profile, stop: &StopFlag, log: Option<&Path>) -> Result<Identified> {
    let id = &profile.controller.identify;
    let mut p = profile.clone();
    p.experiment.duration_s = id.duration_s;
    let input: Signal = id.input.parse().context("controller.identify.input")?;
    // Too short an excitation to fit is refused before the plant is opened and driven.
    let planned = Identifier::with_output_filter(
        &p.controller.estimator,
        1.0 / p.plant.sample_rate_hz,
        Some(p.experiment.output_filter_hz),
    );
    if id.duration_s < planned.min_duration_s() {
        return Err(crate::outcome::bad_input(format!(
            "controller.identify.duration_s (identify's --duration) is {} s: identification \
             needs at least {:.1} s of excitation (the H_f filters' settling and 1000 samples)",
            id.duration_s,
            planned.min_duration_s().ceil()
        )));
    }
    let plant = build_plant(&p, WorkAhead::default())?;
    let h = 1.0 / plant.as_dyn().sample_rate_hz();
    let controller = BuiltController::Excitation(Box::new(Excitation::new(&input, h)));
    let zero: Signal = "step:0".parse()?;
    let log = match log {
        Some(path) => Some(open_log(
            &p,
            path,
            plant.as_dyn(),
            controller.as_dyn(),
            None,
            Backpressure::Block,
        )?),
        None => None,
    };
    let mut runner = Runner::new(&p, plant, controller, &zero, log, p.experiment.seed);
    let mut identifier = Identifier::with_output_filter(
        &p.controller.estimator,
        h,
        Some(p.experiment.output_filter_hz),
    );
    let speed = if p.plant.kind == PlantKind::Sim {
        Speed::Max
    } else {
        Speed::Factor(1.0)
    };
    let mut collect = Collect {
        identifier: &mut identifier,
        error: None,
        v_prev: 0.0,
    };
    let summary = runner.run(&mut Pacer::new(speed, h), stop, &mut collect)?;
    if let Some(e) = collect.error {
        return Err(e.context("identification"));
    }
    if !summary.completed() {
        bail!("identification did not complete: {}", summary.stop_reason);
    }
    identifier.finish()
}

pub use crate::experiment::log::{CONTROLLER_KIND_KEY, LOCATION_KEY, THETA_SOURCE_KEY};

/// Header key holding the θ file's text, as one JSON string.
pub const THETA_CONTENTS_KEY: &str = "theta_file_contents";

/// A word for a POSIX shell: as is when it is plain, else in single quotes.
pub fn shell_quote(word: &str) -> String {
    let plain = !word.is_empty()
        && word
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "_-+=/.,:@%".contains(c));
    if plain {
        word.to_string()
    } else {
        format!("'{}'", word.replace('\'', "'\\''"))
    }
}

/// Where a log came from, for its header: the command line (shell-quoted), the build's git
/// commit, the host and its OS.
fn provenance() -> Vec<(String, String)> {
    let command: Vec<String> = std::env::args().map(|a| shell_quote(&a)).collect();
    let read = |p: &str| {
        std::fs::read_to_string(p)
            .ok()
            .map(|s| s.trim().to_string())
            .filter(|s| !s.is_empty())
    };
    let host = read("/proc/sys/kernel/hostname")
        .or_else(|| read("/etc/hostname"))
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "unknown".into());
    let kernel = read("/proc/sys/kernel/osrelease")
        .map(|r| format!(" {r}"))
        .unwrap_or_default();
    vec![
        ("command_line".into(), command.join(" ")),
        ("git_commit".into(), env!("PPYBENCH_GIT_COMMIT").into()),
        ("host".into(), host),
        (
            "os".into(),
            format!(
                "{}{kernel} {}",
                std::env::consts::OS,
                std::env::consts::ARCH
            ),
        ),
    ]
}

/// Open a log at `path` with the run's header (through the output layer: a regular file only,
/// never through a link, never waiting on a FIFO; whether an existing file may be replaced is
/// the command's check, made before anything ran).
pub fn open_log(
    profile: &Profile,
    path: &Path,
    plant: &dyn Plant,
    controller: &dyn Controller,
    theta: Option<&ThetaSource>,
    mode: Backpressure,
) -> Result<Box<dyn RecordSink>> {
    let header = log_header(profile, plant, controller, theta)?;
    Ok(Box::new(LogWriter::create_with_level(
        path,
        &header,
        mode,
        profile.logging.zstd_level,
    )?))
}

/// A log on standard output (`openloop --csv -`), with the run's header.
pub fn open_log_stdout(
    profile: &Profile,
    plant: &dyn Plant,
    controller: &dyn Controller,
    mode: Backpressure,
) -> Result<Box<dyn RecordSink>> {
    let header = log_header(profile, plant, controller, None)?;
    Ok(Box::new(LogWriter::to_stdout(&header, mode)?))
}

/// The header of a run's log.
fn log_header(
    profile: &Profile,
    plant: &dyn Plant,
    controller: &dyn Controller,
    theta: Option<&ThetaSource>,
) -> Result<LogHeader> {
    let mut extra = vec![(
        CONTROLLER_KIND_KEY.to_string(),
        controller.name().to_string(),
    )];
    if profile.controller.location == ControllerLocation::Device {
        // The plant's line names the device's capabilities.
        extra.push((LOCATION_KEY.into(), "device".into()));
    }
    extra.extend(provenance());
    // A serial DAQ's calibration record (extension CAL): one `calibration` line.
    extra.extend(plant.header_lines());
    match theta {
        Some(ThetaSource::File(f)) => {
            extra.push((THETA_SOURCE_KEY.into(), format!("file {}", f.display())));
            let text = ppybench_core::config::read_text(f)
                .with_context(|| format!("cannot read θ file {}", f.display()))?;
            extra.push((THETA_CONTENTS_KEY.into(), serde_json::to_string(&text)?));
        }
        Some(ThetaSource::Identified(id)) => extra.push((
            THETA_SOURCE_KEY.into(),
            format!(
                "identified before the run: theta = {:?}, fit {:.2} %, static gain {:.4} mm/V",
                id.theta, id.fit_percent, id.static_gain_mm_per_v
            ),
        )),
        None => {}
    }
    Ok(LogHeader {
        version: env!("CARGO_PKG_VERSION").to_string(),
        profile_name: profile.name.clone(),
        profile_toml: profile.resolved_toml(),
        plant: plant.describe(),
        controller: controller.describe(),
        seed: profile.experiment.seed,
        sample_rate_hz: plant.sample_rate_hz(),
        started_utc: chrono::Utc::now(),
        extra,
    })
}

/// Where a run logs: `Some(file)`, the profile's default directory, or nowhere.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LogChoice {
    Default,
    File(PathBuf),
    Off,
}

/// A runner for the resolved profile: plant, controller (identified first if needed), log.
/// The controller comes first: identifying for fixed model-following opens (and closes) the
/// plant itself, and a serial port can be open only once at a time.
pub fn prepare(
    profile: &Profile,
    log: &LogChoice,
    mode: Backpressure,
    stop: &StopFlag,
) -> Result<Runner> {
    prepare_working(profile, log, mode, stop, WorkAhead::default())
}

/// As [`prepare`], the simulated plant working ahead where `work` says (a sweep with a point
/// on every core: on the sampling thread).
pub fn prepare_working(
    profile: &Profile,
    log: &LogChoice,
    mode: Backpressure,
    stop: &StopFlag,
    work: WorkAhead,
) -> Result<Runner> {
    check_location(profile)?;
    let h = 1.0 / profile.plant.sample_rate_hz;
    let (controller, theta_source) = build_controller(profile, h, stop)?;
    let (plant, controller) = match profile.controller.location {
        ControllerLocation::Host => (build_plant(profile, work)?, controller),
        ControllerLocation::Device => (
            open_serial_loop(profile, controller.as_dyn())?,
            controller.on_device(profile.controller.kind),
        ),
    };
    let reference: Signal = profile.experiment.reference.parse()?;
    let path = match log {
        LogChoice::Off => None,
        LogChoice::File(p) => Some(p.clone()),
        LogChoice::Default if !profile.logging.enabled => None,
        LogChoice::Default => Some(
            default_log_path(
                Path::new(&profile.logging.dir),
                &profile.name,
                controller.as_dyn().name(),
                chrono::Utc::now(),
            )
            .with_extension(profile.logging.extension(paced(profile))),
        ),
    };
    if let (LogChoice::Default, Some(p)) = (log, &path) {
        // A name of the program's own choosing never replaces a file (two runs started in
        // the same millisecond).
        if std::fs::symlink_metadata(p).is_ok() {
            bail!(
                "the log's default name {} is taken (a run started in the same millisecond?): \
                 nothing was replaced; run again, or name the log with --log",
                p.display()
            );
        }
    }
    if let Some(p) = &path {
        check_log_room(profile, p)?;
    }
    let log = match path {
        Some(p) => Some(open_log(
            profile,
            &p,
            plant.as_dyn(),
            controller.as_dyn(),
            theta_source.as_ref(),
            mode,
        )?),
        None => None,
    };
    Ok(Runner::new(
        profile,
        plant,
        controller,
        &reference,
        log,
        profile.experiment.seed,
    ))
}

/// A loop on the device needs a device: refused (exit 2) on the simulated plant, before
/// anything is identified or opened.
pub fn check_location(profile: &Profile) -> Result<()> {
    if profile.controller.location == ControllerLocation::Device
        && profile.plant.kind != PlantKind::Serial
    {
        return Err(crate::outcome::bad_input(
            "controller.location = device needs --plant serial: the simulated plant has no \
             device to run the loop",
        ));
    }
    Ok(())
}

/// Bytes a logged sample takes, measured on a 1-h batch-one log: 343 985 143 bytes plain and
/// 84 408 626 as `.csv.zst` (zstd level 1) for 3.6 million rows.
const LOG_BYTES_PER_ROW: f64 = 95.6;
const ZSTD_BYTES_PER_ROW: f64 = 23.4;

/// Refuse a log that cannot fit on its filesystem, and warn of one that would take more than
/// half of what is free, before anything is written: a four-hour run that ends on a full disk
/// has lost its last hours. The size is the run's samples at the measured bytes a row (a
/// header and footer aside); an unknown free space (no `statvfs`) is no reason to refuse.
fn check_log_room(profile: &Profile, path: &Path) -> Result<()> {
    let rows = profile.experiment.duration_s * profile.plant.sample_rate_hz;
    let compressed = crate::experiment::log::is_zstd_name(path);
    let per_row = if compressed {
        ZSTD_BYTES_PER_ROW
    } else {
        LOG_BYTES_PER_ROW
    };
    let need = rows * per_row;
    let Some(free) = crate::output::free_bytes(path) else {
        return Ok(());
    };
    // A size in the unit that shows it: a short run's log is kilobytes, not "0.00 GB".
    let size = |b: f64| match b {
        b if b < 1e3 => format!("{b:.0} bytes"),
        b if b < 1e6 => format!("{:.1} kB", b / 1e3),
        b if b < 1e9 => format!("{:.1} MB", b / 1e6),
        b => format!("{:.2} GB", b / 1e9),
    };
    let what = format!(
        "the log {} of this run takes about {} ({} at {} Hz, ≈ {per_row} bytes a sample{}), \
         and its filesystem has {} free",
        path.display(),
        size(need),
        crate::units::format_duration(
            profile.experiment.duration_s,
            crate::units::DurationStyle::Typed
        ),
        profile.plant.sample_rate_hz,
        if compressed { " compressed" } else { "" },
        size(free as f64)
    );
    let smaller = if compressed {
        String::new()
    } else {
        format!(
            "a .csv.zst log (--log NAME.csv.zst, about {}), ",
            size(rows * ZSTD_BYTES_PER_ROW)
        )
    };
    if need > free as f64 {
        return Err(crate::outcome::bad_input(format!(
            "{what}: it cannot fit. Use {smaller}--no-log, a shorter --duration, or a --log on \
             another filesystem"
        )));
    }
    if need > 0.5 * free as f64 {
        crate::errln!(
            "ppybench: warning: {what}: more than half of it ({smaller}--no-log or a shorter \
             --duration take less)"
        );
    }
    Ok(())
}

/// Whether a run of `profile` is paced (real time, a finite speed, the device's clock): its
/// log writer has time to spare, so `logging.compression = "auto"` compresses.
fn paced(profile: &Profile) -> bool {
    profile.plant.kind == PlantKind::Serial || !matches!(profile.speed(), Ok(Speed::Max))
}

/// Run a prepared profile to the end at the profile's speed (simulated plants) or the
/// device's pace (serial), with an observer.
pub fn run(
    profile: &Profile,
    mut runner: Runner,
    stop: &StopFlag,
    observer: &mut dyn Observer,
) -> Result<Summary> {
    let speed = match profile.plant.kind {
        PlantKind::Sim => profile.speed()?,
        // The device owns the clock.
        PlantKind::Serial => Speed::Max,
    };
    let mut pacer = Pacer::new(speed, runner.info().h);
    let mut summary = runner.run(&mut pacer, stop, observer)?;
    summary.profile_hash = Some(profile_hash(profile));
    Ok(summary)
}

/// A fingerprint of a resolved profile: FNV-1a (64 bit) of its TOML as a log header holds it
/// (`Profile::resolved_toml`), as 16 hex digits. Equal settings give equal fingerprints in
/// every process and version that writes the TOML the same way; a sweep checks a point's
/// summary against its point by it. It catches files swapped or taken from another grid, not
/// forgeries (FNV is no cryptographic hash, which nothing here needs).
pub fn profile_hash(profile: &Profile) -> String {
    format!("{:016x}", fnv1a_64(profile.resolved_toml().as_bytes()))
}

/// FNV-1a, 64 bit (offset basis and prime of the FNV specification).
fn fnv1a_64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scratch::Scratch;

    #[test]
    fn profile_hash_is_fnv1a_of_the_resolved_profile() {
        // The specification's test vectors.
        assert_eq!(fnv1a_64(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a_64(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a_64(b"foobar"), 0x8594_4171_f739_67e8);
        let base = Profile::load("non-pe").unwrap();
        let same = base.with_overrides(&["experiment.seed=1".into()]).unwrap();
        let other = base.with_overrides(&["actuator.r_ohm=37".into()]).unwrap();
        assert_eq!(profile_hash(&base).len(), 16);
        assert_eq!(profile_hash(&base), profile_hash(&same));
        assert_ne!(profile_hash(&base), profile_hash(&other));
    }

    /// A run without its metric windows counts everything else as the full run does; with a
    /// log the windows stay, for the footer.
    #[test]
    fn a_run_without_metrics_counts_the_rest_alike() {
        let profile = Profile::load("batch-one")
            .unwrap()
            .with_overrides(&[
                "experiment.duration_s=90".into(),
                "experiment.speed=\"max\"".into(),
                "experiment.metric_window_s=20".into(),
                "experiment.checkpoint_every_s=30".into(),
                // Over the warning level now and then: the guard's figures are compared too.
                "guard.v_warn=0.2".into(),
            ])
            .unwrap();
        let stop = StopFlag::default();
        let summary = |lean: bool, log: &LogChoice| {
            let runner = prepare(&profile, log, Backpressure::Block, &stop).unwrap();
            let runner = if lean {
                runner.without_metrics()
            } else {
                runner
            };
            run(
                &profile,
                runner,
                &stop,
                &mut crate::experiment::runner::NoObserver,
            )
            .unwrap()
        };
        let full = summary(false, &LogChoice::Off);
        let lean = summary(true, &LogChoice::Off);
        assert!(full.checkpoints.len() >= 2, "{:?}", full.checkpoints);
        assert!(lean.checkpoints.is_empty(), "{:?}", lean.checkpoints);
        assert!(full.above_warn_s > 0.0, "{}", full.above_warn_s);
        let same = |s: &Summary| {
            serde_json::json!([
                s.samples,
                s.saturated_samples,
                s.dropped_samples,
                s.p_bound_samples,
                s.above_warn_s,
                s.longest_above_warn_s,
                s.v_max,
                s.stop_reason.to_string(),
                s.observer.as_ref().map(|o| o.at_end.clone()),
            ])
        };
        assert_eq!(same(&full), same(&lean));

        let dir = Scratch::new("lean");
        let logged = summary(true, &LogChoice::File(dir.join("run.csv")));
        assert_eq!(logged.checkpoints, full.checkpoints);
    }
}
