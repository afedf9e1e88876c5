//! Validated views of calibration and test data.

use crate::error::{Error, Result};

/// Checks that `s` is a probability: finite and inside `[0, 1]`.
///
/// # Errors
/// [`Error::NonFiniteScore`] or [`Error::ScoreOutOfRange`], with `index`.
pub fn check_probability(index: usize, s: f64) -> Result<()> {
    if !s.is_finite() {
        return Err(Error::NonFiniteScore { index, value: s });
    }
    if !(0.0..=1.0).contains(&s) {
        return Err(Error::ScoreOutOfRange { index, value: s });
    }
    Ok(())
}

/// Checks every element of `s` with [`check_probability`].
///
/// # Errors
/// The first offending element's error.
pub fn check_probabilities(s: &[f64]) -> Result<()> {
    s.iter().enumerate().try_for_each(|(i, &v)| check_probability(i, v))
}

/// Converts integer labels to `0`/`1` bytes.
///
/// # Errors
/// [`Error::InvalidLabel`] for the first value other than 0 or 1.
pub fn labels_from_ints(values: &[i64]) -> Result<Vec<u8>> {
    values
        .iter()
        .enumerate()
        .map(|(index, &label)| match label {
            0 => Ok(0),
            1 => Ok(1),
            _ => Err(Error::InvalidLabel { index, label }),
        })
        .collect()
}

/// Checks that every label is 0 or 1.
///
/// # Errors
/// [`Error::InvalidLabel`] for the first other value.
pub fn check_labels(labels: &[u8]) -> Result<()> {
    match labels.iter().position(|&l| l > 1) {
        Some(index) => Err(Error::InvalidLabel { index, label: i64::from(labels[index]) }),
        None => Ok(()),
    }
}

/// `S` scenes with `n_cand` candidates each: predicted success probabilities
/// `s` and success labels (`1` = success), both row-major `(S, n_cand)`.
/// Construction validates everything, so calibrators can trust it.
#[derive(Debug, Clone, Copy)]
pub struct Scenes<'a> {
    s: &'a [f64],
    success: &'a [u8],
    n_cand: usize,
}

impl<'a> Scenes<'a> {
    /// Validates and wraps row-major `(S, n_cand)` arrays. `S = 0` is allowed
    /// here (calibrating on it is refused with [`Error::EmptyCalibration`]).
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] when `n_cand == 0`, the lengths differ, or
    /// `s.len()` is not a multiple of `n_cand`; [`Error::NonFiniteScore`],
    /// [`Error::ScoreOutOfRange`], [`Error::InvalidLabel`] for bad values.
    pub fn new(s: &'a [f64], success: &'a [u8], n_cand: usize) -> Result<Self> {
        if n_cand == 0 {
            return Err(Error::ShapeMismatch { what: "candidates per scene", expected: 1, found: 0 });
        }
        if success.len() != s.len() {
            return Err(Error::ShapeMismatch { what: "labels (one per s)", expected: s.len(), found: success.len() });
        }
        if !s.len().is_multiple_of(n_cand) {
            return Err(Error::ShapeMismatch {
                what: "s (a whole number of scenes)",
                expected: (s.len() / n_cand + 1) * n_cand,
                found: s.len(),
            });
        }
        check_probabilities(s)?;
        check_labels(success)?;
        Ok(Self { s, success, n_cand })
    }

    /// Number of scenes `S`.
    pub fn n_scenes(&self) -> usize {
        self.s.len() / self.n_cand
    }

    /// Candidates per scene.
    pub fn n_cand(&self) -> usize {
        self.n_cand
    }

    /// All predicted probabilities, row-major.
    pub fn s(&self) -> &'a [f64] {
        self.s
    }

    /// All labels, row-major.
    pub fn success(&self) -> &'a [u8] {
        self.success
    }

    /// Scene `i`: its `s` and labels.
    ///
    /// # Panics
    /// Never for `i < n_scenes()`; out-of-range `i` panics like slice indexing.
    pub fn scene(&self, i: usize) -> (&'a [f64], &'a [u8]) {
        let r = i * self.n_cand..(i + 1) * self.n_cand;
        (&self.s[r.clone()], &self.success[r])
    }

    /// Iterator over scenes.
    pub fn iter(&self) -> impl Iterator<Item = (&'a [f64], &'a [u8])> + '_ {
        self.s.chunks_exact(self.n_cand).zip(self.success.chunks_exact(self.n_cand))
    }
}
