//! Every profile key in one table — unit, range and what it is — and the texts made from it:
//! the resolved profile as TOML (log headers), the same annotated (`ppybench profile show`)
//! and the key table of `docs/profiles.md`. Defaults are not written here: they come from the
//! sections' `Default`s ([`key_defaults`]), so the table cannot disagree with them; the
//! ranges are each section's `validate()`, and `tests/integration/profiles.rs` holds every row's range to
//! it (accepted at its bounds, refused just outside) and `docs/profiles.md` to this table.

use crate::experiment::Profile;

/// One profile key: its dotted path, unit, allowed range (markdown: the numeric part in
/// backticks, as the errors write it) and a line saying what it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KeyInfo {
    pub key: &'static str,
    /// `—` for a key without a unit.
    pub unit: &'static str,
    pub range: &'static str,
    pub doc: &'static str,
    /// For a key that is unset by default: what then takes its place (empty otherwise).
    pub unset: &'static str,
}

const fn k(
    key: &'static str,
    unit: &'static str,
    range: &'static str,
    doc: &'static str,
) -> KeyInfo {
    KeyInfo {
        key,
        unit,
        range,
        doc,
        unset: "",
    }
}

/// Every key of a profile, in the order `profile show` and `docs/profiles.md` list them.
#[rustfmt::skip]
pub const PROFILE_KEYS: &[KeyInfo] = &[
    k("name", "—", "any text (used in log file names)", "Short name of the profile."),
    k("description", "—", "any text", "One line on what the profile is for."),
    k("actuator.d_m2_per_s", "m²/s", "`1e-14 … 1e-8`", "Diffusion coefficient D (Table I: 2e-10; Fig. 5 spans 1e-14 … 1e-9)."),
    k("actuator.h_m", "m", "`1e-6 … 0.001`", "PPy layer thickness h (Table I: 3e-5)."),
    k("actuator.r_ohm", "Ω", "`0.1 … 10000`", "Electrolyte and contact resistance R (Table I: 15)."),
    k("actuator.delta_m", "m", "`1e-9 … 1e-6`", "Double-layer thickness δ (Table I: 2.5e-8)."),
    k("actuator.c_f", "F", "`1e-8 … 0.1`", "Double-layer capacitance C (Table I: 5.33e-5)."),
    KeyInfo {
        key: "actuator.cm_m_per_c",
        unit: "m/C",
        range: "`1e-5 … 10`; unset, the C_m of the geometry must lie in this range",
        doc: "Displacement per transferred charge C_m of eq. (15), given directly.",
        unset: "from the geometry",
    },
    k("actuator.geometry.alpha_m3_per_c", "m³/C", "`1e-12 … 1e-8`", "Strain-to-charge ratio α (Madden: 1e-10 … 5e-10 for PF6-doped PPy)."),
    k("actuator.geometry.e_ppy_pa", "Pa", "`1e7 … 1e11`", "Young's modulus of PPy."),
    k("actuator.geometry.e_pvdf_pa", "Pa", "`1e7 … 1e11`", "Young's modulus of the PVDF layer."),
    k("actuator.geometry.h_pvdf_m", "m", "`1e-6 … 0.001`", "Half the PVDF thickness."),
    k("actuator.geometry.width_m", "m", "`1e-4 … 0.05`", "Width W of the PPy layer."),
    k("actuator.geometry.length_m", "m", "`0.001 … 0.2`", "Length L of the PPy layer."),
    k("actuator.geometry.laser_distance_m", "m", "`0.001 … 0.1`", "Distance l from the clamp to the laser spot."),
    k("plant.kind", "—", "`\"sim\"` or `\"serial\"`", "The built-in simulated trilayer, or a serial DAQ on `plant.port`."),
    k("plant.sample_rate_hz", "Hz", "`10 … 10000`", "Samples per second."),
    k("plant.port", "—", "a serial device path (`plant.kind = \"serial\"` needs one)", "Serial DAQ port."),
    k("plant.baud", "baud", "`300 … 4e6`, a whole number", "Serial DAQ baud rate."),
    k("plant.stall_timeout_s", "s", "`0.001 … 60`", "Serial DAQ: no sample for this long stops the run as a stall (at least two sample periods)."),
    k("plant.max_missing_run", "samples", "a whole number `0 … 1e6`", "Serial DAQ: the most samples in a row without a reading the controller runs on; one more stops the run (blind)."),
    k("plant.max_missing_fraction", "—", "`0 … 1`", "Serial DAQ: the largest share of the planned samples that may be missing or corrupt; beyond it the run stops (1 never stops)."),
    k("plant.realtime", "—", "`true` or `false`", "Serial DAQ: ask for SCHED_FIFO and locked memory (`--realtime`); refusals go to stderr."),
    k("sim.model", "—", "`\"trilayer\"` or `\"second-order\"`", "The simulated plant: the trilayer of eqs. (15)–(18) with the effects below, or the linear model (24) of `sim.second_order` alone (no noise, drying, hysteresis or damage), as a board's loop-back plant runs."),
    KeyInfo {
        key: "sim.second_order.a1",
        unit: "1/s",
        range: "`1e-6 … 10000`",
        doc: "a1 of model (24), y/V = (b1 s + b2)/(s² + a1 s + a2) mm/V, for `sim.model = \"second-order\"`.",
        unset: "the actuator's model (24)",
    },
    KeyInfo {
        key: "sim.second_order.a2",
        unit: "1/s²",
        range: "`1e-9 … 1e6`",
        doc: "a2 of model (24) (a1, a2 > 0: a stable model).",
        unset: "the actuator's model (24)",
    },
    KeyInfo {
        key: "sim.second_order.b1",
        unit: "mm/(V s)",
        range: "`0 … 10000`",
        doc: "b1 of model (24) (b1 ≥ 0, b2 > 0: a positive DC gain, as a trilayer has).",
        unset: "the actuator's model (24)",
    },
    KeyInfo {
        key: "sim.second_order.b2",
        unit: "mm/(V s²)",
        range: "`1e-9 … 1e6`",
        doc: "b2 of model (24).",
        unset: "the actuator's model (24)",
    },
    k("sim.input_limit_v", "V", "`0.01 … 10`", "The simulated plant's own input range: it clamps any command to ± this."),
    k("sim.rediscretise_every_s", "s", "`0.01 … 3600`", "Simulated time between re-discretisations of the drying network."),
    k("sim.network_tolerance", "—", "`1e-5 … 0.4`", "Allowed relative deviation of the RC network from eq. (16), 1 mHz–100 Hz."),
    k("sim.drying.law", "—", "`\"none\"`, `\"exponential\"` or `\"linear\"`", "How the actuator dries out over `over_s`."),
    k("sim.drying.d_ratio", "—", "`0.01 … 100`", "D(over_s) / D(0)."),
    k("sim.drying.r_ratio", "—", "`0.01 … 100`", "R(over_s) / R(0) (1 = no drift)."),
    k("sim.drying.cm_ratio", "—", "`0.01 … 100`", "C_m(over_s) / C_m(0) (1 = no drift)."),
    k("sim.drying.over_s", "s", "`1 … 1e7`", "The time over which the drying ratios are reached."),
    k("sim.sensor.resolution_mm", "mm", "`0 … 1`", "Quantisation step of the displacement reading (0 = off)."),
    k("sim.sensor.noise_sd_mm", "mm", "`0 … 1`", "Standard deviation of the Gaussian sensor noise (0 = off)."),
    k("sim.hysteresis.enabled", "—", "`true` or `false`", "A play operator in the output path."),
    k("sim.hysteresis.weight", "—", "`0 … 1`", "Share of the output that passes through the play operator."),
    k("sim.hysteresis.play_mm", "mm", "`0 … 10`", "Half-width of the play operator, in linear displacement."),
    k("sim.damage.enabled", "—", "`true` or `false`", "Sustained voltage above `threshold_v` damages the actuator."),
    k("sim.damage.threshold_v", "V", "`0.01 … 10`", "Voltage above which damage accrues."),
    k("sim.damage.grace_s", "s", "`0 … 1e6`", "Time above the threshold before damage starts."),
    k("sim.damage.time_constant_s", "s", "`0.1 … 1e8`", "Time constant of the damage once it starts."),
    k("controller.kind", "—", crate::control::KIND_RANGE, "The controller (`--controller`)."),
    k("controller.location", "—", "`\"host\"` or `\"device\"` (`\"device\"` needs `plant.kind = \"serial\"`)", "Where the loop runs: ppybench answers every sample, or the DAQ's firmware runs it and streams its telemetry (docs/protocol.md §14)."),
    k("controller.link_loss_s", "s", "`1 … 3600`", "Device loop: without a frame from the host for this long the device drives 0 V and ends the loop."),
    k("controller.reference_model.b1m", "1/s", "`0 … 1000`", "b1m of the reference model G_m = (b1m s + b2m)/(s² + a1m s + a2m)."),
    k("controller.reference_model.b2m", "1/s²", "`1e-4 … 1e6`", "b2m of the reference model."),
    k("controller.reference_model.a1m", "1/s", "`0.01 … 1000`", "a1m of the reference model."),
    k("controller.reference_model.a2m", "1/s²", "`1e-4 … 1e6`", "a2m of the reference model."),
    k("controller.estimator.beta", "1/s", "`1e-6 … 10`", "Forgetting rate β of the RLS estimator."),
    k("controller.estimator.lambda1", "1/s", "`0.01 … 1000`", "λ1 of the regressor filter H_f = 1/(s² + λ1 s + λ2)."),
    k("controller.estimator.lambda2", "1/s²", "`1e-4 … 1e6`", "λ2 of the regressor filter H_f."),
    k("controller.estimator.theta_min", "θ units", "`1e-12 … 100`, below `theta_max`", "Projection bound m of (31)."),
    k("controller.estimator.theta_max", "θ units", "`1 … 1e12`", "Projection bound M of (31)."),
    k("controller.estimator.theta0", "θ units", "four numbers, each within `theta_min … theta_max`", "Initial estimate θ̂ = (â1, â2, b̂1, b̂2)."),
    k("controller.estimator.p0", "P units", "`1e-6 … 1e9`, at most `p_max` (`bound = \"stabilized\"`) or `trace_max`/4 (`\"trace\"`)", "Initial covariance P = p0·I."),
    k("controller.estimator.bound", "—", "`\"stabilized\"` or `\"trace\"`", "How P is kept bounded when the reference does not excite every direction."),
    k("controller.estimator.p_max", "P units", "`1e-6 … 1e10`", "`bound = \"stabilized\"`: the largest eigenvalue P may reach."),
    k("controller.estimator.trace_max", "P units", "`1e-6 … 1e11`", "`bound = \"trace\"`: cap on trace(P); P is scaled down whole above it."),
    k("controller.pid.kp", "V/mm", "`0 … 1000`", "Proportional gain."),
    k("controller.pid.ki", "V/(mm s)", "`0 … 10000`", "Integral gain."),
    k("controller.pid.kd", "V s/mm", "`0 … 100`", "Derivative gain."),
    k("controller.pid.derivative_filter_hz", "Hz", "`0.1 … 10000`", "Corner of the first-order filter on the derivative."),
    k("controller.fixed_mf.theta_file", "—", "a θ file (`ppybench identify`); empty: identify first", "θ of model (24) for the fixed model-following controller (`--theta`)."),
    k("controller.identify.duration_s", "s", "`1 … 86400`", "Length of the identification's excitation; at least the H_f filters' settling (10 / the slowest pole of H_f: 5 s with the default λ1, λ2) and 1000 samples, or it is refused before the plant is driven."),
    k("controller.identify.input", "V", "a signal SPEC: peak (sum of amplitudes) at most 10 V, frequencies at most 1000 Hz", "The identification's exciting voltage."),
    k("experiment.duration_s", "s", "`0.001 … 1e7`, at least one sample", "Run length (`--duration`)."),
    k("experiment.reference", "mm", "a signal SPEC: peak at most 100 mm, frequencies at most 1000 Hz and below half `plant.sample_rate_hz`", "Reference r(t), `sine:AMP@FREQ_HZ+…`."),
    k("experiment.seed", "—", "a whole number `0 … 9.223372036854776e18`", "Seed of the simulated plant's noise (`--seed`)."),
    k("experiment.metric_window_s", "s", "`0.001 … 1e6`, at least one sample and at most 2²⁴ (16777.216 s at 1 kHz; a window longer than the run holds the run's)", "Window T of the metrics e_a, e_m (34)–(35)."),
    k("experiment.checkpoint_every_s", "s", "`0.001 … 1e7`, at least one sample, at most 1e6 checkpoints and 1000 windows in flight", "Spacing of the metric checkpoints."),
    k("experiment.output_filter_hz", "Hz", "`0.1 … 1000`, below half `plant.sample_rate_hz`", "Corner of the low-pass on the measured output."),
    k("experiment.speed", "—", "a factor `0.001 … 1e6` (1 = real time) or `\"max\"`", "Pacing (`--speed`)."),
    k("guard.v_limit", "V", "`0.01 … 10`", "Commands are clipped to ± this (a trilayer is damaged above about 1.5 V)."),
    k("guard.v_warn", "V", "`0.01 … 10`, at most `v_limit`", "Level above which sustained voltage damages an actuator."),
    k("guard.above_warn_budget_s", "s", "`0 … 1e7` (0 = no budget)", "Stop the run safely once the time above `v_warn` exceeds this."),
    k("guard.forecast_stop_s", "s", "`0 … 1e7` (0 = never)", "Stop the run safely when the drying observer forecasts `v_warn` nearer than this."),
    k("observer.enabled", "—", "`true` or `false`", "Run the drying observer (it reads the adaptive controller's θ̂; `docs/observer.md`)."),
    k("observer.method", "—", "`\"band\"` or `\"coefficients\"`", "Inversion: eq. (16) fitted at the reference's frequencies, or (18) → (24) coefficient by coefficient."),
    k("observer.fit_r", "—", "`\"auto\"`, `true` or `false`", "Fit R too: `\"auto\"` where the reference has two sines or more (R changes as a trilayer dries), `true` always (needs two sines), `false` never."),
    k("observer.update_every_s", "s", "`0.01 … 3600`", "Plant time between two inversions."),
    k("observer.settle_s", "s", "`0 … 1e6`", "θ̂ is ignored before this plant time, while the estimator leaves θ0."),
    k("observer.smoothing_s", "s", "`0 … 1e5` (0 = none)", "Time constant of the smoothing of ln D̂ and ln Ĉ_m."),
    k("observer.max_residual", "—", "`1e-6 … 1`", "An inversion whose relative residual exceeds this is ignored."),
    k("observer.trend_window_s", "s", "`60 … 1e6`", "The trend (exponential or linear) is fitted over this much of the latest plant time."),
    k("observer.band_sigmas", "—", "`0.5 … 10`", "Width of the forecast's band, in standard deviations of the trend."),
    k("observer.systematic", "—", "`0 … 0.5`", "Systematic relative error of D̂ and Ĉ_m, added to the band."),
    k("observer.forecast_max_s", "s", "`60 … 1e7`", "The forecast looks this far ahead."),
    k("observer.warn_horizon_s", "s", "`0 … 1e7`", "A forecast nearer than this is shown as a warning (red)."),
    k("logging.enabled", "—", "`true` or `false`", "Log every run unless `--no-log` (a `--log FILE` is always written)."),
    k("logging.dir", "—", "a directory", "Directory of the default log files, relative to the working directory."),
    k("logging.compression", "—", "`\"auto\"`, `\"none\"` or `\"zstd\"`", "Default logs as plain `.csv` (`\"none\"`) or zstd-compressed `.csv.zst` (`\"zstd\"`); `\"auto\"` compresses a paced run's log (real time, a finite speed, a serial plant) and `compare`'s, and leaves `--speed max` runs plain; a `--log FILE` is compressed when its name ends in `.zst`."),
    k("logging.zstd_level", "—", "`1 … 19`, a whole number", "zstd level of `.csv.zst` logs (higher: smaller and slower; level 1: 23.7 % of the text)."),
];

/// The row of `key`, if it is a profile key.
pub fn key_info(key: &str) -> Option<&'static KeyInfo> {
    PROFILE_KEYS.iter().find(|k| k.key == key)
}

/// Every key a profile has, at its default: the defaults of the table, the types `--set`
/// values must have, the names an unknown key is told about. Keys a profile leaves out when
/// they hold their default (`plant.max_missing_run`, `plant.max_missing_fraction`, `plant.realtime`,
/// `controller.location`, `controller.link_loss_s`, `sim.model`) and the unset
/// `actuator.cm_m_per_c` and `sim.second_order.*` (here: the geometry's C_m, the actuator's
/// model (24)) are in it too.
pub fn key_defaults() -> toml::Table {
    let default = Profile::default();
    let mut all = default.clone();
    all.actuator.cm_m_per_c = Some(all.actuator.to_actuator().cm);
    // Off their defaults only so that they serialise; their default values go back below.
    all.plant.realtime = !default.plant.realtime;
    all.plant.max_missing_run = default.plant.max_missing_run + 1;
    all.plant.max_missing_fraction = default.plant.max_missing_fraction / 2.0;
    all.controller.location = crate::control::ControllerLocation::Device;
    all.controller.link_loss_s = default.controller.link_loss_s + 1.0;
    all.sim.model = crate::plant::sim::PlantModel::SecondOrder;
    let own = all.sim.second_order.resolve(&all.actuator.to_actuator());
    all.sim.second_order = crate::plant::sim::SecondOrderConfig {
        a1: Some(own.a1),
        a2: Some(own.a2),
        b1: Some(own.b1),
        b2: Some(own.b2),
    };
    let mut table: toml::Table = toml::Table::try_from(&all).unwrap_or_default();
    if let Some(toml::Value::Table(plant)) = table.get_mut("plant") {
        plant.insert(
            "realtime".into(),
            toml::Value::Boolean(default.plant.realtime),
        );
        plant.insert(
            "max_missing_run".into(),
            toml::Value::Integer(default.plant.max_missing_run as i64),
        );
        plant.insert(
            "max_missing_fraction".into(),
            toml::Value::Float(default.plant.max_missing_fraction),
        );
    }
    if let Some(toml::Value::Table(sim)) = table.get_mut("sim") {
        sim.insert(
            "model".into(),
            toml::Value::String(default.sim.model.as_str().into()),
        );
    }
    if let Some(toml::Value::Table(controller)) = table.get_mut("controller") {
        controller.insert(
            "location".into(),
            toml::Value::String(default.controller.location.as_str().into()),
        );
        controller.insert(
            "link_loss_s".into(),
            toml::Value::Float(default.controller.link_loss_s),
        );
    }
    table
}

/// The value at dotted `key` in `table`.
pub fn lookup<'a>(table: &'a toml::Table, key: &str) -> Option<&'a toml::Value> {
    let mut parts = key.split('.');
    let mut value = table.get(parts.next()?)?;
    for part in parts {
        value = value.as_table()?.get(part)?;
    }
    Some(value)
}

/// A float as TOML in plain scientific form: `2e-10`, `5.33e-5`, `0.05`, `1000.0`, `5e5`
/// (shortest digits that read back to the same f64, never `0.0000000002`).
pub fn toml_float(x: f64) -> String {
    if x.is_nan() {
        "nan".into()
    } else if x.is_infinite() {
        if x > 0.0 { "inf" } else { "-inf" }.into()
    } else if x == 0.0 || (1e-3..1e5).contains(&x.abs()) {
        let s = format!("{x}");
        if s.contains(['.', 'e']) {
            s
        } else {
            format!("{s}.0")
        }
    } else {
        format!("{x:e}")
    }
}

/// A TOML value as it is written in a file, floats by [`toml_float`].
pub fn toml_value(v: &toml::Value) -> String {
    match v {
        toml::Value::Float(x) => toml_float(*x),
        toml::Value::Array(items) => {
            let items: Vec<String> = items.iter().map(toml_value).collect();
            format!("[{}]", items.join(", "))
        }
        toml::Value::Table(t) => {
            let items: Vec<String> = t
                .iter()
                .map(|(k, v)| format!("{} = {}", bare_or_quoted(k), toml_value(v)))
                .collect();
            format!("{{ {} }}", items.join(", "))
        }
        other => other.to_string(),
    }
}

/// A key as TOML writes it: bare where it may be, quoted otherwise.
fn bare_or_quoted(key: &str) -> String {
    let bare = !key.is_empty()
        && key
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if bare {
        key.to_string()
    } else {
        toml::Value::String(key.to_string()).to_string()
    }
}

/// A value as the table's default column shows it: `2e-10`, `15`, `"sim"`, `[4, 2, 1, 3]`.
fn shown(v: &toml::Value) -> String {
    match v {
        toml::Value::Float(x) => crate::config::short(*x),
        toml::Value::Array(items) => {
            let items: Vec<String> = items.iter().map(shown).collect();
            format!("[{}]", items.join(", "))
        }
        other => toml_value(other),
    }
}

/// The default of a row as text (`2e-10`, `"sim"`, or `unset (from the geometry: 7.45e-2)`).
pub fn default_text(info: &KeyInfo, defaults: &toml::Table) -> String {
    let value = lookup(defaults, info.key);
    if info.unset.is_empty() {
        value.map(shown).unwrap_or_default()
    } else {
        // What takes its place is worked out, not typed: four digits tell it.
        let value = value.and_then(toml::Value::as_float).unwrap_or(f64::NAN);
        format!("unset ({}: {value:.3e})", info.unset)
    }
}

/// Where `key` comes in the table's order (keys the table lacks go last).
fn rank(prefix: &str) -> usize {
    // No string is built here: it ran for every key of the table at every comparison of the
    // sort, and a profile's TOML (each log header, each summary's fingerprint) cost ~20 M
    // instructions a run, more than a minute of samples.
    let within = |key: &str| {
        key.strip_prefix(prefix)
            .is_some_and(|rest| rest.is_empty() || rest.starts_with('.'))
    };
    PROFILE_KEYS
        .iter()
        .position(|k| within(k.key))
        .unwrap_or(PROFILE_KEYS.len())
}

/// Write `table` (at dotted `path`) as TOML: its values, then its subtables under `[path]`
/// headers, each in the table's order; `note` gives the comment lines above a key.
fn write_table(
    out: &mut String,
    path: &str,
    table: &toml::Table,
    note: &dyn Fn(&str, Option<&toml::Value>) -> Vec<String>,
    unset_keys: &[&KeyInfo],
) {
    let full = |k: &str| {
        if path.is_empty() {
            k.to_string()
        } else {
            format!("{path}.{k}")
        }
    };
    let mut keys: Vec<&String> = table.keys().collect();
    keys.sort_by_cached_key(|k| (rank(&full(k)), (*k).clone()));
    let (subtables, values): (Vec<&String>, Vec<&String>) =
        keys.into_iter().partition(|k| table[k.as_str()].is_table());
    if !path.is_empty() {
        if !out.is_empty() {
            out.push('\n');
        }
        out.push_str(&format!("[{path}]\n"));
    }
    let mut lines: Vec<(usize, String)> = Vec::new();
    for key in values {
        let mut text = String::new();
        for c in note(&full(key), Some(&table[key.as_str()])) {
            text.push_str(&format!("# {c}\n"));
        }
        text.push_str(&format!(
            "{} = {}\n",
            bare_or_quoted(key),
            toml_value(&table[key.as_str()])
        ));
        lines.push((rank(&full(key)), text));
    }
    // A key unset here (C_m from the geometry) is shown commented out, in its place.
    for info in unset_keys {
        let (section, key) = info.key.rsplit_once('.').unwrap_or(("", info.key));
        if section == path && !table.contains_key(key) {
            let mut text = String::new();
            for c in note(info.key, None) {
                text.push_str(&format!("# {c}\n"));
            }
            lines.push((rank(info.key), text));
        }
    }
    lines.sort_by_key(|(r, _)| *r);
    for (_, text) in lines {
        out.push_str(&text);
    }
    for key in subtables {
        if let toml::Value::Table(t) = &table[key.as_str()] {
            write_table(out, &full(key), t, note, unset_keys);
        }
    }
}

/// The profile as TOML, every section under its header in the table's order. Without
/// `annotate` this is the resolved profile of a log header; with it every key has its line
/// (what it is) and its unit, default and range as comments above it.
pub fn profile_toml(profile: &Profile, annotate: bool) -> String {
    let table = match toml::Table::try_from(profile) {
        Ok(t) => t,
        Err(e) => return format!("# cannot serialise profile: {e}\n"),
    };
    let defaults = key_defaults();
    // Annotated, every key is there: those a profile leaves out at their defaults get them.
    let mut table = table;
    let unset: Vec<&KeyInfo> = PROFILE_KEYS
        .iter()
        .filter(|k| !k.unset.is_empty())
        .collect();
    if annotate {
        for info in PROFILE_KEYS {
            if info.unset.is_empty() && lookup(&table, info.key).is_none() {
                if let Some(v) = lookup(&defaults, info.key) {
                    put(&mut table, info.key, v.clone());
                }
            } else if let Some((section, _)) = info.key.rsplit_once('.') {
                // An unset key's line goes in its section, which a profile may have left
                // out whole (`sim.second_order` with every coefficient unset).
                if lookup(&table, section).is_none() {
                    put(&mut table, section, toml::Value::Table(toml::Table::new()));
                }
            }
        }
    }
    let note = |key: &str, value: Option<&toml::Value>| -> Vec<String> {
        if !annotate {
            return Vec::new();
        }
        let Some(info) = key_info(key) else {
            return vec!["(a key the table of profile keys does not list yet)".into()];
        };
        let mut facts = Vec::new();
        if info.unit != "—" {
            facts.push(format!("unit {}", info.unit));
        }
        facts.push(format!("default {}", default_text(info, &defaults)));
        facts.push(format!("range {}", info.range.replace('`', "")));
        let mut lines = vec![info.doc.replace('`', ""), facts.join(" · ")];
        if value.is_none() {
            let (_, name) = key.rsplit_once('.').unwrap_or(("", key));
            let example = lookup(&defaults, key)
                .and_then(toml::Value::as_float)
                .map_or(String::new(), |x| format!("{x:.3e}"));
            lines.push(format!("{name} = {example}   (unset: {})", info.unset));
        }
        lines
    };
    let mut out = String::new();
    write_table(
        &mut out,
        "",
        &table,
        &note,
        if annotate { &unset } else { &[] },
    );
    out
}

/// Put `value` at dotted `key` into `table`, making the tables on the way.
fn put(table: &mut toml::Table, key: &str, value: toml::Value) {
    let mut parts: Vec<&str> = key.split('.').collect();
    let Some(last) = parts.pop() else {
        return;
    };
    let mut t = table;
    for p in parts {
        let entry = t
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        let toml::Value::Table(inner) = entry else {
            return;
        };
        t = inner;
    }
    t.insert(last.to_string(), value);
}

/// The key table of `docs/profiles.md`: key, unit, default, range, what it is.
pub fn keys_markdown() -> String {
    let defaults = key_defaults();
    let mut s = String::from(
        "| key | unit | default | range | what it is |\n|-----|------|---------|-------|------------|\n",
    );
    for info in PROFILE_KEYS {
        let default = default_text(info, &defaults);
        let default = if info.unset.is_empty() {
            format!("`{default}`")
        } else {
            default
        };
        s.push_str(&format!(
            "| `{}` | {} | {} | {} | {} |\n",
            info.key,
            info.unit,
            default.replace('|', "\\|"),
            info.range,
            info.doc
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floats_read_back_and_are_plain() {
        for x in [
            2e-10, 3e-5, 15.0, 1000.0, 5.33e-5, 0.05, 1e4, 5e5, 14400.0, 0.1, -0.0,
        ] {
            let s = toml_float(x);
            let back: toml::Table = toml::from_str(&format!("v = {s}")).unwrap();
            assert_eq!(back["v"].as_float(), Some(x), "{s}");
            assert!(!s.contains("0.000"), "{s}");
        }
        assert_eq!(toml_float(2e-10), "2e-10");
        assert_eq!(toml_float(1000.0), "1000.0");
    }

    #[test]
    fn every_default_key_is_in_the_table_in_order() {
        fn walk(prefix: &str, t: &toml::Table, out: &mut Vec<String>) {
            for (k, v) in t {
                let p = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                match v {
                    toml::Value::Table(t) => walk(&p, t, out),
                    _ => out.push(p),
                }
            }
        }
        let mut keys = Vec::new();
        walk("", &key_defaults(), &mut keys);
        keys.sort();
        let mut listed: Vec<String> = PROFILE_KEYS.iter().map(|k| k.key.to_string()).collect();
        listed.sort();
        assert_eq!(keys, listed);
    }

    #[test]
    fn both_texts_read_back_to_the_profile() {
        for (name, _) in crate::experiment::profile::BUILTIN {
            let p = Profile::load(name).unwrap();
            for annotate in [false, true] {
                let text = profile_toml(&p, annotate);
                let back = Profile::from_toml(&text, "text").unwrap();
                assert_eq!(back, p, "{name}, annotated {annotate}:\n{text}");
            }
        }
    }
}
