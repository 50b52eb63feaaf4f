//! Reading a recording back, whole or cut short.
//!
//! A file is read record by record from the start (chunks unpacked in place), so a file
//! whose writer was killed reads up to its last whole chunk: [`Recording::cut`] then says
//! where and why reading stopped. The summary section is not needed, only checked for.

use super::{METADATA, SCENARIO_ATTACHMENT, schema};
use mcap::records::Record;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use vtolflock_common::scenario::Scenario;

#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not an MCAP file (it does not start with the MCAP magic)")]
    NotMcap { path: PathBuf },
    #[error("{path}: no vtolflock metadata (record `{METADATA}`): not a vtolflock recording")]
    NotOurs { path: PathBuf },
    #[error("{path}: the embedded scenario cannot be read: {detail}")]
    Scenario { path: PathBuf, detail: String },
    #[error("{path}: message {index} on {topic}: {detail}")]
    Message {
        path: PathBuf,
        index: usize,
        topic: String,
        detail: String,
    },
}

/// One channel and how many of its messages were read.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ChannelInfo {
    pub topic: String,
    pub schema: String,
    pub messages: u64,
}

/// A message as read: its channel's topic index into [`Recording::channels`].
#[derive(Debug, Clone)]
pub struct Recorded {
    pub channel: usize,
    pub log_time_ns: u64,
    pub data: Vec<u8>,
}

/// Everything read from one file.
#[derive(Debug, Clone)]
pub struct Recording {
    pub path: PathBuf,
    pub metadata: BTreeMap<String, String>,
    pub channels: Vec<ChannelInfo>,
    pub messages: Vec<Recorded>,
    scenario_postcard: Option<Vec<u8>>,
    /// Whether the summary section was found (the writer finished).
    pub finished: bool,
    /// Where reading stopped before the end, and why (a killed writer).
    pub cut: Option<String>,
    pub bytes: u64,
}

impl Recording {
    /// Reads `path`.
    ///
    /// # Errors
    /// [`ReadError`]: the file cannot be read, is no MCAP, or is no vtolflock recording.
    pub fn read(path: &Path) -> Result<Self, ReadError> {
        let bytes = std::fs::read(path).map_err(|source| ReadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(path, &bytes)
    }

    /// Reads a recording held in memory (`path` names it in errors).
    ///
    /// # Errors
    /// As [`Recording::read`].
    pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Self, ReadError> {
        if !bytes.starts_with(mcap::MAGIC) {
            return Err(ReadError::NotMcap {
                path: path.to_path_buf(),
            });
        }
        let mut rec = Self {
            path: path.to_path_buf(),
            metadata: BTreeMap::new(),
            channels: Vec::new(),
            messages: Vec::new(),
            scenario_postcard: None,
            finished: false,
            cut: None,
            bytes: bytes.len() as u64,
        };
        let mut schemas: BTreeMap<u16, String> = BTreeMap::new();
        let mut by_id: BTreeMap<u16, usize> = BTreeMap::new();
        let mut has_meta = false;
        let reader = mcap::read::ChunkFlattener::new_with_options(
            bytes,
            mcap::read::Options::IgnoreEndMagic.into(),
        );
        let reader = match reader {
            Ok(r) => r,
            Err(e) => {
                rec.cut = Some(e.to_string());
                return Ok(rec);
            }
        };
        for record in reader {
            let record = match record {
                Ok(r) => r,
                Err(e) => {
                    rec.cut = Some(e.to_string());
                    break;
                }
            };
            match record {
                Record::Schema { header, .. } => {
                    schemas.insert(header.id, header.name);
                }
                Record::Channel(c) => {
                    if let std::collections::btree_map::Entry::Vacant(slot) = by_id.entry(c.id) {
                        slot.insert(rec.channels.len());
                        rec.channels.push(ChannelInfo {
                            topic: c.topic,
                            schema: schemas.get(&c.schema_id).cloned().unwrap_or_default(),
                            messages: 0,
                        });
                    }
                }
                Record::Message { header, data } => {
                    if let Some(&at) = by_id.get(&header.channel_id) {
                        rec.channels[at].messages += 1;
                        rec.messages.push(Recorded {
                            channel: at,
                            log_time_ns: header.log_time,
                            data: data.into_owned(),
                        });
                    }
                }
                Record::Metadata(m) if m.name == METADATA => {
                    has_meta = true;
                    rec.metadata = m.metadata;
                }
                Record::Attachment { header, data, .. } if header.name == SCENARIO_ATTACHMENT => {
                    rec.scenario_postcard = Some(data.into_owned());
                }
                Record::DataEnd(_) | Record::Footer(_) | Record::Statistics(_) => {
                    rec.finished = true;
                }
                _ => {}
            }
        }
        if !has_meta {
            return Err(ReadError::NotOurs {
                path: path.to_path_buf(),
            });
        }
        Ok(rec)
    }

    fn topic_index(&self, topic: &str) -> Option<usize> {
        self.channels.iter().position(|c| c.topic == topic)
    }

    /// The messages on `topic`, in file order.
    pub fn on<'a>(&'a self, topic: &str) -> impl Iterator<Item = &'a Recorded> + 'a {
        let at = self.topic_index(topic);
        self.messages.iter().filter(move |m| Some(m.channel) == at)
    }

    /// The messages on `topic` as JSON.
    ///
    /// # Errors
    /// [`ReadError::Message`] for one that is not JSON.
    pub fn json_on(&self, topic: &str) -> Result<Vec<serde_json::Value>, ReadError> {
        self.on(topic)
            .enumerate()
            .map(|(index, m)| {
                serde_json::from_slice(&m.data).map_err(|e| ReadError::Message {
                    path: self.path.clone(),
                    index,
                    topic: topic.to_string(),
                    detail: e.to_string(),
                })
            })
            .collect()
    }

    /// Every recorded state hash: (tick, hash), in file order.
    ///
    /// # Errors
    /// [`ReadError::Message`] for a hash message that does not read.
    pub fn hashes(&self) -> Result<Vec<(u64, u64)>, ReadError> {
        let bad = |index: usize, detail: String| ReadError::Message {
            path: self.path.clone(),
            index,
            topic: schema::HASH.topic.to_string(),
            detail,
        };
        self.json_on(schema::HASH.topic)?
            .iter()
            .enumerate()
            .map(|(i, v)| {
                let tick = v["tick"]
                    .as_u64()
                    .ok_or_else(|| bad(i, format!("`tick` is not a tick: {}", v["tick"])))?;
                let hash = v["hash"]
                    .as_str()
                    .and_then(|h| u64::from_str_radix(h, 16).ok())
                    .ok_or_else(|| bad(i, format!("`hash` is not 16 hex digits: {}", v["hash"])))?;
                Ok((tick, hash))
            })
            .collect()
    }

    /// The scenario the run flew: the exact one (postcard attachment) where this build reads
    /// it, else the TOML of the metadata.
    ///
    /// # Errors
    /// [`ReadError::Scenario`]: neither reads.
    pub fn scenario(&self) -> Result<Scenario, ReadError> {
        if let Some(bytes) = &self.scenario_postcard
            && let Ok(s) = Scenario::from_bytes(bytes)
        {
            return Ok(s);
        }
        let err = |detail: String| ReadError::Scenario {
            path: self.path.clone(),
            detail,
        };
        let text = self
            .metadata
            .get("scenario_toml")
            .ok_or_else(|| err("no `scenario_toml` in the metadata".into()))?;
        toml::from_str(text).map_err(|e| err(e.to_string()))
    }

    /// Simulated time of the first and the last message, ns.
    #[must_use]
    pub fn time_span_ns(&self) -> Option<(u64, u64)> {
        let first = self.messages.iter().map(|m| m.log_time_ns).min()?;
        let last = self.messages.iter().map(|m| m.log_time_ns).max()?;
        Some((first, last))
    }
}
