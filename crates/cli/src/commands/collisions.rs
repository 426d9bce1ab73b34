//! `neonav collision-curves`: the paper's collision curve (the share of still-running
//! episodes whose action at step t collided) of several evaluations in one picture, so that
//! variants are compared on one set of axes. It reads the summaries `neonav eval --json`
//! prints, which carry the curve, rather than re-running anything. Steps where fewer than
//! `--min-running` episodes are still running are left out: their rates are a handful of
//! episodes' noise.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};

use crate::plot;

#[derive(clap::Args)]
pub struct CollisionCurveArgs {
    /// The picture to write (PNG).
    #[arg(long)]
    out: PathBuf,
    /// Leave out the steps where fewer episodes than this are still running (when the
    /// summary says how many are: `running_per_step`).
    #[arg(long, default_value_t = 30)]
    min_running: u32,
    /// Evaluations to draw, each as LABEL=SUMMARY.json (the output of `neonav eval --json`).
    #[arg(required = true, value_name = "LABEL=SUMMARY")]
    summaries: Vec<String>,
}

/// One evaluation's curve: index t is collided / running at step t, `None` where too few
/// episodes were running to tell.
pub struct LabelledCurve {
    pub label: String,
    pub rates: Vec<Option<f64>>,
}

/// Steps over which the printed table averages the curve.
const SPANS: [(usize, usize); 3] = [(0, 10), (10, 50), (50, 100)];

pub fn run(args: CollisionCurveArgs) -> Result<()> {
    let curves = args
        .summaries
        .iter()
        .map(|arg| read_curve(arg, args.min_running))
        .collect::<Result<Vec<_>>>()?;
    plot::plot_collision_curves(&curves, &args.out)?;
    let header: Vec<String> = SPANS
        .iter()
        .map(|(lo, hi)| format!("steps {}–{}", lo + 1, hi))
        .collect();
    println!("| evaluation | {} |", header.join(" | "));
    println!("|---|{}", "---:|".repeat(SPANS.len()));
    for curve in &curves {
        let cells: Vec<String> = SPANS
            .iter()
            .map(|&(lo, hi)| {
                let known: Vec<f64> = curve
                    .rates
                    .get(lo..hi.min(curve.rates.len()))
                    .unwrap_or_default()
                    .iter()
                    .flatten()
                    .copied()
                    .collect();
                if known.is_empty() {
                    "–".to_string()
                } else {
                    format!("{:.3}", known.iter().sum::<f64>() / known.len() as f64)
                }
            })
            .collect();
        println!("| {} | {} |", curve.label, cells.join(" | "));
    }
    eprintln!("wrote {}", args.out.display());
    Ok(())
}

fn read_curve(arg: &str, min_running: u32) -> Result<LabelledCurve> {
    let Some((label, path)) = arg.split_once('=') else {
        bail!("{arg:?}: expected LABEL=SUMMARY.json");
    };
    if label.is_empty() || path.is_empty() {
        bail!("{arg:?}: expected LABEL=SUMMARY.json with both parts non-empty");
    }
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {path}"))?;
    let summary: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{path}: not JSON"))?;
    let rates = summary
        .get("collision_rate_per_step")
        .and_then(|v| v.as_array())
        .with_context(|| {
            format!(
                "{path}: no collision_rate_per_step (is it the output of `neonav eval --json`?)"
            )
        })?
        .iter()
        .enumerate()
        .map(|(t, v)| {
            v.as_f64()
                .filter(|r| (0.0..=1.0).contains(r))
                .with_context(|| {
                    format!("{path}: collision_rate_per_step[{t}] is not a share in [0, 1]")
                })
        })
        .collect::<Result<Vec<f64>>>()?;
    let running: Vec<u64> = match summary.get("running_per_step") {
        None => Vec::new(),
        Some(v) => v
            .as_array()
            .and_then(|a| a.iter().map(|n| n.as_u64()).collect::<Option<Vec<u64>>>())
            .with_context(|| format!("{path}: running_per_step is not a list of counts"))?,
    };
    if !running.is_empty() && running.len() != rates.len() {
        bail!(
            "{path}: running_per_step has {} steps, collision_rate_per_step {}",
            running.len(),
            rates.len()
        );
    }
    let rates = rates
        .into_iter()
        .enumerate()
        .map(|(t, r)| match running.get(t) {
            Some(&n) if n < min_running as u64 => None,
            _ => Some(r),
        })
        .collect();
    Ok(LabelledCurve {
        label: label.to_string(),
        rates,
    })
}
