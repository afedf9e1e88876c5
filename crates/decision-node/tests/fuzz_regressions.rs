//! The fuzz targets of `fuzz/` (issue 18, docs/hardening.md) on stable:
//! every committed seed passes its target, and every input a campaign found
//! to crash, hang or exhaust memory is a named test here, run by `make test`.
//!
//! `cargo test -p decision-node --test fuzz_regressions -- --ignored write_fuzz_seeds`
//! rewrites the seed corpora `fuzz/seeds/<target>/` (or `$FUZZ_SEEDS_DIR`).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::{Path, PathBuf};

use decision_node::harness::{self, Fixture, TARGETS, fixture_latent};
use decision_node::log::Channel;
use decision_node::msg::{FEEDBACK_FLAG_PROBE, FeedbackMsg, LATENT_FLAG_SENSE_RESPONSE, LatentMsg, bytes_of};
use decision_node::session::Session;

/// The system allocator, recording the largest single request of each thread
/// (an out-of-memory finding is an allocation far beyond the input's size;
/// on this machine such a request may even succeed, so the size is checked).
struct Tracking;

thread_local! {
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn note(size: usize) {
    let _ = LARGEST.try_with(|c| c.set(c.get().max(size)));
}

// SAFETY: every call is forwarded to the system allocator unchanged.
unsafe impl GlobalAlloc for Tracking {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: as the caller promised for `layout`.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: as the caller promised for `layout`.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from this allocator with `layout`.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        // SAFETY: as the caller promised for `ptr`, `layout` and `new_size`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Tracking = Tracking;

/// Runs a regression input and returns the largest allocation it asked for.
fn largest_allocation(target: &str, name: &str) -> usize {
    let data = std::fs::read(regressions_dir().join(format!("{target}-{name}"))).unwrap();
    let fx = Fixture::new().unwrap();
    LARGEST.with(|c| c.set(0));
    harness::target(target).unwrap()(&fx, &data);
    LARGEST.with(Cell::get)
}

fn seeds_dir() -> PathBuf {
    std::env::var_os("FUZZ_SEEDS_DIR")
        .map_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/seeds"), PathBuf::from)
}

fn regressions_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz-regressions")
}

fn run(target: &str, data: &[u8]) {
    let fx = Fixture::new().unwrap();
    harness::target(target).unwrap()(&fx, data);
}

/// A committed crash input of `fuzz/` (`tests/fuzz-regressions/<target>-<name>`).
fn regression(target: &str, name: &str) {
    let data = std::fs::read(regressions_dir().join(format!("{target}-{name}"))).unwrap();
    run(target, &data);
}

#[test]
fn every_committed_seed_passes_its_target() {
    let fx = Fixture::new().unwrap();
    let mut n = 0;
    for (name, target) in TARGETS {
        let dir = seeds_dir().join(name);
        let mut files: Vec<_> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
            .map(|e| e.unwrap().path())
            .collect();
        files.sort();
        assert!(!files.is_empty(), "{}: no seeds", dir.display());
        for f in files {
            let data = std::fs::read(&f).unwrap();
            let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| target(&fx, &data)));
            assert!(result.is_ok(), "{}: the seed fails its target", f.display());
            n += 1;
        }
    }
    assert!(n >= 8 * 4, "{n} seeds");
}

#[test]
fn the_fixture_bundle_reaches_every_verdict() {
    // The targets are only as deep as the fixture: it must act, abstain,
    // sense and reject, and take feedback.
    let fx = Fixture::new().unwrap();
    let mut engine = fx.engine().unwrap();
    let mut ws = decision_node::Workspace::default();
    let mut seen = [0_u32; 4];
    for seq in 0..200 {
        let mut m = fixture_latent(seq, seq);
        if seq % 3 == 0 {
            m.latent_dim = 9;
        }
        let out = engine.on_latent(&m, &mut ws);
        seen[out.msg.verdict as usize] += 1;
    }
    assert!(seen.iter().all(|&n| n > 0), "verdict counts act/abstain/sense/rejected {seen:?}");
    assert!(fx.warm_decisions.iter().any(|d| d.verdict == 0), "the warm engine acted");
}

// --- seeds --------------------------------------------------------------------

fn container(records: &[(u8, Option<&[u8]>)]) -> Vec<u8> {
    let mut out = Vec::new();
    for (which, bytes) in records {
        out.push(*which);
        match bytes {
            Some(b) => {
                out.extend_from_slice(&(b.len() as u16).to_le_bytes());
                out.extend_from_slice(b);
            }
            None => out.extend_from_slice(&0xffff_u16.to_le_bytes()),
        }
    }
    out
}

fn xorshift_bytes(seed: u64, n: usize) -> Vec<u8> {
    let mut x = seed | 1;
    (0..n)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 32) as u8
        })
        .collect()
}

fn file(fx: &Fixture, name: &str) -> Vec<u8> {
    fx.files.iter().find(|(n, _)| n == name).unwrap().1.clone()
}

fn seeds(fx: &Fixture) -> Vec<(&'static str, String, Vec<u8>)> {
    let mut out: Vec<(&'static str, String, Vec<u8>)> = Vec::new();
    let mut add = |target: &'static str, name: &str, data: Vec<u8>| out.push((target, name.to_string(), data));

    // latent_msg: valid latents (rho and message candidates, flags) and every reject class.
    let with_cand = |mut m: LatentMsg, n: usize| {
        m.n_cand = n as u32;
        for j in 0..n {
            m.cand[j] = [0.01 * j as f32, 0.0, 0.05, std::f32::consts::PI, 0.0, 0.0, 0.04];
        }
        m
    };
    let good = fixture_latent(3, 1);
    let latent_cases: Vec<(&str, LatentMsg)> = vec![
        ("valid-rho", good),
        ("valid-candidates", with_cand(good, 5)),
        ("valid-32-candidates", with_cand(good, 32)),
        ("sense-response", LatentMsg { flags: LATENT_FLAG_SENSE_RESPONSE, ..good }),
        ("reencoded", LatentMsg { flags: 1, view_count: 4, ..good }),
        ("latent-dim-65", LatentMsg { latent_dim: 65, ..good }),
        ("latent-dim-max", LatentMsg { latent_dim: u32::MAX, ..good }),
        ("n-cand-33", LatentMsg { n_cand: 33, ..good }),
        ("view-count-0", LatentMsg { view_count: 0, ..good }),
        ("mu-nan", {
            let mut m = good;
            m.mu[2] = f32::NAN;
            m
        }),
        ("logvar-huge", {
            let mut m = good;
            m.logvar[7] = 1e30;
            m
        }),
        ("width-negative", {
            let mut m = with_cand(good, 3);
            m.cand[1][6] = -0.01;
            m
        }),
        ("rotation-huge", {
            let mut m = with_cand(good, 3);
            m.cand[2][3] = 1e20;
            m
        }),
        ("candidate-inf", {
            let mut m = with_cand(good, 2);
            m.cand[0][0] = f32::INFINITY;
            m
        }),
    ];
    for (name, m) in &latent_cases {
        add("latent_msg", name, bytes_of(m).to_vec());
    }
    add("latent_msg", "zeros", vec![0; 1448]);

    // feedback_msg: feedback for the warm engine's decisions and every reject class.
    for d in fx.warm_decisions.iter().filter(|d| d.verdict == 0).take(3) {
        let f =
            FeedbackMsg { decision_seq: d.seq, scene_id: d.scene_id, success: 1, margin: 0.01, ..Default::default() };
        add("feedback_msg", &format!("acted-{}", d.seq), bytes_of(&f).to_vec());
        let p = FeedbackMsg { success: 0, flags: FEEDBACK_FLAG_PROBE, ..f };
        add("feedback_msg", &format!("probe-{}", d.seq), bytes_of(&p).to_vec());
    }
    let d0 = fx.warm_decisions[0];
    let f0 = FeedbackMsg { decision_seq: d0.seq, scene_id: d0.scene_id, success: 1, ..Default::default() };
    for (name, f) in [
        ("unknown", FeedbackMsg { decision_seq: 999, ..f0 }),
        ("bad-success", FeedbackMsg { success: 2, ..f0 }),
        ("margin-nan", FeedbackMsg { margin: f32::NAN, ..f0 }),
        ("slip-negative", FeedbackMsg { slip: -1.0, ..f0 }),
        ("scene-mismatch", FeedbackMsg { scene_id: 77, ..f0 }),
        ("probe-unknown", FeedbackMsg { decision_seq: 999, flags: FEEDBACK_FLAG_PROBE, ..f0 }),
    ] {
        add("feedback_msg", name, bytes_of(&f).to_vec());
    }

    // session: the structured decoder gives any bytes a meaning.
    for (i, n) in [64, 256, 1024, 3000].into_iter().enumerate() {
        add("session", &format!("random-{n}"), xorshift_bytes(100 + i as u64, n));
    }
    let mut script = Vec::new();
    for k in 0..24_u8 {
        // latent on a new scene, then feedback for a recent decision, then a burst
        script.extend_from_slice(&[0, 0, 10, 0, 0, 0, 0, 2]);
        script.extend(xorshift_bytes(u64::from(k), 16 + 2 * 8 * 2));
        script.extend_from_slice(&[3, k, 1, 100, 20, 1, 0, 0]);
        if k % 6 == 5 {
            script.extend_from_slice(&[7, 3]);
            script.extend(xorshift_bytes(1000 + u64::from(k), 3 * 60));
        }
    }
    add("session", "script", script);

    // bundle_dir: the fixture as it is, each file replaced whole (the rest of
    // the input), cut, or removed, and several files edited at once.
    let whole = |i: u8, bytes: &[u8]| [&[i][..], bytes].concat();
    add("bundle_dir", "fixture", vec![7]);
    for (i, name) in
        ["head.json", "head.safetensors", "acquisition.json", "acquisition.safetensors", "calibration.json"]
            .into_iter()
            .enumerate()
    {
        let bytes = file(fx, name);
        add("bundle_dir", &format!("replace-{name}"), whole(i as u8, &bytes));
        add("bundle_dir", &format!("remove-{name}"), vec![6, i as u8]);
        add("bundle_dir", &format!("cut-{name}"), whole(i as u8, &bytes[..bytes.len() / 2]));
    }
    let head = String::from_utf8(file(fx, "head.json")).unwrap();
    let wider = head.replace("\"trunk_layers\": [8]", "\"trunk_layers\": [9]");
    add("bundle_dir", "head-wider", whole(0, wider.as_bytes()));
    add("bundle_dir", "manifest-junk", whole(5, b"{\"files\": {}}"));
    add("bundle_dir", "manifest-removed", vec![6, 5]);
    let cal = file(fx, "calibration.json");
    let mut two = vec![7];
    two.extend(container(&[(0, Some(wider.as_bytes())), (4, Some(&cal[..cal.len() - 3]))]));
    add("bundle_dir", "two-files", two);

    // calibration_json
    let cal = file(fx, "calibration.json");
    add("calibration_json", "fixture", cal.clone());
    let tiny =
        std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/bundle-tiny/calibration.json"));
    add("calibration_json", "bundle-tiny", tiny.unwrap());
    add(
        "calibration_json",
        "selected-action",
        br#"{"alpha": 0.25, "protocol": "selected-action", "n": 4, "scores": ["-inf", 0.1, 0.2, 0.9], "seed": null}"#
            .to_vec(),
    );
    add(
        "calibration_json",
        "all-pairs",
        br#"{"alpha": 0.5, "protocol": "all-pairs", "descriptive": true, "n": 2, "scores": [0.1, 0.3]}"#.to_vec(),
    );
    add(
        "calibration_json",
        "n-mismatch",
        br#"{"alpha": 0.1, "protocol": "one-per-scene", "n": 3, "scores": [0.1]}"#.to_vec(),
    );

    // node_toml
    let node_toml = std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/node.toml")).unwrap();
    add("node_toml", "configs-node", node_toml);
    add("node_toml", "empty", Vec::new());
    add(
        "node_toml",
        "small",
        b"[node]\nprefix = \"x\"\nbuffer = 16\n[decision]\nk = 2\nn_a = 3\ntau_u = 0.0\n[aci]\nprojection = [0.01, 0.5]\n[probe]\nsteps = 1\ntrust_radius = inf\n[rho]\nrotation = \"uniform\"\n".to_vec(),
    );
    add("node_toml", "bad-key", b"[decision]\ntau = 1\n".to_vec());
    add("node_toml", "tau-u-bundle", b"[decision]\ntau_u = \"bundle\"\n".to_vec());

    // acquisition_json
    let acq = file(fx, "acquisition.json");
    let acq_st = file(fx, "acquisition.safetensors");
    let mut both = vec![3];
    both.extend(container(&[(0, Some(&acq)), (1, Some(&acq_st))]));
    add("acquisition_json", "fixture", both);
    add("acquisition_json", "json", whole(0, &acq));
    add("acquisition_json", "weights", whole(1, &acq_st));
    let acq_text = String::from_utf8(acq.clone()).unwrap();
    add("acquisition_json", "no-hidden", whole(0, acq_text.replace("\"hidden\": [4]", "\"hidden\": []").as_bytes()));
    let nv = |n: &str| acq_text.replace("\"n_viewpoints\": 4", &format!("\"n_viewpoints\": {n}"));
    add("acquisition_json", "viewpoints-5", whole(0, nv("5").as_bytes()));
    add("acquisition_json", "viewpoints-max", whole(0, nv("18446744073709551615").as_bytes()));
    add("acquisition_json", "weights-removed", vec![6, 1]);

    // mcap_log: a real session's file (raw), and its records re-written (structured).
    let path = fx.scratch.join("seed.mcap");
    let mut cfg = fx.cfg.clone();
    cfg.node.log = path.clone();
    let mut s = Session::create(&fx.bundle, cfg).unwrap();
    let mut acted = Vec::new();
    for seq in 0..10 {
        let m = if seq % 2 == 0 { fixture_latent(seq, seq / 3) } else { with_cand(fixture_latent(seq, seq / 3), 3) };
        s.latents(&[(m, 1)], &mut |d| {
            if d.verdict == 0 {
                acted.push(d);
            }
            Ok(())
        })
        .unwrap();
    }
    for d in &acted {
        let f = FeedbackMsg { decision_seq: d.seq, scene_id: d.scene_id, success: 1, ..Default::default() };
        s.feedback(&f, 2, &mut |_| Ok(())).unwrap();
    }
    s.feedback(&FeedbackMsg { decision_seq: 555, ..Default::default() }, 3, &mut |_| Ok(())).unwrap();
    s.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let mut raw = vec![0_u8];
    raw.extend_from_slice(&bytes);
    add("mcap_log", "session", raw);
    let mut cut = vec![0_u8];
    cut.extend_from_slice(&bytes[..bytes.len() * 2 / 3]);
    add("mcap_log", "session-cut", cut);
    let log = decision_node::log::read_log(&path).unwrap();
    let mut structured = vec![1_u8];
    let mut with_config = vec![3_u8];
    for m in &log.messages {
        let c = Channel::from_topic(&m.topic).unwrap() as u8;
        let json = m.json.to_string();
        for out in [&mut structured, &mut with_config] {
            if c == 0 && out[0] == 1 {
                continue; // the harness writes its own config record
            }
            out.push(c);
            out.extend_from_slice(&(json.len() as u16).to_le_bytes());
            out.extend_from_slice(json.as_bytes());
        }
    }
    add("mcap_log", "records", structured);
    add("mcap_log", "records-own-config", with_config);
    add("mcap_log", "not-mcap", b"\0this is not an mcap file".to_vec());
    out
}

/// The committed seed corpora of `fuzz/` are the generator's output (a drift test, like
/// `layout_file_is_current`): after changing the harness, rerun with `OB_WRITE_FUZZ_SEEDS=1`
/// to rewrite them, then commit `fuzz/seeds/`. The `mcap_log` seeds are MCAP files whose
/// record times are the wall clock, so for them only their presence is compared (every
/// committed seed passing its target is `every_committed_seed_passes_its_target`).
#[test]
fn fuzz_seeds_are_current() {
    let fx = Fixture::new().unwrap();
    let dir = seeds_dir();
    let write = std::env::var_os("OB_WRITE_FUZZ_SEEDS").is_some();
    if write {
        for (target, _) in TARGETS {
            let d = dir.join(target);
            let _ = std::fs::remove_dir_all(&d);
            std::fs::create_dir_all(&d).unwrap();
        }
    }
    let mut stale = Vec::new();
    for (target, name, data) in seeds(&fx) {
        let path = dir.join(target).join(&name);
        if write {
            std::fs::write(&path, &data).unwrap();
        } else {
            let got = std::fs::read(&path).ok();
            let same = if target == "mcap_log" { got.is_some() } else { got.as_deref() == Some(&data[..]) };
            if !same {
                stale.push(format!("{target}/{name}"));
            }
        }
    }
    assert!(stale.is_empty(), "seed files differ from the generator (OB_WRITE_FUZZ_SEEDS=1 rewrites them): {stale:?}");
}

#[test]
fn the_seed_generator_covers_every_target() {
    let fx = Fixture::new().unwrap();
    let seeds = seeds(&fx);
    for (target, f) in TARGETS {
        let mine: Vec<_> = seeds.iter().filter(|(t, _, _)| *t == target).collect();
        assert!(mine.len() >= 4, "{target}: {} seeds", mine.len());
        for (_, name, data) in mine {
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| f(&fx, data)));
            assert!(r.is_ok(), "{target}/{name} fails its target");
        }
    }
}

// --- regressions found by the campaigns (named after what they found) ----------

/// `acquisition.json` with `n_viewpoints` = 2^64 - 1: `AcquisitionSpec::input_dim`
/// panicked (attempt to add with overflow) in outcome-head instead of refusing
/// the file. Found reading the loader for the target, confirmed by the harness;
/// fixed in `AcquisitionSpec::validate` (its own test is in outcome-head).
#[test]
fn acquisition_n_viewpoints_overflowing_the_input_width() {
    regression("acquisition_json", "n-viewpoints-overflow");
    regression("bundle_dir", "n-viewpoints-overflow");
}

/// A log whose channel record declares a 4 GiB topic string: the `mcap`
/// crate's record parser reserved the declared length before reading it
/// (`malloc(4294967295)`, libFuzzer out-of-memory in `read_log`, so in
/// `replay` and `inspect`). `visit_log` now checks every length-prefixed
/// field of a schema or channel record against the record before parsing it,
/// and parses no other record kind.
#[test]
fn mcap_channel_record_with_a_4_gib_topic_length() {
    let largest = largest_allocation("mcap_log", "channel-topic-4gib");
    assert!(largest < 64 << 20, "the reader asked for {largest} bytes for a 45 KB file");
}
