//! Entry points of the coverage-guided fuzz targets (`fuzz/`, cargo-fuzz on
//! nightly) and of their regression tests (`tests/fuzz_regressions.rs`, run
//! on stable by `make test`); see `docs/hardening.md`.
//!
//! Each function takes arbitrary bytes, hands them to one reader of the node
//! (a message decoder and the engine, the bundle loader, `calibration.json`,
//! `node.toml`, the acquisition files, the MCAP reader of `replay` and
//! `inspect`) and checks the contract: the input is refused with a typed
//! error, or accepted and then handled without a panic, an unbounded
//! allocation or a hang, with the documented invariants (every latent gets
//! exactly one answer that echoes it, a logged session replays bit for bit,
//! a parsed file serialises back to itself, ...). A panic is a finding; so is
//! an input that runs past the fuzzer's time or memory limit.
//!
//! The targets run against a small generated bundle ([`Fixture`]: d = 8,
//! one 8-wide layer per MLP, an acquisition regressor over 4 viewpoints, 40
//! calibration scores) so that an execution takes microseconds, not the
//! milliseconds of the test fixture's head.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use serde_json::{Value, json};

use crate::bundle::{Bundle, CALIBRATION};
use crate::config::NodeConfig;
use crate::decide::{Engine, FeedbackOutcome, Workspace};
use crate::error::{Error, Result};
use crate::log::{Channel, LogWriter, read_log};
use crate::msg::{
    ACTION_DIM, DecisionMsg, FEEDBACK_FLAG_PROBE, FeedbackMsg, LATENT_FLAG_SENSE_RESPONSE, LatentMsg, MAX_CAND,
    RejectCode, Verdict, bytes_of, feedback_from_bytes, latent_from_bytes,
};
use crate::record::{DecisionRecord, FeedbackRecord, LatentRecord, hex};
use crate::replay::{inspect, logged_config, replay};
use crate::session::Session;

/// Latent dimension of the fixture bundle.
pub const D: usize = 8;
/// Viewpoints of the fixture's acquisition regressor.
pub const N_VIEWPOINTS: usize = 4;
/// Most inputs one [`session`] run feeds (each input costs one decision or feedback).
pub const MAX_SESSION_INPUTS: usize = 64;

const OUTPUTS: &str =
    r#"["success_logit", "margin_mean", "margin_log_std", "slip_zero_logit", "slip_log_mean", "slip_log_std"]"#;

/// `head.json` of the fixture bundle.
pub fn head_json() -> String {
    format!(
        r#"{{"schema_version": 1, "latent_dim": {D}, "action_dim": 7, "hidden": 8, "action_layers": [8],
"trunk_layers": [8], "activation": "silu", "action_mean": [0.0, 0.0, 0.06, 0.0, 0.0, 0.0, 0.05],
"action_std": [0.05, 0.05, 0.04, 1.8, 1.8, 1.8, 0.02], "outputs": {OUTPUTS}, "config_hash": "harness"}}
"#
    )
}

/// `acquisition.json` of the fixture bundle.
pub fn acquisition_spec_json() -> String {
    format!(
        r#"{{"schema_version": 1, "latent_dim": {D}, "n_viewpoints": {N_VIEWPOINTS}, "hidden": [4],
"activation": "silu", "input": ["mu", "logvar", "viewpoint_one_hot"], "target": "ig_true", "config_hash": "harness"}}
"#
    )
}

/// A safetensors file of f32 tensors (header padded to 8 bytes).
pub fn safetensors(tensors: &[(String, Vec<usize>, Vec<f32>)]) -> Vec<u8> {
    let mut header = serde_json::Map::new();
    let mut offset = 0;
    for (name, shape, data) in tensors {
        let n = 4 * data.len();
        header.insert(name.clone(), json!({"dtype": "F32", "shape": shape, "data_offsets": [offset, offset + n]}));
        offset += n;
    }
    let mut h = Value::Object(header).to_string().into_bytes();
    while !h.len().is_multiple_of(8) {
        h.push(b' ');
    }
    let mut out = (h.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&h);
    for (_, _, data) in tensors {
        for x in data {
            out.extend_from_slice(&x.to_le_bytes());
        }
    }
    out
}

/// Seeded weights for the tensors of a layout (xorshift, uniform in +-1/sqrt(fan in)).
pub(crate) fn weights(shapes: &[(String, Vec<usize>)], seed: u64) -> Vec<(String, Vec<usize>, Vec<f32>)> {
    let mut x = seed | 1;
    shapes
        .iter()
        .map(|(name, shape)| {
            let n: usize = shape.iter().product();
            let scale = 6.0 / (*shape.last().unwrap_or(&1) as f32).sqrt();
            let v = (0..n)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    scale * ((x >> 40) as f32 / (1u64 << 24) as f32 - 0.5)
                })
                .collect();
            (name.clone(), shape.clone(), v)
        })
        .collect()
}

/// `manifest.json` naming the sha256 of each (name, bytes).
pub fn manifest(files: &[(String, Vec<u8>)]) -> Vec<u8> {
    let hashes: serde_json::Map<String, Value> =
        files.iter().map(|(n, b)| (n.clone(), Value::String(outcome_head::bundle::sha256_hex(b)))).collect();
    let mut text = json!({"files": hashes, "dataset_manifest_hash": null, "git_commit": null}).to_string();
    text.push('\n');
    text.into_bytes()
}

/// The fixture bundle's files without the manifest: head, acquisition and
/// calibration (one-per-scene, alpha 0.2, 40 scores in [0, 0.5)).
///
/// # Errors
/// When the crates refuse the generated layout (a bug of this function).
pub fn bundle_files() -> Result<Vec<(String, Vec<u8>)>> {
    generated_bundle(head_json(), acquisition_spec_json(), (40, 0.5), (0x5eed_0001, 0x5eed_0002))
}

/// A generated bundle's files without the manifest: `head` and `acq` (JSON)
/// with weights from the seeds `(head, acquisition)` of [`weights`], and a
/// one-per-scene calibration at alpha 0.2 of `n` scores evenly in `[0, max)`.
///
/// # Errors
/// When the crates refuse the generated layout (a bug of the caller).
pub fn generated_bundle(
    head: String,
    acq: String,
    (n, max): (u32, f64),
    (head_seed, acq_seed): (u64, u64),
) -> Result<Vec<(String, Vec<u8>)>> {
    let spec = outcome_head::bundle::parse_spec(Path::new("head.json"), head.as_bytes())?;
    let acq_spec = outcome_head::acquisition::parse_acquisition_spec(Path::new("acquisition.json"), acq.as_bytes())
        .map_err(Error::Acquisition)?;
    let scores: Vec<f64> = (0..n).map(|i| max * f64::from(i) / f64::from(n)).collect();
    let cal = conformal::Calibration::from_scores(conformal::Protocol::OnePerScene, scores, 0.2)?;
    Ok(vec![
        ("head.json".into(), head.into_bytes()),
        ("head.safetensors".into(), safetensors(&weights(&spec.tensor_shapes(), head_seed))),
        ("acquisition.json".into(), acq.into_bytes()),
        ("acquisition.safetensors".into(), safetensors(&weights(&acq_spec.tensor_shapes(), acq_seed))),
        (CALIBRATION.into(), cal.to_json_string().into_bytes()),
    ])
}

/// Writes `files` (and, unless one of them is `manifest.json`, a manifest
/// with their hashes) into `dir`, removing any other file there.
///
/// # Errors
/// [`Error::Io`].
pub fn write_bundle(dir: &Path, files: &[(String, Vec<u8>)]) -> Result<()> {
    let io = |file: &Path| {
        let file = file.to_path_buf();
        move |source| Error::Io { file, source }
    };
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    for e in std::fs::read_dir(dir).map_err(io(dir))?.flatten() {
        let _ = std::fs::remove_file(e.path());
    }
    for (name, bytes) in files {
        std::fs::write(dir.join(name), bytes).map_err(io(&dir.join(name)))?;
    }
    if !files.iter().any(|(n, _)| n == outcome_head::bundle::MANIFEST) {
        let m = dir.join(outcome_head::bundle::MANIFEST);
        std::fs::write(&m, manifest(files)).map_err(io(&m))?;
    }
    Ok(())
}

/// The config the targets run the engine with: K = 4, N_a = 4, two probe
/// steps of 4 samples, 4 viewpoints, a small decision memory (eviction is
/// reached), sensing on most first latents.
pub fn harness_config(log: &Path) -> NodeConfig {
    let mut cfg = NodeConfig::default();
    cfg.node.log = log.to_path_buf();
    cfg.node.flush_every = 8;
    cfg.node.decision_memory = 16;
    cfg.node.seed = 7;
    cfg.decision.k = 4;
    cfg.decision.n_a = 4;
    cfg.decision.tau_u = crate::config::TauU::Value(0.012);
    cfg.decision.sense_budget = 2;
    cfg.decision.n_viewpoints = N_VIEWPOINTS as u32;
    cfg.probe.steps = 2;
    cfg.probe.samples = 4;
    cfg
}

static FIXTURES: AtomicU64 = AtomicU64::new(0);

/// The fixture bundle on disk, loaded, and an engine that has decided a few
/// latents (for feedback targets).
#[derive(Debug)]
pub struct Fixture {
    /// The loaded fixture bundle.
    pub bundle: Bundle,
    /// [`harness_config`].
    pub cfg: NodeConfig,
    /// Its files (manifest excluded).
    pub files: Vec<(String, Vec<u8>)>,
    /// A folder of this fixture's own (removed on drop).
    pub scratch: PathBuf,
    warm: Engine,
    /// The decisions `warm` made (seqs 0..12, scene = seq / 2).
    pub warm_decisions: Vec<DecisionMsg>,
}

impl Drop for Fixture {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.scratch);
    }
}

/// A plausible latent of the fixture bundle from a seed.
pub fn fixture_latent(seq: u64, scene: u64) -> LatentMsg {
    let mut m = LatentMsg { seq, scene_id: scene, latent_dim: D as u32, view_count: 1, ..LatentMsg::default() };
    let mut x = seq.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    for i in 0..D {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        m.mu[i] = ((x >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 2.0;
        m.logvar[i] = -2.0 + ((x >> 20) & 0xff) as f32 / 256.0;
    }
    m
}

impl Fixture {
    /// Writes and loads the fixture bundle in a fresh scratch folder (under
    /// `/dev/shm` when it exists).
    ///
    /// # Errors
    /// I/O or load errors (bugs of the harness, not findings).
    pub fn new() -> Result<Self> {
        let base = if Path::new("/dev/shm").is_dir() { PathBuf::from("/dev/shm") } else { std::env::temp_dir() };
        let n = FIXTURES.fetch_add(1, Ordering::Relaxed);
        let scratch = base.join(format!("decision-node-harness-{}-{n}", std::process::id()));
        let files = bundle_files()?;
        let dir = scratch.join("bundle");
        write_bundle(&dir, &files)?;
        let bundle = Bundle::load(&dir, None)?;
        let cfg = harness_config(&scratch.join("session.mcap"));
        let mut warm = Engine::new(&bundle, cfg.clone())?;
        let mut ws = Workspace::default();
        let warm_decisions = (0..12).map(|seq| warm.on_latent(&fixture_latent(seq, seq / 2), &mut ws).msg).collect();
        Ok(Self { bundle, cfg, files, scratch, warm, warm_decisions })
    }

    /// A fresh engine on the fixture bundle.
    ///
    /// # Errors
    /// None expected ([`Engine::new`] on the fixture's valid config).
    pub fn engine(&self) -> Result<Engine> {
        Engine::new(&self.bundle, self.cfg.clone())
    }
}

/// Reads integers and floats from the fuzz input, zeros once it is used up.
struct Input<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> Input<'a> {
    fn new(data: &'a [u8]) -> Self {
        Self { data, pos: 0 }
    }
    fn is_empty(&self) -> bool {
        self.pos >= self.data.len()
    }
    fn take(&mut self, n: usize) -> &'a [u8] {
        let end = self.pos.saturating_add(n).min(self.data.len());
        let s = &self.data[self.pos.min(end)..end];
        self.pos = end;
        s
    }
    fn array<const N: usize>(&mut self) -> [u8; N] {
        let mut a = [0; N];
        let s = self.take(N);
        a[..s.len()].copy_from_slice(s);
        a
    }
    fn u8(&mut self) -> u8 {
        self.array::<1>()[0]
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.array())
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.array())
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.array())
    }
    /// A value in `[lo, hi]` from one byte.
    fn unit(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * f32::from(self.u8()) / 255.0
    }
    /// `n` bytes, zero-padded (a message's raw bytes).
    fn padded(&mut self, n: usize) -> Vec<u8> {
        let mut v = self.take(n).to_vec();
        v.resize(n, 0);
        v
    }
}

fn must<T, E: std::fmt::Display>(r: std::result::Result<T, E>, what: &str) -> T {
    match r {
        Ok(x) => x,
        Err(e) => panic!("{what}: {e}"),
    }
}

/// Checks one answer to a latent against the contract of docs/messages.md.
fn check_answer(m: &LatentMsg, msg: &DecisionMsg, record: &DecisionRecord, rejected: bool, n_viewpoints: usize) {
    assert_eq!((msg.seq, msg.scene_id, msg.stamp_ns), (m.seq, m.scene_id, m.stamp_ns), "the answer echoes");
    let verdict = Verdict::from_code(msg.verdict).unwrap_or_else(|| panic!("verdict {}", msg.verdict));
    assert_eq!(verdict == Verdict::Rejected, rejected, "rejected iff a reject record: {msg:?}");
    if rejected {
        let code = RejectCode::from_code(msg.reject_code).unwrap_or_else(|| panic!("code {}", msg.reject_code));
        assert!((code as u32) < 100, "a latent gets a latent code: {code:?}");
        assert_eq!((msg.action_index, msg.viewpoint), (-1, -1));
    } else {
        assert_eq!(msg.reject_code, 0);
        assert!(msg.n_cand >= 1 && msg.n_cand as usize <= MAX_CAND && msg.n_filtered <= msg.n_cand, "{msg:?}");
        assert!(msg.s.is_finite() && msg.v.is_finite() && msg.u.is_finite(), "{msg:?}");
        assert!((0.0..=1.0).contains(&msg.s), "s is a mean of sigmoids: {msg:?}");
    }
    match verdict {
        Verdict::Act => {
            assert!(msg.action_index >= 0 && (msg.action_index as u32) < msg.n_cand && msg.n_filtered > 0, "{msg:?}");
            if m.n_cand > 0 {
                assert_eq!(msg.action, m.cand[msg.action_index as usize], "act executes the message's candidate");
            }
            assert_eq!(msg.viewpoint, -1);
        }
        Verdict::Sense => {
            assert!(msg.viewpoint >= 0 && (msg.viewpoint as usize) < n_viewpoints, "{msg:?}");
            assert_eq!((msg.action_index, msg.action), (-1, [0.0; ACTION_DIM]));
        }
        Verdict::Abstain => assert_eq!((msg.action_index, msg.viewpoint, msg.n_filtered), (-1, -1, 0)),
        Verdict::Rejected => {}
    }
    assert_eq!(record.payload, hex(bytes_of(msg)), "the logged payload is the published message");
    // The record survives the log's JSON.
    let text = must(serde_json::to_string(record), "decision record to JSON");
    let back: DecisionRecord = must(serde_json::from_str(&text), "decision record from JSON");
    assert_eq!(must(serde_json::to_string(&back), "again"), text, "decision record JSON round trip");
}

/// Target `latent_msg`: the 1448 raw bytes of a LatentMsg (zero-padded) to a
/// fresh engine; then the message as the log records it (`/ob/latent` JSON)
/// to another fresh engine, which must answer with the same bytes (replay).
pub fn latent_msg(fx: &Fixture, data: &[u8]) {
    let Some(m) = latent_from_bytes(&Input::new(data).padded(std::mem::size_of::<LatentMsg>())) else {
        unreachable!("the padded input has the message's size")
    };
    let mut ws = Workspace::default();
    let mut engine = must(fx.engine(), "engine");
    let out = engine.on_latent(&m, &mut ws);
    check_answer(&m, &out.msg, &out.record, out.reject.is_some(), N_VIEWPOINTS);
    let text = must(serde_json::to_string(&LatentRecord::of(&m, 0)), "latent record to JSON");
    let rec: LatentRecord = must(serde_json::from_str(&text), "latent record from JSON");
    let again = must(fx.engine(), "engine").on_latent(&rec.to_msg(), &mut ws);
    assert_eq!(bytes_of(&again.msg), bytes_of(&out.msg), "the logged latent replays to the same answer");
    let c = engine.counts();
    assert_eq!(c.verdicts.iter().sum::<u64>(), 1, "one answer per latent: {c:?}");
}

/// Target `feedback_msg`: the 40 raw bytes of a FeedbackMsg (zero-padded)
/// to an engine that decided seqs 0..12 (scene = seq / 2); applied feedback
/// must make an identical second copy a duplicate (107); the `/ob/feedback`
/// JSON of the message must give the same outcome on a copy of the engine.
pub fn feedback_msg(fx: &Fixture, data: &[u8]) {
    let Some(f) = feedback_from_bytes(&Input::new(data).padded(std::mem::size_of::<FeedbackMsg>())) else {
        unreachable!("the padded input has the message's size")
    };
    let mut engine = fx.warm.clone();
    let outcome = engine.on_feedback(&f);
    let text = must(serde_json::to_string(&FeedbackRecord::of(&f, 0)), "feedback record to JSON");
    let rec: FeedbackRecord = must(serde_json::from_str(&text), "feedback record from JSON");
    let mut again = fx.warm.clone();
    let replayed = again.on_feedback(&rec.to_msg());
    let json = |o: &FeedbackOutcome| match o {
        FeedbackOutcome::Applied(a, p) => must(serde_json::to_string(&(a, p)), "aci record"),
        FeedbackOutcome::Rejected(msg, r) => format!("{} {}", hex(bytes_of(msg)), must(serde_json::to_string(r), "r")),
    };
    assert_eq!(json(&outcome), json(&replayed), "the logged feedback replays to the same outcome");
    match outcome {
        FeedbackOutcome::Rejected(msg, rec) => {
            let code = RejectCode::from_code(msg.reject_code).unwrap_or_else(|| panic!("code {}", msg.reject_code));
            assert!((code as u32) >= 100 && rec.code == msg.reject_code, "{msg:?}");
            assert_eq!((msg.verdict, msg.seq, msg.scene_id), (Verdict::Rejected as u32, f.decision_seq, f.scene_id));
        }
        FeedbackOutcome::Applied(aci, _) => {
            assert_eq!((aci.decision_seq, aci.scene_id), (f.decision_seq, f.scene_id));
            assert!(aci.alpha_next.is_finite(), "{aci:?}");
            let d = fx.warm_decisions.iter().rev().find(|d| d.seq == f.decision_seq);
            assert!(d.is_some_and(|d| d.verdict == Verdict::Act as u32), "applied only to an act: {aci:?}");
            match engine.on_feedback(&f) {
                FeedbackOutcome::Rejected(msg, _) => {
                    assert_eq!(msg.reject_code, RejectCode::FeedbackDuplicate as u32, "{msg:?}")
                }
                FeedbackOutcome::Applied(..) => panic!("a second feedback for seq {} applied", f.decision_seq),
            }
        }
    }
}

/// A structured latent for [`session`]: mostly valid values from the input.
fn structured_latent(inp: &mut Input<'_>, seq: u64, scene: u64) -> LatentMsg {
    let mut m = LatentMsg { seq, scene_id: scene, latent_dim: D as u32, ..LatentMsg::default() };
    m.stamp_ns = u64::from(inp.u16());
    m.flags = u32::from(inp.u8() & 7);
    let v = inp.u8();
    m.view_count = if v >= 250 { u32::from(v) - 250 } else { 1 + u32::from(v) % N_VIEWPOINTS as u32 };
    m.n_cand = u32::from(inp.u8() % 6);
    for i in 0..D {
        m.mu[i] = inp.unit(-3.0, 3.0);
        m.logvar[i] = inp.unit(-8.0, 2.0);
    }
    for j in 0..m.n_cand as usize {
        // Axis-angle about a horizontal axis: a top-down grasp at angle pi (like rho's).
        let (yaw, angle) = (inp.unit(-3.1, 3.1), inp.unit(0.0, std::f32::consts::PI));
        m.cand[j] = [
            inp.unit(-0.1, 0.1),
            inp.unit(-0.1, 0.1),
            inp.unit(0.0, 0.15),
            angle * yaw.cos(),
            angle * yaw.sin(),
            0.0,
            inp.unit(0.0, 0.09),
        ];
    }
    m
}

/// Target `session`: a sequence of inputs decoded from the bytes (structured
/// latents on new and recent scenes with their flags, bursts scored on two
/// threads, feedback and `PROBE` feedback for recent decisions, raw latents
/// and feedback, latents with one field replaced by raw bytes) fed through a
/// [`Session`] writing its MCAP log; every latent must get exactly one answer,
/// and the log must read back complete and replay bit for bit.
pub fn session(fx: &Fixture, data: &[u8]) {
    let mut inp = Input::new(data);
    let log_path = fx.scratch.join("session.mcap");
    let mut cfg = fx.cfg.clone();
    cfg.node.log = log_path.clone();
    cfg.node.threads = 1 + usize::from(inp.u8() & 1);
    let mut s = must(Session::create(&fx.bundle, cfg), "session");
    let mut published: Vec<DecisionMsg> = Vec::new();
    let (mut next_seq, mut next_scene, mut inputs, mut latents) = (0_u64, 0_u64, 0, 0_u64);
    let recent_scene = |inp: &mut Input<'_>, next_scene: &mut u64| -> u64 {
        let b = inp.u8();
        if b < 96 || *next_scene == 0 {
            *next_scene += 1;
            *next_scene - 1
        } else {
            next_scene.saturating_sub(1 + u64::from(b % 4))
        }
    };
    while !inp.is_empty() && inputs < MAX_SESSION_INPUTS {
        let op = inp.u8() % 8;
        let mut batch = Vec::new();
        let mut feedback = None;
        match op {
            0..=2 | 6 => {
                let seq = if inp.u8() < 240 {
                    next_seq += 1;
                    next_seq - 1
                } else {
                    next_seq.saturating_sub(1)
                };
                let scene = recent_scene(&mut inp, &mut next_scene);
                let mut m = structured_latent(&mut inp, seq, scene);
                // A sense response answers the scene's last sense verdict most of the time.
                if published.iter().rev().any(|d| d.scene_id == scene && d.verdict == Verdict::Sense as u32) {
                    m.flags |= LATENT_FLAG_SENSE_RESPONSE * u32::from(inp.u8() & 1);
                }
                if op == 6 {
                    // One field replaced by raw bytes.
                    match inp.u8() % 6 {
                        0 => m.latent_dim = inp.u32(),
                        1 => m.n_cand = inp.u32(),
                        2 => m.view_count = inp.u32(),
                        3 => m.mu[usize::from(inp.u8()) % D] = inp.f32(),
                        4 => m.logvar[usize::from(inp.u8()) % D] = inp.f32(),
                        _ => m.cand[usize::from(inp.u8()) % MAX_CAND][usize::from(inp.u8()) % ACTION_DIM] = inp.f32(),
                    }
                }
                batch.push(m);
            }
            3 => {
                let d = (!published.is_empty()).then(|| published[usize::from(inp.u8()) % published.len()]);
                let sb = inp.u8();
                let mut f = FeedbackMsg {
                    decision_seq: d.map_or(u64::from(inp.u8()), |d| d.seq),
                    scene_id: d.map_or(0, |d| d.scene_id),
                    success: if sb >= 250 { sb } else { sb & 1 },
                    margin: inp.unit(-0.02, 0.05),
                    slip: inp.unit(0.0, 0.02),
                    flags: u32::from(inp.u8()) & (FEEDBACK_FLAG_PROBE | 2),
                    ..FeedbackMsg::default()
                };
                f.stamp_ns = u64::from(inp.u16());
                feedback = Some(f);
            }
            4 => batch.extend(latent_from_bytes(&inp.padded(std::mem::size_of::<LatentMsg>()))),
            5 => feedback = feedback_from_bytes(&inp.padded(std::mem::size_of::<FeedbackMsg>())),
            _ => {
                for _ in 0..1 + inp.u8() % 6 {
                    next_seq += 1;
                    let scene = recent_scene(&mut inp, &mut next_scene);
                    batch.push(structured_latent(&mut inp, next_seq - 1, scene));
                }
            }
        }
        if let Some(f) = feedback {
            let before = published.len();
            let mut sink = |d| {
                published.push(d);
                Ok(())
            };
            must(s.feedback(&f, 1, &mut sink), "feedback");
            assert!(published.len() - before <= 1, "one answer at most per feedback");
            inputs += 1;
        }
        if !batch.is_empty() {
            let before = published.len();
            let timed: Vec<(LatentMsg, u64)> = batch.iter().map(|m| (*m, 1)).collect();
            let mut sink = |d| {
                published.push(d);
                Ok(())
            };
            must(s.latents(&timed, &mut sink), "latents");
            assert_eq!(published.len() - before, batch.len(), "one answer per latent");
            for (m, d) in batch.iter().zip(&published[before..]) {
                assert_eq!((d.seq, d.scene_id, d.stamp_ns), (m.seq, m.scene_id, m.stamp_ns), "answers in order");
            }
            latents += batch.len() as u64;
            inputs += batch.len();
        }
    }
    let counts = s.engine.counts().clone();
    must(s.finish(), "finish");
    assert_eq!(counts.verdicts.iter().sum::<u64>(), latents);
    let log = must(read_log(&log_path), "read the session's log");
    assert!(log.truncated.is_none(), "a finished log is complete: {:?}", log.truncated);
    let summary = inspect(&log);
    assert_eq!(summary["decisions"].as_u64(), Some(latents), "inspect counts every decision");
    let report = must(replay(&log, &fx.bundle, 1), "replay");
    if let Some(d) = report.divergence {
        panic!("the session's log does not replay: {d}");
    }
}

/// One file of a fuzzed bundle: `(index, bytes)`; index 255 removes the file.
fn container(inp: &mut Input<'_>) -> Vec<(u8, Option<Vec<u8>>)> {
    let mut out = Vec::new();
    while !inp.is_empty() && out.len() < 8 {
        let which = inp.u8();
        let len = usize::from(inp.u16());
        if len == 0xffff {
            out.push((which, None));
        } else {
            out.push((which, Some(inp.take(len).to_vec())));
        }
    }
    out
}

const BUNDLE_NAMES: [&str; 6] =
    ["head.json", "head.safetensors", "acquisition.json", "acquisition.safetensors", CALIBRATION, "manifest.json"];

/// The edits of a fuzzed folder: the first byte `m` picks the form. `m % 8 <
/// n` (n = the number of names): the rest of the input is file `names[m % 8]`
/// (so that a mutation inside one file keeps the file whole); `m % 8 == 6`:
/// the file named by the next byte is removed; otherwise records `u8 file,
/// u16 length, bytes` (length 0xffff removes) edit several files.
fn folder_edits(inp: &mut Input<'_>, names: &[&str]) -> Vec<(String, Option<Vec<u8>>)> {
    let name = |i: u8| names[usize::from(i) % names.len()].to_string();
    let m = inp.u8() % 8;
    if usize::from(m) < names.len() {
        vec![(name(m), Some(inp.take(usize::MAX).to_vec()))]
    } else if m == 6 {
        vec![(name(inp.u8()), None)]
    } else {
        container(inp).into_iter().map(|(i, b)| (name(i), b)).collect()
    }
}

/// Target `bundle_dir`: the fixture bundle with files replaced or removed by
/// the input ([`folder_edits`] over head, weights, acquisition files,
/// calibration, manifest; without a replaced `manifest.json` the manifest is
/// regenerated with the right hashes, so that the parsers behind the hash
/// check are reached) and loaded by `Bundle::load`; a bundle that loads must
/// serve one decision and one feedback.
pub fn bundle_dir(fx: &Fixture, data: &[u8]) {
    let mut inp = Input::new(data);
    let mut files = fx.files.clone();
    let mut no_manifest = false;
    for (name, bytes) in folder_edits(&mut inp, &BUNDLE_NAMES) {
        no_manifest |= bytes.is_none() && name == outcome_head::bundle::MANIFEST;
        files.retain(|(n, _)| *n != name);
        if let Some(b) = bytes {
            files.push((name, b));
        }
    }
    let dir = fx.scratch.join("fuzzed-bundle");
    must(write_bundle(&dir, &files), "write the bundle");
    if no_manifest {
        let _ = std::fs::remove_file(dir.join(outcome_head::bundle::MANIFEST));
    }
    let bundle = match Bundle::load(&dir, None) {
        Ok(b) => b,
        Err(e) => {
            assert!(!e.to_string().is_empty());
            return;
        }
    };
    serve_one(&bundle, fx, &mut inp);
}

/// One decision and one feedback on a bundle that loaded (a config that the
/// bundle's regressor refuses is a typed error too).
fn serve_one(bundle: &Bundle, fx: &Fixture, inp: &mut Input<'_>) {
    let mut cfg = fx.cfg.clone();
    let mut n_viewpoints = N_VIEWPOINTS;
    if let Some(acq) = &bundle.acquisition {
        n_viewpoints = acq.n_viewpoints();
        cfg.decision.n_viewpoints = n_viewpoints.min(u32::MAX as usize) as u32;
    }
    let mut engine = match Engine::new(bundle, cfg) {
        Ok(e) => e,
        Err(e) => {
            assert!(!e.to_string().is_empty());
            return;
        }
    };
    let d = bundle.head.latent_dim();
    let mut m = fixture_latent(u64::from(inp.u8()), 1);
    m.latent_dim = d as u32;
    for i in 0..d.min(crate::msg::MAX_LATENT_DIM) {
        m.mu[i] = inp.unit(-2.0, 2.0);
    }
    let mut ws = Workspace::default();
    let out = engine.on_latent(&m, &mut ws);
    check_answer(&m, &out.msg, &out.record, out.reject.is_some(), n_viewpoints);
    let f = FeedbackMsg { decision_seq: m.seq, scene_id: m.scene_id, success: inp.u8() & 1, ..Default::default() };
    let _ = engine.on_feedback(&FeedbackMsg { flags: FEEDBACK_FLAG_PROBE, ..f });
}

/// Target `calibration_json`: the bytes as `calibration.json`; a calibration
/// that parses must write back to the same calibration, drive ACI and an
/// engine (one decision, one feedback).
pub fn calibration_json(fx: &Fixture, data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let cal = match conformal::Calibration::from_json_str(text, "calibration.json") {
        Ok(c) => c,
        Err(e) => {
            assert!(e.to_string().contains("calibration.json"), "errors name the file: {e}");
            return;
        }
    };
    let again = must(conformal::Calibration::from_json_str(&cal.to_json_string(), "again"), "written calibration");
    assert_eq!(again.to_json_string(), cal.to_json_string(), "calibration.json round trip");
    let mut bundle = fx.bundle.clone();
    bundle.calibration = cal;
    serve_one(&bundle, fx, &mut Input::new(data));
}

/// Target `node_toml`: the bytes as `node.toml`; a config that parses must
/// write back to itself and start an engine; within the harness's time
/// budget (K x N_a <= 4096, probe steps x samples <= 4096) it serves one
/// decision and one `PROBE` feedback.
pub fn node_toml(fx: &Fixture, data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let cfg = match NodeConfig::from_toml_str(text, Path::new("node.toml")) {
        Ok(c) => c,
        Err(e) => {
            assert!(e.to_string().contains("node.toml"), "errors name the file: {e}");
            return;
        }
    };
    let written = cfg.to_toml_string();
    let back = NodeConfig::from_toml_str(&written, Path::new("written.toml"))
        .unwrap_or_else(|e| panic!("the written config does not parse: {e}\n{written}"));
    assert_eq!(back, cfg, "node.toml round trip:\n{written}");
    let mut cfg = cfg;
    cfg.decision.n_viewpoints = N_VIEWPOINTS as u32;
    let mut engine = match Engine::new(&fx.bundle, cfg.clone()) {
        Ok(e) => e,
        Err(e) => {
            assert!(!e.to_string().is_empty());
            return;
        }
    };
    if cfg.decision.k.saturating_mul(cfg.decision.n_a.max(MAX_CAND)) > 4096
        || cfg.probe.steps.saturating_mul(cfg.probe.samples) > 4096
    {
        return;
    }
    let mut ws = Workspace::default();
    for seq in 0..3 {
        let m = fixture_latent(seq, 0);
        let out = engine.on_latent(&m, &mut ws);
        check_answer(&m, &out.msg, &out.record, out.reject.is_some(), N_VIEWPOINTS);
        if out.msg.verdict == Verdict::Act as u32 {
            let f = FeedbackMsg { decision_seq: seq, success: 1, flags: FEEDBACK_FLAG_PROBE, ..Default::default() };
            let _ = engine.on_feedback(&f);
        }
    }
}

/// Target `acquisition_json`: `acquisition.json`, `acquisition.safetensors`
/// and `head.json` edited by the input ([`folder_edits`]; the manifest
/// regenerated) loaded by `outcome_head::Acquisition::load`; a regressor that
/// loads must score every viewpoint of a latent, finite or with a typed error.
pub fn acquisition_json(fx: &Fixture, data: &[u8]) {
    let mut inp = Input::new(data);
    let mut files = fx.files.clone();
    for (name, bytes) in folder_edits(&mut inp, &["acquisition.json", "acquisition.safetensors", "head.json"]) {
        files.retain(|(n, _)| *n != name);
        files.extend(bytes.map(|b| (name, b)));
    }
    let dir = fx.scratch.join("fuzzed-acquisition");
    must(write_bundle(&dir, &files), "write the bundle");
    let acq = match outcome_head::Acquisition::load(&dir) {
        Ok(a) => a,
        Err(e) => {
            assert!(!e.to_string().is_empty());
            return;
        }
    };
    let d = acq.latent_dim();
    let mu: Vec<f32> = (0..d).map(|_| inp.unit(-2.0, 2.0)).collect();
    let logvar = vec![-1.0_f32; d];
    let mut out = vec![0.0_f32; acq.n_viewpoints()];
    let mut scratch = outcome_head::AcquisitionScratch::default();
    if acq.scores_into(&mu, &logvar, &mut out, &mut scratch).is_ok() {
        let best = acq.choose(&out);
        assert!(best.is_none_or(|b| b < acq.n_viewpoints()));
    }
}

/// Target `mcap_log`: with the first byte's bit 0 clear, the rest of the
/// bytes are the file; set, they are records (`u8 channel, u16 length,
/// bytes`) written by [`LogWriter::write_raw`] after the fixture's
/// `/ob/config` record (bit 1 set: without it). The file is read as `replay`
/// and `inspect` read it; a log that reads is summarised and replayed against
/// the fixture bundle (within the harness's time budget of a logged config:
/// K <= 64, probe steps x samples <= 256), with a typed error or a report.
pub fn mcap_log(fx: &Fixture, data: &[u8]) {
    let mut inp = Input::new(data);
    let mode = inp.u8();
    let path = fx.scratch.join("fuzzed.mcap");
    if mode & 1 == 0 {
        must(std::fs::write(&path, inp.take(usize::MAX)), "write the log");
    } else {
        let mut w = must(LogWriter::create(&path, 8), "log writer");
        if mode & 2 == 0 {
            let cfg = crate::record::config_record(&fx.bundle, &fx.cfg, "config");
            must(w.write(Channel::Config, &cfg), "config record");
        }
        while !inp.is_empty() {
            let c = Channel::ALL[usize::from(inp.u8()) % Channel::ALL.len()];
            let len = usize::from(inp.u16());
            must(w.write_raw(c, inp.take(len)), "record");
        }
        if mode & 4 == 0 {
            must(w.finish(), "finish");
        } else {
            must(w.flush(), "flush");
        }
    }
    let log = match read_log(&path) {
        Ok(l) => l,
        Err(e) => {
            assert!(e.to_string().contains("fuzzed.mcap"), "errors name the file: {e}");
            return;
        }
    };
    let summary = inspect(&log);
    assert_eq!(summary["messages"].as_u64(), Some(log.messages.len() as u64));
    if let Ok((cfg, _)) = logged_config(&log)
        && (cfg.decision.k > 64 || cfg.probe.steps.saturating_mul(cfg.probe.samples) > 256)
    {
        return;
    }
    match replay(&log, &fx.bundle, 1) {
        Ok(r) => assert!(r.compared <= log.messages.len()),
        Err(e) => assert!(!e.to_string().is_empty()),
    }
}

/// A fuzz target: the fixture and the input bytes.
pub type Target = fn(&Fixture, &[u8]);

/// Every target by name, for the fuzz crate and the regression tests.
pub const TARGETS: [(&str, Target); 8] = [
    ("latent_msg", latent_msg),
    ("feedback_msg", feedback_msg),
    ("session", session),
    ("bundle_dir", bundle_dir),
    ("calibration_json", calibration_json),
    ("node_toml", node_toml),
    ("acquisition_json", acquisition_json),
    ("mcap_log", mcap_log),
];

/// The target called `name`.
pub fn target(name: &str) -> Option<Target> {
    TARGETS.iter().find(|(n, _)| *n == name).map(|(_, f)| *f)
}
