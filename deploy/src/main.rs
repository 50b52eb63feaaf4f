//! `vtolflock`: the one binary that runs every role of the system. `main` only parses and
//! dispatches; each subcommand lives in `cmd/`.

mod cmd;
mod fonts;
mod launcher;
mod logging;
mod plot;
mod sim;
mod summary;

#[global_allocator]
static ALLOC: vtolflock_planner::alloc::CountingAlloc = vtolflock_planner::alloc::CountingAlloc;

use clap::{Parser, Subcommand, ValueEnum};
use std::process::ExitCode;

#[derive(Debug, Parser)]
#[command(
    name = "vtolflock",
    version,
    about = "A swarm of planar VTOL agents, one OS process each, over iceoryx2 shared memory.",
    long_about = "A swarm of planar VTOL agents, one OS process each, over iceoryx2 shared memory.\n\n\
                  Without a subcommand, `vtolflock` runs the embedded paper scenario as processes \
                  (the same as `vtolflock run`) and prints the summary."
)]
struct Cli {
    /// Output format of results on stdout; logs always go to stderr.
    #[arg(long, global = true, value_enum, default_value_t = Format::Text)]
    format: Format,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Format {
    Text,
    Json,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Fly a scenario: the world and every agent as separate processes (default: the paper's).
    /// JSON: the summary document (see README, "What the summary means").
    #[command(display_order = 1)]
    Run(cmd::flock::FlockArgs),
    /// The same scenario in one process, no IPC: the reference the processes must match bit for bit.
    /// JSON: the summary document.
    #[command(display_order = 2)]
    Sim(cmd::flock::FlockArgs),
    /// Show the embedded scenario or check a scenario file.
    #[command(subcommand, display_order = 3)]
    Scenario(cmd::scenario::ScenarioCommand),
    /// Run planners on every problem of a Moving AI .scen file.
    #[command(display_order = 10)]
    Plan(cmd::plan::Args),
    /// Regenerate the FCE paper's Tables 1-2 on our own room maps.
    #[command(display_order = 11)]
    PlanBench(cmd::plan_bench::Args),
    /// Run FCE offline on a CARMEN laser log and compare with the recorded path.
    #[command(display_order = 12)]
    FceLog(cmd::fce_log::Args),
    /// Simulate a scenario in-process (default: the paper's) and draw the paper's Figs 3-7 as
    /// PNGs into --out; prints the paths written. JSON: ["<path>", ...], the files in figure order.
    #[command(display_order = 4)]
    Plot(cmd::plot::Args),
    /// Seeded random fault trials: kill or freeze agents (sometimes the world or the planner)
    /// at random times, each trial a real run watched for hangs and leftovers. Prints a table
    /// and the totals; exit status 1 if any trial hung, leaked or failed.
    /// JSON: {"totals": {...}, "trials": [{...}]} (see docs/reliability.md).
    #[command(display_order = 5)]
    Chaos(cmd::chaos::Args),
    /// Benchmarks that print figures (see docs/benchmarks.md).
    #[command(subcommand, display_order = 20)]
    Bench(cmd::bench::BenchCommand),
    /// [role] The world process, spawned by `run`.
    #[command(display_order = 100)]
    World(cmd::roles::WorldArgs),
    /// [role] The FCE planner process, spawned by `run` for a scenario with a [mission].
    #[command(display_order = 102)]
    Planner(cmd::roles::PlannerArgs),
    /// [role] One agent process, spawned by `run`.
    #[command(display_order = 101)]
    Agent(cmd::roles::AgentArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    logging::init();
    let result = match cli.command {
        None => cmd::flock::run(
            cmd::flock::FlockArgs {
                scenario: None,
                duration_s: None,
                rate_hz: None,
                seed: None,
                mode: None,
                transport: None,
                summary_json: None,
                plots: None,
                resolved: None,
                agent_args: Vec::new(),
                rt: cmd::roles::RtArgs::default(),
            },
            cli.format,
        ),
        Some(Command::Run(a)) => cmd::flock::run(a, cli.format),
        Some(Command::Sim(a)) => cmd::flock::sim(a, cli.format),
        Some(Command::Scenario(c)) => cmd::scenario::execute(c, cli.format),
        Some(Command::Plan(a)) => cmd::plan::execute(a).map(|()| 0),
        Some(Command::PlanBench(a)) => cmd::plan_bench::execute(a).map(|()| 0),
        Some(Command::FceLog(a)) => cmd::fce_log::execute(a).map(|()| 0),
        Some(Command::Plot(a)) => cmd::plot::execute(a, cli.format),
        Some(Command::Bench(c)) => cmd::bench::execute(c, cli.format),
        Some(Command::Chaos(a)) => cmd::chaos::execute(a, cli.format),
        Some(Command::World(a)) => cmd::roles::world(a).map(|()| 0),
        Some(Command::Agent(a)) => cmd::roles::agent(a).map(|()| 0),
        Some(Command::Planner(a)) => cmd::roles::planner(a).map(|()| 0),
    };
    match result {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(1)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn cli_is_well_formed() {
        Cli::command().debug_assert();
    }

    #[test]
    fn accepts_and_rejects() {
        assert!(Cli::try_parse_from(["vtolflock"]).is_ok());
        assert!(
            Cli::try_parse_from(["vtolflock", "run", "--duration-s", "2", "--format", "json"])
                .is_ok()
        );
        assert!(Cli::try_parse_from(["vtolflock", "sim", "x.toml", "--mode", "lockstep"]).is_ok());
        assert!(Cli::try_parse_from(["vtolflock", "run", "--mode", "fast"]).is_err());
        for kind in ["ipc", "ipc-futex"] {
            assert!(Cli::try_parse_from(["vtolflock", "run", "--transport", kind]).is_ok());
            assert!(Cli::try_parse_from(["vtolflock", "sim", "--transport", kind]).is_ok());
        }
        assert!(Cli::try_parse_from(["vtolflock", "run", "--transport", "futex"]).is_err());
        assert!(
            Cli::try_parse_from(["vtolflock", "agent", "--run-id", "p1t2"]).is_err(),
            "agent needs --id"
        );
        assert!(
            Cli::try_parse_from(["vtolflock", "scenario", "check"]).is_err(),
            "check needs a file"
        );
    }

    #[test]
    fn json_commands_state_their_shape_in_help() {
        let mut cmd = Cli::command();
        for name in ["run", "sim"] {
            let help = cmd
                .find_subcommand_mut(name)
                .expect(name)
                .render_help()
                .to_string();
            assert!(
                help.contains("JSON: the summary document"),
                "{name}: {help}"
            );
        }
        let scenario = cmd.find_subcommand_mut("scenario").expect("scenario");
        let help = scenario
            .find_subcommand_mut("check")
            .expect("check")
            .render_long_help()
            .to_string();
        assert!(help.contains("JSON: {\"file\""), "{help}");
    }
}
