//! `scenario show` and `scenario check`.

use crate::Format;
use anyhow::Result;
use std::path::PathBuf;
use vtolflock_common::scenario::{PAPER_TOML, Scenario};

#[derive(Debug, clap::Subcommand)]
pub enum ScenarioCommand {
    /// Print the embedded default (the paper's scenario) as TOML, comments included.
    Show,
    /// Validate a scenario file and print its agent count and the graph's λ2.
    /// JSON: {"file", "name", "agents", "edges", "lambda2", "incidence_norm", "ticks"}.
    Check {
        /// The scenario file (TOML) to check.
        file: PathBuf,
        #[command(flatten)]
        output: crate::Output,
    },
}

pub fn execute(cmd: ScenarioCommand) -> Result<u8> {
    match cmd {
        ScenarioCommand::Show => {
            print!("{PAPER_TOML}");
            Ok(0)
        }
        ScenarioCommand::Check { file, output } => {
            let s = Scenario::from_path(&file)?;
            let lambda2 = s.graph.algebraic_connectivity();
            match output.format {
                Format::Json => println!(
                    "{}",
                    serde_json::json!({
                        "file": file.display().to_string(), "name": s.name, "agents": s.agents.len(),
                        "edges": s.graph.edges().len(), "lambda2": lambda2,
                        "incidence_norm": s.graph.incidence_norm(), "ticks": s.ticks(),
                    })
                ),
                Format::Text => println!(
                    "{}: ok: scenario {:?}, {} agents, {} edges, lambda2 = {:.4}, ||B|| = {:.4}, {} ticks",
                    file.display(),
                    s.name,
                    s.agents.len(),
                    s.graph.edges().len(),
                    lambda2,
                    s.graph.incidence_norm(),
                    s.ticks()
                ),
            }
            Ok(0)
        }
    }
}
