//! `vtolflock replay FILE.mcap`: what a recording holds (`info`), whether the scenario it
//! embeds still flies to the same states (`--verify`), and the paper's figures drawn from it
//! (`--plots DIR`).

use crate::{Format, plot, sim};
use anyhow::{Context, Result, bail};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use vtolflock_world::event_log::LoggedEvent;
use vtolflock_world::record::read::Recording;
use vtolflock_world::record::{Recorder, schema};
use vtolflock_world::report::{FaultEvent, Series};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recording (`run --record` or `sim --record`).
    pub file: PathBuf,
    /// `info`: the channels, message counts, duration and scenario (the default).
    #[arg(value_parser = ["info"])]
    pub action: Option<String>,
    /// Re-run the embedded scenario in-process and compare every recorded state hash; names
    /// the first tick that differs and exits 1 on a mismatch.
    #[arg(long)]
    pub verify: bool,
    /// Draw the paper's Figs 3-7 from the recording into this directory.
    #[arg(long, value_name = "DIR")]
    pub plots: Option<PathBuf>,
}

pub fn execute(args: Args, format: Format) -> Result<u8> {
    let rec = Recording::read(&args.file)?;
    if let Some(cut) = &rec.cut {
        tracing::warn!(
            "{}: cut short ({cut}); read {} messages up to there",
            args.file.display(),
            rec.messages.len()
        );
    }
    let mut code = 0;
    let mut doc = serde_json::Map::new();
    let wants_info = args.action.is_some() || (!args.verify && args.plots.is_none());
    if wants_info {
        let info = info(&rec)?;
        if format == Format::Text {
            print!("{}", info_text(&info));
        }
        doc.insert("info".into(), info);
    }
    if args.verify {
        let v = verify(&rec)?;
        if format == Format::Text {
            print!("{}", verify_text(&v));
        }
        if v.mismatch.is_some() || v.hashes == 0 {
            code = 1;
        }
        doc.insert("verify".into(), serde_json::to_value(&v)?);
    }
    if let Some(dir) = &args.plots {
        let files = plots(&rec, dir)?;
        if format == Format::Text {
            for f in &files {
                println!("{}", f.display());
            }
        }
        doc.insert(
            "plots".into(),
            files.iter().map(|f| f.display().to_string()).collect(),
        );
    }
    if format == Format::Json {
        println!("{}", serde_json::to_string_pretty(&doc)?);
    }
    if let Some(v) = doc.get("verify")
        && let Some(m) = v.get("mismatch").filter(|m| !m.is_null())
    {
        eprintln!(
            "error: {}: the recording and the re-run differ first at tick {} (t = {} s)",
            args.file.display(),
            m["tick"],
            m["at_s"]
        );
    }
    Ok(code)
}

/// `info` as a JSON document.
fn info(rec: &Recording) -> Result<serde_json::Value> {
    let m = &rec.metadata;
    let get = |k: &str| m.get(k).cloned();
    let rate: f64 = get("rate_hz")
        .and_then(|r| r.parse().ok())
        .unwrap_or(f64::NAN);
    let hashes = rec.hashes()?;
    let span = rec.time_span_ns();
    let end = rec.json_on(schema::SUMMARY.topic)?.into_iter().last();
    Ok(serde_json::json!({
        "file": rec.path.display().to_string(),
        "bytes": rec.bytes,
        "complete": rec.finished && rec.cut.is_none(),
        "cut": rec.cut,
        "scenario": get("scenario"),
        "seed": get("seed").and_then(|s| s.parse::<u64>().ok()),
        "agents": get("agents").and_then(|s| s.parse::<u64>().ok()),
        "rate_hz": rate,
        "runner": get("runner"),
        "version": get("version"),
        "record_rate": get("record_rate"),
        "part": get("part").and_then(|s| s.parse::<u64>().ok()),
        "first_tick": hashes.first().map(|h| h.0),
        "last_tick": hashes.last().map(|h| h.0),
        "duration_s": span.map(|(a, b)| (b - a) as f64 / 1e9),
        "messages": rec.messages.len(),
        "outcome": end.as_ref().map(|e| e["outcome"].clone()),
        "final_state_hash": end.as_ref().map(|e| e["final_state_hash"].clone()),
        "channels": rec.channels,
    }))
}

fn info_text(i: &serde_json::Value) -> String {
    use std::fmt::Write;
    let s = |v: &serde_json::Value| match v {
        serde_json::Value::String(s) => s.clone(),
        serde_json::Value::Null => "-".into(),
        other => other.to_string(),
    };
    let mut out = String::new();
    let state = if i["complete"] == true {
        "complete".to_string()
    } else {
        format!("cut short: {}", s(&i["cut"]))
    };
    let _ = writeln!(
        out,
        "file        {} ({:.1} kB, {state})",
        s(&i["file"]),
        i["bytes"].as_f64().unwrap_or(0.0) / 1e3
    );
    let _ = writeln!(
        out,
        "scenario    {} (seed {}, {} agents, {} Hz; runner {}, vtolflock {}; view channels at {})",
        s(&i["scenario"]),
        s(&i["seed"]),
        s(&i["agents"]),
        s(&i["rate_hz"]),
        s(&i["runner"]),
        s(&i["version"]),
        s(&i["record_rate"]),
    );
    let _ = writeln!(
        out,
        "duration    {:.3} s simulated, ticks {} to {}, {} messages",
        i["duration_s"].as_f64().unwrap_or(0.0),
        s(&i["first_tick"]),
        s(&i["last_tick"]),
        s(&i["messages"])
    );
    let _ = writeln!(
        out,
        "outcome     {}, final state hash {}",
        s(&i["outcome"]),
        s(&i["final_state_hash"])
    );
    let _ = writeln!(
        out,
        "channels    {:<20} {:<24} {:>9}",
        "topic", "schema", "messages"
    );
    if let Some(chs) = i["channels"].as_array() {
        for c in chs {
            let _ = writeln!(
                out,
                "            {:<20} {:<24} {:>9}",
                s(&c["topic"]),
                s(&c["schema"]),
                s(&c["messages"])
            );
        }
    }
    out
}

#[derive(Debug, serde::Serialize)]
pub struct Verified {
    pub file: String,
    pub scenario: String,
    /// Recorded hashes compared.
    pub hashes: usize,
    pub first_tick: Option<u64>,
    pub last_tick: Option<u64>,
    pub mismatch: Option<Mismatch>,
}

#[derive(Debug, serde::Serialize)]
pub struct Mismatch {
    pub tick: u64,
    pub at_s: f64,
    pub recorded: String,
    /// Null where the re-run never reached the tick.
    pub simulated: Option<String>,
}

/// Re-runs the embedded scenario with a hash-only recorder and compares every recorded hash.
fn verify(rec: &Recording) -> Result<Verified> {
    let s = rec.scenario()?;
    if s.mode != vtolflock_common::scenario::Mode::Lockstep {
        bail!(
            "{}: a real-time run is not reproducible, so there is nothing to verify",
            rec.path.display()
        );
    }
    let recorded = rec.hashes()?;
    if recorded.is_empty() {
        tracing::warn!("{}: no state hashes recorded", rec.path.display());
    }
    // A recording cut short (a killed run) is verified as far as it goes: the re-run stops
    // at its last tick (the duration does not enter the dynamics; faults later never happen).
    let mut s = s;
    if let Some(&(last, _)) = recorded.last()
        && last < s.ticks()
    {
        s.duration_s = last.max(1) as f64 / s.rate_hz;
    }
    let mut hashes = Recorder::hashes_only(&s);
    sim::simulate_recorded(&s, Some(&mut hashes), |_| {})
        .with_context(|| format!("re-running the scenario of {}", rec.path.display()))?;
    let simulated: BTreeMap<u64, u64> = hashes.hashes().iter().copied().collect();
    let mismatch = recorded
        .iter()
        .find_map(|&(tick, h)| match simulated.get(&tick) {
            Some(&x) if x == h => None,
            other => Some(Mismatch {
                tick,
                at_s: vtolflock_common::math::tick_time(tick, s.rate_hz),
                recorded: format!("{h:016x}"),
                simulated: other.map(|x| format!("{x:016x}")),
            }),
        });
    Ok(Verified {
        file: rec.path.display().to_string(),
        scenario: s.name.clone(),
        hashes: recorded.len(),
        first_tick: recorded.first().map(|h| h.0),
        last_tick: recorded.last().map(|h| h.0),
        mismatch,
    })
}

fn verify_text(v: &Verified) -> String {
    match &v.mismatch {
        None if v.hashes > 0 => format!(
            "verified    {} state hashes of {} (ticks {} to {}): the re-run is bit-identical\n",
            v.hashes,
            v.scenario,
            v.first_tick.unwrap_or(0),
            v.last_tick.unwrap_or(0)
        ),
        None => "verified    nothing: the recording holds no state hash\n".to_string(),
        Some(m) => format!(
            "MISMATCH    first at tick {} (t = {:.3} s): recorded {}, re-run {}\n",
            m.tick,
            m.at_s,
            m.recorded,
            m.simulated.as_deref().unwrap_or("(never reached)")
        ),
    }
}

/// The paper's figures from the recorded states and fault events.
fn plots(rec: &Recording, dir: &Path) -> Result<Vec<PathBuf>> {
    let s = rec.scenario()?;
    let states = rec.json_on(schema::STATES.topic)?;
    let ids: Vec<u32> = s.agents.iter().map(|a| a.id).collect();
    let mut series = Series::new(ids.clone(), states.len());
    let bad = |i: usize, what: &str| {
        anyhow::anyhow!(
            "{}: {} message {i}: {what}",
            rec.path.display(),
            schema::STATES.topic
        )
    };
    for (i, m) in states.iter().enumerate() {
        let t = m["t"].as_f64().ok_or_else(|| bad(i, "no `t`"))?;
        let rows = m["states"]
            .as_array()
            .ok_or_else(|| bad(i, "no `states`"))?;
        if rows.len() != ids.len() {
            return Err(bad(i, "a state per agent expected"));
        }
        let mut agents = Vec::with_capacity(rows.len());
        for r in rows {
            let v = |k: usize| {
                r.get(k)
                    .and_then(serde_json::Value::as_f64)
                    .unwrap_or(f64::NAN)
            };
            agents.push([v(0), v(1), v(3), v(4), v(2)]);
        }
        let reference = m["reference"]
            .as_array()
            .and_then(|r| Some([r.first()?.as_f64()?, r.get(1)?.as_f64()?]));
        series.times.push(t);
        series.agents.push(agents);
        series.reference.push(reference);
        series
            .formation_error
            .push(m["formation_error"].as_f64().unwrap_or(f64::NAN));
    }
    let faults: Vec<FaultEvent> = rec
        .on(schema::FAULTS.topic)
        .filter_map(|m| match serde_json::from_slice::<LoggedEvent>(&m.data) {
            Ok(LoggedEvent::Agent(f)) => Some(f),
            _ => None,
        })
        .collect();
    plot::flock_figures(&s, &series, &faults, dir)
}
