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
use std::path::{Path, PathBuf};
use vtolflock_common::scenario::Scenario;
use vtolflock_world::metrics::FORMATION_THRESHOLDS_M;
use vtolflock_world::report::Series;

type Area<'b> = DrawingArea<BitMapBackend<'b>, Shift>;
type Chart<'a, 'b, X, Y> = ChartContext<'a, BitMapBackend<'b>, Cartesian2d<X, Y>>;
type Figure = fn(&Scenario, &Series, &Path) -> Result<()>;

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
/// Pixel size of the x–y trajectory figure (equal scale on both axes).
const TRAJECTORY_SIZE: (u32, u32) = (1000, 1000);
const MARGIN: u32 = 15;
const X_LABEL_AREA: u32 = 55;
const Y_LABEL_AREA: u32 = 80;
const FONT: &str = "sans-serif";
/// Fraction of the data span added on each side of an axis.
const PAD: f64 = 0.05;
/// Least on-screen distance between the points of a drawn curve, px.
const MIN_STEP_PX: i32 = 3;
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

/// Draws Figs 3-7 into `dir` (created if missing) and returns the paths written.
///
/// # Errors
/// An empty series, or a file that cannot be drawn or written (named in the error).
pub fn flock_figures(s: &Scenario, series: &Series, dir: &Path) -> Result<Vec<PathBuf>> {
    if series.times.is_empty() || series.ids.is_empty() {
        bail!(
            "no samples to plot: the series has {} samples of {} agents",
            series.times.len(),
            series.ids.len()
        );
    }
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    crate::fonts::register();
    let mut written = Vec::with_capacity(FIGURES.len());
    for (name, draw) in FIGURES {
        let path = dir.join(name);
        draw(s, series, &path).with_context(|| format!("drawing {}", path.display()))?;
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

/// A chart on `area` with the common margins, grid and axis descriptions.
fn axes<'a, 'b, X, Y>(
    area: &'a Area<'b>,
    x: X,
    y: Y,
    [x_desc, y_desc]: [&str; 2],
    y_fmt: Option<&dyn Fn(&f64) -> String>,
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

/// A labelled solid line through the finite `points`, thinned so that kept points are at
/// least `MIN_STEP_PX` apart on screen: plotters mitres every join, and sub-pixel segments
/// turn those joins into spikes.
fn curve<'a, 'b: 'a, X, Y>(
    chart: &mut Chart<'a, 'b, X, Y>,
    points: impl Iterator<Item = (f64, f64)>,
    colour: RGBColor,
    label: String,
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
    chart
        .draw_series(LineSeries::new(kept, colour.stroke_width(2)))?
        .label(label)
        .legend(line_key(colour.stroke_width(3)));
    Ok(())
}

/// The finite values' range, padded by `PAD` on each side; never empty.
fn padded(values: impl IntoIterator<Item = f64>) -> std::ops::Range<f64> {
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

fn time_range(series: &Series) -> std::ops::Range<f64> {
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

/// c = mean_i(p_i − P_i) per sample, m.
fn centre_of_pattern(s: &Scenario, series: &Series) -> Vec<[f64; 2]> {
    let n = s.agents.len().max(1) as f64;
    let (ox, oy) = s
        .agents
        .iter()
        .fold((0.0, 0.0), |(x, y), a| (x + a.offset[0], y + a.offset[1]));
    series
        .agents
        .iter()
        .map(|sample| {
            let (sx, sy) = sample
                .iter()
                .fold((0.0, 0.0), |(x, y), a| (x + a[0], y + a[1]));
            [(sx - ox) / n, (sy - oy) / n]
        })
        .collect()
}

/// Fig 3: x–y paths of every agent on equal-scale axes, start (hollow) and end (filled)
/// markers, the reference path and the communication graph at the last sample.
fn fig3_trajectories(s: &Scenario, series: &Series, path: &Path) -> Result<()> {
    let xs = series.agents.iter().flatten().map(|a| a[0]);
    let ys = series.agents.iter().flatten().map(|a| a[1]);
    let rx = series.reference.iter().flatten().map(|r| r[0]);
    let ry = series.reference.iter().flatten().map(|r| r[1]);
    let (x, y) = (padded(xs.chain(rx)), padded(ys.chain(ry)));
    figure(
        path,
        TRAJECTORY_SIZE,
        "Fig. 3 — trajectories of the agents",
        |area| {
            let (w, h) = area.dim_in_pixel();
            let (x, y) = equal_scale(
                x,
                y,
                w - 2 * MARGIN - Y_LABEL_AREA,
                h - 2 * MARGIN - X_LABEL_AREA,
            );
            let mut chart = axes(area, x, y, ["x [m]", "y [m]"], None)?;
            for (i, id) in series.ids.iter().enumerate() {
                let points = series
                    .agents
                    .iter()
                    .filter_map(|sample| sample.get(i))
                    .map(|a| (a[0], a[1]));
                curve(&mut chart, points, colour(i), format!("agent {id}"))?;
            }
            draw_reference_path(&mut chart, series)?;
            draw_final_graph(&mut chart, s, series)?;
            draw_end_markers(&mut chart, series)?;
            legend(&mut chart, SeriesLabelPosition::UpperLeft)
        },
    )
}

/// Widens the shorter range so one metre is as many pixels on both axes.
fn equal_scale(
    x: std::ops::Range<f64>,
    y: std::ops::Range<f64>,
    w_px: u32,
    h_px: u32,
) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let m_per_px = ((x.end - x.start) / f64::from(w_px.max(1)))
        .max((y.end - y.start) / f64::from(h_px.max(1)));
    let widen = |r: std::ops::Range<f64>, px: u32| {
        let (mid, half) = (0.5 * (r.start + r.end), 0.5 * m_per_px * f64::from(px));
        mid - half..mid + half
    };
    (widen(x, w_px), widen(y, h_px))
}

fn draw_reference_path<'a, 'b: 'a, X, Y>(
    chart: &mut Chart<'a, 'b, X, Y>,
    series: &Series,
) -> Result<()>
where
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    let points: Vec<(f64, f64)> =
        finite(series.reference.iter().flatten().map(|r| (r[0], r[1]))).collect();
    if points.is_empty() {
        return Ok(());
    }
    let style = BLACK.stroke_width(2);
    chart
        .draw_series(DashedLineSeries::new(points, 10, 6, style))?
        .label("r_d (desired centroid)")
        .legend(line_key(style));
    Ok(())
}

/// The graph's edges between the agents' last positions: the formation reached.
fn draw_final_graph<'a, 'b: 'a, X, Y>(
    chart: &mut Chart<'a, 'b, X, Y>,
    s: &Scenario,
    series: &Series,
) -> Result<()>
where
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    let (Some(last), Some(t)) = (series.agents.last(), series.times.last()) else {
        return Ok(());
    };
    let style = BLACK.mix(0.6).stroke_width(2);
    let edges = s.graph.edges().iter().filter_map(|&(i, j)| {
        let (a, b) = (last.get(i)?, last.get(j)?);
        let seg: Vec<(f64, f64)> = finite([(a[0], a[1]), (b[0], b[1])].into_iter()).collect();
        (seg.len() == 2).then(|| PathElement::new(seg, style))
    });
    chart
        .draw_series(edges)?
        .label(format!("graph at t = {t:.1} s"))
        .legend(line_key(style));
    Ok(())
}

fn draw_end_markers<'a, 'b: 'a, X, Y>(
    chart: &mut Chart<'a, 'b, X, Y>,
    series: &Series,
) -> Result<()>
where
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    let (Some(first), Some(last)) = (series.agents.first(), series.agents.last()) else {
        return Ok(());
    };
    let at = |sample: &[[f64; 5]], i: usize| {
        sample
            .get(i)
            .map(|a| (a[0], a[1]))
            .filter(|(x, y)| x.is_finite() && y.is_finite())
    };
    let n = series.ids.len();
    let starts =
        (0..n).filter_map(|i| Some(Circle::new(at(first, i)?, 7, colour(i).stroke_width(2))));
    chart
        .draw_series(starts)?
        .label("start")
        .legend(|(x, y)| Circle::new((x + 12, y), 6, BLACK.stroke_width(2)));
    let ends = (0..n).filter_map(|i| Some(Circle::new(at(last, i)?, 7, colour(i).filled())));
    chart
        .draw_series(ends)?
        .label("end")
        .legend(|(x, y)| Circle::new((x + 12, y), 6, BLACK.filled()));
    Ok(())
}

/// Fig 4: centre of pattern and r_d against time, x above and y below.
fn fig4_centroid(s: &Scenario, series: &Series, path: &Path) -> Result<()> {
    let centre = centre_of_pattern(s, series);
    let title = if series.reference.iter().any(Option::is_some) {
        "Fig. 4 — centre of pattern and desired trajectory"
    } else {
        "Fig. 4 — centre of pattern (no reference tracked)"
    };
    figure(path, (SIZE.0, 900), title, |area| {
        let (top, bottom) = area.split_vertically(area.dim_in_pixel().1 / 2);
        centroid_axis(&top, series, &centre, 0, "x [m]")?;
        centroid_axis(&bottom, series, &centre, 1, "y [m]")
    })
}

/// One coordinate (`k` = 0 for x, 1 for y) of the centre of pattern and of r_d.
fn centroid_axis(
    area: &Area<'_>,
    series: &Series,
    centre: &[[f64; 2]],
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
    let y = padded(
        centre
            .iter()
            .map(|c| c[k])
            .chain(reference.iter().map(|p| p.1)),
    );
    let mut chart = axes(area, time_range(series), y, ["t [s]", y_desc], None)?;
    let name = ["x", "y"][k];
    let points = t.iter().zip(centre).map(|(&t, c)| (t, c[k]));
    curve(
        &mut chart,
        points,
        colour(0),
        format!("centre of pattern {name}"),
    )?;
    if !reference.is_empty() {
        let style = BLACK.stroke_width(2);
        chart
            .draw_series(DashedLineSeries::new(reference, 10, 6, style))?
            .label(format!("r_d {name} (desired)"))
            .legend(line_key(style));
    }
    legend(&mut chart, SeriesLabelPosition::LowerRight)
}

/// Fig 5: formation error max_ij |(p_i − p_j) − (P_i − P_j)| on a log axis with the summary's
/// thresholds dashed, and the centroid error |c − r_d| when tracking.
fn fig5_formation_error(s: &Scenario, series: &Series, path: &Path) -> Result<()> {
    let t = &series.times;
    let centre = centre_of_pattern(s, series);
    let centroid_error: Vec<(f64, f64)> = t
        .iter()
        .zip(centre.iter().zip(&series.reference))
        .filter_map(|(&t, (c, r))| r.map(|r| (t, (c[0] - r[0]).hypot(c[1] - r[1]))))
        .collect();
    let values = series
        .formation_error
        .iter()
        .copied()
        .chain(centroid_error.iter().map(|p| p.1));
    let y = log_range(values.chain(FORMATION_THRESHOLDS_M));
    let floor = y.start;
    figure(path, SIZE, "Fig. 5 — formation error", |area| {
        let mut chart = axes(
            area,
            time_range(series),
            y.log_scale(),
            ["t [s]", "error [m]"],
            Some(&decade),
        )?;
        let clamp = |(t, e): (f64, f64)| (t, e.max(floor));
        let formation = t
            .iter()
            .copied()
            .zip(series.formation_error.iter().copied());
        let label = "formation error max|(p_i − p_j) − (P_i − P_j)|".to_owned();
        curve(&mut chart, formation.map(clamp), colour(0), label)?;
        if !centroid_error.is_empty() {
            let label = "centroid error |c − r_d|".to_owned();
            curve(
                &mut chart,
                centroid_error.into_iter().map(clamp),
                colour(4),
                label,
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
    })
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

fn fig6_vx(_s: &Scenario, series: &Series, path: &Path) -> Result<()> {
    velocity_figure(
        series,
        path,
        2,
        "Fig. 6 — velocities of the agents in x",
        "vx [m/s]",
    )
}

fn fig7_vy(_s: &Scenario, series: &Series, path: &Path) -> Result<()> {
    velocity_figure(
        series,
        path,
        3,
        "Fig. 7 — velocities of the agents in y",
        "vy [m/s]",
    )
}

/// Not in the paper: the roll angle of every agent in turns, θ / 2π. The law's transient
/// loops: on the paper scenario every agent ends at −2 turns (SPEC §2).
fn fig8_roll(_s: &Scenario, series: &Series, path: &Path) -> Result<()> {
    sample_figure(
        series,
        path,
        4,
        1.0 / std::f64::consts::TAU,
        "Fig. 8 — roll angle of the agents (not in the paper)",
        "θ / 2π [turns]",
    )
}

/// Component `k` of `[x, y, vx, vy]` of every agent against time.
fn velocity_figure(
    series: &Series,
    path: &Path,
    k: usize,
    title: &str,
    y_desc: &str,
) -> Result<()> {
    sample_figure(series, path, k, 1.0, title, y_desc)
}

/// Component `k` of `[x, y, vx, vy, θ]` of every agent, times `scale`, against time.
fn sample_figure(
    series: &Series,
    path: &Path,
    k: usize,
    scale: f64,
    title: &str,
    y_desc: &str,
) -> Result<()> {
    let t = &series.times;
    let y = padded(series.agents.iter().flatten().map(|a| a[k] * scale));
    figure(path, SIZE, title, |area| {
        let mut chart = axes(area, time_range(series), y, ["t [s]", y_desc], None)?;
        for (i, id) in series.ids.iter().enumerate() {
            let points = t
                .iter()
                .zip(&series.agents)
                .filter_map(|(&t, sample)| Some((t, sample.get(i)?[k] * scale)));
            curve(&mut chart, points, colour(i), format!("agent {id}"))?;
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
        let mut chart = axes(area, padded(xs), y.log_scale(), descs, Some(&decade))?;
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

    #[test]
    fn draws_six_distinct_pngs_for_a_short_paper_run() {
        let s = Scenario::paper()
            .expect("paper scenario")
            .with_overrides(&Overrides {
                duration_s: Some(2.0),
                ..Default::default()
            })
            .expect("2 s override");
        let report = crate::sim::simulate(&s, |_| {}).expect("simulate");
        let dir = temp_dir("figures");
        let files = flock_figures(&s, &report.series, &dir).expect("figures");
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
        let err = flock_figures(&s, &empty, &temp_dir("empty")).expect_err("empty series");
        assert!(err.to_string().contains("no samples"), "{err}");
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
