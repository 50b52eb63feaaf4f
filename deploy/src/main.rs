//! `vtolflock`: the one binary that runs every role of the system.

mod cmd;
mod fonts;
mod sim;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(name = "vtolflock", version, about = "A swarm of planar VTOL agents, one process each, over iceoryx2")]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run planners on every problem of a Moving AI .scen file.
    Plan(cmd::plan::Args),
    /// Regenerate the FCE paper's Tables 1-2 on our own room maps.
    PlanBench(cmd::plan_bench::Args),
    /// Run FCE offline on a CARMEN laser log and compare with the recorded path.
    FceLog(cmd::fce_log::Args),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        None => {
            let s = vtolflock_common::scenario::Scenario::paper()?;
            let t = std::time::Instant::now();
            let r = sim::simulate(&s, |_| {})?;
            println!("{:?} {:?} {:?} {}", r.outcome, r.metrics, t.elapsed(), r.final_state_hash());
            Ok(())
        }
        Some(Command::Plan(a)) => cmd::plan::execute(a),
        Some(Command::PlanBench(a)) => cmd::plan_bench::execute(a),
        Some(Command::FceLog(a)) => cmd::fce_log::execute(a),
    }
}
