//! The logger thread: logging off the decision thread (docs/decision-node.md,
//! "The log").
//!
//! The decision thread builds one [`Entry`] per input (the latent or
//! feedback message as received, with everything the engine answered to it),
//! publishes, and hands the entry to a bounded queue of `node.log_queue`
//! entries ([`Logger::send`]). The logger thread serialises each entry's
//! records to JSON in the node's output order ([`Entry::records`], the one
//! place that order is written), writes them through the [`LogWriter`]
//! (zstd chunks of at most `node.flush_every` messages) and flushes when it
//! has received nothing for `node.flush_idle_ms` with unflushed messages.
//!
//! Full-queue policy: the decision thread waits until the logger has made
//! room. Nothing is ever dropped; each wait is counted
//! ([`Logger::blocked`], with its total duration), and the counts are in the
//! node's stop line, the `/ob/delivery` totals record and the benchmark. The
//! decision thread never waits on the logger (nor on any I/O) while the
//! queue has room.
//!
//! [`Logger::finish`] (SIGTERM/SIGINT, the end of a session) closes the
//! queue; the thread writes every entry still queued, then the summary and
//! footer, so nothing is lost. After a SIGKILL the file ends at the last
//! flushed chunk: lost are the messages of the open chunk (fewer than
//! `node.flush_every` <= 64) and the entries still queued (none while the
//! logger keeps up; at most `node.log_queue` when it has fallen behind).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::decide::{FeedbackOutcome, LatentOutcome};
use crate::error::{Error, Result};
use crate::log::{Channel, LogWriter};
use crate::msg::{FeedbackMsg, LatentMsg};
use crate::record::{FeedbackRecord, LatentRecord};

/// What the decision thread hands to the logger for one input. The queue's
/// slots are all the size of the largest variant (the received LatentMsg is
/// kept inline), so a hand-off moves a fixed-size record and allocates nothing.
#[derive(Debug, Clone)]
#[allow(clippy::large_enum_variant)] // fixed-size slots on purpose (above)
pub enum Entry {
    /// A record on its own (`/ob/config`, `/ob/delivery`).
    Record(Channel, serde_json::Value),
    /// A received latent and the engine's answer (its decision record's
    /// `timing` filled in after the publish).
    Latent {
        /// The message as received.
        input: LatentMsg,
        /// CLOCK_MONOTONIC at receive, ns.
        recv_ns: u64,
        /// What the engine answered.
        out: LatentOutcome,
    },
    /// A received feedback and the engine's answer.
    Feedback {
        /// The message as received.
        input: FeedbackMsg,
        /// CLOCK_MONOTONIC at receive, ns.
        recv_ns: u64,
        /// What the engine answered.
        out: FeedbackOutcome,
    },
}

impl Entry {
    /// Serialises the entry's records in the node's output order, each into
    /// `buf`, and hands each to `f`: per latent `/ob/latent`, (`/ob/probe`),
    /// (`/ob/reject`), `/ob/decision`; per feedback `/ob/feedback`, then
    /// `/ob/aci` (and `/ob/probe`) or `/ob/reject`. The logger thread writes
    /// what this yields and `replay` compares it, so the order is written once.
    ///
    /// # Errors
    /// [`Error::Mcap`] when a record does not serialise; the first error of `f`.
    pub fn records(&self, buf: &mut Vec<u8>, f: &mut dyn FnMut(Channel, &[u8]) -> Result<()>) -> Result<()> {
        let mut put = |c: Channel, rec: &dyn ErasedRecord| -> Result<()> {
            buf.clear();
            rec.json_into(buf)?;
            f(c, buf)
        };
        match self {
            Self::Record(c, v) => put(*c, v),
            Self::Latent { input, recv_ns, out } => {
                put(Channel::Latent, &LatentRecord::of(input, *recv_ns))?;
                if let Some(p) = &out.probe {
                    put(Channel::Probe, p)?;
                }
                if let Some(r) = &out.reject {
                    put(Channel::Reject, r)?;
                }
                put(Channel::Decision, &out.record)
            }
            Self::Feedback { input, recv_ns, out } => {
                put(Channel::Feedback, &FeedbackRecord::of(input, *recv_ns))?;
                match out {
                    FeedbackOutcome::Applied(aci, probe) => {
                        put(Channel::Aci, aci)?;
                        match probe {
                            Some(p) => put(Channel::Probe, &**p),
                            None => Ok(()),
                        }
                    }
                    FeedbackOutcome::Rejected(_, r) => put(Channel::Reject, r),
                }
            }
        }
    }
}

/// `Serialize` for `&dyn` use in [`Entry::records`].
trait ErasedRecord {
    fn json_into(&self, buf: &mut Vec<u8>) -> Result<()>;
}

impl<T: Serialize> ErasedRecord for T {
    fn json_into(&self, buf: &mut Vec<u8>) -> Result<()> {
        serde_json::to_writer(buf, self)
            .map_err(|e| Error::Mcap { file: "(log record)".into(), message: e.to_string() })
    }
}

/// Settings of the logger thread.
#[derive(Debug, Clone)]
pub struct LoggerOptions {
    /// Queue capacity, entries (`node.log_queue`).
    pub capacity: usize,
    /// Flush after this long without an entry (`node.flush_idle_ms`).
    pub flush_idle: Duration,
    /// Test hook: the logger thread sleeps this long before writing each
    /// entry (an artificially slow logger). Zero in the node.
    pub test_write_delay: Duration,
}

impl LoggerOptions {
    /// The node's settings.
    pub fn of(cfg: &crate::config::NodeConfig) -> Self {
        Self {
            capacity: cfg.node.log_queue,
            flush_idle: Duration::from_millis(cfg.node.flush_idle_ms),
            test_write_delay: Duration::ZERO,
        }
    }
}

/// What a finished logger reports.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LogStats {
    /// Messages written to the log.
    pub written: u64,
    /// Entries handed to the logger.
    pub entries: u64,
    /// Times the decision thread found the queue full and waited.
    pub blocked: u64,
    /// Total time it waited, ns.
    pub blocked_ns: u64,
}

/// The decision thread's end of the logger.
pub struct Logger {
    tx: Option<SyncSender<Entry>>,
    /// Entries the logger thread has written (its progress, for [`Logger::backlog`]).
    done: Arc<AtomicU64>,
    handle: Option<JoinHandle<Result<u64>>>,
    stats: LogStats,
    capacity: usize,
}

impl std::fmt::Debug for Logger {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Logger").field("capacity", &self.capacity).field("stats", &self.stats).finish()
    }
}

impl Logger {
    /// Starts the logger thread on `writer` (whose records so far, e.g. the
    /// config, the caller has written and flushed).
    ///
    /// # Errors
    /// [`Error::Io`] when the thread cannot be started.
    pub fn spawn(writer: LogWriter, opts: LoggerOptions) -> Result<Self> {
        let capacity = opts.capacity.max(1);
        let (tx, rx) = sync_channel::<Entry>(capacity);
        let done = Arc::new(AtomicU64::new(0));
        let progress = done.clone();
        let handle = std::thread::Builder::new()
            .name("ob-logger".into())
            .spawn(move || run(writer, &rx, &opts, &progress))
            .map_err(|source| Error::Io { file: "(logger thread)".into(), source })?;
        Ok(Self { tx: Some(tx), done, handle: Some(handle), stats: LogStats::default(), capacity })
    }

    /// Hands one entry to the logger thread; waits (counted) while the queue is full.
    ///
    /// # Errors
    /// The logger thread's error (I/O, MCAP) when it has stopped.
    pub fn send(&mut self, entry: Entry) -> Result<()> {
        let Some(tx) = &self.tx else {
            return Err(Error::Mcap { file: "(logger)".into(), message: "the log is already finished".into() });
        };
        let sent = match tx.try_send(entry) {
            Ok(()) => true,
            Err(TrySendError::Full(entry)) => {
                self.stats.blocked += 1;
                let t0 = Instant::now();
                let r = tx.send(entry).is_ok();
                self.stats.blocked_ns += t0.elapsed().as_nanos() as u64;
                r
            }
            Err(TrySendError::Disconnected(_)) => false,
        };
        if sent {
            self.stats.entries += 1;
            return Ok(());
        }
        // The thread has stopped: report why.
        Err(self
            .join()
            .err()
            .unwrap_or_else(|| Error::Mcap { file: "(logger)".into(), message: "the logger thread stopped".into() }))
    }

    /// Counts so far (`written` is set by [`Logger::finish`]).
    pub fn stats(&self) -> LogStats {
        self.stats
    }

    /// Entries handed over that the logger thread has not finished writing
    /// (the queue's depth, plus the one being written).
    pub fn backlog(&self) -> u64 {
        self.stats.entries.saturating_sub(self.done.load(Ordering::Relaxed))
    }

    /// Queue capacity, entries.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    fn join(&mut self) -> Result<()> {
        self.tx = None;
        let Some(h) = self.handle.take() else { return Ok(()) };
        let written = h
            .join()
            .map_err(|_| Error::Mcap { file: "(logger)".into(), message: "the logger thread panicked".into() })??;
        self.stats.written = written;
        Ok(())
    }

    /// Closes the queue and waits for the thread to write every queued entry,
    /// the summary and the footer.
    ///
    /// # Errors
    /// The logger thread's first error.
    pub fn finish(&mut self) -> Result<LogStats> {
        self.join()?;
        Ok(self.stats)
    }
}

impl Drop for Logger {
    fn drop(&mut self) {
        // A session dropped without finish (an error path) still finishes its file.
        let _ = self.join();
    }
}

fn run(mut w: LogWriter, rx: &Receiver<Entry>, opts: &LoggerOptions, done: &AtomicU64) -> Result<u64> {
    let r = serve(&mut w, rx, opts, done);
    if r.is_err() {
        // Keep what was written readable before reporting the error.
        let _ = w.finish();
    }
    r?;
    w.finish()?;
    Ok(w.written())
}

fn serve(w: &mut LogWriter, rx: &Receiver<Entry>, opts: &LoggerOptions, done: &AtomicU64) -> Result<()> {
    let mut buf = Vec::with_capacity(4096);
    loop {
        let entry = if w.pending() > 0 {
            match rx.recv_timeout(opts.flush_idle) {
                Ok(e) => e,
                Err(RecvTimeoutError::Timeout) => {
                    w.flush()?;
                    continue;
                }
                Err(RecvTimeoutError::Disconnected) => return Ok(()),
            }
        } else {
            match rx.recv() {
                Ok(e) => e,
                Err(_) => return Ok(()),
            }
        };
        if !opts.test_write_delay.is_zero() {
            std::thread::sleep(opts.test_write_delay);
        }
        entry.records(&mut buf, &mut |c, data| w.write_raw(c, data))?;
        done.fetch_add(1, Ordering::Relaxed);
    }
}
