//! `vtolflock bench exchange`: what passing the neighbour terms costs a lockstep tick, on the
//! bare chain skeleton (the framework's wake-up pattern with none of its work; see
//! `bench_floor`), measured beside the same-CPU hand-off floor in one run.
//!
//! Three skeletons per N, taking turns: no terms (the bare pattern), iceoryx2 pub/sub (a
//! publisher per agent, a subscriber per ring neighbour, drained each turn, as the
//! framework's neighbour services), and an iceoryx2 blackboard (an entry per tick parity per
//! agent). Both exchanges check what the framework checks: at tick k each neighbour's terms
//! of tick k−1 must be there, or the run fails.

use super::bench::{fmt_opt, machine_line, median};
use super::bench_floor::{Exchange, Handoff, SkeletonShape, SkeletonWake};
use crate::Format;
use anyhow::{Context, Result};
use serde::Serialize;
use vtolflock_common::latency::HopStats;
use vtolflock_common::transport::TransportKind;

#[derive(Debug, clap::Args)]
pub struct ExchangeArgs {
    /// Flock sizes (`20 100` or `20,100`).
    #[arg(long, num_args = 1.., value_delimiter = ',', default_values_t = [20, 100])]
    pub agents: Vec<usize>,
    /// Ticks per run at the smallest N; larger N run proportionally fewer (at least 500).
    #[arg(long, default_value_t = 10_000)]
    pub ticks: u64,
    /// Runs per skeleton; every figure is the median.
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
    /// Round trips of the hand-off floor (two one-way samples each).
    #[arg(long, default_value_t = 20_000)]
    pub handoff_samples: u64,
    /// Round trips before the hand-off floor records.
    #[arg(long, default_value_t = 2_000)]
    pub handoff_warmup: u64,
}

#[derive(Debug, Serialize)]
struct ExchangeRow {
    agents: usize,
    exchange: Exchange,
    ticks: u64,
    /// Median over the repeats.
    loop_wall_s: f64,
    ticks_per_s: f64,
    /// ÷ the skeleton without terms of the same N.
    vs_no_terms: Option<f64>,
    /// Tick wall time ÷ N ÷ the same-CPU futex hand-off's p50.
    tick_cost_per_agent_handoffs: Option<f64>,
    world_cpu_us: Option<f64>,
    agent_cpu_us: Option<f64>,
}

#[derive(Debug, Serialize)]
struct ExchangeDoc {
    machine: super::bench_latency::Machine,
    load_1min: [f64; 2],
    repeat: usize,
    /// The futex hand-off between two processes on one CPU, one-way.
    handoff: Option<HopStats>,
    rows: Vec<ExchangeRow>,
}

/// Runs the command; exit status 1 if a measurement failed (the others are still reported).
///
/// # Errors
/// An interruption, or failing to read this process's CPUs.
pub fn execute(args: &ExchangeArgs, format: Format) -> Result<u8> {
    let load_start = super::bench::load_1min();
    let repeat = args.repeat.max(1);
    let mut failures = 0u8;
    let cpu = *vtolflock_common::rt::allowed_cpus()
        .context("reading this process's CPUs")?
        .first()
        .context("this process may run on no CPU")?;
    tracing::info!("hand-off floor: futex, same-cpu");
    let handoff = match super::bench_floor::handoff(
        Handoff::Futex,
        [cpu, cpu],
        args.handoff_warmup,
        args.handoff_samples,
    ) {
        Ok(h) => Some(h),
        Err(e) => {
            tracing::error!("futex hand-off: {e:#}");
            failures += 1;
            None
        }
    };
    let smallest = args.agents.iter().copied().min().unwrap_or(1).max(1);
    let mut rows = Vec::new();
    for &n in &args.agents {
        let ticks = (args.ticks * smallest as u64 / n.max(1) as u64).max(500);
        let warmup = (ticks / 10).min(100);
        let mut runs: Vec<Vec<super::bench_floor::SkeletonRun>> = vec![Vec::new(); 3];
        for r in 0..repeat {
            // Taking turns in which goes first, so that a drifting load favours none.
            let mut order: Vec<usize> = (0..Exchange::ALL.len()).collect();
            if r % 2 == 1 {
                order.reverse();
            }
            for i in order {
                let exchange = Exchange::ALL[i];
                tracing::info!(
                    "exchange skeleton N = {n}, {}: run {} of {repeat}",
                    exchange.as_str(),
                    r + 1
                );
                let shape = SkeletonShape {
                    kind: TransportKind::IpcFutex,
                    wake: SkeletonWake::Chain,
                    exchange,
                    spin: std::time::Duration::ZERO,
                    tail_spin: std::time::Duration::ZERO,
                };
                match super::bench_floor::skeleton(shape, n, ticks, warmup) {
                    Ok(run) => runs[i].push(run),
                    Err(e)
                        if e.downcast_ref::<super::bench_floor::Interrupted>()
                            .is_some() =>
                    {
                        return Err(e);
                    }
                    Err(e) => {
                        tracing::error!("exchange skeleton N = {n}, {}: {e:#}", exchange.as_str());
                        failures += 1;
                    }
                }
            }
        }
        let mut bare = None;
        for (exchange, runs) in Exchange::ALL.into_iter().zip(runs) {
            let Some(wall) = median(
                runs.iter()
                    .map(|r| r.wall.as_secs_f64().max(1e-9))
                    .collect(),
            ) else {
                continue;
            };
            let ticks_per_s = ticks as f64 / wall;
            if exchange == Exchange::None {
                bare = Some(ticks_per_s);
            }
            rows.push(ExchangeRow {
                agents: n,
                exchange,
                ticks,
                loop_wall_s: wall,
                ticks_per_s,
                vs_no_terms: bare.map(|b| ticks_per_s / b),
                tick_cost_per_agent_handoffs: handoff
                    .as_ref()
                    .map(|h| 1e6 / ticks_per_s / n.max(1) as f64 / h.p50_us.max(1e-9)),
                world_cpu_us: median(runs.iter().map(|r| r.world_cpu_us_per_tick).collect()),
                agent_cpu_us: median(
                    runs.iter()
                        .filter_map(|r| r.agent_cpu_us_per_tick)
                        .collect(),
                ),
            });
        }
    }
    let doc = ExchangeDoc {
        machine: super::bench_latency::machine(),
        load_1min: [load_start, super::bench::load_1min()],
        repeat,
        handoff,
        rows,
    };
    match format {
        Format::Json => println!("{}", serde_json::to_string_pretty(&doc)?),
        Format::Text => print!("{}", table(&doc)),
    }
    Ok(u8::from(failures > 0))
}

fn table(doc: &ExchangeDoc) -> String {
    use std::fmt::Write;
    let mut out = machine_line(&doc.machine, doc.load_1min, doc.repeat);
    out.push('\n');
    match &doc.handoff {
        Some(h) => {
            let _ = writeln!(
                out,
                "hand-off floor (futex ping-pong between two processes, one-way), same cpu: p50 {:.2} µs, p99 {:.2} µs ({} samples)",
                h.p50_us, h.p99_us, h.count
            );
        }
        None => {
            let _ = writeln!(out, "hand-off floor: failed (see the log)");
        }
    }
    let _ = writeln!(
        out,
        "\n| N | terms | ticks/s | ÷ no terms | per-agent tick cost (hand-offs) | CPU µs/tick world / agent |"
    );
    let _ = writeln!(out, "|---:|---|---:|---:|---:|---:|");
    for r in &doc.rows {
        let _ = writeln!(
            out,
            "| {} | {} | {:.0} | {} | {} | {} / {} |",
            r.agents,
            r.exchange.as_str(),
            r.ticks_per_s,
            fmt_opt(r.vs_no_terms, |v| format!("{v:.2}×")),
            fmt_opt(r.tick_cost_per_agent_handoffs, |v| format!("{v:.1}")),
            fmt_opt(r.world_cpu_us, |v| format!("{v:.1}")),
            fmt_opt(r.agent_cpu_us, |v| format!("{v:.1}")),
        );
    }
    out
}
