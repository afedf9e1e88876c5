//! Named regressions (docs/contracts.md, "Named regressions") owned by this crate.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: panics are failures

mod common;

use common::{SplitMix64, simulate_scenes};
use conformal::{
    Aci, AciConfig, Calibration, Calibrator, Error, OnePerScene, PredictionSet, Protocol, Regime, Scenes,
    conformal_rank, score,
};

/// numpy's default `np.quantile(x, q)` ("linear", type 7): `h = (n-1) q`,
/// interpolated between the neighbouring order statistics of sorted `x`.
fn numpy_linear_quantile(sorted: &[f64], q: f64) -> f64 {
    let h = (sorted.len() - 1) as f64 * q;
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
}

/// numpy `method="higher"`: the order statistic at `ceil((n-1) q)`.
fn numpy_higher_quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).ceil() as usize]
}

// Paper, section "Pairwise Conformal Filtering and Abstention" (Eq. scores and
// the text after it): q_hat is the ceil((n+1)(1-alpha))-th smallest score, an
// order statistic; interpolation returns a value strictly below the required
// rank whenever the level falls between ranks and silently under-covers.
#[test]
fn quantile_is_order_statistic() {
    // Constructed case: n = 19 scores 1/20 .. 19/20, alpha = 0.1.
    let scores: Vec<f64> = (1..=19).map(|i| f64::from(i) / 20.0).collect();
    let cal = Calibration::from_scores(Protocol::OnePerScene, scores.clone(), 0.1).unwrap();
    assert_eq!(cal.rank(), 18); // ceil(20 * 0.9)
    assert_eq!(cal.q_hat(), 0.9);
    assert!(cal.scores().contains(&cal.q_hat()));
    let interp = numpy_linear_quantile(&scores, 0.9); // h = 16.2
    assert!((interp - 0.86).abs() < 1e-12, "{interp}");
    assert!(interp < cal.q_hat());

    // Measured under-coverage. With U(0,1) scores the coverage of a threshold
    // q, given the calibration draw, is exactly q; average it over draws.
    let mut rng = SplitMix64(11);
    let draws = 4000;
    let (mut cov_order, mut cov_interp) = (0.0, 0.0);
    for _ in 0..draws {
        let mut x: Vec<f64> = (0..19).map(|_| rng.uniform()).collect();
        x.sort_by(f64::total_cmp);
        let cal = Calibration::from_scores(Protocol::OnePerScene, x.clone(), 0.1).unwrap();
        cov_order += cal.q_hat();
        cov_interp += numpy_linear_quantile(&x, 0.9);
    }
    cov_order /= f64::from(draws);
    cov_interp /= f64::from(draws);
    // Exact expectations: 18/20 = 0.9 and 0.8 * 17/20 + 0.2 * 18/20 = 0.86;
    // the standard error of each mean is about 0.001.
    assert!((cov_order - 0.9).abs() < 0.005, "order statistic {cov_order}");
    assert!((cov_interp - 0.86).abs() < 0.005, "interpolated {cov_interp}");
    assert!(cov_interp < 0.9 - 0.03, "interpolation under-covers");

    // The two-step form (level ceil((n+1)(1-alpha))/n, then numpy "higher")
    // is one rank too high at n = 35, alpha = 0.2: rank 30 instead of 29.
    let s35: Vec<f64> = (1..=35).map(f64::from).collect();
    assert_eq!(conformal_rank(35, 0.2).unwrap(), 29);
    let two_step = numpy_higher_quantile(&s35, 29.0 / 35.0);
    assert_eq!(two_step, 30.0);
    let cal = Calibration::from_scores(Protocol::OnePerScene, s35, 0.2).unwrap();
    assert_eq!(cal.q_hat(), 29.0);
}

// Paper, section "Pairwise Conformal Filtering and Abstention": "The
// construction is non-vacuous only when n >= ceil(1/alpha - 1); below that no
// finite q_hat retains a singleton and the implementation refuses rather than
// clamps."
#[test]
fn refuses_small_calibration() {
    for (alpha, required) in [(0.1, 9_usize), (0.05, 19), (0.2, 4), (0.02, 49)] {
        let short: Vec<f64> = (0..required - 1).map(|i| i as f64 / 100.0).collect();
        match Calibration::from_scores(Protocol::OnePerScene, short, alpha) {
            Err(Error::CalibrationTooSmall { n, alpha: a, required: r }) => {
                assert_eq!(n, required - 1);
                assert_eq!(a, alpha);
                assert_eq!(r, required as u64);
            }
            other => panic!("alpha {alpha}: expected refusal, got {other:?}"),
        }
        // At the boundary the rank is n itself: q_hat is the largest score,
        // a real order statistic, not a clamp.
        let enough: Vec<f64> = (0..required).map(|i| i as f64 / 100.0).collect();
        let cal = Calibration::from_scores(Protocol::OnePerScene, enough, alpha).unwrap();
        assert_eq!(cal.rank(), required);
        assert_eq!(cal.q_hat(), (required - 1) as f64 / 100.0);
    }
    // Through a calibrator, on scenes: 8 scenes at alpha = 0.1 are refused.
    let s = [0.9; 8];
    let y = [1_u8; 8];
    let scenes = Scenes::new(&s, &y, 1).unwrap();
    assert!(matches!(
        OnePerScene { seed: 0 }.calibrate(&scenes, 0.1),
        Err(Error::CalibrationTooSmall { n: 8, required: 9, .. })
    ));
}

// Paper, section "Pairwise Conformal Filtering and Abstention", Eq. certset and
// the paragraph after it: checking only 1 - s <= q_hat admits any action whose
// set is the ambiguous {0,1}; at q_hat = 0.68 that admits the whole band
// s in [0.32, 0.68], including a coin flip; the singleton rule fails closed.
#[test]
fn singleton_not_upper_test() {
    // n = 10 at alpha = 0.1: rank ceil(11 * 0.9) = 10, the largest score.
    let mut scores: Vec<f64> = (1..=9).map(|i| 0.05 * f64::from(i)).collect();
    scores.push(0.68);
    let cal = Calibration::from_scores(Protocol::OnePerScene, scores, 0.1).unwrap();
    let filter = cal.filter();
    let q = filter.q_hat;
    assert_eq!(q, 0.68);

    let upper_test = |s: f64| 1.0 - s <= q;
    assert!(upper_test(0.5));
    assert_eq!(filter.prediction_set(0.5).unwrap(), PredictionSet::Both);
    assert!(!filter.accepts(0.5).unwrap());

    let mut band = 0;
    for i in 0..=1000 {
        let s = f64::from(i) / 1000.0;
        let set = filter.prediction_set(s).unwrap();
        if (0.33..=0.68).contains(&s) {
            band += 1;
            assert!(upper_test(s), "s = {s}");
            assert_eq!(set, PredictionSet::Both, "s = {s}");
            assert!(!filter.accepts(s).unwrap(), "s = {s}");
        }
        if s > q {
            assert_eq!(set, PredictionSet::One, "s = {s}");
            assert!(filter.accepts(s).unwrap());
        }
    }
    assert_eq!(band, 351);
    // Filtering candidates: only the confident one passes.
    assert_eq!(filter.filter(&[0.5, 0.32, 0.68, 0.69, 0.95]).unwrap(), vec![3, 4]);
}

/// Streams (s, y) where the world has become more predictable than the
/// calibrated model: the true success probability is the model's logit
/// sharpened by a factor ramping from 1 to 10 over the first 100 steps.
fn drifting_stream(rng: &mut SplitMix64, t: usize) -> (f64, u8) {
    let s = rng.uniform().clamp(1e-9, 1.0 - 1e-9);
    let sharp = 1.0 + 9.0 * (t.min(100) as f64) / 100.0;
    let logit = (s / (1.0 - s)).ln() * sharp;
    let p = 1.0 / (1.0 + (-logit).exp());
    (s, rng.bernoulli(p))
}

// Paper, section "Pairwise Conformal Filtering and Abstention", Eq. aci and the
// proposition on anchoring with a bounded level sequence: with the fixed target,
// mean(err) - alpha = (alpha_1 - alpha_{T+1}) / (gamma T); replacing the target
// by the mutating level gives the open-loop coefficient 1 + gamma and collapses
// a 90% target.
#[test]
fn aci_anchored_target() {
    let mut rng = SplitMix64(2024);
    let (s, y) = simulate_scenes(&mut rng, 1000, 1);
    let scenes = Scenes::new(&s, &y, 1).unwrap();
    let cal = OnePerScene { seed: 1 }.calibrate(&scenes, 0.1).unwrap();
    let (gamma, t_max) = (0.05, 2000_usize);
    let stream: Vec<(f64, u8)> = (0..t_max).map(|t| drifting_stream(&mut rng, t)).collect();

    // Anchored recursion (the library).
    let mut aci =
        Aci::with_config(cal.clone(), AciConfig { target: 0.1, gamma, alpha_1: None, projection: None }).unwrap();
    let mut anchored_cov = Vec::with_capacity(t_max);
    let mut last = None;
    for &(s, y) in &stream {
        let step = aci.observe_pair(s, y).unwrap();
        assert!(!step.projected);
        anchored_cov.push(!step.err);
        last = Some(step);
    }
    let last = last.unwrap();
    let mean_err = anchored_cov.iter().filter(|&&c| !c).count() as f64 / t_max as f64;
    let bound = (0.1 - last.alpha_next).abs() / (gamma * t_max as f64);
    // The identity holds (up to rounding in the level updates) and the gap is small.
    assert!(
        (mean_err - 0.1 - (0.1 - last.alpha_next) / (gamma * t_max as f64)).abs() < 1e-9,
        "identity: mean err {mean_err}, alpha_T+1 {}",
        last.alpha_next
    );
    assert!((mean_err - 0.1).abs() <= bound + 1e-12);
    assert!((last.mean_err - 0.1 - last.anchor_gap).abs() < 1e-9);
    assert!(bound < 0.01, "bound {bound}");
    let late_anchored = anchored_cov[1000..].iter().filter(|&&c| c).count() as f64 / 1000.0;
    assert!((late_anchored - 0.9).abs() < 0.03, "anchored late coverage {late_anchored}");

    // Mutating target: alpha_{t+1} = alpha_t + gamma (alpha_t - err_t).
    let mut alpha_t = 0.1_f64;
    let mut mutating_cov = Vec::with_capacity(t_max);
    for &(s, y) in &stream {
        let filter = cal.filter_at(alpha_t).unwrap();
        let err = !filter.covers(score(s, y));
        mutating_cov.push(!err);
        alpha_t += gamma * (alpha_t - f64::from(u8::from(err)));
    }
    let window = 50;
    let collapse = (window..=t_max)
        .find(|&t| mutating_cov[t - window..t].iter().filter(|&&c| c).count() as f64 / (window as f64) < 0.05);
    let collapse = collapse.expect("mutating target never collapsed");
    assert!(collapse <= 600, "collapsed only at step {collapse}");
    let late_mutating = mutating_cov[1000..].iter().filter(|&&c| c).count() as f64 / 1000.0;
    assert!(late_mutating <= 0.01, "mutating late coverage {late_mutating}");
    // It ran away past 1, where the filter fails closed with empty sets.
    assert!(alpha_t > 1.0);
    assert_eq!(cal.filter_at(alpha_t).unwrap().regime, Regime::EmptySet);
    eprintln!(
        "aci_anchored_target: anchored late coverage {late_anchored:.4}, mean err {mean_err:.4}, \
         bound {bound:.5}; mutating collapse at step {collapse}, late coverage {late_mutating:.4}"
    );
}
