//! The data files the planner commands need, built into the binary so that every command runs
//! from any directory, as the paper scenario does (`common::scenario::PAPER_TOML`). A flag that
//! names files (`plan-bench --maps DIR`, `plan --map/--scen`, `fce-log LOG`) reads those instead.
//!
//! - our two rooms (`data/maps/`), for `plan-bench`;
//! - the Moving AI benchmark sets (`data/movingai/`), for `plan --set`;
//! - the CARMEN laser logs (`data/carmen/`), for `fce-log` without a log.
//!
//! The plots' font is embedded by [`crate::fonts`].

/// One embedded file: its name in `data/` and its bytes.
#[derive(Debug, Clone, Copy)]
pub struct Embedded {
    /// Path below `data/`, e.g. `maps/room1.map`.
    pub name: &'static str,
    /// The file's bytes.
    pub bytes: &'static [u8],
}

impl Embedded {
    /// How errors and outputs name it: `<embedded data/maps/room1.map>`.
    #[must_use]
    pub fn origin(&self) -> String {
        format!("<embedded data/{}>", self.name)
    }

    /// The file's text; the embedded text files are UTF-8 (checked by a test).
    ///
    /// # Errors
    /// Only for a build whose data is not UTF-8.
    pub fn text(&self) -> anyhow::Result<&'static str> {
        std::str::from_utf8(self.bytes)
            .map_err(|e| anyhow::anyhow!("{} is not UTF-8 text: {e}", self.origin()))
    }
}

macro_rules! embed {
    ($name:literal) => {
        Embedded {
            name: $name,
            bytes: include_bytes!(concat!("../../data/", $name)),
        }
    };
}

/// Our rooms, by name (`room1`, `room2`).
pub const ROOMS: [(&str, Embedded); 2] = [
    ("room1", embed!("maps/room1.map")),
    ("room2", embed!("maps/room2.map")),
];

/// A Moving AI benchmark set: a map and its problems.
#[derive(Debug, Clone, Copy)]
pub struct MovingAiSet {
    /// The set's name on the command line (`arena2`, `8room_000`).
    pub name: &'static str,
    /// The `.map` file.
    pub map: Embedded,
    /// The `.map.scen` file.
    pub scen: Embedded,
}

/// Every embedded Moving AI set.
pub const MOVING_AI: [MovingAiSet; 2] = [
    MovingAiSet {
        name: "arena2",
        map: embed!("movingai/arena2.map"),
        scen: embed!("movingai/arena2.map.scen"),
    },
    MovingAiSet {
        name: "8room_000",
        map: embed!("movingai/8room_000.map"),
        scen: embed!("movingai/8room_000.map.scen"),
    },
];

/// The CARMEN logs (gzip), csail (361 beams) first.
pub const CARMEN_LOGS: [Embedded; 2] = [
    embed!("carmen/csail-corrected.log.gz"),
    embed!("carmen/intel-corrected.log.gz"),
];

/// The embedded room called `name`.
#[must_use]
pub fn room(name: &str) -> Option<Embedded> {
    ROOMS.iter().find(|(n, _)| *n == name).map(|(_, e)| *e)
}

/// The embedded Moving AI set called `name`.
#[must_use]
pub fn moving_ai(name: &str) -> Option<MovingAiSet> {
    MOVING_AI.iter().find(|s| s.name == name).copied()
}

/// The names of the embedded Moving AI sets, for help and error texts: `arena2, 8room_000`.
#[must_use]
pub fn moving_ai_names() -> String {
    MOVING_AI.map(|s| s.name).join(", ")
}

/// `hint` for a file that could not be read: what a relative path was relative to.
#[must_use]
pub fn relative_hint(path: &std::path::Path) -> String {
    if path.is_relative() {
        let cwd =
            std::env::current_dir().map_or_else(|_| "?".to_owned(), |d| d.display().to_string());
        format!(" (a relative path is read from the current directory, {cwd})")
    } else {
        String::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_text_files_are_text_and_parse() {
        for (name, e) in ROOMS {
            let text = e.text().unwrap();
            let (g, _) = vtolflock_common::map::parse_map(text, &e.origin(), 1.0).unwrap();
            assert!(g.width() >= 400, "{name}");
        }
        for s in MOVING_AI {
            vtolflock_common::map::parse_map(s.map.text().unwrap(), &s.map.origin(), 1.0).unwrap();
            let scen = vtolflock_common::map::parse_scen(s.scen.text().unwrap(), &s.scen.origin())
                .unwrap();
            assert!(scen.len() > 100, "{}", s.name);
        }
        for log in CARMEN_LOGS {
            assert_eq!(&log.bytes[..2], &[0x1f, 0x8b], "{} is gzip", log.name);
        }
        assert!(room("room3").is_none() && moving_ai("arena2").is_some());
    }
}
