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
    /// With [[hosts]], also each host's agents and the edges that cross hosts.
    /// JSON: {"file", "name", "agents", "edges", "lambda2", "incidence_norm", "ticks",
    /// "hosts": null | [{"name", "endpoint", "world", "agents"}], "crossing_edges": null | [[id, id]]}.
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
            let id = |i: usize| s.agents[i].id;
            let hosts = s.hosts.as_ref().map(|h| {
                h.hosts
                    .iter()
                    .enumerate()
                    .map(|(k, host)| {
                        let ids: Vec<u32> = h.agents_on(k).into_iter().map(id).collect();
                        (host, k == h.world, ids)
                    })
                    .collect::<Vec<_>>()
            });
            let crossing: Option<Vec<[u32; 2]>> = s.hosts.as_ref().map(|h| {
                h.crossing_edges(&s.graph)
                    .into_iter()
                    .map(|(a, b)| [id(a), id(b)])
                    .collect()
            });
            let format = output.format;
            match format {
                Format::Json => println!(
                    "{}",
                    serde_json::json!({
                        "file": file.display().to_string(), "name": s.name, "agents": s.agents.len(),
                        "edges": s.graph.edges().len(), "lambda2": lambda2,
                        "incidence_norm": s.graph.incidence_norm(), "ticks": s.ticks(),
                        "hosts": hosts.as_ref().map(|hs| hs.iter().map(|(h, world, ids)| serde_json::json!({
                            "name": h.name, "endpoint": h.endpoint, "world": world, "agents": ids,
                        })).collect::<Vec<_>>()),
                        "crossing_edges": crossing,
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
            if let (Format::Text, Some(hosts), Some(crossing)) = (format, &hosts, &crossing) {
                for (h, world, ids) in hosts {
                    println!(
                        "  host {:?} at {}{}: agents {ids:?}",
                        h.name,
                        h.endpoint,
                        if *world { " (world)" } else { "" }
                    );
                }
                let list: Vec<String> = crossing.iter().map(|[a, b]| format!("{a}-{b}")).collect();
                println!(
                    "  {} of {} edges cross hosts: {}",
                    crossing.len(),
                    s.graph.edges().len(),
                    if list.is_empty() {
                        "none".to_string()
                    } else {
                        list.join(", ")
                    }
                );
            }
            Ok(0)
        }
    }
}
