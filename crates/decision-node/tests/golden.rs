//! The golden log: a log written once on one machine replays bit for bit on
//! whatever machine runs the tests (issue 16).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

use decision_node::Bundle;
use decision_node::golden::{BUNDLE, LOG, bundle_files};
use decision_node::log::read_log;
use decision_node::replay::{inspect, replay};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/golden-log")
}

/// Kernel paths to force through `OB_ISA` (crates/outcome-head), each run
/// only where the CPU has it. `None` is the default dispatch; the kernels
/// give the same bits on every path (crates/outcome-head/src/gemm.rs).
const ISAS: &[Option<&str>] = &[None, Some("scalar"), Some("avx2"), Some("avx512")];

fn cpu_has(isa: &str) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        match isa {
            "avx2" => std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma"),
            "avx512" => std::arch::is_x86_feature_detected!("avx512f"),
            _ => isa == "scalar",
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        isa == "scalar"
    }
}

/// Named regression `replay_golden_log` (docs/contracts.md). Paper,
/// "Complexity and measured interface cost" and Algorithm 2; issue 16: a
/// robot logs on its own computer and an engineer replays on a workstation
/// with another CPU, and nothing checked that the bits agree. The committed
/// log (a few hundred decisions with feedback, ACI steps, sense verdicts,
/// probes and re-assimilations, rejects) must replay bit for bit here, on 1
/// and 2 threads, and with each kernel path this CPU has forced. After a
/// change of the head's arithmetic, regenerate it with
/// `tests/fixtures/make_golden_log.sh`.
#[test]
fn replay_golden_log() {
    let dir = fixture();
    let bundle_dir = dir.join(BUNDLE);
    // The committed bundle is the one the generator writes.
    for (name, bytes) in bundle_files().unwrap() {
        let on_disk = std::fs::read(bundle_dir.join(&name)).unwrap();
        assert!(on_disk == bytes, "{name} differs from decision_node::golden; run tests/fixtures/make_golden_log.sh");
    }
    let b = Bundle::load(&bundle_dir, None).unwrap();
    let path = dir.join(LOG);
    let log = read_log(&path).unwrap();
    assert!(log.truncated.is_none(), "{:?}", log.truncated);
    let summary = inspect(&log);
    let n = |p: &str| summary.pointer(p).and_then(serde_json::Value::as_u64).unwrap();
    assert!(n("/decisions") >= 200, "{summary}");
    for p in ["/verdicts/act", "/verdicts/abstain", "/verdicts/sense", "/verdicts/rejected"] {
        assert!(n(p) > 0, "{p}: {summary}");
    }
    for p in ["/feedback_applied", "/probe_updates", "/reassimilations", "/decisions_on_persisted_latents"] {
        assert!(n(p) > 0, "{p}: {summary}");
    }
    let total: u64 = std::fs::read_dir(&bundle_dir).unwrap().map(|e| e.unwrap().metadata().unwrap().len()).sum::<u64>()
        + std::fs::metadata(&path).unwrap().len();
    assert!(total < 600_000, "the fixture must stay small: {total} bytes");

    for threads in [1, 2] {
        let report = replay(&log, &b, threads).unwrap();
        assert!(report.divergence.is_none(), "{threads} threads: {}", report.divergence.unwrap());
        assert!(report.compared as u64 >= n("/decisions"), "compared {}", report.compared);
    }
    // The binary, in a fresh process per kernel path and thread count.
    for isa in ISAS.iter().filter(|i| i.is_none_or(cpu_has)) {
        for threads in ["1", "2"] {
            let mut cmd = Command::new(env!("CARGO_BIN_EXE_decision-node"));
            cmd.arg("replay").arg(&path).arg("--bundle").arg(&bundle_dir).arg("--threads").arg(threads);
            if let Some(isa) = isa {
                cmd.env("OB_ISA", isa);
            }
            let out = cmd.output().unwrap();
            let stdout = String::from_utf8_lossy(&out.stdout);
            assert!(
                out.status.code() == Some(0) && stdout.contains("replay identical"),
                "OB_ISA={isa:?} threads={threads}: {stdout}{}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
    }
}
