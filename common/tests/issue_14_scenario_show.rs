//! Issue 14, item 9: `scenario show` printed the embedded scenario without the optional
//! keys and sections (`[[faults]]`, `[supervisor]`, `[transport]`, `[mission]`, ...), so a
//! user starting from it could not see them. The embedded scenario (what `show` prints) now
//! carries them commented out, with their defaults. These tests delete the `# ` of those
//! lines and parse the result, so the shown text cannot rot: a wrong default, a renamed key
//! or a bad example fails here.

use vtolflock_common::scenario::{PAPER_TOML, Scenario};

/// The text of an optional line (`# key = value` or `# [section]`), without its `# `.
fn optional(line: &str) -> Option<&str> {
    let rest = line.strip_prefix("# ")?;
    let key = rest.split_once(" = ").is_some_and(|(k, _)| {
        !k.is_empty()
            && k.chars()
                .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
    });
    (key || rest.starts_with('[')).then_some(rest)
}

/// The paragraphs (between blank lines) of the embedded scenario.
fn paragraphs() -> Vec<Vec<&'static str>> {
    PAPER_TOML
        .split("\n\n")
        .map(|p| p.lines().collect())
        .collect()
}

/// The first optional section header of a paragraph (`"[swarm]"`), or `""`.
fn group(paragraph: &[&str]) -> &'static str {
    for line in paragraph {
        match optional(line) {
            Some(h) if h.starts_with("[swarm]") => return "swarm",
            Some(h) if h.starts_with("[mission") => return "mission",
            Some(h) if h.starts_with('[') => return "",
            _ => {}
        }
    }
    ""
}

/// The embedded scenario with the optional lines of the groups `pick` takes uncommented, and
/// the paragraphs `drop` takes (by their first line) left out.
fn uncommented(pick: impl Fn(&str) -> bool, drop: impl Fn(&str) -> bool) -> String {
    let mut out = String::new();
    for p in paragraphs() {
        if p.first().is_some_and(|l| drop(l)) {
            continue;
        }
        let take = pick(group(&p));
        for line in &p {
            match optional(line) {
                Some(text) if take => out.push_str(text),
                _ => out.push_str(line),
            }
            out.push('\n');
        }
        out.push('\n');
    }
    out
}

#[test]
fn the_shown_text_has_every_optional_section() {
    for section in [
        "# [swarm]",
        "# [transport]",
        "# [supervisor]",
        "# [[faults]]",
        "# [mission]",
        "# [mission.laser]",
        "# [mission.tracker]",
        "# divergence_radius_m = ",
        "# liveness_deadline_ms = ",
        "# liveness_deadline_ticks = ",
        "# failsafe = ",
        "# thrust_limits = ",
        "# moment_limit = ",
        "# phase = ",
        "# velocity = ",
    ] {
        assert!(PAPER_TOML.contains(section), "{section} is not shown");
    }
}

/// Uncommented, the defaults change nothing; what is off by default is an example.
#[test]
fn the_shown_defaults_uncommented_are_the_defaults() {
    let text = uncommented(|g| g.is_empty(), |_| false);
    assert!(text.contains("\n[supervisor]\n") && text.contains("\n[transport]\n"));
    let mut s = Scenario::from_toml_str(&text, "shown.toml")
        .unwrap_or_else(|e| panic!("{e}\n--- the text:\n{text}"));
    // The examples: four faults (the stop with a duration is a stop and a cont), the actuator
    // limits, a spin budget, the world's group's extra agents and a tail poll (given, it
    // holds in real time too).
    assert_eq!(s.faults.len(), 5, "{:?}", s.faults);
    assert_eq!(s.vehicle.thrust_limits, Some([0.0, 20.0]));
    assert_eq!(s.vehicle.moment_limit, Some(50.0));
    assert_eq!(s.transport.spin_us, Some(50));
    assert_eq!(s.transport.world_group_extra, Some(8));
    assert_eq!(s.transport.tail_spin_us, Some(1000));
    s.faults.clear();
    s.vehicle.thrust_limits = None;
    s.vehicle.moment_limit = None;
    s.transport.spin_us = None;
    s.transport.world_group_extra = None;
    s.transport.tail_spin_us = None;
    // And one host for everything, which makes the wake-up broadcast (issue 11).
    assert_eq!(s.hosts.as_ref().map(|h| h.hosts.len()), Some(1));
    assert_eq!(
        s.transport.wake,
        vtolflock_common::wake::WakeStrategy::Broadcast
    );
    // ... and the samples go over ports, as every run with a [[hosts]] table's do.
    assert_eq!(
        s.transport.samples,
        vtolflock_common::mailbox::SamplePath::Ports
    );
    s.hosts = None;
    s.transport.wake = vtolflock_common::wake::WakeStrategy::Auto;
    s.transport.samples = vtolflock_common::mailbox::SamplePath::Table;
    assert_eq!(s, Scenario::paper().expect("paper"));
}

/// The `[swarm]` shown, in place of the `[[agents]]` list, generates the same five ids.
#[test]
fn the_shown_swarm_uncommented_parses() {
    let text = uncommented(|g| g == "swarm", |first| first == "[[agents]]");
    let s = Scenario::from_toml_str(&text, "shown.toml")
        .unwrap_or_else(|e| panic!("{e}\n--- the text:\n{text}"));
    let ids: Vec<u32> = s.agents.iter().map(|a| a.id).collect();
    assert_eq!(ids, [1, 2, 3, 4, 5]);
}

/// The `[mission]` shown, with a planner reference, parses, and its defaults are the
/// parser's.
#[test]
fn the_shown_mission_uncommented_parses_with_the_defaults() {
    let planner = |text: String| {
        let start = text.find("[reference]").expect("[reference]");
        let end = start + text[start..].find("\n\n").expect("end of [reference]");
        format!(
            "{}[reference]\nkind = \"planner\"\nstart = [13.0, 12.95]{}",
            &text[..start],
            &text[end..]
        )
    };
    // Resolved from a file in deploy/scenarios, as the example's map path is written.
    let origin = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../deploy/scenarios/shown.toml"
    );
    let text = planner(uncommented(|g| g == "mission", |_| false));
    let s = Scenario::from_toml_str(&text, origin)
        .unwrap_or_else(|e| panic!("{e}\n--- the text:\n{text}"));
    let shown = s.mission.expect("a mission");
    let bare = planner(format!(
        "{PAPER_TOML}\n[mission]\nmap = \"../../data/maps/room2.map\"\ngoal = [7.0, 6.95]\n"
    ));
    let defaults = Scenario::from_toml_str(&bare, origin)
        .expect("bare mission")
        .mission
        .expect("a mission");
    assert_eq!(shown, defaults);
}
