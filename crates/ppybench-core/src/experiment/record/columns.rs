//! The log's columns as a table: [`LOG_COLUMNS`] gives each column's name, unit, meaning, number
//! format, whether the reader requires it, and where its value lives in a [`Record`]. The table,
//! like [`Record`] and its fast paths, is made from the one declaration of the columns,
//! [`log_record_fields`](crate::log_record_fields).
//!
//! Derived from the table: the column row ([`COLUMNS`]), the reader's map from column names
//! to record fields (old logs with other orders, extra columns or without the optional
//! columns still read), the rounding a value gets in the log ([`Record::rounded`]), the exact
//! row writer for values the fast digit forms cannot hold, and the room a row needs
//! ([`ROW_MAX`]).
//!
//! The hot paths — the row writer ([`super::put_row`]), [`Record::from_cells`] which the
//! reader's parser for a log with exactly the standard columns fills — are made from the same
//! declaration straight-line, with no dispatch per cell. Tests check that they agree with the
//! table byte for byte and bit for bit (here and in the reader's tests).

use super::format::{round_like_log, round_sig_like_log, Cursor, NumWriter, NUM_MAX};
use super::{Record, EST_SIG_DIGITS, MM_DECIMALS, T_DECIMALS, V_DECIMALS};

/// How a column's values are written (and so rounded).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// Fixed point with this many decimals (`-12.30000`); `NaN`, `inf`, `-inf`.
    Decimals(u32),
    /// This many significant digits, trailing zeros dropped (`0.00123457`, `4`, `1.234e-5`).
    SigDigits(u32),
    /// An unsigned integer (the flags).
    Integer,
}

impl Format {
    /// The `f64` that the text of `x` in this format reads back as, bit for bit. An
    /// `Integer` column holds a `u32`, exact as an `f64`: unchanged.
    #[inline]
    pub fn round(self, x: f64) -> f64 {
        match self {
            Format::Decimals(d) => round_like_log(x, d),
            Format::SigDigits(s) => round_sig_like_log(x, s),
            Format::Integer => x,
        }
    }

    /// Append `x` in this format to `out` (an `Integer` column's value is a `u32`).
    pub fn write(self, nw: &mut NumWriter, out: &mut Vec<u8>, x: f64) {
        match self {
            Format::Decimals(d) => nw.fixed(out, x, d),
            Format::SigDigits(s) => nw.sig(out, x, s),
            Format::Integer => nw.uint(out, x as u64),
        }
    }
}

/// One column of the log.
#[derive(Debug, Clone, Copy)]
pub struct Column {
    /// Its name in the column row.
    pub name: &'static str,
    /// Unit of its values (empty: none, or a bit field).
    pub unit: &'static str,
    /// What it holds.
    pub description: &'static str,
    /// How its values are written.
    pub format: Format,
    /// A log without this column is refused; without an optional one the reader gives NaN.
    pub required: bool,
    /// Its value in a record (the flags as an exact `f64`).
    pub get: fn(&Record) -> f64,
    /// Store a value read from the log into a record.
    pub set: fn(&mut Record, f64),
}

pub(super) const FIXED_T: Format = Format::Decimals(T_DECIMALS);
pub(super) const FIXED_MM: Format = Format::Decimals(MM_DECIMALS);
pub(super) const FIXED_V: Format = Format::Decimals(V_DECIMALS);
pub(super) const SIG_EST: Format = Format::SigDigits(EST_SIG_DIGITS);
pub(super) const INTEGER: Format = Format::Integer;

/// How many columns a field of this type fills: one per number.
pub trait Width {
    /// Columns a field of this type fills.
    const WIDTH: usize;
}

impl Width for f64 {
    const WIDTH: usize = 1;
}

impl Width for u32 {
    const WIDTH: usize = 1;
}

/// An array field fills a column per element, each column naming its index.
impl<const N: usize> Width for [f64; N] {
    const WIDTH: usize = N;
}

/// One cell's value: an `f64`, or the flags' `u32` (exact as an `f64`).
pub trait CellValue: Copy {
    /// The value as a cell.
    fn get(self) -> f64;
    /// Store a cell's value.
    fn set(&mut self, v: f64);
    /// Append the value in `format` at the cursor.
    fn put(self, c: &mut Cursor, format: Format);
}

impl CellValue for f64 {
    #[inline(always)]
    fn get(self) -> f64 {
        self
    }
    #[inline(always)]
    fn set(&mut self, v: f64) {
        *self = v;
    }
    #[inline(always)]
    fn put(self, c: &mut Cursor, format: Format) {
        match format {
            Format::Decimals(d) => c.fixed(self, d),
            Format::SigDigits(s) => c.sig(self, s),
            Format::Integer => c.uint(self as u64),
        }
    }
}

impl CellValue for u32 {
    #[inline(always)]
    fn get(self) -> f64 {
        f64::from(self)
    }
    #[inline(always)]
    fn set(&mut self, v: f64) {
        *self = v as u32;
    }
    #[inline(always)]
    fn put(self, c: &mut Cursor, format: Format) {
        match format {
            Format::Integer => c.uint(u64::from(self)),
            other => f64::from(self).put(c, other),
        }
    }
}

/// `required` or `optional` in the declaration.
macro_rules! required {
    (required) => {
        true
    };
    (optional) => {
        false
    };
}

/// [`LOG_COLUMNS`] and [`N_COLUMNS`] from [`log_record_fields`](crate::log_record_fields).
macro_rules! define_columns {
    ($(
        $(#[$doc:meta])*
        $field:ident $(as $wire:literal)?: $ty:ty {
            $( $col:ident $([$i:literal])? ($unit:literal, $format:expr, $req:ident) $desc:literal; )+
        }
    )+) => {
        /// The columns, in the order the writer writes them.
        pub const LOG_COLUMNS: [Column; N_COLUMNS] = [
            $($(
                Column {
                    name: stringify!($col),
                    unit: $unit,
                    description: $desc,
                    format: $format,
                    required: required!($req),
                    get: |r| CellValue::get(r.$field $([$i])?),
                    set: |r, v| CellValue::set(&mut r.$field $([$i])?, v),
                },
            )+)+
        ];

        /// Number of columns.
        pub const N_COLUMNS: usize = [$($(stringify!($col)),+),+].len();
    };
}

crate::log_record_fields!(define_columns);

/// The flags' place: the last column, the only integer one. The reader's straight-line parser
/// reads the numbers, then the flags; keep the integer column last.
pub const FLAGS_COLUMN: usize = N_COLUMNS - 1;

const _: () = {
    let mut i = 0;
    while i < N_COLUMNS {
        let integer = matches!(LOG_COLUMNS[i].format, Format::Integer);
        assert!(
            integer == (i == FLAGS_COLUMN),
            "the integer column (the flags) is the last column, and the only one"
        );
        i += 1;
    }
};

/// The column row: the names of [`LOG_COLUMNS`] joined by `,`.
pub const COLUMNS: &str = match std::str::from_utf8(&COLUMN_ROW) {
    Ok(s) => s,
    Err(_) => panic!("column names must be UTF-8"),
};

const COLUMN_ROW: [u8; column_row_len()] = column_row();

const fn column_row_len() -> usize {
    let mut n = N_COLUMNS - 1;
    let mut i = 0;
    while i < N_COLUMNS {
        n += LOG_COLUMNS[i].name.len();
        i += 1;
    }
    n
}

const fn column_row() -> [u8; column_row_len()] {
    let mut out = [0u8; column_row_len()];
    let mut pos = 0;
    let mut i = 0;
    while i < N_COLUMNS {
        if i > 0 {
            out[pos] = b',';
            pos += 1;
        }
        let name = LOG_COLUMNS[i].name.as_bytes();
        assert!(!name.is_empty(), "a column needs a name");
        let mut j = 0;
        while j < name.len() {
            // The pandas-readable shape: no separator, comment mark or line break in a name.
            assert!(
                !matches!(name[j], b',' | b'#' | b'\r' | b'\n' | b' '),
                "a column name is a plain word"
            );
            out[pos] = name[j];
            pos += 1;
            j += 1;
        }
        i += 1;
    }
    out
}

/// Room for one row on the fast path: a number per column (each with its separator or the
/// newline), and the junk of the last 8-byte store.
pub const ROW_MAX: usize = (N_COLUMNS + 1) * NUM_MAX;

/// Longest exact shortest form of an `f64` (`-2.2250738585072014e-308`).
const EXACT_MAX: usize = 24;

// A row in the exact forms fits in the writer's ROW_MAX margin past its chunk.
const _: () = assert!(N_COLUMNS * (EXACT_MAX + 1) <= ROW_MAX);

/// The column at `name`'s place in [`LOG_COLUMNS`], if this version knows it.
pub fn column_index(name: &str) -> Option<usize> {
    LOG_COLUMNS.iter().position(|c| c.name == name)
}

/// Append `rec` as one row (with its newline) to `out`, column by column from the table: the
/// path for a row with a value too large (or small) for the fast digit forms.
#[cold]
pub fn write_row_exact(rec: &Record, out: &mut Vec<u8>) {
    let mut nw = NumWriter::new();
    for (i, col) in LOG_COLUMNS.iter().enumerate() {
        if i > 0 {
            out.push(b',');
        }
        col.format.write(&mut nw, out, (col.get)(rec));
    }
    out.push(b'\n');
}

impl Record {
    /// The record exactly as the log reader (`ppybench::experiment::log::LogReader`) will read it back (bit for bit): feed
    /// metrics with this so a live run and a replay of its log compute the same numbers.
    pub fn rounded(&self) -> Record {
        let mut out = *self;
        for col in &LOG_COLUMNS {
            (col.set)(&mut out, col.format.round((col.get)(self)));
        }
        out
    }
}

/// xorshift: a dependency-free deterministic stream.
fn next(state: &mut u64) -> u64 {
    *state ^= *state << 13;
    *state ^= *state >> 7;
    *state ^= *state << 17;
    *state
}

/// A value of one of the kinds a log meets: a run's, exact ties of the rounding, tiny,
/// huge (the exact forms), non-finite, zeros, any bit pattern.
fn value(s: &mut u64) -> f64 {
    let r = next(s);
    let sign = if r & 1 != 0 { -1.0 } else { 1.0 };
    let mant = (next(s) >> 11) as f64 / (1u64 << 53) as f64;
    match (r >> 1) % 16 {
        0..=5 => sign * mant * 3.0,
        6 => sign * ((r >> 8) % 2_000_000) as f64 * 1e-5 + 5e-6,
        7 => sign * mant * 10f64.powi(((r >> 8) % 30) as i32 - 12),
        8 => sign * 1e4 * mant + 14_000.0,
        9 => [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 0.0, -0.0][(r >> 8) as usize % 5],
        10 => sign * mant * 1e300,
        11 => f64::from_bits(next(s)),
        _ => sign * ((r >> 8) % 1000) as f64,
    }
}

/// Records whose every column takes values of every kind (a run's, exact ties of the
/// rounding, tiny, huge, non-finite, any bit pattern): test vectors for the text form, here so
/// that the log reader's tests at the edge use the same ones.
pub fn awkward_records(n: usize) -> Vec<Record> {
    let mut s = 0x2545_f491_4f6c_dd1du64;
    (0..n)
        .map(|_| {
            let mut v = [0.0; N_COLUMNS];
            for (col, x) in LOG_COLUMNS.iter().zip(&mut v) {
                *x = match col.format {
                    Format::Integer => match next(&mut s) % 4 {
                        0 => u32::MAX as f64,
                        1 => 0.0,
                        _ => (next(&mut s) % 300) as f64,
                    },
                    _ => value(&mut s),
                };
            }
            Record::from_cells(&v)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::super::{put_row, put_row_scalar};
    use super::*;

    fn bits(r: &Record) -> Vec<u64> {
        LOG_COLUMNS.iter().map(|c| (c.get)(r).to_bits()).collect()
    }

    #[test]
    fn the_column_row_is_the_names_joined() {
        let names: Vec<&str> = LOG_COLUMNS.iter().map(|c| c.name).collect();
        assert_eq!(COLUMNS, names.join(","));
        for (i, name) in names.iter().enumerate() {
            assert_eq!(column_index(name), Some(i), "{name} twice");
        }
        assert_eq!(column_index("comment"), None);
    }

    #[test]
    fn get_and_set_address_one_field_each() {
        for (i, col) in LOG_COLUMNS.iter().enumerate() {
            let mut r = Record::default();
            (col.set)(&mut r, 7.0);
            assert_eq!((col.get)(&r), 7.0, "{}", col.name);
            for (j, other) in LOG_COLUMNS.iter().enumerate() {
                if j != i {
                    assert_eq!(
                        (other.get)(&r),
                        0.0,
                        "{} also sets {}",
                        col.name,
                        other.name
                    );
                }
            }
        }
    }

    #[test]
    fn cells_agree_with_the_table() {
        for rec in awkward_records(2_000) {
            let cells: Vec<f64> = LOG_COLUMNS.iter().map(|c| (c.get)(&rec)).collect();
            assert_eq!(
                rec.to_cells().map(f64::to_bits).to_vec(),
                cells.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
            );
            let built = Record::from_cells(&cells.try_into().unwrap());
            assert_eq!(bits(&built), bits(&rec));
        }
    }

    /// Every field is some column's: a record whose every cell is 1 has no field left at its
    /// default.
    #[test]
    fn the_columns_cover_every_field() {
        let rec = Record::from_cells(&[1.0; N_COLUMNS]);
        let shown = format!("{rec:?}");
        assert!(!shown.contains("0.0") && !shown.contains(": 0"), "{shown}");
    }

    /// The straight-line row writer writes what the table says, byte for byte.
    #[test]
    fn the_fast_row_writer_agrees_with_the_table() {
        let mut fast_rows = 0;
        for rec in awkward_records(200_000) {
            let mut table = Vec::new();
            write_row_exact(&rec, &mut table);
            let mut buf = [0u8; ROW_MAX];
            if let Some(n) = put_row(&mut buf, 0, &rec) {
                assert_eq!(
                    String::from_utf8_lossy(&buf[..n]),
                    String::from_utf8_lossy(&table),
                    "{rec:?}"
                );
                fast_rows += 1;
            }
            // The scalar path too, where put_row took the AVX2 lanes.
            let mut buf = [0u8; ROW_MAX];
            if let Some(n) = put_row_scalar(&mut buf, 0, &rec) {
                assert_eq!(buf[..n], table[..], "{rec:?}");
            }
            let mut row = Vec::new();
            rec.write_row(&mut row);
            assert_eq!(row, table);
            assert!(table.len() <= ROW_MAX);
        }
        // Both kinds of row were met.
        assert!(
            (1_000..199_000).contains(&fast_rows),
            "{fast_rows} fast rows"
        );
    }

    /// `rounded` is what the text of each column parses back to.
    #[test]
    fn rounded_is_what_the_row_reads_back_as() {
        for rec in awkward_records(20_000) {
            let mut row = Vec::new();
            rec.write_row(&mut row);
            let text = std::str::from_utf8(&row).unwrap().trim_end();
            let back: Vec<f64> = text.split(',').map(|c| c.parse().unwrap()).collect();
            let want = rec.rounded();
            for ((col, b), w) in LOG_COLUMNS.iter().zip(back).zip(bits(&want)) {
                let ok = b.to_bits() == w || (b.is_nan() && f64::from_bits(w).is_nan());
                assert!(ok, "{}: {text}", col.name);
            }
        }
    }
}
