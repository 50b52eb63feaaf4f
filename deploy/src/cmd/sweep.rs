//! `sweep`: the scenario in this process at each rate and for each sampling of the command
//! filter in u2, the transient's figures side by side: how the discrete loop converges to the
//! continuous-time one as the rate rises (docs/science.md, "Rate sweep").

use crate::{Format, sim};
use anyhow::{Context, Result};
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;
use vtolflock_common::scenario::{FilterSampling, Overrides, Scenario};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario file (TOML). Without one, the embedded paper scenario runs.
    pub scenario: Option<PathBuf>,
    /// World rates to run, Hz, comma-separated.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "500,1000,2000,4000,8000,16000,32000,64000"
    )]
    pub rates: Vec<f64>,
    /// Samplings of the command filter in u2 (`controller.filter_sampling`), comma-separated.
    #[arg(
        long,
        value_delimiter = ',',
        value_enum,
        default_value = "tick-average,start-of-tick"
    )]
    pub sampling: Vec<SamplingArg>,
    /// Override `duration_s`, s.
    #[arg(long)]
    pub duration_s: Option<f64>,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum SamplingArg {
    TickAverage,
    StartOfTick,
}

impl From<SamplingArg> for FilterSampling {
    fn from(a: SamplingArg) -> Self {
        match a {
            SamplingArg::TickAverage => Self::TickAverage,
            SamplingArg::StartOfTick => Self::StartOfTick,
        }
    }
}

/// One run of the sweep.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub sampling: &'static str,
    pub rate_hz: f64,
    /// `completed` or `diverged`.
    pub outcome: &'static str,
    /// Formation error at t = "5", "10", "20" s where reached, m.
    pub formation_error_at: BTreeMap<String, f64>,
    /// Keys "0.05", "0.01", "0.001" (m): below it for good from this time, s.
    pub time_to_formation: BTreeMap<String, Option<f64>>,
    pub centroid_error_final: Option<f64>,
    /// θ / 2π of every agent at the end, ascending id.
    pub final_turns: Vec<f64>,
    pub wall_time_s: f64,
}

#[derive(Debug, Serialize)]
struct Doc {
    scenario: String,
    duration_s: f64,
    rows: Vec<Row>,
}

/// Runs every (sampling, rate) pair in turn and prints the table.
///
/// # Errors
/// A scenario that does not load or an override it refuses (a rate outside [1, 100000] Hz).
pub fn execute(args: Args, format: Format) -> Result<u8> {
    let base = match &args.scenario {
        Some(p) => Scenario::from_path(p)?,
        None => Scenario::paper()?,
    };
    let doc = sweep(&base, &args)?;
    match format {
        Format::Json => println!("{}", serde_json::to_string_pretty(&doc)?),
        Format::Text => print!("{}", table(&doc)),
    }
    Ok(0)
}

fn sweep(base: &Scenario, args: &Args) -> Result<Doc> {
    let mut rows = Vec::new();
    let mut duration = base.duration_s;
    for &sampling in &args.sampling {
        for &rate in &args.rates {
            let mut s = base.clone().with_overrides(&Overrides {
                rate_hz: Some(rate),
                duration_s: args.duration_s,
                ..Overrides::default()
            })?;
            s.controller.filter_sampling = sampling.into();
            duration = s.duration_s;
            let started = Instant::now();
            let r = sim::simulate(&s, |_| {})
                .with_context(|| format!("simulating {:?} at {rate} Hz", s.name))?;
            let row = Row {
                sampling: s.controller.filter_sampling.as_str(),
                rate_hz: rate,
                outcome: r.outcome.name(),
                formation_error_at: r.metrics.formation_error_at_keyed(),
                time_to_formation: r.metrics.time_to_formation_keyed(),
                centroid_error_final: r.metrics.centroid_error_final,
                final_turns: r
                    .final_states
                    .iter()
                    .map(|(_, st)| st.theta / std::f64::consts::TAU)
                    .collect(),
                wall_time_s: started.elapsed().as_secs_f64(),
            };
            tracing::info!(
                sampling = row.sampling,
                rate,
                wall_s = row.wall_time_s,
                "sweep row done"
            );
            rows.push(row);
        }
    }
    Ok(Doc {
        scenario: base.name.clone(),
        duration_s: duration,
        rows,
    })
}

fn table(doc: &Doc) -> String {
    let mut o = String::new();
    let _ = writeln!(
        o,
        "scenario {:?}, {} s, in-process (vtolflock sim)\n",
        doc.scenario, doc.duration_s
    );
    let _ = writeln!(
        o,
        "| u2 sampling | rate | error at 5 s | at 10 s | at 20 s | < 0.05 m from | < 0.01 m from | < 1e-3 m from | centroid at end | turns | wall |"
    );
    let _ = writeln!(o, "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    let m = |v: Option<&f64>| v.map_or("—".to_string(), |e| format!("{e:.2e} m"));
    let s = |v: Option<&Option<f64>>| {
        v.copied()
            .flatten()
            .map_or("never".to_string(), |t| format!("{t:.3} s"))
    };
    for r in &doc.rows {
        let (lo, hi) = r
            .final_turns
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        let turns = if (hi - lo).abs() < 0.05 {
            format!("{:.2}", (lo + hi) / 2.0)
        } else {
            format!("{lo:.2} … {hi:.2}")
        };
        let rate = if r.rate_hz >= 1000.0 {
            format!("{} kHz", r.rate_hz / 1000.0)
        } else {
            format!("{} Hz", r.rate_hz)
        };
        let outcome = if r.outcome == "completed" {
            String::new()
        } else {
            format!(" ({})", r.outcome)
        };
        let _ = writeln!(
            o,
            "| {}{outcome} | {rate} | {} | {} | {} | {} | {} | {} | {} | {turns} | {:.2} s |",
            r.sampling,
            m(r.formation_error_at.get("5")),
            m(r.formation_error_at.get("10")),
            m(r.formation_error_at.get("20")),
            s(r.time_to_formation.get("0.05")),
            s(r.time_to_formation.get("0.01")),
            s(r.time_to_formation.get("0.001")),
            m(r.centroid_error_final.as_ref()),
            r.wall_time_s
        );
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Cli;
    use clap::{CommandFactory, Parser};

    #[test]
    fn parses_rates_and_samplings() {
        let cli = Cli::try_parse_from([
            "vtolflock",
            "sweep",
            "--rates",
            "500,2000",
            "--sampling",
            "start-of-tick",
        ])
        .expect("parses");
        let Some(crate::Command::Sweep { args: a, .. }) = cli.command else {
            panic!("not sweep")
        };
        assert_eq!(a.rates, [500.0, 2000.0]);
        assert!(matches!(a.sampling[..], [SamplingArg::StartOfTick]));
        assert!(Cli::try_parse_from(["vtolflock", "sweep", "--sampling", "midpoint"]).is_err());
        let help = Cli::command()
            .find_subcommand_mut("sweep")
            .expect("sweep")
            .render_help()
            .to_string();
        assert!(help.contains("JSON: {\"scenario\""), "{help}");
    }

    #[test]
    fn a_short_sweep_has_one_row_per_pair_in_order() {
        let args = Args {
            scenario: None,
            rates: vec![500.0, 1000.0],
            sampling: vec![SamplingArg::TickAverage, SamplingArg::StartOfTick],
            duration_s: Some(6.0),
        };
        let doc = sweep(&Scenario::paper().expect("paper"), &args).expect("sweep");
        let pairs: Vec<(&str, f64)> = doc.rows.iter().map(|r| (r.sampling, r.rate_hz)).collect();
        assert_eq!(
            pairs,
            [
                ("tick_average", 500.0),
                ("tick_average", 1000.0),
                ("start_of_tick", 500.0),
                ("start_of_tick", 1000.0)
            ]
        );
        // At 1 kHz, 5 s: 3.11e-2 m with the averages, 0.558 m from the start of the tick.
        let at5 = |i: usize| doc.rows[i].formation_error_at["5"];
        assert!((at5(1) - 3.11e-2).abs() < 1e-4, "{}", at5(1));
        assert!((at5(3) - 0.558).abs() < 1e-3, "{}", at5(3));
        assert!(doc.rows.iter().all(|r| r.outcome == "completed"));
        let text = table(&doc);
        assert_eq!(
            text.lines().filter(|l| l.starts_with("| ")).count(),
            1 + 4,
            "{text}"
        );
        assert!(
            text.contains("| tick_average | 1 kHz | 3.11e-2 m |"),
            "{text}"
        );
    }
}
