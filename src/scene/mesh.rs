//! Triangle meshes: OBJ (`tobj`) and PLY (`ply-rs`) loading, triangulation,
//! normals where a file has none, and the checks every loaded mesh passes:
//! NaN/Inf vertices and out-of-range indices are errors naming the file;
//! degenerate triangles are dropped and counted (a warning, not an error).

use std::path::Path;

use glam::Vec3;

use crate::error::{Error, Result};

/// Material of a triangle: the subset of Burley's principled BRDF nbf shades.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Material {
    /// Linear base colour.
    pub base_color: [f32; 3],
    /// Perceptual roughness.
    pub roughness: f32,
    /// Metalness.
    pub metallic: f32,
    /// Specular reflectance at normal incidence, scaled so 0.5 = 4 % (Burley 2012).
    pub specular: f32,
}

impl Default for Material {
    /// Light grey Lambertian (no specular lobe): what a mesh without a
    /// material gets.
    fn default() -> Material {
        Material {
            base_color: [0.8, 0.8, 0.8],
            roughness: 0.5,
            metallic: 0.0,
            specular: 0.0,
        }
    }
}

impl Material {
    /// No specular lobe (a dielectric with F0 = 0): its shading needs only
    /// the cosine-weighted transport, the DPI application.
    pub fn is_diffuse(&self) -> bool {
        self.metallic == 0.0 && self.specular == 0.0
    }

    /// A material from the command line: a preset (`diffuse`, `glossy`,
    /// `metal`) and/or `key=value` pairs separated by commas, e.g.
    /// `glossy,base=0.9:0.3:0.2,roughness=0.2` (base: r:g:b in 0..1;
    /// roughness, metallic, specular in 0..1).
    pub fn parse(spec: &str) -> std::result::Result<Material, String> {
        let mut m = Material::default();
        for part in spec.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let unit = |v: &str| -> std::result::Result<f32, String> {
                v.parse::<f32>()
                    .ok()
                    .filter(|x| (0.0..=1.0).contains(x))
                    .ok_or_else(|| format!("{part:?}: expected a number in 0..1"))
            };
            match part.split_once('=') {
                None => {
                    m = match part {
                        "diffuse" => Material::default(),
                        "glossy" => Material {
                            base_color: [0.8, 0.35, 0.2],
                            roughness: 0.3,
                            metallic: 0.0,
                            specular: 0.5,
                        },
                        "metal" => Material {
                            base_color: [0.95, 0.64, 0.54],
                            roughness: 0.3,
                            metallic: 1.0,
                            specular: 0.5,
                        },
                        _ => {
                            return Err(format!(
                                "unknown material preset {part:?}: diffuse, glossy or metal"
                            ));
                        }
                    }
                }
                Some(("base", v)) => {
                    let c: Vec<f32> = v
                        .split(':')
                        .map(unit)
                        .collect::<std::result::Result<_, _>>()?;
                    m.base_color = c
                        .try_into()
                        .map_err(|_| format!("{part:?}: base takes r:g:b"))?;
                }
                Some(("roughness", v)) => m.roughness = unit(v)?,
                Some(("metallic", v)) => m.metallic = unit(v)?,
                Some(("specular", v)) => m.specular = unit(v)?,
                Some((k, _)) => {
                    return Err(format!(
                        "unknown material key {k:?}: base, roughness, metallic, specular"
                    ));
                }
            }
        }
        Ok(m)
    }
}

/// An indexed triangle mesh with per-vertex unit normals and per-triangle materials.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub positions: Vec<Vec3>,
    /// Vertex normals.
    pub normals: Vec<Vec3>,
    /// Triangles (vertex indices).
    pub triangles: Vec<[u32; 3]>,
    /// Index into `materials`, one per triangle.
    pub material_ids: Vec<u32>,
    /// The materials `material` indexes.
    pub materials: Vec<Material>,
}

/// What loading changed about a mesh (the caller warns with it).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MeshReport {
    /// Triangles dropped: repeated vertices or (near) zero area.
    pub degenerate_dropped: usize,
    /// Polygons with more than 3 corners split into triangles.
    pub polygons_triangulated: usize,
    /// The file had no (usable) normals; they were computed from the faces.
    pub normals_computed: bool,
}

impl MeshReport {
    /// A one-line warning for what was repaired, or `None`.
    pub fn warning(&self, path: &Path) -> Option<String> {
        (self.degenerate_dropped > 0).then(|| {
            format!(
                "{}: {} degenerate triangle(s) dropped",
                path.display(),
                self.degenerate_dropped
            )
        })
    }
}

fn bad(path: &Path, why: impl Into<String>) -> Error {
    Error::BadFile {
        path: path.to_path_buf(),
        why: why.into(),
    }
}

impl Mesh {
    /// Loads an .obj or .ply file (by extension).
    pub fn load(path: &Path) -> Result<(Mesh, MeshReport)> {
        match path
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
            .as_deref()
        {
            Some("obj") => load_obj(path),
            Some("ply") => load_ply(path),
            _ => Err(bad(path, "unknown mesh format: expected .obj or .ply")),
        }
    }

    /// Appends `other` (its materials appended too).
    pub fn append(&mut self, other: &Mesh) {
        let v0 = self.positions.len() as u32;
        let m0 = self.materials.len() as u32;
        self.positions.extend_from_slice(&other.positions);
        self.normals.extend_from_slice(&other.normals);
        self.triangles
            .extend(other.triangles.iter().map(|t| t.map(|i| i + v0)));
        self.material_ids
            .extend(other.material_ids.iter().map(|m| m + m0));
        self.materials.extend_from_slice(&other.materials);
    }

    /// Axis-aligned bounds (min, max); zero for an empty mesh.
    pub fn bounds(&self) -> (Vec3, Vec3) {
        if self.positions.is_empty() {
            return (Vec3::ZERO, Vec3::ZERO);
        }
        self.positions.iter().fold(
            (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN)),
            |(lo, hi), &p| (lo.min(p), hi.max(p)),
        )
    }

    /// How far rays start off the surface: 1e-4 of the bounding box's
    /// diagonal, far above fp32 rounding of positions and far below any
    /// feature of the scene.
    pub fn ray_offset(&self) -> f32 {
        let (lo, hi) = self.bounds();
        1e-4 * (hi - lo).length().max(1e-6)
    }

    /// The geometric (face) normal of triangle `t`, unit length.
    pub fn face_normal(&self, t: usize) -> Vec3 {
        let [a, b, c] = self.triangles[t].map(|i| self.positions[i as usize]);
        (b - a).cross(c - a).normalize_or_zero()
    }

    /// Area-weighted vertex normals from the faces.
    pub fn compute_normals(&mut self) {
        let mut n = vec![Vec3::ZERO; self.positions.len()];
        for t in &self.triangles {
            let [a, b, c] = t.map(|i| self.positions[i as usize]);
            let f = (b - a).cross(c - a); // length = 2 area
            for &i in t {
                n[i as usize] += f;
            }
        }
        self.normals = n
            .into_iter()
            .map(|v| {
                let u = v.normalize_or_zero();
                if u == Vec3::ZERO { Vec3::Z } else { u }
            })
            .collect();
    }

    /// Checks and repairs a freshly built mesh: refuses non-finite vertices
    /// and out-of-range indices (naming `origin`), drops degenerate triangles,
    /// computes normals where they are missing or unusable.
    pub fn finish(mut self, origin: &Path, mut report: MeshReport) -> Result<(Mesh, MeshReport)> {
        if let Some(i) = self.positions.iter().position(|p| !p.is_finite()) {
            return Err(bad(
                origin,
                format!("vertex {i} is not finite ({:?})", self.positions[i]),
            ));
        }
        let nv = self.positions.len() as u32;
        if let Some(t) = self
            .triangles
            .iter()
            .position(|t| t.iter().any(|&i| i >= nv))
        {
            return Err(bad(
                origin,
                format!(
                    "triangle {t} indexes vertex {:?}, the mesh has {nv} vertices",
                    self.triangles[t]
                ),
            ));
        }
        if self.material_ids.len() != self.triangles.len() {
            self.material_ids = vec![0; self.triangles.len()];
        }
        if self.materials.is_empty() {
            self.materials.push(Material::default());
        }
        let nm = self.materials.len() as u32;
        for m in &mut self.material_ids {
            if *m >= nm {
                *m = 0;
            }
        }
        // Degenerate: a repeated vertex, or an area below 1e-12 of the
        // bounding box's squared diagonal (no ray can hit it reliably).
        let (lo, hi) = self.bounds();
        let min_area2 = (1e-12 * (hi - lo).length_squared()).powi(2);
        let before = self.triangles.len();
        let keep: Vec<bool> = self
            .triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.positions[i as usize]);
                t[0] != t[1]
                    && t[1] != t[2]
                    && t[0] != t[2]
                    && (b - a).cross(c - a).length_squared() > 4.0 * min_area2
            })
            .collect();
        let mut k = keep.iter();
        self.triangles
            .retain(|_| *k.next().expect("one flag per triangle"));
        let mut k = keep.iter();
        self.material_ids
            .retain(|_| *k.next().expect("one flag per triangle"));
        report.degenerate_dropped += before - self.triangles.len();
        if self.triangles.is_empty() {
            return Err(bad(origin, "the mesh has no (non-degenerate) triangles"));
        }
        let normals_ok = self.normals.len() == self.positions.len()
            && self
                .normals
                .iter()
                .all(|n| n.is_finite() && n.length_squared() > 1e-12);
        if normals_ok {
            for n in &mut self.normals {
                *n = n.normalize();
            }
        } else {
            self.compute_normals();
            report.normals_computed = true;
        }
        Ok((self, report))
    }
}

fn load_obj(path: &Path) -> Result<(Mesh, MeshReport)> {
    let file = std::fs::File::open(path).map_err(Error::io(path))?;
    let dir = path.parent().unwrap_or(Path::new(".")).to_path_buf();
    // The .mtl next to the .obj, as tobj::load_obj would find it.
    obj_from_reader(&mut std::io::BufReader::new(file), path, move |m| {
        tobj::load_mtl(dir.join(m))
    })
}

impl Mesh {
    /// An OBJ file's bytes (no .mtl: every face gets the default material);
    /// `origin` names it in errors. What the fuzz target `mesh_obj` feeds.
    pub fn from_obj_bytes(bytes: &[u8], origin: &Path) -> Result<(Mesh, MeshReport)> {
        obj_from_reader(&mut std::io::Cursor::new(bytes), origin, |_| {
            Err(tobj::LoadError::OpenFileFailed)
        })
    }

    /// A PLY file's bytes; `origin` names it in errors. What the fuzz target
    /// `mesh_ply` feeds.
    pub fn from_ply_bytes(bytes: &[u8], origin: &Path) -> Result<(Mesh, MeshReport)> {
        ply_from_reader(&mut std::io::Cursor::new(bytes), origin)
    }
}

fn obj_from_reader(
    reader: &mut impl std::io::BufRead,
    path: &Path,
    mtl: impl Fn(&Path) -> tobj::MTLLoadResult,
) -> Result<(Mesh, MeshReport)> {
    let opts = tobj::LoadOptions {
        triangulate: true,
        single_index: true,
        ..Default::default()
    };
    let (models, materials) = tobj::load_obj_buf(reader, &opts, mtl)
        .map_err(|e| bad(path, format!("cannot read OBJ: {e}")))?;
    // A missing or broken .mtl leaves the default material (not an error).
    let materials: Vec<Material> = materials
        .unwrap_or_default()
        .iter()
        .map(|m| Material {
            base_color: m.diffuse.unwrap_or([0.8, 0.8, 0.8]),
            // Phong exponent to roughness (Walter et al. 2007's α = sqrt(2/(Ns+2))).
            roughness: m
                .shininess
                .map(|ns| (2.0 / (ns.max(0.0) + 2.0)).sqrt())
                .unwrap_or(0.5),
            // Ks is F0 (4 % for common dielectrics = specular 0.5); no Ks: diffuse.
            specular: m
                .specular
                .map(|ks| ((ks[0] + ks[1] + ks[2]) / 3.0 / 0.08).clamp(0.0, 1.0))
                .unwrap_or(0.0),
            ..Material::default()
        })
        .collect();
    let mut mesh = Mesh {
        materials,
        ..Mesh::default()
    };
    let mut with_normals = true;
    for m in &models {
        let mm = &m.mesh;
        let v0 = mesh.positions.len() as u32;
        let nv = mm.positions.len() / 3;
        mesh.positions.extend(
            mm.positions
                .chunks_exact(3)
                .map(|p| Vec3::new(p[0], p[1], p[2])),
        );
        if mm.normals.len() == mm.positions.len() {
            mesh.normals.extend(
                mm.normals
                    .chunks_exact(3)
                    .map(|n| Vec3::new(n[0], n[1], n[2])),
            );
        } else {
            with_normals = false;
            mesh.normals.extend(std::iter::repeat_n(Vec3::ZERO, nv));
        }
        let mat = mm.material_id.unwrap_or(0) as u32;
        for t in mm.indices.chunks_exact(3) {
            mesh.triangles.push([t[0] + v0, t[1] + v0, t[2] + v0]);
            mesh.material_ids.push(mat);
        }
    }
    if !with_normals {
        mesh.normals.clear();
    }
    mesh.finish(path, MeshReport::default())
}

fn load_ply(path: &Path) -> Result<(Mesh, MeshReport)> {
    let file = std::fs::File::open(path).map_err(Error::io(path))?;
    ply_from_reader(&mut std::io::BufReader::new(file), path)
}

/// What ply-rs 0.1 cannot be trusted with, refused before it parses (found
/// by the fuzz target `mesh_ply`):
/// - a header count beyond u64 (ply-rs `unwrap()`s it: a panic);
/// - more elements than the body can hold: ply-rs loops over the declared
///   count, pushing one element per step, and stops only when a read fails;
///   an element without properties reads nothing (binary) or parses the
///   empty string that `read_line` returns at the end of the file (ASCII),
///   so `element e 4000000000` alone would take 4 GB before the first error.
///   A binary element needs at least the sum of its properties' scalar (or
///   list-count) sizes, an ASCII element one line, so the declared counts
///   must fit the body's bytes or lines.
///
/// The scan is tolerant: a line it does not understand is left to ply-rs's
/// own error.
fn check_ply_header(bytes: &[u8], path: &Path) -> Result<()> {
    let Some((end, body)) = ply_header_end(bytes) else {
        // No end_header: ply-rs reads every line as header and reports it;
        // only the numbers need checking.
        return check_header_numbers(bytes, path);
    };
    check_header_numbers(&bytes[..end], path)?;
    let header = String::from_utf8_lossy(&bytes[..end]);
    let (binary, elements) = ply_elements(&header);
    if binary {
        check_binary_counts(&elements, (bytes.len() - body) as u128, path)
    } else {
        let lines = bytes[body..].iter().filter(|&&b| b == b'\n').count() as u128 + 1;
        check_ascii_counts(&elements, lines, path)
    }
}

/// Where the header ends: the start of the first *line* that is end_header
/// (ply-rs reads lines; "end_header" inside a comment does not end it: the
/// fuzz run found an overflowing count after such a comment), and where the
/// body starts; `None` without such a line.
fn ply_header_end(bytes: &[u8]) -> Option<(usize, usize)> {
    // ply-rs's rule: "end_header", spaces or tabs, then at most one line break.
    let ends_header = |line: &[u8]| {
        line.strip_prefix(b"end_header").is_some_and(|rest| {
            let k = rest
                .iter()
                .take_while(|&&b| b == b' ' || b == b'\t')
                .count();
            let rest = &rest[k..];
            matches!(rest, b"" | b"\n" | b"\r" | b"\r\n")
        })
    };
    let mut at = 0;
    for line in bytes.split_inclusive(|&b| b == b'\n') {
        if ends_header(line) {
            return Some((at, at + line.len()));
        }
        at += line.len();
    }
    None
}

/// Refuses a header number beyond 64 bits (ply-rs would overflow on it).
fn check_header_numbers(header: &[u8], path: &Path) -> Result<()> {
    let mut run = 0usize;
    let mut value = 0u128;
    for &b in header {
        if b.is_ascii_digit() {
            run += 1;
            value = value.saturating_mul(10).saturating_add((b - b'0') as u128);
            if value > u64::MAX as u128 {
                return Err(bad(
                    path,
                    format!("cannot read PLY: a header number of {run}+ digits (beyond 64 bits)"),
                ));
            }
        } else {
            run = 0;
            value = 0;
        }
    }
    Ok(())
}

/// Whether the body is binary, and each element's name, declared count and
/// minimum bytes per element (its scalars and list counts).
fn ply_elements(header: &str) -> (bool, Vec<(String, u128, u128)>) {
    let scalar_size = |t: &str| -> Option<u128> {
        Some(match t {
            "char" | "int8" | "uchar" | "uint8" => 1,
            "short" | "int16" | "ushort" | "uint16" => 2,
            "int" | "int32" | "uint" | "uint32" | "float" | "float32" => 4,
            "double" | "float64" => 8,
            _ => return None,
        })
    };
    let mut binary = false;
    let mut elements: Vec<(String, u128, u128)> = Vec::new();
    for line in header.lines() {
        let w: Vec<&str> = line.split_whitespace().collect();
        match w.as_slice() {
            ["format", f, ..] => binary = f.starts_with("binary"),
            ["element", name, count] => {
                if let Ok(n) = count.parse::<u128>() {
                    elements.push((name.to_string(), n, 0));
                }
            }
            ["property", "list", index, _, _] => {
                if let (Some(e), Some(s)) = (elements.last_mut(), scalar_size(index)) {
                    e.2 += s;
                }
            }
            ["property", t, _] => {
                if let (Some(e), Some(s)) = (elements.last_mut(), scalar_size(t)) {
                    e.2 += s;
                }
            }
            _ => {}
        }
    }
    (binary, elements)
}

/// An ASCII body holds one element per line.
fn check_ascii_counts(elements: &[(String, u128, u128)], lines: u128, path: &Path) -> Result<()> {
    let mut need = 0u128;
    for (name, count, _) in elements {
        need = need.saturating_add(*count);
        if need > lines {
            return Err(bad(
                path,
                format!(
                    "cannot read PLY: element `{name}` declares {count} elements, more than \
                     the {lines} lines of the ASCII body hold (one line per element)"
                ),
            ));
        }
    }
    Ok(())
}

/// A binary body holds at least each element's minimum bytes per element.
fn check_binary_counts(
    elements: &[(String, u128, u128)],
    body_len: u128,
    path: &Path,
) -> Result<()> {
    let mut need = 0u128;
    for (name, count, min) in elements {
        // No properties: nothing read per element; allow one per body byte
        // (what a file could plausibly mean) and no more.
        let per = (*min).max(1);
        need = need.saturating_add(count.saturating_mul(per));
        if need > body_len {
            return Err(bad(
                path,
                format!(
                    "cannot read PLY: element `{name}` declares {count} elements of at least \
                     {per} bytes, more than the {body_len}-byte binary body holds"
                ),
            ));
        }
    }
    Ok(())
}

fn ply_from_reader(reader: &mut impl std::io::BufRead, path: &Path) -> Result<(Mesh, MeshReport)> {
    use ply_rs::ply::Property;
    let mut bytes = Vec::new();
    reader
        .read_to_end(&mut bytes)
        .map_err(|e| bad(path, format!("cannot read PLY: {e}")))?;
    check_ply_header(&bytes, path)?;
    let parser = ply_rs::parser::Parser::<ply_rs::ply::DefaultElement>::new();
    let ply = parser
        .read_ply(&mut std::io::Cursor::new(&bytes))
        .map_err(|e| bad(path, format!("cannot read PLY: {e}")))?;
    let scalar = |p: Option<&Property>| -> Option<f32> {
        Some(match p? {
            Property::Float(v) => *v,
            Property::Double(v) => *v as f32,
            Property::Char(v) => *v as f32,
            Property::UChar(v) => *v as f32,
            Property::Short(v) => *v as f32,
            Property::UShort(v) => *v as f32,
            Property::Int(v) => *v as f32,
            Property::UInt(v) => *v as f32,
            _ => return None,
        })
    };
    let list = |p: &Property| -> Option<Vec<i64>> {
        Some(match p {
            Property::ListChar(v) => v.iter().map(|&x| x as i64).collect(),
            Property::ListUChar(v) => v.iter().map(|&x| x as i64).collect(),
            Property::ListShort(v) => v.iter().map(|&x| x as i64).collect(),
            Property::ListUShort(v) => v.iter().map(|&x| x as i64).collect(),
            Property::ListInt(v) => v.iter().map(|&x| x as i64).collect(),
            Property::ListUInt(v) => v.iter().map(|&x| x as i64).collect(),
            _ => return None,
        })
    };
    let verts = ply
        .payload
        .get("vertex")
        .ok_or_else(|| bad(path, "no `vertex` element"))?;
    let mut mesh = Mesh::default();
    let mut with_normals = true;
    for (i, v) in verts.iter().enumerate() {
        let c = |k: &str| scalar(v.get(k));
        let (Some(x), Some(y), Some(z)) = (c("x"), c("y"), c("z")) else {
            return Err(bad(path, format!("vertex {i} lacks a numeric x, y or z")));
        };
        mesh.positions.push(Vec3::new(x, y, z));
        match (c("nx"), c("ny"), c("nz")) {
            (Some(a), Some(b), Some(d)) => mesh.normals.push(Vec3::new(a, b, d)),
            _ => with_normals = false,
        }
    }
    if !with_normals {
        mesh.normals.clear();
    }
    let faces = ply
        .payload
        .get("face")
        .ok_or_else(|| bad(path, "no `face` element"))?;
    let mut report = MeshReport::default();
    let nv = mesh.positions.len() as i64;
    for (f, face) in faces.iter().enumerate() {
        let idx = face
            .get("vertex_indices")
            .or_else(|| face.get("vertex_index"))
            .and_then(list)
            .ok_or_else(|| bad(path, format!("face {f} has no vertex_indices list")))?;
        if let Some(&i) = idx.iter().find(|&&i| i < 0 || i >= nv) {
            return Err(bad(
                path,
                format!("face {f} indexes vertex {i}, the mesh has {nv} vertices"),
            ));
        }
        if idx.len() < 3 {
            report.degenerate_dropped += 1;
            continue;
        }
        if idx.len() > 3 {
            report.polygons_triangulated += 1;
        }
        // Fan triangulation (faces of PLY scans are convex).
        for k in 1..idx.len() - 1 {
            mesh.triangles
                .push([idx[0] as u32, idx[k] as u32, idx[k + 1] as u32]);
        }
    }
    mesh.finish(path, report)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn obj_quads_are_triangulated_and_degenerates_dropped() {
        let d = tempfile::tempdir().unwrap();
        // A quad, a triangle with a repeated vertex, and one of zero area.
        let p = write(
            d.path(),
            "m.obj",
            "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0 0\nf 1 2 3 4\nf 1 1 2\nf 1 2 5\n",
        );
        let (m, r) = Mesh::load(&p).unwrap();
        assert_eq!(m.triangles.len(), 2);
        assert_eq!(r.degenerate_dropped, 2);
        assert!(r.normals_computed);
        assert!(m.normals.iter().all(|n| (n.z.abs() - 1.0).abs() < 1e-6));
        assert!(r.warning(&p).unwrap().contains("2 degenerate"));
    }

    #[test]
    fn bad_meshes_are_clear_errors() {
        let d = tempfile::tempdir().unwrap();
        let nan = write(
            d.path(),
            "nan.obj",
            "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n",
        );
        let e = Mesh::load(&nan).unwrap_err().to_string();
        assert!(e.contains("nan.obj") && e.contains("vertex 1"), "{e}");
        let inf = write(
            d.path(),
            "inf.ply",
            "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1e39 0 0\n0 1 0\n3 0 1 2\n",
        );
        let e = Mesh::load(&inf).unwrap_err().to_string();
        assert!(e.contains("inf.ply") && e.contains("vertex 1"), "{e}");
        let far = write(
            d.path(),
            "far.ply",
            "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n",
        );
        let e = Mesh::load(&far).unwrap_err().to_string();
        assert!(e.contains("far.ply") && e.contains("vertex 7"), "{e}");
        let junk = write(d.path(), "junk.ply", "not a ply file\n");
        assert!(
            Mesh::load(&junk)
                .unwrap_err()
                .to_string()
                .contains("junk.ply")
        );
        let e = Mesh::load(&d.path().join("m.stl")).unwrap_err().to_string();
        assert!(e.contains(".obj or .ply"), "{e}");
        let only_degenerate = write(d.path(), "flat.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n");
        let e = Mesh::load(&only_degenerate).unwrap_err().to_string();
        assert!(e.contains("no (non-degenerate) triangles"), "{e}");
    }

    #[test]
    fn ply_polygons_and_normals() {
        let d = tempfile::tempdir().unwrap();
        let p = write(
            d.path(),
            "q.ply",
            "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nproperty float nx\nproperty float ny\nproperty float nz\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0 0 0 2\n1 0 0 0 0 2\n1 1 0 0 0 2\n0 1 0 0 0 2\n4 0 1 2 3\n",
        );
        let (m, r) = Mesh::load(&p).unwrap();
        assert_eq!((m.triangles.len(), r.polygons_triangulated), (2, 1));
        assert!(!r.normals_computed);
        // Stored normals are kept, normalised.
        assert!(m.normals.iter().all(|n| (*n - Vec3::Z).length() < 1e-6));
    }

    /// A binary little-endian triangle, with `extra` element lines inserted
    /// before the vertices.
    fn binary_ply(extra: &str) -> Vec<u8> {
        let mut b = format!(
            "ply\nformat binary_little_endian 1.0\n{extra}element vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
        )
        .into_bytes();
        for v in [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]] {
            for c in v {
                b.extend_from_slice(&c.to_le_bytes());
            }
        }
        b.push(3);
        for i in [0i32, 1, 2] {
            b.extend_from_slice(&i.to_le_bytes());
        }
        b
    }

    #[test]
    fn binary_ply_counts_must_fit_the_body() {
        let path = Path::new("t.ply");
        let (m, _) = Mesh::from_ply_bytes(&binary_ply(""), path).unwrap();
        assert_eq!((m.positions.len(), m.triangles.len()), (3, 1));
        // A few property-less elements are harmless (ply-rs reads nothing).
        let (m, _) = Mesh::from_ply_bytes(&binary_ply("element marker 2\n"), path).unwrap();
        assert_eq!(m.triangles.len(), 1);
        // 4e9 of them would make ply-rs push 4e9 empty elements (4 GB).
        let e = Mesh::from_ply_bytes(&binary_ply("element marker 4000000000\n"), path)
            .unwrap_err()
            .to_string();
        assert!(e.contains("t.ply") && e.contains("`marker`"), "{e}");
        // A vertex count the body cannot hold (3 floats = 12 bytes each).
        let mut b = binary_ply("");
        let at = b
            .windows(16)
            .position(|w| w == b"element vertex 3")
            .unwrap();
        b.splice(at..at + 16, b"element vertex 9".iter().copied());
        let e = Mesh::from_ply_bytes(&b, path).unwrap_err().to_string();
        assert!(
            e.contains("`vertex` declares 9 elements of at least 12 bytes"),
            "{e}"
        );
        // ASCII: one line per element; read_line's "" at the end of the file
        // parses as a property-less element, so the count must fit the lines.
        // "end_header" inside a comment does not end the header: the count
        // after it is checked (ply-rs unwraps its overflow).
        let e = Mesh::from_ply_bytes(
            b"ply\nformat ascii 1.0\ncomment xend_header\nelement v 111111111111111111111114\nend_header\n",
            path,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("beyond 64 bits"), "{e}");
        let ascii = b"ply\nformat ascii 1.0\nelement ver 88888888888922\nend_header\n\n0";
        let e = Mesh::from_ply_bytes(ascii, path).unwrap_err().to_string();
        assert!(e.contains("`ver` declares 88888888888922 elements"), "{e}");
    }
}
