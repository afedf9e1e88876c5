//! The verdict rule of Algorithm 2 as a pure function of the scored
//! candidates and the decision's state (docs/decision-node.md, "One
//! decision", steps 5 and 6): no I/O, no engine, no randomness.
//!
//! 1. U = mean over candidates of v (Eq. ambiguity), summed in f64 in
//!    candidate order.
//! 2. The filtered set: the candidates the conformal filter at the current
//!    level accepts (`conformal::Filter::accepts_unchecked`, Eq. certset;
//!    s is a mean of sigmoids, finite and in [0, 1]).
//! 3. **Sense** when the bundle has an acquisition regressor, U > tau_U and
//!    the scene has sensing budget left; the viewpoint (argmax_b
//!    alpha_omega) is the caller's ([`crate::sensing`]). An outstanding sense
//!    verdict does not by itself suppress another one: with the default
//!    `sense_budget = 1` the budget already does.
//! 4. Otherwise **abstain** when the filtered set is empty, else **act** on
//!    argmax over the filtered set of s - lambda v (ties: the lowest index).
//!
//! The reported candidate (whose s and v the DecisionMsg carries) is the
//! chosen one, or, for sense and abstain, the argmax of s - lambda v over
//! all candidates.

use conformal::Filter;

use crate::msg::Verdict;

/// What the rule reads.
#[derive(Debug, Clone, Copy)]
pub struct RuleInput<'a> {
    /// s per candidate.
    pub s: &'a [f32],
    /// v per candidate (same length).
    pub v: &'a [f32],
    /// The conformal filter at the level this decision uses.
    pub filter: &'a Filter,
    /// Risk aversion lambda (Eq. selection).
    pub lambda: f64,
    /// Ambiguity threshold tau_U (Eq. trigger).
    pub tau_u: f64,
    /// The scene's sense verdicts left (B_sense minus those used).
    pub sense_budget_left: u32,
    /// Whether sense verdicts can be issued (the bundle has acquisition files).
    pub acquisition: bool,
}

/// What the rule decides.
#[derive(Debug, Clone, PartialEq)]
pub struct RuleOutcome {
    /// Act, abstain or sense.
    pub verdict: Verdict,
    /// The candidate acted on (act only).
    pub chosen: Option<usize>,
    /// The candidate whose s and v are reported: `chosen`, else the argmax
    /// of s - lambda v over all candidates (`None` without candidates).
    pub reported: Option<usize>,
    /// The filtered set, in candidate order.
    pub filtered: Vec<usize>,
    /// U.
    pub u: f32,
}

/// U = mean of `v` (f64 sum in order, divided by the count, as f32).
pub fn ambiguity(v: &[f32]) -> f32 {
    (v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64) as f32
}

/// Whether the sense branch applies (step 3 above).
pub fn wants_sense(u: f32, tau_u: f64, sense_budget_left: u32, acquisition: bool) -> bool {
    acquisition && (u as f64) > tau_u && sense_budget_left > 0
}

/// The rule (steps 1 to 4 above).
pub fn rule(input: &RuleInput<'_>) -> RuleOutcome {
    let n = input.s.len();
    let u = ambiguity(input.v);
    let s64: Vec<f64> = input.s.iter().map(|&x| x as f64).collect();
    let filtered: Vec<usize> = (0..n).filter(|&j| input.filter.accepts_unchecked(s64[j])).collect();
    let utility = |j: usize| s64[j] - input.lambda * input.v[j] as f64;
    let argmax = |set: &mut dyn Iterator<Item = usize>| {
        let mut best: Option<usize> = None;
        for j in set {
            if best.is_none_or(|b| utility(j) > utility(b)) {
                best = Some(j);
            }
        }
        best
    };
    let (verdict, chosen) = if wants_sense(u, input.tau_u, input.sense_budget_left, input.acquisition) {
        (Verdict::Sense, None)
    } else if filtered.is_empty() {
        (Verdict::Abstain, None)
    } else {
        (Verdict::Act, argmax(&mut filtered.iter().copied()))
    };
    let reported = chosen.or_else(|| argmax(&mut (0..n)));
    RuleOutcome { verdict, chosen, reported, filtered, u }
}

#[cfg(test)]
mod tests {
    use conformal::{AcceptRule, Regime};

    use super::*;

    /// A singleton filter with threshold `q_hat`: s passes when s > q_hat and 1 - s <= q_hat.
    fn singleton(q_hat: f64) -> Filter {
        Filter { alpha_t: 0.1, q_hat, regime: Regime::OrderStatistic, rule: AcceptRule::Singleton }
    }

    fn input<'a>(s: &'a [f32], v: &'a [f32], filter: &'a Filter) -> RuleInput<'a> {
        RuleInput { s, v, filter, lambda: 0.5, tau_u: 0.05, sense_budget_left: 1, acquisition: true }
    }

    const S: [f32; 4] = [0.95, 0.2, 0.97, 0.9];
    const V_LOW: [f32; 4] = [0.01, 0.02, 0.03, 0.0];
    const V_HIGH: [f32; 4] = [0.1, 0.2, 0.1, 0.2];

    #[test]
    fn act_on_the_best_filtered_candidate() {
        let f = singleton(0.5);
        let out = rule(&input(&S, &V_LOW, &f));
        assert_eq!(out.verdict, Verdict::Act);
        assert_eq!(out.filtered, vec![0, 2, 3]);
        // s - 0.5 v: 0.945, -, 0.955, 0.9: candidate 2.
        assert_eq!((out.chosen, out.reported), (Some(2), Some(2)));
        assert_eq!(out.u, ambiguity(&V_LOW));
        // lambda moves the choice: s - 10 v: 0.85, -, 0.67, 0.9.
        let out = rule(&RuleInput { lambda: 10.0, ..input(&S, &V_LOW, &f) });
        assert_eq!(out.chosen, Some(3));
        // Ties go to the lowest index.
        let out = rule(&input(&[0.9, 0.9], &[0.0, 0.0], &f));
        assert_eq!(out.chosen, Some(0));
    }

    #[test]
    fn abstain_when_nothing_passes_the_filter() {
        // q_hat = 0.05: only s >= 0.95 passes; none here.
        let f = singleton(0.05);
        let s = [0.9, 0.2, 0.8];
        let out = rule(&input(&s, &[0.0; 3], &f));
        assert_eq!(out.verdict, Verdict::Abstain);
        assert!(out.filtered.is_empty() && out.chosen.is_none());
        // The reported candidate is the argmax over all of them.
        assert_eq!(out.reported, Some(0));
        // A fail-closed filter accepts nothing either.
        let closed = Filter { regime: Regime::FullSet, q_hat: f64::INFINITY, ..singleton(0.5) };
        assert_eq!(rule(&input(&S, &V_LOW, &closed)).verdict, Verdict::Abstain);
    }

    #[test]
    fn sense_when_ambiguous_with_budget_and_acquisition() {
        let f = singleton(0.5);
        let out = rule(&input(&S, &V_HIGH, &f));
        assert!(out.u > 0.05);
        assert_eq!(out.verdict, Verdict::Sense);
        // Sense even though candidates pass the filter; nothing is chosen.
        assert_eq!(out.filtered, vec![0, 2, 3]);
        assert_eq!(out.chosen, None);
        assert_eq!(out.reported, Some(2));
        // U must exceed tau_U strictly.
        let at = rule(&RuleInput { tau_u: out.u as f64, ..input(&S, &V_HIGH, &f) });
        assert_eq!(at.verdict, Verdict::Act);
    }

    #[test]
    fn sense_suppressed_by_budget_or_missing_acquisition() {
        let f = singleton(0.5);
        let no_budget = rule(&RuleInput { sense_budget_left: 0, ..input(&S, &V_HIGH, &f) });
        assert_eq!((no_budget.verdict, no_budget.chosen), (Verdict::Act, Some(2)));
        let no_acq = rule(&RuleInput { acquisition: false, ..input(&S, &V_HIGH, &f) });
        assert_eq!((no_acq.verdict, no_acq.chosen), (Verdict::Act, Some(2)));
        // Suppressed sensing falls through to the filter: abstain when nothing passes.
        let strict = singleton(0.01);
        let out = rule(&RuleInput { sense_budget_left: 0, ..input(&S, &V_HIGH, &strict) });
        assert_eq!(out.verdict, Verdict::Abstain);
        // Below tau_U: no sense whatever the budget.
        assert_eq!(rule(&input(&S, &V_LOW, &f)).verdict, Verdict::Act);
    }

    #[test]
    fn the_sense_gate_alone() {
        assert!(wants_sense(0.1, 0.05, 1, true));
        assert!(!wants_sense(0.1, 0.05, 0, true));
        assert!(!wants_sense(0.1, 0.05, 1, false));
        assert!(!wants_sense(0.04, 0.05, 1, true));
        assert!(!wants_sense(f32::NAN, 0.05, 1, true));
    }
}
