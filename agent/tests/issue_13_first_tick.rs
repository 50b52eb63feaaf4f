//! Issue 13: the first tick started the command filter from the wrong angle.
//!
//! At tick 0 every Laplacian term was zeroed (`Exchange::First`), so the command filter
//! started at θf(0) = θ̄(0) computed without the neighbours: [−6, 2, −23, −14, −23]° for the
//! paper's agents instead of the law's [−167, 62, −86, −167, −53]°. The discrete loop then
//! converged, as the rate rose, to a different solution of the same law (below 0.05 m from
//! 2.6 s instead of the continuous-time 4.763 s). A rejoining agent restarted its filter the
//! same way. And in lockstep a missing k−1 neighbour message fell back, silently, to older
//! values.
//!
//! Now tick 0 runs on each neighbour's real tick-0 terms (computed from the scenario), a
//! rejoining agent's first tick on its neighbours' terms of the tick before, and a missing
//! message in lockstep stops the run with a protocol error.

use vtolflock_agent::control::{CommandFilter, ErrorTerms, LawInputs, step};
use vtolflock_agent::core::{AgentCore, AgentCoreError};
use vtolflock_common::scenario::{PAPER_TOML, Scenario};

fn paper() -> Scenario {
    Scenario::paper().expect("paper")
}

fn terms(x: f64) -> ErrorTerms {
    ErrorTerms {
        position_error: [x, -x],
        velocity_error: [0.5 * x, 0.25],
        virtual_velocity_error: [-x, 2.0 * x],
    }
}

/// θ̄(0) of the paper's agents, as the independent check gives it (and as
/// `control::tests::tick_0_runs_on_the_neighbours_real_tick_0_terms` derives by hand).
const PAPER_THETA_BAR_0_DEG: [f64; 5] = [-167.133, 61.854, -85.712, -166.454, -53.171];

#[test]
fn every_agents_tick_0_demand_uses_its_neighbours_real_terms() {
    let s = paper();
    for (i, a) in s.agents.iter().enumerate() {
        let mut core = AgentCore::new(&s, a.id).expect("core");
        let out = core.tick(0, &a.initial_state()).expect("tick 0");
        let deg = out.attitude_demand.to_degrees();
        assert!(
            (deg - PAPER_THETA_BAR_0_DEG[i]).abs() < 5e-4,
            "agent {}: θ̄(0) = {deg:.3}°, want {}°",
            a.id,
            PAPER_THETA_BAR_0_DEG[i]
        );
    }
}

#[test]
fn flocking_tick_0_uses_the_neighbours_velocities() {
    // No reference: z̃1 = p − q, ż̃1 = −q̇; agent 1's neighbours 2 and 3 start moving.
    // The reference table's sinusoid, from its kind to its omega, becomes kind = "none".
    let start = PAPER_TOML
        .find("kind = \"sinusoid\"")
        .expect("the paper's reference");
    let end = start
        + PAPER_TOML[start..]
            .find("omega = 1.0")
            .expect("the sinusoid's omega")
        + "omega = 1.0".len();
    let text = format!(
        "{}kind = \"none\"{}",
        &PAPER_TOML[..start],
        &PAPER_TOML[end..]
    )
    .replace(
        "position = [4.0, 0.0]",
        "position = [4.0, 0.0]\nvelocity = [1.0, 0.0]",
    );
    let s = Scenario::from_toml_str(&text, "flock.toml").expect("valid");
    assert!(!s.reference.is_tracking());
    let mut core = AgentCore::new(&s, 1).expect("core");
    let out = core.tick(0, &s.agents[0].initial_state()).expect("tick 0");
    // Agent 1 at rest, agent 2 at (1, 0) m/s, agent 3 at rest, so ż̃1 = −q̇ and
    // (L ż̃1)_1 = 2·0 − (−1, 0) − 0 = (1, 0). With z̃1_j = p_j − (x_j, y_j):
    //   z̃1_1 = (−3.1756, −5.618), z̃1_2 = (−5.902, 0.618), z̃1_3 = (3.1756, −3.618),
    //   z̃1_4 = (0, −2), z̃1_5 = (5.9021, 2.618).
    // (L z̃1)_1 = 2 z̃1_1 − z̃1_2 − z̃1_3 = (−3.6248, −8.236); without β, z̃2_1 = q̇_1 − (L z̃1)_1.
    let e2 = out.published.virtual_velocity_error;
    assert!(
        (e2[0] - 3.6248).abs() < 1e-12 && (e2[1] - 8.236).abs() < 1e-12,
        "{e2:?}"
    );
    // Two hops: z̃2_2 needs agents 1, 4 and 5, z̃2_3 agents 1 and 5:
    //   (L z̃1)_2 = 3 z̃1_2 − z̃1_1 − z̃1_4 − z̃1_5 = (−20.4325, 6.854), z̃2_2 = (1, 0) − that
    //   = (21.4325, −6.854); (L z̃1)_3 = 2 z̃1_3 − z̃1_1 − z̃1_5 = (3.6247, −4.236),
    //   z̃2_3 = (−3.6247, 4.236).
    // (L z̃2)_1 = 2 z̃2_1 − z̃2_2 − z̃2_3 = (−10.5582, 19.09);
    // a = (L ż̃1) − r (L z̃2) = (11.5582, −19.09); θ̄ = atan2(−11.5582, −19.09 + 9.81).
    let want = (-11.5582f64).atan2(-19.09 + 9.81);
    assert!(
        (out.attitude_demand - want).abs() < 1e-9,
        "θ̄(0) = {}, want {want}",
        out.attitude_demand
    );
}

#[test]
fn a_missing_neighbour_message_in_lockstep_stops_the_run() {
    let s = paper();
    // Agent 1's neighbours are 2 and 3.
    let mut core = AgentCore::new(&s, 1).expect("core");
    let state = s.agents[0].initial_state();
    core.tick(0, &state).expect("tick 0");
    core.accept(2, 0, terms(0.1)).expect("neighbour");
    core.accept(3, 0, terms(0.2)).expect("neighbour");
    core.tick(1, &state)
        .expect("tick 1 has both tick-0 messages");
    core.accept(2, 1, terms(0.1)).expect("neighbour");
    // Agent 3's tick-1 message never comes.
    let err = core.tick(2, &state).expect_err("must refuse");
    assert_eq!(
        err,
        AgentCoreError::MissingNeighbour {
            id: 1,
            tick: 2,
            neighbour: 3,
            wanted: 1,
            last: Some(0)
        }
    );
    let text = err.to_string();
    assert!(
        text.contains("lockstep protocol error") && text.contains("neighbour 3"),
        "{text}"
    );
    assert_eq!(core.stale_ticks(), 0);
}

#[test]
fn a_refused_neighbour_message_runs_on_older_values_and_is_counted() {
    let s = paper();
    let mut core = AgentCore::new(&s, 1).expect("core");
    let state = s.agents[0].initial_state();
    core.tick(0, &state).expect("tick 0");
    core.accept(2, 0, terms(0.1)).expect("neighbour");
    core.accept(3, 0, terms(0.2)).expect("neighbour");
    core.tick(1, &state).expect("tick 1");
    core.accept(2, 1, terms(0.1)).expect("neighbour");
    core.refuse(3, 1); // it came, as NaN
    let stale = core.tick(2, &state).expect("refused, not missing");
    assert_eq!(core.stale_ticks(), 1);
    // The same tick with agent 3's tick-0 values delivered as tick 1 gives the same numbers.
    let mut twin = AgentCore::new(&s, 1).expect("core");
    twin.tick(0, &state).expect("tick 0");
    twin.accept(2, 0, terms(0.1)).expect("neighbour");
    twin.accept(3, 0, terms(0.2)).expect("neighbour");
    twin.tick(1, &state).expect("tick 1");
    twin.accept(2, 1, terms(0.1)).expect("neighbour");
    twin.accept(3, 1, terms(0.2)).expect("neighbour");
    assert_eq!(twin.tick(2, &state).expect("tick 2"), stale);
}

#[test]
fn a_rejoining_agent_starts_from_its_neighbours_terms_of_the_tick_before() {
    let s = paper();
    let state = s.agents[0].initial_state();
    let rejoined = |with_old: bool| {
        let mut core = AgentCore::new(&s, 1).expect("core");
        core.rejoin(500, |_| true, [0.0; 6]);
        if with_old {
            core.accept(2, 300, terms(9.0)).expect("neighbour");
            core.accept(3, 301, terms(-9.0)).expect("neighbour");
        }
        core.accept(2, 499, terms(0.1)).expect("neighbour");
        core.accept(3, 499, terms(0.2)).expect("neighbour");
        core.tick(500, &state).expect("first tick back")
    };
    let out = rejoined(false);
    assert_eq!(rejoined(true), out);
    // It is the law on exactly those two messages, with a fresh filter, at t = 0.5 s.
    let l = LawInputs {
        controller: &s.controller,
        vehicle: &s.vehicle,
        offset: s.agents[0].offset,
        reference: s.reference.at(0.5),
        tracking: true,
        dt: s.dt(),
    };
    let want = step(
        &state,
        &[terms(0.1), terms(0.2)],
        &l,
        &mut CommandFilter::default(),
    );
    assert_eq!(out, want);
    let mut missing = AgentCore::new(&s, 1).expect("core");
    missing.rejoin(500, |_| true, [0.0; 6]);
    missing.accept(2, 499, terms(0.1)).expect("neighbour");
    assert!(
        matches!(
            missing.tick(500, &state),
            Err(AgentCoreError::MissingNeighbour {
                neighbour: 3,
                wanted: 499,
                ..
            })
        ),
        "a newcomer's first tick needs every neighbour's message of the tick before"
    );
    // A neighbour's terms change the demand: the filter does not start from θ̄ without them.
    let mut alone = AgentCore::new(&s, 1).expect("core");
    alone.rejoin(500, |_| false, [0.0; 6]);
    let no_neighbours = alone.tick(500, &state).expect("no neighbours");
    assert!(
        (no_neighbours.attitude_demand - out.attitude_demand).abs() > 0.05,
        "{} vs {}",
        no_neighbours.attitude_demand,
        out.attitude_demand
    );
}

/// Real time takes each neighbour's newest terms, however old, but not from before the
/// agent left: a neighbour heard from only then is left out of its first tick back.
#[test]
fn a_rejoining_agent_ignores_what_it_heard_before_it_left() {
    let text = PAPER_TOML.replace("mode = \"lockstep\"", "mode = \"realtime\"");
    let s = Scenario::from_toml_str(&text, "rt.toml").expect("valid");
    let state = s.agents[0].initial_state();
    let mut core = AgentCore::new(&s, 1).expect("core");
    core.rejoin(500, |_| true, [0.0; 6]);
    core.accept(2, 499, terms(0.1)).expect("neighbour");
    core.accept(3, 301, terms(-9.0)).expect("neighbour"); // from before it left
    let out = core.tick(500, &state).expect("first tick back");
    let l = LawInputs {
        controller: &s.controller,
        vehicle: &s.vehicle,
        offset: s.agents[0].offset,
        reference: s.reference.at(0.5),
        tracking: true,
        dt: s.dt(),
    };
    let want = step(&state, &[terms(0.1)], &l, &mut CommandFilter::default());
    assert_eq!(out, want, "only neighbour 2's tick-499 terms count");
}
