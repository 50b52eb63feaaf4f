//! `vtolflock fce-log [LOG...]`: plain FCE (no goal term) offline on CARMEN laser logs, the
//! paper's Fig 6.
//!
//! Without a log it runs the two logs built into the binary (csail, then intel; [`crate::data`]).
//! For each log: parses the `FLASER` lines (no-return readings clipped to `--clip-range-m`), runs
//! FCE on every window of `--window` scans, and compares the FCE heading with the recorded
//! direction of travel, for each centring. stdout: a markdown table per log of the angular error
//! on straights and at corners, or with `--format json` one JSON array (see `--help`). Writes a
//! PNG per log into `--out` (the recorded path against the integrated FCE paths), and every
//! window's result to `--json` if given.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::Serialize;
use vtolflock_planner::carmen::{CarmenParams, LaserFrame, load_log, parse_log};
use vtolflock_planner::fce::{Centring, FceParams};
use vtolflock_planner::fig6::{ErrorStats, Fig6Params, Fig6Report, compare};

use super::plan_plot::{Series, trajectories};
use crate::{Format, data};

/// Arguments of `vtolflock fce-log`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// CARMEN logs (`.log` or `.log.gz`); none: the csail and intel logs built into the binary.
    pub logs: Vec<PathBuf>,
    /// FCE window length n (scans).
    #[arg(long, default_value_t = 10)]
    pub window: usize,
    /// Path distance that defines the recorded direction of travel, m.
    #[arg(long, default_value_t = 1.0)]
    pub lookahead_m: f64,
    /// Ranges above this are clipped to it, m.
    #[arg(long, default_value_t = 5.0)]
    pub clip_range_m: f64,
    /// Directory for the PNGs, one `<log>.fce.png` per log (created if missing).
    #[arg(long, default_value = ".", value_name = "DIR")]
    pub out: PathBuf,
    /// Also write every window's result, for every log and centring, as JSON here.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
}

/// One centring's statistics.
#[derive(Serialize)]
struct CentringResult {
    centring: &'static str,
    straight: ErrorStats,
    corner: ErrorStats,
    all: ErrorStats,
    no_direction: usize,
}

/// One log's line of the JSON output.
#[derive(Serialize)]
struct LogResult {
    log: String,
    scans: usize,
    beams: usize,
    window: usize,
    lookahead_m: f64,
    png: String,
    centrings: Vec<CentringResult>,
}

/// A log's every window, for `--json`.
#[derive(Serialize)]
struct Windows<'a> {
    log: &'a str,
    centring: &'static str,
    report: &'a Fig6Report,
}

fn cell(s: &ErrorStats) -> String {
    format!(
        "{} | {:.1} | {:.1} | {:.1}",
        s.count, s.mean_deg, s.median_deg, s.p90_deg
    )
}

/// The frames of a log file or of a built-in log, and its name.
fn frames(
    source: Result<&Path, data::Embedded>,
    params: &CarmenParams,
) -> Result<(Vec<LaserFrame>, String)> {
    let (frames, name) = match source {
        Ok(path) => {
            let frames = load_log(path, params)
                .with_context(|| format!("reading log{}", data::relative_hint(path)))?;
            let name = path
                .file_name()
                .map_or_else(|| "log".to_owned(), |n| n.to_string_lossy().into_owned());
            (frames, name)
        }
        Err(e) => {
            let reader = std::io::BufReader::new(flate2::read::MultiGzDecoder::new(e.bytes));
            let frames = parse_log(reader, &e.origin(), params)?;
            let name = Path::new(e.name)
                .file_name()
                .map_or_else(|| e.name.to_owned(), |n| n.to_string_lossy().into_owned());
            (frames, name)
        }
    };
    let Some(first) = frames.first() else {
        anyhow::bail!("{name}: no FLASER lines: not a CARMEN laser log");
    };
    let beams = first.ranges_m.len();
    if let Some(f) = frames.iter().find(|f| f.ranges_m.len() != beams) {
        anyhow::bail!(
            "{name}: FLASER lines of {beams} and {} beams; one log must keep one laser",
            f.ranges_m.len()
        );
    }
    Ok((frames, name))
}

pub fn execute(args: Args, format: Format) -> Result<()> {
    anyhow::ensure!(args.window >= 1, "--window must be at least 1, got 0");
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating --out {}", args.out.display()))?;
    let params = CarmenParams {
        clip_range_m: args.clip_range_m,
    };
    let sources: Vec<Result<&Path, data::Embedded>> = if args.logs.is_empty() {
        data::CARMEN_LOGS.iter().map(|e| Err(*e)).collect()
    } else {
        args.logs.iter().map(|p| Ok(p.as_path())).collect()
    };
    let mut results = Vec::new();
    let mut windows = Vec::new();
    for source in sources {
        let (frames, name) = frames(source, &params)?;
        let beams = frames[0].ranges_m.len();
        let reports: Vec<(Centring, Fig6Report)> = [Centring::Uncentred, Centring::MeanCentred]
            .into_iter()
            .map(|centring| {
                let p = Fig6Params {
                    fce: FceParams {
                        window_len: args.window,
                        centring,
                    },
                    lookahead_m: args.lookahead_m,
                    ..Fig6Params::default()
                };
                (centring, compare(&frames, &p))
            })
            .collect();
        let stem = name.trim_end_matches(".gz").trim_end_matches(".log");
        let png = args.out.join(format!("{stem}.fce.png"));
        let mut series = vec![Series {
            label: "recorded".to_owned(),
            points: &reports[0].1.recorded_path,
        }];
        for (c, r) in &reports {
            series.push(Series {
                label: format!("FCE integrated ({})", c.name()),
                points: &r.fce_path,
            });
        }
        trajectories(
            &png,
            &format!("{name}: recorded path vs integrated FCE"),
            &series,
        )?;
        eprintln!("wrote {}", png.display());
        if format == Format::Text {
            println!(
                "\n{name}: {} scans of {beams} beams; window {}, lookahead {} m; |error| in degrees\n",
                frames.len(),
                args.window,
                args.lookahead_m
            );
            println!(
                "| centring | straight n | mean | median | p90 | corner n | mean | median | p90 | all n | mean | median | p90 | no direction |"
            );
            println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
            for (c, r) in &reports {
                println!(
                    "| {} | {} | {} | {} | {} |",
                    c.name(),
                    cell(&r.straight),
                    cell(&r.corner),
                    cell(&r.all),
                    r.undefined
                );
            }
        }
        results.push(LogResult {
            log: name.clone(),
            scans: frames.len(),
            beams,
            window: args.window,
            lookahead_m: args.lookahead_m,
            png: png.display().to_string(),
            centrings: reports
                .iter()
                .map(|(c, r)| CentringResult {
                    centring: c.name(),
                    straight: r.straight,
                    corner: r.corner,
                    all: r.all,
                    no_direction: r.undefined,
                })
                .collect(),
        });
        windows.push((name, reports));
    }
    if let Some(path) = &args.json {
        let all: Vec<Windows<'_>> = windows
            .iter()
            .flat_map(|(log, reports)| {
                reports.iter().map(move |(c, r)| Windows {
                    log,
                    centring: c.name(),
                    report: r,
                })
            })
            .collect();
        std::fs::write(path, serde_json::to_string_pretty(&all)?)
            .with_context(|| format!("writing --json {}", path.display()))?;
        eprintln!("wrote {}", path.display());
    }
    if format == Format::Json {
        println!("{}", serde_json::to_string_pretty(&results)?);
    }
    Ok(())
}
