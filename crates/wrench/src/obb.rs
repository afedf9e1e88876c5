//! Oriented bounding boxes of an object's vertices.
//!
//! Two fits are available: parry's covariance box ([`fit_obb_pca`], the
//! eigenvectors of the point covariance; it bounds the points but is not the
//! smallest box) and a PCA box refined over rotations ([`fit_obb_refined`]:
//! coordinate descent on the box volume over rotations about the box's own
//! axes, from five starts). [`fit_obb`] runs both and keeps the smaller
//! volume, so it is never looser than either; `docs/wrench.md` reports the
//! volume ratio on the 13 LIBERO objects.

use crate::error::Error;
use parry3d_f64::math::{Pose, Rotation, Vector};

/// Which fit produced a box.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObbMethod {
    /// parry's `utils::obb` (covariance eigenvectors).
    ParryPca,
    /// PCA start refined by coordinate descent over rotations.
    RefinedPca,
}

impl ObbMethod {
    /// The name reported with a box: `"parry_pca"` or `"refined_pca"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::ParryPca => "parry_pca",
            Self::RefinedPca => "refined_pca",
        }
    }
}

impl std::fmt::Display for ObbMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Which fit to run, chosen by name: `"best"` ([`fit_obb`]), `"pca"`
/// ([`fit_obb_pca`]) or `"refined"` ([`fit_obb_refined`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ObbFit {
    /// The tighter of the two fits.
    #[default]
    Best,
    /// parry's covariance box.
    Pca,
    /// The PCA box refined over rotations.
    Refined,
}

impl ObbFit {
    /// The name [`std::str::FromStr`] accepts.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Best => "best",
            Self::Pca => "pca",
            Self::Refined => "refined",
        }
    }

    /// Runs this fit on `points`.
    ///
    /// # Errors
    /// As [`fit_obb`].
    pub fn fit(self, points: &[[f64; 3]]) -> Result<Obb, Error> {
        match self {
            Self::Best => fit_obb(points),
            Self::Pca => fit_obb_pca(points),
            Self::Refined => fit_obb_refined(points),
        }
    }
}

impl std::str::FromStr for ObbFit {
    type Err = Error;

    /// `"best"`, `"pca"` or `"refined"`; anything else is [`Error::UnknownObbFit`].
    fn from_str(name: &str) -> Result<Self, Error> {
        [Self::Best, Self::Pca, Self::Refined]
            .into_iter()
            .find(|f| f.as_str() == name)
            .ok_or_else(|| Error::UnknownObbFit { name: name.to_string() })
    }
}

/// An oriented bounding box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obb {
    /// World (or mesh) frame from box frame: box centre and axes.
    pub world_from_box: Pose,
    /// Half-extents along the box axes, metres.
    pub half_extents_m: [f64; 3],
    /// The fit that produced it.
    pub method: ObbMethod,
}

impl Obb {
    /// Box volume, cubic metres.
    pub fn volume(&self) -> f64 {
        8.0 * self.half_extents_m.iter().product::<f64>()
    }

    /// Box centre, metres.
    pub fn center_m(&self) -> [f64; 3] {
        let t = self.world_from_box.translation;
        [t.x, t.y, t.z]
    }

    /// Rotation matrix (row-major) whose columns are the box axes.
    pub fn rotation_matrix(&self) -> [[f64; 3]; 3] {
        let q = self.world_from_box.rotation;
        let cols = [q * Vector::X, q * Vector::Y, q * Vector::Z];
        [[cols[0].x, cols[1].x, cols[2].x], [cols[0].y, cols[1].y, cols[2].y], [cols[0].z, cols[1].z, cols[2].z]]
    }

    /// Orientation as an axis-angle vector (the `r` of Eq. state), radians.
    pub fn axis_angle(&self) -> [f64; 3] {
        let r = self.world_from_box.rotation.to_scaled_axis();
        [r.x, r.y, r.z]
    }

    /// Whether `p` (same frame as the box pose) lies in the box, up to `tol_m`.
    pub fn contains(&self, p: [f64; 3], tol_m: f64) -> bool {
        let q = self.world_from_box.inverse_transform_point(Vector::new(p[0], p[1], p[2]));
        let e = self.half_extents_m;
        q.x.abs() <= e[0] + tol_m && q.y.abs() <= e[1] + tol_m && q.z.abs() <= e[2] + tol_m
    }
}

fn validate(points: &[[f64; 3]]) -> Result<Vec<Vector>, Error> {
    if points.is_empty() {
        return Err(Error::EmptyPointSet);
    }
    points
        .iter()
        .enumerate()
        .map(|(index, p)| {
            if p.iter().all(|v| v.is_finite()) {
                Ok(Vector::new(p[0], p[1], p[2]))
            } else {
                Err(Error::NonFinitePoint { index })
            }
        })
        .collect()
}

/// parry's covariance box of the points.
pub fn fit_obb_pca(points: &[[f64; 3]]) -> Result<Obb, Error> {
    let pts = validate(points)?;
    let (pose, cuboid) = parry3d_f64::utils::obb(&pts);
    // Re-measure the extents in the returned frame: this also makes the
    // centre exact for the degenerate (repeated eigenvalue) case.
    Ok(box_in_frame(&pts, pose.rotation, ObbMethod::ParryPca).unwrap_or(Obb {
        world_from_box: pose,
        half_extents_m: [cuboid.half_extents.x, cuboid.half_extents.y, cuboid.half_extents.z],
        method: ObbMethod::ParryPca,
    }))
}

/// Tight box of `pts` with axes given by `rot`.
fn box_in_frame(pts: &[Vector], rot: Rotation, method: ObbMethod) -> Option<Obb> {
    let inv = rot.inverse();
    let mut lo = Vector::splat(f64::INFINITY);
    let mut hi = Vector::splat(f64::NEG_INFINITY);
    for p in pts {
        let q = inv * *p;
        lo = lo.min(q);
        hi = hi.max(q);
    }
    if !(lo.is_finite() && hi.is_finite()) {
        return None;
    }
    let centre_local = (lo + hi) * 0.5;
    let half = (hi - lo) * 0.5;
    Some(Obb {
        world_from_box: Pose::from_parts(rot * centre_local, rot),
        half_extents_m: [half.x, half.y, half.z],
        method,
    })
}

fn volume_in_frame(pts: &[Vector], rot: Rotation) -> f64 {
    let inv = rot.inverse();
    let mut lo = Vector::splat(f64::INFINITY);
    let mut hi = Vector::splat(f64::NEG_INFINITY);
    for p in pts {
        let q = inv * *p;
        lo = lo.min(q);
        hi = hi.max(q);
    }
    let d = hi - lo;
    d.x * d.y * d.z
}

/// Initial step of the rotation search, radians.
const REFINE_START_STEP_RAD: f64 = 0.2;
/// The search stops when the step falls below this, radians.
const REFINE_MIN_STEP_RAD: f64 = 1e-6;

fn refine(pts: &[Vector], start: Rotation) -> (Rotation, f64) {
    let mut rot = start;
    let mut vol = volume_in_frame(pts, rot);
    let mut step = REFINE_START_STEP_RAD;
    let axes = [Vector::X, Vector::Y, Vector::Z];
    while step > REFINE_MIN_STEP_RAD {
        let mut improved = false;
        for axis in axes {
            for sign in [1.0, -1.0] {
                let cand = (rot * Rotation::from_axis_angle(axis, sign * step)).normalize();
                let v = volume_in_frame(pts, cand);
                if v < vol * (1.0 - 1e-12) {
                    rot = cand;
                    vol = v;
                    improved = true;
                }
            }
        }
        if !improved {
            step *= 0.5;
        }
    }
    (rot, vol)
}

/// PCA box refined over rotations: coordinate descent on the volume, rotating
/// about the current box axes with a halving step (0.2 rad down to 1e-6 rad),
/// from five starts (the PCA frame, the identity, and the PCA frame turned by
/// 45 degrees about each of its axes); the smallest result is kept.
pub fn fit_obb_refined(points: &[[f64; 3]]) -> Result<Obb, Error> {
    let pts = validate(points)?;
    let (pca_pose, _) = parry3d_f64::utils::obb(&pts);
    let pca = pca_pose.rotation.normalize();
    let quarter = std::f64::consts::FRAC_PI_4;
    let starts = [
        pca,
        Rotation::IDENTITY,
        pca * Rotation::from_axis_angle(Vector::X, quarter),
        pca * Rotation::from_axis_angle(Vector::Y, quarter),
        pca * Rotation::from_axis_angle(Vector::Z, quarter),
    ];
    let mut best: Option<(Rotation, f64)> = None;
    for s in starts {
        let (r, v) = refine(&pts, s);
        if best.is_none_or(|(_, bv)| v < bv) {
            best = Some((r, v));
        }
    }
    let rot = best.map_or(pca, |(r, _)| r);
    box_in_frame(&pts, rot, ObbMethod::RefinedPca).ok_or(Error::NonFinitePoint { index: 0 })
}

/// The tighter (smaller volume) of [`fit_obb_pca`] and [`fit_obb_refined`].
pub fn fit_obb(points: &[[f64; 3]]) -> Result<Obb, Error> {
    let a = fit_obb_pca(points)?;
    let b = fit_obb_refined(points)?;
    Ok(if b.volume() < a.volume() { b } else { a })
}
