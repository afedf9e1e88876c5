//! The MCAP log of DESIGN §5: JSON messages, one JSON Schema per channel
//! (`schemas/`, versioned in this crate), zstd chunks ended and flushed at
//! least every `node.flush_every` (<= 64) messages and when the node is idle.
//!
//! A SIGTERM/SIGINT makes the node call [`LogWriter::finish`], which writes
//! the summary and footer. After a SIGKILL the file lacks them, but every
//! flushed chunk is on disk: [`read_log`] (and any streaming MCAP reader)
//! returns every message up to the last flushed chunk and reports the cut.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::{Error, Result};

/// Channel of the one config record.
pub const TOPIC_CONFIG: &str = "/ob/config";
/// Channel of received latents.
pub const TOPIC_LATENT: &str = "/ob/latent";
/// Channel of decisions.
pub const TOPIC_DECISION: &str = "/ob/decision";
/// Channel of received feedback.
pub const TOPIC_FEEDBACK: &str = "/ob/feedback";
/// Channel of ACI steps.
pub const TOPIC_ACI: &str = "/ob/aci";
/// Channel of rejects.
pub const TOPIC_REJECT: &str = "/ob/reject";
/// Channel of persisted-latent updates (probe assimilation, docs/sensing.md).
pub const TOPIC_PROBE: &str = "/ob/probe";

/// (topic, schema name, schema text), in channel-id order.
pub const CHANNELS: [(&str, &str, &str); 7] = [
    (TOPIC_CONFIG, "ob.log.Config.v1", include_str!("../schemas/ob.log.Config.v1.json")),
    (TOPIC_LATENT, "ob.log.Latent.v1", include_str!("../schemas/ob.log.Latent.v1.json")),
    (TOPIC_DECISION, "ob.log.Decision.v1", include_str!("../schemas/ob.log.Decision.v1.json")),
    (TOPIC_FEEDBACK, "ob.log.Feedback.v1", include_str!("../schemas/ob.log.Feedback.v1.json")),
    (TOPIC_ACI, "ob.log.Aci.v1", include_str!("../schemas/ob.log.Aci.v1.json")),
    (TOPIC_REJECT, "ob.log.Reject.v1", include_str!("../schemas/ob.log.Reject.v1.json")),
    (TOPIC_PROBE, "ob.log.Probe.v1", include_str!("../schemas/ob.log.Probe.v1.json")),
];

/// A log channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Channel {
    /// `/ob/config`.
    Config = 0,
    /// `/ob/latent`.
    Latent = 1,
    /// `/ob/decision`.
    Decision = 2,
    /// `/ob/feedback`.
    Feedback = 3,
    /// `/ob/aci`.
    Aci = 4,
    /// `/ob/reject`.
    Reject = 5,
    /// `/ob/probe`.
    Probe = 6,
}

fn wall_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// Writes the log.
pub struct LogWriter {
    writer: Option<mcap::Writer<BufWriter<File>>>,
    path: PathBuf,
    ids: [u16; 7],
    sequence: [u32; 7],
    pending: usize,
    flush_every: usize,
    written: u64,
    buf: Vec<u8>,
}

impl std::fmt::Debug for LogWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogWriter").field("path", &self.path).field("written", &self.written).finish()
    }
}

impl LogWriter {
    /// Creates `path` (and its folder) and registers the seven channels.
    ///
    /// # Errors
    /// [`Error::Io`] or [`Error::Mcap`] naming the file.
    pub fn create(path: impl AsRef<Path>, flush_every: usize) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| Error::Io { file: dir.into(), source })?;
        }
        let file = File::create(&path).map_err(|source| Error::Io { file: path.clone(), source })?;
        let mcap_err = |e: mcap::McapError| Error::Mcap { file: path.clone(), message: e.to_string() };
        let opts = mcap::WriteOptions::new().profile("").library(concat!("decision-node ", env!("CARGO_PKG_VERSION")));
        let mut writer = mcap::Writer::with_options(BufWriter::with_capacity(1 << 16, file), opts).map_err(mcap_err)?;
        let mut ids = [0_u16; 7];
        for (i, (topic, name, schema)) in CHANNELS.iter().enumerate() {
            let sid = writer.add_schema(name, "jsonschema", schema.as_bytes()).map_err(mcap_err)?;
            ids[i] = writer.add_channel(sid, topic, "json", &BTreeMap::new()).map_err(mcap_err)?;
        }
        Ok(Self {
            writer: Some(writer),
            path,
            ids,
            sequence: [0; 7],
            pending: 0,
            flush_every: flush_every.clamp(1, 64),
            written: 0,
            buf: Vec::with_capacity(4096),
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Messages written so far.
    pub fn written(&self) -> u64 {
        self.written
    }

    /// Messages written since the last flush.
    pub fn pending(&self) -> usize {
        self.pending
    }

    fn mcap_err(&self, e: impl std::fmt::Display) -> Error {
        Error::Mcap { file: self.path.clone(), message: e.to_string() }
    }

    /// Writes one record; flushes when `flush_every` messages are pending.
    ///
    /// # Errors
    /// [`Error::Mcap`].
    pub fn write<T: Serialize>(&mut self, channel: Channel, record: &T) -> Result<()> {
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, record).map_err(|e| self.mcap_err(e))?;
        let c = channel as usize;
        let t = wall_ns();
        let header = mcap::records::MessageHeader {
            channel_id: self.ids[c],
            sequence: self.sequence[c],
            log_time: t,
            publish_time: t,
        };
        self.sequence[c] = self.sequence[c].wrapping_add(1);
        let Some(w) = self.writer.as_mut() else {
            return Err(self.mcap_err("the log is already finished"));
        };
        let r = w.write_to_known_channel(&header, &self.buf);
        r.map_err(|e| self.mcap_err(e))?;
        self.written += 1;
        self.pending += 1;
        if self.pending >= self.flush_every {
            self.flush()?;
        }
        Ok(())
    }

    /// Ends the current chunk and flushes it to the file.
    ///
    /// # Errors
    /// [`Error::Mcap`].
    pub fn flush(&mut self) -> Result<()> {
        if self.pending == 0 {
            return Ok(());
        }
        if let Some(w) = self.writer.as_mut() {
            let r = w.flush();
            r.map_err(|e| self.mcap_err(e))?;
        }
        self.pending = 0;
        Ok(())
    }

    /// Writes the summary and footer and closes the file.
    ///
    /// # Errors
    /// [`Error::Mcap`].
    pub fn finish(&mut self) -> Result<()> {
        if let Some(mut w) = self.writer.take() {
            w.finish().map_err(|e| self.mcap_err(e))?;
            let inner = w.into_inner();
            inner.into_inner().map_err(|e| self.mcap_err(e.error()))?.sync_all().map_err(|e| self.mcap_err(e))?;
        }
        self.pending = 0;
        Ok(())
    }
}

/// One message of a log, in file order.
#[derive(Debug, Clone)]
pub struct LoggedMessage {
    /// Index in file order.
    pub index: usize,
    /// Channel topic.
    pub topic: String,
    /// The JSON record.
    pub json: serde_json::Value,
}

/// A read log.
#[derive(Debug, Clone)]
pub struct LogContents {
    /// The file.
    pub path: PathBuf,
    /// Every readable message, in file order.
    pub messages: Vec<LoggedMessage>,
    /// Set when the file ends early (no summary/footer, e.g. after SIGKILL)
    /// or is corrupted after the readable messages: what the reader reported.
    pub truncated: Option<String>,
}

/// Reads every message of a log that a streaming reader can reach.
///
/// # Errors
/// [`Error::Io`]; [`Error::Mcap`] when not even the header is readable;
/// [`Error::LogRecord`] when a message is not JSON.
pub fn read_log(path: impl AsRef<Path>) -> Result<LogContents> {
    let path = path.as_ref().to_path_buf();
    let bytes = std::fs::read(&path).map_err(|source| Error::Io { file: path.clone(), source })?;
    let mcap_err = |message: String| Error::Mcap { file: path.clone(), message };
    let stream = mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())
        .map_err(|e| mcap_err(format!("not an MCAP file: {e}")))?;
    let mut messages = Vec::new();
    let mut truncated = None;
    for item in stream {
        match item {
            Ok(m) => {
                let json = serde_json::from_slice(&m.data).map_err(|e| Error::LogRecord {
                    file: path.clone(),
                    index: messages.len(),
                    topic: m.channel.topic.clone(),
                    reason: format!("not JSON: {e}"),
                })?;
                messages.push(LoggedMessage { index: messages.len(), topic: m.channel.topic.clone(), json });
            }
            Err(e) => {
                truncated = Some(format!("unreadable after {} messages: {e}", messages.len()));
                break;
            }
        }
    }
    if truncated.is_none() {
        match mcap::Summary::read(&bytes) {
            Ok(Some(_)) => {}
            Ok(None) => truncated = Some(format!("no summary after {} messages", messages.len())),
            Err(e) => truncated = Some(format!("no valid footer/summary after {} messages ({e})", messages.len())),
        }
    }
    if messages.is_empty() && truncated.is_some() && bytes.len() < 8 {
        return Err(mcap_err("empty or truncated before the first record".into()));
    }
    Ok(LogContents { path, messages, truncated })
}
