//! `ppybench ls`: this user's running experiments (TUI and batch alike), one a line — id, name,
//! profile, controller, plant, elapsed / total, when it started and from which terminal, log,
//! pid. A run that does not answer in time (its process stopped, or hung) is listed as not
//! answering, with what its card says and what to do on stderr. Sockets left by runs that died
//! are cleared on the way.

use anyhow::Result;
use clap::Args;

use crate::session::client::{self, Seen, Silence};
use crate::session::dir::RunCard;
use crate::session::wire::RunStatus;
use crate::tui::panes::info::plant_name;
use crate::units::{format_duration, DurationStyle};

#[derive(Args, Debug)]
pub struct LsArgs {}

/// A start time as `ls` and `stop` show it: local, to the second.
pub fn format_start(unix_s: f64) -> String {
    chrono::DateTime::from_timestamp(unix_s.floor() as i64, 0)
        .map(|t| {
            t.with_timezone(&chrono::Local)
                .format("%Y-%m-%d %H:%M:%S")
                .to_string()
        })
        .unwrap_or_else(|| "?".into())
}

pub fn run(_args: LsArgs) -> Result<()> {
    let (runs, strangers) = client::survey()?;
    for why in &strangers {
        crate::errln!("ppybench: warning: {}", crate::output::printable(why));
    }
    if runs.is_empty() {
        crate::outln!("no experiment is running")?;
        return Ok(());
    }
    let mut rows = vec![[
        "ID".to_string(),
        "NAME".into(),
        "PROFILE".into(),
        "CONTROLLER".into(),
        "PLANT".into(),
        "ELAPSED / TOTAL".into(),
        "STARTED".into(),
        "FROM".into(),
        "LOG".into(),
        "PID".into(),
    ]];
    let mut silent = Vec::new();
    for listed in &runs {
        let name = listed.name().map_or_else(dash, str::to_string);
        let row = match &listed.seen {
            Seen::Answering(st) => answering_row(st, name),
            Seen::NotAnswering(silence) => {
                silent.push(silence.explain(&listed.entry.id));
                silent_row(&listed.entry.id, silence, name)
            }
        };
        rows.push(row);
    }
    print_columns(&rows)?;
    for why in silent {
        crate::errln!("ppybench: {why}");
    }
    Ok(())
}

/// One line of the table: the columns of `run`'s header.
type Row = [String; 10];

fn dash() -> String {
    "-".to_string()
}

/// A run that answered: what its status says.
fn answering_row(st: &RunStatus, name: String) -> Row {
    let progress = match &st.ended {
        Some(why) => format!("ended: {why}"),
        None => format!(
            "{} / {}",
            format_duration(st.elapsed_s, DurationStyle::Clock),
            format_duration(st.total_s, DurationStyle::Clock)
        ),
    };
    [
        st.id.clone(),
        name,
        st.profile.clone(),
        st.controller.clone(),
        plant_name(&st.plant).to_string(),
        progress,
        format_start(st.started_unix_s),
        st.tty.clone().unwrap_or_else(dash),
        st.log.clone().unwrap_or_else(dash),
        st.pid.to_string(),
    ]
}

/// A run that did not answer: what its card says, `?` where there is no card.
fn silent_row(id: &str, silence: &Silence, name: String) -> Row {
    let card = silence.card.as_ref();
    let or_unknown = |f: &dyn Fn(&RunCard) -> String| card.map_or_else(|| "?".to_string(), f);
    [
        id.to_string(),
        name,
        or_unknown(&|c| c.profile.clone()),
        or_unknown(&|c| c.controller.clone()),
        or_unknown(&|c| plant_name(&c.plant).to_string()),
        silence.state().to_string(),
        or_unknown(&|c| format_start(c.started_unix_s)),
        or_unknown(&|c| c.tty.clone().unwrap_or_else(dash)),
        or_unknown(&|c| c.log.clone().unwrap_or_else(dash)),
        silence
            .pid
            .map_or_else(|| "?".to_string(), |p| p.to_string()),
    ]
}

/// The rows in columns as wide as their widest cell, two spaces apart (a cell's control
/// characters as their escapes: a log's name may hold any).
fn print_columns(rows: &[Row]) -> Result<()> {
    let rows: Vec<Vec<String>> = rows
        .iter()
        .map(|r| {
            r.iter()
                .map(|c| crate::output::printable(c).into_owned())
                .collect()
        })
        .collect();
    let widths: Vec<usize> = (0..rows[0].len())
        .map(|c| rows.iter().map(|r| r[c].chars().count()).max().unwrap_or(0))
        .collect();
    for r in rows {
        let line: Vec<String> = r
            .iter()
            .zip(&widths)
            .map(|(cell, w)| format!("{cell:<w$}"))
            .collect();
        crate::outln!("{}", line.join("  ").trim_end())?;
    }
    Ok(())
}
