//! Built-in scenes that need no files (z is up, the ground is z = 0): a
//! ground plane with a procedurally built teapot (a lathed body and lid, a
//! swept spout and handle: concave, self-shadowing, all-frequency shadows on
//! the ground), a sphere over a plane (its shadow is known analytically), and
//! closed boxes.

use glam::Vec3;

use super::mesh::{Material, Mesh};

/// Diffuse grey (the DPI application shades it exactly; TPI's BRDF slice of
/// a Lambertian is the cosine over π).
const GROUND: Material = Material {
    base_color: [0.7, 0.7, 0.7],
    roughness: 0.8,
    metallic: 0.0,
    specular: 0.0,
};

/// A square [-half, half]² in the plane z = `z`, facing +z.
pub fn plane(half: f32, z: f32, material: Material) -> Mesh {
    let p = [
        Vec3::new(-half, -half, z),
        Vec3::new(half, -half, z),
        Vec3::new(half, half, z),
        Vec3::new(-half, half, z),
    ];
    Mesh {
        positions: p.to_vec(),
        normals: vec![Vec3::Z; 4],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
        material_ids: vec![0, 0],
        materials: vec![material],
    }
}

/// A UV sphere with `stacks` × `slices` quads (triangles at the poles).
pub fn sphere(center: Vec3, radius: f32, stacks: u32, slices: u32, material: Material) -> Mesh {
    let mut m = Mesh {
        materials: vec![material],
        ..Mesh::default()
    };
    for i in 0..=stacks {
        let theta = std::f32::consts::PI * i as f32 / stacks as f32;
        for j in 0..=slices {
            let phi = 2.0 * std::f32::consts::PI * j as f32 / slices as f32;
            let n = Vec3::new(
                theta.sin() * phi.cos(),
                theta.sin() * phi.sin(),
                theta.cos(),
            );
            m.positions.push(center + radius * n);
            m.normals.push(n);
        }
    }
    let row = slices + 1;
    for i in 0..stacks {
        for j in 0..slices {
            let (a, b, c, d) = (
                i * row + j,
                i * row + j + 1,
                (i + 1) * row + j,
                (i + 1) * row + j + 1,
            );
            if i > 0 {
                m.triangles.push([a, c, b]);
            }
            if i + 1 < stacks {
                m.triangles.push([b, c, d]);
            }
        }
    }
    m.material_ids = vec![0; m.triangles.len()];
    m
}

/// A closed axis-aligned box, normals outward.
pub fn cuboid(lo: Vec3, hi: Vec3, material: Material) -> Mesh {
    let mut m = Mesh {
        materials: vec![material],
        ..Mesh::default()
    };
    // Each face: its normal axis and sign; 4 corners counter-clockwise seen from outside.
    for axis in 0..3 {
        for sign in [-1.0f32, 1.0] {
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            let mut n = Vec3::ZERO;
            n[axis] = sign;
            let corner = |a: f32, b: f32| {
                let mut p = Vec3::ZERO;
                p[axis] = if sign > 0.0 { hi[axis] } else { lo[axis] };
                p[u] = if a > 0.0 { hi[u] } else { lo[u] };
                p[v] = if b > 0.0 { hi[v] } else { lo[v] };
                p
            };
            let base = m.positions.len() as u32;
            let quad = [
                corner(-1.0, -1.0),
                corner(1.0, -1.0),
                corner(1.0, 1.0),
                corner(-1.0, 1.0),
            ];
            m.positions.extend_from_slice(&quad);
            m.normals.extend_from_slice(&[n; 4]);
            // (u, v, axis) is right-handed: CCW in (u, v) faces +axis.
            if sign > 0.0 {
                m.triangles.push([base, base + 1, base + 2]);
                m.triangles.push([base, base + 2, base + 3]);
            } else {
                m.triangles.push([base, base + 2, base + 1]);
                m.triangles.push([base, base + 3, base + 2]);
            }
        }
    }
    m.material_ids = vec![0; m.triangles.len()];
    m
}

fn bezier(p: &[Vec3; 4], t: f32) -> Vec3 {
    let s = 1.0 - t;
    p[0] * (s * s * s) + p[1] * (3.0 * s * s * t) + p[2] * (3.0 * s * t * t) + p[3] * (t * t * t)
}

/// A surface of revolution about z through the (r, z) profile points
/// (x = r, z = z), `slices` around; normals from the faces.
fn lathe(profile: &[(f32, f32)], slices: u32) -> Mesh {
    let mut m = Mesh::default();
    let row = slices + 1;
    for &(r, z) in profile {
        for j in 0..=slices {
            let phi = 2.0 * std::f32::consts::PI * j as f32 / slices as f32;
            m.positions.push(Vec3::new(r * phi.cos(), r * phi.sin(), z));
        }
    }
    for i in 0..profile.len() as u32 - 1 {
        for j in 0..slices {
            let (a, b, c, d) = (
                i * row + j,
                i * row + j + 1,
                (i + 1) * row + j,
                (i + 1) * row + j + 1,
            );
            // A profile running bottom centre -> out -> up -> top centre:
            // (a, b, d) faces outward. On the axis (r = 0) one of the two
            // triangles of a quad has no area: leave it out.
            if profile[i as usize].0 > 0.0 {
                m.triangles.push([a, b, d]);
            }
            if profile[i as usize + 1].0 > 0.0 {
                m.triangles.push([a, d, c]);
            }
        }
    }
    m
}

/// A tube of radius `radius(t)` swept along the cubic Bézier `path` in the
/// xz-plane, `rings` along and `sides` around; open ends.
fn sweep(path: &[Vec3; 4], radius: impl Fn(f32) -> f32, rings: u32, sides: u32) -> Mesh {
    let mut m = Mesh::default();
    for i in 0..=rings {
        let t = i as f32 / rings as f32;
        let c = bezier(path, t);
        let dt = 1e-3;
        let tangent =
            (bezier(path, (t + dt).min(1.0)) - bezier(path, (t - dt).max(0.0))).normalize();
        // The path lies in the xz-plane: y is perpendicular to it everywhere.
        let n1 = tangent.cross(Vec3::Y).normalize();
        let n2 = tangent.cross(n1);
        for j in 0..=sides {
            let a = 2.0 * std::f32::consts::PI * j as f32 / sides as f32;
            m.positions
                .push(c + radius(t) * (a.cos() * n1 + a.sin() * n2));
        }
    }
    let row = sides + 1;
    for i in 0..rings {
        for j in 0..sides {
            let (a, b, c, d) = (
                i * row + j,
                i * row + j + 1,
                (i + 1) * row + j,
                (i + 1) * row + j + 1,
            );
            m.triangles.push([a, d, b]);
            m.triangles.push([a, c, d]);
        }
    }
    m
}

/// A teapot of height ~1.7 standing on z = 0, spout towards +x.
pub fn teapot(material: Material) -> Mesh {
    let mut profile = vec![(0.0, 0.0)];
    // Body: bottom rim, belly, shoulder, neck (two Bézier segments in (r, z)).
    let body = [
        [
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(1.45, 0.0, 0.05),
            Vec3::new(1.6, 0.0, 0.45),
            Vec3::new(1.5, 0.0, 0.75),
        ],
        [
            Vec3::new(1.5, 0.0, 0.75),
            Vec3::new(1.4, 0.0, 1.05),
            Vec3::new(1.15, 0.0, 1.15),
            Vec3::new(1.0, 0.0, 1.2),
        ],
    ];
    for (k, seg) in body.iter().enumerate() {
        // The second segment starts where the first ends.
        for i in (k.min(1))..=16 {
            let p = bezier(seg, i as f32 / 16.0);
            profile.push((p.x, p.z));
        }
    }
    // Lid: a dome from the rim to the knob's base, then the knob.
    let lid = [
        Vec3::new(1.0, 0.0, 1.2),
        Vec3::new(0.9, 0.0, 1.45),
        Vec3::new(0.3, 0.0, 1.45),
        Vec3::new(0.12, 0.0, 1.5),
    ];
    for i in 1..=12 {
        let p = bezier(&lid, i as f32 / 12.0);
        profile.push((p.x, p.z));
    }
    let knob = [
        Vec3::new(0.12, 0.0, 1.5),
        Vec3::new(0.3, 0.0, 1.55),
        Vec3::new(0.25, 0.0, 1.72),
        Vec3::new(0.0, 0.0, 1.72),
    ];
    for i in 1..=8 {
        let p = bezier(&knob, i as f32 / 8.0);
        profile.push((p.x.max(0.0), p.z));
    }
    let mut m = lathe(&profile, 48);
    let spout = [
        Vec3::new(1.2, 0.0, 0.45),
        Vec3::new(2.0, 0.0, 0.5),
        Vec3::new(1.9, 0.0, 1.1),
        Vec3::new(2.5, 0.0, 1.35),
    ];
    m.append(&sweep(&spout, |t| 0.3 - 0.19 * t, 24, 20));
    let handle = [
        Vec3::new(-1.3, 0.0, 1.0),
        Vec3::new(-2.25, 0.0, 1.15),
        Vec3::new(-2.2, 0.0, 0.25),
        Vec3::new(-1.4, 0.0, 0.35),
    ];
    m.append(&sweep(&handle, |_| 0.09, 24, 12));
    m.compute_normals();
    m.materials = vec![material];
    m.material_ids = vec![0; m.triangles.len()];
    m
}

/// The built-in scenes by name (`builtin:NAME` on the command line).
pub const NAMES: [&str; 4] = ["teapot", "glossy", "sphere", "box"];

/// A built-in scene's mesh and camera, or `None` for an unknown name.
pub fn scene(name: &str) -> Option<(Mesh, super::Camera)> {
    let mut m = plane(6.0, 0.0, GROUND);
    match name {
        // Diffuse (the default scene: DPI under `--app auto`).
        "teapot" => m.append(&teapot(Material {
            base_color: [0.8, 0.35, 0.2],
            roughness: 0.3,
            metallic: 0.0,
            specular: 0.0,
        })),
        // A copper teapot: glossy, the TPI application's built-in scene.
        "glossy" => m.append(&teapot(Material::parse("metal").expect("a preset"))),
        // Unit sphere, its centre 2 above the ground.
        "sphere" => m.append(&sphere(
            Vec3::new(0.0, 0.0, 2.0),
            1.0,
            48,
            96,
            Material::default(),
        )),
        // A closed box over part of the ground, and a smaller box standing on it.
        "box" => {
            m.append(&cuboid(
                Vec3::new(-1.0, -1.0, 0.0),
                Vec3::new(1.0, 1.0, 1.0),
                Material::default(),
            ));
            m.append(&cuboid(
                Vec3::new(1.5, -0.5, 0.0),
                Vec3::new(2.5, 0.5, 2.0),
                Material::default(),
            ));
        }
        _ => return None,
    }
    // Frame the objects (everything but the ground's two triangles).
    let objects = Mesh {
        positions: m.positions[4..].to_vec(),
        ..Mesh::default()
    };
    let (lo, hi) = objects.bounds();
    Some((m, super::Camera::framing(lo, hi)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn closed_volume(m: &Mesh) -> f32 {
        // Divergence theorem: V = Σ (a · (b × c)) / 6 over outward triangles.
        m.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| m.positions[i as usize]);
                a.dot(b.cross(c)) / 6.0
            })
            .sum()
    }

    #[test]
    fn primitives_are_closed_and_outward() {
        let s = sphere(Vec3::new(0.5, 0.0, 2.0), 1.5, 64, 128, Material::default());
        let v = 4.0 / 3.0 * std::f32::consts::PI * 1.5f32.powi(3);
        assert!(
            (closed_volume(&s) - v).abs() < 0.01 * v,
            "{}",
            closed_volume(&s)
        );
        let b = cuboid(
            Vec3::new(-1.0, 0.0, 1.0),
            Vec3::new(2.0, 1.0, 3.0),
            Material::default(),
        );
        assert!((closed_volume(&b) - 6.0).abs() < 1e-4);
        // Face normals agree with the stored outward normals.
        for t in 0..b.triangles.len() {
            let n = b.normals[b.triangles[t][0] as usize];
            assert!(b.face_normal(t).dot(n) > 0.99);
        }
    }

    #[test]
    fn teapot_stands_on_the_ground_and_faces_out() {
        let m = teapot(Material::default());
        let (lo, hi) = m.bounds();
        assert!(lo.z.abs() < 1e-6 && (1.6..1.8).contains(&hi.z), "{lo} {hi}");
        assert!(hi.x > 2.4 && lo.x < -2.0, "spout and handle: {lo} {hi}");
        // The lathed body (the first triangles: 53 bands of 48 quads, one
        // triangle per quad at the two poles) is closed, its volume positive.
        let body = Mesh {
            triangles: m.triangles[..48 * (2 * 53 - 2)].to_vec(),
            ..m.clone()
        };
        assert!(closed_volume(&body) > 5.0, "{}", closed_volume(&body));
        for name in NAMES {
            let (s, _) = scene(name).unwrap();
            let (_, report) = s
                .finish(std::path::Path::new(name), Default::default())
                .unwrap();
            assert_eq!(report.degenerate_dropped, 0, "{name}");
        }
        assert!(scene("nope").is_none());
    }
}
