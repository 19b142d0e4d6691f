//! Sweeps (`ppybench sweep`): a grid of runs over seeds, controllers and profile keys, and the
//! spread of their results. This module is the pure part; running the points and reading or
//! writing files is `commands::sweep`'s. One file per concern, each importing only those
//! above it in this list:
//!
//! - `args`: the command line's values — `--seeds`, `--controllers`, `--vary` parsed, the
//!   forms their errors and help name, the grid's size limit ([`MAX_POINTS`]).
//! - `grid`: the [`Grid`], its [`Point`]s in order (how they are numbered), a point's
//!   overrides and description, and [`PointResult`], what became of a point.
//! - `stats`: [`percentile`] (the definition), [`Spread`] and the aggregates per controller.
//! - `doc`: the outputs of a sweep — `sweep.json` ([`SweepDoc`]), `sweep.csv`, the table.
//! - `points_file`: `points.json` ([`PointsFile`]) and whether a point summary file is its
//!   point's.
//! - `fail_if`: the `--fail-if` language ([`SweepFailIf`]).

mod args;
mod doc;
mod fail_if;
mod grid;
mod points_file;
mod stats;

#[cfg(test)]
mod fixtures;

pub use args::{
    controllers_forms, parse_controllers, parse_seeds, set_by_the_sweep, Vary, MAX_POINTS,
    SEEDS_FORMS, VARY_FORMS,
};
pub use doc::SweepDoc;
pub use fail_if::{SweepFailIf, SWEEP_FAIL_IF_FORMS};
pub use grid::{point_name, Grid, Point, PointResult};
pub use points_file::{PointEntry, PointsFile};
pub use stats::{aggregate, percentile, CheckpointSpread, ControllerAggregate, Spread, Worst};
