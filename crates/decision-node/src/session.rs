//! One node session without the transport: the engine plus its output,
//! processing inputs in arrival order exactly as the serving loop does
//! (per latent: score on `node.threads` threads, decide, publish, hand the
//! entry to the sink; per feedback: the ACI step or the reject, publish a
//! reject, hand the entry to the sink). Generic over its input ([`Input`]:
//! from iceoryx2, a log, or a synthetic stream) and its output (the
//! `publish` callback: iceoryx2 or nothing; the [`Sink`]: the logger thread
//! or memory). The serving loop ([`crate::ipc::serve`]), the benchmark,
//! `replay` and the tests all drive this one type, so what they log (or, for
//! replay, compare) is what the node logs. It imports nothing of the
//! transport (`ipc` imports it).

use crate::bundle::Bundle;
use crate::clock::monotonic_ns;
use crate::config::NodeConfig;
use crate::decide::{Engine, FeedbackOutcome, Workspace};
use crate::error::Result;
use crate::log::{Channel, LogWriter};
use crate::logger::{Entry, LogStats, Logger, LoggerOptions};
use crate::msg::{DecisionMsg, FeedbackMsg, LatentMsg};
use crate::record::DecisionTiming;

/// Where a session's entries go (its output besides the published
/// messages): the logger thread writing the MCAP log ([`Logger`]), or memory
/// ([`Collect`], which `replay` compares with a log).
pub trait Sink {
    /// Hands over one entry.
    ///
    /// # Errors
    /// The sink's error (the logger thread's I/O or MCAP error).
    fn send(&mut self, entry: Entry) -> Result<()>;
    /// Counts so far.
    fn stats(&self) -> LogStats;
    /// Entries handed over and not yet written.
    fn backlog(&self) -> u64;
    /// Writes everything handed over and closes the sink.
    ///
    /// # Errors
    /// The sink's first error.
    fn finish(&mut self) -> Result<LogStats>;
}

impl Sink for Logger {
    fn send(&mut self, entry: Entry) -> Result<()> {
        Logger::send(self, entry)
    }
    fn stats(&self) -> LogStats {
        Logger::stats(self)
    }
    fn backlog(&self) -> u64 {
        Logger::backlog(self)
    }
    fn finish(&mut self) -> Result<LogStats> {
        Logger::finish(self)
    }
}

/// A sink that keeps the entries in memory ([`Session::take_entries`]).
#[derive(Debug, Default)]
pub struct Collect(pub Vec<Entry>);

impl Sink for Collect {
    fn send(&mut self, entry: Entry) -> Result<()> {
        self.0.push(entry);
        Ok(())
    }
    fn stats(&self) -> LogStats {
        LogStats { entries: self.0.len() as u64, ..LogStats::default() }
    }
    fn backlog(&self) -> u64 {
        0
    }
    fn finish(&mut self) -> Result<LogStats> {
        Ok(self.stats())
    }
}

/// One input of a session, with its receive time (CLOCK_MONOTONIC ns): what
/// the serving loop takes from iceoryx2, `replay` from a log and the
/// benchmark from its synthetic stream.
#[derive(Debug, Clone, Copy)]
#[allow(clippy::large_enum_variant)] // a LatentMsg inline, like the log queue's entries
pub enum Input {
    /// A latent.
    Latent(LatentMsg, u64),
    /// A feedback message.
    Feedback(FeedbackMsg, u64),
}

/// The engine and its output: the published messages (a `publish` callback
/// per call) and the entries handed to its [`Sink`].
#[derive(Debug)]
pub struct Session<S: Sink = Logger> {
    /// The decision logic and state.
    pub engine: Engine,
    sink: S,
    ws: Workspace,
    /// Keep per-decision latencies.
    pub collect: bool,
    /// Receive-to-publish per decision, ns (when `collect`).
    pub recv_to_publish_ns: Vec<u64>,
    /// Receive-to-logged per decision, ns (when `collect`): until the
    /// decision's entry is in the logger's queue.
    pub recv_to_logged_ns: Vec<u64>,
}

impl Session<Logger> {
    /// A fresh engine, the log at `cfg.node.log` created, the config record
    /// written and flushed, the logger thread started.
    ///
    /// # Errors
    /// Engine, I/O or MCAP errors.
    pub fn create(bundle: &Bundle, cfg: NodeConfig) -> Result<Self> {
        let opts = LoggerOptions::of(&cfg);
        Self::create_with(bundle, cfg, opts)
    }

    /// [`Session::create`] with explicit logger settings (the tests' slow logger).
    ///
    /// # Errors
    /// As [`Session::create`].
    pub fn create_with(bundle: &Bundle, cfg: NodeConfig, opts: LoggerOptions) -> Result<Self> {
        let tau_u_source = cfg.clone().resolve(bundle)?;
        let engine = Engine::new(bundle, cfg)?;
        // The resolved config (`decision.tau_u` a number).
        let cfg = engine.config();
        let mut log = LogWriter::create(&cfg.node.log, cfg.node.flush_every)?;
        log.write(Channel::Config, &crate::record::config_record(bundle, cfg, tau_u_source))?;
        log.flush()?;
        Ok(Self::with_sink(engine, Logger::spawn(log, opts)?))
    }
}

impl Session<Collect> {
    /// A session on `engine` that keeps its entries in memory instead of
    /// logging them ([`Session::take_entries`]); `replay` drives it.
    pub fn collecting(engine: Engine) -> Self {
        Self::with_sink(engine, Collect::default())
    }

    /// The entries kept so far.
    pub fn take_entries(&mut self) -> Vec<Entry> {
        std::mem::take(&mut self.sink.0)
    }
}

impl<S: Sink> Session<S> {
    /// A session on `engine` handing its entries to `sink`.
    pub fn with_sink(engine: Engine, sink: S) -> Self {
        Self {
            engine,
            sink,
            ws: Workspace::default(),
            collect: false,
            recv_to_publish_ns: Vec::new(),
            recv_to_logged_ns: Vec::new(),
        }
    }

    fn send(&mut self, entry: Entry) -> Result<()> {
        self.sink.send(entry)
    }

    /// Logs a record of its own (`/ob/delivery`).
    ///
    /// # Errors
    /// The logger's error.
    pub fn record<T: serde::Serialize>(&mut self, channel: Channel, rec: &T) -> Result<()> {
        let v = serde_json::to_value(rec)
            .map_err(|e| crate::error::Error::Mcap { file: "(log record)".into(), message: e.to_string() })?;
        self.send(Entry::Record(channel, v))
    }

    /// Logger counts so far: entries handed over, and how often (and how
    /// long) the decision thread waited for room in the queue.
    pub fn log_stats(&self) -> LogStats {
        self.sink.stats()
    }

    /// Entries the logger thread has not finished writing (0 for a collecting session).
    pub fn log_backlog(&self) -> u64 {
        self.sink.backlog()
    }

    /// One feedback message; a reject is published as a verdict-3 decision.
    ///
    /// # Errors
    /// Log or publish errors.
    pub fn feedback(
        &mut self,
        f: &FeedbackMsg,
        recv_ns: u64,
        publish: &mut dyn FnMut(DecisionMsg) -> Result<()>,
    ) -> Result<()> {
        let out = self.engine.on_feedback(f);
        let published = match &out {
            FeedbackOutcome::Rejected(msg, _) => publish(*msg),
            FeedbackOutcome::Applied(..) => Ok(()),
        };
        self.send(Entry::Feedback { input: *f, recv_ns, out })?;
        published
    }

    /// Latents (with their receive times), decided in order, each scored on
    /// the configured threads.
    ///
    /// # Errors
    /// Log or publish errors.
    pub fn latents(
        &mut self,
        batch: &[(LatentMsg, u64)],
        publish: &mut dyn FnMut(DecisionMsg) -> Result<()>,
    ) -> Result<()> {
        for (m, recv_ns) in batch {
            let s = self.engine.score(m, &mut self.ws);
            let mut out = self.engine.decide(m, s);
            let published = publish(out.msg);
            let publish_ns = monotonic_ns();
            out.record.timing =
                DecisionTiming { recv_ns: *recv_ns, publish_ns, latency_ns: publish_ns.saturating_sub(*recv_ns) };
            let latency_ns = out.record.timing.latency_ns;
            self.send(Entry::Latent { input: *m, recv_ns: *recv_ns, out })?;
            published?;
            if self.collect {
                self.recv_to_publish_ns.push(latency_ns);
                self.recv_to_logged_ns.push(monotonic_ns().saturating_sub(*recv_ns));
            }
            // The decision is out: draw the next seq's normals before waiting (crate::score).
            self.engine.prepare(m.seq.wrapping_add(1), &mut self.ws);
        }
        Ok(())
    }

    /// One input, as the serving loop handles it: a latent decided (and
    /// published, logged), or a feedback applied or rejected.
    ///
    /// # Errors
    /// Log or publish errors.
    pub fn input(&mut self, input: &Input, publish: &mut dyn FnMut(DecisionMsg) -> Result<()>) -> Result<()> {
        match input {
            Input::Latent(m, recv_ns) => self.latents(&[(*m, *recv_ns)], publish),
            Input::Feedback(f, recv_ns) => self.feedback(f, *recv_ns, publish),
        }
    }

    /// Finishes the log: every queued entry written, then the summary and
    /// footer. Returns the logger's counts.
    ///
    /// # Errors
    /// The logger's first error (I/O, MCAP).
    pub fn finish(&mut self) -> Result<LogStats> {
        self.sink.finish()
    }
}
