//! Decision-thread latency under an artificially slow logger (issue 16), in
//! a test binary of its own so that no other test runs beside it.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::time::{Duration, Instant};

use common::*;
use decision_node::Bundle;
use decision_node::bench::synthetic_latent;
use decision_node::logger::LoggerOptions;
use decision_node::msg::DecisionMsg;
use decision_node::session::Session;

/// One round: two sessions side by side, one with a fast logger and one
/// with a slow one, deciding the same latents alternately (so both see the
/// same machine load at the same moments). Per session: the decision
/// thread's time per decision (score, decide, publish, hand-off), the
/// largest logger backlog seen, and how often the decision thread waited.
/// The sessions go to `done`, finished at the end (the slow loggers drain
/// while later rounds run).
fn round(
    b: &Bundle,
    dir: &std::path::Path,
    (capacity, delay, n, seq): (usize, Duration, usize, u64),
    done: &mut Vec<Session>,
) -> [(Vec<u64>, u64, u64); 2] {
    let d = b.head.latent_dim();
    let mut sessions: Vec<Session> = [Duration::ZERO, delay]
        .iter()
        .enumerate()
        .map(|(i, &delay)| {
            let cfg = config(&dir.join(format!("lat-{seq}-{i}.mcap")), 1);
            let opts = LoggerOptions { capacity, test_write_delay: delay, ..LoggerOptions::of(&cfg) };
            Session::create_with(b, cfg, opts).unwrap()
        })
        .collect();
    let mut sink = |_m: DecisionMsg| -> decision_node::Result<()> { Ok(()) };
    let mut out: [(Vec<u64>, u64, u64); 2] = Default::default();
    for i in 0..n as u64 {
        let m = synthetic_latent(d, seq + i);
        for (s, o) in sessions.iter_mut().zip(out.iter_mut()) {
            let t0 = Instant::now();
            s.latents(&[(m, i)], &mut sink).unwrap();
            o.0.push(t0.elapsed().as_nanos() as u64);
            o.1 = o.1.max(s.log_backlog());
        }
    }
    for (s, o) in sessions.iter().zip(out.iter_mut()) {
        o.2 = s.log_stats().blocked;
    }
    done.extend(sessions);
    out
}

fn p99(v: &mut [u64]) -> u64 {
    v.sort_unstable();
    v[(v.len() * 99).div_ceil(100) - 1]
}

/// Issue 16: "decision-thread p99 under a logger that is made artificially
/// slow stays within 10% of the fast-logger p99 until the queue is full".
/// The structural property is exact: while the queue has room the decision
/// thread never waits (the blocked counter stays 0) although the slow
/// logger (six decisions' time per entry) falls far behind. The p99
/// comparison is paired (a fast and a slow session deciding alternately in
/// the same rounds) and gets five attempts, since on a loaded machine a p99
/// of a few hundred samples is mostly the scheduler's.
#[test]
fn a_slow_logger_does_not_slow_the_decision_thread_until_the_queue_is_full() {
    let dir = tempfile::tempdir().unwrap();
    let b = bundle();
    let (n, capacity) = (32, 48);
    let mut done = Vec::new();
    let [(mut warm, ..), _] = round(&b, dir.path(), (capacity, Duration::ZERO, 8, 0), &mut done);
    warm.sort_unstable();
    // Six decisions' time per entry: the slow session gets one entry per two decisions.
    let delay = Duration::from_nanos(6 * warm[warm.len() / 2]).max(Duration::from_millis(1));
    let finish = |done: &mut Vec<Session>| {
        for mut s in done.drain(..) {
            let stats = s.finish().unwrap();
            assert_eq!(stats.blocked, 0, "{stats:?}");
        }
    };
    let mut report = Vec::new();
    for attempt in 0..5_u64 {
        let (mut fast, mut slow) = (Vec::new(), Vec::new());
        for r in 0..3_u64 {
            let [f, s] = round(&b, dir.path(), (capacity, delay, n, 1000 * (10 * attempt + r + 1)), &mut done);
            assert_eq!(f.2, 0, "a fast logger never fills a queue of {capacity}");
            assert_eq!(s.2, 0, "the queue had room: the decision thread must not wait");
            assert!(s.1 as usize >= n / 3, "the slow logger fell behind by only {} of {n}", s.1);
            fast.extend(f.0);
            slow.extend(s.0);
        }
        let (pf, ps) = (p99(&mut fast), p99(&mut slow));
        let (mf, ms) = (fast[fast.len() / 2], slow[slow.len() / 2]);
        report.push(format!(
            "attempt {attempt}: fast logger p50 {:.1} us p99 {:.1} us, slow logger ({delay:?}/entry) p50 {:.1} us p99 {:.1} us",
            mf as f64 / 1e3,
            pf as f64 / 1e3,
            ms as f64 / 1e3,
            ps as f64 / 1e3
        ));
        eprintln!("{}", report.last().unwrap());
        if ps as f64 <= 1.10 * pf as f64 {
            finish(&mut done);
            return;
        }
    }
    finish(&mut done);
    panic!("slow-logger p99 above 1.1 x fast-logger p99 in every attempt:\n{}", report.join("\n"));
}
