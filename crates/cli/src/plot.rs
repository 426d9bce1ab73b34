//! `RUN/curves.png`: the loss terms and the test-split SR and SPL over updates, drawn from
//! `RUN/metrics.jsonl`. The font is embedded (DejaVu Sans) so plots need no system fonts.

use std::path::Path;
use std::sync::Once;

use anyhow::{Context, Result};
use neonav_model::training::run::MetricsLine;
use plotters::coord::Shift;
use plotters::prelude::*;

static FONT: Once = Once::new();

/// A curve: its legend, how to read it from a metrics line, its colour.
type Curve = (&'static str, fn(&MetricsLine) -> f64, RGBColor);
/// A curve's name, its points and its colour, as drawn.
type Series = (&'static str, Vec<(f64, f64)>, RGBColor);

fn register_font() {
    FONT.call_once(|| {
        // The font bytes are compiled in; registration cannot meet a bad file.
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

pub fn read_metrics(path: &Path) -> Result<Vec<MetricsLine>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l)
                .with_context(|| format!("{} line {}: not a metrics line", path.display(), i + 1))
        })
        .collect()
}

/// The legend of every chart here: the series' labels on a light box at `position`.
fn draw_legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut ChartContext<
        'a,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    position: SeriesLabelPosition,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| anyhow::anyhow!("drawing the legend: {e}"))
}

/// Draws the curves of `metrics` into `out`.
pub fn plot_curves(metrics: &[MetricsLine], out: &Path) -> Result<()> {
    register_font();
    let root = BitMapBackend::new(out, (1000, 700)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, bottom) = root.split_vertically(380);
    let last_step = metrics.iter().map(|m| m.step).max().unwrap_or(1).max(1) as f64;
    draw_losses(&top, &loss_series(metrics), last_step)?;
    draw_evaluations(&bottom, metrics, last_step)?;
    root.present()
        .with_context(|| format!("writing {}", out.display()))?;
    Ok(())
}

/// Every loss term as a running mean over 10 updates, which keeps the noise of 60-step
/// batches readable.
fn loss_series(metrics: &[MetricsLine]) -> Vec<Series> {
    let terms: [Curve; 6] = [
        ("total", |m| m.loss.total, BLACK),
        ("action CE", |m| m.loss.action, BLUE),
        ("collision BCE", |m| m.loss.collision, RED),
        ("target check BCE", |m| m.loss.target_check, GREEN),
        ("reconstruction", |m| m.loss.reconstruction, MAGENTA),
        ("KL", |m| m.loss.kl, RGBColor(200, 140, 0)),
    ];
    terms
        .into_iter()
        .map(|(name, get, color)| {
            let values = metrics
                .iter()
                .enumerate()
                .map(|(i, m)| {
                    let window = &metrics[i.saturating_sub(9)..=i];
                    (
                        m.step as f64,
                        window.iter().map(get).sum::<f64>() / window.len() as f64,
                    )
                })
                .collect();
            (name, values, color)
        })
        .collect()
}

/// The upper panel: the loss terms over updates.
fn draw_losses(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    series: &[Series],
    last_step: f64,
) -> Result<()> {
    // The axis fits every plotted line: the KL term alone can exceed the total, which
    // weighs it down.
    let max_loss = series
        .iter()
        .flat_map(|(_, values, _)| values.iter().map(|&(_, y)| y))
        .filter(|y| y.is_finite())
        .fold(0.1, f64::max)
        * 1.05;
    let mut chart = ChartBuilder::on(area)
        .caption("training loss", ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d(0f64..last_step, 0f64..max_loss)?;
    chart
        .configure_mesh()
        .x_desc("update")
        .y_desc("loss")
        .draw()?;
    for &(name, ref values, color) in series {
        chart
            .draw_series(LineSeries::new(
                values.iter().copied(),
                color.stroke_width(2),
            ))?
            .label(name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
    }
    draw_legend(&mut chart, SeriesLabelPosition::MiddleRight)?;

    Ok(())
}

/// The lower panel: SR and SPL of the evaluations during training.
fn draw_evaluations(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    metrics: &[MetricsLine],
    last_step: f64,
) -> Result<()> {
    let evals: Vec<(f64, f64, f64)> = metrics
        .iter()
        .filter_map(|m| m.eval.map(|e| (m.step as f64, e.success, e.spl)))
        .collect();
    let mut chart = ChartBuilder::on(area)
        .caption("test split", ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d(0f64..last_step, 0f64..1f64)?;
    chart
        .configure_mesh()
        .x_desc("update")
        .y_desc("SR / SPL")
        .draw()?;
    for (name, pick, color) in [("success rate", 0usize, BLUE), ("SPL", 1, RED)] {
        let pts: Vec<(f64, f64)> = evals
            .iter()
            .map(|&(s, sr, spl)| (s, if pick == 0 { sr } else { spl }))
            .collect();
        chart
            .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))?
            .label(name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
        chart.draw_series(pts.into_iter().map(|p| Circle::new(p, 4, color.filled())))?;
    }
    draw_legend(&mut chart, SeriesLabelPosition::MiddleRight)?;
    Ok(())
}

/// Line colours for up to eight curves in one picture, then round again.
const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(60, 60, 60),
];

/// Draws each curve's share of running episodes colliding at step t into `out`, smoothed
/// over 5 steps, each line ending at its first step left out.
pub fn plot_collision_curves(
    curves: &[crate::commands::collisions::LabelledCurve],
    out: &Path,
) -> Result<()> {
    register_font();
    let root = BitMapBackend::new(out, (1000, 560)).into_drawing_area();
    root.fill(&WHITE)?;
    let steps = curves
        .iter()
        .map(|c| c.rates.len())
        .max()
        .unwrap_or(1)
        .max(1) as f64;
    let top = curves
        .iter()
        .flat_map(|c| c.rates.iter().flatten().copied())
        .fold(0.05, f64::max)
        .min(1.0)
        * 1.05;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "collisions: share of running episodes colliding at step t",
            ("sans-serif", 22),
        )
        .margin(12)
        .x_label_area_size(35)
        .y_label_area_size(55)
        .build_cartesian_2d(1f64..steps, 0f64..top)?;
    chart
        .configure_mesh()
        .x_desc("step t")
        .y_desc("colliding / running (5-step mean)")
        .draw()?;
    for (i, curve) in curves.iter().enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        // A step left out (too few episodes running) ends the line there.
        let points: Vec<(f64, f64)> = (0..curve.rates.len())
            .map_while(|t| {
                curve.rates[t]?;
                let window: Vec<f64> = curve.rates
                    [t.saturating_sub(2)..(t + 3).min(curve.rates.len())]
                    .iter()
                    .flatten()
                    .copied()
                    .collect();
                Some((
                    (t + 1) as f64,
                    window.iter().sum::<f64>() / window.len() as f64,
                ))
            })
            .collect();
        chart
            .draw_series(LineSeries::new(points, color.stroke_width(2)))?
            .label(curve.label.as_str())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
    }
    draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    root.present()
        .with_context(|| format!("writing {}", out.display()))?;
    Ok(())
}
