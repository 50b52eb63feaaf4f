//! `plot`: simulate a scenario in this process and draw the paper's Figs 3-7.

use crate::{Format, plot, sim};
use anyhow::{Context, Result};
use std::path::PathBuf;
use vtolflock_common::scenario::Scenario;
use vtolflock_world::report::Outcome;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario file (TOML). Without one, the embedded paper scenario runs.
    pub scenario: Option<PathBuf>,
    /// Directory the PNGs are written to (created if missing).
    #[arg(long, value_name = "DIR", default_value = "plots")]
    pub out: PathBuf,
    /// The same overrides as `run` and `sim` (no `--mode`: the figures come from an
    /// in-process lockstep run).
    #[command(flatten)]
    pub overrides: crate::cmd::flock::OverrideArgs,
}

/// Runs the in-process simulator, draws the figures and prints the paths written.
///
/// Exit status as for `sim`: 0 completed, 3 diverged (figures are still drawn, up to the
/// divergence), 130 interrupted.
pub fn execute(args: Args, format: Format) -> Result<u8> {
    let s = match &args.scenario {
        Some(p) => Scenario::from_path(p)?,
        None => Scenario::paper()?,
    };
    let s = args.overrides.apply(s, None)?;
    let report =
        sim::simulate(&s, |_| {}).with_context(|| format!("simulating scenario {:?}", s.name))?;
    let files = plot::flock_figures(&s, &report.series, &report.faults, &args.out)
        .with_context(|| format!("drawing the figures into {}", args.out.display()))?;
    let paths: Vec<String> = files.iter().map(|p| p.display().to_string()).collect();
    match format {
        Format::Json => println!("{}", serde_json::to_string(&paths)?),
        Format::Text => paths.iter().for_each(|p| println!("{p}")),
    }
    if let Outcome::Diverged(d) = &report.outcome {
        eprintln!("error: {d}");
    }
    Ok(crate::cmd::flock::exit_code(&report))
}

#[cfg(test)]
mod tests {
    use crate::Cli;
    use clap::{CommandFactory, Parser};

    #[test]
    fn parses_scenario_and_out() {
        assert!(Cli::try_parse_from(["vtolflock", "plot"]).is_ok());
        assert!(
            Cli::try_parse_from([
                "vtolflock",
                "plot",
                "x.toml",
                "--out",
                "figs",
                "--format",
                "json"
            ])
            .is_ok()
        );
        assert!(
            Cli::try_parse_from(["vtolflock", "plot", "--out"]).is_err(),
            "--out needs a DIR"
        );
        assert!(
            Cli::try_parse_from(["vtolflock", "plot", "a.toml", "b.toml"]).is_err(),
            "one scenario"
        );
    }

    #[test]
    fn help_states_the_json_shape() {
        let mut cmd = Cli::command();
        let help = cmd
            .find_subcommand_mut("plot")
            .expect("plot")
            .render_help()
            .to_string();
        assert!(help.contains("JSON: [\"<path>\""), "{help}");
    }
}
