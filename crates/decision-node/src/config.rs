//! The node configuration (`configs/node.toml`).
//!
//! Every key is optional and defaults to the value in `configs/node.toml`;
//! unknown keys are refused, and every range check names the file and the
//! dotted key. The full resolved config is written to the `/ob/config`
//! channel of the log, and `replay` rebuilds the node from it.

use std::path::{Path, PathBuf};

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::msg::{MAX_CAND, MAX_LATENT_DIM};

/// The whole config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct NodeConfig {
    /// Runtime settings.
    pub node: NodeSection,
    /// Decision rule (Algorithm 2).
    pub decision: DecisionSection,
    /// Adaptive conformal level (Eq. aci).
    pub aci: AciSection,
    /// The admissible action space a message's candidates must lie in.
    pub action_space: ActionSpaceSection,
    /// The reference measure rho the node samples N_a candidates from when a
    /// latent carries none.
    pub rho: RhoSection,
    /// Probe assimilation (Eq. tta) on `PROBE` feedback (docs/sensing.md).
    pub probe: ProbeSection,
}

/// `[probe]`: the settings of `outcome_head::Head::assimilate_probe`; the KL
/// weight lambda is fixed at 1 (the generalised Bayes update).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ProbeSection {
    /// Assimilate `PROBE` feedback and persist the updated latent per scene;
    /// `false` applies such feedback to ACI only.
    pub enabled: bool,
    /// Projected gradient steps k (1..=1000).
    pub steps: usize,
    /// Reparameterised samples per step (1..=4096).
    pub samples: usize,
    /// Step size on (mu', logvar') (finite, > 0).
    pub step_size: f32,
    /// Trust-region radius delta on ||mu' - mu|| (> 0; `inf` disables it). In
    /// JSON (the `/ob/config` record) `inf` is the string `"inf"`
    /// ([`conformal::jsonfloat`]).
    #[serde(with = "conformal::jsonfloat::f32")]
    #[schemars(schema_with = "conformal::jsonfloat::f32::json_schema")]
    pub trust_radius: f32,
}

impl Default for ProbeSection {
    fn default() -> Self {
        let t = outcome_head::TtaConfig::default();
        Self { enabled: true, steps: t.steps, samples: t.samples, step_size: t.step_size, trust_radius: t.trust_radius }
    }
}

impl ProbeSection {
    /// The update settings, lambda = 1.
    pub fn tta(&self) -> outcome_head::TtaConfig {
        outcome_head::TtaConfig {
            steps: self.steps,
            samples: self.samples,
            step_size: self.step_size,
            trust_radius: self.trust_radius,
            lambda: 1.0,
        }
    }
}

/// `[node]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct NodeSection {
    /// Service prefix: services are `ob/<prefix>/latent|decision|feedback`.
    pub prefix: String,
    /// Node seed: decision `seq` draws its samples from ChaCha20 (seed, seq).
    pub seed: u64,
    /// Threads that score one decision: its K samples are split into
    /// `threads` contiguous blocks, one on the decision thread and one on
    /// each of `threads - 1` workers started once per engine (results do not
    /// depend on it).
    pub threads: usize,
    /// Busy-poll instead of sleeping on the WaitSet (trades a core for latency).
    pub spin: bool,
    /// The MCAP log file (its folder is created).
    pub log: PathBuf,
    /// End the MCAP chunk and flush the file after at most this many messages (1..=64).
    pub flush_every: usize,
    /// Also flush when no message arrived for this long, milliseconds.
    pub flush_idle_ms: u64,
    /// Decisions remembered for feedback (older ones are forgotten).
    pub decision_memory: usize,
    /// iceoryx2 subscriber buffer (samples beyond it overwrite the oldest).
    pub buffer: usize,
    /// Inputs (a latent or a feedback, with everything the node answered to
    /// it) the logger thread may lag behind the decision thread (1..=65536).
    /// When the queue is full the decision thread waits for room (never
    /// drops a record) and counts the wait (`log_queue_blocked`).
    pub log_queue: usize,
    /// The gripper file (the wrench crate's format, e.g. `configs/gripper.toml`) of the hand the
    /// node decides for: required by a bundle whose head is conditioned on the gripper (head.json
    /// `gripper`), refused by one of one gripper. Empty: none.
    #[serde(skip_serializing_if = "path_is_empty")]
    pub gripper: PathBuf,
    /// The gripper descriptor g the head decides for (head.json `gripper.names` order), resolved
    /// from `gripper` at start (`Bundle::apply_gripper`) and logged in `/ob/config`, so a replay
    /// needs no gripper file; given by hand it is used as it is.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gripper_descriptor: Option<Vec<f32>>,
}

fn path_is_empty(p: &Path) -> bool {
    p.as_os_str().is_empty()
}

impl Default for NodeSection {
    fn default() -> Self {
        Self {
            prefix: "default".into(),
            seed: 0,
            threads: 1,
            spin: false,
            log: PathBuf::from("runs/node/decisions.mcap"),
            flush_every: 64,
            flush_idle_ms: 100,
            decision_memory: 4096,
            buffer: 256,
            log_queue: 256,
            gripper: PathBuf::new(),
            gripper_descriptor: None,
        }
    }
}

/// `[decision]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct DecisionSection {
    /// Latent samples per decision K.
    pub k: usize,
    /// Candidates drawn from rho when a latent carries none (N_a, 1..=32).
    pub n_a: usize,
    /// Risk aversion lambda of Eq. selection (>= 0).
    pub lambda: f64,
    /// Ambiguity threshold tau_U of Eq. trigger: a number (>= 0), or
    /// `"bundle"`: the `tau_u` of the bundle's `sensing.json` (written by
    /// `obtrain sense-threshold`), resolved when the engine is built
    /// ([`NodeConfig::resolve`]); the `/ob/config` record has the number.
    pub tau_u: TauU,
    /// Sense verdicts allowed per scene (B_sense).
    pub sense_budget: u32,
    /// Number of viewpoints of the camera ring a sense verdict picks from.
    pub n_viewpoints: u32,
    /// Smallest admissible logvar entry.
    pub logvar_min: f32,
    /// Largest admissible logvar entry.
    pub logvar_max: f32,
}

impl Default for DecisionSection {
    fn default() -> Self {
        Self {
            k: 32,
            n_a: 8,
            lambda: 0.5,
            tau_u: TauU::Value(0.02),
            sense_budget: 1,
            n_viewpoints: 8,
            logvar_min: -20.0,
            logvar_max: 8.0,
        }
    }
}

/// `decision.tau_u`: a number, or the string `"bundle"` (the bundle's
/// `sensing.json`, [`crate::bundle::SENSING`]). Serialised as the number or
/// the string.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TauU {
    /// This threshold.
    Value(f64),
    /// The threshold recorded in the bundle (unresolved until
    /// [`NodeConfig::resolve`]).
    Bundle,
}

impl TauU {
    /// The number, once resolved.
    pub fn value(self) -> Option<f64> {
        match self {
            Self::Value(t) => Some(t),
            Self::Bundle => None,
        }
    }
}

impl From<f64> for TauU {
    fn from(t: f64) -> Self {
        Self::Value(t)
    }
}

impl Serialize for TauU {
    fn serialize<S: serde::Serializer>(&self, ser: S) -> std::result::Result<S::Ok, S::Error> {
        match self {
            Self::Value(t) => ser.serialize_f64(*t),
            Self::Bundle => ser.serialize_str(TAU_U_BUNDLE),
        }
    }
}

impl JsonSchema for TauU {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "TauU".into()
    }
    fn inline_schema() -> bool {
        true
    }
    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "description": "a number, or \"bundle\" (unresolved: the bundle's sensing.json)",
            "oneOf": [{ "type": "number" }, { "const": TAU_U_BUNDLE }],
        })
    }
}

/// The spelling of [`TauU::Bundle`].
pub const TAU_U_BUNDLE: &str = "bundle";

impl<'de> Deserialize<'de> for TauU {
    fn deserialize<D: serde::Deserializer<'de>>(de: D) -> std::result::Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = TauU;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                write!(f, "a number or \"{TAU_U_BUNDLE}\"")
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> std::result::Result<TauU, E> {
                Ok(TauU::Value(v))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> std::result::Result<TauU, E> {
                Ok(TauU::Value(v as f64))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> std::result::Result<TauU, E> {
                Ok(TauU::Value(v as f64))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> std::result::Result<TauU, E> {
                if v == TAU_U_BUNDLE {
                    Ok(TauU::Bundle)
                } else {
                    Err(E::invalid_value(serde::de::Unexpected::Str(v), &self))
                }
            }
        }
        de.deserialize_any(V)
    }
}

/// `[aci]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct AciSection {
    /// Update the level from feedback; `false` keeps the calibrated level.
    pub enabled: bool,
    /// Step size gamma (> 0).
    pub gamma: f64,
    /// Optional projection interval `[lower, upper]` of the level.
    pub projection: Option<[f64; 2]>,
}

impl Default for AciSection {
    fn default() -> Self {
        Self { enabled: true, gamma: 0.005, projection: None }
    }
}

/// `[action_space]`: a candidate outside it is rejected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ActionSpaceSection {
    /// Largest gripper opening w, metres.
    pub max_opening_m: f32,
    /// Lower corner of the workspace box of the translation, metres.
    pub workspace_min_m: [f32; 3],
    /// Upper corner of the workspace box, metres.
    pub workspace_max_m: [f32; 3],
}

impl Default for ActionSpaceSection {
    fn default() -> Self {
        Self { max_opening_m: 0.08, workspace_min_m: [-1.0, -1.0, -0.5], workspace_max_m: [1.0, 1.0, 1.5] }
    }
}

/// How rho draws the rotation of a candidate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum RhoRotation {
    /// Approach straight down (gripper z = -world z) with a uniform yaw.
    TopDown,
    /// A uniformly random rotation (Haar measure).
    Uniform,
}

/// `[rho]`: the scene-independent reference measure of node-sampled candidates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct RhoSection {
    /// Lower corner of the uniform translation box, metres.
    pub translation_min_m: [f32; 3],
    /// Upper corner of the uniform translation box, metres.
    pub translation_max_m: [f32; 3],
    /// Rotation law.
    pub rotation: RhoRotation,
    /// Smallest opening, metres.
    pub width_min_m: f32,
    /// Largest opening, metres.
    pub width_max_m: f32,
}

impl Default for RhoSection {
    /// `outcome_head::Rho::default()`, the one place the default rho is written.
    fn default() -> Self {
        let r = outcome_head::Rho::default();
        Self {
            translation_min_m: r.translation_min_m,
            translation_max_m: r.translation_max_m,
            rotation: match r.rotation {
                outcome_head::RhoRotation::TopDown => RhoRotation::TopDown,
                outcome_head::RhoRotation::Uniform => RhoRotation::Uniform,
            },
            width_min_m: r.width_min_m,
            width_max_m: r.width_max_m,
        }
    }
}

impl RhoSection {
    /// The sampler of this section (`outcome_head::Rho`, the one implementation of rho).
    pub fn to_rho(&self) -> outcome_head::Rho {
        outcome_head::Rho {
            translation_min_m: self.translation_min_m,
            translation_max_m: self.translation_max_m,
            rotation: match self.rotation {
                RhoRotation::TopDown => outcome_head::RhoRotation::TopDown,
                RhoRotation::Uniform => outcome_head::RhoRotation::Uniform,
            },
            width_min_m: self.width_min_m,
            width_max_m: self.width_max_m,
        }
    }
}

impl NodeConfig {
    /// Reads and validates a TOML file.
    ///
    /// # Errors
    /// [`Error::Io`], [`Error::ConfigParse`] (unknown or mistyped key, named by
    /// the TOML reader) or [`Error::ConfigField`] naming the file and key.
    pub fn read(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io { file: path.into(), source })?;
        Self::from_toml_str(&text, path)
    }

    /// Parses and validates TOML text; `path` only names the file in errors.
    ///
    /// # Errors
    /// As [`NodeConfig::read`].
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self> {
        let cfg: Self = toml::from_str(text)
            .map_err(|e| Error::ConfigParse { file: path.into(), message: e.to_string().trim_end().to_string() })?;
        cfg.validate(path)?;
        Ok(cfg)
    }

    /// Checks every range; `path` names the file in errors.
    ///
    /// # Errors
    /// [`Error::ConfigField`] for the first bad key.
    pub fn validate(&self, path: &Path) -> Result<()> {
        let bad =
            |field: &str, reason: String| Err(Error::ConfigField { file: path.into(), field: field.into(), reason });
        let n = &self.node;
        if n.prefix.is_empty() || !n.prefix.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)) {
            return bad("node.prefix", format!("{:?} must be non-empty ASCII letters, digits, - _ .", n.prefix));
        }
        if n.threads == 0 || n.threads > 64 {
            return bad("node.threads", format!("{} is not in 1..=64", n.threads));
        }
        if n.flush_every == 0 || n.flush_every > 64 {
            return bad("node.flush_every", format!("{} is not in 1..=64 (docs/decision-node.md)", n.flush_every));
        }
        if n.flush_idle_ms == 0 {
            return bad("node.flush_idle_ms", "must be positive".into());
        }
        if n.decision_memory == 0 {
            return bad("node.decision_memory", "must be positive".into());
        }
        if n.buffer == 0 || n.buffer > 65536 {
            return bad("node.buffer", format!("{} is not in 1..=65536", n.buffer));
        }
        if n.log_queue == 0 || n.log_queue > 65536 {
            return bad("node.log_queue", format!("{} is not in 1..=65536", n.log_queue));
        }
        if n.log.as_os_str().is_empty() {
            return bad("node.log", "must name a file".into());
        }
        let d = &self.decision;
        if d.k == 0 || d.k > 4096 {
            return bad("decision.k", format!("{} is not in 1..=4096", d.k));
        }
        if d.n_a == 0 || d.n_a > MAX_CAND {
            return bad("decision.n_a", format!("{} is not in 1..={MAX_CAND}", d.n_a));
        }
        if !(d.lambda.is_finite() && d.lambda >= 0.0) {
            return bad("decision.lambda", format!("{} must be finite and >= 0", d.lambda));
        }
        if let TauU::Value(t) = d.tau_u
            && !(t.is_finite() && t >= 0.0)
        {
            return bad("decision.tau_u", format!("{t} must be finite and >= 0 (or \"bundle\")"));
        }
        if d.n_viewpoints == 0 {
            return bad("decision.n_viewpoints", "must be positive".into());
        }
        if !(d.logvar_min.is_finite() && d.logvar_max.is_finite() && d.logvar_min < d.logvar_max) {
            return bad("decision.logvar_min", format!("[{}, {}] is not a finite band", d.logvar_min, d.logvar_max));
        }
        let a = &self.aci;
        if !(a.gamma.is_finite() && a.gamma > 0.0) {
            return bad("aci.gamma", format!("{} must be finite and > 0", a.gamma));
        }
        if let Some([lo, hi]) = a.projection
            && !(lo.is_finite() && hi.is_finite() && lo < hi)
        {
            return bad("aci.projection", format!("[{lo}, {hi}] is not an interval"));
        }
        let s = &self.action_space;
        if !(s.max_opening_m.is_finite() && s.max_opening_m > 0.0) {
            return bad("action_space.max_opening_m", format!("{} must be positive", s.max_opening_m));
        }
        if (0..3).any(|i| s.workspace_min_m[i].partial_cmp(&s.workspace_max_m[i]) != Some(std::cmp::Ordering::Less)) {
            return bad("action_space.workspace_min_m", "each coordinate must be below workspace_max_m".into());
        }
        let r = &self.rho;
        if (0..3).any(|i| r.translation_min_m[i].partial_cmp(&r.translation_max_m[i]).is_none_or(|o| o.is_gt())) {
            return bad("rho.translation_min_m", "each coordinate must be <= translation_max_m".into());
        }
        if (0..3)
            .any(|i| r.translation_min_m[i] < s.workspace_min_m[i] || r.translation_max_m[i] > s.workspace_max_m[i])
        {
            return bad("rho.translation_max_m", "the rho box must lie inside the action_space workspace".into());
        }
        if !(r.width_min_m >= 0.0 && r.width_min_m <= r.width_max_m && r.width_max_m <= s.max_opening_m) {
            return bad(
                "rho.width_max_m",
                format!("need 0 <= width_min_m <= width_max_m <= max_opening_m ({})", s.max_opening_m),
            );
        }
        let p = &self.probe;
        if p.steps == 0 || p.steps > 1000 {
            return bad("probe.steps", format!("{} is not in 1..=1000", p.steps));
        }
        if p.samples == 0 || p.samples > 4096 {
            return bad("probe.samples", format!("{} is not in 1..=4096", p.samples));
        }
        if !(p.step_size.is_finite() && p.step_size > 0.0) {
            return bad("probe.step_size", format!("{} must be finite and > 0", p.step_size));
        }
        if p.trust_radius.is_nan() || p.trust_radius <= 0.0 {
            return bad("probe.trust_radius", format!("{} must be > 0 (inf disables it)", p.trust_radius));
        }
        Ok(())
    }

    /// Resolves what the config takes from the bundle: `decision.tau_u =
    /// "bundle"` becomes the `tau_u` of the bundle's `sensing.json`. Returns
    /// where the threshold came from (`"config"` or `"bundle"`).
    ///
    /// # Errors
    /// [`Error::BundleField`] naming `sensing.json` and `decision.tau_u` when
    /// the config asks for the bundle's threshold and the bundle has none.
    pub fn resolve(&mut self, bundle: &crate::bundle::Bundle) -> Result<&'static str> {
        if self.decision.tau_u != TauU::Bundle {
            return Ok("config");
        }
        let Some(s) = &bundle.sensing else {
            return Err(Error::BundleField {
                file: bundle.dir.join(crate::bundle::SENSING),
                field: "decision.tau_u".into(),
                reason: format!(
                    "the node config says decision.tau_u = \"{TAU_U_BUNDLE}\" and the bundle has no {} \
                     (written by `obtrain sense-threshold`); give a number or add the file",
                    crate::bundle::SENSING
                ),
            });
        };
        self.decision.tau_u = TauU::Value(s.tau_u);
        Ok("bundle")
    }

    /// The config as TOML text.
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }
}

/// Checks a latent dimension against the message capacity.
pub fn latent_dim_fits(d: usize) -> bool {
    d > 0 && d <= MAX_LATENT_DIM
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn committed_default_config_parses_and_equals_defaults() {
        let text = include_str!("../../../configs/node.toml");
        let cfg = NodeConfig::from_toml_str(text, Path::new("configs/node.toml")).unwrap();
        assert_eq!(cfg, NodeConfig::default());
    }

    #[test]
    fn bad_values_name_the_key() {
        let p = Path::new("x.toml");
        let err = NodeConfig::from_toml_str("[decision]\nk = 0\n", p).unwrap_err().to_string();
        assert!(err.contains("x.toml") && err.contains("decision.k"), "{err}");
        let err = NodeConfig::from_toml_str("[node]\nflush_every = 65\n", p).unwrap_err().to_string();
        assert!(err.contains("node.flush_every"), "{err}");
        let err = NodeConfig::from_toml_str("[node]\nlog_queue = 0\n", p).unwrap_err().to_string();
        assert!(err.contains("x.toml") && err.contains("node.log_queue"), "{err}");
        let err = NodeConfig::from_toml_str("[decision]\nbogus = 1\n", p).unwrap_err().to_string();
        assert!(err.contains("x.toml") && err.contains("bogus"), "{err}");
        let err = NodeConfig::from_toml_str("[decision]\nlambda = \"a\"\n", p).unwrap_err().to_string();
        assert!(err.contains("lambda"), "{err}");
    }

    #[test]
    fn probe_section_refuses_unknown_keys_and_bad_values() {
        let p = Path::new("x.toml");
        let ok = NodeConfig::from_toml_str("[probe]\nsteps = 3\ntrust_radius = inf\n", p).unwrap();
        assert_eq!((ok.probe.steps, ok.probe.trust_radius, ok.probe.tta().lambda), (3, f32::INFINITY, 1.0));
        for (text, field) in [
            ("[probe]\nsteps = 0\n", "probe.steps"),
            ("[probe]\nsamples = 5000\n", "probe.samples"),
            ("[probe]\nstep_size = -0.1\n", "probe.step_size"),
            ("[probe]\nstep_size = nan\n", "probe.step_size"),
            ("[probe]\ntrust_radius = 0.0\n", "probe.trust_radius"),
        ] {
            let err = NodeConfig::from_toml_str(text, p).unwrap_err().to_string();
            assert!(err.contains("x.toml") && err.contains(field), "{text}: {err}");
        }
        let err = NodeConfig::from_toml_str("[probe]\nlambda = 0.1\n", p).unwrap_err().to_string();
        assert!(err.contains("lambda") && err.contains("unknown field"), "{err}");
        let err = NodeConfig::from_toml_str("[probe]\nenabled = 1\n", p).unwrap_err().to_string();
        assert!(err.contains("enabled"), "{err}");
    }

    /// `probe.trust_radius = inf` is logged as the string `"inf"` (it was
    /// `null`, which replay could not read back) and reads back from the JSON
    /// of the `/ob/config` record and from TOML (a number, or the string).
    #[test]
    fn an_infinite_trust_radius_round_trips_through_json() {
        let p = Path::new("x.toml");
        let cfg = NodeConfig::from_toml_str("[probe]\ntrust_radius = inf\n", p).unwrap();
        let v = serde_json::to_value(&cfg).unwrap();
        assert_eq!(v["probe"]["trust_radius"], "inf");
        let back: NodeConfig = serde_json::from_value(v).unwrap();
        assert_eq!(back, cfg);
        let finite = serde_json::to_string(&NodeConfig::default().probe).unwrap();
        assert!(finite.contains(&format!("\"trust_radius\":{}", NodeConfig::default().probe.trust_radius)), "{finite}");
        let quoted = NodeConfig::from_toml_str("[probe]\ntrust_radius = \"inf\"\n", p).unwrap();
        assert_eq!(quoted.probe.trust_radius, f32::INFINITY);
        let err = NodeConfig::from_toml_str("[probe]\ntrust_radius = \"Infinity\"\n", p).unwrap_err().to_string();
        assert!(err.contains("trust_radius"), "{err}");
    }
}
