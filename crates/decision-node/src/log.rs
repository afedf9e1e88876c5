//! The MCAP log (docs/decision-node.md, "The log"): JSON messages, one JSON Schema per channel
//! (derived from the record types by [`crate::schema`], committed under `schemas/`), zstd chunks ended and flushed at
//! least every `node.flush_every` (<= 64) messages and when the node is idle.
//!
//! A SIGTERM/SIGINT makes the node call [`LogWriter::finish`], which writes
//! the summary and footer. After a SIGKILL the file lacks them, but every
//! flushed chunk is on disk: [`read_log`] (and any streaming MCAP reader)
//! returns every message up to the last flushed chunk and reports the cut.
//!
//! The writer is this crate's own (the `mcap` crate reads): the `mcap`
//! crate's writer keeps every chunk's index in memory until the summary is
//! written, about 310 bytes per chunk, so a node writing 20 chunks a second
//! grew by 22 MB an hour. [`LogWriter`] writes each chunk index to an unlinked
//! scratch file next to the log instead and copies them into the summary at
//! [`LogWriter::finish`], so its memory does not depend on how long the node
//! runs. The file has the layout the `mcap` crate writes: header, the eight
//! schemas and channels, then per chunk the chunk record (zstd) and its
//! message indexes, data end (with the data-section CRC), and the summary
//! (schemas, channels, statistics, chunk indexes, summary offsets), footer
//! (with the summary CRC), magic.

use std::fs::File;
use std::io::{BufWriter, Read, Seek, SeekFrom, Write};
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
/// Channel of delivery records: a published DecisionMsg that a subscriber's
/// full buffer refused, and the node's closing delivery counts (docs/messages.md).
pub const TOPIC_DELIVERY: &str = "/ob/delivery";

/// Number of log channels.
pub const N_CHANNELS: usize = 8;

/// (topic, schema name), in channel-id order. The schema text of each is
/// derived from its record type ([`crate::schema::text`]).
pub const CHANNELS: [(&str, &str); N_CHANNELS] = [
    (TOPIC_CONFIG, "ob.log.Config.v1"),
    (TOPIC_LATENT, "ob.log.Latent.v1"),
    (TOPIC_DECISION, "ob.log.Decision.v1"),
    (TOPIC_FEEDBACK, "ob.log.Feedback.v1"),
    (TOPIC_ACI, "ob.log.Aci.v1"),
    (TOPIC_REJECT, "ob.log.Reject.v1"),
    (TOPIC_PROBE, "ob.log.Probe.v1"),
    (TOPIC_DELIVERY, "ob.log.Delivery.v1"),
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
    /// `/ob/delivery`.
    Delivery = 7,
}

impl Channel {
    /// Every channel, in id order.
    pub const ALL: [Channel; N_CHANNELS] = [
        Self::Config,
        Self::Latent,
        Self::Decision,
        Self::Feedback,
        Self::Aci,
        Self::Reject,
        Self::Probe,
        Self::Delivery,
    ];

    /// The channel of a topic.
    pub fn from_topic(topic: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.topic() == topic)
    }

    /// Its topic.
    pub fn topic(self) -> &'static str {
        CHANNELS[self as usize].0
    }
}

fn wall_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// MCAP magic, at the start and the end of a file.
const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
/// Record opcodes of the MCAP specification.
mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const MESSAGE_INDEX: u8 = 0x07;
    pub const CHUNK_INDEX: u8 = 0x08;
    pub const STATISTICS: u8 = 0x0B;
    pub const SUMMARY_OFFSET: u8 = 0x0E;
    pub const DATA_END: u8 = 0x0F;
}
const COMPRESSION: &str = "zstd";
const ZSTD_LEVEL: i32 = 3;
/// Schema ids start at 1 (0 means "no schema"); channel ids at 0.
const FIRST_SCHEMA_ID: u16 = 1;

/// Little-endian MCAP field encoders (strings and byte arrays with a u32
/// length, maps with a u32 byte length).
fn put_str(out: &mut Vec<u8>, s: &str) {
    out.extend_from_slice(&(s.len() as u32).to_le_bytes());
    out.extend_from_slice(s.as_bytes());
}

fn record(out: &mut Vec<u8>, opcode: u8, body: &[u8]) {
    out.push(opcode);
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(body);
}

fn schema_record(out: &mut Vec<u8>, i: usize) {
    let name = CHANNELS[i].1;
    let schema = crate::schema::text(Channel::ALL[i]);
    let mut b = Vec::with_capacity(schema.len() + 64);
    b.extend_from_slice(&(FIRST_SCHEMA_ID + i as u16).to_le_bytes());
    put_str(&mut b, name);
    put_str(&mut b, "jsonschema");
    b.extend_from_slice(&(schema.len() as u32).to_le_bytes());
    b.extend_from_slice(schema.as_bytes());
    record(out, op::SCHEMA, &b);
}

fn channel_record(out: &mut Vec<u8>, i: usize) {
    let mut b = Vec::with_capacity(64);
    b.extend_from_slice(&(i as u16).to_le_bytes());
    b.extend_from_slice(&(FIRST_SCHEMA_ID + i as u16).to_le_bytes());
    put_str(&mut b, CHANNELS[i].0);
    put_str(&mut b, "json");
    b.extend_from_slice(&0_u32.to_le_bytes()); // empty metadata map
    record(out, op::CHANNEL, &b);
}

/// The output file with its position and the data-section CRC.
struct Sink {
    file: BufWriter<File>,
    pos: u64,
    crc: crc32fast::Hasher,
}

impl Sink {
    fn put(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.file.write_all(bytes)?;
        self.crc.update(bytes);
        self.pos += bytes.len() as u64;
        Ok(())
    }
}

/// The chunk being filled: its uncompressed records and the message index
/// entries (log time, offset in the records) per channel.
#[derive(Default)]
struct OpenChunk {
    records: Vec<u8>,
    index: [Vec<(u64, u64)>; N_CHANNELS],
    start: u64,
    end: u64,
}

/// Writes the log (bounded memory however long it runs, see the module docs).
pub struct LogWriter {
    sink: Option<Sink>,
    path: PathBuf,
    /// Chunk-index records of the written chunks (an unlinked scratch file).
    chunk_indexes: File,
    chunk_indexes_len: u64,
    chunk: OpenChunk,
    zstd: zstd::bulk::Compressor<'static>,
    sequence: [u32; N_CHANNELS],
    channel_counts: [u64; N_CHANNELS],
    message_start: u64,
    message_end: u64,
    chunks: u32,
    pending: usize,
    flush_every: usize,
    written: u64,
    buf: Vec<u8>,
    scratch: Vec<u8>,
}

impl std::fmt::Debug for LogWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogWriter").field("path", &self.path).field("written", &self.written).finish()
    }
}

impl LogWriter {
    /// Creates `path` (and its folder), writes the header and the eight
    /// schemas and channels, and flushes them.
    ///
    /// # Errors
    /// [`Error::Io`] naming the file (or its scratch file), [`Error::Mcap`].
    pub fn create(path: impl AsRef<Path>, flush_every: usize) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| Error::Io { file: dir.into(), source })?;
        }
        let io_err = |file: &Path| {
            let file = file.to_path_buf();
            move |source| Error::Io { file, source }
        };
        let file = File::create(&path).map_err(io_err(&path))?;
        let mut scratch_name = path.clone().into_os_string();
        scratch_name.push(".chunk-index");
        let scratch_path = PathBuf::from(scratch_name);
        let chunk_indexes = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(&scratch_path)
            .map_err(io_err(&scratch_path))?;
        // Unlinked at once: the kernel frees it when the writer goes, even after SIGKILL.
        std::fs::remove_file(&scratch_path).map_err(io_err(&scratch_path))?;
        let zstd = zstd::bulk::Compressor::new(ZSTD_LEVEL)
            .map_err(|e| Error::Mcap { file: path.clone(), message: format!("zstd: {e}") })?;
        let mut w = Self {
            sink: Some(Sink { file: BufWriter::with_capacity(1 << 16, file), pos: 0, crc: crc32fast::Hasher::new() }),
            path,
            chunk_indexes,
            chunk_indexes_len: 0,
            chunk: OpenChunk::default(),
            zstd,
            sequence: [0; N_CHANNELS],
            channel_counts: [0; N_CHANNELS],
            message_start: u64::MAX,
            message_end: 0,
            chunks: 0,
            pending: 0,
            flush_every: flush_every.clamp(1, 64),
            written: 0,
            buf: Vec::with_capacity(4096),
            scratch: Vec::with_capacity(1 << 16),
        };
        let mut head = MAGIC.to_vec();
        let mut b = Vec::new();
        put_str(&mut b, "");
        put_str(&mut b, concat!("decision-node ", env!("CARGO_PKG_VERSION")));
        record(&mut head, op::HEADER, &b);
        for i in 0..N_CHANNELS {
            schema_record(&mut head, i);
            channel_record(&mut head, i);
        }
        w.put(&head)?;
        w.sink_mut()?.file.flush().map_err(|e| w.io(e))?;
        Ok(w)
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

    /// Bytes in the file so far (flushed or buffered; the open chunk excluded).
    pub fn bytes(&self) -> u64 {
        self.sink.as_ref().map_or(0, |s| s.pos)
    }

    fn io(&self, e: std::io::Error) -> Error {
        Error::Io { file: self.path.clone(), source: e }
    }

    fn sink_mut(&mut self) -> Result<&mut Sink> {
        let path = &self.path;
        self.sink
            .as_mut()
            .ok_or_else(|| Error::Mcap { file: path.clone(), message: "the log is already finished".into() })
    }

    fn put(&mut self, bytes: &[u8]) -> Result<()> {
        let r = self.sink_mut()?.put(bytes);
        r.map_err(|e| self.io(e))
    }

    /// Writes one record; flushes when `flush_every` messages are pending.
    ///
    /// # Errors
    /// [`Error::Mcap`] (serialisation, a finished log) or [`Error::Io`].
    pub fn write<T: Serialize>(&mut self, channel: Channel, record: &T) -> Result<()> {
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        let r = serde_json::to_writer(&mut buf, record)
            .map_err(|e| Error::Mcap { file: self.path.clone(), message: e.to_string() })
            .and_then(|()| self.write_raw(channel, &buf));
        self.buf = buf;
        r
    }

    /// Writes one message's bytes as they are (the fuzz harness writes logs
    /// whose records are not JSON this way); flushes like [`LogWriter::write`].
    ///
    /// # Errors
    /// As [`LogWriter::write`].
    pub fn write_raw(&mut self, channel: Channel, data: &[u8]) -> Result<()> {
        self.sink_mut()?;
        let c = channel as usize;
        let t = wall_ns();
        let chunk = &mut self.chunk;
        if chunk.records.is_empty() {
            chunk.start = t;
            chunk.end = t;
        }
        chunk.start = chunk.start.min(t);
        chunk.end = chunk.end.max(t);
        chunk.index[c].push((t, chunk.records.len() as u64));
        chunk.records.push(op::MESSAGE);
        chunk.records.extend_from_slice(&(2 + 4 + 8 + 8 + data.len() as u64).to_le_bytes());
        chunk.records.extend_from_slice(&(c as u16).to_le_bytes());
        chunk.records.extend_from_slice(&self.sequence[c].to_le_bytes());
        chunk.records.extend_from_slice(&t.to_le_bytes());
        chunk.records.extend_from_slice(&t.to_le_bytes());
        chunk.records.extend_from_slice(data);
        self.sequence[c] = self.sequence[c].wrapping_add(1);
        self.channel_counts[c] += 1;
        self.message_start = self.message_start.min(t);
        self.message_end = self.message_end.max(t);
        self.written += 1;
        self.pending += 1;
        if self.pending >= self.flush_every {
            self.flush()?;
        }
        Ok(())
    }

    /// Ends the current chunk (chunk record and message indexes) and flushes
    /// the file to the kernel.
    ///
    /// # Errors
    /// [`Error::Io`] or [`Error::Mcap`].
    pub fn flush(&mut self) -> Result<()> {
        if self.pending == 0 {
            return Ok(());
        }
        self.end_chunk()?;
        let r = self.sink_mut()?.file.flush();
        r.map_err(|e| self.io(e))?;
        self.pending = 0;
        Ok(())
    }

    fn end_chunk(&mut self) -> Result<()> {
        if self.chunk.records.is_empty() {
            return Ok(());
        }
        let chunk = std::mem::take(&mut self.chunk);
        let compressed = self
            .zstd
            .compress(&chunk.records)
            .map_err(|e| Error::Mcap { file: self.path.clone(), message: format!("zstd: {e}") })?;
        let mut body = Vec::with_capacity(compressed.len() + 48);
        body.extend_from_slice(&chunk.start.to_le_bytes());
        body.extend_from_slice(&chunk.end.to_le_bytes());
        body.extend_from_slice(&(chunk.records.len() as u64).to_le_bytes());
        body.extend_from_slice(&crc32fast::hash(&chunk.records).to_le_bytes());
        put_str(&mut body, COMPRESSION);
        body.extend_from_slice(&(compressed.len() as u64).to_le_bytes());
        body.extend_from_slice(&compressed);
        let mut out = std::mem::take(&mut self.scratch);
        out.clear();
        record(&mut out, op::CHUNK, &body);
        let chunk_start = self.bytes();
        let chunk_length = out.len() as u64;
        // Message indexes, in channel order, right after the chunk.
        let mut index_offsets = Vec::new();
        for (c, entries) in chunk.index.iter().enumerate().filter(|(_, e)| !e.is_empty()) {
            index_offsets.push((c as u16, chunk_start + out.len() as u64));
            let mut b = Vec::with_capacity(6 + 16 * entries.len());
            b.extend_from_slice(&(c as u16).to_le_bytes());
            b.extend_from_slice(&((16 * entries.len()) as u32).to_le_bytes());
            for (t, off) in entries {
                b.extend_from_slice(&t.to_le_bytes());
                b.extend_from_slice(&off.to_le_bytes());
            }
            record(&mut out, op::MESSAGE_INDEX, &b);
        }
        let index_length = out.len() as u64 - chunk_length;
        let r = self.put(&out);
        self.scratch = out;
        r?;
        // Its chunk index goes to the scratch file until the summary is written.
        let mut b = Vec::with_capacity(96);
        b.extend_from_slice(&chunk.start.to_le_bytes());
        b.extend_from_slice(&chunk.end.to_le_bytes());
        b.extend_from_slice(&chunk_start.to_le_bytes());
        b.extend_from_slice(&chunk_length.to_le_bytes());
        b.extend_from_slice(&((10 * index_offsets.len()) as u32).to_le_bytes());
        for (c, off) in &index_offsets {
            b.extend_from_slice(&c.to_le_bytes());
            b.extend_from_slice(&off.to_le_bytes());
        }
        b.extend_from_slice(&index_length.to_le_bytes());
        put_str(&mut b, COMPRESSION);
        b.extend_from_slice(&(compressed.len() as u64).to_le_bytes());
        b.extend_from_slice(&(chunk.records.len() as u64).to_le_bytes());
        let mut rec = Vec::with_capacity(b.len() + 9);
        record(&mut rec, op::CHUNK_INDEX, &b);
        self.chunk_indexes.write_all(&rec).map_err(|e| self.io(e))?;
        self.chunk_indexes_len += rec.len() as u64;
        self.chunks += 1;
        // Keep the buffer (its capacity is one chunk); drop the index vectors' spare room.
        let mut records = chunk.records;
        records.clear();
        self.chunk.records = records;
        Ok(())
    }

    /// Writes the summary and footer and closes the file.
    ///
    /// # Errors
    /// [`Error::Io`] or [`Error::Mcap`].
    pub fn finish(&mut self) -> Result<()> {
        if self.sink.is_none() {
            return Ok(());
        }
        self.end_chunk()?;
        self.pending = 0;
        let data_crc = self.sink_mut()?.crc.clone().finalize();
        let mut b = Vec::new();
        record(&mut b, op::DATA_END, &data_crc.to_le_bytes());
        self.put(&b)?;

        // Summary: schemas, channels, statistics, chunk indexes, then the offsets of each group.
        let summary_start = self.bytes();
        self.sink_mut()?.crc = crc32fast::Hasher::new();
        let mut groups = Vec::new();
        let mut b = Vec::new();
        for i in 0..N_CHANNELS {
            schema_record(&mut b, i);
        }
        groups.push((op::SCHEMA, self.bytes(), b.len() as u64));
        self.put(&b)?;
        b.clear();
        for i in 0..N_CHANNELS {
            channel_record(&mut b, i);
        }
        groups.push((op::CHANNEL, self.bytes(), b.len() as u64));
        self.put(&b)?;
        b.clear();
        let mut s = Vec::new();
        s.extend_from_slice(&self.written.to_le_bytes());
        s.extend_from_slice(&(N_CHANNELS as u16).to_le_bytes());
        s.extend_from_slice(&(N_CHANNELS as u32).to_le_bytes());
        s.extend_from_slice(&0_u32.to_le_bytes()); // attachments
        s.extend_from_slice(&0_u32.to_le_bytes()); // metadata
        s.extend_from_slice(&self.chunks.to_le_bytes());
        let (start, end) = if self.written == 0 { (0, 0) } else { (self.message_start, self.message_end) };
        s.extend_from_slice(&start.to_le_bytes());
        s.extend_from_slice(&end.to_le_bytes());
        let used: Vec<(usize, u64)> = self.channel_counts.iter().copied().enumerate().filter(|&(_, n)| n > 0).collect();
        s.extend_from_slice(&((10 * used.len()) as u32).to_le_bytes());
        for (c, n) in used {
            s.extend_from_slice(&(c as u16).to_le_bytes());
            s.extend_from_slice(&n.to_le_bytes());
        }
        record(&mut b, op::STATISTICS, &s);
        groups.push((op::STATISTICS, self.bytes(), b.len() as u64));
        self.put(&b)?;
        if self.chunk_indexes_len > 0 {
            groups.push((op::CHUNK_INDEX, self.bytes(), self.chunk_indexes_len));
            self.chunk_indexes.seek(SeekFrom::Start(0)).map_err(|e| self.io(e))?;
            let mut block = vec![0_u8; 1 << 16];
            let mut left = self.chunk_indexes_len;
            while left > 0 {
                let n = (block.len() as u64).min(left) as usize;
                self.chunk_indexes.read_exact(&mut block[..n]).map_err(|e| self.io(e))?;
                self.put(&block[..n])?;
                left -= n as u64;
            }
        }
        let summary_offset_start = self.bytes();
        b.clear();
        for (opcode, start, len) in groups {
            let mut o = vec![opcode];
            o.extend_from_slice(&start.to_le_bytes());
            o.extend_from_slice(&len.to_le_bytes());
            record(&mut b, op::SUMMARY_OFFSET, &o);
        }
        // The footer's CRC covers the summary up to and including summary_offset_start.
        b.push(op::FOOTER);
        b.extend_from_slice(&20_u64.to_le_bytes());
        b.extend_from_slice(&summary_start.to_le_bytes());
        b.extend_from_slice(&summary_offset_start.to_le_bytes());
        self.put(&b)?;
        let summary_crc = self.sink_mut()?.crc.clone().finalize();
        let mut tail = summary_crc.to_le_bytes().to_vec();
        tail.extend_from_slice(MAGIC);
        self.put(&tail)?;
        let Some(sink) = self.sink.take() else { return Ok(()) };
        let file = sink.file.into_inner().map_err(|e| Error::Io { file: self.path.clone(), source: e.into_error() })?;
        file.sync_all().map_err(|e| self.io(e))?;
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

/// Largest record (or decompressed chunk) [`read_log`] and [`visit_log`]
/// accept: a length field beyond it is corruption, not a reason to allocate.
/// The node's chunks hold at most 64 messages of a few kilobytes each.
pub const RECORD_LIMIT: usize = 64 << 20;

/// Whether the length-prefixed fields of a schema or channel record's body
/// lie inside the body. The `mcap` crate's record parser reserves a string's
/// or byte array's declared length before reading it, so a corrupted length
/// (a fuzzed log had a channel topic of 4 GiB) must be refused first.
fn prefixed_fields_fit(opcode: u8, body: &[u8]) -> bool {
    fn take<'a>(b: &mut &'a [u8], n: usize) -> Option<&'a [u8]> {
        let (head, rest) = (b.len() >= n).then(|| b.split_at(n))?;
        *b = rest;
        Some(head)
    }
    fn prefixed<'a>(b: &mut &'a [u8]) -> Option<&'a [u8]> {
        let n = u32::from_le_bytes(take(b, 4)?.try_into().ok()?) as usize;
        take(b, n)
    }
    let mut b = body;
    match opcode {
        op::SCHEMA => (|| {
            take(&mut b, 2)?;
            prefixed(&mut b)?;
            prefixed(&mut b)?;
            prefixed(&mut b)
        })()
        .is_some(),
        op::CHANNEL => (|| {
            take(&mut b, 4)?;
            prefixed(&mut b)?;
            prefixed(&mut b)?;
            let mut map = prefixed(&mut b)?;
            while !map.is_empty() {
                prefixed(&mut map)?;
                prefixed(&mut map)?;
            }
            Some(())
        })()
        .is_some(),
        _ => true,
    }
}

/// Streams every message of a log that a streaming reader can reach, in file
/// order, to `f(index, topic, data)`, without holding the file in memory.
/// Records go through the `mcap` crate's sans-io reader (chunk CRCs checked
/// before a chunk's records are used, the data-section CRC at its end,
/// records and chunks above
/// [`RECORD_LIMIT`] refused); only schema, channel and message records are
/// parsed, after [`prefixed_fields_fit`], so that no length field of a
/// corrupted file makes the reader allocate more than the file holds.
/// Returns the number of messages and, when the file does not end with a
/// valid footer and magic (a killed node, a cut or corrupted file), what the
/// reader reported.
///
/// # Errors
/// [`Error::Io`]; [`Error::Mcap`] when the file is not an MCAP file; the
/// first error `f` returns.
pub fn visit_log(
    path: impl AsRef<Path>,
    mut f: impl FnMut(usize, &str, &[u8]) -> Result<()>,
) -> Result<(usize, Option<String>)> {
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let path = path.as_ref();
    let mut file = File::open(path).map_err(|source| Error::Io { file: path.into(), source })?;
    // The data-section CRC (checked at the data end record) covers what the
    // chunk CRCs do not: the header's schema and channel records.
    let options = LinearReaderOptions::default()
        .with_prevalidate_chunk_crcs(true)
        .with_validate_data_section_crc(true)
        .with_record_length_limit(RECORD_LIMIT);
    let mut reader = LinearReader::new_with_options(options);
    let mut topics: std::collections::HashMap<u16, String> = std::collections::HashMap::new();
    let mut schemas: std::collections::HashSet<u16> = std::collections::HashSet::new();
    let mut n = 0;
    let stop = |n: usize, e: String| -> Result<(usize, Option<String>)> {
        if n == 0 && std::fs::metadata(path).is_ok_and(|m| m.len() < MAGIC.len() as u64) {
            return Err(Error::Mcap {
                file: path.into(),
                message: "empty or truncated before the first record".into(),
            });
        }
        Ok((n, Some(format!("unreadable after {n} messages: {e}"))))
    };
    while let Some(event) = reader.next_event() {
        let (opcode, data) = match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let read = loop {
                    match file.read(reader.insert(need)) {
                        Ok(k) => break k,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                        Err(source) => return Err(Error::Io { file: path.into(), source }),
                    }
                };
                reader.notify_read(read);
                continue;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => (opcode, data),
            Err(mcap::McapError::BadMagic) if n == 0 => {
                return Err(Error::Mcap { file: path.into(), message: "not an MCAP file (bad magic)".into() });
            }
            Err(e) => return stop(n, e.to_string()),
        };
        if !matches!(opcode, op::SCHEMA | op::CHANNEL | op::MESSAGE) {
            continue; // indexes, statistics, summary offsets, data end, footer: not needed
        }
        if !prefixed_fields_fit(opcode, data) {
            return stop(n, format!("record 0x{opcode:02x}: a length field runs past the record"));
        }
        match mcap::parse_record(opcode, data) {
            Ok(mcap::records::Record::Schema { header, .. }) => {
                schemas.insert(header.id);
            }
            Ok(mcap::records::Record::Channel(c)) => {
                if c.schema_id != 0 && !schemas.contains(&c.schema_id) {
                    return stop(n, format!("channel {} names unknown schema {}", c.id, c.schema_id));
                }
                match topics.get(&c.id) {
                    Some(t) if *t != c.topic => {
                        return stop(n, format!("channel {} is redefined ({t} and {})", c.id, c.topic));
                    }
                    Some(_) => {}
                    None => {
                        topics.insert(c.id, c.topic);
                    }
                }
            }
            Ok(mcap::records::Record::Message { header, data }) => {
                let Some(topic) = topics.get(&header.channel_id) else {
                    return stop(n, format!("message on unknown channel {}", header.channel_id));
                };
                f(n, topic, &data)?;
                n += 1;
            }
            Ok(_) => {}
            Err(e) => return stop(n, e.to_string()),
        }
    }
    Ok((n, None))
}

/// Reads every message of a log that a streaming reader can reach ([`visit_log`]).
///
/// # Errors
/// As [`visit_log`]; [`Error::LogRecord`] when a message is not JSON.
pub fn read_log(path: impl AsRef<Path>) -> Result<LogContents> {
    let path = path.as_ref().to_path_buf();
    let mut messages = Vec::new();
    let (_, truncated) = visit_log(&path, |index, topic, data| {
        let json = serde_json::from_slice(data).map_err(|e| Error::LogRecord {
            file: path.clone(),
            index,
            topic: topic.to_string(),
            reason: format!("not JSON: {e}"),
        })?;
        messages.push(LoggedMessage { index, topic: topic.to_string(), json });
        Ok(())
    })?;
    Ok(LogContents { path, messages, truncated })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_file_reads_back_through_the_mcap_crate_summary_and_indexes() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.mcap");
        let mut w = LogWriter::create(&path, 5).unwrap();
        for i in 0..23_u64 {
            let c = Channel::ALL[(i % 8) as usize];
            w.write(c, &serde_json::json!({"i": i, "topic": c.topic()})).unwrap();
        }
        w.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
        let stats = summary.stats.as_ref().unwrap();
        assert_eq!((stats.message_count, stats.chunk_count, stats.channel_count), (23, 5, 8));
        assert_eq!(summary.chunk_indexes.len(), 5);
        assert_eq!(summary.channels.len(), 8);
        // Indexed read: every chunk through its index, every message index entry.
        let mut via_index = Vec::new();
        let mut indexed = 0;
        for ci in &summary.chunk_indexes {
            for m in summary.stream_chunk(&bytes, ci).unwrap() {
                via_index.push(serde_json::from_slice::<serde_json::Value>(&m.unwrap().data).unwrap()["i"].clone());
            }
            let offsets = summary.read_message_indexes(&bytes, ci).unwrap();
            for entries in offsets.values() {
                for e in entries {
                    let m = summary.seek_message(&bytes, ci, e).unwrap();
                    assert_eq!(m.log_time, e.log_time);
                    indexed += 1;
                }
            }
        }
        assert_eq!(indexed, 23);
        assert_eq!(via_index, (0..23).map(serde_json::Value::from).collect::<Vec<_>>());
        // Linear read with every CRC checked.
        let opts = mcap::read::Options::ValidateChunkCrcs.into();
        let n = mcap::MessageStream::new_with_options(&bytes, opts)
            .unwrap()
            .collect::<std::result::Result<Vec<_>, _>>()
            .unwrap()
            .len();
        assert_eq!(n, 23);
        let strict = mcap::sans_io::LinearReaderOptions::default()
            .with_validate_chunk_crcs(true)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true)
            .with_check_finishes_after_end_magic(true);
        let n = mcap::io::MessageReader::new_with_options(&bytes[..], strict)
            .collect::<std::result::Result<Vec<_>, _>>()
            .unwrap()
            .len();
        assert_eq!(n, 23);
        let log = read_log(&path).unwrap();
        assert!(log.truncated.is_none(), "{:?}", log.truncated);
        assert_eq!(log.messages.len(), 23);
        assert_eq!(log.messages[7].topic, "/ob/delivery");
        assert!(!dir.path().join("t.mcap.chunk-index").exists(), "the scratch file is unlinked");
    }

    #[test]
    fn memory_does_not_grow_with_the_number_of_chunks() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = LogWriter::create(dir.path().join("m.mcap"), 1).unwrap();
        for i in 0..2000_u64 {
            w.write(Channel::Latent, &i).unwrap();
        }
        assert_eq!(w.chunks, 2000);
        assert_eq!(w.chunk_indexes_len, w.chunk_indexes.metadata().unwrap().len());
        assert!(w.chunk.records.capacity() < 4096 && w.chunk.index.iter().all(Vec::is_empty));
        w.finish().unwrap();
        let log = read_log(dir.path().join("m.mcap")).unwrap();
        assert_eq!((log.messages.len(), log.truncated), (2000, None));
    }

    #[test]
    fn a_cut_file_reads_up_to_the_cut_and_junk_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.mcap");
        let mut w = LogWriter::create(&path, 4).unwrap();
        for i in 0..10_u64 {
            w.write(Channel::Decision, &i).unwrap();
        }
        w.flush().unwrap();
        let flushed = std::fs::read(&path).unwrap();
        std::fs::write(dir.path().join("cut.mcap"), &flushed).unwrap();
        let log = read_log(dir.path().join("cut.mcap")).unwrap();
        assert_eq!(log.messages.len(), 10);
        assert!(log.truncated.is_some());
        std::fs::write(dir.path().join("junk.mcap"), b"not an mcap file").unwrap();
        let err = read_log(dir.path().join("junk.mcap")).unwrap_err().to_string();
        assert!(err.contains("junk.mcap") && err.contains("MCAP"), "{err}");
        std::fs::write(dir.path().join("short.mcap"), b"\x89MC").unwrap();
        assert!(read_log(dir.path().join("short.mcap")).is_err());
    }
}
