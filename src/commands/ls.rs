//! `ppybench ls`: this user's running experiments (TUI and batch alike), one a line — id,
//! profile, controller, plant, elapsed / total, log, pid. Sockets left by runs that died are
//! cleared on the way.

use anyhow::Result;
use clap::Args;

use crate::session::client;
use crate::tui::panes::info::plant_name;
use crate::units::format_clock;

#[derive(Args, Debug)]
pub struct LsArgs {}

pub fn run(_args: LsArgs) -> Result<()> {
    let runs = client::list()?;
    if runs.is_empty() {
        crate::outln!("no experiment is running")?;
        return Ok(());
    }
    let mut rows = vec![[
        "ID".to_string(),
        "PROFILE".into(),
        "CONTROLLER".into(),
        "PLANT".into(),
        "ELAPSED / TOTAL".into(),
        "LOG".into(),
        "PID".into(),
    ]];
    for (_, st) in &runs {
        let progress = match &st.ended {
            Some(why) => format!("ended: {why}"),
            None => format!(
                "{} / {}",
                format_clock(st.elapsed_s),
                format_clock(st.total_s)
            ),
        };
        rows.push([
            st.id.clone(),
            st.profile.clone(),
            st.controller.clone(),
            plant_name(&st.plant).to_string(),
            progress,
            st.log.clone().unwrap_or_else(|| "-".into()),
            st.pid.to_string(),
        ]);
    }
    let widths: Vec<usize> = (0..7)
        .map(|c| rows.iter().map(|r| r[c].chars().count()).max().unwrap_or(0))
        .collect();
    for r in &rows {
        let line: Vec<String> = r
            .iter()
            .zip(&widths)
            .map(|(cell, w)| format!("{cell:<w$}"))
            .collect();
        crate::outln!("{}", line.join("  ").trim_end())?;
    }
    Ok(())
}
