//! `vtolflock chaos`: seeded random fault trials, each a real `vtolflock run` in its own
//! process, watched for hangs and for anything it leaves behind.

use crate::Format;
use anyhow::{Context, Result, bail};
use rand::{Rng, SeedableRng};
use serde::Serialize;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use vtolflock_common::run::runs_launched_by;
use vtolflock_common::scenario::{Fault, FaultKind, FaultTarget, Scenario};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario file (TOML) the faults are added to; without one, the embedded paper scenario.
    pub scenario: Option<PathBuf>,
    /// Number of trials.
    #[arg(long, default_value_t = 10)]
    pub trials: u32,
    /// Seed of the trials' faults: the same seed gives the same faults.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// A trial still running after this much wall time is killed and counted as a hang, s.
    #[arg(long, default_value_t = 60.0)]
    pub timeout_s: f64,
    /// The trials' liveness deadline (a frozen agent is removed after it), ms.
    #[arg(long, default_value_t = 500)]
    pub liveness_ms: u64,
    /// Formation error below which a connected flock of survivors counts as converged, m.
    #[arg(long, default_value_t = 1e-3)]
    pub converged_m: f64,
    /// Write every trial and the totals as JSON to this file.
    #[arg(long, value_name = "PATH")]
    pub json: Option<PathBuf>,
}

/// One trial's result: what happened, from the trial's own summary.
#[derive(Debug, Serialize)]
struct Trial {
    trial: u32,
    /// The faults carried out (a fault planned after the world's death never happens).
    faults: Vec<String>,
    /// The faults the trial planned.
    planned: Vec<String>,
    /// `completed`, `world-killed` (expected: the trial killed the world), `diverged`,
    /// `failed` (the run ended with an unexpected error) or `hang`. Diverged and failed
    /// trials count as failures.
    outcome: String,
    exit_code: Option<i32>,
    /// Detection latencies of the agents that died (SIGKILL), ms.
    died_ms: Vec<f64>,
    /// Detection latencies of the agents that froze (SIGSTOP; includes the liveness
    /// deadline), ms.
    frozen_ms: Vec<f64>,
    /// The flock at the end (ids); for a world-killed trial, when the world died.
    survivors: Vec<u32>,
    connected: bool,
    formation_error_final: Option<f64>,
    /// Survivors connected, run completed and formation error below `--converged-m`.
    converged: Option<bool>,
    hang: bool,
    /// Files of the trial's run left in /dev/shm or the run directory once it had ended
    /// (after a hang, what its killed launcher left; removed by chaos).
    leftover_files: usize,
    /// Processes the trial started (world, agents, planner, replacements) still alive once
    /// it had ended (killed by chaos, by pid).
    leftover_processes: Vec<u32>,
    wall_s: f64,
    error: Option<String>,
}

#[derive(Debug, Serialize)]
struct Totals {
    trials: u32,
    seed: u64,
    hangs: usize,
    /// Trials that ended by themselves and left files behind.
    leaks: usize,
    /// Trials that left a process running.
    process_leaks: usize,
    /// Trials that diverged or ended with an unexpected error.
    failed: usize,
    /// Over agents lost by dying (SIGKILL): p50, p99, max, ms.
    died_detection_ms: Option<[f64; 3]>,
    /// Over agents lost by freezing (SIGSTOP; includes the liveness deadline): p50, p99, max.
    frozen_detection_ms: Option<[f64; 3]>,
    /// Trials whose survivors were connected at the end (and the world was not killed).
    connected_trials: usize,
    /// Of those, how many converged.
    converged_trials: usize,
}

#[derive(Debug, Serialize)]
struct Report {
    totals: Totals,
    trials: Vec<Trial>,
}

pub fn execute(a: Args, format: Format) -> Result<u8> {
    let base = match &a.scenario {
        Some(p) => Scenario::from_path(p)?,
        None => Scenario::paper()?,
    };
    if !(a.timeout_s.is_finite() && a.timeout_s > 0.0) {
        bail!(
            "--timeout-s must be a positive number of seconds, got {}",
            a.timeout_s
        );
    }
    let work = std::env::temp_dir().join(format!("vtolflock-chaos-{}", std::process::id()));
    std::fs::create_dir_all(&work).with_context(|| format!("creating {}", work.display()))?;
    let result = run_trials(&a, &base, &work, format);
    let _ = std::fs::remove_dir_all(&work);
    let report = result?;
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    match format {
        Format::Json => println!("{}", serde_json::to_string_pretty(&report)?),
        Format::Text => print_totals(&report.totals),
    }
    let t = &report.totals;
    Ok(u8::from(t.hangs + t.leaks + t.process_leaks + t.failed > 0))
}

fn run_trials(a: &Args, base: &Scenario, work: &Path, format: Format) -> Result<Report> {
    let mut trials = Vec::with_capacity(a.trials as usize);
    if format == Format::Text {
        println!(
            "| trial | faults carried out | outcome | detection ms | survivors | connected | formation error | hang | files left | processes left |"
        );
        println!("|---|---|---|---|---|---|---|---|---|---|");
    }
    let bar = crate::progress::Bar::new(
        u64::from(a.trials),
        "trials",
        crate::progress::enabled(format),
    );
    bar.start();
    for t in 0..a.trials {
        bar.set(u64::from(t));
        bar.message(&format!("trial {t}"));
        let mut s = base.clone();
        s.liveness_deadline_ms = a.liveness_ms;
        s.faults = random_faults(base, a.seed, t);
        let trial = run_one(t, &s, a, work)?;
        if format == Format::Text {
            crate::progress::println(&format!(
                "| {} | {} | {} | {} | {:?} | {} | {} | {} | {} | {} |",
                trial.trial,
                trial.faults.join(", "),
                trial.outcome,
                trial
                    .died_ms
                    .iter()
                    .chain(&trial.frozen_ms)
                    .map(|d| format!("{d:.0}"))
                    .collect::<Vec<_>>()
                    .join(" "),
                trial.survivors,
                trial.connected,
                trial
                    .formation_error_final
                    .map_or("-".into(), |e| format!("{e:.2e}")),
                trial.hang,
                trial.leftover_files,
                trial.leftover_processes.len()
            ));
        }
        trials.push(trial);
        bar.inc();
    }
    Ok(Report {
        totals: totals(a, &trials),
        trials,
    })
}

/// A trial's faults: one to three, on distinct agents, at seeded random times; some trials
/// also kill the world or (on a mission) the planner.
fn random_faults(s: &Scenario, seed: u64, trial: u32) -> Vec<Fault> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
        seed ^ u64::from(trial).wrapping_mul(0x9E37_79B9_7F4A_7C15),
    );
    let ticks = s.ticks().max(10);
    let at =
        |rng: &mut rand_chacha::ChaCha8Rng| rng.random_range(ticks / 20..ticks * 7 / 10).max(1);
    let fault = |tick, kind, target| Fault {
        tick,
        kind,
        target,
        duration_ticks: None,
        probability: 1.0,
        delay_ticks: 0,
        wall_ms: None,
    };
    let mut ids: Vec<u32> = s.agents.iter().map(|a| a.id).collect();
    let mut out = Vec::new();
    let count = rng.random_range(1..=3usize.min(ids.len()));
    for _ in 0..count {
        let id = ids.remove(rng.random_range(0..ids.len()));
        let tick = at(&mut rng);
        if rng.random_bool(0.6) {
            out.push(fault(tick, FaultKind::Kill, FaultTarget::Agent(id)));
        } else {
            out.push(fault(tick, FaultKind::Stop, FaultTarget::Agent(id)));
            if rng.random_bool(0.5) {
                let back = tick + rng.random_range(ticks / 40..ticks / 8).max(1);
                out.push(fault(back, FaultKind::Cont, FaultTarget::Agent(id)));
            }
        }
    }
    let roll: f64 = rng.random();
    if roll < 0.1 {
        out.push(fault(at(&mut rng), FaultKind::Kill, FaultTarget::World));
    } else if roll < 0.2 && s.mission.is_some() {
        out.push(fault(at(&mut rng), FaultKind::Kill, FaultTarget::Planner));
    }
    // A fault at the same tick as another on the same process is refused by the validator;
    // distinct targets make that impossible here.
    out.sort_by_key(|f| f.tick);
    out
}

fn describe(f: &Fault, rate_hz: f64) -> String {
    format!(
        "{} {} @{:.2}s",
        f.kind.as_str(),
        f.target,
        f.tick as f64 / rate_hz
    )
}

fn run_one(t: u32, s: &Scenario, a: &Args, work: &Path) -> Result<Trial> {
    let file = work.join(format!("trial-{t}.bin"));
    std::fs::write(&file, s.to_bytes()?).with_context(|| format!("writing {}", file.display()))?;
    let exe = std::env::current_exe().context("locating the vtolflock executable")?;
    let started = Instant::now();
    let mut cmd = Command::new(exe);
    cmd.args(["run", "--format", "json", "--resolved"])
        .arg(&file)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    // If chaos itself is killed, its trial's launcher gets a SIGTERM, which it handles like
    // Ctrl-C: it stops its children and removes its run's files.
    // SAFETY: prctl is async-signal-safe and touches only the child's own state.
    unsafe {
        use std::os::unix::process::CommandExt;
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            Ok(())
        });
    }
    let mut child = cmd.spawn().context("spawning a trial run")?;
    let pid = child.id();
    // Drained on threads so that a chatty trial cannot block on a full pipe.
    let mut out_pipe = child.stdout.take().context("trial stdout")?;
    let mut err_pipe = child.stderr.take().context("trial stderr")?;
    let out_reader = std::thread::spawn(move || {
        let mut v = String::new();
        let _ = out_pipe.read_to_string(&mut v);
        v
    });
    let err_reader = std::thread::spawn(move || {
        let mut v = String::new();
        let _ = err_pipe.read_to_string(&mut v);
        v
    });
    let timeout = Duration::from_secs_f64(a.timeout_s);
    let mut hang = false;
    // Every process the trial's launcher starts, seen while it runs (the summary adds those
    // it names, in case one lived too briefly to be seen).
    let mut started_pids: Vec<u32> = Vec::new();
    let mut polls = 0u32;
    let status = loop {
        // Every 100 ms: the children live for seconds, and a scan of /proc is not free.
        if polls.is_multiple_of(10) {
            for p in vtolflock_common::procfs::children_of(pid) {
                if !started_pids.contains(&p) {
                    started_pids.push(p);
                }
            }
        }
        polls += 1;
        if let Some(st) = child.try_wait()? {
            break Some(st);
        }
        if started.elapsed() > timeout {
            hang = true;
            // The trial's launcher: its children die with it (PDEATHSIG).
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let stdout = out_reader.join().unwrap_or_default();
    let stderr = err_reader.join().unwrap_or_default();
    let wall_s = started.elapsed().as_secs_f64();
    // Give PDEATHSIG'd grandchildren a moment before counting what is left.
    std::thread::sleep(Duration::from_millis(if hang { 200 } else { 20 }));
    let mut leftover_files = 0;
    for run in runs_launched_by(pid) {
        leftover_files += run.leftovers().len();
        let _ = run.remove_all();
    }
    let _ = std::fs::remove_file(&file);
    let planned: Vec<String> = s.faults.iter().map(|f| describe(f, s.rate_hz)).collect();
    let summary = serde_json::from_str::<serde_json::Value>(&stdout).ok();
    if let Some(sum) = &summary {
        for p in summary_pids(sum) {
            if !started_pids.contains(&p) {
                started_pids.push(p);
            }
        }
    }
    let leftover_processes = reap_leftovers(&started_pids);
    let mut trial = Trial {
        trial: t,
        faults: Vec::new(),
        planned,
        outcome: "hang".into(),
        exit_code: status.and_then(|st| st.code()),
        died_ms: Vec::new(),
        frozen_ms: Vec::new(),
        survivors: s.agents.iter().map(|a| a.id).collect(),
        connected: true,
        formation_error_final: None,
        converged: None,
        hang,
        leftover_files,
        leftover_processes,
        wall_s,
        error: None,
    };
    if hang {
        return Ok(trial);
    }
    let last_error = stderr
        .lines()
        .rev()
        .find(|l| l.starts_with("error:"))
        .map(str::to_string);
    let Some(summary) = summary else {
        trial.outcome = "failed".into();
        trial.error = last_error.or_else(|| Some("the run printed no summary".into()));
        return Ok(trial);
    };
    trial.faults = summary["injected_faults"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|f| {
            format!(
                "{} {} @{:.2}s",
                f["kind"].as_str().unwrap_or("?"),
                f["target"].as_str().unwrap_or("?"),
                f["at_s"].as_f64().unwrap_or(f64::NAN)
            )
        })
        .collect();
    let outcome = summary["outcome"].as_str().unwrap_or("failed");
    let failure = summary["failure"].as_str().unwrap_or_default();
    let world_killed = trial.faults.iter().any(|f| f.starts_with("kill world"));
    trial.outcome = if outcome == "failed"
        && world_killed
        && failure.contains("killed by the scripted fault")
    {
        "world-killed".into()
    } else {
        outcome.to_string()
    };
    if matches!(trial.outcome.as_str(), "failed" | "diverged") {
        trial.error = Some(
            summary["failure"]
                .as_str()
                .or(summary["divergence"].as_str())
                .map(str::to_string)
                .or(last_error)
                .unwrap_or_else(|| format!("outcome {outcome}")),
        );
    }
    // The flock after the last agent event the world logged (before its death, if it died).
    for f in summary["faults"].as_array().into_iter().flatten() {
        match f["cause"].as_str() {
            Some("died") => trial.died_ms.extend(f["detection_ms"].as_f64()),
            Some("frozen") => trial.frozen_ms.extend(f["detection_ms"].as_f64()),
            _ => {}
        }
        trial.survivors = f["survivors"]
            .as_array()
            .map(|v| {
                v.iter()
                    .filter_map(|x| x.as_u64())
                    .map(|x| x as u32)
                    .collect()
            })
            .unwrap_or_default();
        trial.connected = f["connected"].as_bool().unwrap_or(false);
    }
    trial.formation_error_final = summary["formation_error_final"].as_f64();
    if trial.connected && trial.outcome == "completed" {
        trial.converged = trial.formation_error_final.map(|e| e < a.converged_m);
    }
    Ok(trial)
}

/// Every pid a trial's summary names: world, agents, planner, replaced processes.
fn summary_pids(s: &serde_json::Value) -> Vec<u32> {
    let pid = |v: &serde_json::Value| v.as_u64().map(|p| p as u32);
    let mut out: Vec<u32> = s["agent_pids"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(pid)
        .collect();
    out.extend(pid(&s["world_pid"]));
    out.extend(pid(&s["planner_pid"]));
    for r in s["restarts"].as_array().into_iter().flatten() {
        out.extend(pid(&r["old_pid"]));
        out.extend(pid(&r["new_pid"]));
    }
    out
}

/// The pids of `pids` still running this executable (not zombies); each is killed, so that
/// one trial's leftover never becomes the next one's load.
fn reap_leftovers(pids: &[u32]) -> Vec<u32> {
    let exe = std::env::current_exe().ok();
    let alive: Vec<u32> = pids
        .iter()
        .copied()
        .filter(|&p| {
            let ours = std::fs::read_link(format!("/proc/{p}/exe")).ok() == exe;
            ours && !vtolflock_common::procfs::is_zombie(p)
        })
        .collect();
    for &p in &alive {
        // SAFETY: a pid this trial started and that still runs our executable.
        unsafe { libc::kill(p as i32, libc::SIGKILL) };
    }
    alive
}

fn percentiles(mut v: Vec<f64>) -> Option<[f64; 3]> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((q * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)];
    Some([at(0.5), at(0.99), v[v.len() - 1]])
}

fn totals(a: &Args, trials: &[Trial]) -> Totals {
    let died: Vec<f64> = trials.iter().flat_map(|t| t.died_ms.clone()).collect();
    let frozen: Vec<f64> = trials.iter().flat_map(|t| t.frozen_ms.clone()).collect();
    let connected: Vec<&Trial> = trials.iter().filter(|t| t.converged.is_some()).collect();
    Totals {
        trials: a.trials,
        seed: a.seed,
        hangs: trials.iter().filter(|t| t.hang).count(),
        leaks: trials
            .iter()
            .filter(|t| !t.hang && t.leftover_files > 0)
            .count(),
        process_leaks: trials
            .iter()
            .filter(|t| !t.leftover_processes.is_empty())
            .count(),
        failed: trials
            .iter()
            .filter(|t| matches!(t.outcome.as_str(), "failed" | "diverged"))
            .count(),
        died_detection_ms: percentiles(died),
        frozen_detection_ms: percentiles(frozen),
        connected_trials: connected.len(),
        converged_trials: connected
            .iter()
            .filter(|t| t.converged == Some(true))
            .count(),
    }
}

fn print_totals(t: &Totals) {
    let fmt = |p: Option<[f64; 3]>| {
        p.map_or("-".into(), |[a, b, c]| {
            format!("p50 {a:.1} ms, p99 {b:.1} ms, max {c:.1} ms")
        })
    };
    println!();
    println!(
        "{} trials (seed {}): {} hangs, {} leaks, {} left processes, {} failed",
        t.trials, t.seed, t.hangs, t.leaks, t.process_leaks, t.failed
    );
    println!("detection of dead agents:   {}", fmt(t.died_detection_ms));
    println!("detection of frozen agents: {}", fmt(t.frozen_detection_ms));
    println!(
        "survivors connected in {} trials, converged in {} of them",
        t.connected_trials, t.converged_trials
    );
}
