//! The three iceoryx2 payloads of docs/messages.md, their verdicts and reject codes.
//!
//! Every type is `#[repr(C)]`, fixed size, little-endian, and carries a
//! versioned iceoryx2 `type_name`; the Python ctypes twins in
//! `py/sim/src/obsim/msg.py` mirror the field order, and both sides are
//! checked against `schemas/messages.layout.json` (see [`layout`]).

use iceoryx2::prelude::*;

/// Largest latent dimension a [`LatentMsg`] can carry.
pub const MAX_LATENT_DIM: usize = 64;
/// Largest number of candidates a [`LatentMsg`] can carry.
pub const MAX_CAND: usize = 32;
/// Dimension of one action (Eq. action: translation, axis-angle, width).
pub const ACTION_DIM: usize = 7;

/// `flags` bit 0 of a [`LatentMsg`] (`PRIOR_REENCODED`): the prior was
/// re-encoded after a scene-perturbing probe (a new prior, docs/sensing.md).
pub const LATENT_FLAG_REENCODED: u32 = 1;
/// `flags` bit 1 of a [`LatentMsg`] (`SENSE_RESPONSE`): the latent encodes the
/// view set extended by the viewpoint the node named in its sense verdict for
/// this scene (a new prior; needs an outstanding sense verdict, else code 8).
pub const LATENT_FLAG_SENSE_RESPONSE: u32 = 2;
/// `flags` bit 0 of a [`FeedbackMsg`] (`PROBE`): the task continues; the
/// outcome is assimilated as a probe (Eq. tta) and the updated latent is
/// persisted for the scene's next decision.
pub const FEEDBACK_FLAG_PROBE: u32 = 1;

/// One encoded observation, sensor node -> decision node (1448 bytes).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("ob.LatentMsg.v1")]
pub struct LatentMsg {
    /// Sequence number chosen by the sender; the decision's RNG stream id.
    pub seq: u64,
    /// Scene identifier (the sensing budget is per scene).
    pub scene_id: u64,
    /// Sender's CLOCK_MONOTONIC time of publishing, nanoseconds.
    pub stamp_ns: u64,
    /// Number of used entries of `mu` and `logvar`.
    pub latent_dim: u32,
    /// Number of used rows of `cand`; 0 = the node samples N_a from rho.
    pub n_cand: u32,
    /// Number of views fused into this encoding.
    pub view_count: u32,
    /// Bit 0 `PRIOR_REENCODED`, bit 1 `SENSE_RESPONSE` (other bits ignored).
    pub flags: u32,
    /// Encoder mean.
    pub mu: [f32; MAX_LATENT_DIM],
    /// Encoder log-variance.
    pub logvar: [f32; MAX_LATENT_DIM],
    /// Candidate grasps, one action of Eq. action per row.
    pub cand: [[f32; ACTION_DIM]; MAX_CAND],
}

impl Default for LatentMsg {
    fn default() -> Self {
        Self {
            seq: 0,
            scene_id: 0,
            stamp_ns: 0,
            latent_dim: 0,
            n_cand: 0,
            view_count: 0,
            flags: 0,
            mu: [0.0; MAX_LATENT_DIM],
            logvar: [0.0; MAX_LATENT_DIM],
            cand: [[0.0; ACTION_DIM]; MAX_CAND],
        }
    }
}

/// The node's answer to one latent (or to rejected feedback), 96 bytes.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("ob.DecisionMsg.v1")]
pub struct DecisionMsg {
    /// The latent's `seq` (the feedback's `decision_seq` for a feedback reject).
    pub seq: u64,
    /// The latent's `scene_id`.
    pub scene_id: u64,
    /// Echo of the input's `stamp_ns`, so that the sender can time the round trip.
    pub stamp_ns: u64,
    /// [`Verdict`] as u32: 0 act, 1 abstain, 2 sense, 3 rejected.
    pub verdict: u32,
    /// [`RejectCode`] as u32, 0 = none.
    pub reject_code: u32,
    /// Index of the chosen candidate, -1 = none.
    pub action_index: i32,
    /// Viewpoint to acquire (sense verdict), -1 = none.
    pub viewpoint: i32,
    /// Size of the singleton-filtered set.
    pub n_filtered: u32,
    /// Number of candidates scored.
    pub n_cand: u32,
    /// The chosen action (zeros when none).
    pub action: [f32; ACTION_DIM],
    /// Mixture success mean of the reported candidate (Eq. smean).
    pub s: f32,
    /// Mixture success variance of the reported candidate (Eq. svar).
    pub v: f32,
    /// Outcome-space ambiguity U, the mean of v over candidates (Eq. ambiguity).
    pub u: f32,
    /// The conformal threshold at the level used.
    pub q_hat: f32,
    /// The ACI level used.
    pub alpha_t: f32,
}

/// The outcome of an executed grasp, sensor node -> decision node (40 bytes).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("ob.FeedbackMsg.v1")]
pub struct FeedbackMsg {
    /// `seq` of the decision whose action was executed.
    pub decision_seq: u64,
    /// Scene identifier (must match the decision's).
    pub scene_id: u64,
    /// Sender's CLOCK_MONOTONIC time of publishing, nanoseconds.
    pub stamp_ns: u64,
    /// Lift success, 0 or 1.
    pub success: u8,
    /// Padding, sent as zeros.
    pub pad: [u8; 3],
    /// Wrench-space stability margin.
    pub margin: f32,
    /// Post-lift slip magnitude (>= 0).
    pub slip: f32,
    /// Bit 0 `PROBE` (other bits ignored).
    pub flags: u32,
}

/// What the node decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u32)]
pub enum Verdict {
    /// Execute `action`.
    Act = 0,
    /// No candidate passed the singleton filter.
    Abstain = 1,
    /// U > tau_U with sensing budget left: acquire `viewpoint` and re-encode.
    Sense = 2,
    /// The input was malformed; see `reject_code`.
    Rejected = 3,
}

impl Verdict {
    /// All verdicts, in code order.
    pub const ALL: [Verdict; 4] = [Self::Act, Self::Abstain, Self::Sense, Self::Rejected];

    /// Lower-case name used in logs.
    pub fn name(self) -> &'static str {
        match self {
            Self::Act => "act",
            Self::Abstain => "abstain",
            Self::Sense => "sense",
            Self::Rejected => "rejected",
        }
    }

    /// The verdict of a wire code.
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|v| *v as u32 == code)
    }
}

/// Why an input was rejected (verdict 3). Codes below 100 answer a
/// [`LatentMsg`], codes from 100 answer a [`FeedbackMsg`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u32)]
pub enum RejectCode {
    /// `latent_dim` differs from the bundle's d (or exceeds 64).
    LatentDim = 1,
    /// `n_cand` exceeds 32.
    NCand = 2,
    /// A used entry of `mu` or `logvar` is NaN or infinite.
    NonFiniteLatent = 3,
    /// A used entry of `logvar` lies outside the configured band.
    LogvarBand = 4,
    /// A used candidate entry is NaN or infinite.
    NonFiniteCandidate = 5,
    /// A candidate lies outside the action space of Eq. action (|r| >= pi,
    /// width outside [0, max opening], translation outside the workspace).
    CandidateOutOfSpace = 6,
    /// The head produced a non-finite s (should not happen with finite input).
    Internal = 7,
    /// A `SENSE_RESPONSE` latent for a scene without an outstanding sense verdict.
    SenseUnknownScene = 8,
    /// `view_count` is 0 or above `n_viewpoints`.
    ViewpointOutOfRange = 9,
    /// Feedback for a decision the node does not know (never made, or
    /// evicted from the decision memory).
    FeedbackUnknownDecision = 101,
    /// `success` is neither 0 nor 1.
    FeedbackBadSuccess = 102,
    /// `margin` or `slip` is NaN or infinite.
    FeedbackNonFinite = 103,
    /// `slip` is negative.
    FeedbackNegativeSlip = 104,
    /// `scene_id` differs from the decision's.
    FeedbackSceneMismatch = 105,
    /// The decision was not an act verdict, so no action was executed.
    FeedbackNotActed = 106,
    /// Feedback for this decision was already received.
    FeedbackDuplicate = 107,
    /// A `PROBE` feedback whose decision is unknown or was not an act
    /// (takes precedence over 101 and 106 when the `PROBE` bit is set).
    ProbeWithoutDecision = 108,
}

impl RejectCode {
    /// All codes, in code order.
    pub const ALL: [RejectCode; 17] = [
        Self::LatentDim,
        Self::NCand,
        Self::NonFiniteLatent,
        Self::LogvarBand,
        Self::NonFiniteCandidate,
        Self::CandidateOutOfSpace,
        Self::Internal,
        Self::SenseUnknownScene,
        Self::ViewpointOutOfRange,
        Self::FeedbackUnknownDecision,
        Self::FeedbackBadSuccess,
        Self::FeedbackNonFinite,
        Self::FeedbackNegativeSlip,
        Self::FeedbackSceneMismatch,
        Self::FeedbackNotActed,
        Self::FeedbackDuplicate,
        Self::ProbeWithoutDecision,
    ];

    /// Snake-case name used in logs.
    pub fn name(self) -> &'static str {
        match self {
            Self::LatentDim => "latent_dim",
            Self::NCand => "n_cand",
            Self::NonFiniteLatent => "non_finite_latent",
            Self::LogvarBand => "logvar_band",
            Self::NonFiniteCandidate => "non_finite_candidate",
            Self::CandidateOutOfSpace => "candidate_out_of_space",
            Self::Internal => "internal",
            Self::SenseUnknownScene => "sense_unknown_scene",
            Self::ViewpointOutOfRange => "viewpoint_out_of_range",
            Self::FeedbackUnknownDecision => "feedback_unknown_decision",
            Self::FeedbackBadSuccess => "feedback_bad_success",
            Self::FeedbackNonFinite => "feedback_non_finite",
            Self::FeedbackNegativeSlip => "feedback_negative_slip",
            Self::FeedbackSceneMismatch => "feedback_scene_mismatch",
            Self::FeedbackNotActed => "feedback_not_acted",
            Self::FeedbackDuplicate => "feedback_duplicate",
            Self::ProbeWithoutDecision => "probe_without_decision",
        }
    }

    /// The code of a wire value.
    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.into_iter().find(|c| *c as u32 == code)
    }
}

/// The raw bytes of a plain-old-data message (for bit-exact comparison and
/// the `payload` field of the log).
pub fn bytes_of<T: ZeroCopySend + Copy>(msg: &T) -> &[u8] {
    // SAFETY: the message types are #[repr(C)], Copy, contain only integers
    // and floats and no padding except explicit fields (checked by the layout
    // tests), so every byte is initialised.
    unsafe { std::slice::from_raw_parts((msg as *const T).cast::<u8>(), std::mem::size_of::<T>()) }
}

/// The three message types: `#[repr(C)]`, integers, floats and byte arrays
/// only, so that every bit pattern of their size is a valid value.
trait Pod: Copy + Default {}
impl Pod for LatentMsg {}
impl Pod for DecisionMsg {}
impl Pod for FeedbackMsg {}

fn pod_from_bytes<T: Pod>(bytes: &[u8]) -> Option<T> {
    if bytes.len() != std::mem::size_of::<T>() {
        return None;
    }
    let mut msg = T::default();
    // SAFETY: the sizes match and every bit pattern is a valid `T` (see `Pod`).
    unsafe {
        std::ptr::copy_nonoverlapping(bytes.as_ptr(), (&mut msg as *mut T).cast::<u8>(), bytes.len());
    }
    Some(msg)
}

/// A [`DecisionMsg`] from its 96 raw bytes.
pub fn decision_from_bytes(bytes: &[u8]) -> Option<DecisionMsg> {
    pod_from_bytes(bytes)
}

/// A [`LatentMsg`] from its 1448 raw bytes, as a subscriber would see them
/// (any content: validation is the engine's, `decide.rs`).
pub fn latent_from_bytes(bytes: &[u8]) -> Option<LatentMsg> {
    pod_from_bytes(bytes)
}

/// A [`FeedbackMsg`] from its 40 raw bytes (any content, `pad` included).
pub fn feedback_from_bytes(bytes: &[u8]) -> Option<FeedbackMsg> {
    pod_from_bytes(bytes)
}

/// Size, alignment, type name and field offsets of the three messages, the
/// flag bits and the reject codes: the content of
/// `schemas/messages.layout.json` (the Python twins are checked against it).
pub fn layout() -> serde_json::Value {
    use std::mem::{align_of, offset_of, size_of};
    macro_rules! fields {
        ($t:ty; $($f:ident : $ty:expr),* $(,)?) => {
            serde_json::json!([ $( { "name": stringify!($f), "offset": offset_of!($t, $f), "type": $ty } ),* ])
        };
    }
    serde_json::json!({
        "LatentMsg": {
            "type_name": "ob.LatentMsg.v1",
            "size": size_of::<LatentMsg>(),
            "align": align_of::<LatentMsg>(),
            "fields": fields!(LatentMsg; seq: "u64", scene_id: "u64", stamp_ns: "u64", latent_dim: "u32",
                n_cand: "u32", view_count: "u32", flags: "u32", mu: "f32[64]", logvar: "f32[64]",
                cand: "f32[32][7]"),
        },
        "DecisionMsg": {
            "type_name": "ob.DecisionMsg.v1",
            "size": size_of::<DecisionMsg>(),
            "align": align_of::<DecisionMsg>(),
            "fields": fields!(DecisionMsg; seq: "u64", scene_id: "u64", stamp_ns: "u64", verdict: "u32",
                reject_code: "u32", action_index: "i32", viewpoint: "i32", n_filtered: "u32", n_cand: "u32",
                action: "f32[7]", s: "f32", v: "f32", u: "f32", q_hat: "f32", alpha_t: "f32"),
        },
        "FeedbackMsg": {
            "type_name": "ob.FeedbackMsg.v1",
            "size": size_of::<FeedbackMsg>(),
            "align": align_of::<FeedbackMsg>(),
            "fields": fields!(FeedbackMsg; decision_seq: "u64", scene_id: "u64", stamp_ns: "u64",
                success: "u8", pad: "u8[3]", margin: "f32", slip: "f32", flags: "u32"),
        },
        "flags": {
            "LatentMsg": {"PRIOR_REENCODED": LATENT_FLAG_REENCODED, "SENSE_RESPONSE": LATENT_FLAG_SENSE_RESPONSE},
            "FeedbackMsg": {"PROBE": FEEDBACK_FLAG_PROBE},
        },
        "reject_codes": RejectCode::ALL.iter().map(|c| (c.name().to_string(), serde_json::Value::from(*c as u32)))
            .collect::<serde_json::Map<_, _>>(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{offset_of, size_of};

    #[test]
    fn sizes_match_design() {
        assert_eq!(size_of::<LatentMsg>(), 1448);
        assert_eq!(size_of::<DecisionMsg>(), 96);
        assert_eq!(size_of::<FeedbackMsg>(), 40);
        assert_eq!(std::mem::align_of::<LatentMsg>(), 8);
    }

    #[test]
    fn offsets_match_design() {
        assert_eq!(offset_of!(LatentMsg, latent_dim), 24);
        assert_eq!(offset_of!(LatentMsg, flags), 36);
        assert_eq!(offset_of!(LatentMsg, mu), 40);
        assert_eq!(offset_of!(LatentMsg, logvar), 296);
        assert_eq!(offset_of!(LatentMsg, cand), 552);
        assert_eq!(offset_of!(DecisionMsg, verdict), 24);
        assert_eq!(offset_of!(DecisionMsg, action_index), 32);
        assert_eq!(offset_of!(DecisionMsg, n_filtered), 40);
        assert_eq!(offset_of!(DecisionMsg, action), 48);
        assert_eq!(offset_of!(DecisionMsg, s), 76);
        assert_eq!(offset_of!(DecisionMsg, alpha_t), 92);
        assert_eq!(offset_of!(FeedbackMsg, success), 24);
        assert_eq!(offset_of!(FeedbackMsg, margin), 28);
        assert_eq!(offset_of!(FeedbackMsg, flags), 36);
    }

    #[test]
    fn layout_file_is_current() {
        let committed: serde_json::Value =
            serde_json::from_str(include_str!("../schemas/messages.layout.json")).unwrap();
        assert_eq!(
            committed,
            layout(),
            "run `decision-node layout > crates/decision-node/schemas/messages.layout.json`"
        );
    }

    #[test]
    fn codes_round_trip() {
        for c in RejectCode::ALL {
            assert_eq!(RejectCode::from_code(c as u32), Some(c));
        }
        for v in Verdict::ALL {
            assert_eq!(Verdict::from_code(v as u32), Some(v));
        }
        let d = DecisionMsg { seq: 7, s: 0.5, ..Default::default() };
        assert_eq!(decision_from_bytes(bytes_of(&d)), Some(d));
        let l = LatentMsg { seq: 3, n_cand: 2, flags: 9, ..Default::default() };
        assert_eq!(latent_from_bytes(bytes_of(&l)), Some(l));
        let f = FeedbackMsg { decision_seq: 4, success: 1, pad: [1, 2, 3], ..Default::default() };
        assert_eq!(feedback_from_bytes(bytes_of(&f)), Some(f));
        assert_eq!(latent_from_bytes(&[0; 1447]), None);
        assert_eq!(feedback_from_bytes(&[0; 41]), None);
    }
}
