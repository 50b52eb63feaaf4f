//! `vtolflock`: the one binary that runs every role of the system. `main` only parses and
//! dispatches; each subcommand lives in `cmd/`.

mod cmd;
mod data;
mod far;
mod fonts;
mod launcher;
mod logging;
mod outputs;
mod plot;
mod progress;
#[cfg(test)]
mod protocol_props;
mod sim;
mod summary;
mod view;

#[global_allocator]
static ALLOC: vtolflock_planner::alloc::CountingAlloc = vtolflock_planner::alloc::CountingAlloc;

use clap::{Args, Parser, Subcommand, ValueEnum};
use std::process::ExitCode;

#[derive(Debug, Parser)]
#[command(
    name = "vtolflock",
    version,
    about = "A swarm of planar VTOL agents, one OS process each, over iceoryx2 shared memory.",
    long_about = "A swarm of planar VTOL agents, one OS process each, over iceoryx2 shared memory.\n\n\
                  Without a subcommand, `vtolflock` runs the embedded paper scenario as processes \
                  (the same as `vtolflock run`) and prints the summary.\n\n\
                  Every command with a result on stdout takes `--format text|json` after its \
                  name; its help states the JSON shape. Commands without a JSON form (`scenario \
                  show`, the roles) do not take it.",
    args_conflicts_with_subcommands = true
)]
struct Cli {
    /// Without a subcommand: the paper run's summary format.
    #[command(flatten)]
    output: Output,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Format {
    Text,
    Json,
}

/// `--format` of a command with a JSON form.
#[derive(Debug, Clone, Copy, Args)]
pub struct Output {
    /// Output format of results on stdout; logs always go to stderr.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    pub format: Format,
}

/// `--format` of a command group whose every command has a JSON form (given after any of them).
#[derive(Debug, Clone, Copy, Args)]
pub struct GroupOutput {
    /// Output format of results on stdout; logs always go to stderr.
    #[arg(long, global = true, value_enum, default_value_t = Format::Text)]
    pub format: Format,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Fly a scenario: the world and every agent as separate processes (default: the paper's).
    /// JSON: the summary document (see README, "What the summary means").
    #[command(display_order = 1)]
    #[command(mut_args = cmd::negative_numbers)]
    Run {
        #[command(flatten)]
        args: cmd::flock::FlockArgs,
        #[command(flatten)]
        output: Output,
    },
    /// The same scenario in one process, no IPC: the reference the processes must match bit for bit.
    /// JSON: the summary document.
    #[command(display_order = 2)]
    #[command(mut_args = cmd::negative_numbers)]
    Sim {
        #[command(flatten)]
        args: cmd::flock::FlockArgs,
        #[command(flatten)]
        output: Output,
    },
    /// Show the embedded scenario or check a scenario file.
    #[command(subcommand, display_order = 3)]
    Scenario(cmd::scenario::ScenarioCommand),
    /// Run planners on the problems of a Moving AI .scen file (or of a set built into the
    /// binary); prints each planner's solved count, median time and median length / optimal.
    /// JSON: [{"index", "planner", "start", "goal", "success", "length", "optimal", "time_us",
    /// "planning_time_us", "turning_max", "turning_total", "refused_steps", "peak_bytes",
    /// "error"}], one row per problem and planner (see docs/planners.md).
    #[command(display_order = 10)]
    Plan {
        #[command(flatten)]
        args: cmd::plan::Args,
        #[command(flatten)]
        output: Output,
    },
    /// Regenerate the FCE paper's Tables 1-2 on our own room maps (built in; --maps reads
    /// others): prints both rooms' tables, writes plan-bench.json and a PNG per room into --out.
    /// JSON: {"seeds", "robot_radius_m", "rooms": [{"room", "map", "start_yx", "goal_yx",
    /// "summary": [{...}], "runs": [{...}], "png"}], "json"} (see docs/planners.md).
    #[command(display_order = 11)]
    PlanBench {
        #[command(flatten)]
        args: cmd::plan_bench::Args,
        #[command(flatten)]
        output: Output,
    },
    /// Run plain FCE (no goal) offline on CARMEN laser logs (default: the two built in) and
    /// compare its directions with the recorded path, the paper's Fig 6; a PNG per log.
    /// JSON: [{"log", "scans", "beams", "window", "lookahead_m", "png", "centrings":
    /// [{"centring", "straight", "corner", "all", "no_direction"}]}] (see docs/planners.md).
    #[command(display_order = 12)]
    FceLog {
        #[command(flatten)]
        args: cmd::fce_log::Args,
        #[command(flatten)]
        output: Output,
    },
    /// Simulate a scenario in-process (default: the paper's) and draw the paper's Figs 3-7 as
    /// PNGs into --out; prints the paths written. JSON: ["<path>", ...], the files in figure order.
    #[command(display_order = 4)]
    #[command(mut_args = cmd::negative_numbers)]
    Plot {
        #[command(flatten)]
        args: cmd::plot::Args,
        #[command(flatten)]
        output: Output,
    },
    /// Seeded random fault trials: kill or freeze agents (sometimes the world or the planner)
    /// at random times, each trial a real run watched for hangs and leftovers. Prints a table
    /// and the totals; exit status 1 if any trial hung, leaked or failed.
    /// JSON: {"totals": {...}, "trials": [{...}]} (see docs/reliability.md).
    #[command(display_order = 5)]
    #[command(mut_args = cmd::negative_numbers)]
    Chaos {
        #[command(flatten)]
        args: cmd::chaos::Args,
        #[command(flatten)]
        output: Output,
    },
    /// The scenario in-process at each rate, for each sampling of the command filter in u2:
    /// how the discrete transient converges to continuous time as the rate rises (see
    /// docs/science.md). Prints a markdown table.
    /// JSON: {"scenario", "duration_s", "rows": [{sampling, rate_hz, outcome, formation_error_at,
    /// time_to_formation, centroid_error_final, final_turns, wall_time_s}]}.
    #[command(display_order = 6)]
    Sweep {
        #[command(flatten)]
        args: cmd::sweep::Args,
        #[command(flatten)]
        output: Output,
    },
    /// Read a recording back: `info` (channels, counts, duration, scenario; the default),
    /// `--verify` (re-run the embedded scenario in-process, compare every state hash, name
    /// the first tick that differs, exit 1 on a mismatch), `--plots DIR` (Figs 3-7).
    /// JSON: {"info": {file, bytes, complete, cut, scenario, seed, agents, rate_hz, runner,
    /// version, record_rate, first_tick, last_tick, duration_s, messages, outcome,
    /// final_state_hash, channels: [{topic, schema, messages}]}, "verify": {file, scenario,
    /// hashes, first_tick, last_tick, mismatch: null | {tick, at_s, recorded, simulated}},
    /// "plots": ["<path>", ...]}, each key present when asked for.
    #[command(display_order = 6)]
    Replay {
        #[command(flatten)]
        args: cmd::replay::Args,
        #[command(flatten)]
        output: Output,
    },
    /// Watch a running run in the browser: serves one page on localhost (assets in the
    /// binary) fed by Server-Sent Events at 25 Hz; prints its URL. The newest run if RUN is
    /// omitted; ends with the run.
    #[command(display_order = 7)]
    View(cmd::introspect::ViewArgs),
    /// The running runs: scenario, pids, tick, real-time factor, agents alive.
    /// JSON: [{run_id, scenario, scenario_path, mode, launcher_pid, world_pid, agent_pids,
    /// planner_pid, agents, agents_alive, phase, tick, ticks_total, sim_time_s,
    /// real_time_factor, record, view, run_dir}].
    #[command(display_order = 8)]
    Ps {
        #[command(flatten)]
        args: cmd::introspect::PsArgs,
        #[command(flatten)]
        output: Output,
    },
    /// Print a run's topic as it goes, one JSON object per message (JSON Lines, whatever
    /// --format). Topics: status, snapshot, command, fault, sense/ID, neighbour/ID, scan,
    /// waypoint.
    #[command(display_order = 9)]
    Echo(cmd::introspect::EchoArgs),
    /// The rate of a run's topic, every --window-s.
    /// JSON: one {topic, window_s, messages, hz} per line (JSON Lines).
    #[command(display_order = 9)]
    Hz {
        #[command(flatten)]
        args: cmd::introspect::HzArgs,
        #[command(flatten)]
        output: Output,
    },
    /// Benchmarks that print figures (see docs/benchmarks.md).
    #[command(display_order = 20)]
    Bench {
        #[command(subcommand)]
        command: cmd::bench::BenchCommand,
        #[command(flatten)]
        output: GroupOutput,
    },
    /// [role] The world process, spawned by `run`.
    #[command(display_order = 100)]
    World(cmd::roles::WorldArgs),
    /// [role] The FCE planner process, spawned by `run` for a scenario with a [mission].
    #[command(display_order = 102)]
    Planner(cmd::roles::PlannerArgs),
    /// [role] One agent process, spawned by `run`.
    #[command(display_order = 101)]
    Agent(cmd::roles::AgentArgs),
    /// [role] The bridge between hosts over Zenoh, spawned by `run --host`.
    #[command(display_order = 103)]
    Bridge(cmd::bridge::BridgeArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    logging::init();
    let result = cli
        .command
        .as_ref()
        .map_or(Ok(()), outputs::check_all)
        .and_then(|()| dispatch(cli));
    match result {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            // One write: agents share the launcher's stderr, and `eprintln!` writes each
            // formatted piece on its own, so two agents failing at once interleaved mid-line.
            let line = format!("error: {e:#}\n");
            let _ = std::io::Write::write_all(&mut std::io::stderr().lock(), line.as_bytes());
            ExitCode::from(1)
        }
    }
}

/// Runs the command; its output paths have been checked.
fn dispatch(cli: Cli) -> anyhow::Result<u8> {
    match cli.command {
        None => cmd::flock::run(
            cmd::flock::FlockArgs {
                scenario: None,
                overrides: cmd::flock::OverrideArgs::default(),
                mode: None,
                transport: None,
                samples: None,
                summary_json: None,
                plots: None,
                resolved: None,
                agent_args: Vec::new(),
                world_args: Vec::new(),
                world_silence_ms: None,
                rt: cmd::roles::RtArgs::default(),
                record: cmd::flock::RecordArgs::default(),
                view: cmd::flock::ViewArgs::default(),
                verify: false,
                host: None,
            },
            cli.output.format,
        ),
        Some(Command::Run { args, output }) => cmd::flock::run(args, output.format),
        Some(Command::Sim { args, output }) => cmd::flock::sim(args, output.format),
        Some(Command::Scenario(c)) => cmd::scenario::execute(c),
        Some(Command::Plan { args, output }) => cmd::plan::execute(args, output.format).map(|()| 0),
        Some(Command::PlanBench { args, output }) => {
            cmd::plan_bench::execute(args, output.format).map(|()| 0)
        }
        Some(Command::FceLog { args, output }) => {
            cmd::fce_log::execute(args, output.format).map(|()| 0)
        }
        Some(Command::Plot { args, output }) => cmd::plot::execute(args, output.format),
        Some(Command::Bench { command, output }) => cmd::bench::execute(command, output.format),
        Some(Command::Chaos { args, output }) => cmd::chaos::execute(args, output.format),
        Some(Command::Sweep { args, output }) => cmd::sweep::execute(args, output.format),
        Some(Command::Replay { args, output }) => cmd::replay::execute(args, output.format),
        Some(Command::View(a)) => cmd::introspect::view(a),
        Some(Command::Ps { args, output }) => cmd::introspect::ps(args, output.format),
        Some(Command::Echo(a)) => cmd::introspect::echo(a),
        Some(Command::Hz { args, output }) => cmd::introspect::hz(args, output.format),
        Some(Command::World(a)) => cmd::roles::world(a).map(|()| 0),
        Some(Command::Agent(a)) => cmd::roles::agent(a).map(|()| 0),
        Some(Command::Planner(a)) => cmd::roles::planner(a).map(|()| 0),
        Some(Command::Bridge(a)) => cmd::bridge::execute(a),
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

    fn parse(args: &[&str]) -> Result<Cli, clap::Error> {
        Cli::try_parse_from(std::iter::once("vtolflock").chain(args.iter().copied()))
    }

    /// Issue 14, item 7: a list flag takes the form its help shows (`[default: 5 20 100
    /// 256]`, space-separated) as well as commas.
    #[test]
    fn list_flags_take_spaces_and_commas() {
        let lockstep = |args: &[&str]| match parse(args).map(|c| c.command) {
            Ok(Some(Command::Bench {
                command: cmd::bench::BenchCommand::Lockstep(a),
                ..
            })) => (a.agents, a.wake, a.spin_us),
            other => panic!("{args:?}: {other:?}"),
        };
        let want = (
            vec![5, 20],
            vec!["chain".to_string(), "broadcast".into()],
            vec![0, 50],
        );
        assert_eq!(
            lockstep(&[
                "bench",
                "lockstep",
                "--agents",
                "5",
                "20",
                "--wake",
                "chain",
                "broadcast",
                "--spin-us",
                "0",
                "50"
            ]),
            want
        );
        assert_eq!(
            lockstep(&[
                "bench",
                "lockstep",
                "--agents",
                "5,20",
                "--wake",
                "chain,broadcast",
                "--spin-us",
                "0,50"
            ]),
            want
        );
        assert_eq!(
            lockstep(&["bench", "lockstep", "--agents", "5", "20,100"]).0,
            [5, 20, 100]
        );
        match parse(&["bench", "scale", "--agents", "1", "5", "--ticks", "500"]).map(|c| c.command)
        {
            Ok(Some(Command::Bench {
                command: cmd::bench::BenchCommand::Scale(a),
                ..
            })) => {
                assert_eq!((a.agents, a.ticks), (vec![1, 5], 500));
            }
            other => panic!("{other:?}"),
        }
        match parse(&["bench", "latency", "--agents", "1", "5"]).map(|c| c.command) {
            Ok(Some(Command::Bench {
                command: cmd::bench::BenchCommand::Latency(a),
                ..
            })) => {
                assert_eq!(a.agents, [1, 5]);
            }
            other => panic!("{other:?}"),
        }
        let help = Cli::command()
            .find_subcommand_mut("bench")
            .and_then(|b| b.find_subcommand_mut("lockstep"))
            .map(|c| c.render_help().to_string())
            .unwrap_or_default();
        assert!(help.contains("[default: 5 20 100]"), "{help}");
    }

    /// Issue 14, item 7: `--duration-s -1` is a value, refused by the scenario's rule with
    /// the flag's name (it was taken for an unknown flag `-1`).
    #[test]
    fn negative_numbers_are_values_refused_by_their_rules() {
        for name in ["run", "sim"] {
            let Ok(Some(Command::Run { args: a, .. } | Command::Sim { args: a, .. })) =
                parse(&[name, "--duration-s", "-1"]).map(|c| c.command)
            else {
                panic!("{name} --duration-s -1 does not parse");
            };
            assert_eq!(a.overrides.duration_s, Some(-1.0));
            let err = cmd::flock::load(&a).expect_err("refused").to_string();
            assert_eq!(
                err,
                "command line: `--duration-s`: must be inside (0, 86400] s, got -1"
            );
        }
        let Ok(Some(Command::Run { args: a, .. })) =
            parse(&["run", "--rate-hz", "-100"]).map(|c| c.command)
        else {
            panic!("--rate-hz -100 does not parse");
        };
        let err = cmd::flock::load(&a).expect_err("refused").to_string();
        assert!(
            err.contains("`--rate-hz`: must be inside [1, 100000] Hz, got -100"),
            "{err}"
        );
        // Flags with a type or a range of their own refuse it there, by name.
        for args in [
            &["run", "--seed", "-1"][..],
            &["bench", "scale", "--realtime-s", "-1"],
            &["bench", "lockstep", "--ticks", "-5"],
            &["bench", "lockstep", "--agents", "-5"],
            &["chaos", "--trials", "-1"],
            &["run", "--rt", "--rt-priority", "-5"],
        ] {
            let err = parse(args).expect_err("refused").to_string();
            assert!(
                err.contains("invalid value '-") && !err.contains("unexpected argument"),
                "{args:?}: {err}"
            );
        }
        assert!(
            parse(&["chaos", "--timeout-s", "-1"]).is_ok(),
            "read as a value"
        );
    }

    /// Issue 14, item 7: `plot` takes the overrides `run` takes (but not `--mode`: its run
    /// is in-process lockstep).
    #[test]
    fn plot_takes_the_run_overrides() {
        let Ok(Some(Command::Plot { args: a, .. })) = parse(&[
            "plot",
            "--duration-s",
            "2",
            "--rate-hz",
            "500",
            "--seed",
            "3",
            "--out",
            "f",
        ])
        .map(|c| c.command) else {
            panic!("plot overrides do not parse");
        };
        assert_eq!(
            (
                a.overrides.duration_s,
                a.overrides.rate_hz,
                a.overrides.seed
            ),
            (Some(2.0), Some(500.0), Some(3))
        );
        assert!(parse(&["plot", "--mode", "realtime"]).is_err());
    }

    /// Issue 14, item 7: every flag of every command says what it is for (`bench scale
    /// --json` said nothing).
    #[test]
    fn every_flag_has_help() {
        fn walk(cmd: &clap::Command, path: &str, missing: &mut Vec<String>) {
            for a in cmd.get_arguments() {
                let builtin = matches!(a.get_id().as_str(), "help" | "version");
                if !a.is_hide_set() && !builtin && a.get_help().is_none() {
                    missing.push(format!("{path} {}", a.get_id()));
                }
            }
            for sub in cmd.get_subcommands() {
                if !sub.is_hide_set() {
                    walk(sub, &format!("{path} {}", sub.get_name()), missing);
                }
            }
        }
        let mut cmd = Cli::command();
        cmd.build();
        let mut missing = Vec::new();
        walk(&cmd, "vtolflock", &mut missing);
        assert!(missing.is_empty(), "flags without help: {missing:?}");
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
        for name in ["plan", "plan-bench", "fce-log"] {
            let help = cmd
                .find_subcommand_mut(name)
                .expect(name)
                .render_help()
                .to_string();
            assert!(help.contains("JSON: "), "{name}: {help}");
        }
        let scenario = cmd.find_subcommand_mut("scenario").expect("scenario");
        let help = scenario
            .find_subcommand_mut("check")
            .expect("check")
            .render_long_help()
            .to_string();
        assert!(help.contains("JSON: {\"file\""), "{help}");
    }

    /// Leaf commands, with their path from the root (`bench lockstep`).
    fn leaves(cmd: &clap::Command, path: &str, out: &mut Vec<(String, clap::Command)>) {
        let subs: Vec<_> = cmd.get_subcommands().collect();
        if subs.is_empty() {
            out.push((path.trim().to_owned(), cmd.clone()));
        }
        for s in subs.into_iter().filter(|s| s.get_name() != "help") {
            leaves(s, &format!("{path} {}", s.get_name()), out);
        }
    }

    #[test]
    fn format_is_offered_exactly_where_there_is_a_json_form() {
        let mut root = Cli::command();
        root.build();
        let mut all = Vec::new();
        leaves(&root, "", &mut all);
        assert!(all.len() > 10, "{}", all.len());
        for (path, mut cmd) in all {
            let takes = cmd.get_arguments().any(|a| a.get_id() == "format");
            let help = cmd.render_long_help().to_string();
            let internal = cmd.is_hide_set();
            if !internal {
                assert_eq!(
                    takes,
                    help.contains("JSON:"),
                    "`{path}`: takes --format: {takes}; its help states a JSON shape: {}",
                    help.contains("JSON:")
                );
            }
            let mut argv = vec!["vtolflock".to_owned()];
            argv.extend(path.split(' ').map(str::to_owned));
            argv.extend(["--format".to_owned(), "json".to_owned()]);
            if !takes {
                let err = Cli::try_parse_from(&argv).expect_err(&path);
                assert_eq!(
                    err.kind(),
                    clap::error::ErrorKind::UnknownArgument,
                    "{path}"
                );
            }
        }
        assert!(
            Cli::try_parse_from(["vtolflock", "--format", "json", "plan-bench"]).is_err(),
            "--format goes after the command"
        );
        assert!(Cli::try_parse_from(["vtolflock", "--format", "json"]).is_ok());
        assert!(
            Cli::try_parse_from(["vtolflock", "bench", "lockstep", "--format", "json"]).is_ok()
        );
        assert!(
            Cli::try_parse_from(["vtolflock", "plan", "--set", "arena2", "--format", "json"])
                .is_ok()
        );
    }
}
