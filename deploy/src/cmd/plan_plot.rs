//! PNG helpers for the planner commands: paths over a map (paper Fig 8) and two trajectories
//! (paper Fig 6). Axes are world metres (x right, y up).

use std::path::Path;

use anyhow::{Context, Result};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use vtolflock_common::map::{Cell, OccupancyGrid};
use vtolflock_common::math::Point2;

/// Colours cycled over the series: ten, so that every planner of `plan-bench --escapes` has
/// its own.
pub const PALETTE: [RGBColor; 10] = [
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(188, 189, 34),
    RGBColor(0, 0, 0),
];

/// One labelled polyline.
pub struct Series<'a> {
    /// Legend text.
    pub label: String,
    /// Points, m.
    pub points: &'a [Point2],
}

/// Draws `series` over `grid` (blocked cells grey), with start and goal markers.
pub fn paths_over_map(
    out: &Path,
    title: &str,
    grid: &OccupancyGrid,
    series: &[Series<'_>],
    start: Point2,
    goal: Point2,
) -> Result<()> {
    crate::fonts::register();
    let (o, s) = (grid.origin_m(), grid.size_m());
    let px_w = 900u32;
    let px_h = ((f64::from(px_w) - 60.0) * s.y / s.x + 80.0).round() as u32;
    let root = BitMapBackend::new(out, (px_w, px_h)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(40)
        .build_cartesian_2d(o.x..o.x + s.x, o.y..o.y + s.y)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("x [m]")
        .y_desc("y [m]")
        .label_style(("sans-serif", 12))
        .draw()?;
    // Blocked cells as row runs.
    let r = grid.resolution_m();
    let mut runs = Vec::new();
    for y in 0..grid.height() {
        let mut x = 0;
        while x < grid.width() {
            if grid.is_blocked(Cell::new(x, y)) {
                let x0 = x;
                while x < grid.width() && grid.is_blocked(Cell::new(x, y)) {
                    x += 1;
                }
                let top = o.y + (grid.height() - y) as f64 * r;
                runs.push(Rectangle::new(
                    [(o.x + x0 as f64 * r, top), (o.x + x as f64 * r, top - r)],
                    RGBColor(120, 120, 120).filled(),
                ));
            } else {
                x += 1;
            }
        }
    }
    chart.draw_series(runs)?;
    draw_polylines(&mut chart, series)?;
    chart.draw_series([
        Circle::new((start.x, start.y), 6, BLACK.filled()),
        Circle::new((goal.x, goal.y), 6, GREEN.filled()),
    ])?;
    draw_legend(&mut chart, Some(SeriesLabelPosition::UpperRight))?;
    root.present()
        .with_context(|| format!("writing {}", out.display()))?;
    Ok(())
}

/// Draws trajectories on equal-scale metre axes, no map.
pub fn trajectories(out: &Path, title: &str, series: &[Series<'_>]) -> Result<()> {
    crate::fonts::register();
    let all = series.iter().flat_map(|s| s.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for p in all {
        x0 = x0.min(p.x);
        x1 = x1.max(p.x);
        y0 = y0.min(p.y);
        y1 = y1.max(p.y);
    }
    if x0 > x1 {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    // Equal scale: pad the shorter side.
    let span = (x1 - x0).max(y1 - y0).max(1e-3) * 1.05;
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let root = BitMapBackend::new(out, (900, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(40)
        .build_cartesian_2d(
            cx - span / 2.0..cx + span / 2.0,
            cy - span / 2.0..cy + span / 2.0,
        )?;
    chart
        .configure_mesh()
        .x_desc("x [m]")
        .y_desc("y [m]")
        .label_style(("sans-serif", 12))
        .draw()?;
    draw_polylines(&mut chart, series)?;
    draw_legend(&mut chart, None)?;
    root.present()
        .with_context(|| format!("writing {}", out.display()))?;
    Ok(())
}

type MetreChart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Every series as a labelled line, one palette colour each.
fn draw_polylines(chart: &mut MetreChart<'_, '_>, series: &[Series<'_>]) -> Result<()> {
    for (i, sr) in series.iter().enumerate() {
        let c = PALETTE[i % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(
                sr.points.iter().map(|p| (p.x, p.y)),
                c.stroke_width(2),
            ))?
            .label(sr.label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3)));
    }
    Ok(())
}

/// The legend box, at `position` (plotters' default when `None`).
fn draw_legend<'a, 'b: 'a>(
    chart: &mut MetreChart<'a, 'b>,
    position: Option<SeriesLabelPosition>,
) -> Result<()> {
    let mut labels = chart.configure_series_labels();
    labels
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14));
    if let Some(p) = position {
        labels.position(p);
    }
    labels.draw()?;
    Ok(())
}
