//! Protocol v1 of the ppybench serial DAQ (document revision 1.3): CRC-32C, COBS framing and
//! the frame layouts, with the optional extensions LOOP (§14: the controller on the device) and
//! CAL (§15: the calibration record, the DC test state TEST_HOLD and the output's readback).
//!
//! `docs/protocol.md` is the specification; `firmware/ppy_protocol.c` is the same thing in C
//! for the device, and both are checked against `firmware/test/vectors.txt`.
//!
//! On the wire a frame is `COBS(payload ‖ CRC-32C(payload) as 4 bytes LE) ‖ 0x00`; the payload
//! is one type byte and a fixed-length little-endian body.

use std::fmt;

pub const PROTOCOL_VERSION: u8 = 1;
/// The fastest sample rate protocol v1 allows, Hz.
pub const MAX_RATE_HZ: u32 = 1000;
/// Shortest and longest sample period a CONFIGURE may ask for, µs. The longest is half the
/// watchdog: a host answering every sample then feeds the watchdog with margin (v1.1; the
/// first revision allowed 1 s, which no host could keep alive).
pub const MIN_PERIOD_US: u32 = 1_000_000 / MAX_RATE_HZ;
pub const MAX_PERIOD_US: u32 = WATCHDOG_US / 2;
/// No SET_VOLTAGE for this long: the device drives 0 V.
pub const WATCHDOG_US: u32 = 100_000;
/// No SET_VOLTAGE for this long: the device stops streaming (fatal ERROR WATCHDOG_STOP).
pub const SILENCE_STOP_US: u32 = 1_000_000;
/// Bytes of the serial-number field of the ID frame (ASCII, NUL-padded).
pub const SERIAL_LEN: usize = 16;
/// Longest payload: LOOP_SAMPLE_EST of the extension LOOP (§14); v1's longest is the ID's 37.
pub const MAX_PAYLOAD: usize = 43;
/// Longest COBS-encoded frame a decoder accepts (without the delimiter); longer is garbage.
pub const MAX_ENCODED: usize = 64;

/// Frame type bytes. Host → device below 0x80, device → host from 0x80.
pub mod kind {
    pub const HELLO: u8 = 0x01;
    pub const CONFIGURE: u8 = 0x02;
    pub const START: u8 = 0x03;
    pub const STOP: u8 = 0x04;
    pub const SET_VOLTAGE: u8 = 0x05;
    pub const HEARTBEAT: u8 = 0x06;
    /// Extension LOOP (§14), host → device.
    pub const CAPS: u8 = 0x07;
    pub const LOOP_PARAM: u8 = 0x08;
    pub const LOOP_START: u8 = 0x09;
    pub const LOOP_ACK: u8 = 0x0A;
    pub const LOOP_STATUS_QUERY: u8 = 0x0B;
    /// Extension CAL (§15), host → device.
    pub const CAL_GET: u8 = 0x0C;
    pub const CAL_SET: u8 = 0x0D;
    pub const TEST_HOLD: u8 = 0x0E;
    pub const SENSE_EVERY: u8 = 0x0F;
    pub const ID: u8 = 0x81;
    pub const ACK: u8 = 0x82;
    pub const SAMPLE: u8 = 0x83;
    pub const HEARTBEAT_ECHO: u8 = 0x84;
    pub const ERROR: u8 = 0x85;
    /// Extension LOOP (§14), device → host.
    pub const CAPS_INFO: u8 = 0x86;
    pub const LOOP_SAMPLE: u8 = 0x87;
    pub const LOOP_SAMPLE_EST: u8 = 0x88;
    pub const LOOP_STATUS: u8 = 0x89;
    /// Extension CAL (§15), device → host.
    pub const CAL_INFO: u8 = 0x8A;
    pub const SENSE: u8 = 0x8B;
    pub const HOLD_END: u8 = 0x8C;

    /// The frames of the extension CAL: a device without it answers each with BAD_FRAME.
    pub fn is_cal(kind: u8) -> bool {
        matches!(
            kind,
            CAL_GET | CAL_SET | TEST_HOLD | SENSE_EVERY | CAL_INFO | SENSE | HOLD_END
        )
    }

    /// The frames of the extension LOOP: a v1.1 device answers each with BAD_FRAME.
    pub fn is_loop(kind: u8) -> bool {
        matches!(
            kind,
            CAPS | LOOP_PARAM
                | LOOP_START
                | LOOP_ACK
                | LOOP_STATUS_QUERY
                | CAPS_INFO
                | LOOP_SAMPLE
                | LOOP_SAMPLE_EST
                | LOOP_STATUS
        )
    }
}

/// Status bits of a SAMPLE frame.
pub mod status {
    /// The answer to the previous sample had not arrived when this one was taken.
    pub const STALE: u16 = 1 << 0;
    /// The watchdog holds the output at 0 V (no SET_VOLTAGE for 100 ms).
    pub const WATCHDOG: u16 = 1 << 1;
    /// The voltage held was clamped to the device's range.
    pub const CLAMPED: u16 = 1 << 2;
    /// The device discarded a bad frame since the previous sample.
    pub const RX_ERROR: u16 = 1 << 3;
    /// The sensor reading is at the end of its range.
    pub const OVERRANGE: u16 = 1 << 4;
    /// Loop samples only (§14.1): the estimator's bound on P acts at this sample.
    pub const P_BOUND: u16 = 1 << 5;
    /// Loop samples only: |v| > v_warn.
    pub const ABOVE_WARN: u16 = 1 << 6;
    /// Loop samples only: no host frame for more than 1 s.
    pub const HOST_QUIET: u16 = 1 << 7;
}

/// Bits of CAPS_INFO's `caps` (§14.1).
pub mod caps {
    /// The device runs the control loop itself (extension LOOP).
    pub const LOOP: u32 = 1 << 0;
    /// The calibration record, TEST_HOLD and the output's readback (extension CAL, §15).
    pub const CAL: u32 = 1 << 1;
}

/// LOOP_STATUS's `state` (§14.4).
pub mod loop_state {
    pub const NOT_LOOPING: u8 = 0;
    pub const LOOPING: u8 = 1;
    /// A loop ended; its ring is kept.
    pub const ENDED: u8 = 2;
}

/// LOOP_STATUS's `reason`: why the loop ended (§14.4).
pub mod loop_reason {
    pub const NONE: u8 = 0;
    pub const STOP: u8 = 1;
    pub const LINK_LOSS: u8 = 2;
    pub const BUDGET_STOP: u8 = 3;
    /// A board fault (its fatal code was sent in the ERROR).
    pub const FAULT: u8 = 4;

    pub fn name(reason: u8) -> String {
        match reason {
            NONE => "none".into(),
            STOP => "STOP".into(),
            LINK_LOSS => "LINK_LOSS".into(),
            BUDGET_STOP => "BUDGET_STOP".into(),
            FAULT => "a board fault".into(),
            other => format!("{other:#04x}"),
        }
    }
}

/// ERROR frame codes. Codes with bit 7 set are fatal: the device has stopped streaming and
/// holds 0 V.
pub mod error_code {
    pub const BAD_FRAME: u8 = 0x01;
    pub const BAD_RATE: u8 = 0x02;
    pub const NOT_CONFIGURED: u8 = 0x03;
    pub const NOT_STREAMING: u8 = 0x04;
    pub const BUSY: u8 = 0x05;
    pub const BAD_SEQUENCE: u8 = 0x06;
    /// LOOP: an unknown parameter index, or LOOP_START with one missing or refused.
    pub const BAD_PARAM: u8 = 0x07;
    /// LOOP: LOOP_ACK resend from a sample the ring no longer holds (detail: its oldest).
    pub const LOST: u8 = 0x08;
    /// CAL: a field of CAL_SET, TEST_HOLD or SENSE_EVERY out of bounds (detail: its offset).
    pub const BAD_VALUE: u8 = 0x09;
    /// CAL: the record could not be written and read back; the one before stays in effect.
    pub const FLASH_FAILED: u8 = 0x0A;
    pub const WATCHDOG_STOP: u8 = 0x81;
    pub const SENSOR_FAULT: u8 = 0x82;
    /// LOOP: the time above v_warn exceeded its budget; the loop ended at 0 V.
    pub const BUDGET_STOP: u8 = 0x83;
    /// LOOP: no host frame for link_loss_s; the loop ended at 0 V.
    pub const LINK_LOSS: u8 = 0x84;

    pub fn is_fatal(code: u8) -> bool {
        code & 0x80 != 0
    }

    /// The code's name as docs/protocol.md spells it (`BAD_SEQUENCE`), `0xNN` for others.
    pub fn name(code: u8) -> String {
        match code {
            BAD_FRAME => "BAD_FRAME".into(),
            BAD_RATE => "BAD_RATE".into(),
            NOT_CONFIGURED => "NOT_CONFIGURED".into(),
            NOT_STREAMING => "NOT_STREAMING".into(),
            BUSY => "BUSY".into(),
            BAD_SEQUENCE => "BAD_SEQUENCE".into(),
            BAD_PARAM => "BAD_PARAM".into(),
            LOST => "LOST".into(),
            BAD_VALUE => "BAD_VALUE".into(),
            FLASH_FAILED => "FLASH_FAILED".into(),
            WATCHDOG_STOP => "WATCHDOG_STOP".into(),
            SENSOR_FAULT => "SENSOR_FAULT".into(),
            BUDGET_STOP => "BUDGET_STOP".into(),
            LINK_LOSS => "LINK_LOSS".into(),
            other => format!("{other:#04x}"),
        }
    }

    pub fn describe(code: u8) -> &'static str {
        match code {
            BAD_FRAME => "unknown frame type or wrong length",
            BAD_RATE => "sample period out of range",
            NOT_CONFIGURED => "START before CONFIGURE",
            NOT_STREAMING => "SET_VOLTAGE while not streaming",
            BUSY => "CONFIGURE or START while streaming",
            BAD_SEQUENCE => "SET_VOLTAGE answers a sample not yet sent",
            BAD_PARAM => "loop parameter unknown, missing or out of range",
            LOST => "the samples asked for are no longer in the device's ring",
            BAD_VALUE => "a field out of its bounds",
            FLASH_FAILED => "the calibration record could not be written",
            WATCHDOG_STOP => "no command for 1 s: streaming stopped, output at 0 V",
            SENSOR_FAULT => "sensor fault: streaming stopped, output at 0 V",
            BUDGET_STOP => "time above v_warn beyond its budget: loop ended, output at 0 V",
            LINK_LOSS => "no host frame for link_loss_s: loop ended, output at 0 V",
            _ => "unknown error code",
        }
    }
}

/// The parameters of LOOP_PARAM (§14.2): each index and what it is in a profile. The host sends
/// a profile by walking [`loop_param::all`]; a device checks the whole at LOOP_START.
pub mod loop_param {
    pub const CONTROLLER_KIND: u16 = 0;
    pub const OUTPUT_FILTER_HZ: u16 = 1;
    pub const V_LIMIT: u16 = 2;
    pub const V_WARN: u16 = 3;
    pub const ABOVE_WARN_BUDGET_S: u16 = 4;
    pub const LINK_LOSS_S: u16 = 5;
    /// b1m, b2m, a1m, a2m at 10 … 13.
    pub const REFERENCE_MODEL: u16 = 10;
    /// beta, lambda1, lambda2, theta_min, theta_max at 20 … 24.
    pub const ESTIMATOR: u16 = 20;
    /// θ0 = (â1, â2, b̂1, b̂2) at 25 … 28.
    pub const THETA0: u16 = 25;
    pub const P0: u16 = 29;
    pub const BOUND: u16 = 30;
    pub const P_MAX: u16 = 31;
    pub const TRACE_MAX: u16 = 32;
    /// kp, ki, kd, derivative_filter_hz at 40 … 43.
    pub const PID: u16 = 40;
    /// θ of fixed-mf (a1, a2, b1, b2) at 50 … 53.
    pub const FIXED_THETA: u16 = 50;
    pub const REFERENCE_TERMS: u16 = 60;
    /// Term i: kind at 61 + 3i, amplitude at 62 + 3i, frequency at 63 + 3i.
    pub const REFERENCE_TERM0: u16 = 61;
    /// Terms of the reference a device holds.
    pub const MAX_TERMS: u16 = 8;
    /// The default of `link_loss_s` when the host sends none, s.
    pub const LINK_LOSS_DEFAULT_S: f64 = 60.0;
    /// How many indices the table has (CAPS_INFO's `n_params` of a device that knows them all).
    pub const COUNT: u16 = 32 + 3 * MAX_TERMS;

    /// What a reference term's index holds.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum TermPart {
        /// 0 step, 1 sine.
        Kind,
        /// mm.
        Amplitude,
        /// Hz (0 for a step).
        Frequency,
    }

    /// What an index holds.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum Param {
        /// A scalar profile key, in its unit; an enum as its number (`controller.kind`: 0
        /// adaptive, 1 pid, 2 fixed-mf; `controller.estimator.bound`: 0 stabilized, 1 trace).
        Key(&'static str),
        /// Element `i` of a four-element key (θ0; fixed-mf's θ, from its theta file).
        Element(&'static str, u8),
        /// How many terms `experiment.reference` has, 1 … 8.
        ReferenceTerms,
        /// One part of term `term` of `experiment.reference`.
        ReferenceTerm { term: u8, part: TermPart },
    }

    const SCALARS: [(u16, &str); 21] = [
        (CONTROLLER_KIND, "controller.kind"),
        (OUTPUT_FILTER_HZ, "experiment.output_filter_hz"),
        (V_LIMIT, "guard.v_limit"),
        (V_WARN, "guard.v_warn"),
        (ABOVE_WARN_BUDGET_S, "guard.above_warn_budget_s"),
        (LINK_LOSS_S, "controller.link_loss_s"),
        (REFERENCE_MODEL, "controller.reference_model.b1m"),
        (REFERENCE_MODEL + 1, "controller.reference_model.b2m"),
        (REFERENCE_MODEL + 2, "controller.reference_model.a1m"),
        (REFERENCE_MODEL + 3, "controller.reference_model.a2m"),
        (ESTIMATOR, "controller.estimator.beta"),
        (ESTIMATOR + 1, "controller.estimator.lambda1"),
        (ESTIMATOR + 2, "controller.estimator.lambda2"),
        (ESTIMATOR + 3, "controller.estimator.theta_min"),
        (ESTIMATOR + 4, "controller.estimator.theta_max"),
        (P0, "controller.estimator.p0"),
        (BOUND, "controller.estimator.bound"),
        (P_MAX, "controller.estimator.p_max"),
        (TRACE_MAX, "controller.estimator.trace_max"),
        (PID, "controller.pid.kp"),
        (PID + 1, "controller.pid.ki"),
    ];
    const MORE_SCALARS: [(u16, &str); 2] = [
        (PID + 2, "controller.pid.kd"),
        (PID + 3, "controller.pid.derivative_filter_hz"),
    ];

    /// What index `index` holds, `None` for an index the table does not have.
    pub fn lookup(index: u16) -> Option<Param> {
        if let Some(&(_, key)) = SCALARS.iter().chain(&MORE_SCALARS).find(|p| p.0 == index) {
            return Some(Param::Key(key));
        }
        let element = |base: u16, key| {
            (base..base + 4)
                .contains(&index)
                .then(|| Param::Element(key, (index - base) as u8))
        };
        if let Some(p) = element(THETA0, "controller.estimator.theta0") {
            return Some(p);
        }
        if let Some(p) = element(FIXED_THETA, "controller.fixed_mf.theta") {
            return Some(p);
        }
        if index == REFERENCE_TERMS {
            return Some(Param::ReferenceTerms);
        }
        let rel = index.checked_sub(REFERENCE_TERM0)?;
        (rel < 3 * MAX_TERMS).then_some(Param::ReferenceTerm {
            term: (rel / 3) as u8,
            part: match rel % 3 {
                0 => TermPart::Kind,
                1 => TermPart::Amplitude,
                _ => TermPart::Frequency,
            },
        })
    }

    /// Every index of the table, in increasing order.
    pub fn all() -> impl Iterator<Item = (u16, Param)> {
        (0..=REFERENCE_TERM0 + 3 * MAX_TERMS).filter_map(|i| lookup(i).map(|p| (i, p)))
    }

    /// The index as a reader knows it: `controller.estimator.theta0[2]`,
    /// `experiment.reference term 1 frequency (Hz)`, or `index 7 (unknown)`.
    pub fn describe(index: u16) -> String {
        match lookup(index) {
            Some(Param::Key(k)) => k.to_string(),
            Some(Param::Element(k, i)) => format!("{k}[{i}]"),
            Some(Param::ReferenceTerms) => "the number of terms of experiment.reference".into(),
            Some(Param::ReferenceTerm { term, part }) => format!(
                "experiment.reference term {term} {}",
                match part {
                    TermPart::Kind => "kind (0 step, 1 sine)",
                    TermPart::Amplitude => "amplitude (mm)",
                    TermPart::Frequency => "frequency (Hz)",
                }
            ),
            None => format!("index {index} (unknown)"),
        }
    }
}

/// What the device says about itself in its ID frame. `Default` is all zeros: the identity
/// of a device that has not answered HELLO yet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Identity {
    pub version: u8,
    /// Firmware major, minor, patch.
    pub firmware: [u8; 3],
    /// ASCII, NUL-padded.
    pub serial: [u8; SERIAL_LEN],
    pub max_rate_hz: u32,
    pub v_min_uv: i32,
    pub v_max_uv: i32,
    /// Displacement per sensor count, picometres.
    pub y_pm_per_count: u32,
}

impl Identity {
    /// The serial number as text (up to the first NUL; non-ASCII bytes shown as `?`).
    pub fn serial_str(&self) -> String {
        self.serial
            .iter()
            .take_while(|&&b| b != 0)
            .map(|&b| {
                if b.is_ascii_graphic() || b == b' ' {
                    b as char
                } else {
                    '?'
                }
            })
            .collect()
    }

    /// A serial-number field from text (truncated to 16 bytes).
    pub fn serial_field(text: &str) -> [u8; SERIAL_LEN] {
        let mut s = [0u8; SERIAL_LEN];
        for (d, b) in s.iter_mut().zip(text.bytes()) {
            *d = b;
        }
        s
    }

    /// Shortest sample period the device accepts, µs.
    pub fn min_period_us(&self) -> u32 {
        if self.max_rate_hz == 0 {
            return u32::MAX;
        }
        MIN_PERIOD_US.max(1_000_000u32.div_ceil(self.max_rate_hz))
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SampleFrame {
    pub seq: u32,
    /// Device time of the sample, µs since sample 0.
    pub t_us: u64,
    /// Displacement, sensor counts (× `y_pm_per_count`).
    pub y: i32,
    /// Voltage held over the interval that ends at this sample, µV.
    pub v_uv: i32,
    /// Bits from [`status`].
    pub status: u16,
}

/// What CAPS_INFO says the device can do (§14.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Capabilities {
    /// Bits from [`caps`].
    pub caps: u32,
    /// Samples the ring holds (at least 5 s at `max_loop_rate_hz`).
    pub ring_samples: u32,
    pub max_loop_rate_hz: u32,
    /// How many parameter indices of §14.2 the device knows.
    pub n_params: u16,
}

impl Capabilities {
    pub fn has_loop(&self) -> bool {
        self.caps & caps::LOOP != 0
    }

    pub fn has_cal(&self) -> bool {
        self.caps & caps::CAL != 0
    }
}

/// The calibration record of the extension CAL (§15.1): CAL_SET's body, CAL_INFO's from
/// offset 8. Its JSON form (a calibration record file, the log header) names the fields as
/// the protocol does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalRecord {
    /// Unix seconds of the calibration (0: not known); never checked.
    pub stamp: u32,
    /// The raw sensor reading at the sensor's zero: `y` = raw − `y_zero`.
    pub y_zero: i32,
    pub y_pm_per_count: u32,
    pub dac_zero_code: u16,
    /// The output's change over 4 096 codes, µV.
    pub dac_span_uv: u32,
    pub vsense_zero: i32,
    pub vsense_nv_per_count: u32,
    pub isense_zero: i32,
    pub isense_na_per_count: u32,
}

/// CAL_INFO (§15.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CalInfo {
    /// [`cal::SOURCE_BUILD`] or [`cal::SOURCE_FLASH`].
    pub source: u8,
    pub layout: u8,
    /// Bits from [`cal::FEATURE_VOLTAGE`] and [`cal::FEATURE_CURRENT`].
    pub features: u8,
    /// The stored record's sequence number (0 for the build's values).
    pub seq: u32,
    pub record: CalRecord,
}

/// SENSE (§15.1): the output's readback.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sense {
    /// [`cal::ORIGIN_STREAM`] or [`cal::ORIGIN_HOLD`].
    pub origin: u8,
    /// Streaming: the sample's seq; a hold: the report's number from 0.
    pub seq: u32,
    /// A hold: µs since its ACK; streaming: 0.
    pub elapsed_us: u32,
    pub dac_code: u16,
    /// The voltage the device drives, µV.
    pub v_cmd_uv: i32,
    /// Measured at the actuator's terminal, µV ([`cal::NOT_MEASURED`]: no such channel).
    pub v_sense_uv: i32,
    /// Measured into the actuator, µA ([`cal::NOT_MEASURED`]: no such channel).
    pub i_sense_ua: i32,
    /// Bits from [`cal::SENSE_V_OVERRANGE`], [`cal::SENSE_I_OVERRANGE`], [`cal::SENSE_STAGE_OFF`].
    pub flags: u8,
}

/// HOLD_END (§15.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HoldEnd {
    /// From [`cal::hold_end`].
    pub reason: u8,
    /// FRAME: the type of the frame that ended the hold; FAULT: the fatal code.
    pub about: u8,
    /// From the hold's ACK to 0 V.
    pub elapsed_us: u32,
}

/// The extension CAL's constants, bounds and derived values (§15.1), as the reference board
/// (`firmware/boards/stm32f4/board.h`) has them.
pub mod cal {
    use super::CalRecord;

    pub const LAYOUT: u8 = 1;
    pub const SOURCE_BUILD: u8 = 0;
    pub const SOURCE_FLASH: u8 = 1;
    pub const FEATURE_VOLTAGE: u8 = 1 << 0;
    pub const FEATURE_CURRENT: u8 = 1 << 1;
    pub const ORIGIN_STREAM: u8 = 1;
    pub const ORIGIN_HOLD: u8 = 2;
    pub const SENSE_V_OVERRANGE: u8 = 1 << 0;
    pub const SENSE_I_OVERRANGE: u8 = 1 << 1;
    pub const SENSE_STAGE_OFF: u8 = 1 << 2;
    /// A reading of a channel the device does not have.
    pub const NOT_MEASURED: i32 = i32::MIN;
    /// The longest TEST_HOLD, ms.
    pub const HOLD_MAX_MS: u32 = 5000;
    /// A hold ends after this long without a valid host frame, µs.
    pub const HOLD_SILENCE_US: u32 = 250_000;
    /// SENSE every this long during a hold, µs.
    pub const HOLD_SENSE_US: u32 = 10_000;
    /// The largest SENSE_EVERY.
    pub const SENSE_EVERY_MAX: u16 = 1000;
    /// TEST_HOLD's fields' offsets (BAD_VALUE's detail).
    pub const HOLD_V_OFFSET: u32 = 1;
    pub const HOLD_MS_OFFSET: u32 = 5;
    pub const SENSE_EVERY_OFFSET: u32 = 1;
    /// The codes the stage's follower follows (the DAC unbuffered, 50 mV from either rail), and
    /// the actuator's safe limit, µV (board.h).
    pub const DAC_CODE_MIN: i64 = 63;
    pub const DAC_CODE_MAX: i64 = 4033;
    pub const SAFE_UV: i64 = 1_600_000;

    /// HOLD_END's reasons.
    pub mod hold_end {
        pub const TIME: u8 = 1;
        pub const FRAME: u8 = 2;
        pub const SILENCE: u8 = 3;
        pub const FAULT: u8 = 4;

        pub fn name(reason: u8) -> String {
            match reason {
                TIME => "TIME".into(),
                FRAME => "FRAME".into(),
                SILENCE => "SILENCE".into(),
                FAULT => "FAULT".into(),
                other => format!("{other:#04x}"),
            }
        }
    }

    /// One bounded field of the record: its name, offset in CAL_SET, bounds and the build's
    /// default (board.h).
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub struct Field {
        pub name: &'static str,
        pub offset: u32,
        pub min: i64,
        pub max: i64,
        pub default: i64,
    }

    /// The bounded fields in offset order (`stamp`, at 1, is never checked).
    pub const FIELDS: [Field; 8] = [
        Field {
            name: "y_zero",
            offset: 5,
            min: 0,
            max: 65_520,
            default: 32_686,
        },
        Field {
            name: "y_pm_per_count",
            offset: 9,
            min: 1,
            max: 100_000_000,
            default: 163_810,
        },
        Field {
            name: "dac_zero_code",
            offset: 13,
            min: 1_984,
            max: 2_112,
            default: 2_048,
        },
        Field {
            name: "dac_span_uv",
            offset: 15,
            min: 2_773_230,
            max: 2_944_770,
            default: 2_859_000,
        },
        Field {
            name: "vsense_zero",
            offset: 19,
            min: 32_256,
            max: 33_280,
            default: 32_768,
        },
        Field {
            name: "vsense_nv_per_count",
            offset: 23,
            min: 97_686,
            max: 103_730,
            default: 100_708,
        },
        Field {
            name: "isense_zero",
            offset: 27,
            min: 28_672,
            max: 36_864,
            default: 32_544,
        },
        Field {
            name: "isense_na_per_count",
            offset: 31,
            min: 4_782,
            max: 5_286,
            default: 5_033,
        },
    ];

    impl CalRecord {
        /// The bounded fields' values, in [`FIELDS`]' order.
        pub fn values(&self) -> [i64; 8] {
            [
                self.y_zero.into(),
                self.y_pm_per_count.into(),
                self.dac_zero_code.into(),
                self.dac_span_uv.into(),
                self.vsense_zero.into(),
                self.vsense_nv_per_count.into(),
                self.isense_zero.into(),
                self.isense_na_per_count.into(),
            ]
        }

        /// The record with field `i` (of [`FIELDS`]) set to `v`, saturated to the field's type.
        pub fn with_value(mut self, i: usize, v: i64) -> CalRecord {
            let u32v = v.clamp(0, u32::MAX.into()) as u32;
            let i32v = v.clamp(i32::MIN.into(), i32::MAX.into()) as i32;
            match i {
                0 => self.y_zero = i32v,
                1 => self.y_pm_per_count = u32v,
                2 => self.dac_zero_code = v.clamp(0, u16::MAX.into()) as u16,
                3 => self.dac_span_uv = u32v,
                4 => self.vsense_zero = i32v,
                5 => self.vsense_nv_per_count = u32v,
                6 => self.isense_zero = i32v,
                _ => self.isense_na_per_count = u32v,
            }
            self
        }

        /// The reference board's build values (board.h, the ±10 V input), stamp 0.
        pub fn build_default() -> CalRecord {
            FIELDS
                .iter()
                .enumerate()
                .fold(CalRecord::default(), |r, (i, f)| r.with_value(i, f.default))
        }

        /// The first field out of its bounds (CAL_SET's refusal), `None` when all hold.
        pub fn first_out_of_bounds(&self) -> Option<&'static Field> {
            FIELDS
                .iter()
                .zip(self.values())
                .find(|(f, v)| !(f.min..=f.max).contains(v))
                .map(|(f, _)| f)
        }

        /// The output range the record gives (§15.1: board.h's reach, within ±1.6 V and a
        /// build's narrower range `build`), µV.
        pub fn range_uv(&self, build: (i32, i32)) -> (i32, i32) {
            let zero = i64::from(self.dac_zero_code);
            let span = i64::from(self.dac_span_uv);
            // C's int64 division truncates towards zero, as Rust's does.
            let lo = ((DAC_CODE_MIN - zero) * span / 4096).max(-SAFE_UV);
            let hi = ((DAC_CODE_MAX - zero) * span / 4096).min(SAFE_UV);
            (lo.max(build.0.into()) as i32, hi.min(build.1.into()) as i32)
        }

        /// The DAC code for `v_uv`: to nearest, halves away from zero (§15.1).
        pub fn code(&self, v_uv: i32) -> i64 {
            let num = i64::from(v_uv) * 4096;
            let den = i64::from(self.dac_span_uv.max(1));
            let q = (num.abs() * 2 + den) / (2 * den);
            i64::from(self.dac_zero_code) + if num < 0 { -q } else { q }
        }
    }

    /// The name of CAL_SET's field at `offset` (BAD_VALUE's detail), or the offset itself.
    pub fn field_at(offset: u32) -> String {
        match offset {
            1 => "stamp".into(),
            _ => FIELDS.iter().find(|f| f.offset == offset).map_or_else(
                || format!("the field at offset {offset}"),
                |f| f.name.to_string(),
            ),
        }
    }
}

/// θ̂ and trace(P) of a LOOP_SAMPLE_EST (f32 on the wire).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopEstimate {
    /// â1, â2, b̂1, b̂2.
    pub theta: [f32; 4],
    pub trace_p: f32,
}

/// The body of LOOP_STATUS (§14.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoopStatus {
    /// From [`loop_state`].
    pub state: u8,
    /// From [`loop_reason`].
    pub reason: u8,
    /// The oldest sample the ring holds.
    pub oldest: u32,
    /// The sequence number of the next sample to be taken.
    pub next: u32,
    /// Time left before link loss, ms (0 once it has struck).
    pub link_loss_ms: u32,
}

/// One frame. `PartialEq` only: LOOP_PARAM and LOOP_SAMPLE_EST carry floats (compare their
/// wire bytes where a NaN may occur).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Frame {
    Hello {
        version: u8,
    },
    Configure {
        period_us: u32,
    },
    Start,
    Stop,
    SetVoltage {
        seq: u32,
        v_uv: i32,
    },
    Heartbeat {
        nonce: u32,
    },
    Id(Identity),
    Ack {
        of: u8,
    },
    Sample(SampleFrame),
    HeartbeatEcho {
        nonce: u32,
    },
    Error {
        code: u8,
        about: u8,
        detail: u32,
    },
    /// Extension LOOP (§14), host → device.
    Caps,
    LoopParam {
        index: u16,
        value: f64,
    },
    LoopStart,
    /// `resend` 1: send again from `next`; 0: the host holds every sample before `next`.
    LoopAck {
        next: u32,
        resend: u8,
    },
    LoopStatusQuery,
    /// Extension LOOP, device → host.
    CapsInfo(Capabilities),
    /// `v_uv` is the voltage applied from this sample's tick on (not held before it).
    LoopSample(SampleFrame),
    LoopSampleEst(SampleFrame, LoopEstimate),
    LoopStatus(LoopStatus),
    /// Extension CAL (§15), host → device.
    CalGet,
    CalSet(CalRecord),
    TestHold {
        v_uv: i32,
        ms: u32,
    },
    SenseEvery {
        every: u16,
    },
    /// Extension CAL, device → host.
    CalInfo(CalInfo),
    Sense(Sense),
    HoldEnd(HoldEnd),
}

/// Why bytes between two delimiters are not a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameError {
    /// More than [`MAX_ENCODED`] bytes before a delimiter.
    TooLong,
    /// Not valid COBS.
    Cobs,
    /// Fewer bytes than a type byte and a CRC.
    TooShort,
    Crc {
        got: u32,
        want: u32,
    },
    /// CRC good, but no such frame type.
    UnknownType {
        kind: u8,
        len: usize,
    },
    /// CRC good, but the wrong length for its type.
    BadLength {
        kind: u8,
        len: usize,
    },
}

impl FrameError {
    /// The CRC held: the sender meant this frame (a protocol mismatch, not line noise).
    pub fn crc_was_good(&self) -> bool {
        matches!(
            self,
            FrameError::UnknownType { .. } | FrameError::BadLength { .. }
        )
    }
}

impl fmt::Display for FrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FrameError::TooLong => write!(f, "frame longer than {MAX_ENCODED} bytes"),
            FrameError::Cobs => write!(f, "invalid COBS"),
            FrameError::TooShort => write!(f, "frame too short"),
            FrameError::Crc { got, want } => {
                write!(f, "CRC mismatch (got {got:#010x}, computed {want:#010x})")
            }
            FrameError::UnknownType { kind, len } => {
                write!(f, "unknown frame type {kind:#04x} ({len} bytes)")
            }
            FrameError::BadLength { kind, len } => {
                write!(f, "frame type {kind:#04x} with wrong length {len}")
            }
        }
    }
}

impl std::error::Error for FrameError {}

const fn crc32c_table() -> [u32; 256] {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 {
                (c >> 1) ^ 0x82F6_3B78
            } else {
                c >> 1
            };
            k += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
}

static CRC32C: [u32; 256] = crc32c_table();

/// CRC-32C (Castagnoli): poly 0x1EDC6F41 reflected, init and xorout 0xFFFFFFFF,
/// check("123456789") = 0xE3069283.
pub fn crc32c(data: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in data {
        c = CRC32C[((c ^ b as u32) & 0xFF) as usize] ^ (c >> 8);
    }
    !c
}

/// Append the COBS encoding of `data` (no delimiter) to `out`.
pub fn cobs_encode(data: &[u8], out: &mut Vec<u8>) {
    let mut code_at = out.len();
    out.push(0);
    let mut code = 1u8;
    for (i, &b) in data.iter().enumerate() {
        if b != 0 {
            out.push(b);
            code += 1;
        }
        if b == 0 || code == 0xFF {
            out[code_at] = code;
            code = 1;
            // A block that ends exactly at the end of the data needs no further code byte.
            if b != 0 && i + 1 == data.len() {
                return;
            }
            code_at = out.len();
            out.push(0);
        }
    }
    out[code_at] = code;
}

/// Decode COBS bytes (no delimiter) into `out` (cleared first).
pub fn cobs_decode(enc: &[u8], out: &mut Vec<u8>) -> Result<(), FrameError> {
    out.clear();
    let mut i = 0;
    while i < enc.len() {
        let code = enc[i] as usize;
        if code == 0 {
            return Err(FrameError::Cobs);
        }
        let end = i + code;
        if end > enc.len() {
            return Err(FrameError::Cobs);
        }
        let block = &enc[i + 1..end];
        if block.contains(&0) {
            return Err(FrameError::Cobs);
        }
        out.extend_from_slice(block);
        i = end;
        if code < 0xFF && i < enc.len() {
            out.push(0);
        }
    }
    Ok(())
}

struct Cursor<'a> {
    buf: &'a mut [u8; MAX_PAYLOAD],
    n: usize,
}

impl Cursor<'_> {
    fn u8(&mut self, b: u8) {
        self.buf[self.n] = b;
        self.n += 1;
    }

    fn bytes(&mut self, b: &[u8]) {
        self.buf[self.n..self.n + b.len()].copy_from_slice(b);
        self.n += b.len();
    }

    /// The 22 bytes a SAMPLE, a LOOP_SAMPLE and a LOOP_SAMPLE_EST share.
    #[inline(always)]
    fn sample(&mut self, s: &SampleFrame) {
        self.bytes(&s.seq.to_le_bytes());
        self.bytes(&s.t_us.to_le_bytes());
        self.bytes(&s.y.to_le_bytes());
        self.bytes(&s.v_uv.to_le_bytes());
        self.bytes(&s.status.to_le_bytes());
    }

    /// The 34 bytes of a calibration record (CAL_SET, CAL_INFO).
    fn record(&mut self, r: &CalRecord) {
        self.bytes(&r.stamp.to_le_bytes());
        self.bytes(&r.y_zero.to_le_bytes());
        self.bytes(&r.y_pm_per_count.to_le_bytes());
        self.bytes(&r.dac_zero_code.to_le_bytes());
        self.bytes(&r.dac_span_uv.to_le_bytes());
        self.bytes(&r.vsense_zero.to_le_bytes());
        self.bytes(&r.vsense_nv_per_count.to_le_bytes());
        self.bytes(&r.isense_zero.to_le_bytes());
        self.bytes(&r.isense_na_per_count.to_le_bytes());
    }
}

/// A calibration record whose first byte is at `at` (1 in CAL_SET, 8 in CAL_INFO).
fn record_at(p: &[u8], at: usize) -> CalRecord {
    CalRecord {
        stamp: u32_at(p, at),
        y_zero: i32_at(p, at + 4),
        y_pm_per_count: u32_at(p, at + 8),
        dac_zero_code: u16_at(p, at + 12),
        dac_span_uv: u32_at(p, at + 14),
        vsense_zero: i32_at(p, at + 18),
        vsense_nv_per_count: u32_at(p, at + 22),
        isense_zero: i32_at(p, at + 26),
        isense_na_per_count: u32_at(p, at + 30),
    }
}

#[inline(always)]
fn sample_at(p: &[u8]) -> SampleFrame {
    SampleFrame {
        seq: u32_at(p, 1),
        t_us: u64_at(p, 5),
        y: i32_at(p, 13),
        v_uv: i32_at(p, 17),
        status: u16_at(p, 21),
    }
}

#[inline(always)]
fn f32_at(p: &[u8], at: usize) -> f32 {
    f32::from_bits(u32_at(p, at))
}

#[inline(always)]
fn u16_at(p: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([p[at], p[at + 1]])
}

#[inline(always)]
fn u32_at(p: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([p[at], p[at + 1], p[at + 2], p[at + 3]])
}

#[inline(always)]
fn i32_at(p: &[u8], at: usize) -> i32 {
    u32_at(p, at) as i32
}

#[inline(always)]
fn u64_at(p: &[u8], at: usize) -> u64 {
    u32_at(p, at) as u64 | (u32_at(p, at + 4) as u64) << 32
}

impl Frame {
    pub fn kind(&self) -> u8 {
        match self {
            Frame::Hello { .. } => kind::HELLO,
            Frame::Configure { .. } => kind::CONFIGURE,
            Frame::Start => kind::START,
            Frame::Stop => kind::STOP,
            Frame::SetVoltage { .. } => kind::SET_VOLTAGE,
            Frame::Heartbeat { .. } => kind::HEARTBEAT,
            Frame::Id(_) => kind::ID,
            Frame::Ack { .. } => kind::ACK,
            Frame::Sample(_) => kind::SAMPLE,
            Frame::HeartbeatEcho { .. } => kind::HEARTBEAT_ECHO,
            Frame::Error { .. } => kind::ERROR,
            Frame::Caps => kind::CAPS,
            Frame::LoopParam { .. } => kind::LOOP_PARAM,
            Frame::LoopStart => kind::LOOP_START,
            Frame::LoopAck { .. } => kind::LOOP_ACK,
            Frame::LoopStatusQuery => kind::LOOP_STATUS_QUERY,
            Frame::CapsInfo(_) => kind::CAPS_INFO,
            Frame::LoopSample(_) => kind::LOOP_SAMPLE,
            Frame::LoopSampleEst(..) => kind::LOOP_SAMPLE_EST,
            Frame::LoopStatus(_) => kind::LOOP_STATUS,
            Frame::CalGet => kind::CAL_GET,
            Frame::CalSet(_) => kind::CAL_SET,
            Frame::TestHold { .. } => kind::TEST_HOLD,
            Frame::SenseEvery { .. } => kind::SENSE_EVERY,
            Frame::CalInfo(_) => kind::CAL_INFO,
            Frame::Sense(_) => kind::SENSE,
            Frame::HoldEnd(_) => kind::HOLD_END,
        }
    }

    /// Payload length (type byte included) of each frame type, `None` for unknown types.
    pub fn payload_len(kind: u8) -> Option<usize> {
        Some(match kind {
            kind::HELLO => 2,
            kind::CONFIGURE => 5,
            kind::START | kind::STOP => 1,
            kind::SET_VOLTAGE => 9,
            kind::HEARTBEAT => 5,
            kind::ID => 37,
            kind::ACK => 2,
            kind::SAMPLE => 23,
            kind::HEARTBEAT_ECHO => 5,
            kind::ERROR => 7,
            kind::CAPS | kind::LOOP_START | kind::LOOP_STATUS_QUERY => 1,
            kind::LOOP_PARAM => 11,
            kind::LOOP_ACK => 6,
            kind::CAPS_INFO => 15,
            kind::LOOP_SAMPLE => 23,
            kind::LOOP_SAMPLE_EST => 43,
            kind::LOOP_STATUS => 15,
            kind::CAL_GET => 1,
            kind::CAL_SET => 35,
            kind::TEST_HOLD => 9,
            kind::SENSE_EVERY => 3,
            kind::CAL_INFO => 42,
            kind::SENSE => 25,
            kind::HOLD_END => 7,
            _ => return None,
        })
    }

    /// Write the payload (type byte and body) into `buf`; returns its length.
    pub fn put_payload(&self, buf: &mut [u8; MAX_PAYLOAD]) -> usize {
        let mut w = Cursor { buf, n: 0 };
        w.u8(self.kind());
        match *self {
            Frame::Hello { version } => w.u8(version),
            Frame::Configure { period_us } => w.bytes(&period_us.to_le_bytes()),
            Frame::Start
            | Frame::Stop
            | Frame::Caps
            | Frame::LoopStart
            | Frame::LoopStatusQuery
            | Frame::CalGet => {}
            Frame::SetVoltage { seq, v_uv } => {
                w.bytes(&seq.to_le_bytes());
                w.bytes(&v_uv.to_le_bytes());
            }
            Frame::Heartbeat { nonce } | Frame::HeartbeatEcho { nonce } => {
                w.bytes(&nonce.to_le_bytes())
            }
            Frame::Id(id) => {
                w.u8(id.version);
                w.bytes(&id.firmware);
                w.bytes(&id.serial);
                w.bytes(&id.max_rate_hz.to_le_bytes());
                w.bytes(&id.v_min_uv.to_le_bytes());
                w.bytes(&id.v_max_uv.to_le_bytes());
                w.bytes(&id.y_pm_per_count.to_le_bytes());
            }
            Frame::Ack { of } => w.u8(of),
            Frame::Sample(s) | Frame::LoopSample(s) => w.sample(&s),
            Frame::LoopSampleEst(s, e) => {
                w.sample(&s);
                for t in e.theta {
                    w.bytes(&t.to_le_bytes());
                }
                w.bytes(&e.trace_p.to_le_bytes());
            }
            Frame::LoopParam { index, value } => {
                w.bytes(&index.to_le_bytes());
                w.bytes(&value.to_le_bytes());
            }
            Frame::LoopAck { next, resend } => {
                w.bytes(&next.to_le_bytes());
                w.u8(resend);
            }
            Frame::CapsInfo(c) => {
                w.bytes(&c.caps.to_le_bytes());
                w.bytes(&c.ring_samples.to_le_bytes());
                w.bytes(&c.max_loop_rate_hz.to_le_bytes());
                w.bytes(&c.n_params.to_le_bytes());
            }
            Frame::LoopStatus(s) => {
                w.u8(s.state);
                w.u8(s.reason);
                w.bytes(&s.oldest.to_le_bytes());
                w.bytes(&s.next.to_le_bytes());
                w.bytes(&s.link_loss_ms.to_le_bytes());
            }
            Frame::Error {
                code,
                about,
                detail,
            } => {
                w.u8(code);
                w.u8(about);
                w.bytes(&detail.to_le_bytes());
            }
            Frame::CalSet(r) => w.record(&r),
            Frame::CalInfo(c) => {
                w.u8(c.source);
                w.u8(c.layout);
                w.u8(c.features);
                w.bytes(&c.seq.to_le_bytes());
                w.record(&c.record);
            }
            Frame::TestHold { v_uv, ms } => {
                w.bytes(&v_uv.to_le_bytes());
                w.bytes(&ms.to_le_bytes());
            }
            Frame::SenseEvery { every } => w.bytes(&every.to_le_bytes()),
            Frame::Sense(x) => {
                w.u8(x.origin);
                w.bytes(&x.seq.to_le_bytes());
                w.bytes(&x.elapsed_us.to_le_bytes());
                w.bytes(&x.dac_code.to_le_bytes());
                w.bytes(&x.v_cmd_uv.to_le_bytes());
                w.bytes(&x.v_sense_uv.to_le_bytes());
                w.bytes(&x.i_sense_ua.to_le_bytes());
                w.u8(x.flags);
            }
            Frame::HoldEnd(h) => {
                w.u8(h.reason);
                w.u8(h.about);
                w.bytes(&h.elapsed_us.to_le_bytes());
            }
        }
        w.n
    }

    /// Append the payload (type byte and body) to `out`.
    pub fn write_payload(&self, out: &mut Vec<u8>) {
        let mut buf = [0u8; MAX_PAYLOAD];
        let n = self.put_payload(&mut buf);
        out.extend_from_slice(&buf[..n]);
    }

    /// The payload as a new vector.
    pub fn payload(&self) -> Vec<u8> {
        let mut p = Vec::with_capacity(MAX_PAYLOAD);
        self.write_payload(&mut p);
        p
    }

    /// Parse a payload (type byte and body, CRC already checked and removed).
    ///
    /// One match over every frame type with its layout (§5, §14.1): the table of the docs, in code;
    /// split, the layouts would be read in as many places.
    pub fn from_payload(p: &[u8]) -> Result<Frame, FrameError> {
        let Some(&k) = p.first() else {
            return Err(FrameError::TooShort);
        };
        let len = p.len();
        match Frame::payload_len(k) {
            None => return Err(FrameError::UnknownType { kind: k, len }),
            Some(want) if want != len => return Err(FrameError::BadLength { kind: k, len }),
            Some(_) => {}
        }
        Ok(match k {
            kind::HELLO => Frame::Hello { version: p[1] },
            kind::CONFIGURE => Frame::Configure {
                period_us: u32_at(p, 1),
            },
            kind::START => Frame::Start,
            kind::STOP => Frame::Stop,
            kind::SET_VOLTAGE => Frame::SetVoltage {
                seq: u32_at(p, 1),
                v_uv: i32_at(p, 5),
            },
            kind::HEARTBEAT => Frame::Heartbeat {
                nonce: u32_at(p, 1),
            },
            kind::ID => {
                let mut serial = [0u8; SERIAL_LEN];
                serial.copy_from_slice(&p[5..5 + SERIAL_LEN]);
                Frame::Id(Identity {
                    version: p[1],
                    firmware: [p[2], p[3], p[4]],
                    serial,
                    max_rate_hz: u32_at(p, 21),
                    v_min_uv: i32_at(p, 25),
                    v_max_uv: i32_at(p, 29),
                    y_pm_per_count: u32_at(p, 33),
                })
            }
            kind::ACK => Frame::Ack { of: p[1] },
            kind::SAMPLE => Frame::Sample(sample_at(p)),
            kind::HEARTBEAT_ECHO => Frame::HeartbeatEcho {
                nonce: u32_at(p, 1),
            },
            kind::ERROR => Frame::Error {
                code: p[1],
                about: p[2],
                detail: u32_at(p, 3),
            },
            kind::CAPS => Frame::Caps,
            kind::LOOP_PARAM => Frame::LoopParam {
                index: u16_at(p, 1),
                value: f64::from_bits(u64_at(p, 3)),
            },
            kind::LOOP_START => Frame::LoopStart,
            kind::LOOP_ACK => Frame::LoopAck {
                next: u32_at(p, 1),
                resend: p[5],
            },
            kind::LOOP_STATUS_QUERY => Frame::LoopStatusQuery,
            kind::CAPS_INFO => Frame::CapsInfo(Capabilities {
                caps: u32_at(p, 1),
                ring_samples: u32_at(p, 5),
                max_loop_rate_hz: u32_at(p, 9),
                n_params: u16_at(p, 13),
            }),
            kind::LOOP_SAMPLE => Frame::LoopSample(sample_at(p)),
            kind::LOOP_SAMPLE_EST => Frame::LoopSampleEst(
                sample_at(p),
                LoopEstimate {
                    theta: [f32_at(p, 23), f32_at(p, 27), f32_at(p, 31), f32_at(p, 35)],
                    trace_p: f32_at(p, 39),
                },
            ),
            kind::LOOP_STATUS => Frame::LoopStatus(LoopStatus {
                state: p[1],
                reason: p[2],
                oldest: u32_at(p, 3),
                next: u32_at(p, 7),
                link_loss_ms: u32_at(p, 11),
            }),
            kind::CAL_GET => Frame::CalGet,
            kind::CAL_SET => Frame::CalSet(record_at(p, 1)),
            kind::TEST_HOLD => Frame::TestHold {
                v_uv: i32_at(p, 1),
                ms: u32_at(p, 5),
            },
            kind::SENSE_EVERY => Frame::SenseEvery {
                every: u16_at(p, 1),
            },
            kind::CAL_INFO => Frame::CalInfo(CalInfo {
                source: p[1],
                layout: p[2],
                features: p[3],
                seq: u32_at(p, 4),
                record: record_at(p, 8),
            }),
            kind::SENSE => Frame::Sense(Sense {
                origin: p[1],
                seq: u32_at(p, 2),
                elapsed_us: u32_at(p, 6),
                dac_code: u16_at(p, 10),
                v_cmd_uv: i32_at(p, 12),
                v_sense_uv: i32_at(p, 16),
                i_sense_ua: i32_at(p, 20),
                flags: p[24],
            }),
            kind::HOLD_END => Frame::HoldEnd(HoldEnd {
                reason: p[1],
                about: p[2],
                elapsed_us: u32_at(p, 3),
            }),
            _ => unreachable!("payload_len covers every known type"),
        })
    }

    /// Append the frame as it goes on the wire, trailing 0x00 delimiter included.
    /// Allocation-free apart from growing `out`.
    pub fn encode(&self, out: &mut Vec<u8>) {
        let mut buf = [0u8; MAX_PAYLOAD];
        let n = self.put_payload(&mut buf);
        let mut raw = [0u8; MAX_PAYLOAD + 4];
        raw[..n].copy_from_slice(&buf[..n]);
        raw[n..n + 4].copy_from_slice(&crc32c(&buf[..n]).to_le_bytes());
        cobs_encode(&raw[..n + 4], out);
        out.push(0);
    }

    /// Bytes on the wire, delimiter included: payload, CRC, one COBS code byte (every payload
    /// is far below COBS's 254-byte block) and the delimiter.
    pub fn wire_len(&self) -> usize {
        Frame::payload_len(self.kind()).unwrap_or(MAX_PAYLOAD) + 4 + 2
    }

    /// The wire bytes as a new vector.
    pub fn to_wire(&self) -> Vec<u8> {
        let mut w = Vec::with_capacity(MAX_ENCODED);
        self.encode(&mut w);
        w
    }
}

/// Decode one frame from its COBS bytes (without the delimiter), checking length and CRC.
/// `scratch` is reused to avoid allocating per frame.
pub fn decode_frame(enc: &[u8], scratch: &mut Vec<u8>) -> Result<Frame, FrameError> {
    if enc.len() > MAX_ENCODED {
        return Err(FrameError::TooLong);
    }
    cobs_decode(enc, scratch)?;
    if scratch.len() < 5 {
        return Err(FrameError::TooShort);
    }
    let n = scratch.len() - 4;
    let got = u32_at(scratch, n);
    let want = crc32c(&scratch[..n]);
    if got != want {
        return Err(FrameError::Crc { got, want });
    }
    Frame::from_payload(&scratch[..n])
}

/// A stream decoder: feed it bytes as they come, get frames and rejects in order.
/// It resynchronises on the next 0x00 after any garbage; empty frames (0x00 0x00) are skipped.
#[derive(Debug, Default)]
pub struct Decoder {
    raw: Vec<u8>,
    overflow: bool,
    scratch: Vec<u8>,
}

impl Decoder {
    pub fn new() -> Decoder {
        Decoder {
            raw: Vec::with_capacity(MAX_ENCODED),
            overflow: false,
            scratch: Vec::with_capacity(MAX_ENCODED),
        }
    }

    /// Bytes held of an unfinished frame.
    pub fn pending(&self) -> usize {
        self.raw.len()
    }

    pub fn push(&mut self, bytes: &[u8], mut sink: impl FnMut(Result<Frame, FrameError>)) {
        for &b in bytes {
            if b != 0 {
                if self.raw.len() < MAX_ENCODED {
                    self.raw.push(b);
                } else {
                    self.overflow = true;
                }
                continue;
            }
            if self.overflow {
                sink(Err(FrameError::TooLong));
            } else if !self.raw.is_empty() {
                sink(decode_frame(&self.raw, &mut self.scratch));
            }
            self.raw.clear();
            self.overflow = false;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_check_value() {
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(crc32c(b""), 0);
    }

    #[test]
    fn cobs_round_trips_every_length_and_zero_pattern() {
        let mut enc = Vec::new();
        let mut dec = Vec::new();
        for len in 0..600usize {
            for pattern in 0..4u32 {
                let data: Vec<u8> = (0..len)
                    .map(|i| match pattern {
                        0 => (i % 255 + 1) as u8,
                        1 => 0,
                        2 => (i % 7) as u8,
                        _ => ((i * 37) % 256) as u8,
                    })
                    .collect();
                enc.clear();
                cobs_encode(&data, &mut enc);
                assert!(!enc.contains(&0), "len {len} pattern {pattern}");
                assert!(enc.len() <= len + 1 + len / 254);
                cobs_decode(&enc, &mut dec).unwrap();
                assert_eq!(dec, data, "len {len} pattern {pattern}");
            }
        }
    }

    #[test]
    fn cobs_rejects_overrun_and_zero() {
        let mut out = Vec::new();
        assert_eq!(cobs_decode(&[0x05, 1, 2], &mut out), Err(FrameError::Cobs));
        assert_eq!(cobs_decode(&[0x03, 1, 0], &mut out), Err(FrameError::Cobs));
        assert_eq!(cobs_decode(&[0x00], &mut out), Err(FrameError::Cobs));
    }

    #[test]
    fn decoder_splits_and_resyncs() {
        let a = Frame::Sample(SampleFrame {
            seq: 7,
            t_us: 7000,
            y: -3,
            v_uv: 1_500_000,
            status: status::STALE,
        });
        let b = Frame::Ack { of: kind::START };
        let mut stream = vec![0x11, 0x22, 0x00, 0x00];
        stream.extend(a.to_wire());
        stream.extend([0x33; 100]);
        stream.push(0);
        stream.extend(b.to_wire());
        let mut dec = Decoder::new();
        let mut got = Vec::new();
        // Byte by byte: frames must not depend on how reads split the stream.
        for byte in &stream {
            dec.push(std::slice::from_ref(byte), |r| got.push(r));
        }
        assert_eq!(got.len(), 4, "{got:?}");
        assert!(got[0].is_err());
        assert_eq!(got[1], Ok(a));
        assert_eq!(got[2], Err(FrameError::TooLong));
        assert_eq!(got[3], Ok(b));
        assert_eq!(dec.pending(), 0);
    }

    #[test]
    fn valid_crc_with_wrong_shape_is_reported_as_such() {
        let mut p = vec![kind::ACK, 3, 4];
        let crc = crc32c(&p);
        p.extend(crc.to_le_bytes());
        let mut enc = Vec::new();
        cobs_encode(&p, &mut enc);
        let err = decode_frame(&enc, &mut Vec::new()).unwrap_err();
        assert_eq!(
            err,
            FrameError::BadLength {
                kind: kind::ACK,
                len: 3
            }
        );
        assert!(err.crc_was_good());
        p[0] = 0x7F;
        let n = p.len() - 4;
        let crc = crc32c(&p[..n]);
        p[n..].copy_from_slice(&crc.to_le_bytes());
        enc.clear();
        cobs_encode(&p, &mut enc);
        assert!(matches!(
            decode_frame(&enc, &mut Vec::new()),
            Err(FrameError::UnknownType { kind: 0x7F, .. })
        ));
    }

    #[test]
    fn every_frame_round_trips() {
        let id = Identity {
            version: 1,
            firmware: [1, 2, 3],
            serial: Identity::serial_field("SN-42"),
            max_rate_hz: 1000,
            v_min_uv: -2_000_000,
            v_max_uv: 2_000_000,
            y_pm_per_count: 10_000,
        };
        assert_eq!(id.serial_str(), "SN-42");
        assert_eq!(id.min_period_us(), 1000);
        let frames = [
            Frame::Hello { version: 1 },
            Frame::Configure { period_us: 1000 },
            Frame::Start,
            Frame::Stop,
            Frame::SetVoltage {
                seq: u32::MAX,
                v_uv: i32::MIN,
            },
            Frame::Heartbeat { nonce: 0 },
            Frame::Id(id),
            Frame::Ack { of: 0 },
            Frame::Sample(SampleFrame {
                seq: 0,
                t_us: u64::MAX,
                y: 0,
                v_uv: 0,
                status: u16::MAX,
            }),
            Frame::HeartbeatEcho { nonce: 0xDEAD_BEEF },
            Frame::Error {
                code: error_code::WATCHDOG_STOP,
                about: 0,
                detail: 1000,
            },
            Frame::Caps,
            Frame::LoopParam {
                index: 25,
                value: -1.5e-300,
            },
            Frame::LoopStart,
            Frame::LoopAck { next: 7, resend: 1 },
            Frame::LoopStatusQuery,
            Frame::CapsInfo(Capabilities {
                caps: caps::LOOP,
                ring_samples: 8192,
                max_loop_rate_hz: 1000,
                n_params: loop_param::COUNT,
            }),
            Frame::LoopSample(SampleFrame {
                seq: 1,
                t_us: 1000,
                y: -5,
                v_uv: 3,
                status: status::ABOVE_WARN,
            }),
            Frame::LoopSampleEst(
                SampleFrame {
                    seq: 10,
                    t_us: 10_000,
                    y: 5,
                    v_uv: -3,
                    status: status::P_BOUND,
                },
                LoopEstimate {
                    theta: [4.2, 1.45, 1.83, 5.01],
                    trace_p: 1e6,
                },
            ),
            Frame::LoopStatus(LoopStatus {
                state: loop_state::ENDED,
                reason: loop_reason::LINK_LOSS,
                oldest: 4,
                next: 6004,
                link_loss_ms: 0,
            }),
        ];
        let mut scratch = Vec::new();
        for f in frames {
            let p = f.payload();
            assert_eq!(Some(p.len()), Frame::payload_len(f.kind()));
            assert!(p.len() <= MAX_PAYLOAD);
            let w = f.to_wire();
            assert_eq!(w.len(), f.wire_len());
            assert!(w.len() - 1 <= MAX_ENCODED);
            assert_eq!(w.iter().filter(|&&b| b == 0).count(), 1);
            assert_eq!(decode_frame(&w[..w.len() - 1], &mut scratch), Ok(f));
        }
    }

    #[test]
    fn loop_frames_have_the_sizes_of_section_14() {
        // §14.1: payload bytes, and on the wire (COBS + CRC + delimiter) at most 49.
        for (k, len) in [
            (kind::CAPS, 1),
            (kind::LOOP_PARAM, 11),
            (kind::LOOP_START, 1),
            (kind::LOOP_ACK, 6),
            (kind::LOOP_STATUS_QUERY, 1),
            (kind::CAPS_INFO, 15),
            (kind::LOOP_SAMPLE, 23),
            (kind::LOOP_SAMPLE_EST, 43),
            (kind::LOOP_STATUS, 15),
        ] {
            assert_eq!(Frame::payload_len(k), Some(len), "{k:#04x}");
            assert!(kind::is_loop(k));
        }
        assert!(!kind::is_loop(kind::SAMPLE) && !kind::is_loop(kind::HEARTBEAT));
        assert_eq!(MAX_PAYLOAD, 43);
        const { assert!(MAX_PAYLOAD + 4 < MAX_ENCODED) };
        for code in [error_code::BUDGET_STOP, error_code::LINK_LOSS] {
            assert!(error_code::is_fatal(code), "{}", error_code::name(code));
        }
        for code in [error_code::BAD_PARAM, error_code::LOST] {
            assert!(!error_code::is_fatal(code), "{}", error_code::name(code));
        }
    }

    #[test]
    fn the_parameter_table_is_section_14_2() {
        use loop_param::{lookup, Param, TermPart};
        let all: Vec<_> = loop_param::all().collect();
        assert_eq!(all.len(), usize::from(loop_param::COUNT));
        assert_eq!(lookup(0), Some(Param::Key("controller.kind")));
        assert_eq!(lookup(5), Some(Param::Key("controller.link_loss_s")));
        assert_eq!(
            lookup(13),
            Some(Param::Key("controller.reference_model.a2m"))
        );
        assert_eq!(
            lookup(24),
            Some(Param::Key("controller.estimator.theta_max"))
        );
        assert_eq!(
            lookup(28),
            Some(Param::Element("controller.estimator.theta0", 3))
        );
        assert_eq!(
            lookup(32),
            Some(Param::Key("controller.estimator.trace_max"))
        );
        assert_eq!(
            lookup(43),
            Some(Param::Key("controller.pid.derivative_filter_hz"))
        );
        assert_eq!(
            lookup(50),
            Some(Param::Element("controller.fixed_mf.theta", 0))
        );
        assert_eq!(lookup(60), Some(Param::ReferenceTerms));
        assert_eq!(
            lookup(84),
            Some(Param::ReferenceTerm {
                term: 7,
                part: TermPart::Frequency
            })
        );
        assert_eq!(
            lookup(64),
            Some(Param::ReferenceTerm {
                term: 1,
                part: TermPart::Kind
            })
        );
        for gap in [6, 9, 14, 19, 33, 39, 44, 49, 54, 59, 85, u16::MAX] {
            assert_eq!(lookup(gap), None, "index {gap}");
        }
        assert_eq!(loop_param::describe(27), "controller.estimator.theta0[2]");
        assert_eq!(loop_param::describe(7), "index 7 (unknown)");
    }

    use proptest::prelude::*;

    fn sample_frame() -> impl Strategy<Value = SampleFrame> {
        (
            any::<u32>(),
            any::<u64>(),
            any::<i32>(),
            any::<i32>(),
            any::<u16>(),
        )
            .prop_map(|(seq, t_us, y, v_uv, status)| SampleFrame {
                seq,
                t_us,
                y,
                v_uv,
                status,
            })
    }

    /// Every frame of the extension LOOP, with any field values (floats as any bit pattern,
    /// NaNs included).
    fn loop_frame() -> impl Strategy<Value = Frame> {
        prop_oneof![
            Just(Frame::Caps),
            Just(Frame::LoopStart),
            Just(Frame::LoopStatusQuery),
            (any::<u16>(), any::<u64>()).prop_map(|(index, bits)| Frame::LoopParam {
                index,
                value: f64::from_bits(bits)
            }),
            (any::<u32>(), any::<u8>()).prop_map(|(next, resend)| Frame::LoopAck { next, resend }),
            (any::<u32>(), any::<u32>(), any::<u32>(), any::<u16>()).prop_map(|(c, r, m, n)| {
                Frame::CapsInfo(Capabilities {
                    caps: c,
                    ring_samples: r,
                    max_loop_rate_hz: m,
                    n_params: n,
                })
            }),
            sample_frame().prop_map(Frame::LoopSample),
            (sample_frame(), any::<[u32; 4]>(), any::<u32>()).prop_map(|(s, th, tr)| {
                Frame::LoopSampleEst(
                    s,
                    LoopEstimate {
                        theta: th.map(f32::from_bits),
                        trace_p: f32::from_bits(tr),
                    },
                )
            }),
            (
                any::<u8>(),
                any::<u8>(),
                any::<u32>(),
                any::<u32>(),
                any::<u32>()
            )
                .prop_map(|(state, reason, oldest, next, link_loss_ms)| {
                    Frame::LoopStatus(LoopStatus {
                        state,
                        reason,
                        oldest,
                        next,
                        link_loss_ms,
                    })
                }),
        ]
    }

    proptest! {
        #[test]
        fn loop_frames_round_trip(f in loop_frame()) {
            let wire = f.to_wire();
            prop_assert!(wire.len() - 1 <= MAX_ENCODED);
            prop_assert_eq!(wire.iter().filter(|&&b| b == 0).count(), 1);
            let back = decode_frame(&wire[..wire.len() - 1], &mut Vec::new()).unwrap();
            // Byte-identical again (a NaN is not equal to itself, its bits are).
            prop_assert_eq!(back.to_wire(), wire);
            prop_assert_eq!(back.kind(), f.kind());
            prop_assert_eq!(Some(f.payload().len()), Frame::payload_len(f.kind()));
            if !matches!(f, Frame::LoopParam { value, .. } if value.is_nan())
                && !matches!(f, Frame::LoopSampleEst(..))
            {
                prop_assert_eq!(back, f);
            }
        }

        #[test]
        fn a_loop_frame_one_byte_short_or_long_is_a_length_error(f in loop_frame(), longer: bool) {
            let mut p = f.payload();
            if longer { p.push(0x5A) } else { p.pop(); }
            if p.is_empty() {
                return Ok(());
            }
            prop_assert_eq!(
                Frame::from_payload(&p),
                Err(FrameError::BadLength { kind: f.kind(), len: p.len() })
            );
        }
    }

    fn cal_record() -> impl Strategy<Value = CalRecord> {
        (
            any::<(u32, i32, u32, u16, u32)>(),
            any::<(i32, u32, i32, u32)>(),
        )
            .prop_map(
                |((stamp, y_zero, y_pm, dz, ds), (vz, vn, iz, ina))| CalRecord {
                    stamp,
                    y_zero,
                    y_pm_per_count: y_pm,
                    dac_zero_code: dz,
                    dac_span_uv: ds,
                    vsense_zero: vz,
                    vsense_nv_per_count: vn,
                    isense_zero: iz,
                    isense_na_per_count: ina,
                },
            )
    }

    /// Every frame of the extension CAL, with any field values.
    fn cal_frame() -> impl Strategy<Value = Frame> {
        prop_oneof![
            Just(Frame::CalGet),
            cal_record().prop_map(Frame::CalSet),
            (any::<i32>(), any::<u32>()).prop_map(|(v_uv, ms)| Frame::TestHold { v_uv, ms }),
            any::<u16>().prop_map(|every| Frame::SenseEvery { every }),
            (any::<(u8, u8, u8, u32)>(), cal_record()).prop_map(
                |((source, layout, features, seq), record)| Frame::CalInfo(CalInfo {
                    source,
                    layout,
                    features,
                    seq,
                    record,
                })
            ),
            (any::<(u8, u32, u32, u16)>(), any::<(i32, i32, i32, u8)>()).prop_map(
                |(
                    (origin, seq, elapsed_us, dac_code),
                    (v_cmd_uv, v_sense_uv, i_sense_ua, flags),
                )| {
                    Frame::Sense(Sense {
                        origin,
                        seq,
                        elapsed_us,
                        dac_code,
                        v_cmd_uv,
                        v_sense_uv,
                        i_sense_ua,
                        flags,
                    })
                }
            ),
            any::<(u8, u8, u32)>().prop_map(|(reason, about, elapsed_us)| {
                Frame::HoldEnd(HoldEnd {
                    reason,
                    about,
                    elapsed_us,
                })
            }),
        ]
    }

    proptest! {
        #[test]
        fn cal_frames_round_trip(f in cal_frame()) {
            let wire = f.to_wire();
            prop_assert!(wire.len() - 1 <= MAX_ENCODED);
            prop_assert_eq!(wire.len(), f.wire_len());
            prop_assert_eq!(wire.iter().filter(|&&b| b == 0).count(), 1);
            prop_assert_eq!(decode_frame(&wire[..wire.len() - 1], &mut Vec::new()), Ok(f));
            prop_assert!(kind::is_cal(f.kind()));
        }

        #[test]
        fn a_cal_frame_one_byte_short_or_long_is_a_length_error(f in cal_frame(), longer: bool) {
            let mut p = f.payload();
            if longer { p.push(0xA5) } else { p.pop(); }
            if p.is_empty() {
                return Ok(());
            }
            prop_assert_eq!(
                Frame::from_payload(&p),
                Err(FrameError::BadLength { kind: f.kind(), len: p.len() })
            );
        }

        /// Any record: refused exactly when a field lies outside §15.1's bounds, naming the
        /// first by offset; an accepted one's range contains 0 V and stays within ±1.6 V and
        /// the DAC's reach, and its codes for the range's ends are within the buffered swing.
        #[test]
        fn a_record_is_refused_by_its_first_field_out_of_bounds(r in cal_record(), pick in 0usize..8, inside: bool) {
            let r = if inside {
                // Moved into the bounds, field by field, to reach the accepted side too.
                cal::FIELDS.iter().enumerate().fold(r, |r, (i, f)| {
                    let v = r.values()[i];
                    r.with_value(i, f.min + v.rem_euclid(f.max - f.min + 1))
                })
            } else {
                r.with_value(pick, cal::FIELDS[pick].max + 1)
            };
            let bad = cal::FIELDS.iter().zip(r.values()).find(|(f, v)| *v < f.min || *v > f.max);
            prop_assert_eq!(r.first_out_of_bounds().map(|f| f.offset), bad.map(|(f, _)| f.offset));
            if r.first_out_of_bounds().is_none() {
                let (lo, hi) = r.range_uv((i32::MIN, i32::MAX));
                prop_assert!(lo < 0 && hi > 0 && lo >= -1_600_000 && hi <= 1_600_000);
                prop_assert!(r.code(lo) >= cal::DAC_CODE_MIN && r.code(hi) <= cal::DAC_CODE_MAX);
                prop_assert_eq!(r.code(0), i64::from(r.dac_zero_code));
            }
        }
    }

    #[test]
    fn cal_frames_have_the_sizes_and_offsets_of_section_15() {
        for (k, len) in [
            (kind::CAL_GET, 1),
            (kind::CAL_SET, 35),
            (kind::TEST_HOLD, 9),
            (kind::SENSE_EVERY, 3),
            (kind::CAL_INFO, 42),
            (kind::SENSE, 25),
            (kind::HOLD_END, 7),
        ] {
            assert_eq!(Frame::payload_len(k), Some(len), "{k:#04x}");
        }
        // The record's offsets in CAL_SET are BAD_VALUE's details: each field's bytes there.
        let r = CalRecord::build_default();
        let p = Frame::CalSet(r).payload();
        for (f, v) in cal::FIELDS.iter().zip(r.values()) {
            let at = f.offset as usize;
            let got = if f.name == "dac_zero_code" {
                i64::from(u16_at(&p, at))
            } else {
                i64::from(u32_at(&p, at))
            };
            assert_eq!(got, v, "{}", f.name);
            assert_eq!(cal::field_at(f.offset), f.name);
        }
        // CAL_INFO holds the record 7 bytes further on.
        let info = Frame::CalInfo(CalInfo {
            source: cal::SOURCE_FLASH,
            layout: cal::LAYOUT,
            features: 3,
            seq: 3,
            record: r,
        })
        .payload();
        assert_eq!(&info[8..], &p[1..]);
        assert_eq!(cal::field_at(1), "stamp");
        assert_eq!(cal::field_at(2), "the field at offset 2");
    }

    #[test]
    fn the_build_record_gives_board_h_range_and_codes() {
        // board.h: codes 63 … 4033 around 2048 at 2.859 V over 4096 codes: ±1.3855 V.
        let r = CalRecord::build_default();
        assert_eq!(r.first_out_of_bounds(), None);
        assert_eq!(r.range_uv((i32::MIN, i32::MAX)), (-1_385_526, 1_385_526));
        assert_eq!(r.range_uv((-1_000_000, 1_200_000)), (-1_000_000, 1_200_000));
        // §15.8's example: 1 V at zero 2051 and span 2 991 000 is code 3420.
        let r2 = CalRecord {
            dac_zero_code: 2051,
            dac_span_uv: 2_991_000,
            ..r
        };
        assert_eq!(r2.code(1_000_000), 3420);
        assert_eq!(r2.code(-1_000_000), 2051 - 1369);
        // Halves away from zero: 349 µV is half a code at 2.859 V / 4096.
        let half = 2_859_000 / 8192;
        assert_eq!(r.code(half + 1), 2049);
        assert_eq!(r.code(-(half + 1)), 2047);
        assert_eq!(
            r.with_value(2, 1983)
                .first_out_of_bounds()
                .map(|f| f.offset),
            Some(13)
        );
        assert_eq!(
            r.with_value(7, 5291).first_out_of_bounds().map(|f| f.name),
            Some("isense_na_per_count")
        );
    }
}
