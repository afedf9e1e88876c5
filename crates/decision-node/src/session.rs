//! One node session without the transport: the engine plus the log,
//! processing inputs in arrival order exactly as the serving loop does
//! (per latent: score on `node.threads` threads, decide, publish, hand the
//! entry to the logger; per feedback: the ACI step or the reject, publish a
//! reject, hand the entry to the logger). The serving loop
//! ([`crate::ipc::serve`]), the benchmark, `replay` and the tests all drive
//! this one type, so what they log (or, for replay, compare) is what the node
//! logs.

use crate::bundle::Bundle;
use crate::clock::monotonic_ns;
use crate::config::NodeConfig;
use crate::decide::{Engine, FeedbackOutcome, Workspace};
use crate::error::Result;
use crate::log::{Channel, LogWriter};
use crate::logger::{Entry, LogStats, Logger, LoggerOptions};
use crate::msg::{DecisionMsg, FeedbackMsg, LatentMsg};
use crate::record::DecisionTiming;

/// Where a session's entries go.
#[derive(Debug)]
enum Sink {
    /// The logger thread writing the MCAP log.
    Log(Logger),
    /// Kept in memory (replay compares them with a log).
    Collect(Vec<Entry>),
}

/// The engine and its log.
#[derive(Debug)]
pub struct Session {
    /// The decision logic and state.
    pub engine: Engine,
    sink: Sink,
    ws: Workspace,
    /// Keep per-decision latencies.
    pub collect: bool,
    /// Receive-to-publish per decision, ns (when `collect`).
    pub recv_to_publish_ns: Vec<u64>,
    /// Receive-to-logged per decision, ns (when `collect`): until the
    /// decision's entry is in the logger's queue.
    pub recv_to_logged_ns: Vec<u64>,
}

impl Session {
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
        Ok(Self::with_sink(engine, Sink::Log(Logger::spawn(log, opts)?)))
    }

    /// A session on `engine` that keeps its entries in memory instead of
    /// logging them ([`Session::take_entries`]); `replay` drives it.
    pub fn collecting(engine: Engine) -> Self {
        Self::with_sink(engine, Sink::Collect(Vec::new()))
    }

    fn with_sink(engine: Engine, sink: Sink) -> Self {
        Self {
            engine,
            sink,
            ws: Workspace::default(),
            collect: false,
            recv_to_publish_ns: Vec::new(),
            recv_to_logged_ns: Vec::new(),
        }
    }

    /// The entries kept so far (a [`Session::collecting`] session; empty otherwise).
    pub fn take_entries(&mut self) -> Vec<Entry> {
        match &mut self.sink {
            Sink::Collect(v) => std::mem::take(v),
            Sink::Log(_) => Vec::new(),
        }
    }

    fn send(&mut self, entry: Entry) -> Result<()> {
        match &mut self.sink {
            Sink::Log(l) => l.send(entry),
            Sink::Collect(v) => {
                v.push(entry);
                Ok(())
            }
        }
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
        match &self.sink {
            Sink::Log(l) => l.stats(),
            Sink::Collect(v) => LogStats { entries: v.len() as u64, ..LogStats::default() },
        }
    }

    /// Entries the logger thread has not finished writing (0 for a collecting session).
    pub fn log_backlog(&self) -> u64 {
        match &self.sink {
            Sink::Log(l) => l.backlog(),
            Sink::Collect(_) => 0,
        }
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
        }
        Ok(())
    }

    /// Finishes the log: every queued entry written, then the summary and
    /// footer. Returns the logger's counts.
    ///
    /// # Errors
    /// The logger's first error (I/O, MCAP).
    pub fn finish(&mut self) -> Result<LogStats> {
        match &mut self.sink {
            Sink::Log(l) => l.finish(),
            Sink::Collect(_) => Ok(self.log_stats()),
        }
    }
}
