//! `decision-node bench`: latency percentiles of the decision, in process
//! and over iceoryx2, and sustained decisions per second.
//!
//! In process: the real [`Session`] on synthetic latents (seeded
//! mu ~ N(0, 0.5^2), logvar ~ -2 + N(0, 0.1^2), no candidates, so N_a are
//! drawn from rho), timing the decision thread's part (both stages, the
//! decision record, the hand-off to the logger thread, which serialises and
//! writes the MCAP log beside it), with how often the logger's queue was full. Over iceoryx2: the real serving loop in a second thread
//! of this process, a client that publishes one latent, waits for its
//! decision (round trip), and repeats; then a burst for throughput. The
//! node's own receive-to-publish and receive-to-logged times come from the
//! serving loop. Sensing: one probe update (`probe_update_us`, the `[probe]`
//! settings, k steps) and alpha_omega over all viewpoints (`acquisition_us`),
//! medians over `n` synthetic latents. The head alone (`head`, 1 thread): the
//! kernel path (`isa`), its GFLOP/s, the measured FMA peak of that path and
//! the fraction reached. Speed is only printed, never asserted.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use serde_json::{Value, json};

use crate::bundle::Bundle;
use crate::clock::monotonic_ns;
use crate::config::NodeConfig;
use crate::decide::{Engine, Workspace};
use crate::error::{Error, Result};
use crate::ipc::{Qos, ServeOptions, open_service, serve, service_name};
use crate::msg::{DecisionMsg, LatentMsg};
use crate::replay::latency_summary;
use crate::session::{Input, Session};

/// What to measure.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// Latent samples K.
    pub k: usize,
    /// Candidates N_a (drawn from rho).
    pub n_a: usize,
    /// In-process decisions timed.
    pub n: usize,
    /// Scoring threads.
    pub threads: usize,
    /// Round trips over iceoryx2 (0 = skip the iceoryx2 part).
    pub ipc_n: usize,
    /// Busy-poll in the node and the client.
    pub spin: bool,
}

/// The synthetic latent `i` for a head of dimension `d`.
pub fn synthetic_latent(d: usize, i: u64) -> LatentMsg {
    let mut eps = vec![0.0_f32; 2 * d];
    outcome_head::mixture::standard_normals(&mut outcome_head::rng_for(0xbe4c_4d00, i), &mut eps);
    let mut m = LatentMsg { seq: i, scene_id: i, latent_dim: d as u32, view_count: 1, ..LatentMsg::default() };
    for j in 0..d {
        m.mu[j] = 0.5 * eps[j];
        m.logvar[j] = -2.0 + 0.1 * eps[d + j];
    }
    m
}

fn in_process(bundle: &Bundle, cfg: &NodeConfig, opts: &BenchOptions, log_path: &std::path::Path) -> Result<Value> {
    let mut cfg = cfg.clone();
    cfg.node.log = log_path.to_path_buf();
    let mut session = Session::create(bundle, cfg)?;
    let d = bundle.head.latent_dim();
    let mut engine_only = Engine::new(bundle, session.engine.config().clone())?;
    let mut ws = Workspace::default();
    let warm = 50.min(opts.n);
    let mut decide_ns = Vec::with_capacity(opts.n);
    let mut total_ns = Vec::with_capacity(opts.n);
    let mut sink = |_m: DecisionMsg| -> Result<()> { Ok(()) };
    let start = Instant::now();
    for i in 0..(opts.n + warm) as u64 {
        let m = synthetic_latent(d, i);
        let t0 = Instant::now();
        session.input(&Input::Latent(m, monotonic_ns()), &mut sink)?;
        let t1 = Instant::now();
        if i >= warm as u64 {
            total_ns.push((t1 - t0).as_nanos() as u64);
        }
    }
    let elapsed = start.elapsed().as_secs_f64();
    let log = session.finish()?;
    for i in 0..(opts.n + warm) as u64 {
        let m = synthetic_latent(d, i);
        let t0 = Instant::now();
        let out = engine_only.on_latent(&m, &mut ws);
        let t1 = Instant::now();
        std::hint::black_box(out);
        if i >= warm as u64 {
            decide_ns.push((t1 - t0).as_nanos() as u64);
        }
    }
    Ok(json!({
        "decide_only": latency_summary(&decide_ns),
        "with_logging": latency_summary(&total_ns),
        "decisions_per_s": (opts.n + warm) as f64 / elapsed,
        "log_queue_blocked": log.blocked,
    }))
}

fn ipc_err(what: &str, e: impl std::fmt::Debug) -> Error {
    Error::Ipc(format!("{what}: {e:?}"))
}

fn over_ipc(bundle: &Bundle, cfg: &NodeConfig, opts: &BenchOptions) -> Result<Value> {
    let stop = Arc::new(AtomicBool::new(false));
    let node_cfg = cfg.clone();
    let serve_bundle = bundle.clone();
    let serve_stop = stop.clone();
    let handle = std::thread::spawn(move || {
        serve(
            &serve_bundle,
            node_cfg,
            ServeOptions { stop: Some(serve_stop), announce: false, collect_latencies: true },
        )
    });
    let result = (|| -> Result<Value> {
        let node = NodeBuilder::new().create::<ipc::Service>().map_err(|e| ipc_err("client node", e))?;
        let qos = Qos::with_buffer(cfg.node.buffer);
        let p = &cfg.node.prefix;
        let (latent_svc, latent_ev) = open_service::<LatentMsg>(&node, &service_name(p, "latent"), qos)?;
        let (decision_svc, decision_ev) = open_service::<DecisionMsg>(&node, &service_name(p, "decision"), qos)?;
        let publisher = crate::ipc::client_publisher(&latent_svc, Duration::from_secs(30))?;
        let notifier = latent_ev.notifier_builder().create().map_err(|e| ipc_err("notifier", e))?;
        let subscriber = decision_svc.subscriber_builder().create().map_err(|e| ipc_err("subscriber", e))?;
        let listener = decision_ev.listener_builder().create().map_err(|e| ipc_err("listener", e))?;
        let deadline = Instant::now() + Duration::from_secs(30);
        while latent_svc.dynamic_config().number_of_subscribers() == 0 {
            if Instant::now() > deadline {
                return Err(Error::Ipc("the node did not subscribe within 30 s".into()));
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        let d = bundle.head.latent_dim();
        let send = |m: LatentMsg| -> Result<()> {
            publisher
                .loan_uninit()
                .map_err(|e| ipc_err("loan", e))?
                .write_payload(m)
                .send()
                .map_err(|e| ipc_err("send", e))?;
            notifier.notify().map_err(|e| ipc_err("notify", e))?;
            Ok(())
        };
        let wait_for = |count: usize| -> Result<Vec<(DecisionMsg, u64)>> {
            let mut got = Vec::with_capacity(count);
            let deadline = Instant::now() + Duration::from_secs(30);
            while got.len() < count {
                while let Some(s) = subscriber.receive().map_err(|e| ipc_err("receive", e))? {
                    got.push((*s.payload(), monotonic_ns()));
                }
                if got.len() >= count {
                    break;
                }
                if Instant::now() > deadline {
                    return Err(Error::Ipc(format!("only {} of {count} decisions arrived", got.len())));
                }
                if !opts.spin {
                    let _ = listener.timed_wait(|_| {}, Duration::from_millis(100));
                }
            }
            Ok(got)
        };
        let warm = 20;
        let mut rtt = Vec::with_capacity(opts.ipc_n);
        for i in 0..(opts.ipc_n + warm) as u64 {
            let mut m = synthetic_latent(d, i);
            m.stamp_ns = monotonic_ns();
            send(m)?;
            let got = wait_for(1)?;
            if i >= warm as u64 {
                rtt.push(got[0].1.saturating_sub(got[0].0.stamp_ns));
            }
        }
        let burst = cfg.node.buffer.min(200);
        let t0 = Instant::now();
        for i in 0..burst as u64 {
            send(synthetic_latent(d, 1_000_000 + i))?;
        }
        wait_for(burst)?;
        let sustained = burst as f64 / t0.elapsed().as_secs_f64();
        Ok(json!({"round_trip": latency_summary(&rtt), "burst": burst, "sustained_decisions_per_s": sustained}))
    })();
    stop.store(true, Ordering::Relaxed);
    let summary = handle.join().map_err(|_| Error::Ipc("the serving thread panicked".into()))??;
    let mut v = result?;
    let warm = 20.min(summary.recv_to_publish_ns.len());
    let n_rt = opts.ipc_n.min(summary.recv_to_publish_ns.len().saturating_sub(warm));
    v["node_recv_to_publish"] = latency_summary(&summary.recv_to_publish_ns[warm..warm + n_rt]);
    v["node_recv_to_logged"] = latency_summary(&summary.recv_to_logged_ns[warm..warm + n_rt]);
    v["log_queue_blocked"] = json!(summary.log_queue_blocked);
    Ok(v)
}

/// One probe update (Eq. tta, `[probe]` settings, k steps) and alpha_omega
/// over all viewpoints, each timed `n` times on synthetic latents (median and
/// tail in microseconds; `acquisition` is null without acquisition files).
fn sensing(bundle: &Bundle, cfg: &NodeConfig, n: usize) -> Result<Value> {
    let d = bundle.head.latent_dim();
    let tta = cfg.probe.tta();
    let n = n.max(1);
    let warm = 10.min(n);
    let mut probe_ns = Vec::with_capacity(n);
    let mut candidates = Vec::new();
    crate::rng::sample_candidates(&cfg.rho, cfg.node.seed, 0, 1, &mut candidates);
    for i in 0..(n + warm) as u64 {
        let m = synthetic_latent(d, i);
        let prior = outcome_head::Gaussian { mu: m.mu[..d].to_vec(), logvar: m.logvar[..d].to_vec() };
        let outcome = outcome_head::Outcome { success: i % 2 == 0, margin: 0.01, slip: 0.0 };
        let t0 = Instant::now();
        let res = bundle.head.assimilate_probe(&prior, &candidates, outcome, &tta, cfg.node.seed, i)?;
        let t1 = Instant::now();
        std::hint::black_box(res);
        if i >= warm as u64 {
            probe_ns.push((t1 - t0).as_nanos() as u64);
        }
    }
    let acquisition = match &bundle.acquisition {
        None => Value::Null,
        Some(acq) => {
            let mut scratch = outcome_head::AcquisitionScratch::default();
            let mut out = vec![0.0_f32; acq.n_viewpoints()];
            let mut ns = Vec::with_capacity(n);
            for i in 0..(n + warm) as u64 {
                let m = synthetic_latent(d, i);
                let t0 = Instant::now();
                acq.scores_into(&m.mu[..d], &m.logvar[..d], &mut out, &mut scratch)?;
                let t1 = Instant::now();
                std::hint::black_box(&out);
                if i >= warm as u64 {
                    ns.push((t1 - t0).as_nanos() as u64);
                }
            }
            json!({"n_viewpoints": acq.n_viewpoints(), "hidden": acq.spec().hidden, "latency": latency_summary(&ns)})
        }
    };
    Ok(json!({
        "probe_update": {"steps": tta.steps, "samples": tta.samples, "latency": latency_summary(&probe_ns)},
        "acquisition": acquisition,
    }))
}

/// The head alone at K x N_a on one thread: the kernel path it ran (`isa`),
/// the best and median of `n` forwards, the GFLOP/s of the best, the
/// measured FMA peak of that path and the fraction reached.
fn head_speed(bundle: &Bundle, k: usize, n_a: usize, n: usize) -> Result<Value> {
    let head = &bundle.head;
    let d = head.latent_dim();
    let z: Vec<f32> = (0..k * d).map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.02).collect();
    let actions: Vec<f32> = (0..n_a * 7).map(|i| ((i * 13 % 29) as f32 - 14.0) * 0.01).collect();
    let mut out = vec![0.0_f32; k * n_a * outcome_head::N_OUTPUTS];
    let mut scratch = outcome_head::Scratch::default();
    let mut ns = Vec::with_capacity(n.max(1));
    for _ in 0..n.max(1) + 10 {
        let t0 = Instant::now();
        head.forward(&z, k, &actions, n_a, &mut out, &mut scratch)?;
        ns.push(t0.elapsed().as_nanos() as u64);
    }
    let best_s = ns[10..].iter().copied().min().unwrap_or(1).max(1) as f64 * 1e-9;
    let gflops = head.flops(k, n_a) / best_s / 1e9;
    let peak = outcome_head::peak::fma_peak_gflops_for(head.isa());
    Ok(json!({
        "isa": head.isa().name(),
        "threads": 1,
        "latency": latency_summary(&ns[10..]),
        "best_us": best_s * 1e6,
        "gflops": gflops,
        "peak_gflops": peak,
        "peak_fraction": peak.map(|p| gflops / p),
    }))
}

/// Runs the benchmark and returns its JSON report.
///
/// # Errors
/// Config, log or iceoryx2 errors.
pub fn bench(bundle: &Bundle, base: &NodeConfig, opts: &BenchOptions) -> Result<Value> {
    let mut cfg = base.clone();
    cfg.decision.k = opts.k;
    cfg.decision.n_a = opts.n_a;
    cfg.node.threads = opts.threads;
    cfg.node.spin = opts.spin;
    let tag = format!("bench-{}-{}", std::process::id(), monotonic_ns() % 1_000_000_000);
    cfg.node.prefix = tag.clone();
    let dir = std::env::temp_dir();
    cfg.node.log = dir.join(format!("decision-node-{tag}-ipc.mcap"));
    cfg.validate(std::path::Path::new("(bench)"))?;
    let in_proc_log = dir.join(format!("decision-node-{tag}.mcap"));
    let in_proc = in_process(bundle, &cfg, opts, &in_proc_log)?;
    let _ = std::fs::remove_file(&in_proc_log);
    let sense = sensing(bundle, &cfg, opts.n)?;
    let head = head_speed(bundle, opts.k, opts.n_a, opts.n.max(200))?;
    let ipc = if opts.ipc_n > 0 { over_ipc(bundle, &cfg, opts)? } else { Value::Null };
    let _ = std::fs::remove_file(&cfg.node.log);
    Ok(json!({
        "bench": "decision-node",
        "bundle": bundle.dir.display().to_string(),
        "k": opts.k,
        "n_a": opts.n_a,
        "threads": opts.threads,
        "spin": opts.spin,
        "latent_dim": bundle.head.latent_dim(),
        "in_process": in_proc,
        "iceoryx2": ipc,
        "p50_us": in_proc.pointer("/with_logging/p50_us"),
        "p99_us": in_proc.pointer("/with_logging/p99_us"),
        "sustained_decisions_per_s": in_proc.get("decisions_per_s"),
        "probe_update_us": sense.pointer("/probe_update/latency/p50_us"),
        "acquisition_us": sense.pointer("/acquisition/latency/p50_us"),
        "sensing": sense,
        "isa": head["isa"],
        "head_peak_gflops": head["peak_gflops"],
        "head_peak_fraction": head["peak_fraction"],
        "head": head,
    }))
}
