//! The JSON bodies of a recording's messages, each written into a reused `String`.
//!
//! Only the writer thread calls these (see `writer`): formatting is most of what recording
//! costs, and it is kept off the world's tick loop. Numbers are written by hand where
//! `format!` was slow (see [`num`]); the exact states and the hashes read back bit for bit.

use super::LABELLED_AGENTS;
use super::batch::{Hops, RunEnd, View};
use super::schema;
use crate::event_log::LoggedEvent;
use std::fmt::Write as _;
use vtolflock_common::map::OccupancyGrid;
use vtolflock_common::messages::ScanMsg;
use vtolflock_common::vehicle::VehicleState;

/// `/state_hash`.
///
/// Written digit by digit, not with `write!`: it is the one message of every tick, and the
/// formatting machinery (padding, width) was a tenth of the writer thread's time.
pub fn hash(buf: &mut String, tick: u64, hash: u64) {
    buf.clear();
    buf.push_str(r#"{"tick":"#);
    decimal(buf, tick);
    buf.push_str(r#","hash":""#);
    for shift in (0..16).rev() {
        let digit = ((hash >> (4 * shift)) & 0xf) as u8;
        buf.push(char::from(b"0123456789abcdef"[digit as usize]));
    }
    buf.push_str(r#""}"#);
}

/// `v` in decimal, as `{v}` writes it.
fn decimal(buf: &mut String, v: u64) {
    let mut digits = [0u8; 20];
    let mut at = digits.len();
    let mut v = v;
    loop {
        at -= 1;
        digits[at] = b'0' + (v % 10) as u8;
        v /= 10;
        if v == 0 {
            break;
        }
    }
    for &d in &digits[at..] {
        buf.push(char::from(d));
    }
}

/// What one view frame draws from: the flock at one tick.
pub struct Flock<'a> {
    pub tick: u64,
    pub t_ns: u64,
    pub ids: &'a [u32],
    pub states: &'a [VehicleState],
    pub alive: &'a [bool],
    pub view: &'a View,
}

/// `/flock/scene`: agents, headings, edges, reference, waypoint.
pub fn scene(buf: &mut String, f: &Flock<'_>, edges: &[(usize, usize)]) {
    let (ids, states, alive) = (f.ids, f.states, f.alive);
    buf.clear();
    buf.push_str(r#"{"deletions":[],"entities":[{"#);
    stamp(buf, f.t_ns);
    let _ = write!(
        buf,
        r#","frame_id":"{}","id":"flock","lifetime":{{"sec":0,"nsec":0}},"frame_locked":false,"spheres":["#,
        schema::FRAME
    );
    let mut first = true;
    for (s, &a) in states.iter().zip(alive) {
        comma(buf, &mut first);
        let c = if a {
            (0.12, 0.47, 0.71, 1.0)
        } else {
            (0.6, 0.6, 0.6, 0.5)
        };
        sphere(buf, s.x, s.y, 0.3, c);
    }
    if let Some(r) = f.view.reference {
        comma(buf, &mut first);
        sphere(buf, r[0], r[1], 0.2, (0.84, 0.15, 0.16, 1.0));
    }
    if let Some(w) = f.view.waypoint {
        comma(buf, &mut first);
        sphere(buf, w[0], w[1], 0.25, (0.17, 0.63, 0.17, 1.0));
    }
    buf.push_str(r#"],"arrows":["#);
    let mut first = true;
    for (s, _) in states.iter().zip(alive).filter(|(_, a)| **a) {
        comma(buf, &mut first);
        buf.push_str(r#"{"pose":"#);
        // The body's thrust axis is its +y at θ = 0 (upright): heading θ + π/2.
        pose(buf, s.x, s.y, s.theta + std::f64::consts::FRAC_PI_2);
        buf.push_str(
            r#","shaft_length":0.5,"shaft_diameter":0.06,"head_length":0.2,"head_diameter":0.15,"color":{"r":1,"g":0.5,"b":0.05,"a":1}}"#,
        );
    }
    buf.push_str(
        r#"],"lines":[{"type":2,"pose":{"position":{"x":0,"y":0,"z":0},"orientation":{"x":0,"y":0,"z":0,"w":1}},"thickness":0.04,"scale_invariant":false,"color":{"r":0.3,"g":0.3,"b":0.3,"a":0.8},"points":["#,
    );
    let mut first = true;
    for &(i, j) in edges {
        if !(alive[i] && alive[j]) {
            continue;
        }
        for s in [&states[i], &states[j]] {
            comma(buf, &mut first);
            buf.push_str(r#"{"x":"#);
            num(buf, s.x, 4);
            buf.push_str(r#","y":"#);
            num(buf, s.y, 4);
            buf.push_str(r#","z":0}"#);
        }
    }
    buf.push_str(r#"]}],"texts":["#);
    if ids.len() <= LABELLED_AGENTS {
        let mut first = true;
        for (id, s) in ids.iter().zip(states) {
            comma(buf, &mut first);
            buf.push_str(r#"{"pose":"#);
            pose(buf, s.x + 0.3, s.y + 0.3, 0.0);
            let _ = write!(
                buf,
                r#","billboard":true,"font_size":14,"scale_invariant":true,"color":{{"r":0,"g":0,"b":0,"a":1}},"text":"{id}"}}"#
            );
        }
    }
    buf.push_str("]}]}");
}

/// `/flock/poses`: every live agent's pose.
pub fn poses(buf: &mut String, f: &Flock<'_>) {
    buf.clear();
    buf.push('{');
    stamp(buf, f.t_ns);
    let _ = write!(buf, r#","frame_id":"{}","poses":["#, schema::FRAME);
    let mut first = true;
    for (s, _) in f.states.iter().zip(f.alive).filter(|(_, a)| **a) {
        comma(buf, &mut first);
        pose(buf, s.x, s.y, s.theta + std::f64::consts::FRAC_PI_2);
    }
    buf.push_str("]}");
}

/// A `foxglove.PoseInFrame` at (x, y), no rotation: `/flock/reference`, `/mission/waypoint`.
pub fn point(buf: &mut String, t_ns: u64, p: [f64; 2]) {
    buf.clear();
    buf.push('{');
    stamp(buf, t_ns);
    let _ = write!(buf, r#","frame_id":"{}","pose":"#, schema::FRAME);
    pose(buf, p[0], p[1], 0.0);
    buf.push('}');
}

/// `/flock/states`: full precision (the figures are drawn from them).
pub fn states(buf: &mut String, f: &Flock<'_>) {
    buf.clear();
    let _ = write!(
        buf,
        r#"{{"tick":{},"t":{},"ids":{:?},"alive":{:?},"states":["#,
        f.tick,
        f.t_ns as f64 / 1e9,
        f.ids,
        f.alive
    );
    let mut first = true;
    for s in f.states {
        comma(buf, &mut first);
        let a = s.to_array();
        let _ = write!(
            buf,
            "[{:?},{:?},{:?},{:?},{:?},{:?}]",
            a[0], a[1], a[2], a[3], a[4], a[5]
        );
    }
    buf.push_str(r#"],"reference":"#);
    match f.view.reference {
        Some(r) => {
            let _ = write!(buf, "[{:?},{:?}]", r[0], r[1]);
        }
        None => buf.push_str("null"),
    }
    buf.push_str(r#","formation_error":"#);
    num_exact(buf, f.view.metrics.formation_error);
    buf.push('}');
}

/// `/flock/errors`.
pub fn errors(buf: &mut String, f: &Flock<'_>) {
    let m = &f.view.metrics;
    buf.clear();
    let _ = write!(buf, r#"{{"tick":{},"t":{},"#, f.tick, f.t_ns as f64 / 1e9);
    buf.push_str(r#""formation_error":"#);
    num_exact(buf, m.formation_error);
    buf.push_str(r#","centroid_error":"#);
    match m.centroid_error {
        Some(c) => num_exact(buf, c),
        None => buf.push_str("null"),
    }
    buf.push_str(r#","velocity_disagreement":"#);
    num_exact(buf, m.velocity_disagreement);
    let _ = write!(
        buf,
        r#","alive":{}}}"#,
        f.alive.iter().filter(|a| **a).count()
    );
}

/// `/latency`: the world's hops since the last view frame.
pub fn latency(buf: &mut String, tick: u64, h: &Hops) {
    buf.clear();
    let mean = h.command_sum_ns as f64 / h.commands.max(1) as f64;
    let _ = write!(
        buf,
        r#"{{"tick":{tick},"commands":{},"command_max_us":{:.1},"command_mean_us":{:.1},"tick_max_us":{:.1}}}"#,
        h.commands,
        h.command_max_ns as f64 / 1e3,
        mean / 1e3,
        h.tick_max_ns as f64 / 1e3
    );
}

/// `/laser`: the first `beam_count` ranges over the field of view `fov_rad`.
pub fn scan(buf: &mut String, t_ns: u64, scan: &ScanMsg, fov_rad: f64) {
    let half = fov_rad / 2.0;
    let n = (scan.beam_count as usize).min(scan.ranges.len());
    buf.clear();
    buf.push('{');
    stamp(buf, t_ns);
    let _ = write!(buf, r#","frame_id":"{}","pose":"#, schema::FRAME);
    pose(buf, scan.pose[0], scan.pose[1], scan.pose[2]);
    let _ = write!(
        buf,
        r#","start_angle":{},"end_angle":{},"ranges":["#,
        -half, half
    );
    for (i, r) in scan.ranges[..n].iter().enumerate() {
        if i > 0 {
            buf.push(',');
        }
        num(buf, f64::from(*r), 3);
    }
    buf.push_str(r#"],"intensities":[]}"#);
}

/// The tick of an event.
#[must_use]
pub fn event_tick(e: &LoggedEvent) -> u64 {
    match e {
        LoggedEvent::Agent(f) => f.tick,
        LoggedEvent::Planner(p) => p.tick,
    }
}

/// `/events`: a `foxglove.Log` line (level warning for a loss, else info).
pub fn log_line(buf: &mut String, t_ns: u64, e: &LoggedEvent) {
    use crate::report::{FaultCause, FaultEvent, PlannerEvent};
    let text = match e {
        LoggedEvent::Agent(f) => format!(
            "agent {} {} at tick {} (t = {:.3} s); survivors {:?}, connected {}, lambda2 {:.4}",
            f.agent_id, f.cause, f.tick, f.at_s, f.survivors, f.connected, f.lambda2
        ),
        LoggedEvent::Planner(p) => format!(
            "planner {} at tick {} (t = {:.3} s)",
            p.cause, p.tick, p.at_s
        ),
    };
    let lost = matches!(
        e,
        LoggedEvent::Agent(FaultEvent {
            cause: FaultCause::Died | FaultCause::Frozen,
            ..
        }) | LoggedEvent::Planner(PlannerEvent {
            cause: FaultCause::Died | FaultCause::Frozen,
            ..
        })
    );
    buf.clear();
    buf.push('{');
    stamp(buf, t_ns);
    let _ = write!(
        buf,
        r#","level":{},"message":{},"name":"world","file":"","line":0}}"#,
        if lost { 3 } else { 2 },
        serde_json::Value::String(text)
    );
}

/// `/map`: the occupancy grid, cells 100 (blocked) or 0, base64.
pub fn map(buf: &mut String, grid: &OccupancyGrid) {
    let cells: Vec<u8> = grid
        .blocked_flags()
        .iter()
        .map(|&b| if b { 100 } else { 0 })
        .collect();
    let o = grid.origin_m();
    buf.clear();
    buf.push('{');
    stamp(buf, 0);
    let _ = write!(buf, r#","frame_id":"{}","pose":"#, schema::FRAME);
    pose(buf, o.x, o.y, 0.0);
    let res = grid.resolution_m();
    let _ = write!(
        buf,
        r#","column_count":{},"cell_size":{{"x":{res},"y":{res}}},"row_stride":{},"cell_stride":1,"fields":[{{"name":"occupied","offset":0,"type":1}}],"data":""#,
        grid.width(),
        grid.width()
    );
    base64(buf, &cells);
    buf.push_str("\"}");
}

/// `/run/summary`.
pub fn run_end(buf: &mut String, end: &RunEnd) {
    buf.clear();
    let _ = write!(
        buf,
        r#"{{"outcome":{},"ticks":{},"final_state_hash":"{}"}}"#,
        serde_json::Value::String(end.outcome.clone()),
        end.ticks,
        end.final_state_hash
    );
}

fn comma(buf: &mut String, first: &mut bool) {
    if !*first {
        buf.push(',');
    }
    *first = false;
}

/// `"timestamp":{"sec":..,"nsec":..}`
fn stamp(buf: &mut String, t_ns: u64) {
    let _ = write!(
        buf,
        r#""timestamp":{{"sec":{},"nsec":{}}}"#,
        t_ns / 1_000_000_000,
        t_ns % 1_000_000_000
    );
}

/// A `foxglove.Pose` in the plane: position (x, y, 0), rotation `yaw` about +z.
fn pose(buf: &mut String, x: f64, y: f64, yaw: f64) {
    let (s, c) = (yaw / 2.0).sin_cos();
    buf.push_str(r#"{"position":{"x":"#);
    num(buf, x, 4);
    buf.push_str(r#","y":"#);
    num(buf, y, 4);
    buf.push_str(r#","z":0},"orientation":{"x":0,"y":0,"z":"#);
    num(buf, s, 5);
    buf.push_str(r#","w":"#);
    num(buf, c, 5);
    buf.push_str("}}");
}

fn sphere(buf: &mut String, x: f64, y: f64, d: f64, (r, g, b, a): (f64, f64, f64, f64)) {
    buf.push_str(r#"{"pose":"#);
    pose(buf, x, y, 0.0);
    let _ = write!(
        buf,
        r#","size":{{"x":{d},"y":{d},"z":{d}}},"color":{{"r":{r},"g":{g},"b":{b},"a":{a}}}}}"#
    );
}

/// A number with `decimals` (at most 9) decimals, `null` if not finite (JSON has no NaN).
///
/// Written as the integer `round(v · 10^decimals)` with the point put in: the view frames'
/// coordinates are most of what a recording formats, and `{v:.4}` (exact decimal expansion,
/// often its slow bignum fallback) took a seventh of `sim --record`'s time. Halfway cases
/// may round the other way than `{v:.4}` would; the state hashes and the exact states
/// (`num_exact`) are not formatted here.
fn num(buf: &mut String, v: f64, decimals: usize) {
    const SCALE: [u64; 10] = [
        1,
        10,
        100,
        1_000,
        10_000,
        100_000,
        1_000_000,
        10_000_000,
        100_000_000,
        1_000_000_000,
    ];
    if !v.is_finite() {
        buf.push_str("null");
        return;
    }
    let Some(&scale) = SCALE.get(decimals) else {
        let _ = write!(buf, "{v:.decimals$}");
        return;
    };
    let x = (v.abs() * scale as f64).round();
    if x >= 9.0e15 {
        let _ = write!(buf, "{v:.decimals$}");
        return;
    }
    let n = x as u64;
    if v < 0.0 && n != 0 {
        buf.push('-');
    }
    let _ = write!(buf, "{}", n / scale);
    if decimals > 0 {
        let _ = write!(buf, ".{:0decimals$}", n % scale);
    }
}

/// A number that reads back bit for bit, `null` if not finite.
fn num_exact(buf: &mut String, v: f64) {
    if v.is_finite() {
        let _ = write!(buf, "{v:?}");
    } else {
        buf.push_str("null");
    }
}

/// Standard base64 with padding (RFC 4648 §4), appended to `buf`.
fn base64(buf: &mut String, bytes: &[u8]) {
    const ABC: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            chunk.get(1).copied().unwrap_or(0),
            chunk.get(2).copied().unwrap_or(0),
        ];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for i in 0..4 {
            if i <= chunk.len() {
                buf.push(ABC[((n >> (18 - 6 * i)) & 63) as usize] as char);
            } else {
                buf.push('=');
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn num_writes_what_fixed_precision_formatting_does() {
        let mut rng = 0x2545_f491_4f6c_dd1d_u64;
        let mut next = || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            rng
        };
        let mut cases = vec![
            0.0, -0.0, 1.0, -1.0, 0.5, 12.345_678, -0.000_01, 1e-7, 99.999_99,
        ];
        for _ in 0..20_000 {
            let m = (next() >> 11) as f64 / (1u64 << 53) as f64;
            let e = (next() % 16) as i32 - 8;
            let sign = if next() % 2 == 0 { 1.0 } else { -1.0 };
            cases.push(sign * m * 10f64.powi(e));
        }
        for v in cases {
            for d in [0, 1, 3, 4, 5, 9] {
                let mut got = String::new();
                num(&mut got, v, d);
                let want = format!("{v:.d$}");
                if got == want || want == format!("-{got}") {
                    continue; // the same, or `{:.d}`'s negative zero ("-0.000")
                }
                // Else one unit of the last decimal apart at most: a halfway case, or
                // v · 10^d rounded in binary.
                let digits = |t: &str| t.replace('.', "").parse::<i128>().unwrap();
                assert!(
                    (digits(&got) - digits(&want)).abs() <= 1,
                    "{v} {d}: {got} vs {want}"
                );
                assert_eq!(
                    got.find('.').map(|i| got.len() - i),
                    want.find('.').map(|i| want.len() - i)
                );
            }
        }
        let mut s = String::new();
        num(&mut s, f64::NAN, 4);
        assert_eq!(s, "null");
    }

    #[test]
    fn the_hash_message_is_what_format_writes() {
        for (tick, h) in [
            (0, 0),
            (9, 0xf),
            (10, 0x0123_4567_89ab_cdef),
            (20_000, 0x47f2_21eb_55b5_a668),
            (u64::MAX, u64::MAX),
        ] {
            let mut got = String::new();
            hash(&mut got, tick, h);
            assert_eq!(got, format!(r#"{{"tick":{tick},"hash":"{h:016x}"}}"#));
        }
    }

    #[test]
    fn base64_matches_rfc_4648_vectors() {
        for (raw, want) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            let mut s = String::new();
            base64(&mut s, raw.as_bytes());
            assert_eq!(s, want, "{raw:?}");
        }
    }
}
