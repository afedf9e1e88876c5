//! Split-conformal calibration (Eq. scores), prediction sets (Eq. predset)
//! and the singleton filter (Eq. certset).

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::rank::{check_alpha, conformal_rank, raw_rank};
use crate::scenes::{check_labels, check_probabilities, check_probability};

/// The nonconformity score of Eq. scores: `1 - s` for a success, `s` for a
/// failure. `success` must be 0 or 1 (unchecked here; see [`pair_scores`]).
#[inline]
pub fn score(s: f64, success: u8) -> f64 {
    if success == 1 { 1.0 - s } else { s }
}

/// Eq. scores for every pair, validated.
///
/// # Errors
/// [`Error::ShapeMismatch`] when the lengths differ; [`Error::NonFiniteScore`],
/// [`Error::ScoreOutOfRange`], [`Error::InvalidLabel`] for bad values.
pub fn pair_scores(s: &[f64], success: &[u8]) -> Result<Vec<f64>> {
    if s.len() != success.len() {
        return Err(Error::ShapeMismatch { what: "labels (one per s)", expected: s.len(), found: success.len() });
    }
    check_probabilities(s)?;
    check_labels(success)?;
    Ok(s.iter().zip(success).map(|(&s, &y)| score(s, y)).collect())
}

/// How the calibration units were drawn, as written in `calibration.json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
#[serde(rename_all = "kebab-case")]
pub enum Protocol {
    /// One candidate per scene, picked by a seeded randomisation independent of
    /// outcomes: the marginal pairwise coverage theorem applies.
    OnePerScene,
    /// Every candidate of every scene: the scores are clustered by scene, so
    /// the output is descriptive only (no theorem applies).
    AllPairs,
    /// One max-over-failing-candidates score per scene (see [`crate::SelectedAction`]):
    /// the guarantee covers every accepted candidate, hence the executed one.
    SelectedAction,
}

impl Protocol {
    /// The name written in `calibration.json`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::OnePerScene => "one-per-scene",
            Self::AllPairs => "all-pairs",
            Self::SelectedAction => "selected-action",
        }
    }

    /// Parses the name written in `calibration.json`.
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "one-per-scene" => Some(Self::OnePerScene),
            "all-pairs" => Some(Self::AllPairs),
            "selected-action" => Some(Self::SelectedAction),
            _ => None,
        }
    }

    /// True when no coverage theorem applies to calibrations of this protocol.
    pub fn is_descriptive(self) -> bool {
        self == Self::AllPairs
    }

    /// The test-time acceptance rule of this protocol.
    pub fn rule(self) -> AcceptRule {
        match self {
            Self::OnePerScene | Self::AllPairs => AcceptRule::Singleton,
            Self::SelectedAction => AcceptRule::AboveThreshold,
        }
    }
}

impl std::fmt::Display for Protocol {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Protocol {
    type Err = Error;

    /// [`Protocol::parse`], with [`Error::UnknownProtocol`] for any other name.
    fn from_str(name: &str) -> Result<Self> {
        Self::parse(name).ok_or_else(|| Error::UnknownProtocol { name: name.to_string() })
    }
}

/// When a candidate passes the filter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AcceptRule {
    /// Eq. certset: the prediction set is exactly `{1}`, i.e.
    /// `1 - s <= q_hat` and `s > q_hat`.
    Singleton,
    /// The selected-action rule: `s > q_hat`.
    AboveThreshold,
}

impl AcceptRule {
    /// The kebab-case name (as serialised): `"singleton"` or `"above-threshold"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Singleton => "singleton",
            Self::AboveThreshold => "above-threshold",
        }
    }
}

impl std::fmt::Display for AcceptRule {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The prediction set `C(o, a)` of Eq. predset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PredictionSet {
    /// `{}`: neither label is plausible.
    Empty,
    /// `{0}`: failure only.
    Zero,
    /// `{1}`: success only; the only set that passes the singleton filter.
    One,
    /// `{0, 1}`: ambiguous.
    Both,
}

impl PredictionSet {
    /// `{l in {0,1} : score_l <= q_hat}` with `score_1 = 1 - s`, `score_0 = s`.
    pub fn new(s: f64, q_hat: f64) -> Self {
        match (1.0 - s <= q_hat, s <= q_hat) {
            (false, false) => Self::Empty,
            (false, true) => Self::Zero,
            (true, false) => Self::One,
            (true, true) => Self::Both,
        }
    }

    /// Whether `label` (0 or 1) is in the set.
    pub fn contains(self, label: u8) -> bool {
        match self {
            Self::Empty => false,
            Self::Zero => label == 0,
            Self::One => label == 1,
            Self::Both => label <= 1,
        }
    }

    /// The labels in the set, ascending.
    pub fn labels(self) -> &'static [u8] {
        match self {
            Self::Empty => &[],
            Self::Zero => &[0],
            Self::One => &[1],
            Self::Both => &[0, 1],
        }
    }
}

/// How `q_hat` was obtained at a level `alpha_t`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
#[serde(rename_all = "kebab-case")]
pub enum Regime {
    /// `0 < alpha_t < 1` and the rank `k <= n`: `q_hat` is the `k`-th smallest score.
    OrderStatistic,
    /// `alpha_t <= 0`, or `0 < alpha_t < 1/(n+1)` (rank `n + 1`): `q_hat = +inf`,
    /// every prediction set is `{0, 1}`, nothing is accepted (fails closed).
    FullSet,
    /// `alpha_t >= 1`: `q_hat = -inf`, every prediction set is `{}`, nothing is
    /// accepted (fails closed).
    EmptySet,
}

impl Regime {
    /// The kebab-case name (as serialised): `"order-statistic"`, `"full-set"` or `"empty-set"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::OrderStatistic => "order-statistic",
            Self::FullSet => "full-set",
            Self::EmptySet => "empty-set",
        }
    }
}

impl std::fmt::Display for Regime {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The filter at one level: a threshold `q_hat`, how it was obtained, and the
/// acceptance rule. Cheap to copy; built by [`Calibration::filter`] and
/// [`Calibration::filter_at`] in O(1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Filter {
    /// The level the threshold was computed at.
    pub alpha_t: f64,
    /// The threshold (`+inf` / `-inf` in the fail-closed regimes; `-inf` is also
    /// a legitimate order statistic of selected-action scores).
    #[serde(with = "crate::jsonfloat")]
    pub q_hat: f64,
    /// How `q_hat` was obtained.
    pub regime: Regime,
    /// The acceptance rule.
    pub rule: AcceptRule,
}

impl Filter {
    /// The prediction set of a pair with predicted probability `s`.
    ///
    /// # Errors
    /// [`Error::NonFiniteScore`] / [`Error::ScoreOutOfRange`] for bad `s`.
    pub fn prediction_set(&self, s: f64) -> Result<PredictionSet> {
        check_probability(0, s)?;
        Ok(PredictionSet::new(s, self.q_hat))
    }

    /// Whether a candidate with predicted probability `s` (already validated)
    /// passes. Nothing passes in the fail-closed regimes.
    #[inline]
    pub fn accepts_unchecked(&self, s: f64) -> bool {
        if self.regime != Regime::OrderStatistic {
            return false;
        }
        match self.rule {
            AcceptRule::Singleton => PredictionSet::new(s, self.q_hat) == PredictionSet::One,
            AcceptRule::AboveThreshold => s > self.q_hat,
        }
    }

    /// Whether a candidate with predicted probability `s` passes.
    ///
    /// # Errors
    /// [`Error::NonFiniteScore`] / [`Error::ScoreOutOfRange`] for bad `s`.
    pub fn accepts(&self, s: f64) -> Result<bool> {
        check_probability(0, s)?;
        Ok(self.accepts_unchecked(s))
    }

    /// Pass/fail of each candidate, in order.
    ///
    /// # Errors
    /// [`Error::NonFiniteScore`] / [`Error::ScoreOutOfRange`] (with the index)
    /// for bad `s`.
    pub fn accept_mask(&self, s: &[f64]) -> Result<Vec<bool>> {
        check_probabilities(s)?;
        Ok(s.iter().map(|&v| self.accepts_unchecked(v)).collect())
    }

    /// The filtered set `A_filt`: indices of the candidates that pass, in
    /// order. Empty means abstain.
    ///
    /// # Errors
    /// [`Error::NonFiniteScore`] / [`Error::ScoreOutOfRange`] (with the index)
    /// for bad `s`.
    pub fn filter(&self, s: &[f64]) -> Result<Vec<usize>> {
        check_probabilities(s)?;
        Ok(s.iter().enumerate().filter(|&(_, &v)| self.accepts_unchecked(v)).map(|(i, _)| i).collect())
    }

    /// Whether a unit nonconformity score is covered (`score <= q_hat`): for a
    /// pair, the true label is in the prediction set; for a selected-action
    /// scene score, every accepted candidate succeeds.
    #[inline]
    pub fn covers(&self, unit_score: f64) -> bool {
        unit_score <= self.q_hat
    }
}

/// A calibration: protocol, level, and the `n` unit scores sorted ascending.
/// This is the content of `calibration.json` (docs/conformal.md, "`calibration.json`").
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    pub(crate) alpha: f64,
    pub(crate) protocol: Protocol,
    pub(crate) scores: Vec<f64>,
    pub(crate) rank: usize,
    pub(crate) seed: Option<u64>,
    pub(crate) bundle_hash: Option<String>,
}

impl Calibration {
    /// Builds a calibration from unit scores (any order) at level `alpha`.
    ///
    /// # Errors
    /// [`Error::InvalidAlpha`]; [`Error::EmptyCalibration`] for no scores;
    /// [`Error::InadmissibleScore`] for NaN or `+inf`, or `-inf` outside the
    /// selected-action protocol; [`Error::CalibrationTooSmall`] when
    /// `n < ceil(1/alpha - 1)`.
    pub fn from_scores(protocol: Protocol, mut scores: Vec<f64>, alpha: f64) -> Result<Self> {
        check_alpha(alpha)?;
        if scores.is_empty() {
            return Err(Error::EmptyCalibration);
        }
        let admissible = |x: f64| x.is_finite() || (protocol == Protocol::SelectedAction && x == f64::NEG_INFINITY);
        if let Some(index) = scores.iter().position(|&x| !admissible(x)) {
            return Err(Error::InadmissibleScore { index, value: scores[index], protocol: protocol.as_str() });
        }
        let rank = conformal_rank(scores.len(), alpha)?;
        scores.sort_unstable_by(f64::total_cmp);
        Ok(Self { alpha, protocol, scores, rank, seed: None, bundle_hash: None })
    }

    /// Records the seed of the outcome-independent randomisation.
    pub fn with_seed(mut self, seed: Option<u64>) -> Self {
        self.seed = seed;
        self
    }

    /// Records the hash of the bundle whose head produced the scores.
    pub fn with_bundle_hash(mut self, bundle_hash: Option<String>) -> Self {
        self.bundle_hash = bundle_hash;
        self
    }

    /// The calibrated level `alpha`.
    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// The protocol.
    pub fn protocol(&self) -> Protocol {
        self.protocol
    }

    /// True when no coverage theorem applies (the all-pairs protocol).
    pub fn is_descriptive(&self) -> bool {
        self.protocol.is_descriptive()
    }

    /// Number of calibration units `n`.
    pub fn n(&self) -> usize {
        self.scores.len()
    }

    /// The unit scores, sorted ascending.
    pub fn scores(&self) -> &[f64] {
        &self.scores
    }

    /// The rank `k = ceil((n+1)(1-alpha))` at the calibrated level.
    pub fn rank(&self) -> usize {
        self.rank
    }

    /// The seed of the outcome-independent randomisation, if recorded.
    pub fn seed(&self) -> Option<u64> {
        self.seed
    }

    /// The bundle hash, if recorded.
    pub fn bundle_hash(&self) -> Option<&str> {
        self.bundle_hash.as_deref()
    }

    /// `q_hat` at the calibrated level: the `k`-th smallest score.
    pub fn q_hat(&self) -> f64 {
        self.scores[self.rank - 1]
    }

    /// The filter at the calibrated level.
    pub fn filter(&self) -> Filter {
        Filter { alpha_t: self.alpha, q_hat: self.q_hat(), regime: Regime::OrderStatistic, rule: self.protocol.rule() }
    }

    /// The filter at any level `alpha_t` (an ACI level), in O(1) from the
    /// stored sorted scores. Out of range, it fails closed: `alpha_t <= 0` or
    /// a rank above `n` gives `q_hat = +inf` ([`Regime::FullSet`]), `alpha_t >= 1`
    /// gives `q_hat = -inf` ([`Regime::EmptySet`]); neither accepts anything.
    ///
    /// # Errors
    /// [`Error::InvalidLevel`] when `alpha_t` is not finite.
    pub fn filter_at(&self, alpha_t: f64) -> Result<Filter> {
        if !alpha_t.is_finite() {
            return Err(Error::InvalidLevel { alpha_t });
        }
        let rule = self.protocol.rule();
        let (q_hat, regime) = if alpha_t <= 0.0 {
            (f64::INFINITY, Regime::FullSet)
        } else if alpha_t >= 1.0 {
            (f64::NEG_INFINITY, Regime::EmptySet)
        } else {
            let k = raw_rank(self.scores.len(), alpha_t);
            if k > self.scores.len() as u128 {
                (f64::INFINITY, Regime::FullSet)
            } else {
                // 1 <= k <= n.
                (self.scores[k as usize - 1], Regime::OrderStatistic)
            }
        };
        Ok(Filter { alpha_t, q_hat, regime, rule })
    }
}
