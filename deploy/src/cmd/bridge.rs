//! `vtolflock bridge`: the role `run --host` spawns beside the world or the agents of its host.

use crate::cmd::roles::{RoleArgs, RtArgs};
use anyhow::Result;
use std::time::Duration;
use vtolflock_common::transport::{Ipc, IpcFutex, TransportKind};

#[derive(Debug, clap::Args)]
pub struct BridgeArgs {
    #[command(flatten)]
    pub role: RoleArgs,
    #[command(flatten)]
    pub rt: RtArgs,
    /// This host's name in the scenario's [[hosts]].
    #[arg(long)]
    pub host: String,
    /// The run's Zenoh scope (keys `vtf/<scope>/...`), chosen by the launcher.
    #[arg(long)]
    pub scope: String,
    /// How long to wait for every far bridge at start-up, s.
    #[arg(long, default_value_t = 30)]
    pub connect_timeout_s: u64,
}

/// Exit 0 when the world ended, 1 on an error (a far host unreachable, the world's host lost).
pub fn execute(args: BridgeArgs) -> Result<u8> {
    args.rt.apply("bridge");
    let run = args.role.run()?;
    let opts = vtolflock_bridge::process::BridgeOptions {
        host: args.host,
        scope: args.scope,
        bootstrap_timeout: Duration::from_secs(30),
        connect_timeout: Duration::from_secs(args.connect_timeout_s),
    };
    let report = match args.role.transport {
        TransportKind::Ipc => vtolflock_bridge::process::run::<Ipc>(&run, &opts)?,
        TransportKind::IpcFutex => vtolflock_bridge::process::run::<IpcFutex>(&run, &opts)?,
    };
    tracing::debug!(
        batches_out = report.batches_out,
        batches_in = report.batches_in,
        "bridge done"
    );
    Ok(0)
}
