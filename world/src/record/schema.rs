//! The channels of a recording: topic, schema name and the JSON Schema (`jsonschema`
//! encoding) of each.
//!
//! Where Foxglove has a well-known schema for what a channel carries, the channel uses its
//! name (`foxglove.SceneUpdate`, `foxglove.Grid`, ...) and the fields Foxglove documents for
//! it, so that Foxglove and Lichtblick draw it with no set-up. The schemas below are written
//! here, and cover only the fields vtolflock writes; a viewer identifies a well-known schema
//! by its name, and reads `bytes` fields (the grid's cells) as base64 because the schema says
//! `contentEncoding: base64`. The other channels are vtolflock's own (`vtolflock.*`), plain
//! JSON objects that Foxglove's Plot and Raw Messages panels read as they are.

use serde_json::{Value, json};

/// One channel of a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChannelDef {
    pub topic: &'static str,
    pub schema: &'static str,
    /// Whether a view frame (`--record-rate`) decimates it; the others are written as they
    /// happen (hashes every tick, events, laser frames, waypoints, the map once).
    pub view: bool,
}

pub const SCENE: ChannelDef = ChannelDef {
    topic: "/flock/scene",
    schema: "foxglove.SceneUpdate",
    view: true,
};
pub const POSES: ChannelDef = ChannelDef {
    topic: "/flock/poses",
    schema: "foxglove.PosesInFrame",
    view: true,
};
pub const REFERENCE: ChannelDef = ChannelDef {
    topic: "/flock/reference",
    schema: "foxglove.PoseInFrame",
    view: true,
};
pub const STATES: ChannelDef = ChannelDef {
    topic: "/flock/states",
    schema: "vtolflock.FlockStates",
    view: true,
};
pub const ERRORS: ChannelDef = ChannelDef {
    topic: "/flock/errors",
    schema: "vtolflock.FlockErrors",
    view: true,
};
pub const LATENCY: ChannelDef = ChannelDef {
    topic: "/latency",
    schema: "vtolflock.Latency",
    view: true,
};
pub const HASH: ChannelDef = ChannelDef {
    topic: "/state_hash",
    schema: "vtolflock.StateHash",
    view: false,
};
pub const EVENTS: ChannelDef = ChannelDef {
    topic: "/events",
    schema: "foxglove.Log",
    view: false,
};
pub const FAULTS: ChannelDef = ChannelDef {
    topic: "/flock/faults",
    schema: "vtolflock.FaultEvent",
    view: false,
};
pub const MAP: ChannelDef = ChannelDef {
    topic: "/map",
    schema: "foxglove.Grid",
    view: false,
};
pub const LASER: ChannelDef = ChannelDef {
    topic: "/laser",
    schema: "foxglove.LaserScan",
    view: false,
};
pub const WAYPOINT: ChannelDef = ChannelDef {
    topic: "/mission/waypoint",
    schema: "foxglove.PoseInFrame",
    view: false,
};
pub const SUMMARY: ChannelDef = ChannelDef {
    topic: "/run/summary",
    schema: "vtolflock.RunEnd",
    view: false,
};

/// Every channel, in id order (a channel's id is its index + 1).
pub const ALL: [ChannelDef; 13] = [
    SCENE, POSES, REFERENCE, STATES, ERRORS, LATENCY, HASH, EVENTS, FAULTS, MAP, LASER, WAYPOINT,
    SUMMARY,
];

/// The frame every pose is in: the map's (x right, y up; z = 0).
pub const FRAME: &str = "world";

fn time() -> Value {
    json!({"type": "object", "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}})
}

fn xyz() -> Value {
    json!({"type": "object", "properties": {
        "x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}})
}

fn pose() -> Value {
    json!({"title": "foxglove.Pose", "type": "object", "properties": {
        "position": xyz(),
        "orientation": {"type": "object", "properties": {
            "x": {"type": "number"}, "y": {"type": "number"},
            "z": {"type": "number"}, "w": {"type": "number"}}}}})
}

fn color() -> Value {
    json!({"type": "object", "properties": {
        "r": {"type": "number"}, "g": {"type": "number"},
        "b": {"type": "number"}, "a": {"type": "number"}}})
}

fn numbers() -> Value {
    json!({"type": "array", "items": {"type": "number"}})
}

fn object(title: &str, description: &str, properties: Value) -> Value {
    json!({"title": title, "description": description, "type": "object", "properties": properties})
}

/// The JSON Schema of `def`'s messages.
#[must_use]
pub fn json_schema(def: &ChannelDef) -> Value {
    match def.schema {
        "foxglove.SceneUpdate" => {
            let sphere = json!({"type": "object", "properties": {
                "pose": pose(), "size": xyz(), "color": color()}});
            let arrow = json!({"type": "object", "properties": {
                "pose": pose(), "shaft_length": {"type": "number"},
                "shaft_diameter": {"type": "number"}, "head_length": {"type": "number"},
                "head_diameter": {"type": "number"}, "color": color()}});
            let line = json!({"type": "object", "properties": {
                "type": {"type": "integer", "description": "0 line strip, 1 line loop, 2 line list"},
                "pose": pose(), "thickness": {"type": "number"},
                "scale_invariant": {"type": "boolean"},
                "points": {"type": "array", "items": xyz()}, "color": color()}});
            let text = json!({"type": "object", "properties": {
                "pose": pose(), "billboard": {"type": "boolean"},
                "font_size": {"type": "number"}, "scale_invariant": {"type": "boolean"},
                "color": color(), "text": {"type": "string"}}});
            let entity = json!({"title": "foxglove.SceneEntity", "type": "object", "properties": {
                "timestamp": time(), "frame_id": {"type": "string"}, "id": {"type": "string"},
                "lifetime": time(), "frame_locked": {"type": "boolean"},
                "spheres": {"type": "array", "items": sphere},
                "arrows": {"type": "array", "items": arrow},
                "lines": {"type": "array", "items": line},
                "texts": {"type": "array", "items": text}}});
            object(
                def.schema,
                "The flock: agents (spheres), headings (arrows), the graph's edges between agents of the flock (lines), the reference and the waypoint",
                json!({"deletions": {"type": "array", "items": {"type": "object"}},
                       "entities": {"type": "array", "items": entity}}),
            )
        }
        "foxglove.PosesInFrame" => object(
            def.schema,
            "Every agent of the flock's pose, in id order",
            json!({"timestamp": time(), "frame_id": {"type": "string"},
                   "poses": {"type": "array", "items": pose()}}),
        ),
        "foxglove.PoseInFrame" => object(
            def.schema,
            "A pose: the reference centroid r_d, or the planner's waypoint",
            json!({"timestamp": time(), "frame_id": {"type": "string"}, "pose": pose()}),
        ),
        "foxglove.Grid" => object(
            def.schema,
            "The mission's map: one uint8 per cell, 100 blocked, 0 free, rows from the origin up",
            json!({"timestamp": time(), "frame_id": {"type": "string"}, "pose": pose(),
                   "column_count": {"type": "integer", "minimum": 0},
                   "cell_size": {"type": "object", "properties": {
                       "x": {"type": "number"}, "y": {"type": "number"}}},
                   "row_stride": {"type": "integer", "minimum": 0},
                   "cell_stride": {"type": "integer", "minimum": 0},
                   "fields": {"type": "array", "items": {"type": "object", "properties": {
                       "name": {"type": "string"}, "offset": {"type": "integer"},
                       "type": {"type": "integer", "description": "1: UINT8"}}}},
                   "data": {"type": "string", "contentEncoding": "base64"}}),
        ),
        "foxglove.LaserScan" => object(
            def.schema,
            "The laser frame the world sends the planner (pose: the flock's centroid and the laser's heading)",
            json!({"timestamp": time(), "frame_id": {"type": "string"}, "pose": pose(),
                   "start_angle": {"type": "number"}, "end_angle": {"type": "number"},
                   "ranges": numbers(), "intensities": numbers()}),
        ),
        "foxglove.Log" => object(
            def.schema,
            "Fault and membership events: an agent lost (died, frozen), taken back (restarted, rejoined); the planner lost or back",
            json!({"timestamp": time(),
                   "level": {"type": "integer", "description": "2 info, 3 warning"},
                   "message": {"type": "string"}, "name": {"type": "string"},
                   "file": {"type": "string"}, "line": {"type": "integer"}}),
        ),
        "vtolflock.FlockStates" => object(
            def.schema,
            "Every agent's state [x, y, theta, vx, vy, omega] (m, rad, m/s, rad/s) in id order, and whether it is in the flock",
            json!({"tick": {"type": "integer"}, "t": {"type": "number"},
                   "ids": {"type": "array", "items": {"type": "integer"}},
                   "alive": {"type": "array", "items": {"type": "boolean"}},
                   "states": {"type": "array", "items": numbers()},
                   "reference": {"type": ["array", "null"], "items": {"type": "number"}},
                   "formation_error": {"type": "number"}}),
        ),
        "vtolflock.FlockErrors" => object(
            def.schema,
            "Formation error (max_ij |(p_i - p_j) - (P_i - P_j)|, m), centroid error (m, null without a reference), velocity disagreement (m/s)",
            json!({"tick": {"type": "integer"}, "t": {"type": "number"},
                   "formation_error": {"type": "number"},
                   "centroid_error": {"type": ["number", "null"]},
                   "velocity_disagreement": {"type": "number"},
                   "alive": {"type": "integer"}}),
        ),
        "vtolflock.Latency" => object(
            def.schema,
            "Per-hop latency seen by the world since the last frame (wall time, us): command (agent send to world receive) max and mean, tick (first sense sample out to the last command in) max; processes only",
            json!({"tick": {"type": "integer"}, "commands": {"type": "integer"},
                   "command_max_us": {"type": "number"}, "command_mean_us": {"type": "number"},
                   "tick_max_us": {"type": "number"}}),
        ),
        "vtolflock.StateHash" => object(
            def.schema,
            "FNV-1a 64 over (id, x, y, theta, vx, vy, omega) bits of every agent in id order, after `tick` ticks (as RunReport::final_state_hash)",
            json!({"tick": {"type": "integer"}, "hash": {"type": "string"}}),
        ),
        "vtolflock.FaultEvent" => object(
            def.schema,
            "The world's event as it logged it (the summary's `faults` and `planner_faults` entries)",
            json!({"Agent": {"type": "object"}, "Planner": {"type": "object"}}),
        ),
        "vtolflock.RunEnd" => object(
            def.schema,
            "Written once when the run ends: outcome, ticks and the final-state hash",
            json!({"outcome": {"type": "string"}, "ticks": {"type": "integer"},
                   "final_state_hash": {"type": "string"}}),
        ),
        _ => json!({"type": "object"}),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_channel_has_a_titled_schema_and_a_unique_topic() {
        let mut topics: Vec<&str> = ALL.iter().map(|c| c.topic).collect();
        topics.sort_unstable();
        topics.dedup();
        assert_eq!(topics.len(), ALL.len());
        for c in &ALL {
            let s = json_schema(c);
            assert_eq!(s["title"], c.schema, "{}", c.topic);
            assert_eq!(s["type"], "object");
        }
        assert_eq!(
            json_schema(&MAP)["properties"]["data"]["contentEncoding"],
            "base64"
        );
    }
}
