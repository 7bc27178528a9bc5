//! What `capmesh experiment efficiency` and `throughput` share: runs grouped by job and mode
//! into [`Cell`]s of completion times ([`cells`]), the CSV of every run ([`write_csv`]) and
//! the chart of completion time per mode ([`chart`]).

use anyhow::{Context, Result};
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;

/// One run's outcome as [`cells`] groups it (a row type with the fields `job`, `mode`,
/// `status`, `completion_s` and `reason` implements it with [`crate::outcome_from_fields`]).
pub trait Outcome {
    /// The job.
    fn job(&self) -> &str;
    /// The mode it is counted under.
    fn mode(&self) -> &str;
    /// How it ended (`done`, ...).
    fn status(&self) -> &str;
    /// Simulated seconds to done, when done.
    fn completion_s(&self) -> Option<f64>;
    /// Why it did not end done.
    fn reason(&self) -> &str;
}

/// Completion times of one job in one mode.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Cell {
    /// Completion times of the runs that ended done.
    pub done_s: Vec<f64>,
    /// Runs that did not end done.
    pub not_done: usize,
    /// The first reason a run did not end done.
    pub first_reason: Option<String>,
}

impl Cell {
    /// Mean completion time of the done runs.
    pub fn mean(&self) -> Option<f64> {
        (!self.done_s.is_empty())
            .then(|| self.done_s.iter().sum::<f64>() / self.done_s.len() as f64)
    }

    pub(crate) fn min(&self) -> Option<f64> {
        self.done_s.iter().copied().reduce(f64::min)
    }

    pub(crate) fn max(&self) -> Option<f64> {
        self.done_s.iter().copied().reduce(f64::max)
    }
}

/// Implements [`Outcome`] for a row type by its fields `job`, `mode`, `status` (`String`s),
/// `completion_s` (`Option<f64>`) and `reason` (`String`).
#[macro_export]
macro_rules! outcome_from_fields {
    ($row:ty) => {
        impl $crate::cmd::experiment::cells::Outcome for $row {
            fn job(&self) -> &str {
                &self.job
            }
            fn mode(&self) -> &str {
                &self.mode
            }
            fn status(&self) -> &str {
                &self.status
            }
            fn completion_s(&self) -> Option<f64> {
                self.completion_s
            }
            fn reason(&self) -> &str {
                &self.reason
            }
        }
    };
}

/// Outcomes grouped by job (in the order jobs first appear) and mode.
pub fn cells<R: Outcome>(rows: &[R]) -> Vec<(String, BTreeMap<String, Cell>)> {
    let mut out: Vec<(String, BTreeMap<String, Cell>)> = Vec::new();
    for r in rows {
        if !out.iter().any(|(j, _)| j == r.job()) {
            out.push((r.job().to_string(), BTreeMap::new()));
        }
        let (_, modes) = out.iter_mut().find(|(j, _)| j == r.job()).expect("pushed");
        let cell = modes.entry(r.mode().to_string()).or_default();
        match (r.status(), r.completion_s()) {
            ("done", Some(c)) => cell.done_s.push(c),
            _ => {
                cell.not_done += 1;
                if cell.first_reason.is_none() {
                    cell.first_reason = Some(format!("{}: {}", r.status(), r.reason()));
                }
            }
        }
    }
    out
}

/// Writes `rows` as a CSV file, a header first.
pub fn write_csv<R: serde::Serialize>(path: &Path, rows: &[R]) -> Result<()> {
    let mut w = csv::Writer::from_path(path)
        .with_context(|| format!("{}: cannot write", path.display()))?;
    for r in rows {
        w.serialize(r)
            .with_context(|| format!("{}: cannot write a row", path.display()))?;
    }
    w.flush()
        .with_context(|| format!("{}: cannot write", path.display()))?;
    Ok(())
}

/// Completion time per mode, one panel per job: every run as a dot, the range as a bar
/// (Fig. 16's shaded band), the mean as a ring.
pub fn chart(path: &Path, cells: &[(String, BTreeMap<String, Cell>)]) -> Result<()> {
    const MODES: [&str; 4] = ["solo", "partnership", "assembly", "subcontract"];
    let panels = cells.len().max(1);
    let root = SVGBackend::new(path, (320 * panels as u32, 380)).into_drawing_area();
    let draw = || -> Result<(), Box<dyn std::error::Error>> {
        root.fill(&WHITE)?;
        let top = cells
            .iter()
            .flat_map(|(_, m)| m.values().flat_map(|c| c.done_s.iter().copied()))
            .fold(1.0_f64, f64::max)
            * 1.1;
        for ((job, modes), area) in cells.iter().zip(root.split_evenly((1, panels))) {
            let mut chart = ChartBuilder::on(&area)
                .caption(job, ("sans-serif", 16))
                .margin(8)
                .x_label_area_size(40)
                .y_label_area_size(44)
                .build_cartesian_2d(-0.5_f64..3.5_f64, 0.0_f64..top)?;
            chart
                .configure_mesh()
                .disable_x_mesh()
                .light_line_style(WHITE)
                .y_labels(8)
                .x_labels(4)
                .x_label_style(("sans-serif", 10))
                .x_label_formatter(&|x| {
                    let i = x.round() as i64;
                    if (0..4).contains(&i) && (x - i as f64).abs() < 0.01 {
                        MODES[i as usize].to_string()
                    } else {
                        String::new()
                    }
                })
                .y_desc("completion (simulated s)")
                .draw()?;
            for (i, mode) in MODES.iter().enumerate() {
                let Some(c) = modes.get(*mode) else { continue };
                let x = i as f64;
                let colour = Palette99::pick(i).to_rgba();
                if let (Some(lo), Some(hi)) = (c.min(), c.max()) {
                    chart.draw_series(std::iter::once(Rectangle::new(
                        [(x - 0.2, lo), (x + 0.2, hi)],
                        colour.mix(0.25).filled(),
                    )))?;
                }
                chart.draw_series(
                    c.done_s
                        .iter()
                        .map(|&v| Circle::new((x, v), 2, colour.filled())),
                )?;
                if let Some(m) = c.mean() {
                    chart.draw_series(std::iter::once(Circle::new(
                        (x, m),
                        5,
                        colour.stroke_width(2),
                    )))?;
                }
            }
        }
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| anyhow::anyhow!("{}: cannot draw the chart: {e}", path.display()))
}
