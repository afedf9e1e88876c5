//! Coverage and filtering diagnostics (the paper's coverage and drift tables).

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::scenes::Scenes;
use crate::split::{Filter, PredictionSet};

/// Fraction of `true` in `covered`.
///
/// # Errors
/// [`Error::EmptyInput`] for an empty sequence.
pub fn marginal_coverage(covered: &[bool]) -> Result<f64> {
    if covered.is_empty() {
        return Err(Error::EmptyInput { what: "coverage sequence" });
    }
    Ok(count(covered) as f64 / covered.len() as f64)
}

fn count(covered: &[bool]) -> usize {
    covered.iter().filter(|&&c| c).count()
}

/// The worst coverage over all contiguous windows of one length.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WindowCoverage {
    /// The smallest window coverage.
    pub worst: f64,
    /// Start index of the first window attaining it.
    pub start: usize,
    /// The window length `W`.
    pub window: usize,
}

/// The minimum over all `len - W + 1` windows of length `W` of the window's
/// coverage, in O(len).
///
/// # Errors
/// [`Error::InvalidWindow`] when `window == 0` or `window > covered.len()`.
pub fn worst_window_coverage(covered: &[bool], window: usize) -> Result<WindowCoverage> {
    if window == 0 || window > covered.len() {
        return Err(Error::InvalidWindow { window, len: covered.len() });
    }
    let mut sum = count(&covered[..window]);
    let (mut worst, mut start) = (sum, 0);
    for i in window..covered.len() {
        sum = sum + usize::from(covered[i]) - usize::from(covered[i - window]);
        if sum < worst {
            worst = sum;
            start = i + 1 - window;
        }
    }
    Ok(WindowCoverage { worst: worst as f64 / window as f64, start, window })
}

/// Coverage per contiguous segment and its dispersion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SegmentCoverage {
    /// Coverage of each full segment, in order.
    pub per_segment: Vec<f64>,
    /// Mean of `per_segment`.
    pub mean: f64,
    /// Population standard deviation of `per_segment` (divisor: number of segments).
    pub std: f64,
    /// Trailing elements left out because they do not fill a segment.
    pub dropped: usize,
}

/// Splits `covered` into `len / segment_len` contiguous segments of
/// `segment_len` (the remainder is dropped and reported) and returns each
/// segment's coverage with their mean and population std.
///
/// # Errors
/// [`Error::InvalidWindow`] when `segment_len == 0` or `segment_len > covered.len()`.
pub fn segment_coverage(covered: &[bool], segment_len: usize) -> Result<SegmentCoverage> {
    if segment_len == 0 || segment_len > covered.len() {
        return Err(Error::InvalidWindow { window: segment_len, len: covered.len() });
    }
    let per_segment: Vec<f64> =
        covered.chunks_exact(segment_len).map(|c| count(c) as f64 / segment_len as f64).collect();
    let m = per_segment.len() as f64;
    let mean = per_segment.iter().sum::<f64>() / m;
    let var = per_segment.iter().map(|c| (c - mean).powi(2)).sum::<f64>() / m;
    Ok(SegmentCoverage { per_segment, mean, std: var.sqrt(), dropped: covered.len() % segment_len })
}

/// What a filter does on a set of labelled test scenes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FilterReport {
    /// Test scenes.
    pub n_scenes: usize,
    /// Test pairs (scenes times candidates).
    pub n_pairs: usize,
    /// Fraction of pairs whose label is in their prediction set (empirical
    /// pairwise coverage over all pairs: descriptive, the pairs are clustered).
    pub pair_coverage: f64,
    /// Pairs that passed the filter.
    pub n_accepted: usize,
    /// Fraction of accepted pairs that succeeded; `None` when none was accepted.
    pub singleton_precision: Option<f64>,
    /// Fraction of scenes with an empty filtered set (the system abstains).
    pub abstention_rate: f64,
    /// Fraction of all candidates that passed the filter.
    pub retained_fraction: f64,
    /// Fraction of scenes in which some accepted candidate failed (the event
    /// the selected-action calibrator bounds by `alpha`).
    pub accepted_failure_rate: f64,
}

/// Runs `filter` over labelled test scenes.
///
/// # Errors
/// [`Error::EmptyInput`] when there is no scene.
pub fn evaluate(filter: &Filter, scenes: &Scenes<'_>) -> Result<FilterReport> {
    let n_scenes = scenes.n_scenes();
    if n_scenes == 0 {
        return Err(Error::EmptyInput { what: "test scene set" });
    }
    let (mut covered, mut accepted, mut accepted_ok, mut abstain, mut bad_scenes) =
        (0_usize, 0_usize, 0_usize, 0_usize, 0_usize);
    for (s, y) in scenes.iter() {
        let (mut any, mut any_bad) = (false, false);
        for (&s, &y) in s.iter().zip(y) {
            covered += usize::from(PredictionSet::new(s, filter.q_hat).contains(y));
            if filter.accepts_unchecked(s) {
                any = true;
                accepted += 1;
                accepted_ok += usize::from(y == 1);
                any_bad |= y == 0;
            }
        }
        abstain += usize::from(!any);
        bad_scenes += usize::from(any_bad);
    }
    let n_pairs = scenes.s().len();
    Ok(FilterReport {
        n_scenes,
        n_pairs,
        pair_coverage: covered as f64 / n_pairs as f64,
        n_accepted: accepted,
        singleton_precision: (accepted > 0).then(|| accepted_ok as f64 / accepted as f64),
        abstention_rate: abstain as f64 / n_scenes as f64,
        retained_fraction: accepted as f64 / n_pairs as f64,
        accepted_failure_rate: bad_scenes as f64 / n_scenes as f64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_derived_windows_and_segments() {
        let c = [true, true, false, false, true, true, true, false, true];
        assert_eq!(marginal_coverage(&c).unwrap(), 6.0 / 9.0);
        let w = worst_window_coverage(&c, 3).unwrap();
        assert_eq!((w.worst, w.start), (1.0 / 3.0, 1));
        let w = worst_window_coverage(&c, 9).unwrap();
        assert_eq!((w.worst, w.start), (6.0 / 9.0, 0));
        let seg = segment_coverage(&c, 4).unwrap();
        assert_eq!(seg.per_segment, vec![0.5, 0.75]);
        assert_eq!(seg.mean, 0.625);
        assert_eq!(seg.std, 0.125);
        assert_eq!(seg.dropped, 1);
        assert!(matches!(worst_window_coverage(&c, 0), Err(Error::InvalidWindow { window: 0, len: 9 })));
        assert!(matches!(segment_coverage(&c, 10), Err(Error::InvalidWindow { window: 10, len: 9 })));
        assert!(matches!(marginal_coverage(&[]), Err(Error::EmptyInput { .. })));
    }
}
