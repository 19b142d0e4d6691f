//! The one loop every front end drives (see `docs/architecture.md`):
//! plant sample → 30 Hz output low-pass → r(t) and y_m = G_m r → controller → voltage guard →
//! apply → metrics → record. Front ends only choose pacing and what they show.
//!
//! Every way out of [`Runner::run`] — completed, stop request, plant fault, a log that cannot be
//! written, error — commands 0 V, shuts the plant down and finishes the log with a footer naming
//! the reason (where the log still takes one).

pub use super::info::RunInfo;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Result;

use crate::control::filters::{LowPass1, Lti2};
use crate::control::{BuiltController, ControlInput, Controller, Estimate};
use crate::experiment::drying::DryingObserver;
use crate::experiment::drying::{DryingGlance, DryingState, ObserverRow};
use crate::experiment::guard::{Guard, GuardStats};
use crate::experiment::metrics::{Checkpoint, Metrics};
use crate::experiment::pacer::Speed;
use crate::experiment::pacer::{Pacer, TimingStats};
use crate::experiment::record::format::round_like_log;
use crate::experiment::record::{Record, MM_DECIMALS, T_DECIMALS, V_DECIMALS};
pub use crate::experiment::stop::{StopFlag, StopReason, StopRequest};
use crate::experiment::summary::{CheckpointRow, Summary};
use crate::experiment::tally::Tally;
use crate::experiment::Profile;
use crate::plant::{BuiltPlant, LinkCounters, Plant, PlantError};
use crate::signal::{Signal, SignalGen};
use serde::{Deserialize, Serialize};

use crate::config::{check, in_range, invalid, Invalid};

/// What a front end sees of the loop every sample.
#[derive(Debug, Clone, Copy)]
pub struct Live {
    /// Samples done, and planned.
    pub k: u64,
    pub total: u64,
    /// Sample period, s.
    pub h: f64,
    pub guard: GuardStats,
    /// The command the controller asked for before the guard, V.
    pub v_requested: f64,
    /// (e_a, e_m) over the last T.
    pub rolling: Option<(f64, f64)>,
    pub estimate: Option<Estimate>,
    pub counters: LinkCounters,
    pub dropped: u64,
    pub timing: TimingStats,
    /// The drying observer's figures (None: the run has no observer at all).
    pub drying: Option<DryingGlance>,
}

/// A front end's view of the run: called from the loop thread, must be quick. `live` builds
/// the [`Live`] figures on demand, so an observer that looks only now and then costs nothing
/// on the other samples.
pub trait Observer {
    fn sample(&mut self, _rec: &Record, _live: &dyn Fn() -> Live) {}
    fn checkpoint(&mut self, _cp: &Checkpoint) {}
    /// The drying observer's state after its update (about once a second of plant time).
    fn drying(&mut self, _state: &DryingState) {}
    /// The drying observer's row at a checkpoint (just after that checkpoint's `checkpoint`).
    fn drying_checkpoint(&mut self, _row: &ObserverRow) {}
    /// `sample` is called on every `every()`-th sample (the last of each run of that many);
    /// read once, at the start of a run. An observer that only reports now and then says so
    /// here and costs the loop nothing on the other samples.
    fn every(&self) -> u64 {
        1
    }
}

/// Where a run's records go: the log writer at the edge. `push` is called on every sample
/// from the loop thread and must be cheap (the writer formats and writes on a thread of its
/// own); `close` ends the log with the run's summary and says where it went.
pub trait RecordSink: Send {
    /// Take one record; false once the sink can no longer record (see `failure`): the loop
    /// then stops the run rather than drive the plant unrecorded.
    fn push(&mut self, rec: &Record) -> bool;
    /// Why the sink stopped recording (`FILE: error`), once `push` has returned false.
    fn failure(&self) -> Option<String>;
    fn path(&self) -> &Path;
    /// End the log with the summary (its stop reason names a failure of the sink's own). An
    /// error: the log has no footer, or rows were lost that the summary's reason does not
    /// name.
    fn close(self: Box<Self>, summary: &Summary) -> Result<PathBuf>;
}

/// An observer that sees nothing (sweep points, `compare`, the open loop): never called for
/// a sample, so the loop builds no [`Live`] view for it (that and the call were ~25
/// instructions a sample).
pub struct NoObserver;
impl Observer for NoObserver {
    fn every(&self) -> u64 {
        u64::MAX
    }
}

pub struct Runner {
    plant: BuiltPlant,
    controller: BuiltController,
    st: State,
}

/// Everything of a run but its plant and controller, so that the loop can hold those two by
/// their concrete types (see [`Runner::drive`]).
struct State {
    reference: SignalGen,
    output_filter: LowPass1,
    reference_model: Lti2,
    guard: Guard,
    tally: Tally,
    log: Option<Box<dyn RecordSink>>,
    info: RunInfo,
    total: u64,
    /// Missing or corrupt samples the run may have (`plant.max_missing_fraction` of `total`).
    missing_budget: u64,
    /// That fraction, for the stop reason.
    max_missing_fraction: f64,
    /// The filtered output last seen on a good sample (held over missing ones).
    y_held: f64,
    v_applied: f64,
    filter_started: bool,
    /// Checkpoints already handed to the observer.
    reported: usize,
    /// The drying observer's checkpoint rows already handed to the observer.
    drying_reported: usize,
}

impl Runner {
    /// A runner for `profile` (already resolved: overrides applied) on a built plant and
    /// controller. `log`, when given, already holds the header.
    pub fn new(
        profile: &Profile,
        plant: BuiltPlant,
        controller: BuiltController,
        reference: &Signal,
        log: Option<Box<dyn RecordSink>>,
        seed: u64,
    ) -> Runner {
        let h = 1.0 / plant.as_dyn().sample_rate_hz();
        let x = &profile.experiment;
        let rm = &profile.controller.reference_model;
        let log_path = log.as_ref().map(|sink| sink.path().to_path_buf());
        let info = RunInfo {
            profile: profile.name.clone(),
            controller: controller.as_dyn().name().to_string(),
            plant: plant.as_dyn().describe(),
            seed,
            h,
            duration_s: x.duration_s,
            v_limit: profile.guard.v_limit,
            v_warn: profile.guard.v_warn,
            theta_bounds: (
                profile.controller.estimator.theta_min,
                profile.controller.estimator.theta_max,
            ),
            log_path,
            metric_window_s: x.metric_window_s,
            checkpoint_every_s: x.checkpoint_every_s,
        };
        let total = (x.duration_s / h).round() as u64;
        let max_missing_fraction = profile.plant.max_missing_fraction;
        let st = State {
            total,
            missing_budget: (max_missing_fraction * total as f64).floor() as u64,
            max_missing_fraction,
            reference: SignalGen::new(reference, h),
            output_filter: LowPass1::new(x.output_filter_hz, h),
            reference_model: Lti2::new([rm.b1m, rm.b2m], [rm.a1m, rm.a2m], h),
            guard: Guard::new(&profile.guard),
            tally: Tally::new(
                Metrics::new(x.metric_window_s, x.checkpoint_every_s, x.duration_s, h),
                profile.guard.v_warn,
                h,
            )
            .with_drying(DryingObserver::for_profile(
                profile,
                reference,
                controller.is_adaptive(),
            )),
            log,
            info,
            y_held: 0.0,
            v_applied: 0.0,
            filter_started: false,
            reported: 0,
            drying_reported: 0,
        };
        Runner {
            plant,
            controller,
            st,
        }
    }

    /// Leave out the e_a / e_m windows, for a front end that shows none of them and a run
    /// with no log (see [`Tally::without_metrics`]); with a log they stay, for its footer.
    pub fn without_metrics(mut self) -> Runner {
        if self.st.log.is_none() {
            self.st.tally = self.st.tally.without_metrics();
        }
        self
    }

    /// Count the sensor's range of readings and the samples held at a range as well (see
    /// [`Tally::with_output_range`]): the open loop's report.
    pub fn with_output_range(mut self) -> Runner {
        self.st.tally = self.st.tally.with_output_range();
        self
    }

    /// What the run has counted (after [`Runner::run`]: the whole run).
    pub fn tally(&self) -> &Tally {
        &self.st.tally
    }

    pub fn info(&self) -> &RunInfo {
        &self.st.info
    }

    /// The plant, as the run left it (after [`Runner::run`]: shut down, at 0 V).
    pub fn plant(&self) -> &BuiltPlant {
        &self.plant
    }

    /// Run to the end (or to a stop), then command 0 V and close the log (a runner runs once). Returns the summary
    /// in every case; a plant fault or error shows in `stop_reason` (not completed).
    pub fn run(
        &mut self,
        pacer: &mut Pacer,
        stop: &StopFlag,
        observer: &mut dyn Observer,
    ) -> Result<Summary> {
        let wall = Instant::now();
        let outcome = self.drive(pacer, stop, observer);
        let stop_reason = match outcome {
            Ok(reason) => reason,
            Err(PlantError::Stop(ps)) => StopReason::PlantStopped(ps.to_string()),
            Err(PlantError::Other(err)) => StopReason::Error(format!("{err:#}")),
        };
        // 0 V first, whatever happened; a failure here is reported but cannot stop the rest.
        // `shutdown` commands 0 V itself, also after a plant fault (when `apply` would only
        // repeat the fault).
        let stop_reason = match self.plant.as_dyn_mut().shutdown() {
            Ok(()) => stop_reason,
            Err(e) => StopReason::ShutdownFailed {
                reason: Box::new(stop_reason),
                error: format!("{e:#}"),
            },
        };
        self.st.tally.finish();
        for cp in &self.st.tally.metrics.checkpoints()[self.st.reported..] {
            observer.checkpoint(cp);
        }
        for row in &self.st.tally.drying_rows[self.st.drying_reported..] {
            observer.drying_checkpoint(row);
        }
        let mut summary =
            self.st
                .tally
                .summary(&self.st.info, stop_reason, wall.elapsed().as_secs_f64());
        summary.add_link(&self.plant.as_dyn().counters());
        if let Speed::Factor(_) = pacer.speed() {
            let t = pacer.timing().stats();
            summary.achieved_hz = Some(t.achieved_hz);
            summary.jitter_p99_s = Some(t.jitter_p99_s);
        }
        if let Some(log) = self.st.log.take() {
            let path = log.path().display().to_string();
            if let Err(e) = log.close(&summary) {
                // The summary is the run's record now: it must say what the log lacks, and
                // reach the front end (the `--summary` file, the table) all the same.
                summary.stop_reason =
                    match std::mem::replace(&mut summary.stop_reason, StopReason::Completed) {
                        StopReason::LogFailed(why) => {
                            StopReason::LogFailed(format!("{why}; the log has no footer ({e:#})"))
                        }
                        before => StopReason::LogFailed(format!(
                        "{e:#} (the run itself ended: {before}; the log's footer does not say so)"
                    )),
                    };
            }
            summary.log = Some(path);
        }
        Ok(summary)
    }

    /// The loop, with the plant and controller of the usual runs by their concrete types, so
    /// that their per-sample code inlines into it; any other pair goes through the same loop by
    /// dynamic dispatch.
    fn drive(
        &mut self,
        pacer: &mut Pacer,
        stop: &StopFlag,
        observer: &mut dyn Observer,
    ) -> Result<StopReason, PlantError> {
        let lp = Loop {
            st: &mut self.st,
            pacer,
            stop,
            observer,
        };
        match (&mut self.plant, &mut self.controller) {
            (BuiltPlant::Sim(p), BuiltController::Adaptive(c)) => {
                drive_fast(lp, &mut **p, &mut **c)
            }
            (BuiltPlant::Sim(p), BuiltController::FixedMf(c)) => drive_fast(lp, &mut **p, &mut **c),
            (BuiltPlant::Sim(p), BuiltController::Pid(c)) => drive_fast(lp, &mut **p, &mut **c),
            (BuiltPlant::Sim(p), BuiltController::Excitation(c)) => {
                drive_fast(lp, &mut **p, &mut **c)
            }
            (plant, controller) => drive(lp, plant.as_dyn_mut(), controller.as_dyn_mut()),
        }
    }
}

/// What the loop works with besides the plant and the controller.
struct Loop<'a> {
    st: &'a mut State,
    pacer: &'a mut Pacer,
    stop: &'a StopFlag,
    observer: &'a mut dyn Observer,
}

/// [`drive`] for a typed plant and controller, compiled a second time for CPUs with AVX when
/// this one has it: the same operations (AVX brings no fused multiply-add), so the same bits,
/// in fewer instructions (three-operand forms instead of register copies).
#[allow(unsafe_code)] // the AVX dispatch below
fn drive_fast<P: Plant, C: Controller>(
    lp: Loop,
    plant: &mut P,
    controller: &mut C,
) -> Result<StopReason, PlantError> {
    #[cfg(target_arch = "x86_64")]
    if crate::numeric::use_avx() {
        // SAFETY: `use_avx` is true only on a CPU with AVX, the only requirement of `drive_avx`.
        return unsafe { drive_avx(lp, plant, controller) };
    }
    drive(lp, plant, controller)
}

/// # Safety
/// The CPU must support AVX.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[allow(unsafe_code)] // a target-feature function is unsafe to call
unsafe fn drive_avx<P: Plant, C: Controller>(
    lp: Loop,
    plant: &mut P,
    controller: &mut C,
) -> Result<StopReason, PlantError> {
    drive(lp, plant, controller)
}

/// The one loop (see the module's doc): sample → filter → r, y_m → controller → guard →
/// apply → metrics → record.
#[inline(always)]
fn drive<P: Plant + ?Sized, C: Controller + ?Sized>(
    lp: Loop,
    plant: &mut P,
    controller: &mut C,
) -> Result<StopReason, PlantError> {
    let Loop {
        st,
        pacer,
        stop,
        observer,
    } = lp;
    let h = st.info.h;
    let every = observer.every().max(1);
    let mut countdown = every;
    for k in 0..st.total {
        if let Some(why) = stop.requested() {
            return Ok(StopReason::Requested(why));
        }
        pacer.wait(k);
        let sample = plant.next_sample()?;
        // A loop on the device: its step is the controller's answer (None, and nothing done,
        // for every other plant).
        if let Some(step) = plant.device_step() {
            controller.device_step(&step);
        }
        let r = st.reference.next_value();
        // r and y are samples of continuous signals: the ramp form is exact between them.
        let ym = st.reference_model.step_ramp(r);
        // A missing sample holds the last filtered output: the controller and its estimator
        // update once more on `y_held` (the plant bounds how many such samples come in a row,
        // `plant.max_missing_run` for the serial DAQ, and stops the run beyond). A reading at
        // the end of the sensor's range is logged as read but used like a missing one.
        let (yraw, y) = if sample.is_missing() {
            (f64::NAN, f64::NAN)
        } else if sample.flags & crate::plant::flags::OVERRANGE != 0 {
            (sample.y_mm, f64::NAN)
        } else {
            if !st.filter_started {
                st.filter_started = true;
                // Start the filter at rest on the first reading: no start-up transient.
                st.output_filter.settle_at(sample.y_mm);
            }
            st.y_held = st.output_filter.step_ramp(sample.y_mm);
            (sample.y_mm, st.y_held)
        };
        let v_requested = controller.update(&ControlInput {
            r,
            ym,
            y: st.y_held,
            h,
            v_applied: st.v_applied,
        });
        let (v_guarded, guard_flags) = st.guard.clip(v_requested);
        st.v_applied = plant.apply(v_guarded)?;
        // The plant's own clamp (a device range narrower than the guard's limit) saturates the
        // command as the guard's does; below 1 µV it is only the link's µV quantisation.
        let clamp_flags = if (st.v_applied - v_guarded).abs() > 1e-6 {
            crate::plant::flags::SATURATED
        } else {
            0
        };
        let estimate = controller.estimate();
        // Round as the log will hold it: metrics and the guard's figures see exactly what
        // a replay reads. θ̂ is logged to 6 digits but feeds no figure, so it stays as is.
        let rec = Record {
            t_s: round_like_log(sample.t_s, T_DECIMALS),
            r_mm: round_like_log(r, MM_DECIMALS),
            ym_mm: round_like_log(ym, MM_DECIMALS),
            y_mm: round_like_log(y, MM_DECIMALS),
            yraw_mm: round_like_log(yraw, MM_DECIMALS),
            v_V: round_like_log(st.v_applied, V_DECIMALS),
            theta: estimate.map_or([f64::NAN; 4], |e| e.theta),
            trace_p: estimate.map_or(f64::NAN, |e| e.trace_p),
            flags: sample.flags
                | guard_flags
                | clamp_flags
                | if estimate.is_some_and(|e| e.p_bound) {
                    crate::plant::flags::P_BOUND
                } else {
                    0
                },
        };
        st.tally.record(&rec);
        if let Some(log) = &mut st.log {
            if !log.push(&rec) {
                // Disk full, a file size limit, an I/O error: stop (0 V on the way out) rather
                // than go on driving the plant with nothing recorded.
                let why = log
                    .failure()
                    .unwrap_or_else(|| "the log writer failed".into());
                return Ok(StopReason::LogFailed(why));
            }
        }
        countdown -= 1;
        if countdown == 0 {
            countdown = every;
            // Borrowed, not copied: most calls the observer never asks for `live`.
            let (guard, total, dropped) = (&st.tally.guard, st.total, st.tally.dropped);
            let (metrics, plant, drying) = (&st.tally.metrics, &*plant, &st.tally.drying);
            let live = || Live {
                k: k + 1,
                total,
                h,
                guard: *guard,
                v_requested,
                rolling: metrics.rolling(),
                estimate,
                counters: plant.counters(),
                dropped,
                timing: pacer.timing().stats_cached(),
                drying: drying.as_ref().map(DryingObserver::glance),
            };
            observer.sample(&rec, &live);
        }
        while st.reported < st.tally.metrics.checkpoints().len() {
            observer.checkpoint(&st.tally.metrics.checkpoints()[st.reported]);
            st.reported += 1;
        }
        // About once a second of plant time: the drying observer, off the per-sample path.
        if st.tally.drying_due(rec.t_s) {
            if let Some(reason) = observe_drying(st, &rec, plant.truth(), observer) {
                return Ok(StopReason::SafeStop(reason));
            }
        }
        if let Some(reason) = st.guard.budget_exceeded(&st.tally.guard) {
            return Ok(StopReason::SafeStop(reason));
        }
        if st.tally.dropped > st.missing_budget && st.max_missing_fraction < 1.0 {
            // Its figures would be of held outputs, not of the actuator: not a measurement.
            return Ok(StopReason::PlantStopped(format!(
                "too many samples lost: {} missing or corrupt by t = {:.3} s, more than \
                 plant.max_missing_fraction = {} % of the run's {} samples",
                st.tally.dropped,
                rec.t_s,
                100.0 * st.max_missing_fraction,
                st.total
            )));
        }
    }
    Ok(StopReason::Completed)
}

/// The drying observer's update on `rec`: its state and any new checkpoint rows to the
/// front end, and the guard's forecast stop (Some(reason) to stop safely).
#[cold]
#[inline(never)]
fn observe_drying(
    st: &mut State,
    rec: &Record,
    truth: [f64; 2],
    observer: &mut dyn Observer,
) -> Option<String> {
    st.tally.observe(rec, truth);
    let drying = st.tally.drying.as_ref()?;
    observer.drying(drying.state());
    for row in &st.tally.drying_rows[st.drying_reported..] {
        observer.drying_checkpoint(row);
    }
    st.drying_reported = st.tally.drying_rows.len();
    st.guard.forecast_stop(drying.state().early_s())
}

impl From<&Checkpoint> for CheckpointRow {
    fn from(c: &Checkpoint) -> CheckpointRow {
        CheckpointRow {
            t_h: c.t_h,
            e_a: c.e_a,
            e_m: c.e_m,
            v_max: c.v_max,
            v_rms: c.v_rms,
            final_window: c.final_window,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExperimentConfig {
    /// Run length, s, 0.001 … 1e7 (and at least one sample).
    pub duration_s: f64,
    /// Reference r(t) in mm, a signal SPEC (`sine:AMP@FREQ_HZ+…`): peak (sum of amplitudes)
    /// at most 100 mm, frequencies at most 1000 Hz and below half the sample rate.
    pub reference: String,
    /// Seed of the simulated plant's noise, any whole number ≥ 0.
    pub seed: u64,
    /// Window T of the metrics (34)–(35), s, 0.001 … 1e6 (and at least one sample).
    pub metric_window_s: f64,
    /// Spacing of the metric checkpoints, s, 0.001 … 1e7 (and at least one sample).
    pub checkpoint_every_s: f64,
    /// Corner of the low-pass on the measured output, Hz, 0.1 … 1000 (and below half the
    /// sample rate).
    pub output_filter_hz: f64,
    /// Pacing: "1" real time, "10" ten times faster (a factor 0.001 … 1e6), "max" as fast as
    /// possible.
    pub speed: String,
}

impl Default for ExperimentConfig {
    fn default() -> Self {
        ExperimentConfig {
            duration_s: 4.0 * 3600.0,
            reference: "sine:0.5@0.5+sine:0.5@0.1".into(),
            seed: 1,
            metric_window_s: 100.0,
            checkpoint_every_s: 1800.0,
            output_filter_hz: 30.0,
            speed: "1".into(),
        }
    }
}

impl ExperimentConfig {
    /// Durations, signals, metrics and pacing that make sense at `sample_rate_hz` (the
    /// plant's, checked first): the output filter below Nyquist, a run of at least one sample,
    /// checkpoints the metrics can hold.
    pub fn validate(&self, sample_rate_hz: f64) -> Result<(), Invalid> {
        in_range("duration_s", self.duration_s, 1e-3, 1e7, "s")?;
        let reference = self
            .reference
            .parse::<Signal>()
            .map_err(|err| invalid("reference", err))?;
        reference
            .check_range(100.0, "mm", 1000.0)
            .map_err(|err| invalid("reference", err))?;
        check(
            reference.max_freq_hz() < sample_rate_hz / 2.0,
            "reference",
            format!(
                "a frequency of {} Hz is not below half the sample rate ({sample_rate_hz} Hz)",
                reference.max_freq_hz()
            ),
        )?;
        in_range("metric_window_s", self.metric_window_s, 1e-3, 1e6, "s")?;
        in_range(
            "checkpoint_every_s",
            self.checkpoint_every_s,
            1e-3,
            1e7,
            "s",
        )?;
        in_range("output_filter_hz", self.output_filter_hz, 0.1, 1000.0, "Hz")?;
        check(
            self.output_filter_hz < sample_rate_hz / 2.0,
            "output_filter_hz",
            format!(
                "must be below half the sample rate ({} Hz at plant.sample_rate_hz = {sample_rate_hz}; \
                 got {} Hz)",
                sample_rate_hz / 2.0,
                self.output_filter_hz
            ),
        )?;
        // A run shorter than one sample ran nothing and said "completed".
        check(
            self.duration_s * sample_rate_hz >= 1.0,
            "duration_s",
            format!(
                "must be at least one sample (1/{sample_rate_hz} s; got {} s)",
                self.duration_s
            ),
        )?;
        self.speed
            .parse::<Speed>()
            .map_err(|err| invalid("speed", err))?;
        Metrics::try_new(
            self.metric_window_s,
            self.checkpoint_every_s,
            self.duration_s,
            1.0 / sample_rate_hz,
        )
        .map(|_| ())
        .map_err(|err| Invalid {
            field: String::new(),
            msg: format!("{err:#}"),
        })
    }
}
