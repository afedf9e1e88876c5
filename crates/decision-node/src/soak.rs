//! `decision-node soak`: the node under hours of realistic traffic (issue 18,
//! docs/hardening.md).
//!
//! The soak starts `decision-node run` as a child process (the real node,
//! logging to MCAP) and drives it from this process over iceoryx2 at a fixed
//! rate of latents (open loop: one latent every 1/rate s whatever the answers),
//! with a realistic mix: new scenes all the time (scene ids keep growing, far
//! past `node.decision_memory`), candidates from the message or from rho, a
//! `SENSE_RESPONSE` latent after every sense verdict, feedback for most acted
//! decisions, some of it `PROBE` feedback after which the scene gets another
//! latent (the persisted-latent path), malformed latents and feedback at a few
//! percent (every reject class in turn). It samples the node's RSS (`VmRSS`)
//! and the log's size every few seconds, keeps per-minute round-trip
//! percentiles and counts, stops the node with SIGTERM, then streams the log
//! to check that every latent sent has its decision logged and to take the
//! node's own receive-to-publish percentiles per minute. The report is one
//! JSON object with the acceptance checks of the issue: node exited 0 and
//! never died, RSS growth from the end of warm-up to the end below 5 %, every
//! decision logged and none undelivered, p99 of each minute within 1.5x of
//! the first minute's.

use std::collections::{BTreeMap, VecDeque};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use serde::Deserialize;
use serde_json::{Value, json};

use crate::bench::synthetic_latent;
use crate::clock::monotonic_ns;
use crate::config::NodeConfig;
use crate::error::{Error, Result};
use crate::ipc::{Qos, open_service, service_name};
use crate::log::{TOPIC_DECISION, TOPIC_DELIVERY, TOPIC_LATENT, visit_log};
use crate::msg::{
    DecisionMsg, FEEDBACK_FLAG_PROBE, FeedbackMsg, LATENT_FLAG_SENSE_RESPONSE, LatentMsg, RejectCode, Verdict,
};
use crate::record::DecisionTiming;
use crate::replay::latency_summary;

/// What the soak does.
#[derive(Debug, Clone)]
pub struct SoakOptions {
    /// The `decision-node` binary to start (`run`).
    pub node_bin: PathBuf,
    /// The bundle folder.
    pub bundle: PathBuf,
    /// The node config (its prefix and log are replaced).
    pub config: NodeConfig,
    /// How long to send, seconds.
    pub seconds: f64,
    /// Latents per second (each answered by one decision).
    pub rate: f64,
    /// The node's MCAP log.
    pub log: PathBuf,
    /// Fraction of malformed latents (and of malformed feedback).
    pub malformed: f64,
    /// Fraction of acted decisions that get feedback.
    pub feedback: f64,
    /// Fraction of that feedback sent as `PROBE` feedback.
    pub probe: f64,
    /// Seed of the traffic mix.
    pub seed: u64,
    /// RSS and log-size sampling period.
    pub sample_every: Duration,
    /// Print one progress line per minute on stderr.
    pub progress: bool,
}

fn ipc_err(what: &str, e: impl std::fmt::Debug) -> Error {
    Error::Ipc(format!("{what}: {e:?}"))
}

fn io_err(file: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io { file: file.to_path_buf(), source }
}

/// `VmRSS` and `VmHWM` of a process, kB.
pub fn rss_kb(pid: u32) -> Option<(u64, u64)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let field =
        |name: &str| status.lines().find(|l| l.starts_with(name))?.split_whitespace().nth(1)?.parse::<u64>().ok();
    Some((field("VmRSS:")?, field("VmHWM:")?))
}

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        // xorshift64*
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn chance(&mut self, p: f64) -> bool {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64 <= p
    }
}

/// The malformed-latent classes the soak cycles through (the reject code each must get).
const MALFORMED: [RejectCode; 9] = [
    RejectCode::LatentDim,
    RejectCode::NCand,
    RejectCode::ViewpointOutOfRange,
    RejectCode::NonFiniteLatent,
    RejectCode::LogvarBand,
    RejectCode::NonFiniteCandidate,
    RejectCode::CandidateOutOfSpace,
    RejectCode::CandidateOutOfSpace,
    RejectCode::SenseUnknownScene,
];

fn with_candidates(mut m: LatentMsg, n: usize, seq: u64) -> LatentMsg {
    m.n_cand = n as u32;
    for j in 0..n {
        let t = ((seq as usize + j) % 11) as f32 / 11.0;
        m.cand[j] =
            [0.06 * t - 0.03, 0.03 - 0.05 * t, 0.02 + 0.06 * t, std::f32::consts::PI, 0.0, 0.0, 0.02 + 0.05 * t];
    }
    m
}

fn malform(m: &mut LatentMsg, class: usize, d: usize) {
    match class {
        0 => m.latent_dim = d as u32 + 1,
        1 => m.n_cand = 33,
        2 => m.view_count = 0,
        3 => m.mu[d / 2] = f32::NAN,
        4 => m.logvar[0] = 50.0,
        5 => {
            *m = with_candidates(*m, 3, m.seq);
            m.cand[1][2] = f32::INFINITY;
        }
        6 => {
            *m = with_candidates(*m, 3, m.seq);
            m.cand[0][6] = -0.01;
        }
        7 => {
            *m = with_candidates(*m, 3, m.seq);
            m.cand[2][3] = 4.0;
        }
        _ => m.flags = LATENT_FLAG_SENSE_RESPONSE, // a new scene: no outstanding sense verdict
    }
}

/// Per-minute client-side tallies.
#[derive(Default)]
struct Minute {
    sent: u64,
    rtt_ns: Vec<u64>,
    verdicts: [u64; 4],
    feedback: u64,
    late_sends: u64,
}

/// What one decision record holds that the soak reads back.
#[derive(Deserialize)]
struct LoggedDecision {
    seq: u64,
    verdict: u32,
    timing: DecisionTiming,
}

struct NodeChild {
    child: Child,
    stderr_path: PathBuf,
}

impl NodeChild {
    fn start(opts: &SoakOptions, cfg_path: &Path) -> Result<Self> {
        let stderr_path = PathBuf::from(format!("{}.node-stderr", opts.log.display()));
        let stderr = std::fs::File::create(&stderr_path).map_err(io_err(&stderr_path))?;
        let mut child = Command::new(&opts.node_bin)
            .arg("run")
            .arg("--bundle")
            .arg(&opts.bundle)
            .arg("--config")
            .arg(cfg_path)
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .map_err(io_err(&opts.node_bin))?;
        let mut line = String::new();
        if let Some(out) = child.stdout.take() {
            let _ = BufReader::new(out).read_line(&mut line);
        }
        if !line.contains("ready") {
            let _ = child.kill();
            let _ = child.wait();
            let err = std::fs::read_to_string(&stderr_path).unwrap_or_default();
            return Err(Error::Ipc(format!("the node did not start: {line:?} {err}")));
        }
        Ok(Self { child, stderr_path })
    }

    fn stop(mut self) -> Result<(Option<i32>, String)> {
        // SAFETY: kill(2) with our own child's pid and a valid signal.
        unsafe {
            libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM);
        }
        let status = self.child.wait().map_err(io_err(&self.stderr_path))?;
        let stderr = std::fs::read_to_string(&self.stderr_path).unwrap_or_default();
        Ok((status.code(), stderr))
    }
}

/// Runs the soak and returns its report (see the module docs).
///
/// # Errors
/// The node does not start, iceoryx2 or log I/O fails.
#[allow(clippy::too_many_lines)] // one loop with its bookkeeping
pub fn soak(opts: &SoakOptions) -> Result<Value> {
    let bundle = crate::bundle::Bundle::load(&opts.bundle, None)?;
    let d = bundle.head.latent_dim();
    let mut cfg = opts.config.clone();
    cfg.node.prefix = format!("soak-{}-{}", std::process::id(), monotonic_ns() % 1_000_000_000);
    cfg.node.log = opts.log.clone();
    cfg.validate(Path::new("(soak)"))?;
    let cfg_path = PathBuf::from(format!("{}.node.toml", opts.log.display()));
    if let Some(dir) = opts.log.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    }
    std::fs::write(&cfg_path, cfg.to_toml_string()).map_err(io_err(&cfg_path))?;
    let node = NodeChild::start(opts, &cfg_path)?;
    let pid = node.child.id();

    let client = NodeBuilder::new().create::<ipc::Service>().map_err(|e| ipc_err("client node", e))?;
    let qos = Qos::with_buffer(cfg.node.buffer);
    let p = &cfg.node.prefix;
    let (latent_svc, latent_ev) = open_service::<LatentMsg>(&client, &service_name(p, "latent"), qos)?;
    let (feedback_svc, feedback_ev) = open_service::<FeedbackMsg>(&client, &service_name(p, "feedback"), qos)?;
    let (decision_svc, _decision_ev) = open_service::<DecisionMsg>(&client, &service_name(p, "decision"), qos)?;
    let timeout = Duration::from_secs(30);
    let discard = iceoryx2::port::backpressure_strategy::BackpressureStrategy::DiscardData;
    let latent_pub =
        latent_svc.publisher_builder().backpressure_strategy(discard).create().map_err(|e| ipc_err("publisher", e))?;
    let latent_notifier = latent_ev.notifier_builder().create().map_err(|e| ipc_err("notifier", e))?;
    let feedback_pub = feedback_svc
        .publisher_builder()
        .backpressure_strategy(discard)
        .create()
        .map_err(|e| ipc_err("publisher", e))?;
    let feedback_notifier = feedback_ev.notifier_builder().create().map_err(|e| ipc_err("notifier", e))?;
    let decisions = decision_svc
        .subscriber_builder()
        .buffer_size(cfg.node.buffer)
        .create()
        .map_err(|e| ipc_err("decision subscriber", e))?;
    let deadline = Instant::now() + Duration::from_secs(30);
    while latent_svc.dynamic_config().number_of_subscribers() == 0 {
        if Instant::now() > deadline {
            return Err(Error::Ipc("the node did not subscribe within 30 s".into()));
        }
        std::thread::sleep(Duration::from_millis(2));
    }

    // A refused send (the node's buffer is full) stays in its outbox and is
    // retried while the answers keep being read, so that this client's own
    // buffer never overflows (bounded: 30 s without progress is an error).
    let try_send_latent = |m: &LatentMsg| -> Result<bool> {
        let n = latent_pub.send_copy(*m).map_err(|e| ipc_err("send latent", e))?;
        if n > 0 {
            latent_notifier.notify().map_err(|e| ipc_err("notify", e))?;
        }
        Ok(n > 0)
    };
    let try_send_feedback = |f: &FeedbackMsg| -> Result<bool> {
        let n = feedback_pub.send_copy(*f).map_err(|e| ipc_err("send feedback", e))?;
        if n > 0 {
            feedback_notifier.notify().map_err(|e| ipc_err("notify", e))?;
        }
        Ok(n > 0)
    };

    let mut rng = Rng(opts.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
    let period = Duration::from_secs_f64(1.0 / opts.rate);
    let t0 = Instant::now();
    let end = t0 + Duration::from_secs_f64(opts.seconds);
    let mut next_send = t0;
    let mut next_sample = t0;
    let mut minutes: Vec<Minute> = vec![Minute::default()];
    let mut samples: Vec<Value> = Vec::new();
    let (mut seq, mut next_scene, mut malformed_class) = (0_u64, 0_u64, 0_usize);
    let mut followups: VecDeque<LatentMsg> = VecDeque::new();
    let mut pending: VecDeque<u64> = VecDeque::new();
    let mut totals = BTreeMap::<&str, u64>::new();
    let mut rejects = BTreeMap::<String, u64>::new();
    let mut expected_rejects = BTreeMap::<String, u64>::new();
    let mut last_acted: Option<FeedbackMsg> = None;
    let mut latent_out: Option<(LatentMsg, Instant)> = None;
    let mut feedback_out: VecDeque<(FeedbackMsg, Instant)> = VecDeque::new();
    let minute_of = |t: Instant| ((t - t0).as_secs() / 60) as usize;
    let mut node_died = None;
    let ticks = {
        // SAFETY: sysconf with a valid name.
        let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
        if t > 0 { t as f64 } else { 100.0 }
    };

    struct State<'a> {
        minutes: &'a mut Vec<Minute>,
        followups: &'a mut VecDeque<LatentMsg>,
        pending: &'a mut VecDeque<u64>,
        totals: &'a mut BTreeMap<&'static str, u64>,
        rejects: &'a mut BTreeMap<String, u64>,
        rng: &'a mut Rng,
        last_acted: &'a mut Option<FeedbackMsg>,
        feedback_out: &'a mut VecDeque<(FeedbackMsg, Instant)>,
    }
    let handle = |dm: DecisionMsg, now_ns: u64, st: &mut State<'_>| {
        let minute = st.minutes.len() - 1;
        let name = |code: u32| RejectCode::from_code(code).map_or("?", |c| c.name()).to_string();
        if dm.verdict == Verdict::Rejected as u32 && dm.reject_code >= 100 {
            *st.totals.entry("feedback_answers").or_default() += 1;
            *st.rejects.entry(name(dm.reject_code)).or_default() += 1;
            return;
        }
        // Gap detection, as obsim.msg.Services does.
        while let Some(s) = st.pending.pop_front() {
            if s == dm.seq {
                break;
            }
            *st.totals.entry("decisions_missing").or_default() += 1;
        }
        *st.totals.entry("decisions_received").or_default() += 1;
        let m = &mut st.minutes[minute];
        m.rtt_ns.push(now_ns.saturating_sub(dm.stamp_ns));
        if let Some(v) = m.verdicts.get_mut(dm.verdict as usize) {
            *v += 1;
        }
        if dm.verdict == Verdict::Rejected as u32 {
            *st.rejects.entry(name(dm.reject_code)).or_default() += 1;
        }
        if dm.verdict == Verdict::Sense as u32 {
            let mut r = synthetic_latent(d, 5_000_000_000 + dm.seq);
            r.scene_id = dm.scene_id;
            r.flags = LATENT_FLAG_SENSE_RESPONSE;
            r.view_count = 2;
            st.followups.push_back(r);
        }
        if dm.verdict == Verdict::Act as u32 && st.rng.chance(opts.feedback) {
            let probe = st.rng.chance(opts.probe);
            let f = FeedbackMsg {
                decision_seq: dm.seq,
                scene_id: dm.scene_id,
                stamp_ns: monotonic_ns(),
                // The world agrees with the node's score (success with probability s), so a
                // calibrated node keeps acting and the feedback and ACI paths stay exercised
                // for the whole soak; a coin flip drove alpha_t down until nothing acted.
                success: u8::from(st.rng.chance(f64::from(dm.s))),
                margin: 0.002 * (st.rng.next() % 10) as f32,
                slip: 0.001 * (st.rng.next() % 5) as f32,
                flags: if probe { FEEDBACK_FLAG_PROBE } else { 0 },
                ..FeedbackMsg::default()
            };
            st.feedback_out.push_back((f, Instant::now()));
            st.minutes[minute].feedback += 1;
            *st.totals.entry(if probe { "probe_feedback_sent" } else { "feedback_sent" }).or_default() += 1;
            *st.last_acted = Some(f);
            if probe {
                // The task goes on: the scene's next latent uses the persisted posterior.
                let mut again = synthetic_latent(d, 6_000_000_000 + dm.seq);
                again.scene_id = dm.scene_id;
                st.followups.push_back(again);
            }
        }
    };
    let stuck = |since: Instant, what: &str| -> Result<()> {
        if since.elapsed() > timeout {
            return Err(Error::Ipc(format!("{what}: the node's buffer stayed full for {timeout:?}")));
        }
        Ok(())
    };

    let mut sending = true;
    loop {
        let now = Instant::now();
        if sending && now >= end {
            sending = false;
        }
        if !sending
            && latent_out.is_none()
            && feedback_out.is_empty()
            && (pending.is_empty() || now >= end + Duration::from_secs(5) || node_died.is_some())
        {
            break;
        }
        let mut st = State {
            minutes: &mut minutes,
            followups: &mut followups,
            pending: &mut pending,
            totals: &mut totals,
            rejects: &mut rejects,
            rng: &mut rng,
            last_acted: &mut last_acted,
            feedback_out: &mut feedback_out,
        };
        // Answers first.
        while let Some(sample) = decisions.receive().map_err(|e| ipc_err("receive", e))? {
            let dm = *sample.payload();
            drop(sample);
            handle(dm, monotonic_ns(), &mut st);
        }
        while let Some((f, since)) = feedback_out.front().copied() {
            if !try_send_feedback(&f)? {
                *totals.entry("send_retries").or_default() += 1;
                stuck(since, "feedback")?;
                break;
            }
            feedback_out.pop_front();
        }
        if now >= next_sample {
            match rss_kb(pid) {
                Some((rss, hwm)) => {
                    let log_bytes = std::fs::metadata(&opts.log).map_or(0, |m| m.len());
                    let load = std::fs::read_to_string("/proc/loadavg")
                        .ok()
                        .and_then(|l| l.split_whitespace().next().and_then(|x| x.parse::<f64>().ok()));
                    let cpu_s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok().and_then(|stat| {
                        let after = stat.rsplit_once(')')?.1;
                        let f: Vec<&str> = after.split_whitespace().collect();
                        let ticks_used = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
                        Some(ticks_used / ticks)
                    });
                    samples.push(json!({"t_s": (now - t0).as_secs_f64(), "rss_kb": rss, "hwm_kb": hwm,
                        "log_bytes": log_bytes, "loadavg_1m": load, "node_cpu_s": cpu_s}));
                }
                None => node_died = Some((now - t0).as_secs_f64()),
            }
            next_sample += opts.sample_every;
        }
        if let Some((m, since)) = latent_out {
            if try_send_latent(&m)? {
                latent_out = None;
                pending.push_back(m.seq);
            } else {
                *totals.entry("send_retries").or_default() += 1;
                stuck(since, "latent")?;
            }
        } else if sending && now >= next_send {
            let minute = minute_of(now);
            while minutes.len() <= minute {
                if opts.progress
                    && let Some(m) = minutes.last()
                {
                    let s = latency_summary(&m.rtt_ns);
                    let last = samples.last();
                    eprintln!(
                        "soak minute {}: sent {} rtt p50 {} p99 {} us, verdicts {:?}, rss {} kB, log {:.1} MB, load {}",
                        minutes.len() - 1,
                        m.sent,
                        s["p50_us"],
                        s["p99_us"],
                        m.verdicts,
                        last.and_then(|v| v["rss_kb"].as_u64()).unwrap_or(0),
                        last.and_then(|v| v["log_bytes"].as_u64()).unwrap_or(0) as f64 / 1e6,
                        last.map_or(Value::Null, |v| v["loadavg_1m"].clone()),
                    );
                }
                minutes.push(Minute::default());
            }
            if now - next_send > period * 4 {
                minutes[minute].late_sends += 1;
            }
            next_send += period;
            let mut m = if let Some(f) = followups.pop_front() {
                *totals.entry("followup_latents").or_default() += 1;
                f
            } else {
                next_scene += 1;
                let mut m = synthetic_latent(d, seq);
                m.scene_id = next_scene;
                if seq % 2 == 1 {
                    m = with_candidates(m, 6, seq);
                }
                if rng.chance(opts.malformed) {
                    let class = malformed_class % MALFORMED.len();
                    malform(&mut m, class, d);
                    *expected_rejects.entry(MALFORMED[class].name().into()).or_default() += 1;
                    malformed_class += 1;
                    *totals.entry("malformed_latents_sent").or_default() += 1;
                }
                m
            };
            m.seq = seq;
            m.stamp_ns = monotonic_ns();
            seq += 1;
            minutes[minute].sent += 1;
            *totals.entry("latents_sent").or_default() += 1;
            if try_send_latent(&m)? {
                pending.push_back(m.seq);
            } else {
                latent_out = Some((m, Instant::now()));
            }
            if rng.chance(opts.malformed / 3.0) {
                // Malformed feedback: a duplicate, bad success, or an unknown decision.
                let f = match (rng.next() % 3, last_acted) {
                    (0, Some(f)) => f,
                    (1, Some(f)) => FeedbackMsg { success: 2, ..f },
                    _ => FeedbackMsg { decision_seq: u64::MAX - seq, scene_id: 1, ..FeedbackMsg::default() },
                };
                feedback_out.push_back((f, Instant::now()));
                *totals.entry("malformed_feedback_sent").or_default() += 1;
            }
            continue;
        }
        let wake = if sending { next_send.min(next_sample) } else { now + Duration::from_millis(2) };
        let wait = wake.saturating_duration_since(Instant::now());
        if latent_out.is_none() && feedback_out.is_empty() && wait > Duration::from_micros(50) {
            std::thread::sleep(wait.min(Duration::from_micros(500)));
        } else if latent_out.is_some() || !feedback_out.is_empty() {
            std::thread::sleep(Duration::from_micros(100));
        }
    }
    let sent_s = (end.min(Instant::now()) - t0).as_secs_f64();
    let final_rss = rss_kb(pid);
    let (exit_code, node_stderr) = node.stop()?;
    let _ = std::fs::remove_file(&cfg_path);

    // The log: every latent sent has its decision; the node's own latency per minute.
    let sent = totals.get("latents_sent").copied().unwrap_or(0);
    let mut decided = vec![false; sent as usize];
    let (mut logged_latents, mut logged_decisions, mut duplicates, mut node_undelivered) = (0_u64, 0_u64, 0_u64, 0_u64);
    let mut node_minutes: Vec<Vec<u64>> = Vec::new();
    let mut logged_verdicts = [0_u64; 4];
    let mut first_recv = None;
    let (messages, truncated) = visit_log(&opts.log, |index, topic, data| {
        match topic {
            TOPIC_LATENT => logged_latents += 1,
            TOPIC_DECISION => {
                let rec: LoggedDecision = serde_json::from_slice(data).map_err(|e| Error::LogRecord {
                    file: opts.log.clone(),
                    index,
                    topic: topic.into(),
                    reason: e.to_string(),
                })?;
                logged_decisions += 1;
                if let Some(v) = logged_verdicts.get_mut(rec.verdict as usize) {
                    *v += 1;
                }
                match decided.get_mut(rec.seq as usize) {
                    Some(seen) if *seen => duplicates += 1,
                    Some(seen) => *seen = true,
                    None => duplicates += 1,
                }
                let first = *first_recv.get_or_insert(rec.timing.recv_ns);
                let minute = (rec.timing.recv_ns.saturating_sub(first) / 60_000_000_000) as usize;
                if node_minutes.len() <= minute {
                    node_minutes.resize_with(minute + 1, Vec::new);
                }
                node_minutes[minute].push(rec.timing.latency_ns);
            }
            TOPIC_DELIVERY => {
                let v: Value = serde_json::from_slice(data).unwrap_or(Value::Null);
                node_undelivered += v.get("undelivered").and_then(Value::as_u64).unwrap_or(0);
            }
            _ => {}
        }
        Ok(())
    })?;
    let missing_in_log = decided.iter().filter(|x| !**x).count() as u64;
    let log_bytes = std::fs::metadata(&opts.log).map_or(0, |m| m.len());

    // Per-minute tables (the last, partial minute is reported but not judged).
    let full_minutes = (opts.seconds / 60.0).floor() as usize;
    let per_minute: Vec<Value> = minutes
        .iter()
        .enumerate()
        .map(|(i, m)| {
            let rss: Vec<u64> = samples
                .iter()
                .filter(|s| (s["t_s"].as_f64().unwrap_or(0.0) / 60.0) as usize == i)
                .filter_map(|s| s["rss_kb"].as_u64())
                .collect();
            let node = node_minutes.get(i).map_or(Value::Null, |v| latency_summary(v));
            let in_minute: Vec<&Value> =
                samples.iter().filter(|s| (s["t_s"].as_f64().unwrap_or(0.0) / 60.0) as usize == i).collect();
            let loads: Vec<f64> = in_minute.iter().filter_map(|s| s["loadavg_1m"].as_f64()).collect();
            let cpu = |s: Option<&&Value>| s.and_then(|s| Some((s["t_s"].as_f64()?, s["node_cpu_s"].as_f64()?)));
            let node_cpu = match (cpu(in_minute.first()), cpu(in_minute.last())) {
                (Some((t0, c0)), Some((t1, c1))) if t1 > t0 => Some((c1 - c0) / (t1 - t0)),
                _ => None,
            };
            json!({
                "minute": i,
                "latents_sent": m.sent,
                "feedback_sent": m.feedback,
                "late_sends": m.late_sends,
                "verdicts": {"act": m.verdicts[0], "abstain": m.verdicts[1], "sense": m.verdicts[2], "rejected": m.verdicts[3]},
                "round_trip": latency_summary(&m.rtt_ns),
                "node_recv_to_publish": node,
                "rss_kb_max": rss.iter().max(),
                "loadavg_1m_mean": (!loads.is_empty()).then(|| loads.iter().sum::<f64>() / loads.len() as f64),
                "node_cpu_fraction": node_cpu,
                "full": i < full_minutes.max(1),
            })
        })
        .collect();
    let p99 = |v: &Value, key: &str| v[key]["p99_us"].as_f64();
    let judged: Vec<&Value> = per_minute.iter().filter(|m| m["full"] == true).collect();
    let within = |key: &str| -> (bool, Option<f64>) {
        let Some(first) = judged.first().and_then(|m| p99(m, key)) else { return (false, None) };
        let worst = judged.iter().filter_map(|m| p99(m, key)).fold(0.0_f64, f64::max);
        (worst <= 1.5 * first, Some(worst / first))
    };
    let (node_p99_ok, node_p99_ratio) = within("node_recv_to_publish");
    let (rtt_p99_ok, rtt_p99_ratio) = within("round_trip");
    // RSS: the last sample of the warm-up (5 minutes, or a sixth of a short run) against the end.
    let warmup_s = (opts.seconds / 6.0).min(300.0);
    let rss_at = |t: f64| {
        samples
            .iter()
            .filter(|s| s["t_s"].as_f64().unwrap_or(0.0) <= t)
            .filter_map(|s| s["rss_kb"].as_u64())
            .next_back()
    };
    let rss_warm = rss_at(warmup_s);
    let rss_end = samples
        .iter()
        .filter(|s| s["t_s"].as_f64().unwrap_or(0.0) >= warmup_s)
        .filter_map(|s| s["rss_kb"].as_u64())
        .max()
        .map(|m| m.max(final_rss.map_or(0, |r| r.0)));
    let growth = match (rss_warm, rss_end) {
        (Some(a), Some(b)) if a > 0 => Some((b as f64 - a as f64) / a as f64),
        _ => None,
    };
    let node_ok = node_died.is_none() && exit_code == Some(0);
    let every_logged = missing_in_log == 0 && duplicates == 0 && logged_latents == sent && truncated.is_none();
    let delivered = totals.get("decisions_missing").copied().unwrap_or(0) == 0 && node_undelivered == 0;
    let rss_ok = growth.is_some_and(|g| g < 0.05);
    let pass = node_ok && every_logged && delivered && rss_ok && node_p99_ok;
    let closing = node_stderr.lines().rev().find(|l| l.contains("decision-node stopped")).unwrap_or("").to_string();
    Ok(json!({
        "soak": "decision-node",
        "bundle": opts.bundle.display().to_string(),
        "config": {"k": cfg.decision.k, "n_a": cfg.decision.n_a, "threads": cfg.node.threads, "flush_every": cfg.node.flush_every,
                   "decision_memory": cfg.node.decision_memory, "buffer": cfg.node.buffer, "probe_steps": cfg.probe.steps},
        "rate_hz": opts.rate,
        "seconds": opts.seconds,
        "sent_seconds": sent_s,
        "achieved_rate_hz": sent as f64 / sent_s,
        "mix": {"malformed": opts.malformed, "feedback": opts.feedback, "probe": opts.probe, "seed": opts.seed},
        "totals": totals,
        "rejects_received": rejects,
        "malformed_latents_by_expected_code": expected_rejects,
        "log": {
            "file": opts.log.display().to_string(),
            "bytes": log_bytes,
            "messages": messages,
            "latents": logged_latents,
            "decisions": logged_decisions,
            "verdicts": {"act": logged_verdicts[0], "abstain": logged_verdicts[1], "sense": logged_verdicts[2], "rejected": logged_verdicts[3]},
            "latents_sent_without_logged_decision": missing_in_log,
            "duplicate_or_unknown_decisions": duplicates,
            "undelivered": node_undelivered,
            "truncated": truncated,
        },
        "node": {"pid": pid, "exit_code": exit_code, "died_at_s": node_died, "closing_line": closing,
                 "rss_kb_final": final_rss.map(|r| r.0), "hwm_kb_final": final_rss.map(|r| r.1)},
        "rss": {"warmup_s": warmup_s, "at_warmup_kb": rss_warm, "max_after_kb": rss_end, "growth": growth},
        "per_minute": per_minute,
        "samples": samples,
        "checks": {
            "node_ran_and_exited_0": node_ok,
            "every_decision_logged": every_logged,
            "nothing_undelivered": delivered,
            "rss_growth_below_5_percent": rss_ok,
            "node_p99_within_1_5x_of_first_minute": node_p99_ok,
            "node_p99_worst_over_first": node_p99_ratio,
            "round_trip_p99_within_1_5x_of_first_minute": rtt_p99_ok,
            "round_trip_p99_worst_over_first": rtt_p99_ratio,
        },
        "pass": pass,
    }))
}
