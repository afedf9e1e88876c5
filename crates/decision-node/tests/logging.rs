//! Logging off the decision thread (issue 16): a full queue makes the
//! decision thread wait (counted), and nothing is lost; the queue's capacity
//! is a config key. The latency under a slow logger: `logging_latency.rs`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use decision_node::NodeConfig;
use decision_node::bench::synthetic_latent;
use decision_node::log::read_log;
use decision_node::logger::LoggerOptions;
use decision_node::msg::DecisionMsg;
use decision_node::replay::replay;
use decision_node::session::Session;

fn options(cfg: &NodeConfig, capacity: usize, delay: Duration) -> LoggerOptions {
    LoggerOptions { capacity, test_write_delay: delay, ..LoggerOptions::of(cfg) }
}

/// The full-queue policy: the decision thread waits for room (counted, with
/// its duration), never drops: every decision is in the log, in order, and
/// the log replays bit for bit.
#[test]
fn a_full_queue_blocks_counts_and_loses_nothing() {
    // The fuzz harness's bundle (d = 8): decisions take microseconds, the logger 5 ms an entry.
    let dir = tempfile::tempdir().unwrap();
    let fx = decision_node::harness::Fixture::new().unwrap();
    let b = fx.bundle.clone();
    let path = dir.path().join("full.mcap");
    let mut cfg = fx.cfg.clone();
    cfg.node.log = path.clone();
    let d = b.head.latent_dim();
    let capacity = 4;
    let n = 30_u64;
    let mut session = Session::create_with(&b, cfg.clone(), options(&cfg, capacity, Duration::from_millis(5))).unwrap();
    let mut published = Vec::new();
    for seq in 0..n {
        let mut sink = |m: DecisionMsg| -> decision_node::Result<()> {
            published.push(m.seq);
            Ok(())
        };
        session.latents(&[(synthetic_latent(d, seq), seq)], &mut sink).unwrap();
        assert!(session.log_backlog() <= capacity as u64 + 1, "the queue is bounded");
    }
    let live = session.log_stats();
    let stats = session.finish().unwrap();
    assert!(stats.blocked > 0, "a queue of {capacity} behind a 5 ms logger must fill");
    assert!(stats.blocked <= n - capacity as u64, "{stats:?}");
    assert!(stats.blocked_ns >= 1_000_000, "the waits are timed: {stats:?}");
    assert_eq!((live.blocked, stats.entries), (stats.blocked, n));
    assert_eq!(published, (0..n).collect::<Vec<_>>());
    let log = read_log(&path).unwrap();
    assert!(log.truncated.is_none(), "{:?}", log.truncated);
    let seqs = |topic: &str| -> Vec<u64> {
        log.messages.iter().filter(|m| m.topic == topic).map(|m| m.json["seq"].as_u64().unwrap()).collect()
    };
    assert_eq!(seqs("/ob/decision"), (0..n).collect::<Vec<_>>(), "every decision is logged, in order");
    assert_eq!(seqs("/ob/latent"), (0..n).collect::<Vec<_>>());
    assert_eq!(stats.written, log.messages.len() as u64);
    let report = replay(&log, &b, 1).unwrap();
    assert!(report.divergence.is_none(), "{}", report.divergence.unwrap());
}

/// `node.log_queue`: the queue's capacity, a config key with its range checked.
#[test]
fn the_queue_capacity_is_a_config_key() {
    let p = std::path::Path::new("node.toml");
    let cfg = NodeConfig::from_toml_str("[node]\nlog_queue = 8\n", p).unwrap();
    assert_eq!((cfg.node.log_queue, LoggerOptions::of(&cfg).capacity), (8, 8));
    assert_eq!(NodeConfig::default().node.log_queue, 256);
    let err = NodeConfig::from_toml_str("[node]\nlog_queue = 70000\n", p).unwrap_err().to_string();
    assert!(err.contains("node.toml") && err.contains("node.log_queue"), "{err}");
}
