//! Oriented bounding boxes: synthetic boxes and the 13 LIBERO objects.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns

use wrench::*;

fn box_corners(centre: [f64; 3], r: [f64; 3], e: [f64; 3]) -> Vec<[f64; 3]> {
    let rot = rotation_from_axis_angle(r);
    let mut out = Vec::new();
    for sx in [-1.0, 1.0] {
        for sy in [-1.0, 1.0] {
            for sz in [-1.0, 1.0] {
                let p = rot * parry3d_f64::math::Vector::new(sx * e[0], sy * e[1], sz * e[2]);
                out.push([p.x + centre[0], p.y + centre[1], p.z + centre[2]]);
            }
        }
    }
    out
}

#[test]
fn a_box_is_its_own_obb() {
    let e = [0.05, 0.02, 0.035];
    let pts = box_corners([0.1, -0.2, 0.3], [0.3, -0.7, 1.1], e);
    for fit in [fit_obb_pca(&pts).unwrap(), fit_obb_refined(&pts).unwrap(), fit_obb(&pts).unwrap()] {
        let v = 8.0 * e.iter().product::<f64>();
        assert!((fit.volume() / v - 1.0).abs() < 1e-9, "{:?} {}", fit.method, fit.volume() / v);
        let c = fit.world_from_box.translation;
        assert!((c.x - 0.1).abs() < 1e-12 && (c.y + 0.2).abs() < 1e-12 && (c.z - 0.3).abs() < 1e-12);
        assert!(pts.iter().all(|p| fit.contains(*p, 1e-12)));
    }
}

#[test]
fn refinement_beats_pca_on_a_rotated_union() {
    // Two boxes stacked with a twist: the covariance axes are not the
    // tightest box axes.
    let mut pts = box_corners([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.04, 0.01, 0.02]);
    pts.extend(box_corners([0.0, 0.0, 0.03], [0.0, 0.0, 0.6], [0.03, 0.015, 0.01]));
    let pca = fit_obb_pca(&pts).unwrap();
    let refined = fit_obb_refined(&pts).unwrap();
    let best = fit_obb(&pts).unwrap();
    assert!(refined.volume() <= pca.volume() * (1.0 + 1e-12));
    assert!(best.volume() <= refined.volume().min(pca.volume()));
    for b in [pca, refined, best] {
        assert!(pts.iter().all(|p| b.contains(*p, 1e-12)));
    }
}

/// The 13 LIBERO `stable_hope_objects`. Their directory comes from
/// `OB_LIBERO_DIR`, else the repository's `assets/libero-hope`. The collision
/// hull is the union of the group-0 box geoms of each object's MuJoCo XML; its
/// vertices are the corners of those boxes (the XML frame: the volumes do not
/// depend on obsim's placement rotation).
fn libero_dir() -> std::path::PathBuf {
    match std::env::var_os("OB_LIBERO_DIR") {
        Some(d) => d.into(),
        None => std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/libero-hope"),
    }
}

fn parse_vec(s: Option<&str>, n: usize, default: &[f64]) -> Vec<f64> {
    match s {
        Some(s) => {
            let v: Vec<f64> = s.split_whitespace().map(|x| x.parse().unwrap()).collect();
            assert_eq!(v.len(), n, "{s}");
            v
        }
        None => default.to_vec(),
    }
}

fn collision_vertices(xml: &std::path::Path) -> Vec<[f64; 3]> {
    let text = std::fs::read_to_string(xml).unwrap();
    let doc = roxmltree::Document::parse(&text).unwrap();
    let mut pts = Vec::new();
    for g in doc.descendants().filter(|n| n.has_tag_name("geom")) {
        if g.attribute("group") != Some("0") {
            continue;
        }
        assert_eq!(g.attribute("type"), Some("box"), "collision geoms of {xml:?} are boxes");
        let pos = parse_vec(g.attribute("pos"), 3, &[0.0; 3]);
        // MuJoCo quaternions are (w, x, y, z).
        let q = parse_vec(g.attribute("quat"), 4, &[1.0, 0.0, 0.0, 0.0]);
        let size = parse_vec(g.attribute("size"), 3, &[0.0; 3]);
        let rot = parry3d_f64::math::Rotation::from_xyzw(q[1], q[2], q[3], q[0]).normalize();
        for sx in [-1.0, 1.0] {
            for sy in [-1.0, 1.0] {
                for sz in [-1.0, 1.0] {
                    let p = rot * parry3d_f64::math::Vector::new(sx * size[0], sy * size[1], sz * size[2]);
                    pts.push([p.x + pos[0], p.y + pos[1], p.z + pos[2]]);
                }
            }
        }
    }
    pts
}

#[test]
fn libero_obb_tightness() {
    let dir = libero_dir();
    assert!(
        dir.is_dir(),
        "LIBERO assets not found at {}: set OB_LIBERO_DIR to the folder holding the 13 \
         stable_hope_objects (default assets/libero-hope in the repository)",
        dir.display()
    );
    let names = [
        "alphabet_soup",
        "bbq_sauce",
        "butter",
        "chocolate_pudding",
        "cookies",
        "cream_cheese",
        "ketchup",
        "macaroni_and_cheese",
        "milk",
        "orange_juice",
        "popcorn",
        "salad_dressing",
        "tomato_sauce",
    ];
    println!("object               boxes  parry_vol_cm3  refined_vol_cm3  parry/refined");
    let mut worst: f64 = 1.0;
    for name in names {
        let xml = dir.join(name).join(format!("{name}.xml"));
        assert!(xml.is_file(), "missing {}", xml.display());
        let pts = collision_vertices(&xml);
        assert!(pts.len() >= 8);
        let pca = fit_obb_pca(&pts).unwrap();
        let refined = fit_obb_refined(&pts).unwrap();
        let best = fit_obb(&pts).unwrap();
        for b in [pca, refined, best] {
            assert!(pts.iter().all(|p| b.contains(*p, 1e-9)), "{name}: {:?} must bound", b.method);
        }
        let ratio = pca.volume() / refined.volume();
        println!(
            "{name:<20} {:>5} {:>14.2} {:>16.2} {:>14.4}",
            pts.len() / 8,
            pca.volume() * 1e6,
            refined.volume() * 1e6,
            ratio
        );
        // The refinement starts at the PCA frame and only accepts
        // improvements, so it is never looser.
        assert!(ratio >= 1.0 - 1e-12, "{name}: refined looser than PCA ({ratio})");
        assert!(best.volume() <= pca.volume().min(refined.volume()) * (1.0 + 1e-15));
        worst = worst.max(ratio);
    }
    // On this corpus the refined box is strictly tighter for at least one object.
    assert!(worst > 1.01, "largest parry/refined volume ratio {worst}");
}
