//! `ppybench export`: CSV with the column row on line 1 and a metadata sidecar, Parquet with
//! typed columns and key-value metadata, thinning and time ranges, no overwriting without
//! `--force`; pandas and polars read the files (when installed).

use crate::common;

use std::path::Path;
use std::process::Command;

use common::{assert_has, json, ppybench, record_log, records, run_ok, stderr, stdout, Scratch};
use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::record::RowAccessor;
use ppybench::experiment::log::{Record, COLUMNS};

fn export(args: &[&str]) -> std::process::Output {
    ppybench().arg("export").args(args).output().unwrap()
}

fn bits(x: f64) -> u64 {
    if x.is_nan() { f64::NAN } else { x }.to_bits()
}

#[test]
fn csv_export_has_the_column_row_first_and_a_metadata_sidecar() {
    let dir = Scratch::new("export-csv");
    let log = record_log(&dir, "run.csv.zst", "30s");
    let out = dir.path("out/run.csv");
    let o = export(&[
        log.to_str().unwrap(),
        "--to",
        "csv",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_has(&stdout(&o), "30000 of 30000 rows");
    let text = std::fs::read_to_string(&out).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some(COLUMNS));
    assert!(!text.contains('#'));
    // The rows are the log's rows, as the log writes them.
    let recs = records(&log);
    let mut want = Vec::new();
    for r in &recs {
        r.write_row(&mut want);
    }
    assert_eq!(text.split_once('\n').unwrap().1.as_bytes(), &want[..]);

    let meta = json(&dir.path("out/run.meta.json"));
    assert_eq!(meta["header"]["profile"], "batch-one");
    assert_eq!(meta["header"]["sample_rate_hz"], 1000.0);
    assert!(meta["header"]["profile_toml"]
        .as_str()
        .unwrap()
        .contains("[controller.estimator]"));
    assert_eq!(meta["footer"]["stop_reason"], "completed");
    assert_eq!(meta["footer"]["summary"]["samples"], 30000);
    assert_eq!(meta["columns"][5]["name"], "v_V");
    assert_eq!(meta["columns"][5]["unit"], "V");
    assert_eq!(meta["export"]["rows"], 30000);
    assert_eq!(meta["export"]["thin"], "all");

    // Written again only with --force; the refusal names the file and leaves it as it was.
    let o = export(&[
        log.to_str().unwrap(),
        "--to",
        "csv",
        "--out",
        out.to_str().unwrap(),
        "--decimate",
        "2",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert_has(&stderr(&o), "--force");
    assert_has(&stderr(&o), out.to_str().unwrap());
    assert_eq!(std::fs::read_to_string(&out).unwrap(), text);
    // The sidecar is guarded too.
    std::fs::remove_file(&out).unwrap();
    let o = export(&[
        log.to_str().unwrap(),
        "--to",
        "csv",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert_has(&stderr(&o), "run.meta.json exists");
    // No partial file is left beside it.
    let left: Vec<_> = std::fs::read_dir(dir.path("out")).unwrap().collect();
    assert_eq!(left.len(), 1, "{left:?}");
}

#[test]
fn thinning_and_ranges_pick_the_rows_they_say() {
    let dir = Scratch::new("export-thin");
    let log = record_log(&dir, "run.csv", "20s");
    let recs = records(&log);
    let rows_of = |args: &[&str], name: &str| -> Vec<String> {
        let out = dir.path(name);
        let mut all = vec![
            log.to_str().unwrap(),
            "--to",
            "csv",
            "--out",
            out.to_str().unwrap(),
        ];
        all.extend_from_slice(args);
        let o = export(&all);
        assert!(o.status.success(), "{args:?}: {}", stderr(&o));
        let text = std::fs::read_to_string(&out).unwrap();
        text.lines().skip(1).map(str::to_string).collect()
    };
    let row = |r: &Record| {
        let mut v = Vec::new();
        r.write_row(&mut v);
        String::from_utf8(v).unwrap().trim_end().to_string()
    };
    let dec = rows_of(&["--decimate", "7"], "dec.csv");
    let want: Vec<String> = recs.iter().step_by(7).map(row).collect();
    assert_eq!(dec, want);

    // 5 s .. 6 s, one row per 10 ms: 100 rows, 5.000, 5.010, …
    let every = rows_of(
        &["--start", "5s", "--end", "6s", "--every", "10ms"],
        "every.csv",
    );
    assert_eq!(every.len(), 100);
    assert!(every[0].starts_with("5.000000,"), "{}", every[0]);
    assert!(every[1].starts_with("5.010000,"), "{}", every[1]);
    assert!(every[99].starts_with("5.990000,"), "{}", every[99]);
    let range = rows_of(&["--start", "19.5s"], "tail.csv");
    assert_eq!(range.len(), 500);
    // A range past the log's end: the columns only, and a warning that says what the log holds.
    let past = dir.path("past.csv");
    let o = export(&[
        log.to_str().unwrap(),
        "--to",
        "csv",
        "--out",
        past.to_str().unwrap(),
        "--start",
        "1h",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_has(
        &stderr(&o),
        "warning: no row is in the range --start 3600 s: the log's rows are from 0 s to 19.999 s",
    );
    assert_eq!(std::fs::read_to_string(&past).unwrap().lines().count(), 1);
    // A range that holds rows says nothing of the kind.
    let o = export(&[
        log.to_str().unwrap(),
        "--to",
        "csv",
        "--out",
        dir.path("w.csv").to_str().unwrap(),
        "--end",
        "1s",
    ]);
    assert!(
        o.status.success() && !stderr(&o).contains("no row is in"),
        "{}",
        stderr(&o)
    );

    for (args, want) in [
        (&["--decimate", "0"][..], "--decimate 0"),
        (&["--start", "2s", "--end", "1s"][..], "the range is empty"),
        (
            &["--decimate", "2", "--every", "1s"][..],
            "cannot be used with",
        ),
    ] {
        let mut all = vec![log.to_str().unwrap(), "--to", "csv"];
        all.extend_from_slice(args);
        let o = export(&all);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        assert_has(&stderr(&o), want);
    }
}

#[test]
fn parquet_export_has_typed_columns_and_the_metadata() {
    let dir = Scratch::new("export-parquet");
    let log = record_log(&dir, "run.csv.zst", "20s");
    let o = export(&[log.to_str().unwrap(), "--to", "parquet", "--every", "2ms"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let pq = dir.path("run.parquet");
    let reader = SerializedFileReader::try_from(pq.as_path()).unwrap();
    let meta = reader.metadata().file_metadata();
    assert_eq!(meta.num_rows(), 10_000);
    let schema = meta.schema_descr();
    let names: Vec<String> = (0..schema.num_columns())
        .map(|i| schema.column(i).name().to_string())
        .collect();
    assert_eq!(names.join(","), COLUMNS);
    assert_eq!(
        schema.column(0).physical_type(),
        parquet::basic::Type::DOUBLE
    );
    assert_eq!(
        schema.column(11).physical_type(),
        parquet::basic::Type::INT32
    );
    let kv = meta.key_value_metadata().unwrap();
    let doc = kv.iter().find(|k| k.key == "ppybench").unwrap();
    let doc: serde_json::Value = serde_json::from_str(doc.value.as_deref().unwrap()).unwrap();
    assert_eq!(doc["export"]["every_s"], 0.002);
    assert_eq!(doc["export"]["rows_in_log"], 20_000);
    assert_eq!(doc["footer"]["summary"]["samples"], 20_000);

    // The values are the log's, bit for bit.
    let recs = records(&log);
    let mut n = 0;
    for (row, rec) in reader
        .get_row_iter(None)
        .unwrap()
        .zip(recs.iter().step_by(2))
    {
        let row = row.unwrap();
        assert_eq!(row.get_double(0).unwrap().to_bits(), rec.t_s.to_bits());
        assert_eq!(bits(row.get_double(3).unwrap()), bits(rec.y_mm));
        assert_eq!(row.get_double(6).unwrap().to_bits(), rec.theta[0].to_bits());
        assert_eq!(row.get_uint(11).unwrap(), rec.flags);
        n += 1;
    }
    assert_eq!(n, 10_000);

    // pandas (with pyarrow) and polars, where installed.
    let csv = dir.path("same.csv");
    run_ok(
        ppybench()
            .args([
                "export",
                log.to_str().unwrap(),
                "--to",
                "csv",
                "--every",
                "2ms",
                "--out",
            ])
            .arg(&csv),
    );
    let pandas = Command::new("python3")
        .args(["-c", "import pandas"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !pandas {
        common::skip::skip(
            "export pandas/polars read-back",
            "pandas is not installed for python3",
            common::skip::Need::Provided,
        );
        return;
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/read_exports.py");
    let o = Command::new("python3")
        .arg(&script)
        .arg("parquet")
        .arg(&pq)
        .arg(&csv)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}{}", stdout(&o), stderr(&o));
    eprintln!("{}", stdout(&o));
}
