//! Bad scenario files are refused with the file, the line and the key.

use vtolflock_common::scenario::{PAPER_TOML, Problem, Scenario, ScenarioError};

fn paper_with(from: &str, to: &str) -> String {
    assert!(
        PAPER_TOML.contains(from),
        "fixture text {from:?} not in paper.toml"
    );
    PAPER_TOML.replacen(from, to, 1)
}

fn line_of(text: &str, needle: &str) -> usize {
    text.lines()
        .position(|l| l.contains(needle))
        .expect("needle")
        + 1
}

fn invalid(text: &str) -> (Option<usize>, String, Problem) {
    match Scenario::from_toml_str(text, "test.toml") {
        Err(ScenarioError::Invalid {
            line,
            key,
            problem,
            file,
        }) => {
            assert_eq!(file, "test.toml");
            (line, key, problem)
        }
        other => panic!("expected Invalid, got {other:?}"),
    }
}

#[test]
fn paper_scenario_is_valid() {
    let s = Scenario::paper().expect("embedded scenario");
    assert_eq!(s.agents.len(), 5);
    assert_eq!(s.ticks(), 20_000);
    assert!((s.graph.algebraic_connectivity() - 1.382).abs() < 5e-4);
    let bytes = s.to_bytes().expect("postcard");
    assert_eq!(Scenario::from_bytes(&bytes).expect("decode"), s);
}

#[test]
fn unknown_key_names_line_and_key() {
    let text = paper_with("epsilon = 0.1", "epsilon = 0.1\nepsilonn = 0.2");
    match Scenario::from_toml_str(&text, "test.toml") {
        Err(e @ ScenarioError::Syntax { .. }) => {
            let msg = e.to_string();
            let ScenarioError::Syntax { line, .. } = e else {
                unreachable!()
            };
            assert_eq!(line, line_of(&text, "epsilonn"));
            assert!(
                msg.contains("epsilonn") && msg.starts_with("test.toml:"),
                "{msg}"
            );
        }
        other => panic!("expected Syntax, got {other:?}"),
    }
}

#[test]
fn duplicate_id_is_refused_at_its_line() {
    let text = paper_with("id = 4", "id = 2");
    let (line, key, problem) = invalid(&text);
    assert_eq!(problem, Problem::DuplicateId { id: 2 });
    assert_eq!(key, "agents[3].id");
    // The 4th agent's id line sits just above its position line.
    assert_eq!(line, Some(line_of(&text, "position = [0.0, 4.0]") - 1));
}

#[test]
fn edge_to_missing_agent_is_refused() {
    let text = paper_with("[4, 5]]", "[4, 9]]");
    let (line, key, problem) = invalid(&text);
    assert_eq!(problem, Problem::UnknownAgent { id: 9 });
    assert_eq!(key, "graph.edges[5][1]");
    assert_eq!(line, Some(line_of(&text, "edges = ")));
}

#[test]
fn disconnected_graph_is_refused() {
    let text = paper_with(
        "[[1, 2], [1, 3], [2, 4], [2, 5], [3, 5], [4, 5]]",
        "[[1, 2], [1, 3], [4, 5]]",
    );
    let (_, key, problem) = invalid(&text);
    assert_eq!(key, "graph");
    assert!(
        matches!(problem, Problem::Disconnected { components: 2, .. }),
        "{problem:?}"
    );
}

#[test]
fn non_finite_numbers_are_refused() {
    for (from, to, key) in [
        (
            "offset = [0.0, 2.0]",
            "offset = [0.0, nan]",
            "agents[3].offset[1]",
        ),
        ("gravity = 9.81", "gravity = inf", "vehicle.gravity"),
        ("omega = 1.0", "omega = -inf", "reference.omega"),
    ] {
        let text = paper_with(from, to);
        let (line, k, problem) = invalid(&text);
        assert_eq!(k, key);
        assert!(matches!(problem, Problem::NonFinite { .. }), "{problem:?}");
        assert_eq!(line, Some(line_of(&text, to)));
    }
}

#[test]
fn too_many_agents_is_refused() {
    let text = paper_with("max_agents = 256", "max_agents = 4");
    let (_, key, problem) = invalid(&text);
    assert_eq!(key, "agents");
    assert_eq!(problem, Problem::TooManyAgents { count: 5, max: 4 });

    let swarm = "name = \"big\"\nmax_agents = 10\n[reference]\nkind = \"hover\"\nposition = [0.0, 0.0]\n[graph]\nkind = \"ring\"\n[swarm]\ncount = 11\n";
    let (line, key, problem) = invalid(swarm);
    assert_eq!((line, key.as_str()), (Some(9), "swarm.count"));
    assert_eq!(problem, Problem::TooManyAgents { count: 11, max: 10 });
}

#[test]
fn out_of_range_gain_names_the_key() {
    let text = paper_with("attitude_gain = [2.0, 2.0]", "attitude_gain = [2.0, -1.0]");
    let (_, key, problem) = invalid(&text);
    assert_eq!(key, "controller.attitude_gain[1]");
    assert!(matches!(problem, Problem::OutOfRange { .. }));
}

#[test]
fn missing_reference_field_is_named() {
    let text = paper_with("omega = 1.0\n", "");
    let (_, key, problem) = invalid(&text);
    assert_eq!(key, "reference.omega");
    assert!(matches!(problem, Problem::Missing { .. }));
}

#[test]
fn swarm_generates_a_connected_seeded_flock() {
    let text = "name = \"s\"\nseed = 7\n[reference]\nkind = \"hover\"\nposition = [0.0, 5.0]\n[graph]\nkind = \"k_nearest\"\nk = 3\n[swarm]\ncount = 40\nformation = \"grid\"\n";
    let a = Scenario::from_toml_str(text, "s.toml").expect("valid");
    let b = Scenario::from_toml_str(text, "s.toml").expect("valid");
    assert_eq!(a, b, "same seed, same flock");
    assert_eq!(a.agents.len(), 40);
    assert!(a.graph.is_connected());
    let other =
        Scenario::from_toml_str(&text.replace("seed = 7", "seed = 8"), "s.toml").expect("valid");
    assert_ne!(a.agents, other.agents);
}

#[test]
fn error_message_reads_file_line_key() {
    let text = paper_with("[4, 5]]", "[4, 9]]");
    let msg = Scenario::from_toml_str(&text, "my.toml")
        .expect_err("invalid")
        .to_string();
    let line = line_of(&text, "edges = ");
    assert_eq!(
        msg,
        format!("my.toml:{line}: `graph.edges[5][1]`: names agent 9, which is not in the scenario")
    );
}

fn mission_text(map: &str, goal: &str) -> String {
    format!(
        "name = \"m\"\n[reference]\nkind = \"planner\"\nstart = [13.0, 12.95]\n[mission]\nmap = \"{map}\"\ngoal = {goal}\n[graph]\nkind = \"ring\"\n[swarm]\ncount = 3\nspacing_m = 0.5\nstart_center = [13.0, 12.95]\nstart_spread_m = 0.0\n"
    )
}

const ROOM2: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/maps/room2.map");

#[test]
fn mission_scenario_resolves_its_map() {
    let s = Scenario::from_toml_str(&mission_text(ROOM2, "[7.0, 6.95]"), "m.toml")
        .expect("valid mission");
    let m = s.mission.as_ref().expect("mission");
    assert!(m.map_path.is_absolute());
    assert_eq!(m.scan_period_ticks(s.rate_hz), 50);
    assert!(s.reference_tracker().is_some());
}

#[test]
fn mission_errors_name_the_key() {
    let (_, key, problem) = invalid(&mission_text("/no/such/map.map", "[7.0, 6.95]"));
    assert_eq!(key, "mission.map");
    assert!(matches!(problem, Problem::NoSuchFile { .. }), "{problem:?}");
    // (10, 10) is inside room 2's central block.
    let (line, key, problem) = invalid(&mission_text(ROOM2, "[10.0, 10.0]"));
    assert_eq!(key, "mission.goal");
    assert_eq!(line, Some(7));
    assert_eq!(problem, Problem::Blocked { x: 10.0, y: 10.0 });
    // A planner reference needs a [mission].
    let text = "name = \"m\"\n[reference]\nkind = \"planner\"\nstart = [1.0, 1.0]\n[graph]\nkind = \"ring\"\n[swarm]\ncount = 3\n";
    let (_, key, _) = invalid(text);
    assert_eq!(key, "reference.kind");
}

#[test]
fn reference_fields_of_another_kind_are_refused() {
    let text = paper_with("omega = 1.0", "omega = 1.0\nposition = [1.0, 2.0]");
    let (line, key, problem) = invalid(&text);
    assert_eq!(key, "reference.position");
    assert_eq!(line, Some(line_of(&text, "position = [1.0, 2.0]")));
    assert!(
        matches!(problem, Problem::NotApplicable { .. }),
        "{problem:?}"
    );
}

#[test]
fn faults_are_checked() {
    use vtolflock_common::scenario::{FaultKind, FaultTarget};
    let ok = format!(
        "{PAPER_TOML}\n[[faults]]\nat_s = 8.0\nkind = \"kill\"\ntarget = \"agent:5\"\n\
         [[faults]]\nat_s = 2.0\nkind = \"stop\"\ntarget = \"agent:2\"\nduration_s = 1.5\n\
         [[faults]]\nat_s = 3.0\nkind = \"drop\"\ntarget = \"agent:1\"\nprobability = 0.25\n"
    );
    let s = Scenario::from_toml_str(&ok, "f.toml").expect("valid faults");
    let got: Vec<(u64, FaultKind, FaultTarget)> = s
        .faults
        .iter()
        .map(|f| (f.tick, f.kind, f.target))
        .collect();
    assert_eq!(
        got,
        [
            (2000, FaultKind::Stop, FaultTarget::Agent(2)),
            (3000, FaultKind::Drop, FaultTarget::Agent(1)),
            (3500, FaultKind::Cont, FaultTarget::Agent(2)),
            (8000, FaultKind::Kill, FaultTarget::Agent(5)),
        ],
        "a stop with a duration is a stop and a cont"
    );
    assert_eq!(s.faults[1].probability, 0.25);
    for (extra, key, want) in [
        (
            "kind = \"kill\"\ntarget = \"world 1\"",
            "faults[0].target",
            "\"world\"",
        ),
        (
            "kind = \"kill\"\ntarget = \"agent:9\"",
            "faults[0].target",
            "not in the scenario",
        ),
        (
            "kind = \"kill\"\ntarget = \"planner\"",
            "faults[0].target",
            "[mission]",
        ),
        (
            "kind = \"restart\"\ntarget = \"world\"",
            "faults[0].target",
            "cannot be restarted",
        ),
        (
            "kind = \"drop\"\ntarget = \"world\"",
            "faults[0].target",
            "received messages",
        ),
        (
            "kind = \"stop\"\ntarget = \"world\"",
            "faults[0].duration_s",
            "is required",
        ),
        (
            "kind = \"delay\"\ntarget = \"agent:1\"",
            "faults[0].delay_ticks",
            "is required",
        ),
        (
            "kind = \"kill\"\ntarget = \"agent:1\"\nprobability = 0.5",
            "faults[0].probability",
            "does not apply",
        ),
        (
            "kind = \"drop\"\ntarget = \"agent:1\"\nprobability = 1.5",
            "faults[0].probability",
            "(0, 1]",
        ),
    ] {
        let text = format!("{PAPER_TOML}\n[[faults]]\nat_s = 8.0\n{extra}\n");
        let (_, k, problem) = invalid(&text);
        assert_eq!(k, key, "{extra}");
        assert!(problem.to_string().contains(want), "{extra}: {problem}");
    }
    let unknown =
        format!("{PAPER_TOML}\n[[faults]]\nat_s = 8.0\nkind = \"explode\"\ntarget = \"agent:1\"\n");
    let e = Scenario::from_toml_str(&unknown, "f.toml").expect_err("unknown kind");
    assert!(
        e.to_string().contains("explode") && e.to_string().contains("restart"),
        "{e}"
    );
    let clash = format!(
        "{PAPER_TOML}\n[[faults]]\nat_s = 8.0\nkind = \"kill\"\ntarget = \"agent:1\"\n\
         [[faults]]\nat_s = 8.0\nkind = \"stop\"\ntarget = \"agent:1\"\n"
    );
    let (_, k, problem) = invalid(&clash);
    assert_eq!(k, "faults[1].at_s");
    assert!(
        problem.to_string().contains("already has a kill"),
        "{problem}"
    );
}

#[test]
fn actuator_limits_and_supervisor_are_read() {
    let text = PAPER_TOML.replace(
        "[vehicle]",
        "[supervisor]\nrestart = \"on-failure\"\nmax_restarts = 2\n\n[vehicle]\nthrust_limits = [0.0, 20.0]\nmoment_limit = 50.0",
    );
    let s = Scenario::from_toml_str(&text, "v.toml").expect("valid");
    assert_eq!(s.vehicle.thrust_limits, Some([0.0, 20.0]));
    assert_eq!(
        s.supervisor.restart,
        vtolflock_common::scenario::RestartPolicy::OnFailure
    );
    assert_eq!(s.supervisor.max_restarts, 2);
    let bad = PAPER_TOML.replace("[vehicle]", "[vehicle]\nthrust_limits = [20.0, 1.0]");
    let (_, key, _) = invalid(&bad);
    assert_eq!(key, "vehicle.thrust_limits");
}

/// Issue 14, item 7: a value the range rules refuse names its line too (it had none).
#[test]
fn a_value_out_of_range_names_its_line() {
    for (from, to, key) in [
        ("rate_hz = 1000.0", "rate_hz = -100.0", "rate_hz"),
        ("duration_s = 20.0", "duration_s = -1.0", "duration_s"),
    ] {
        let text = paper_with(from, to);
        let (line, k, problem) = invalid(&text);
        assert_eq!(k, key);
        assert!(matches!(problem, Problem::OutOfRange { .. }), "{problem:?}");
        assert_eq!(line, Some(line_of(&text, to)), "{key}");
        let msg = Scenario::from_toml_str(&text, "test.toml")
            .expect_err("invalid")
            .to_string();
        assert!(
            msg.starts_with(&format!(
                "test.toml:{}: `{key}`: must be inside",
                line_of(&text, to)
            )),
            "{msg}"
        );
    }
}

/// Issue 14, item 7: a value of the wrong type names its dotted key, beside the line.
#[test]
fn a_wrong_type_names_the_key() {
    for (from, to, key) in [
        ("rate_hz = 1000.0", "rate_hz = \"fast\"", "rate_hz"),
        ("epsilon = 0.1", "epsilon = \"small\"", "vehicle.epsilon"),
        (
            "position = [0.0, 4.0]",
            "position = [0.0, \"up\"]",
            "agents[3].position[1]",
        ),
        ("omega = 1.0", "omega = [1.0]", "reference.omega"),
    ] {
        let text = paper_with(from, to);
        let msg = Scenario::from_toml_str(&text, "test.toml")
            .expect_err("wrong type")
            .to_string();
        let line = line_of(&text, to);
        assert!(
            msg.starts_with(&format!("test.toml:{line}: `{key}`: invalid type")),
            "{to}: {msg}"
        );
    }
}

/// Issue 14, item 7: the agent limit names the key that sets it.
#[test]
fn the_agent_limit_names_max_agents() {
    let text = paper_with("max_agents = 256", "max_agents = 4");
    let msg = Scenario::from_toml_str(&text, "test.toml")
        .expect_err("too many")
        .to_string();
    assert!(msg.contains("max_agents = 4"), "{msg}");
    let swarm = "name = \"big\"\nmax_agents = 10\n[reference]\nkind = \"hover\"\nposition = [0.0, 0.0]\n[graph]\nkind = \"ring\"\n[swarm]\ncount = 11\n";
    let msg = Scenario::from_toml_str(swarm, "s.toml")
        .expect_err("too many")
        .to_string();
    assert!(msg.contains("max_agents = 10"), "{msg}");
}

#[test]
fn filter_sampling_is_read_validated_and_handed_on() {
    use vtolflock_common::scenario::FilterSampling;
    let paper = Scenario::paper().expect("paper");
    assert_eq!(
        paper.controller.filter_sampling,
        FilterSampling::TickAverage,
        "the default"
    );
    let text = paper_with(
        "filter_sampling = \"tick_average\"",
        "filter_sampling = \"start_of_tick\"",
    );
    let s = Scenario::from_toml_str(&text, "test.toml").expect("valid");
    assert_eq!(s.controller.filter_sampling, FilterSampling::StartOfTick);
    // Children get it as postcard bytes.
    let back = Scenario::from_bytes(&s.to_bytes().expect("postcard")).expect("decode");
    assert_eq!(back.controller.filter_sampling, FilterSampling::StartOfTick);

    let text = paper_with(
        "filter_sampling = \"tick_average\"",
        "filter_sampling = \"midpoint\"",
    );
    match Scenario::from_toml_str(&text, "test.toml") {
        Err(e @ ScenarioError::Syntax { .. }) => {
            let msg = e.to_string();
            let ScenarioError::Syntax { line, .. } = e else {
                unreachable!()
            };
            assert_eq!(line, line_of(&text, "\"midpoint\""));
            assert!(
                msg.starts_with(&format!("test.toml:{line}: "))
                    && msg.contains("`controller.filter_sampling`")
                    && msg.contains("\"tick_average\" or \"start_of_tick\"")
                    && msg.contains("\"midpoint\""),
                "{msg}"
            );
        }
        other => panic!("expected Syntax, got {other:?}"),
    }
}

#[test]
fn transport_kind_is_ipc_futex_by_default_and_ipc_on_request() {
    use vtolflock_common::transport::TransportKind;
    let s = Scenario::paper().expect("embedded scenario");
    assert_eq!(s.transport.kind, TransportKind::IpcFutex);
    let text = format!("{PAPER_TOML}\n[transport]\nkind = \"ipc\"\n");
    let s = Scenario::from_toml_str(&text, "test.toml").expect("ipc");
    assert_eq!(s.transport.kind, TransportKind::Ipc);
}

#[test]
fn an_unknown_transport_kind_names_line_and_choices() {
    let text = format!("{PAPER_TOML}\n[transport]\nkind = \"futex\"\n");
    match Scenario::from_toml_str(&text, "test.toml") {
        Err(e @ ScenarioError::Syntax { .. }) => {
            let msg = e.to_string();
            let ScenarioError::Syntax { line, .. } = e else {
                unreachable!()
            };
            assert_eq!(line, line_of(&text, "kind = \"futex\""));
            assert!(
                msg.contains("futex") && msg.contains("ipc-futex") && msg.contains("`ipc`"),
                "{msg}"
            );
        }
        other => panic!("expected Syntax, got {other:?}"),
    }
}

/// Issue 11: a bad `[[hosts]]` table names the entry's line, the host and the endpoint.
#[test]
fn bad_hosts_name_the_host_and_its_line() {
    let hosts = |b_agents: &str, b_endpoint: &str| {
        format!(
            "{PAPER_TOML}\n[[hosts]]\nname = \"a\"\nendpoint = \"tcp/10.0.0.1:7447\"\nagents = [1, 2, 3]\n\n[[hosts]]\nname = \"b\"\nendpoint = \"{b_endpoint}\"\nagents = {b_agents}\n"
        )
    };
    let text = hosts("[3, 4, 5]", "tcp/10.0.0.2:7447");
    let (line, key, problem) = invalid(&text);
    assert_eq!(key, "hosts[1]");
    assert_eq!(line, Some(line_of(&text, "name = \"b\"") - 1));
    assert_eq!(
        problem.to_string(),
        "agent 3 is claimed by two hosts, \"a\" and \"b\""
    );
    let text = hosts("[4, 5]", "10.0.0.2");
    let (_, key, problem) = invalid(&text);
    assert_eq!(key, "hosts[1]");
    assert!(
        problem
            .to_string()
            .contains("host \"b\": endpoint \"10.0.0.2\" is not `tcp/<ip>:<port>`"),
        "{problem}"
    );
    let text = hosts("[4, 5]", "tcp/10.0.0.2:7447")
        + "\n[[faults]]\nat_s = 1.0\nkind = \"partition\"\ntarget = \"host:c\"\n";
    let (_, key, problem) = invalid(&text);
    assert_eq!(key, "faults[0].target");
    assert_eq!(
        problem.to_string(),
        "host \"c\" is not in the scenario's [[hosts]] table (hosts: a, b)"
    );
}

/// Issue 9: a gang shares one futex word per CPU, so it needs `ipc-futex` and one host, and
/// a segment holds 64 groups; each refusal names the key and says why.
#[test]
fn a_gang_wake_up_is_refused_where_it_cannot_work() {
    use vtolflock_common::wake::WakeStrategy;
    let ok = format!("{PAPER_TOML}\n[transport]\nwake = \"gang\"\n");
    let s = Scenario::from_toml_str(&ok, "test.toml").expect("gang on ipc-futex");
    assert_eq!(s.transport.wake, WakeStrategy::Gang);

    let text = format!("{PAPER_TOML}\n[transport]\nkind = \"ipc\"\nwake = \"gang\"\n");
    let (line, key, problem) = invalid(&text);
    assert_eq!(key, "transport.wake");
    assert_eq!(line, Some(line_of(&text, "wake = \"gang\"")));
    assert!(
        problem.to_string().contains("kind = \"ipc\"") && problem.to_string().contains("ipc-futex"),
        "{problem}"
    );

    let text = format!("{PAPER_TOML}\n[transport]\nwake = \"gang\"\nchains = 65\n");
    let (_, key, problem) = invalid(&text);
    assert_eq!(key, "transport.chains");
    assert_eq!(
        problem.to_string(),
        "must be at most 64 groups with wake = \"gang\", got 65"
    );

    let text = format!(
        "{PAPER_TOML}\n[transport]\nwake = \"gang\"\n\n[[hosts]]\nname = \"a\"\nendpoint = \"tcp/10.0.0.1:7447\"\nagents = [1, 2, 3]\n\n[[hosts]]\nname = \"b\"\nendpoint = \"tcp/10.0.0.2:7447\"\nagents = [4, 5]\n"
    );
    let (_, key, problem) = invalid(&text);
    assert_eq!(key, "transport.wake");
    assert!(
        problem.to_string().contains("cannot cross hosts"),
        "{problem}"
    );
}

#[test]
fn a_sample_table_is_one_hosts_and_a_bad_path_is_named() {
    use vtolflock_common::mailbox::SamplePath;
    let ok = format!("{PAPER_TOML}\n[transport]\nsamples = \"table\"\n");
    let s = Scenario::from_toml_str(&ok, "test.toml").expect("a table on one host");
    assert_eq!(s.transport.samples, SamplePath::Table);
    let default = Scenario::from_toml_str(PAPER_TOML, "test.toml").expect("paper");
    assert_eq!(
        default.transport.samples,
        SamplePath::Table,
        "auto, on one host"
    );
    let ports = format!("{PAPER_TOML}\n[transport]\nsamples = \"ports\"\n");
    let ports = Scenario::from_toml_str(&ports, "test.toml").expect("ports");
    assert_eq!(ports.transport.samples, SamplePath::Ports);

    let text = format!(
        "{PAPER_TOML}\n[transport]\nsamples = \"table\"\n\n[[hosts]]\nname = \"a\"\nendpoint = \"tcp/10.0.0.1:7447\"\nagents = [1, 2, 3]\n\n[[hosts]]\nname = \"b\"\nendpoint = \"tcp/10.0.0.2:7447\"\nagents = [4, 5]\n"
    );
    let across = text.replace("samples = \"table\"\n", "");
    let across = Scenario::from_toml_str(&across, "test.toml").expect("two hosts");
    assert_eq!(
        across.transport.samples,
        SamplePath::Ports,
        "auto, across hosts"
    );
    let (_, key, problem) = invalid(&text);
    assert_eq!(key, "transport.samples");
    assert!(
        problem.to_string().contains("cannot cross hosts") && problem.to_string().contains("ports"),
        "{problem}"
    );

    let text = format!("{PAPER_TOML}\n[transport]\nsamples = \"tables\"\n");
    let err = Scenario::from_toml_str(&text, "test.toml").expect_err("unknown path");
    let shown = err.to_string();
    assert!(
        shown.contains("test.toml") && shown.contains("samples") && shown.contains("tables"),
        "{shown}"
    );
}
