//! `vtolflock fce-log FILE.log.gz`: FCE offline on a CARMEN laser log, the paper's Fig 6.
//!
//! Parses the `FLASER` lines (no-return readings clipped to 5 m), runs FCE on every window of
//! `--window` scans, and compares the FCE heading with the recorded direction of travel. Prints a
//! markdown table of the angular error on straights and at corners for each centring, and writes
//! a PNG of the recorded path against the integrated FCE paths (and `--json` if given).

use std::path::PathBuf;

use anyhow::{Context, Result};
use serde::Serialize;
use vtolflock_planner::carmen::{CarmenParams, load_log};
use vtolflock_planner::fce::{Centring, FceParams};
use vtolflock_planner::fig6::{ErrorStats, Fig6Params, Fig6Report, compare};

use super::plan_plot::{Series, trajectories};

/// Arguments of `vtolflock fce-log`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// CARMEN log (`.log` or `.log.gz`).
    pub log: PathBuf,
    /// FCE window length n (scans).
    #[arg(long, default_value_t = 10)]
    pub window: usize,
    /// Path distance that defines the recorded direction of travel, m.
    #[arg(long, default_value_t = 1.0)]
    pub lookahead_m: f64,
    /// Ranges above this are clipped to it, m.
    #[arg(long, default_value_t = 5.0)]
    pub clip_range_m: f64,
    /// PNG output (default: the log's name with `.fce.png`, in the current directory).
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Also write the per-window results as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

#[derive(Serialize)]
struct Out<'a> {
    log: String,
    scans: usize,
    centring: &'static str,
    report: &'a Fig6Report,
}

fn cell(s: &ErrorStats) -> String {
    format!(
        "{} | {:.1} | {:.1} | {:.1}",
        s.count, s.mean_deg, s.median_deg, s.p90_deg
    )
}

pub fn execute(args: Args) -> Result<()> {
    let frames = load_log(
        &args.log,
        &CarmenParams {
            clip_range_m: args.clip_range_m,
        },
    )
    .with_context(|| format!("reading {}", args.log.display()))?;
    let name = args
        .log
        .file_name()
        .map_or_else(|| "log".to_owned(), |n| n.to_string_lossy().into_owned());
    println!(
        "{name}: {} scans of {} beams; window {}, lookahead {} m; |error| in degrees\n",
        frames.len(),
        frames[0].ranges_m.len(),
        args.window,
        args.lookahead_m
    );
    println!(
        "| centring | straight n | mean | median | p90 | corner n | mean | median | p90 | all n | mean | median | p90 | no direction |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    let mut reports = Vec::new();
    for centring in [Centring::Uncentred, Centring::MeanCentred] {
        let params = Fig6Params {
            fce: FceParams {
                window_len: args.window,
                centring,
            },
            lookahead_m: args.lookahead_m,
            ..Fig6Params::default()
        };
        let r = compare(&frames, &params);
        println!(
            "| {} | {} | {} | {} | {} |",
            centring.name(),
            cell(&r.straight),
            cell(&r.corner),
            cell(&r.all),
            r.undefined
        );
        reports.push((centring, r));
    }
    let png = args.png.clone().unwrap_or_else(|| {
        PathBuf::from(format!(
            "{}.fce.png",
            name.trim_end_matches(".gz").trim_end_matches(".log")
        ))
    });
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
    if let Some(path) = &args.json {
        let out: Vec<Out<'_>> = reports
            .iter()
            .map(|(c, r)| Out {
                log: name.clone(),
                scans: frames.len(),
                centring: c.name(),
                report: r,
            })
            .collect();
        std::fs::write(path, serde_json::to_string_pretty(&out)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
