//! How results leave the program, in one place: the metrics table printed for people (a
//! Markdown table, so that it pastes into a page as it is) and the per-episode CSV, whose
//! header is the same whichever command writes it (`eval --csv`, `eval show --csv`).

use std::path::Path;

use anyhow::{Context, Result};
use comfy_table::{CellAlignment, Table, presets::ASCII_MARKDOWN};
use neonav_env::metrics::Metrics;
use serde::Serialize;

/// One episode's row of the CSV, keyed by (scene, task).
#[derive(Debug, Clone, Serialize)]
pub struct EpisodeRow<'a> {
    pub scene: &'a str,
    pub task: u32,
    /// 1 for a success, 0 otherwise.
    pub success: u8,
    pub spl: f64,
    pub collisions: u32,
    /// Actions taken, the final stop included.
    pub actions: u32,
    /// Shortest path in actions, the final stop included.
    pub shortest_actions: u32,
}

/// Writes episode rows as CSV with a header line.
pub fn write_episodes_csv<'a>(
    path: &Path,
    rows: impl IntoIterator<Item = EpisodeRow<'a>>,
) -> Result<()> {
    let write = || -> Result<()> {
        let mut out = csv::Writer::from_path(path)?;
        for row in rows {
            out.serialize(row)?;
        }
        out.flush()?;
        Ok(())
    };
    write().with_context(|| format!("writing {}", path.display()))
}

/// A Markdown table of `rows` under `header`: the first column (a name) left-aligned, the
/// others (figures) right-aligned.
pub fn table<const N: usize>(
    header: [&str; N],
    rows: impl IntoIterator<Item = [String; N]>,
) -> Table {
    let mut table = Table::new();
    table.load_preset(ASCII_MARKDOWN).set_header(header);
    for row in rows {
        table.add_row(row);
    }
    for column in 1..N {
        if let Some(c) = table.column_mut(column) {
            c.set_cell_alignment(CellAlignment::Right);
        }
    }
    table
}

/// The per-scene metrics and the overall ones, as a table.
pub fn metrics_table<'a>(
    per_scene: impl IntoIterator<Item = (&'a str, &'a Metrics)>,
    overall: &Metrics,
) -> Table {
    grouped_table("scene", per_scene, overall)
}

/// The metrics of episodes grouped by the shortest path of their tasks, then overall.
pub fn path_table(summary: &neonav_env::metrics::Summary) -> Table {
    let groups = summary
        .by_shortest_path
        .iter()
        .map(|g| (g.actions.as_str(), &g.metrics));
    grouped_table("shortest path", groups, &summary.overall)
}

/// One row of metrics per group, labelled in a first column headed `what`, then overall.
fn grouped_table<'a>(
    what: &str,
    groups: impl IntoIterator<Item = (&'a str, &'a Metrics)>,
    overall: &Metrics,
) -> Table {
    let row = |label: &str, m: &Metrics| {
        [
            label.to_string(),
            m.episodes.to_string(),
            format!("{:.3}", m.success),
            format!("{:.3}", m.spl),
            format!("{:.2}", m.collisions),
        ]
    };
    let rows: Vec<[String; 5]> = groups
        .into_iter()
        .map(|(label, m)| row(label, m))
        .chain(std::iter::once(row("overall", overall)))
        .collect();
    table([what, "episodes", "success", "spl", "collisions"], rows)
}
