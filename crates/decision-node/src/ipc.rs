//! The iceoryx2 side: services, the serving loop of `decision-node run`.
//!
//! Services (docs/messages.md, "Services"): `ob/<prefix>/latent` (LatentMsg in),
//! `ob/<prefix>/decision` (DecisionMsg out), `ob/<prefix>/feedback`
//! (FeedbackMsg in), each with an event companion `<service>/event` whose
//! notifier the publisher fires after every send. The node sleeps on a WaitSet
//! attached to the two input listeners (or busy-polls with `node.spin`).
//! Everyone opens the services with the QoS of [`Qos`], so that whichever
//! process comes first creates them compatibly (the Python twins in
//! `obsim.msg` use the same numbers).
//!
//! Delivery (docs/messages.md): no service overflows (safe overflow off), so a
//! full subscriber buffer refuses a sample instead of silently overwriting
//! its oldest one. The node's decision publisher never waits for a client
//! (`DiscardData`): a DecisionMsg that a subscriber's full buffer refuses is
//! counted (subscribers minus recipients of the send) and logged on
//! `/ob/delivery`, and the client sees a gap in the seqs it sent. Clients
//! retry a refused latent or feedback until the node has room, for a bounded
//! time ([`client_publisher`]), so inputs are not lost either.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use std::cell::RefCell;

use iceoryx2::port::backpressure_strategy::BackpressureStrategy;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use serde::Serialize;

use crate::bundle::Bundle;
use crate::clock::monotonic_ns;
use crate::config::NodeConfig;
use crate::decide::Counts;
use crate::error::{Error, Result};
use crate::log::Channel;
use crate::msg::{DecisionMsg, FeedbackMsg, LatentMsg, Verdict};
use crate::session::Session;

/// QoS every participant uses for the three pub/sub services and their events.
#[derive(Debug, Clone, Copy)]
pub struct Qos {
    /// Subscriber buffer: the service's largest subscriber buffer and the
    /// node's own subscriber buffer (a full buffer refuses new samples).
    pub buffer: usize,
    /// iceoryx2 safe overflow (a full buffer overwrites its oldest sample):
    /// off on every service, so that nothing is lost without a count.
    pub safe_overflow: bool,
    /// Publishers per service.
    pub max_publishers: usize,
    /// Subscribers per service.
    pub max_subscribers: usize,
    /// Nodes per service.
    pub max_nodes: usize,
    /// Notifiers per event service.
    pub max_notifiers: usize,
    /// Listeners per event service.
    pub max_listeners: usize,
}

impl Qos {
    /// The QoS with a given buffer (the other numbers are fixed).
    pub fn with_buffer(buffer: usize) -> Self {
        Self {
            buffer,
            safe_overflow: false,
            max_publishers: 8,
            max_subscribers: 8,
            max_nodes: 32,
            max_notifiers: 16,
            max_listeners: 8,
        }
    }
}

/// `ob/<prefix>/<leaf>`.
pub fn service_name(prefix: &str, leaf: &str) -> String {
    format!("ob/{prefix}/{leaf}")
}

fn ipc_err(what: &str, e: impl std::fmt::Debug) -> Error {
    Error::Ipc(format!("{what}: {e:?}"))
}

type PubSub<T> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;
type Events = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

/// Opens (or creates) a pub/sub service and its event companion with [`Qos`].
///
/// # Errors
/// [`Error::Ipc`] (e.g. incompatible types or QoS).
pub fn open_service<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    qos: Qos,
) -> Result<(PubSub<T>, Events)> {
    let svc_name: ServiceName = name.try_into().map_err(|e| ipc_err(name, e))?;
    let svc = node
        .service_builder(&svc_name)
        .publish_subscribe::<T>()
        .subscriber_max_buffer_size(qos.buffer)
        .enable_safe_overflow(qos.safe_overflow)
        .history_size(0)
        .max_publishers(qos.max_publishers)
        .max_subscribers(qos.max_subscribers)
        .max_nodes(qos.max_nodes)
        .open_or_create()
        .map_err(|e| ipc_err(name, e))?;
    let ev_name_s = format!("{name}/event");
    let ev_name: ServiceName = ev_name_s.as_str().try_into().map_err(|e| ipc_err(&ev_name_s, e))?;
    let ev = node
        .service_builder(&ev_name)
        .event()
        .max_notifiers(qos.max_notifiers)
        .max_listeners(qos.max_listeners)
        .max_nodes(qos.max_nodes)
        .open_or_create()
        .map_err(|e| ipc_err(&ev_name_s, e))?;
    Ok((svc, ev))
}

/// A client's publisher (latent or feedback): a send that the node's full
/// subscriber buffer refuses is retried until it is delivered or `timeout`
/// has passed, and then fails with `SendError::UnableToDeliver` (a dead or
/// stuck node does not hang the client). The Python twin is
/// `obsim.msg.Services.send_latent`.
///
/// # Errors
/// [`Error::Ipc`].
pub fn client_publisher<T: std::fmt::Debug + ZeroCopySend + 'static>(
    svc: &PubSub<T>,
    timeout: Duration,
) -> Result<Publisher<ipc::Service, T, ()>> {
    svc.publisher_builder()
        .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
        .set_backpressure_handler(move |info: &BackpressureInfo| {
            if info.elapsed_time > timeout { BackpressureAction::DiscardDataAndFail } else { BackpressureAction::Retry }
        })
        .create()
        .map_err(|e| ipc_err("client publisher", e))
}

/// Delivery counts of the node's serving loop (`/ob/delivery`, the closing line).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct DeliveryCounts {
    /// DecisionMsgs published (answers to latents and to rejected feedback).
    pub published: u64,
    /// (subscriber, message) pairs a full subscriber buffer refused.
    pub undelivered: u64,
    /// LatentMsgs taken from the latent service.
    pub latents_received: u64,
    /// FeedbackMsgs taken from the feedback service.
    pub feedback_received: u64,
}

/// `/ob/delivery`: a published DecisionMsg that one or more subscribers did
/// not receive because their buffer was full (kind `undelivered`), or the
/// node's closing delivery counts (kind `totals`). Run-varying: replay skips
/// this channel.
#[derive(Debug, Clone, PartialEq, Serialize, schemars::JsonSchema)]
pub struct DeliveryRecord {
    /// `undelivered` (one published message some subscriber did not get) or
    /// `totals` (the counts when the node stops).
    #[schemars(extend("enum" = ["undelivered", "totals"]))]
    pub kind: &'static str,
    /// `latent` or `feedback`: what the undelivered message answered.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schemars(extend("enum" = ["latent", "feedback"]))]
    pub answer_to: Option<&'static str>,
    /// Its `seq`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seq: Option<u64>,
    /// Its `scene_id`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scene_id: Option<u64>,
    /// Its verdict.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub verdict: Option<u32>,
    /// Its reject code.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reject_code: Option<u32>,
    /// Subscribers that did not receive it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub undelivered: Option<u64>,
    /// DecisionMsgs published so far.
    pub published: u64,
    /// (subscriber, message) pairs not delivered so far.
    pub undelivered_total: u64,
    /// LatentMsgs received so far (`totals` only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub latents_received: Option<u64>,
    /// FeedbackMsgs received so far (`totals` only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub feedback_received: Option<u64>,
    /// Times the decision thread found the log queue full and waited (`totals` only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub log_queue_blocked: Option<u64>,
    /// Log queue capacity, entries (`totals` only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub log_queue: Option<u64>,
}

impl DeliveryRecord {
    fn undelivered(msg: &DecisionMsg, missed: u64, counts: &DeliveryCounts) -> Self {
        let feedback = msg.verdict == Verdict::Rejected as u32 && msg.reject_code >= 100;
        Self {
            kind: "undelivered",
            answer_to: Some(if feedback { "feedback" } else { "latent" }),
            seq: Some(msg.seq),
            scene_id: Some(msg.scene_id),
            verdict: Some(msg.verdict),
            reject_code: Some(msg.reject_code),
            undelivered: Some(missed),
            published: counts.published,
            undelivered_total: counts.undelivered,
            latents_received: None,
            feedback_received: None,
            log_queue_blocked: None,
            log_queue: None,
        }
    }

    fn totals(counts: &DeliveryCounts, queue: &crate::logger::LogStats, capacity: usize) -> Self {
        Self {
            kind: "totals",
            answer_to: None,
            seq: None,
            scene_id: None,
            verdict: None,
            reject_code: None,
            undelivered: None,
            published: counts.published,
            undelivered_total: counts.undelivered,
            latents_received: Some(counts.latents_received),
            feedback_received: Some(counts.feedback_received),
            log_queue_blocked: Some(queue.blocked),
            log_queue: Some(capacity as u64),
        }
    }
}

/// Options of [`serve`] beyond the config.
#[derive(Debug, Default, Clone)]
pub struct ServeOptions {
    /// Stop when set (checked at least every 50 ms).
    pub stop: Option<Arc<AtomicBool>>,
    /// Print the ready line and the closing counts.
    pub announce: bool,
    /// Keep per-decision latencies in the summary.
    pub collect_latencies: bool,
}

/// What a finished [`serve`] reports.
#[derive(Debug, Clone, Default)]
pub struct ServeSummary {
    /// Verdict and reject counts.
    pub counts: Counts,
    /// Receive-to-publish per decision, ns (when collected).
    pub recv_to_publish_ns: Vec<u64>,
    /// Receive-to-logged (published, its log entry in the logger's queue) per decision, ns.
    pub recv_to_logged_ns: Vec<u64>,
    /// Messages written to the log.
    pub logged: u64,
    /// Times the decision thread found the log queue full and waited
    /// (`node.log_queue`; nothing is dropped).
    pub log_queue_blocked: u64,
    /// Total time it waited, ns.
    pub log_queue_blocked_ns: u64,
    /// Published, undelivered and received counts.
    pub delivery: DeliveryCounts,
    /// Why the loop ended.
    pub stopped_by: String,
}

struct Ports {
    latent_sub: Subscriber<ipc::Service, LatentMsg, ()>,
    latent_listener: Listener<ipc::Service>,
    feedback_sub: Subscriber<ipc::Service, FeedbackMsg, ()>,
    feedback_listener: Listener<ipc::Service>,
    decision_pub: Publisher<ipc::Service, DecisionMsg, ()>,
    decision_notifier: Notifier<ipc::Service>,
}

/// Runs the node until SIGTERM/SIGINT (or the stop flag), then finishes the log.
///
/// # Errors
/// [`Error::Ipc`] when a service cannot be opened, [`Error::Mcap`]/[`Error::Io`]
/// for the log.
pub fn serve(bundle: &Bundle, cfg: NodeConfig, opts: ServeOptions) -> Result<ServeSummary> {
    let node = NodeBuilder::new().create::<ipc::Service>().map_err(|e| ipc_err("create node", e))?;
    // Installs iceoryx2's SIGINT/SIGTERM handlers before anything can arrive.
    let _ = node.wait(Duration::ZERO);
    let qos = Qos::with_buffer(cfg.node.buffer);
    let prefix = &cfg.node.prefix;
    let (latent_svc, latent_ev) = open_service::<LatentMsg>(&node, &service_name(prefix, "latent"), qos)?;
    let (feedback_svc, feedback_ev) = open_service::<FeedbackMsg>(&node, &service_name(prefix, "feedback"), qos)?;
    let (decision_svc, decision_ev) = open_service::<DecisionMsg>(&node, &service_name(prefix, "decision"), qos)?;
    let ports = Ports {
        latent_sub: latent_svc.subscriber_builder().create().map_err(|e| ipc_err("latent subscriber", e))?,
        latent_listener: latent_ev.listener_builder().create().map_err(|e| ipc_err("latent listener", e))?,
        feedback_sub: feedback_svc.subscriber_builder().create().map_err(|e| ipc_err("feedback subscriber", e))?,
        feedback_listener: feedback_ev.listener_builder().create().map_err(|e| ipc_err("feedback listener", e))?,
        // Never wait for a client: a full subscriber buffer refuses the sample (counted below).
        decision_pub: decision_svc
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| ipc_err("decision publisher", e))?,
        decision_notifier: decision_ev.notifier_builder().create().map_err(|e| ipc_err("decision notifier", e))?,
    };
    let mut session = Session::create(bundle, cfg.clone())?;
    session.collect = opts.collect_latencies;
    let mut batch: Vec<(LatentMsg, u64)> = Vec::with_capacity(cfg.node.buffer);
    // Delivery counts and the undelivered messages not yet logged.
    let delivery = RefCell::new((DeliveryCounts::default(), Vec::<DeliveryRecord>::new()));
    let publish = |msg: DecisionMsg| -> Result<()> {
        let sample = ports.decision_pub.loan_uninit().map_err(|e| ipc_err("loan decision", e))?;
        let recipients = sample.write_payload(msg).send().map_err(|e| ipc_err("send decision", e))?;
        ports.decision_notifier.notify().map_err(|e| ipc_err("notify decision", e))?;
        // Every subscriber of the service is connected to this publisher by
        // the send; the ones not among the recipients had a full buffer.
        let subscribers = decision_svc.dynamic_config().number_of_subscribers();
        let mut d = delivery.borrow_mut();
        let (counts, records) = &mut *d;
        counts.published += 1;
        if recipients < subscribers {
            let missed = (subscribers - recipients) as u64;
            counts.undelivered += missed;
            let rec = DeliveryRecord::undelivered(&msg, missed, counts);
            records.push(rec);
        }
        Ok(())
    };
    let log_delivery = |session: &mut Session| -> Result<()> {
        let records = std::mem::take(&mut delivery.borrow_mut().1);
        for rec in &records {
            session.record(Channel::Delivery, rec)?;
        }
        Ok(())
    };
    let mut process = |session: &mut Session| -> Result<usize> {
        let mut publish = publish;
        let mut handled = 0;
        while let Some(sample) = ports.feedback_sub.receive().map_err(|e| ipc_err("receive feedback", e))? {
            let f = *sample.payload();
            drop(sample);
            delivery.borrow_mut().0.feedback_received += 1;
            session.feedback(&f, monotonic_ns(), &mut publish)?;
            log_delivery(session)?;
            handled += 1;
        }
        batch.clear();
        while let Some(sample) = ports.latent_sub.receive().map_err(|e| ipc_err("receive latent", e))? {
            let m = *sample.payload();
            drop(sample);
            batch.push((m, monotonic_ns()));
        }
        if !batch.is_empty() {
            delivery.borrow_mut().0.latents_received += batch.len() as u64;
            session.latents(&batch, &mut publish)?;
            log_delivery(session)?;
            handled += batch.len();
        }
        Ok(handled)
    };
    if opts.announce {
        println!(
            "decision-node ready prefix={} log={} spin={} threads={}",
            prefix,
            cfg.node.log.display(),
            cfg.node.spin,
            cfg.node.threads
        );
        use std::io::Write;
        let _ = std::io::stdout().flush();
    }
    // The logger thread flushes after node.flush_idle_ms without input (crate::logger).
    let stop_requested = || opts.stop.as_ref().is_some_and(|s| s.load(Ordering::Relaxed));
    let mut last_cleanup = Instant::now();
    let result: Result<String> = (|| {
        if cfg.node.spin {
            let mut idle_loops: u64 = 0;
            loop {
                if process(&mut session)? > 0 {
                    idle_loops = 0;
                    continue;
                }
                idle_loops += 1;
                if idle_loops.is_multiple_of(1024) {
                    if let Err(e) = node.wait(Duration::ZERO) {
                        return Ok(format!("{e:?}"));
                    }
                    if stop_requested() {
                        return Ok("stop flag".into());
                    }
                    if last_cleanup.elapsed() > Duration::from_secs(5) {
                        let _ = node.try_cleanup_dead_nodes();
                        last_cleanup = Instant::now();
                    }
                }
                std::hint::spin_loop();
            }
        }
        let waitset = WaitSetBuilder::new().create::<ipc::Service>().map_err(|e| ipc_err("waitset", e))?;
        let _g1 = waitset.attach_notification(&ports.latent_listener).map_err(|e| ipc_err("attach latent", e))?;
        let _g2 = waitset.attach_notification(&ports.feedback_listener).map_err(|e| ipc_err("attach feedback", e))?;
        loop {
            // Messages that arrived before the listeners were attached, or
            // whose notification was coalesced, are drained here as well.
            let _ = ports.latent_listener.try_wait(|_| {});
            let _ = ports.feedback_listener.try_wait(|_| {});
            process(&mut session)?;
            if stop_requested() {
                return Ok("stop flag".into());
            }
            let timeout = if opts.stop.is_some() { Duration::from_millis(50) } else { Duration::from_secs(5) };
            let r = waitset
                .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
                .map_err(|e| ipc_err("waitset wait", e))?;
            match r {
                // iceoryx2 reports SIGTERM/SIGINT as a termination request when its
                // handler saw it first, or as an interrupted wait (EINTR) when the
                // signal arrived during it: both stop the node.
                WaitSetRunResult::TerminationRequest => return Ok("SIGTERM/SIGINT".into()),
                WaitSetRunResult::Interrupt => return Ok("SIGTERM/SIGINT, wait interrupted".into()),
                WaitSetRunResult::StopRequest | WaitSetRunResult::AllEventsHandled => {}
            }
            if last_cleanup.elapsed() > Duration::from_secs(5) {
                let _ = node.try_cleanup_dead_nodes();
                last_cleanup = Instant::now();
            }
        }
    })();
    let stopped_by = match result {
        Ok(s) => s,
        Err(e) => {
            // Keep what was logged readable before reporting the error.
            let _ = session.finish();
            return Err(e);
        }
    };
    let delivery = delivery.into_inner().0;
    let queue = session.log_stats();
    session.record(Channel::Delivery, &DeliveryRecord::totals(&delivery, &queue, cfg.node.log_queue))?;
    let log = session.finish()?;
    let summary = ServeSummary {
        counts: session.engine.counts().clone(),
        recv_to_publish_ns: std::mem::take(&mut session.recv_to_publish_ns),
        recv_to_logged_ns: std::mem::take(&mut session.recv_to_logged_ns),
        logged: log.written,
        log_queue_blocked: log.blocked,
        log_queue_blocked_ns: log.blocked_ns,
        delivery,
        stopped_by,
    };
    if opts.announce {
        let c = &summary.counts;
        let d = &summary.delivery;
        eprintln!(
            "decision-node stopped ({}): act {} abstain {} sense {} rejected {} (rejects total {}), feedback {}, \
             received latents {} feedback {}, published {} undelivered {}, logged {} messages to {} \
             (log queue full {} times, {:.3} ms waited)",
            summary.stopped_by,
            c.verdicts[0],
            c.verdicts[1],
            c.verdicts[2],
            c.verdicts[3],
            c.rejects_total,
            c.feedback,
            d.latents_received,
            d.feedback_received,
            d.published,
            d.undelivered,
            summary.logged,
            cfg.node.log.display(),
            summary.log_queue_blocked,
            summary.log_queue_blocked_ns as f64 / 1e6
        );
    }
    Ok(summary)
}
