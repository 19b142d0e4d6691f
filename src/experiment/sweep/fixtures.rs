//! What the sweep's unit tests share: a grid, its points file and made-up results.

use super::grid::{Grid, Point, PointResult};
use super::points_file::{PointEntry, PointsFile};
use crate::control::ControllerKind;
use crate::experiment::summary::{CheckpointRow, Summary};

pub(super) fn grid() -> Grid {
    Grid {
        profile: "batch-one".into(),
        duration_s: Some(60.0),
        sets: vec!["sim.sensor.noise_sd_mm=0.001".into()],
        seeds: vec![1, 2],
        controllers: vec![ControllerKind::Adaptive, ControllerKind::Pid],
        vary: vec!["a.x=1,2,3".parse().unwrap(), "b.y=0..1:2".parse().unwrap()],
    }
}

/// The points file of `grid()` with made-up fingerprints (point i: i as 16 hex digits).
pub(super) fn points_file() -> PointsFile {
    let g = grid();
    PointsFile {
        version: "0".into(),
        profile: "batch-one".into(),
        points: g
            .points()
            .into_iter()
            .map(|point| PointEntry {
                duration_s: 60.0,
                profile_hash: format!("{:016x}", point.index),
                point,
            })
            .collect(),
        grid: g,
        log_dir: None,
    }
}

pub(super) fn result(p: &Point, e_a: &[f64], saturated: u64, stop: &str) -> PointResult {
    let checkpoints = e_a
        .iter()
        .enumerate()
        .map(|(i, &e)| CheckpointRow {
            t_h: 0.5 * i as f64,
            e_a: e,
            // Powers of two: exact, so the test can compare for equality.
            e_m: 2.0 * e,
            v_max: 4.0 * e,
            v_rms: 0.5,
            final_window: false,
        })
        .collect();
    PointResult {
        point: p.clone(),
        summary: Some(Summary {
            profile: "batch-one".into(),
            controller: p.controller.as_str().into(),
            plant: "sim".into(),
            seed: p.seed,
            samples: 10,
            duration_s: 1.0,
            wall_s: 0.1,
            checkpoints,
            saturated_samples: saturated,
            dropped_samples: 0,
            p_bound_samples: 0,
            overrange_samples: 0,
            link: Default::default(),
            above_warn_s: 0.0,
            longest_above_warn_s: 0.0,
            v_max: 1.0,
            stop_reason: stop.into(),
            achieved_hz: None,
            jitter_p99_s: None,
            log: None,
            observer: None,
            profile_hash: None,
        }),
        error: None,
        not_run: false,
    }
}

pub(super) fn small() -> (Grid, Vec<PointResult>) {
    let g = Grid {
        seeds: vec![1, 2, 3, 4],
        controllers: vec![ControllerKind::Adaptive],
        vary: vec![],
        ..grid()
    };
    let pts = g.points();
    let results = vec![
        result(&pts[0], &[0.04, 0.01], 0, "completed"),
        result(&pts[1], &[0.02, 0.02], 5, "completed"),
        result(&pts[2], &[0.03, 0.03], 0, "completed"),
        result(&pts[3], &[0.01], 0, "plant stopped: damaged"),
    ];
    (g, results)
}
