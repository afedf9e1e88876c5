//! Adaptive conformal inference with the anchored target (Eq. aci).
//!
//! `alpha_{t+1} = alpha_t + gamma (alpha - err_t)` with the *fixed* target
//! `alpha`. Each step uses the filter at level `alpha_t`, computed in O(1)
//! from the stored sorted calibration scores by [`Calibration::filter_at`];
//! out-of-range levels fail closed (see [`crate::Regime`]). Without
//! projection, the proposition on anchoring gives the exact identity
//! `mean(err_1..err_T) - alpha = (alpha_1 - alpha_{T+1}) / (gamma T)`, which
//! every [`AciStep`] reports.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::split::{Calibration, Filter, Regime, score};

/// A closed interval the level is projected into after each update.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Projection {
    /// Lower end.
    pub lower: f64,
    /// Upper end.
    pub upper: f64,
}

/// Settings of the recursion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AciConfig {
    /// The fixed target miscoverage `alpha`, in `(0, 1)`.
    pub target: f64,
    /// Step size `gamma > 0`.
    pub gamma: f64,
    /// Initial level `alpha_1` (finite); `None` starts at the target.
    pub alpha_1: Option<f64>,
    /// Optional projection interval; `None` runs the unprojected recursion.
    pub projection: Option<Projection>,
}

/// One step of the recursion, everything a log needs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub struct AciStep {
    /// Step index `t`, starting at 1.
    pub t: u64,
    /// The level used at this step.
    pub alpha_t: f64,
    /// The threshold used at this step (`"inf"` / `"-inf"` in JSON when infinite; [`crate::jsonfloat`]).
    #[serde(with = "crate::jsonfloat")]
    #[cfg_attr(feature = "schemars", schemars(schema_with = "crate::jsonfloat::json_schema"))]
    pub q_hat: f64,
    /// How `q_hat` was obtained.
    pub regime: Regime,
    /// `err_t`: the step miscovered.
    pub err: bool,
    /// `alpha_t + gamma (alpha - err_t)` before projection.
    pub alpha_next_unprojected: f64,
    /// `alpha_{t+1}` after projection (equal to the above without projection).
    pub alpha_next: f64,
    /// The projection moved the level.
    pub projected: bool,
    /// `(1/t) sum err_1..err_t`.
    pub mean_err: f64,
    /// `(alpha_1 - alpha_{t+1}) / (gamma t)`: equals `mean_err - alpha` while
    /// no step was projected.
    pub anchor_gap: f64,
}

/// The state of the recursion between steps.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AciState {
    /// Steps taken so far.
    pub t: u64,
    /// The level the next step will use.
    pub alpha_t: f64,
    /// Miscoverages so far.
    pub n_err: u64,
    /// The settings, with `alpha_1` resolved.
    pub config: AciConfig,
}

/// The ACI recursion over one calibration.
#[derive(Debug, Clone)]
pub struct Aci {
    calibration: Calibration,
    config: AciConfig,
    alpha_1: f64,
    alpha_t: f64,
    t: u64,
    n_err: u64,
}

impl Aci {
    /// Anchored at the calibration's own `alpha`, starting there, unprojected.
    ///
    /// # Errors
    /// [`Error::InvalidGamma`] unless `gamma` is finite and `> 0`.
    pub fn new(calibration: Calibration, gamma: f64) -> Result<Self> {
        let target = calibration.alpha();
        Self::with_config(calibration, AciConfig { target, gamma, alpha_1: None, projection: None })
    }

    /// With explicit settings.
    ///
    /// # Errors
    /// [`Error::InvalidAlpha`] for a target outside `(0, 1)`,
    /// [`Error::InvalidGamma`], [`Error::InvalidLevel`] for a non-finite
    /// `alpha_1`, [`Error::InvalidProjection`].
    pub fn with_config(calibration: Calibration, config: AciConfig) -> Result<Self> {
        crate::rank::check_alpha(config.target)?;
        if !(config.gamma.is_finite() && config.gamma > 0.0) {
            return Err(Error::InvalidGamma { gamma: config.gamma });
        }
        if let Some(p) = config.projection
            && !(p.lower.is_finite() && p.upper.is_finite() && p.lower < p.upper)
        {
            return Err(Error::InvalidProjection { lower: p.lower, upper: p.upper });
        }
        let alpha_1 = config.alpha_1.unwrap_or(config.target);
        if !alpha_1.is_finite() {
            return Err(Error::InvalidLevel { alpha_t: alpha_1 });
        }
        Ok(Self {
            calibration,
            config: AciConfig { alpha_1: Some(alpha_1), ..config },
            alpha_1,
            alpha_t: alpha_1,
            t: 0,
            n_err: 0,
        })
    }

    /// The calibration the levels are computed from.
    pub fn calibration(&self) -> &Calibration {
        &self.calibration
    }

    /// The level the next step uses.
    pub fn alpha_t(&self) -> f64 {
        self.alpha_t
    }

    /// The state, for logging or resuming.
    pub fn state(&self) -> AciState {
        AciState { t: self.t, alpha_t: self.alpha_t, n_err: self.n_err, config: self.config }
    }

    /// The filter at the current level `alpha_t`, O(1).
    pub fn filter(&self) -> Filter {
        // alpha_t stays finite: it starts finite and moves by at most gamma per
        // step (projection keeps it finite too), so filter_at cannot fail; the
        // fallback is the fail-closed full set all the same.
        self.calibration.filter_at(self.alpha_t).unwrap_or(Filter {
            alpha_t: self.alpha_t,
            q_hat: f64::INFINITY,
            regime: Regime::FullSet,
            rule: self.calibration.protocol().rule(),
        })
    }

    /// Advances with a given miscoverage indicator `err_t`.
    pub fn update(&mut self, err: bool) -> AciStep {
        let filter = self.filter();
        self.advance(filter, err)
    }

    /// Advances with the unit score of the step's feedback: `err_t = score > q_hat(alpha_t)`.
    ///
    /// # Errors
    /// [`Error::NonFiniteScore`] when `score` is NaN.
    pub fn observe_score(&mut self, unit_score: f64) -> Result<AciStep> {
        if unit_score.is_nan() {
            return Err(Error::NonFiniteScore { index: 0, value: unit_score });
        }
        let filter = self.filter();
        let err = !filter.covers(unit_score);
        Ok(self.advance(filter, err))
    }

    /// Advances with a labelled pair (one-per-scene and all-pairs protocols):
    /// `err_t = success not in C(s)`.
    ///
    /// # Errors
    /// [`Error::NonFiniteScore`], [`Error::ScoreOutOfRange`], [`Error::InvalidLabel`].
    pub fn observe_pair(&mut self, s: f64, success: u8) -> Result<AciStep> {
        crate::scenes::check_probability(0, s)?;
        crate::scenes::check_labels(&[success])?;
        self.observe_score(score(s, success))
    }

    fn advance(&mut self, filter: Filter, err: bool) -> AciStep {
        let cfg = self.config;
        let e = if err { 1.0 } else { 0.0 };
        let unprojected = self.alpha_t + cfg.gamma * (cfg.target - e);
        let next = match cfg.projection {
            Some(p) => unprojected.clamp(p.lower, p.upper),
            None => unprojected,
        };
        self.t += 1;
        self.n_err += u64::from(err);
        let t = self.t as f64;
        let step = AciStep {
            t: self.t,
            alpha_t: self.alpha_t,
            q_hat: filter.q_hat,
            regime: filter.regime,
            err,
            alpha_next_unprojected: unprojected,
            alpha_next: next,
            projected: next != unprojected,
            mean_err: self.n_err as f64 / t,
            anchor_gap: (self.alpha_1 - next) / (cfg.gamma * t),
        };
        self.alpha_t = next;
        step
    }
}
