//! Contacts of a parallel-jaw grasp on a box: each pad casts a grid of rays
//! (parry ray casts on a `Cuboid`) along the closing axis; the points that
//! touch within the pad compliance depth form the jaw's contact patch.

use crate::error::Error;
use crate::gripper::GripperConfig;
use crate::state::{GraspAction, ObjectState};
use parry3d_f64::math::{Pose, Vector};
use parry3d_f64::query::details::intersection_test_cuboid_cuboid;
use parry3d_f64::query::{Ray, RayCast};
use parry3d_f64::shape::Cuboid;

/// One of the two jaws.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Jaw {
    /// The pad at `-w/2` on the closing axis; it closes along `+x`.
    Negative,
    /// The pad at `+w/2` on the closing axis; it closes along `-x`.
    Positive,
}

/// Why a grasp makes no usable contact. A typed outcome, not an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Miss {
    /// No ray of this jaw's pad hits the box while closing.
    NoContact {
        /// The jaw that closes on nothing.
        jaw: Jaw,
    },
    /// The open pad already lies inside the box (opening too small there).
    PadInsideObject {
        /// The jaw whose pad starts inside the box.
        jaw: Jaw,
    },
    /// The box intersects the palm slab behind the fingers.
    PalmCollision,
}

impl Jaw {
    /// The jaw's index in array outputs: 0 negative, 1 positive.
    pub fn index(self) -> u8 {
        u8::from(self == Jaw::Positive)
    }
}

/// The name of each miss code, indexed by the code: code 0 is "contact" (the
/// grasp touches), codes 1 to 5 are [`Miss::code`]'s. The Python bindings
/// expose it as `outcome_bottleneck.wrench.MISS_CODES`.
pub const MISS_CODE_NAMES: [&str; 6] = [
    "contact",
    "no_contact_negative_jaw",
    "no_contact_positive_jaw",
    "pad_inside_object_negative_jaw",
    "pad_inside_object_positive_jaw",
    "palm_collision",
];

impl Miss {
    /// Every miss, in code order (codes 1 to 5).
    pub const ALL: [Miss; 5] = [
        Miss::NoContact { jaw: Jaw::Negative },
        Miss::NoContact { jaw: Jaw::Positive },
        Miss::PadInsideObject { jaw: Jaw::Negative },
        Miss::PadInsideObject { jaw: Jaw::Positive },
        Miss::PalmCollision,
    ];

    /// A small integer code for array outputs (0 is reserved for "contact").
    pub fn code(&self) -> u8 {
        match self {
            Miss::NoContact { jaw: Jaw::Negative } => 1,
            Miss::NoContact { jaw: Jaw::Positive } => 2,
            Miss::PadInsideObject { jaw: Jaw::Negative } => 3,
            Miss::PadInsideObject { jaw: Jaw::Positive } => 4,
            Miss::PalmCollision => 5,
        }
    }

    /// The name of [`Miss::code`] in [`MISS_CODE_NAMES`].
    pub fn name(&self) -> &'static str {
        MISS_CODE_NAMES[usize::from(self.code())]
    }

    /// The miss of a code 1 to 5 (`None` for 0, "contact", and unknown codes).
    pub fn from_code(code: u8) -> Option<Miss> {
        Miss::ALL.into_iter().find(|m| m.code() == code)
    }
}

/// A point of a contact patch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contact {
    /// Which jaw.
    pub jaw: Jaw,
    /// Contact point on the box surface, world frame, metres.
    pub point_world: [f64; 3],
    /// Inward surface normal (into the object), world frame, unit.
    pub normal_world: [f64; 3],
    /// First tangent: the pad's `y` axis projected on the tangent plane.
    pub tangent_u_world: [f64; 3],
    /// Second tangent, `normal x tangent_u`.
    pub tangent_v_world: [f64; 3],
    /// Normal-force share in (0, 1]: `(depth - d) / depth` for a point that
    /// touches `d` metres after the pad's first touch (linear compliance).
    pub weight: f64,
}

/// Result of closing the jaws on a box.
#[derive(Debug, Clone, PartialEq)]
pub enum GraspContacts {
    /// Both jaws touch; the patches of both jaws.
    Touch(Vec<Contact>),
    /// No usable contact.
    Miss(Miss),
}

fn arr(v: Vector) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// Two hits count as coplanar and simultaneous within this (metres, and
/// `1 - cos` of the normal angle).
const FLAT_TOLERANCE_M: f64 = 1e-12;

/// Indices of the vertices of the convex hull of integer grid points
/// (Andrew's monotone chain; collinear points dropped).
fn hull_vertices(points: &[[i64; 2]]) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..points.len()).collect();
    idx.sort_by_key(|&k| points[k]);
    idx.dedup_by_key(|k| points[*k]);
    if idx.len() < 3 {
        return idx;
    }
    let cross = |o: [i64; 2], a: [i64; 2], b: [i64; 2]| (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
    let mut hull: Vec<usize> = Vec::with_capacity(2 * idx.len());
    for pass in 0..2 {
        let start = hull.len();
        let order: Vec<usize> = if pass == 0 { idx.clone() } else { idx.iter().rev().copied().collect() };
        for k in order {
            while hull.len() >= start + 2
                && cross(points[hull[hull.len() - 2]], points[hull[hull.len() - 1]], points[k]) <= 0
            {
                hull.pop();
            }
            hull.push(k);
        }
        hull.pop();
    }
    if hull.is_empty() {
        // All points collinear: keep the two ends.
        return vec![idx[0], idx[idx.len() - 1]];
    }
    hull
}

/// Offsets of the patch grid along one pad axis.
fn grid(n: usize, half: f64, k: usize) -> f64 {
    if n <= 1 { 0.0 } else { half * (2.0 * k as f64 / (n - 1) as f64 - 1.0) }
}

/// Closes the jaws of `action` on the box of `state`.
///
/// Each pad casts `patch_rows x patch_cols` rays over its footprint along the
/// closing direction, up to the full opening. A ray starting inside the box
/// means the pad already penetrates it ([`Miss::PadInsideObject`]); a pad
/// without any hit gives [`Miss::NoContact`]; a box overlapping the palm slab
/// (behind `jaw_depth_m`, as wide as the open hand) gives
/// [`Miss::PalmCollision`]. Otherwise every ray that hits within
/// `pad_compliance_m` of the pad's first hit becomes a [`Contact`]. When a
/// pad's hits are all simultaneous on one face (a flat, uniformly loaded
/// patch), only the vertices of their convex hull in the pad grid are kept:
/// the other points' wrenches are convex combinations of theirs, so the
/// wrench hull, and epsilon, are unchanged.
pub fn grasp_contacts(
    state: &ObjectState,
    action: &GraspAction,
    gripper: &GripperConfig,
) -> Result<GraspContacts, Error> {
    if action.width_m > gripper.max_opening_m {
        return Err(Error::WidthAboveMaximum { width_m: action.width_m, max_opening_m: gripper.max_opening_m });
    }
    let e = state.half_extents_m;
    let cuboid = Cuboid::new(Vector::new(e[0], e[1], e[2]));
    let w = action.width_m;
    let g = action.world_from_gripper;

    // Palm slab in the gripper frame.
    let palm = Cuboid::new(Vector::new(
        0.5 * w + gripper.finger_thickness_m,
        gripper.pad_half_width_m,
        0.5 * gripper.finger_thickness_m,
    ));
    let gripper_from_palm =
        Pose::from_translation(Vector::new(0.0, 0.0, -gripper.jaw_depth_m - 0.5 * gripper.finger_thickness_m));
    let box_from_palm = state.world_from_box.inv_mul(&(g * gripper_from_palm));
    if intersection_test_cuboid_cuboid(&box_from_palm, &cuboid, &palm) {
        return Ok(GraspContacts::Miss(Miss::PalmCollision));
    }

    let box_from_world = state.world_from_box.inverse();
    let rot_g = g.rotation;
    let x_g = rot_g * Vector::X;
    let y_g = rot_g * Vector::Y;
    let z_g = rot_g * Vector::Z;
    let rows = gripper.patch_rows;
    let cols = gripper.patch_cols;
    let depth = gripper.pad_compliance_m;
    let mut contacts = Vec::with_capacity(2 * rows * cols);
    let mut hits: Vec<(f64, Vector, Vector, [i64; 2])> = Vec::with_capacity(rows * cols);

    for (jaw, side) in [(Jaw::Negative, -1.0), (Jaw::Positive, 1.0)] {
        let dir_world = -side * x_g;
        let dir_local = box_from_world.rotation * dir_world;
        hits.clear();
        for i in 0..rows {
            for j in 0..cols {
                let origin_world = g.translation
                    + (0.5 * side * w) * x_g
                    + grid(rows, gripper.pad_half_width_m, i) * y_g
                    + grid(cols, gripper.pad_half_height_m, j) * z_g;
                let origin_local = box_from_world.transform_point(origin_world);
                let ray = Ray::new(origin_local, dir_local);
                if let Some(hit) = cuboid.cast_local_ray_and_get_normal(&ray, w, true) {
                    if hit.time_of_impact <= 0.0 {
                        return Ok(GraspContacts::Miss(Miss::PadInsideObject { jaw }));
                    }
                    hits.push((hit.time_of_impact, origin_world, hit.normal, [i as i64, j as i64]));
                }
            }
        }
        let Some(first) = hits.iter().map(|h| h.0).reduce(f64::min) else {
            return Ok(GraspContacts::Miss(Miss::NoContact { jaw }));
        };
        let flat = hits.iter().all(|h| h.0 - first <= FLAT_TOLERANCE_M && h.2.dot(hits[0].2) >= 1.0 - FLAT_TOLERANCE_M);
        let keep = if flat && hits.len() > 3 {
            let grid_points: Vec<[i64; 2]> = hits.iter().map(|h| h.3).collect();
            hull_vertices(&grid_points)
        } else {
            (0..hits.len()).collect()
        };
        for &(toi, origin_world, normal_local, _) in keep.iter().map(|&k| &hits[k]) {
            let d = toi - first;
            if d >= depth {
                continue;
            }
            let point = origin_world + toi * dir_world;
            // parry returns the outward normal; the finger pushes inward.
            let n = -(state.world_from_box.rotation * normal_local).normalize();
            let mut t = y_g - y_g.dot(n) * n;
            if t.length_squared() < 1e-12 {
                t = z_g - z_g.dot(n) * n;
            }
            let t_u = t.normalize();
            let t_v = n.cross(t_u);
            contacts.push(Contact {
                jaw,
                point_world: arr(point),
                normal_world: arr(n),
                tangent_u_world: arr(t_u),
                tangent_v_world: arr(t_v),
                weight: (depth - d) / depth,
            });
        }
    }
    Ok(GraspContacts::Touch(contacts))
}
