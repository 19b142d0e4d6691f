//! The extension CAL (docs/protocol.md §15) at the edge: the record's JSON form (the log
//! header's `calibration` line, `ppybench calibrate`'s record file, the emulator's store) and
//! the emulated board's analog side — its true DAC, sensor and output-sense channel, which a
//! calibration has to find.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde_json::{json, Value};

use super::device::{CalStore, OutputReading};
use super::protocol::{cal, CalInfo, CalRecord};

/// The log header's key for the device's calibration record.
pub const HEADER_KEY: &str = "calibration";

/// Where the record came from, as a word.
pub fn source_name(source: u8) -> String {
    match source {
        cal::SOURCE_BUILD => "build".into(),
        cal::SOURCE_FLASH => "flash".into(),
        other => format!("{other:#04x}"),
    }
}

/// CAL_INFO as one JSON object: `{"source":"flash","seq":3,"layout":1,"voltage_sense":true,
/// "current_sense":true,"record":{…}}`.
pub fn info_json(info: &CalInfo) -> Value {
    json!({
        "source": source_name(info.source),
        "seq": info.seq,
        "layout": info.layout,
        "voltage_sense": info.features & cal::FEATURE_VOLTAGE != 0,
        "current_sense": info.features & cal::FEATURE_CURRENT != 0,
        "record": info.record,
    })
}

/// The record from a JSON object holding every field of §15.1 (and nothing else), each within
/// its type; `what` names the file for the error.
pub fn record_from_json(v: &Value, what: &str) -> Result<CalRecord> {
    crate::json::from_value(v).map_err(|e| {
        anyhow::anyhow!(
            "{what}: not a calibration record (the fields {} with whole numbers): {e}",
            record_field_names().join(", ")
        )
    })
}

fn record_field_names() -> Vec<&'static str> {
    std::iter::once("stamp")
        .chain(cal::FIELDS.iter().map(|f| f.name))
        .collect()
}

/// The first field of `r` out of its bounds, as an error naming it.
pub fn check_bounds(r: &CalRecord, what: &str) -> Result<()> {
    if let Some(f) = r.first_out_of_bounds() {
        let v = r.values()[cal::FIELDS.iter().position(|g| g == f).unwrap_or(0)];
        bail!(
            "{what}: {} = {v} is outside {} … {} (docs/protocol.md §15.1)",
            f.name,
            f.min,
            f.max
        );
    }
    Ok(())
}

/// The emulated board's build record: board.h's values at the emulator's scale.
pub fn build_record(y_pm_per_count: u32) -> CalRecord {
    CalRecord {
        y_pm_per_count,
        ..CalRecord::build_default()
    }
}

const STORE_FORMAT: &str = "ppybench emulated calibration store";

/// The emulator's "flash": one JSON file holding the newest record. Written whole (a
/// temporary beside it, renamed over it), so a crash leaves the old record or the new one.
pub struct FileStore {
    pub path: Option<PathBuf>,
}

impl CalStore for FileStore {
    fn store(&mut self, info: &CalInfo) -> Result<(), String> {
        let Some(path) = &self.path else {
            return Ok(()); // held in memory only
        };
        let text = json!({
            "format": STORE_FORMAT,
            "seq": info.seq,
            "record": info.record,
        })
        .to_string();
        write_whole(path, &(text + "\n")).map_err(|e| format!("{e:#}"))
    }
}

fn write_whole(path: &Path, text: &str) -> Result<()> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.partial-{}", std::process::id()));
    std::fs::write(&tmp, text).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| {
        let _ = std::fs::remove_file(&tmp);
        format!("cannot replace {}", path.display())
    })
}

/// What the emulated board boots with: the stored record if `path` holds one within the bounds,
/// else the build's (`Ok` with a note saying why). A file that exists but is not a store is an
/// error: the emulator would otherwise write over somebody's file.
pub fn boot_info(path: Option<&Path>, build: CalRecord) -> Result<(CalInfo, Option<String>)> {
    let features = cal::FEATURE_VOLTAGE | cal::FEATURE_CURRENT;
    let built = CalInfo {
        source: cal::SOURCE_BUILD,
        layout: cal::LAYOUT,
        features,
        seq: 0,
        record: build,
    };
    let Some(path) = path else {
        return Ok((built, None));
    };
    let text = match ppybench_core::config::read_text(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok((built, None)),
        Err(e) => bail!("--cal-file {}: cannot read it: {e}", path.display()),
    };
    let what = format!("--cal-file {}", path.display());
    let v: Value = serde_json::from_str(text.trim()).map_err(|e| {
        anyhow::anyhow!("{what}: not an emulated calibration store ({e}); give a new file")
    })?;
    if v.get("format").and_then(Value::as_str) != Some(STORE_FORMAT) {
        bail!("{what}: not an emulated calibration store (no \"format\": \"{STORE_FORMAT}\"); give a new file");
    }
    let seq = v
        .get("seq")
        .and_then(Value::as_u64)
        .and_then(|s| u32::try_from(s).ok())
        .filter(|&s| s > 0)
        .with_context(|| format!("{what}: \"seq\" must be a whole number 1 … 4294967295"))?;
    let record = record_from_json(v.get("record").unwrap_or(&Value::Null), &what)?;
    if let Err(e) = check_bounds(&record, &what) {
        // A board ignores a stored record out of bounds and boots with its build's values.
        return Ok((built, Some(format!("{e:#}; the build's values apply"))));
    }
    Ok((
        CalInfo {
            source: cal::SOURCE_FLASH,
            seq,
            record,
            ..built
        },
        None,
    ))
}

/// The emulated board's analog side: its true values (`truth`, in the record's units) and a
/// little noise on the sense channel.
pub struct Analog {
    pub truth: CalRecord,
    rng: StdRng,
}

/// Noise of the sense channel's raw reading, counts (standard deviation; a 16-conversion sum).
const SENSE_NOISE_COUNTS: f64 = 2.0;

impl Analog {
    pub fn new(truth: CalRecord, seed: u64) -> Analog {
        Analog {
            truth,
            rng: StdRng::seed_from_u64(seed ^ 0xCA1),
        }
    }

    /// The voltage the stage really puts out, V, for the command `v_uv` under the record in
    /// effect `rec`: the code the record gives, through the true zero and span.
    pub fn output_v(&self, rec: &CalRecord, v_uv: i32) -> f64 {
        let code = rec.code(v_uv).clamp(0, 4095) as f64;
        (code - f64::from(self.truth.dac_zero_code)) * f64::from(self.truth.dac_span_uv) / 4096.0
            * 1e-6
    }

    /// The sensor's raw reading for a true displacement, counts (`y` is this less `y_zero`).
    pub fn sensor_raw(&self, y_mm: f64) -> f64 {
        y_mm * 1e9 / f64::from(self.truth.y_pm_per_count.max(1)) + f64::from(self.truth.y_zero)
    }

    fn noise(&mut self) -> f64 {
        // The sum of 4 uniforms: near-normal, bounded.
        let s: f64 = (0..4).map(|_| self.rng.random::<f64>() - 0.5).sum();
        s * SENSE_NOISE_COUNTS * 3f64.sqrt()
    }

    /// The sense channel's readings of `volts` at the terminal and `amps` into the actuator
    /// (`None`: no plant to say), as the record in effect `rec` scales them.
    pub fn read(&mut self, rec: &CalRecord, volts: f64, amps: Option<f64>) -> OutputReading {
        let t = self.truth;
        let raw_v = (volts * 1e9 / f64::from(t.vsense_nv_per_count.max(1))
            + f64::from(t.vsense_zero)
            + self.noise())
        .round();
        let v_sense =
            (raw_v - f64::from(rec.vsense_zero)) * f64::from(rec.vsense_nv_per_count) / 1000.0;
        let i_sense = amps.map(|a| {
            let raw_i = (a * 1e9 / f64::from(t.isense_na_per_count.max(1))
                + f64::from(t.isense_zero)
                + self.noise())
            .round();
            (raw_i - f64::from(rec.isense_zero)) * f64::from(rec.isense_na_per_count) / 1000.0
        });
        let clip = |x: f64| {
            x.round()
                .clamp(f64::from(i32::MIN + 1), f64::from(i32::MAX)) as i32
        };
        OutputReading {
            v_sense_uv: clip(v_sense),
            i_sense_ua: i_sense.map_or(cal::NOT_MEASURED, clip),
            flags: 0,
        }
    }
}

/// `--cal-true FIELD=VALUE`: one of the emulated board's true values.
pub fn parse_truth(text: &str) -> Result<(usize, i64), String> {
    let (k, v) = text
        .split_once('=')
        .ok_or_else(|| format!("'{text}': expected FIELD=VALUE, e.g. dac_zero_code=2051"))?;
    let i = cal::FIELDS
        .iter()
        .position(|f| f.name == k.trim())
        .ok_or_else(|| {
            format!(
                "'{}': not a field of the calibration record (one of {})",
                k.trim(),
                cal::FIELDS.map(|f| f.name).join(", ")
            )
        })?;
    let f = cal::FIELDS[i];
    match v.trim().parse::<i64>() {
        Ok(x) if (f.min..=f.max).contains(&x) => Ok((i, x)),
        _ => Err(format!(
            "'{text}': {} must be a whole number {} … {}",
            f.name, f.min, f.max
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scratch::Scratch;

    /// A fresh directory of this test's own (removed when dropped).
    fn scratch(name: &str) -> Scratch {
        Scratch::new(&format!("cal-{name}"))
    }

    #[test]
    fn a_record_survives_its_json_and_the_store_round_trips() {
        let dir = scratch("store");
        let path = dir.join("flash.json");
        let build = build_record(10_000);
        assert_eq!(
            boot_info(Some(&path), build).unwrap().0.source,
            cal::SOURCE_BUILD
        );
        let info = CalInfo {
            source: cal::SOURCE_FLASH,
            layout: cal::LAYOUT,
            features: 3,
            seq: 4,
            record: CalRecord {
                stamp: 7,
                dac_zero_code: 2050,
                ..build
            },
        };
        FileStore {
            path: Some(path.clone()),
        }
        .store(&info)
        .unwrap();
        assert_eq!(boot_info(Some(&path), build).unwrap(), (info, None));
        let v = info_json(&info);
        assert_eq!(record_from_json(&v["record"], "x").unwrap(), info.record);
        assert_eq!(v["source"], "flash");
    }

    #[test]
    fn a_foreign_or_bad_store_is_refused_or_ignored_by_name() {
        let dir = scratch("foreign");
        let path = dir.join("notes.txt");
        std::fs::write(&path, "my notes\n").unwrap();
        let e = boot_info(Some(&path), build_record(10_000)).unwrap_err();
        assert!(
            format!("{e:#}").contains("not an emulated calibration store"),
            "{e:#}"
        );
        let rec = CalRecord {
            dac_span_uv: 1,
            ..build_record(10_000)
        };
        std::fs::write(
            &path,
            json!({"format": STORE_FORMAT, "seq": 2, "record": rec}).to_string(),
        )
        .unwrap();
        let (info, note) = boot_info(Some(&path), build_record(10_000)).unwrap();
        assert_eq!(info.source, cal::SOURCE_BUILD);
        assert!(note.unwrap().contains("dac_span_uv = 1 is outside"));
        assert_eq!(parse_truth("dac_zero_code=2051"), Ok((2, 2051)));
        assert!(parse_truth("dac_zero=1")
            .unwrap_err()
            .contains("not a field"));
        assert!(parse_truth("dac_zero_code=3000")
            .unwrap_err()
            .contains("1984 … 2112"));
    }

    #[test]
    fn the_analog_twin_is_exact_when_calibrated_and_off_by_its_error_when_not() {
        let build = build_record(10_000);
        let mut a = Analog::new(build, 1);
        assert!((a.output_v(&build, 1_000_000) - 1.000_232).abs() < 1e-5);
        let r = a.read(&build, 1.0, Some(0.01));
        assert!((f64::from(r.v_sense_uv) - 1e6).abs() < 500.0, "{r:?}");
        assert!((f64::from(r.i_sense_ua) - 1e4).abs() < 50.0, "{r:?}");
        let off = Analog::new(
            CalRecord {
                dac_zero_code: 2058,
                ..build
            },
            1,
        );
        // 10 codes of 698 µV: the zero the host sends comes out 7.0 mV low.
        assert!((off.output_v(&build, 0) + 0.006_980).abs() < 1e-5);
    }

    use proptest::prelude::*;

    proptest! {
        /// Any file in the store's place: a clear error or a record within the bounds, never a
        /// panic; anything `--cal-true` is given: a field within its bounds or an error.
        #[test]
        fn any_store_file_or_truth_is_read_or_refused(bytes in proptest::collection::vec(any::<u8>(), 0..300), text in ".{0,40}") {
            let dir = scratch(&format!("prop-{}", bytes.len()));
            let path = dir.join("store.json");
            std::fs::write(&path, &bytes).unwrap();
            if let Ok((info, _)) = boot_info(Some(&path), build_record(10_000)) {
                prop_assert!(info.record.first_out_of_bounds().is_none());
            }
            if let Ok((i, v)) = parse_truth(&text) {
                let f = cal::FIELDS[i];
                prop_assert!((f.min..=f.max).contains(&v));
            }
        }

        /// A store written from any record within the bounds reads back the same.
        #[test]
        fn a_stored_record_reads_back(seq in 1u32.., stamp: u32, picks in proptest::collection::vec(0.0f64..1.0, 8)) {
            let record = cal::FIELDS.iter().enumerate().fold(
                CalRecord { stamp, ..build_record(10_000) },
                |r, (i, f)| r.with_value(i, f.min + ((f.max - f.min) as f64 * picks[i]) as i64),
            );
            let dir = scratch(&format!("prop-rt-{seq}"));
            let path = dir.join("store.json");
            let info = CalInfo { source: cal::SOURCE_FLASH, layout: cal::LAYOUT, features: 3, seq, record };
            FileStore { path: Some(path.clone()) }.store(&info).unwrap();
            prop_assert_eq!(boot_info(Some(&path), build_record(10_000)).unwrap(), (info, None));
        }
    }
}
