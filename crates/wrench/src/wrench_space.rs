//! Contact wrenches: linearised friction cones and the scaled wrench map
//! `w = [f; (p - c) x f / L]`.

use crate::contact::Contact;
use crate::state::ObjectState;
use parry3d_f64::math::Vector;

/// Generators of each linearised friction cone.
pub const CONE_GENERATORS: usize = 8;

/// The characteristic length `L` that scales torques into force units: the
/// half-diagonal `|e|` of the fitted box (the radius of the sphere that
/// circumscribes it about its centre), in metres. Dividing by it makes the
/// wrench space, and so epsilon, invariant to the object's scale.
pub fn characteristic_length(half_extents_m: [f64; 3]) -> f64 {
    half_extents_m.iter().map(|e| e * e).sum::<f64>().sqrt()
}

/// The three wrench-space images of one contact, pre-scaled by its normal-force
/// share: the normal `[n; r x n / L]` and the two tangents times `mu`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactWrenchBasis {
    /// `weight * [n; r x n / L]`.
    pub normal: [f64; 6],
    /// `weight * mu * [t_u; r x t_u / L]`.
    pub tangent_u: [f64; 6],
    /// `weight * mu * [t_v; r x t_v / L]`.
    pub tangent_v: [f64; 6],
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn wrench(f: [f64; 3], r: [f64; 3], scale: f64, inv_l: f64) -> [f64; 6] {
    let t = cross(r, f);
    [scale * f[0], scale * f[1], scale * f[2], scale * t[0] * inv_l, scale * t[1] * inv_l, scale * t[2] * inv_l]
}

/// The wrench bases of the contacts on the box of `state`, about its centre
/// of mass, **expressed in the box frame** (forces and torques), with
/// `L = characteristic_length(e)`. Working in the object's frame makes the
/// wrench set, and the support-function epsilon on a fixed direction set,
/// invariant under a rigid motion of box and grasp together.
pub fn contact_bases(contacts: &[Contact], state: &ObjectState) -> Vec<ContactWrenchBasis> {
    let inv_l = 1.0 / characteristic_length(state.half_extents_m);
    let box_from_world = state.world_from_box.rotation.inverse();
    let c = state.com_box_m;
    let to_box = |v: [f64; 3]| {
        let b = box_from_world * Vector::new(v[0], v[1], v[2]);
        [b.x, b.y, b.z]
    };
    let friction = state.friction;
    contacts
        .iter()
        .map(|k| {
            let pw = k.point_world;
            let p = state.world_from_box.inverse_transform_point(Vector::new(pw[0], pw[1], pw[2]));
            let r = [p.x - c[0], p.y - c[1], p.z - c[2]];
            ContactWrenchBasis {
                normal: wrench(to_box(k.normal_world), r, k.weight, inv_l),
                tangent_u: wrench(to_box(k.tangent_u_world), r, k.weight * friction, inv_l),
                tangent_v: wrench(to_box(k.tangent_v_world), r, k.weight * friction, inv_l),
            }
        })
        .collect()
}

/// The gravity wrench in the box frame, newtons: `[R^T (0, 0, -m g); 0]`
/// (gravity has no torque about the centre of mass).
pub fn gravity_wrench(state: &ObjectState, gravity_m_s2: f64) -> [f64; 6] {
    let g = state.world_from_box.rotation.inverse() * Vector::new(0.0, 0.0, -state.mass_kg * gravity_m_s2);
    [g.x, g.y, g.z, 0.0, 0.0, 0.0]
}

/// All primitive wrenches: for each contact the 8 cone edges
/// `f_k = n + mu (cos(k pi/4) t_u + sin(k pi/4) t_v)` (unit normal force,
/// scaled by the contact's share), mapped to `[f_k; r x f_k / L]`. The grasp
/// wrench set is their convex hull; `quality::epsilon` evaluates its support
/// function without forming them.
pub fn primitive_wrenches(bases: &[ContactWrenchBasis]) -> Vec<[f64; 6]> {
    let mut out = Vec::with_capacity(bases.len() * CONE_GENERATORS);
    for b in bases {
        for k in 0..CONE_GENERATORS {
            let th = k as f64 * std::f64::consts::TAU / CONE_GENERATORS as f64;
            let (s, c) = th.sin_cos();
            let mut w = [0.0; 6];
            for (d, wd) in w.iter_mut().enumerate() {
                *wd = b.normal[d] + c * b.tangent_u[d] + s * b.tangent_v[d];
            }
            out.push(w);
        }
    }
    out
}
