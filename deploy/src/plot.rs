//! The flocking paper's Figs 3-7 (Zhao et al., IJRA 6(1) 2015, section 4) from a run's
//! series, as PNGs.
//!
//! "Centre of pattern" is c = mean_i(p_i − P_i): the agents' mean position less the mean
//! formation offset, the quantity the controller drives to r_d (SPEC §2; the metrics'
//! centroid error is |c − r_d|). For a formation centred on zero it is the plain mean position.

use anyhow::{Context, Result, bail};
use plotters::coord::Shift;
use plotters::coord::ranged1d::{AsRangedCoord, Ranged, ValueFormatter};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::ops::Range;
use std::path::{Path, PathBuf};
use vtolflock_common::map::{Cell, OccupancyGrid};
use vtolflock_common::reference::Reference;
use vtolflock_common::scenario::Scenario;
use vtolflock_world::metrics::FORMATION_THRESHOLDS_M;
use vtolflock_world::report::{FaultEvent, Series};

type Area<'b> = DrawingArea<BitMapBackend<'b>, Shift>;
type Chart<'a, 'b, X, Y> = ChartContext<'a, BitMapBackend<'b>, Cartesian2d<X, Y>>;
type Figure = fn(&Run<'_>, &Path) -> Result<()>;

/// The files written, in figure order, and the function drawing each.
const FIGURES: [(&str, Figure); 6] = [
    ("fig3_trajectories.png", fig3_trajectories),
    ("fig4_centroid.png", fig4_centroid),
    ("fig5_formation_error.png", fig5_formation_error),
    ("fig6_vx.png", fig6_vx),
    ("fig7_vy.png", fig7_vy),
    ("fig8_roll.png", fig8_roll),
];

/// Pixel size of the time-series figures.
const SIZE: (u32, u32) = (1000, 700);
/// Pixel size of the x–y trajectory figure's chart (equal scale on both axes) ...
const TRAJECTORY_SIZE: (u32, u32) = (1000, 1000);
/// ... and of the legend column beside it, px.
const SIDE_LEGEND_W: u32 = 250;
/// Height of the legend strip under a title, px.
const STRIP_LEGEND_H: u32 = 36;
/// More agents than this get one legend entry for all of them.
const LEGEND_AGENTS: usize = 10;
const MARGIN: u32 = 15;
const X_LABEL_AREA: u32 = 55;
const Y_LABEL_AREA: u32 = 80;
const FONT: &str = "sans-serif";
/// Fraction of the data span added on each side of an axis.
const PAD: f64 = 0.05;
/// Least on-screen distance between the points of a drawn curve, px.
const MIN_STEP_PX: i32 = 3;
/// Obstacles of a mission's map.
const OBSTACLE: RGBColor = RGBColor(150, 150, 150);
/// Matplotlib's tab10, one colour per agent, cycled.
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// What the figures of one run are drawn from.
struct Run<'a> {
    s: &'a Scenario,
    series: &'a Series,
    flock: Membership,
    /// A mission's map, loaded once.
    map: Option<OccupancyGrid>,
}

impl Run<'_> {
    /// A figure's title: what it shows, and the scenario it shows it for.
    fn title(&self, what: &str) -> String {
        title(&self.s.name, what)
    }
}

fn title(scenario: &str, what: &str) -> String {
    format!("{what} (scenario {scenario})")
}

/// Which agents are in the flock when: the flock after each fault event (an agent lost is
/// out from its event's tick on; one that rejoins is back from its).
#[derive(Debug, Clone, Default)]
struct Membership {
    /// (at_s, the flock's ids from then on), in time order.
    changes: Vec<(f64, Vec<u32>)>,
}

impl Membership {
    fn new(faults: &[FaultEvent]) -> Self {
        let mut changes: Vec<(f64, Vec<u32>)> = faults
            .iter()
            .map(|f| (f.at_s, f.survivors.clone()))
            .collect();
        changes.sort_by(|a, b| a.0.total_cmp(&b.0));
        Self { changes }
    }

    /// Whether agent `id` is in the flock at time `t`, s (everyone until the first event).
    fn contains(&self, id: u32, t: f64) -> bool {
        self.changes
            .iter()
            .rev()
            .find(|(at, _)| *at <= t)
            .is_none_or(|(_, flock)| flock.contains(&id))
    }

    /// The index ranges of `times` during which agent `id` is in the flock.
    fn spans(&self, id: u32, times: &[f64]) -> Vec<Range<usize>> {
        let mut spans = Vec::new();
        let mut start = None;
        for (k, &t) in times.iter().enumerate() {
            match (self.contains(id, t), start) {
                (true, None) => start = Some(k),
                (false, Some(s)) => {
                    spans.push(s..k);
                    start = None;
                }
                _ => {}
            }
        }
        spans.extend(start.map(|s| s..times.len()));
        spans
    }
}

/// The graph's edges (vertex indices) between agents both in the flock at time `t`.
fn edges_at(s: &Scenario, flock: &Membership, t: f64) -> Vec<(usize, usize)> {
    let member = |i: usize| s.agents.get(i).is_some_and(|a| flock.contains(a.id, t));
    s.graph
        .edges()
        .iter()
        .copied()
        .filter(|&(i, j)| member(i) && member(j))
        .collect()
}

/// Draws Figs 3-7 into `dir` (created if missing) and returns the paths written. `faults` are
/// the run's (the report's `faults`): agents out of the flock are drawn only while in it.
///
/// # Errors
/// An empty series, a mission map that cannot be read, or a file that cannot be drawn or
/// written (named in the error).
pub fn flock_figures(
    s: &Scenario,
    series: &Series,
    faults: &[FaultEvent],
    dir: &Path,
) -> Result<Vec<PathBuf>> {
    if series.times.is_empty() || series.ids.is_empty() {
        bail!(
            "no samples to plot: the series has {} samples of {} agents",
            series.times.len(),
            series.ids.len()
        );
    }
    let map = match &s.mission {
        Some(m) => Some(
            m.load_map()
                .with_context(|| format!("loading the map {}", m.map_path.display()))?,
        ),
        None => None,
    };
    let run = Run {
        s,
        series,
        flock: Membership::new(faults),
        map,
    };
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    crate::fonts::register();
    let mut written = Vec::with_capacity(FIGURES.len());
    for (name, draw) in FIGURES {
        let path = dir.join(name);
        draw(&run, &path).with_context(|| format!("drawing {}", path.display()))?;
        written.push(path);
    }
    Ok(written)
}

fn colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// One PNG: white background, `title` on top; `draw` fills the area below it.
fn figure(
    path: &Path,
    size: (u32, u32),
    title: &str,
    draw: impl FnOnce(&Area<'_>) -> Result<()>,
) -> Result<()> {
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE)?;
    let body = root.titled(title, (FONT, 26))?;
    draw(&body)?;
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// How an axis prints a tick's value.
type TickLabel = dyn Fn(&f64) -> String;

/// A chart on `area` with the common margins, grid and axis descriptions.
fn axes<'a, 'b, X, Y>(
    area: &'a Area<'b>,
    x: X,
    y: Y,
    [x_desc, y_desc]: [&str; 2],
    [x_fmt, y_fmt]: [Option<&TickLabel>; 2],
) -> Result<Chart<'a, 'b, X::CoordDescType, Y::CoordDescType>>
where
    X: AsRangedCoord<Value = f64>,
    Y: AsRangedCoord<Value = f64>,
    X::CoordDescType: ValueFormatter<f64>,
    Y::CoordDescType: ValueFormatter<f64>,
{
    let mut chart = ChartBuilder::on(area)
        .margin(MARGIN)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(x, y)?;
    let mut mesh = chart.configure_mesh();
    if let Some(f) = x_fmt {
        mesh.x_label_formatter(f);
    }
    if let Some(f) = y_fmt {
        mesh.y_label_formatter(f);
    }
    mesh.x_desc(x_desc)
        .y_desc(y_desc)
        .label_style((FONT, 16))
        .axis_desc_style((FONT, 18))
        .bold_line_style(BLACK.mix(0.15))
        .light_line_style(BLACK.mix(0.04))
        .draw()?;
    Ok(chart)
}

/// The legend box, at `pos`.
fn legend<'a, 'b: 'a, X: Ranged, Y: Ranged>(
    chart: &mut Chart<'a, 'b, X, Y>,
    pos: SeriesLabelPosition,
) -> Result<()> {
    chart
        .configure_series_labels()
        .position(pos)
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK.mix(0.5))
        .label_font((FONT, 16))
        .draw()?;
    Ok(())
}

/// A legend entry that is a short line in `style`.
fn line_key(style: ShapeStyle) -> impl Fn((i32, i32)) -> PathElement<(i32, i32)> {
    move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style)
}

/// The sample drawn beside a label of a legend outside the charts.
#[derive(Debug, Clone, Copy)]
enum Key {
    Line(ShapeStyle),
    Dashed(ShapeStyle),
    Hollow(RGBColor),
    Filled(RGBColor),
    Cross(RGBColor),
    Triangle(RGBColor),
    Block(RGBColor),
}

/// Draws `key` 24 px wide, its left end at `x`, centred on `y`.
fn draw_key(area: &Area<'_>, (x, y): (i32, i32), key: Key) -> Result<()> {
    match key {
        Key::Line(style) => area.draw(&PathElement::new(vec![(x, y), (x + 24, y)], style))?,
        Key::Dashed(style) => {
            for x0 in [x, x + 10, x + 20] {
                area.draw(&PathElement::new(vec![(x0, y), (x0 + 5, y)], style))?;
            }
        }
        Key::Hollow(c) => area.draw(&Circle::new((x + 12, y), 6, c.stroke_width(2)))?,
        Key::Filled(c) => area.draw(&Circle::new((x + 12, y), 6, c.filled()))?,
        Key::Cross(c) => area.draw(&Cross::new((x + 12, y), 7, c.stroke_width(3)))?,
        Key::Triangle(c) => area.draw(&TriangleMarker::new((x + 12, y), 8, c.filled()))?,
        Key::Block(c) => area.draw(&Rectangle::new(
            [(x + 4, y - 7), (x + 20, y + 7)],
            c.filled(),
        ))?,
    }
    Ok(())
}

fn legend_font() -> TextStyle<'static> {
    TextStyle::from((FONT, 16).into_font()).pos(Pos::new(HPos::Left, VPos::Center))
}

/// A legend in its own column beside a chart: it can cover nothing.
fn side_legend(area: &Area<'_>, entries: &[(String, Key)]) -> Result<()> {
    let (x, mut y) = (8, i32::try_from(MARGIN).unwrap_or(15) + 12);
    for (label, key) in entries {
        draw_key(area, (x, y), *key)?;
        area.draw(&Text::new(label.clone(), (x + 32, y), legend_font()))?;
        y += 26;
    }
    Ok(())
}

/// A one-row legend in its own strip across the figure, centred.
fn strip_legend(area: &Area<'_>, entries: &[(String, Key)]) -> Result<()> {
    const GAP: i32 = 40;
    let font = legend_font();
    let widths: Vec<i32> = entries
        .iter()
        .map(|(label, _)| {
            area.estimate_text_size(label, &font)
                .map_or(8 * label.len() as i32, |(w, _)| w as i32)
                + 32
        })
        .collect();
    let total = widths.iter().sum::<i32>() + GAP * (entries.len() as i32 - 1).max(0);
    let (w, h) = area.dim_in_pixel();
    let (mut x, y) = ((w as i32 - total) / 2, h as i32 / 2);
    for ((label, key), width) in entries.iter().zip(widths) {
        draw_key(area, (x, y), *key)?;
        area.draw(&Text::new(label.clone(), (x + 32, y), font.clone()))?;
        x += width + GAP;
    }
    Ok(())
}

/// The legend entries of the agents' curves: one each, or one for all in a large flock.
fn agent_keys(series: &Series) -> Vec<(String, Key)> {
    if series.ids.len() > LEGEND_AGENTS {
        return vec![(
            format!("{} agents, one colour each", series.ids.len()),
            Key::Line(colour(0).stroke_width(3)),
        )];
    }
    series
        .ids
        .iter()
        .enumerate()
        .map(|(i, id)| (format!("agent {id}"), Key::Line(colour(i).stroke_width(3))))
        .collect()
}

/// A solid line through the finite `points`, labelled for the chart's own legend if `label`
/// is given, thinned so that kept points are at least `MIN_STEP_PX` apart on screen: plotters
/// mitres every join, and sub-pixel segments turn those joins into spikes.
fn curve<'a, 'b: 'a, X, Y>(
    chart: &mut Chart<'a, 'b, X, Y>,
    points: impl Iterator<Item = (f64, f64)>,
    colour: RGBColor,
    label: Option<String>,
) -> Result<()>
where
    X: Ranged<ValueType = f64> + ValueFormatter<f64>,
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let mut kept = Vec::new();
    let (mut last_px, mut skipped) = (None, None);
    for p in finite(points) {
        let px = chart.backend_coord(&p);
        let far =
            |q: (i32, i32)| (px.0 - q.0).pow(2) + (px.1 - q.1).pow(2) >= MIN_STEP_PX * MIN_STEP_PX;
        if last_px.is_none_or(far) {
            kept.push(p);
            (last_px, skipped) = (Some(px), None);
        } else {
            skipped = Some(p);
        }
    }
    kept.extend(skipped);
    let drawn = chart.draw_series(LineSeries::new(kept, colour.stroke_width(2)))?;
    if let Some(label) = label {
        drawn.label(label).legend(line_key(colour.stroke_width(3)));
    }
    Ok(())
}

/// Agent `i`'s component curve `at(sample)` against time, drawn only while it is in the
/// flock (a lost agent's curve ends where it was lost); with `label`, labelled once for the
/// chart's legend as [`agent_keys`] names it.
fn agent_curve<'a, 'b: 'a, X, Y>(
    chart: &mut Chart<'a, 'b, X, Y>,
    run: &Run<'_>,
    i: usize,
    at: impl Fn(f64, &[f64; 5]) -> (f64, f64),
    label: bool,
) -> Result<()>
where
    X: Ranged<ValueType = f64> + ValueFormatter<f64>,
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let series = run.series;
    let id = series.ids[i];
    let n = series.ids.len();
    let mut label = match (label, n > LEGEND_AGENTS) {
        (false, _) => None,
        (true, false) => Some(format!("agent {id}")),
        (true, true) => (i == 0).then(|| format!("{n} agents, one colour each")),
    };
    for span in run.flock.spans(id, &series.times) {
        let points = span.filter_map(|k| {
            let a = series.agents.get(k)?.get(i)?;
            Some(at(series.times[k], a))
        });
        curve(chart, points, colour(i), label.take())?;
    }
    Ok(())
}

/// The finite values' range, padded by `PAD` on each side; never empty.
fn padded(values: impl IntoIterator<Item = f64>) -> Range<f64> {
    let (lo, hi) = values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo > hi {
        return -1.0..1.0;
    }
    let pad = ((hi - lo) * PAD).max(1e-3);
    lo - pad..hi + pad
}

fn time_range(series: &Series) -> Range<f64> {
    let (first, last) = (series.times[0], series.times[series.times.len() - 1]);
    if last > first {
        first..last
    } else {
        first..first + 1.0
    }
}

/// Points whose coordinates are both finite (a diverged run's last sample may not be).
fn finite(points: impl Iterator<Item = (f64, f64)>) -> impl Iterator<Item = (f64, f64)> {
    points.filter(|(a, b)| a.is_finite() && b.is_finite())
}

/// c = mean_i(p_i − P_i) over the agents in the flock, per sample, m (`None` for a sample
/// with nobody in it).
fn centre_of_pattern(run: &Run<'_>) -> Vec<Option<[f64; 2]>> {
    let (s, series) = (run.s, run.series);
    series
        .agents
        .iter()
        .zip(&series.times)
        .map(|(sample, &t)| {
            let (mut n, mut x, mut y) = (0.0, 0.0, 0.0);
            for ((a, spec), id) in sample.iter().zip(&s.agents).zip(&series.ids) {
                if run.flock.contains(*id, t) {
                    (n, x, y) = (
                        n + 1.0,
                        x + a[0] - spec.offset[0],
                        y + a[1] - spec.offset[1],
                    );
                }
            }
            (n > 0.0).then(|| [x / n, y / n])
        })
        .collect()
}

/// The x and y ranges Fig 3 shows: every path and the reference; with a mission, also its
/// goal and start, and the whole map where the paths cover a fair part of it (at least a
/// third of its larger side), else the map around them.
fn fig3_extent(run: &Run<'_>) -> (Range<f64>, Range<f64>) {
    let series = run.series;
    let mut xs: Vec<f64> = series.agents.iter().flatten().map(|a| a[0]).collect();
    let mut ys: Vec<f64> = series.agents.iter().flatten().map(|a| a[1]).collect();
    for r in series.reference.iter().flatten() {
        xs.push(r[0]);
        ys.push(r[1]);
    }
    if let Some(m) = &run.s.mission {
        xs.push(m.goal[0]);
        ys.push(m.goal[1]);
    }
    if let Reference::Planner { start } = run.s.reference {
        xs.push(start[0]);
        ys.push(start[1]);
    }
    let (x, y) = (padded(xs), padded(ys));
    let Some(map) = &run.map else {
        return (x, y);
    };
    let (o, size) = (map.origin_m(), map.size_m());
    let span = (x.end - x.start).max(y.end - y.start);
    if 3.0 * span >= size.x.max(size.y) {
        return (
            x.start.min(o.x)..x.end.max(o.x + size.x),
            y.start.min(o.y)..y.end.max(o.y + size.y),
        );
    }
    // The obstacles around the paths: half their span more on each side, 3 m at least.
    let more = (0.5 * span).max(3.0);
    (x.start - more..x.end + more, y.start - more..y.end + more)
}

/// Fig 3: x–y paths of every agent on equal-scale axes, start (hollow) and end (filled)
/// markers, a cross where an agent was lost, the reference path and the communication graph
/// of the flock at the last sample; a mission's map, goal and start beneath. The legend sits
/// in its own column, beside the chart.
fn fig3_trajectories(run: &Run<'_>, path: &Path) -> Result<()> {
    let (s, series) = (run.s, run.series);
    let (x, y) = fig3_extent(run);
    let size = (TRAJECTORY_SIZE.0 + SIDE_LEGEND_W, TRAJECTORY_SIZE.1);
    figure(
        path,
        size,
        &run.title("Fig. 3 — trajectories of the agents"),
        |area| {
            let (plot_area, legend_area) = area.split_horizontally(TRAJECTORY_SIZE.0);
            let (w, h) = plot_area.dim_in_pixel();
            let (x, y) = equal_scale(
                x,
                y,
                w - 2 * MARGIN - Y_LABEL_AREA,
                h - 2 * MARGIN - X_LABEL_AREA,
            );
            let mut chart = axes(&plot_area, x, y, ["x [m]", "y [m]"], [None, None])?;
            let mut keys = Vec::new();
            if let Some(map) = &run.map {
                chart.draw_series(
                    obstacle_rects(map)
                        .into_iter()
                        .map(|r| Rectangle::new(r, OBSTACLE.filled())),
                )?;
                keys.push(("obstacle".to_string(), Key::Block(OBSTACLE)));
            }
            if let Some(m) = &s.mission {
                let ring: Vec<(f64, f64)> = (0..=64)
                    .map(|k| {
                        let a = std::f64::consts::TAU * f64::from(k) / 64.0;
                        (
                            m.goal[0] + m.goal_radius_m * a.cos(),
                            m.goal[1] + m.goal_radius_m * a.sin(),
                        )
                    })
                    .collect();
                chart.draw_series([Polygon::new(ring, GREEN.mix(0.25).filled())])?;
                chart.draw_series([TriangleMarker::new(
                    (m.goal[0], m.goal[1]),
                    9,
                    RGBColor(0, 130, 0).filled(),
                )])?;
                keys.push((
                    format!("goal (within {} m)", m.goal_radius_m),
                    Key::Triangle(RGBColor(0, 130, 0)),
                ));
            }
            if let (Reference::Planner { start }, Some(_)) = (&s.reference, &s.mission) {
                chart.draw_series([Cross::new((start[0], start[1]), 8, BLACK.stroke_width(3))])?;
                keys.push(("planner start".to_string(), Key::Cross(BLACK)));
            }
            for i in 0..series.ids.len() {
                agent_curve(&mut chart, run, i, |_, a| (a[0], a[1]), false)?;
            }
            keys.extend(agent_keys(series));
            if draw_reference_path(&mut chart, series)? {
                keys.push((
                    "r_d (desired centroid)".to_string(),
                    Key::Dashed(BLACK.stroke_width(2)),
                ));
            }
            let graph_style = BLACK.mix(0.6).stroke_width(2);
            if let Some(t) = draw_final_graph(&mut chart, run, graph_style)? {
                keys.push((format!("graph at t = {t:.1} s"), Key::Line(graph_style)));
            }
            keys.extend(draw_end_markers(&mut chart, run)?);
            side_legend(&legend_area, &keys)
        },
    )
}

/// The map's blocked cells as rectangles, one per run of blocked cells in a row, in metres.
fn obstacle_rects(map: &OccupancyGrid) -> Vec<[(f64, f64); 2]> {
    let (o, r) = (map.origin_m(), map.resolution_m());
    let mut rects = Vec::new();
    for y in 0..map.height() {
        let top = o.y + (map.height() - y) as f64 * r;
        let mut x = 0;
        while x < map.width() {
            if map.is_blocked(Cell::new(x, y)) {
                let x0 = x;
                while x < map.width() && map.is_blocked(Cell::new(x, y)) {
                    x += 1;
                }
                rects.push([(o.x + x0 as f64 * r, top), (o.x + x as f64 * r, top - r)]);
            } else {
                x += 1;
            }
        }
    }
    rects
}

/// Widens the shorter range so one metre is as many pixels on both axes.
fn equal_scale(x: Range<f64>, y: Range<f64>, w_px: u32, h_px: u32) -> (Range<f64>, Range<f64>) {
    let m_per_px = ((x.end - x.start) / f64::from(w_px.max(1)))
        .max((y.end - y.start) / f64::from(h_px.max(1)));
    let widen = |r: Range<f64>, px: u32| {
        let (mid, half) = (0.5 * (r.start + r.end), 0.5 * m_per_px * f64::from(px));
        mid - half..mid + half
    };
    (widen(x, w_px), widen(y, h_px))
}

/// The reference centroid's path, dashed; false if the run tracked none.
fn draw_reference_path<'a, 'b: 'a, X, Y>(
    chart: &mut Chart<'a, 'b, X, Y>,
    series: &Series,
) -> Result<bool>
where
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    let points: Vec<(f64, f64)> =
        finite(series.reference.iter().flatten().map(|r| (r[0], r[1]))).collect();
    if points.is_empty() {
        return Ok(false);
    }
    chart.draw_series(DashedLineSeries::new(points, 10, 6, BLACK.stroke_width(2)))?;
    Ok(true)
}

/// The graph's edges between the last positions of the agents then in the flock: the
/// formation reached. Returns the time drawn.
fn draw_final_graph<'a, 'b: 'a, X, Y>(
    chart: &mut Chart<'a, 'b, X, Y>,
    run: &Run<'_>,
    style: ShapeStyle,
) -> Result<Option<f64>>
where
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    let series = run.series;
    let (Some(last), Some(&t)) = (series.agents.last(), series.times.last()) else {
        return Ok(None);
    };
    let edges = edges_at(run.s, &run.flock, t)
        .into_iter()
        .filter_map(|(i, j)| {
            let (a, b) = (last.get(i)?, last.get(j)?);
            let seg: Vec<(f64, f64)> = finite([(a[0], a[1]), (b[0], b[1])].into_iter()).collect();
            (seg.len() == 2).then(|| PathElement::new(seg, style))
        });
    chart.draw_series(edges)?;
    Ok(Some(t))
}

/// Start markers (hollow), end markers (filled) of the agents in the flock at the end, and a
/// cross where each agent out of it at the end was last in it. Returns their legend entries.
fn draw_end_markers<'a, 'b: 'a, X, Y>(
    chart: &mut Chart<'a, 'b, X, Y>,
    run: &Run<'_>,
) -> Result<Vec<(String, Key)>>
where
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    let series = run.series;
    let (Some(first), Some(&t_end)) = (series.agents.first(), series.times.last()) else {
        return Ok(Vec::new());
    };
    let at = |k: usize, i: usize| {
        series
            .agents
            .get(k)?
            .get(i)
            .map(|a| (a[0], a[1]))
            .filter(|(x, y)| x.is_finite() && y.is_finite())
    };
    let n = series.ids.len();
    let starts = (0..n).filter_map(|i| {
        let p = first.get(i).map(|a| (a[0], a[1]))?;
        Some(Circle::new(p, 7, colour(i).stroke_width(2)))
    });
    chart.draw_series(starts)?;
    let (mut ends, mut lost) = (Vec::new(), Vec::new());
    for (i, &id) in series.ids.iter().enumerate() {
        let spans = run.flock.spans(id, &series.times);
        let Some(last) = spans.last().map(|s| s.end - 1) else {
            continue;
        };
        match at(last, i) {
            Some(p) if run.flock.contains(id, t_end) => {
                ends.push(Circle::new(p, 7, colour(i).filled()))
            }
            Some(p) => lost.push(Cross::new(p, 9, colour(i).stroke_width(3))),
            None => {}
        }
    }
    let mut keys = vec![
        ("start".to_string(), Key::Hollow(BLACK)),
        ("end".to_string(), Key::Filled(BLACK)),
    ];
    chart.draw_series(ends)?;
    if !lost.is_empty() {
        chart.draw_series(lost)?;
        keys.push(("lost (out of the flock)".to_string(), Key::Cross(BLACK)));
    }
    Ok(keys)
}

/// Fig 4: centre of pattern and r_d against time, x above and y below; the legend in a strip
/// of its own above both, where it covers no curve.
fn fig4_centroid(run: &Run<'_>, path: &Path) -> Result<()> {
    let centre = centre_of_pattern(run);
    let tracking = run.series.reference.iter().any(Option::is_some);
    let title = run.title(if tracking {
        "Fig. 4 — centre of pattern and desired trajectory"
    } else {
        "Fig. 4 — centre of pattern (no reference tracked)"
    });
    figure(path, (SIZE.0, 900 + STRIP_LEGEND_H), &title, |area| {
        let (strip, body) = area.split_vertically(STRIP_LEGEND_H);
        let mut keys = vec![(
            "centre of pattern c = mean(p_i − P_i)".to_string(),
            Key::Line(colour(0).stroke_width(3)),
        )];
        if tracking {
            keys.push((
                "r_d (desired)".to_string(),
                Key::Dashed(BLACK.stroke_width(2)),
            ));
        }
        strip_legend(&strip, &keys)?;
        let (top, bottom) = body.split_vertically(body.dim_in_pixel().1 / 2);
        centroid_axis(&top, run.series, &centre, 0, "x [m]")?;
        centroid_axis(&bottom, run.series, &centre, 1, "y [m]")
    })
}

/// One coordinate (`k` = 0 for x, 1 for y) of the centre of pattern and of r_d.
fn centroid_axis(
    area: &Area<'_>,
    series: &Series,
    centre: &[Option<[f64; 2]>],
    k: usize,
    y_desc: &str,
) -> Result<()> {
    let t = &series.times;
    let reference: Vec<(f64, f64)> = finite(
        t.iter()
            .zip(&series.reference)
            .filter_map(|(&t, r)| r.map(|r| (t, r[k]))),
    )
    .collect();
    let centre: Vec<(f64, f64)> = t
        .iter()
        .zip(centre)
        .filter_map(|(&t, c)| c.map(|c| (t, c[k])))
        .collect();
    let y = padded(centre.iter().chain(&reference).map(|p| p.1));
    let mut chart = axes(area, time_range(series), y, ["t [s]", y_desc], [None, None])?;
    curve(&mut chart, centre.into_iter(), colour(0), None)?;
    if !reference.is_empty() {
        chart.draw_series(DashedLineSeries::new(
            reference,
            10,
            6,
            BLACK.stroke_width(2),
        ))?;
    }
    Ok(())
}

/// Fig 5: formation error max_ij |(p_i − p_j) − (P_i − P_j)| on a log axis with the summary's
/// thresholds dashed, and the centroid error |c − r_d| when tracking.
fn fig5_formation_error(run: &Run<'_>, path: &Path) -> Result<()> {
    let series = run.series;
    let t = &series.times;
    let centre = centre_of_pattern(run);
    let centroid_error: Vec<(f64, f64)> = t
        .iter()
        .zip(centre.iter().zip(&series.reference))
        .filter_map(|(&t, (c, r))| {
            let (c, r) = (c.as_ref()?, r.as_ref()?);
            Some((t, (c[0] - r[0]).hypot(c[1] - r[1])))
        })
        .collect();
    let values = series
        .formation_error
        .iter()
        .copied()
        .chain(centroid_error.iter().map(|p| p.1));
    let y = log_range(values.chain(FORMATION_THRESHOLDS_M));
    let floor = y.start;
    figure(
        path,
        SIZE,
        &run.title("Fig. 5 — formation error"),
        |area| {
            let mut chart = axes(
                area,
                time_range(series),
                y.log_scale(),
                ["t [s]", "error [m]"],
                [None, Some(&decade)],
            )?;
            let clamp = |(t, e): (f64, f64)| (t, e.max(floor));
            let formation = t
                .iter()
                .copied()
                .zip(series.formation_error.iter().copied());
            let label = "formation error max|(p_i − p_j) − (P_i − P_j)|".to_owned();
            curve(&mut chart, formation.map(clamp), colour(0), Some(label))?;
            if !centroid_error.is_empty() {
                let label = "centroid error |c − r_d|".to_owned();
                curve(
                    &mut chart,
                    centroid_error.into_iter().map(clamp),
                    colour(4),
                    Some(label),
                )?;
            }
            let span = time_range(series);
            for (k, thr) in FORMATION_THRESHOLDS_M.into_iter().enumerate() {
                let style = [colour(3), colour(2), colour(1)][k % 3].stroke_width(2);
                chart
                    .draw_series(DashedLineSeries::new(
                        [(span.start, thr), (span.end, thr)],
                        10,
                        6,
                        style,
                    ))?
                    .label(format!("{thr} m threshold"))
                    .legend(line_key(style));
            }
            legend(&mut chart, SeriesLabelPosition::UpperRight)
        },
    )
}

/// A count's tick label: whole numbers without a fraction (`50`, not `50.0`).
fn count(v: &f64) -> String {
    if v.fract() == 0.0 {
        format!("{v:.0}")
    } else {
        format!("{v:.1}")
    }
}

/// A decade tick as "0.01" near 1 and "1e-5" far from it (plotters prints 9.9999999e-5).
fn decade(v: &f64) -> String {
    let rounded = format!("{v:.0e}");
    match rounded.parse::<f64>() {
        Ok(r) if (1e-3..1e4).contains(&r) => format!("{r}"),
        _ => rounded,
    }
}

/// Whole decades around the positive finite values, at most 12 below the largest.
fn log_range(values: impl IntoIterator<Item = f64>) -> std::ops::Range<f64> {
    let (lo, hi) = values
        .into_iter()
        .filter(|v| v.is_finite() && *v > 0.0)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo > hi {
        return 1e-3..1.0;
    }
    let top = hi.log10().ceil();
    let bottom = lo.log10().floor().max(top - 12.0).min(top - 1.0);
    10f64.powf(bottom)..10f64.powf(top)
}

fn fig6_vx(run: &Run<'_>, path: &Path) -> Result<()> {
    sample_figure(
        run,
        path,
        2,
        1.0,
        "Fig. 6 — velocities of the agents in x",
        "vx [m/s]",
    )
}

fn fig7_vy(run: &Run<'_>, path: &Path) -> Result<()> {
    sample_figure(
        run,
        path,
        3,
        1.0,
        "Fig. 7 — velocities of the agents in y",
        "vy [m/s]",
    )
}

/// Not in the paper: the roll angle of every agent in turns, θ / 2π. The law's transient
/// loops: on the paper scenario every agent ends at −2 turns (SPEC §2).
fn fig8_roll(run: &Run<'_>, path: &Path) -> Result<()> {
    sample_figure(
        run,
        path,
        4,
        1.0 / std::f64::consts::TAU,
        "Fig. 8 — roll angle of the agents (not in the paper)",
        "θ / 2π [turns]",
    )
}

/// Component `k` of `[x, y, vx, vy, θ]`, times `scale`, of every agent against time, while
/// it is in the flock.
fn sample_figure(
    run: &Run<'_>,
    path: &Path,
    k: usize,
    scale: f64,
    what: &str,
    y_desc: &str,
) -> Result<()> {
    let series = run.series;
    let y = padded(series.agents.iter().flatten().map(|a| a[k] * scale));
    figure(path, SIZE, &run.title(what), |area| {
        let mut chart = axes(area, time_range(series), y, ["t [s]", y_desc], [None, None])?;
        for i in 0..series.ids.len() {
            agent_curve(&mut chart, run, i, |t, a| (t, a[k] * scale), true)?;
        }
        legend(&mut chart, SeriesLabelPosition::UpperRight)
    })
}

/// A generic figure for benchmarks: each named series as a line with point markers, log
/// y axis (the figures span orders of magnitude), linear x. Zeros, which a log axis cannot
/// show, sit on the bottom edge.
pub fn xy_log_plot(
    path: &Path,
    title: &str,
    descs: [&str; 2],
    series: &[(String, Vec<(f64, f64)>)],
) -> Result<()> {
    crate::fonts::register();
    let xs = series.iter().flat_map(|(_, p)| p.iter().map(|q| q.0));
    let ys = series
        .iter()
        .flat_map(|(_, p)| p.iter().map(|q| q.1))
        .filter(|v| *v > 0.0);
    let y = log_range(ys);
    let floor = y.start;
    let lift = move |&(x, v): &(f64, f64)| (x, if v > 0.0 { v } else { floor });
    figure(path, SIZE, title, |area| {
        let mut chart = axes(
            area,
            padded(xs),
            y.log_scale(),
            descs,
            [Some(&count), Some(&decade)],
        )?;
        for (k, (label, points)) in series.iter().enumerate() {
            let style = colour(k).stroke_width(2);
            chart
                .draw_series(LineSeries::new(points.iter().map(lift), style))?
                .label(label.clone())
                .legend(line_key(style));
            chart.draw_series(
                points
                    .iter()
                    .map(lift)
                    .map(|p| Circle::new(p, 4, colour(k).filled())),
            )?;
        }
        legend(&mut chart, SeriesLabelPosition::UpperRight)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use vtolflock_common::scenario::Overrides;

    const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];

    fn temp_dir(tag: &str) -> PathBuf {
        std::env::temp_dir().join(format!("vtolflock-plot-{tag}-{}", std::process::id()))
    }

    fn scenario(file: &str, duration_s: f64) -> Scenario {
        let s = match file {
            "" => Scenario::paper().expect("paper scenario"),
            f => Scenario::from_path(
                &Path::new(env!("CARGO_MANIFEST_DIR"))
                    .join("scenarios")
                    .join(f),
            )
            .expect("scenario file"),
        };
        s.with_overrides(&Overrides {
            duration_s: Some(duration_s),
            ..Default::default()
        })
        .expect("duration override")
    }

    fn run_of<'a>(s: &'a Scenario, report: &'a vtolflock_world::report::RunReport) -> Run<'a> {
        Run {
            s,
            series: &report.series,
            flock: Membership::new(&report.faults),
            map: s.mission.as_ref().map(|m| m.load_map().expect("map")),
        }
    }

    #[test]
    fn draws_five_distinct_pngs_for_a_short_paper_run() {
        let s = scenario("", 2.0);
        let report = crate::sim::simulate(&s, |_| {}).expect("simulate");
        let dir = temp_dir("figures");
        let files = flock_figures(&s, &report.series, &report.faults, &dir).expect("figures");
        let names: Vec<_> = files
            .iter()
            .map(|p| p.file_name().and_then(|n| n.to_str()).unwrap_or(""))
            .collect();
        assert_eq!(names, FIGURES.map(|(n, _)| n));
        let bytes: Vec<Vec<u8>> = files
            .iter()
            .map(|p| std::fs::read(p).expect("read png"))
            .collect();
        for (p, b) in files.iter().zip(&bytes) {
            assert_eq!(
                b.get(..8),
                Some(&PNG_SIGNATURE[..]),
                "{} is not a PNG",
                p.display()
            );
            assert!(
                b.len() > 8 * 1024,
                "{} is only {} bytes",
                p.display(),
                b.len()
            );
        }
        for i in 0..bytes.len() {
            for j in i + 1..bytes.len() {
                assert_ne!(
                    bytes[i],
                    bytes[j],
                    "{} and {} are identical",
                    files[i].display(),
                    files[j].display()
                );
            }
        }
        std::fs::remove_dir_all(&dir).expect("remove temp dir");
    }

    #[test]
    fn an_empty_series_is_refused() {
        let s = Scenario::paper().expect("paper scenario");
        let empty = Series::new(vec![1, 2], 0);
        let err = flock_figures(&s, &empty, &[], &temp_dir("empty")).expect_err("empty series");
        assert!(err.to_string().contains("no samples"), "{err}");
    }

    /// Issue 14, item 9: `paper-kill5`'s "graph at t = 20 s" drew agent 5's edges to where it
    /// was parked at 8 s; the graph of a time is the flock's of that time.
    #[test]
    fn the_graph_at_the_end_leaves_out_a_lost_agent() {
        let s = scenario("paper-kill5.toml", 10.0);
        let report = crate::sim::simulate(&s, |_| {}).expect("simulate");
        let run = run_of(&s, &report);
        assert!(run.flock.contains(5, 7.999) && !run.flock.contains(5, 8.0));
        assert!(run.flock.contains(4, 10.0));
        // Edges 1-2, 1-3, 2-4 (vertex indices 0-1, 0-2, 1-3) remain; 2-5, 3-5, 4-5 go.
        assert_eq!(edges_at(&s, &run.flock, 10.0), [(0, 1), (0, 2), (1, 3)]);
        assert_eq!(edges_at(&s, &run.flock, 7.0).len(), 6);
        // Fig 4's centre of pattern is the flock's: agent 5 parked at 8 s pulled it 0.76 m off
        // r_d; the four left are 0.023 m from it at 10 s (the law's own tracking error).
        let centre = centre_of_pattern(&run);
        let (c, r) = (
            centre.last().copied().flatten().expect("a centre"),
            report
                .series
                .reference
                .last()
                .copied()
                .flatten()
                .expect("r_d"),
        );
        assert!(
            (c[0] - r[0]).hypot(c[1] - r[1]) < 0.1,
            "c = {c:?}, r_d = {r:?}"
        );
        let spans = run.flock.spans(5, &report.series.times);
        assert_eq!(spans.len(), 1);
        assert!(
            (report.series.times[spans[0].end] - 8.0).abs() < 1e-9,
            "{spans:?}"
        );
        let dir = temp_dir("kill5");
        flock_figures(&s, &report.series, &report.faults, &dir).expect("figures");
        std::fs::remove_dir_all(&dir).expect("remove temp dir");
    }

    /// Issue 14, item 9: a mission's Fig 3 drew the paths alone; it shows the whole map (its
    /// obstacles), the goal and the planner's start.
    #[test]
    fn a_missions_fig3_shows_the_map_the_goal_and_the_start() {
        let s = scenario("room-mission.toml", 1.0);
        let report = crate::sim::simulate(&s, |_| {}).expect("simulate");
        let run = run_of(&s, &report);
        let map = run.map.as_ref().expect("a map");
        let (x, y) = fig3_extent(&run);
        let (o, size) = (map.origin_m(), map.size_m());
        let m = s.mission.as_ref().expect("mission");
        for (range, lo, hi, goal) in [
            (&x, o.x, o.x + size.x, m.goal[0]),
            (&y, o.y, o.y + size.y, m.goal[1]),
        ] {
            assert!(
                range.start <= lo && hi <= range.end,
                "{range:?} vs map {lo}..{hi}"
            );
            assert!(range.contains(&goal));
        }
        // A large map around short paths: the map near them, goal and start included.
        let s = scenario("arena-mission.toml", 1.0);
        let report = crate::sim::simulate(&s, |_| {}).expect("simulate");
        let arena = run_of(&s, &report);
        let (x, y) = fig3_extent(&arena);
        let size = arena.map.as_ref().expect("a map").size_m();
        let m = s.mission.as_ref().expect("mission");
        assert!(x.end - x.start < size.x && x.contains(&m.goal[0]) && y.contains(&m.goal[1]));
        let rects = obstacle_rects(map);
        assert!(!rects.is_empty());
        let blocked = map.blocked_flags().iter().filter(|b| **b).count() as f64;
        let area: f64 = rects
            .iter()
            .map(|[a, b]| (b.0 - a.0).abs() * (b.1 - a.1).abs())
            .sum();
        let cell = map.resolution_m() * map.resolution_m();
        assert!(
            (area / cell - blocked).abs() < 1e-6 * blocked,
            "every blocked cell, once"
        );
        let dir = temp_dir("mission");
        flock_figures(&s, &report.series, &report.faults, &dir).expect("figures");
        std::fs::remove_dir_all(&dir).expect("remove temp dir");
    }

    /// Issue 14, item 9: every figure's title names its scenario.
    #[test]
    fn titles_name_the_scenario() {
        let s = scenario("paper-kill5.toml", 1.0);
        let report = crate::sim::simulate(&s, |_| {}).expect("simulate");
        assert_eq!(
            run_of(&s, &report).title("Fig. 5 — formation error"),
            "Fig. 5 — formation error (scenario paper-kill5)"
        );
    }

    #[test]
    fn log_range_spans_whole_decades() {
        let r = log_range([0.003, 0.05, 2.0]);
        assert!(
            (r.start - 1e-3).abs() < 1e-15 && (r.end - 10.0).abs() < 1e-12,
            "{r:?}"
        );
        let r = log_range([0.0, f64::NAN]);
        assert_eq!(r, 1e-3..1.0);
    }

    #[test]
    fn counts_print_whole() {
        assert_eq!(count(&50.0), "50");
        assert_eq!(count(&0.0), "0");
        assert_eq!(count(&2.5), "2.5");
    }

    #[test]
    fn decades_print_short() {
        assert_eq!(decade(&9.999_999_9e-5), "1e-4");
        assert_eq!(decade(&0.010_000_000_2), "0.01");
        assert_eq!(decade(&100.0), "100");
        assert_eq!(decade(&1e-8), "1e-8");
    }

    #[test]
    fn equal_scale_gives_one_metre_per_pixel_ratio_on_both_axes() {
        let (x, y) = equal_scale(0.0..10.0, 0.0..2.0, 500, 400);
        let (sx, sy) = ((x.end - x.start) / 500.0, (y.end - y.start) / 400.0);
        assert!(
            (sx - sy).abs() < 1e-12 && (x.start, x.end) == (0.0, 10.0),
            "{x:?} {y:?}"
        );
    }
}
