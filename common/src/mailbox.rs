//! Where the tick's hot samples travel (`[transport] samples`): an iceoryx2 port, or a ring
//! of the run's [`SampleTable`]. The process loops read an [`Inbox`] and write an
//! [`Outbox`], and never ask which.

use crate::messages::{CommandMsg, NeighbourMsg, SenseMsg};
use crate::services::{ServiceError, port_err};
use crate::table::{Ring, RingReader, TableRecord};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use serde::{Deserialize, Serialize};
use std::fmt::Debug;

pub use crate::table::SampleTable;

/// Where the sense records, neighbour terms and commands go; everything else (start-up,
/// membership, faults, the planner, status, snapshots, wake-ups) is iceoryx2's either way.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SamplePath {
    /// The table on one host, ports with `[[hosts]]` (fixed when the scenario is checked,
    /// [`Self::resolved`]): bit-identical either way, and the table measured 1.3–2.5× the
    /// ticks/s of the ports at N = 5 to 256 (docs/benchmarks.md).
    #[default]
    Auto,
    /// An iceoryx2 publish-subscribe service per agent and kind.
    Ports,
    /// Rings in one shared-memory file of the run ([`crate::table`]); one host only.
    Table,
}

impl SamplePath {
    pub const ALL: [Self; 3] = [Self::Auto, Self::Ports, Self::Table];

    /// The name in scenarios, on the command line and in JSON.
    #[must_use]
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            Self::Ports => "ports",
            Self::Table => "table",
        }
    }

    /// [`Self::Auto`] fixed for a run on one host or across hosts; the others as they are.
    #[must_use]
    pub fn resolved(self, across_hosts: bool) -> Self {
        match self {
            Self::Auto if across_hosts => Self::Ports,
            Self::Auto => Self::Table,
            other => other,
        }
    }

    /// Whether the processes use the sample table (an unresolved `auto` on one host does).
    #[must_use]
    pub fn uses_table(self) -> bool {
        self.resolved(false) == Self::Table
    }
}

/// A name that is not a [`SamplePath`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown sample path {value:?}: expected \"auto\", \"ports\" or \"table\"")]
pub struct UnknownSamplePath {
    pub value: String,
}

impl std::str::FromStr for SamplePath {
    type Err = UnknownSamplePath;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|p| p.as_str() == s)
            .ok_or_else(|| UnknownSamplePath {
                value: s.to_string(),
            })
    }
}

impl std::fmt::Display for SamplePath {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Where one process reads one channel from.
pub enum Inbox<'t, S: iceoryx2::service::Service, T: Debug + ZeroCopySend + TableRecord> {
    Port {
        port: Subscriber<S, T, ()>,
        service: &'static str,
    },
    Ring {
        ring: Ring<'t, T>,
        reader: RingReader,
    },
}

impl<'t, S: iceoryx2::service::Service, T: Debug + ZeroCopySend + TableRecord> Inbox<'t, S, T> {
    /// A reader of `ring` from its head on (what is written after this call).
    #[must_use]
    pub fn ring(ring: Ring<'t, T>) -> Self {
        let reader = ring.reader();
        Self::Ring { ring, reader }
    }

    /// The next record, if one is there.
    ///
    /// # Errors
    /// [`ServiceError::Port`] when the subscriber fails.
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn receive(&mut self) -> Result<Option<T>, ServiceError> {
        match self {
            Self::Port { port, service } => Ok(port
                .receive()
                .map_err(|e| port_err(service)(&e))?
                .map(|s| *s.payload())),
            Self::Ring { ring, reader } => Ok(reader.take(ring)),
        }
    }

    /// Records this reader lost: on the table, those a writer lapped it by or left torn
    /// ([`RingReader::lost`]); on a port, 0, since iceoryx2's safe overflow drops a sample
    /// without telling the subscriber.
    #[must_use]
    pub fn lost(&self) -> u64 {
        match self {
            Self::Port { .. } => 0,
            Self::Ring { reader, .. } => reader.lost(),
        }
    }
}

/// Where one process writes one channel to.
pub enum Outbox<'t, S: iceoryx2::service::Service, T: Debug + ZeroCopySend + TableRecord> {
    Port {
        port: Publisher<S, T, ()>,
        service: &'static str,
    },
    Ring(Ring<'t, T>),
}

impl<S: iceoryx2::service::Service, T: Debug + ZeroCopySend + TableRecord> Outbox<'_, S, T> {
    /// Sends `record`.
    ///
    /// # Errors
    /// [`ServiceError::Port`] when the loan or the send fails (a ring write cannot).
    #[unsafe(link_section = ".text.hot.vtolflock")]
    pub fn send(&self, record: T) -> Result<(), ServiceError> {
        match self {
            Self::Port { port, service } => {
                port.loan_uninit()
                    .map_err(|e| port_err(service)(&e))?
                    .write_payload(record)
                    .send()
                    .map_err(|e| port_err(service)(&e))?;
                Ok(())
            }
            Self::Ring(ring) => {
                ring.push(&record);
                Ok(())
            }
        }
    }
}

/// Opens a process's tick channels where the run sends them: rings of `table`, or the
/// iceoryx2 services of `node` (named and sized in [`crate::services`]). Agents by scenario
/// index (the table's rows) and id (the services' names).
pub struct Channels<'t, 'n, S: crate::transport::TransportService> {
    pub node: &'n iceoryx2::node::Node<S>,
    pub sizing: crate::services::Sizing,
    pub table: Option<&'t SampleTable>,
}

impl<'t, S: crate::transport::TransportService> Channels<'t, '_, S> {
    fn inbox<T: Debug + ZeroCopySend + TableRecord>(
        &self,
        ring: impl FnOnce(&'t SampleTable) -> Ring<'t, T>,
        service: &'static str,
        open: impl FnOnce() -> Result<crate::services::PubSub<S, T>, ServiceError>,
    ) -> Result<Inbox<'t, S, T>, ServiceError> {
        use crate::services::PubSubPorts;
        Ok(match self.table {
            Some(t) => Inbox::ring(ring(t)),
            None => Inbox::Port {
                port: open()?.subscriber()?,
                service,
            },
        })
    }

    fn outbox<T: Debug + ZeroCopySend + TableRecord>(
        &self,
        ring: impl FnOnce(&'t SampleTable) -> Ring<'t, T>,
        service: &'static str,
        open: impl FnOnce() -> Result<crate::services::PubSub<S, T>, ServiceError>,
    ) -> Result<Outbox<'t, S, T>, ServiceError> {
        use crate::services::PubSubPorts;
        Ok(match self.table {
            Some(t) => Outbox::Ring(ring(t)),
            None => Outbox::Port {
                port: open()?.publisher()?,
                service,
            },
        })
    }

    /// Agent `index` (id `id`) reads its sense records.
    ///
    /// # Errors
    /// [`ServiceError`] opening the service or its port.
    pub fn sense_in(&self, index: usize, id: u32) -> Result<Inbox<'t, S, SenseMsg>, ServiceError> {
        let open = || crate::services::sense(self.node, self.sizing, id);
        self.inbox(|t| t.sense(index), "sense", open)
    }

    /// The world writes agent `index`'s (id `id`'s) sense records.
    ///
    /// # Errors
    /// As [`Self::sense_in`].
    pub fn sense_out(
        &self,
        index: usize,
        id: u32,
    ) -> Result<Outbox<'t, S, SenseMsg>, ServiceError> {
        let open = || crate::services::sense(self.node, self.sizing, id);
        self.outbox(|t| t.sense(index), "sense", open)
    }

    /// A neighbour reads agent `index`'s (id `id`'s) terms.
    ///
    /// # Errors
    /// As [`Self::sense_in`].
    pub fn neighbour_in(
        &self,
        index: usize,
        id: u32,
    ) -> Result<Inbox<'t, S, NeighbourMsg>, ServiceError> {
        let open = || crate::services::neighbour(self.node, self.sizing, id);
        self.inbox(|t| t.neighbour(index), "neighbour", open)
    }

    /// Agent `index` (id `id`) writes its terms.
    ///
    /// # Errors
    /// As [`Self::sense_in`].
    pub fn neighbour_out(
        &self,
        index: usize,
        id: u32,
    ) -> Result<Outbox<'t, S, NeighbourMsg>, ServiceError> {
        let open = || crate::services::neighbour(self.node, self.sizing, id);
        self.outbox(|t| t.neighbour(index), "neighbour", open)
    }

    /// The world reads agent `index`'s (id `id`'s) commands.
    ///
    /// # Errors
    /// As [`Self::sense_in`].
    pub fn command_in(
        &self,
        index: usize,
        id: u32,
    ) -> Result<Inbox<'t, S, CommandMsg>, ServiceError> {
        let open = || crate::services::command(self.node, self.sizing, id);
        self.inbox(|t| t.command(index), "command", open)
    }

    /// Agent `index` (id `id`) writes its commands.
    ///
    /// # Errors
    /// As [`Self::sense_in`].
    pub fn command_out(
        &self,
        index: usize,
        id: u32,
    ) -> Result<Outbox<'t, S, CommandMsg>, ServiceError> {
        let open = || crate::services::command(self.node, self.sizing, id);
        self.outbox(|t| t.command(index), "command", open)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::CommandMsg;
    use crate::run::ScratchRun;
    use crate::services::{self, Sizing};
    use crate::transport::IpcFutex;

    fn command(tick: u64) -> CommandMsg {
        CommandMsg {
            tick,
            send_ns: 0,
            agent_id: 1,
            status: 0,
            pid: 9,
            _reserved: 0,
            thrust: 9.81,
            moment: 0.0,
        }
    }

    /// Both paths, opened through [`Channels`], carry the same records in the same order,
    /// and neither shows a record written before its reader was made; the ports path makes
    /// no table file.
    #[test]
    fn ports_and_table_deliver_alike() {
        let run = &ScratchRun::new();
        let node = services::node::<IpcFutex>(run, crate::role::Role::World).expect("node");
        let sizing = Sizing {
            agents: 2,
            max_degree: 1,
        };
        let ports = Channels {
            node: &node,
            sizing,
            table: None,
        };
        let early = ports.command_out(1, 7).expect("publisher");
        early.send(command(99)).expect("before the subscriber");
        let mut port_pair = (early, ports.command_in(1, 7).expect("subscriber"));
        assert!(
            run.leftovers().iter().all(|f| !f.ends_with("samples")),
            "no table on ports"
        );
        let table = SampleTable::open(run, 2).expect("table");
        let rings = Channels {
            node: &node,
            sizing,
            table: Some(&table),
        };
        let early = rings.command_out(1, 7).expect("ring writer");
        early.send(command(99)).expect("before the reader");
        let mut ring_pair = (early, rings.command_in(1, 7).expect("ring reader"));
        for (out, inbox) in [
            (&port_pair.0, &mut port_pair.1),
            (&ring_pair.0, &mut ring_pair.1),
        ] {
            for k in 0..3 {
                out.send(command(k)).expect("send");
            }
            let got: Vec<u64> = std::iter::from_fn(|| inbox.receive().expect("receive"))
                .map(|c| c.tick)
                .collect();
            assert_eq!(got, [0, 1, 2]);
        }
        drop((port_pair, ring_pair));
        drop((node, table));
    }

    #[test]
    fn paths_have_one_name_each_way() {
        for p in SamplePath::ALL {
            assert_eq!(p.to_string(), p.as_str());
            assert_eq!(p.as_str().parse::<SamplePath>(), Ok(p));
        }
        let err = "tables".parse::<SamplePath>().expect_err("unknown");
        assert!(err.to_string().contains("\"tables\""), "{err}");
        assert_eq!(SamplePath::default(), SamplePath::Auto);
        assert_eq!(SamplePath::Auto.resolved(false), SamplePath::Table);
        assert_eq!(SamplePath::Auto.resolved(true), SamplePath::Ports);
        assert_eq!(
            SamplePath::Table.resolved(true),
            SamplePath::Table,
            "checked elsewhere"
        );
        assert!(SamplePath::Auto.uses_table() && !SamplePath::Ports.uses_table());
    }
}
