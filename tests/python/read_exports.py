"""What pandas and polars users do with ppybench's files, checked (run by tests/integration/log_zstd.rs and
tests/integration/export.rs when pandas is installed; each check that needs another package says so and
is skipped without it).

    python3 read_exports.py log RUN.csv.zst RUN.csv
        pandas reads the compressed log as it is (zstd inferred from the name) and gets the
        plain log's frame.
    python3 read_exports.py parquet EXPORT.parquet EXPORT.csv
        pandas (pyarrow) and polars read the Parquet export: typed columns, the metadata under
        the key "ppybench", the same values as the CSV export, which reads with no options.
"""

import json
import sys

import pandas as pd


def check_log(packed, plain):
    a = pd.read_csv(packed, comment="#")
    b = pd.read_csv(plain, comment="#")
    assert list(a.columns) == list(b.columns), (a.columns, b.columns)
    pd.testing.assert_frame_equal(a, b)
    assert a["flags"].dtype.kind in "iu", a["flags"].dtype
    print(f"pandas: {len(a)} rows, {len(a.columns)} columns from {packed}")


def check_parquet(parquet, csv):
    plain = pd.read_csv(csv)
    try:
        import pyarrow.parquet as pq
    except ImportError:
        print("skipped: pyarrow not installed (pandas needs it for Parquet)")
        return
    frame = pd.read_parquet(parquet)
    assert list(frame.columns) == list(plain.columns), (frame.columns, plain.columns)
    assert str(frame["flags"].dtype) == "uint32", frame["flags"].dtype
    assert all(str(frame[c].dtype) == "float64" for c in frame.columns if c != "flags")
    pd.testing.assert_frame_equal(frame, plain, check_dtype=False)
    meta = json.loads(pq.read_metadata(parquet).metadata[b"ppybench"])
    assert meta["export"]["rows"] == len(frame), meta["export"]
    assert meta["columns"][0] == {
        "name": "t_s",
        "unit": "s",
        "description": meta["columns"][0]["description"],
        "type": "float64",
    }
    assert meta["header"]["profile_toml"].startswith("name = "), meta["header"]
    print(f"pandas: {len(frame)} rows, metadata of profile {meta['header']['profile']}")
    try:
        import polars as pl
    except ImportError:
        print("skipped: polars not installed")
        return
    frame_pl = pl.read_parquet(parquet)
    assert frame_pl.schema["flags"] == pl.UInt32, frame_pl.schema
    assert frame_pl.schema["t_s"] == pl.Float64, frame_pl.schema
    assert frame_pl.shape == frame.shape, (frame_pl.shape, frame.shape)
    assert frame_pl["v_V"].to_list() == frame["v_V"].to_list()
    kv = pl.read_parquet_metadata(parquet)
    assert json.loads(kv["ppybench"])["export"]["rows"] == len(frame)
    print(f"polars: {frame_pl.shape[0]} rows, {frame_pl.shape[1]} typed columns")


if __name__ == "__main__":
    what, a, b = sys.argv[1:4]
    {"log": check_log, "parquet": check_parquet}[what](a, b)
