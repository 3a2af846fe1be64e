//! A traced view's ground truth and basis coefficients on disk, so that a
//! second `compare`, `bench` or `animate` of the same view and lights (other
//! weights, another precision) skips the tracing pass, which at 128×128 is
//! most of their time.
//!
//! The key covers everything the pass reads: the scene's geometry and
//! materials, the camera, the resolution, the application, the lights'
//! texels (after any rotation), the budgets and the SG fit's settings. The
//! file is written to a temporary name and renamed into place; a file that
//! is truncated, corrupt or written for another key is reported and traced
//! again, never trusted: every length is checked against the bytes left
//! before anything is allocated, and the pixel indices and Haar detail
//! indices against the image and the map.

use std::path::{Path, PathBuf};

use crate::basis::sg;
use crate::error::{Error, Result};
use crate::precompute::{App, fnv, hash_camera, hash_scene};
use crate::scene::Scene;
use crate::scene::bvh::geometry_key;
use crate::scene::surface::SurfacePoints;
use crate::vk::Context;

use super::methods::{
    Budgets, HaarChannel, SgFit, ViewCoefficients, ViewRequest, trace_point_coefficients,
    trace_view_coefficients,
};

const MAGIC: &[u8; 8] = b"NBFVIEW\x01";

/// The cache key of a traced view.
pub fn view_key(req: &ViewRequest) -> u64 {
    let (scene, (width, height), lights, budgets, fit) =
        (req.scene, req.size, req.lights, req.budgets, req.fit);
    let mut h = crate::hash::FNV_OFFSET;
    fnv(&mut h, b"nbf-view-v1");
    hash_scene(&mut h, scene);
    hash_camera(&mut h, &scene.camera);
    for v in [width, height, req.app.code(), lights.len() as u32] {
        fnv(&mut h, &v.to_le_bytes());
    }
    for l in lights {
        fnv(&mut h, &(l.n as u64).to_le_bytes());
        fnv(&mut h, bytemuck::cast_slice(&l.rgb));
    }
    hash_budgets(&mut h, budgets, fit);
    h
}

/// Adds the budgets and the SG fits' settings to a hash.
fn hash_budgets(h: &mut u64, budgets: &Budgets, fit: SgFit) {
    for list in [
        &budgets.sh_degrees,
        &budgets.haar_details,
        &budgets.sg_lobes,
    ] {
        fnv(h, &(list.len() as u64).to_le_bytes());
        for &v in list {
            fnv(h, &(v as u64).to_le_bytes());
        }
    }
    for v in [fit.pixel_n, fit.pixel_steps, fit.light_n, fit.light_steps] {
        fnv(h, &(v as u64).to_le_bytes());
    }
}

/// The cache file of a key in `dir`.
pub fn view_cache_path(dir: &Path, key: u64) -> PathBuf {
    dir.join(format!("view-{key:016x}.nbfview"))
}

fn put_u32(b: &mut Vec<u8>, v: usize) {
    b.extend_from_slice(&(v as u32).to_le_bytes());
}

fn put_f32(b: &mut Vec<u8>, v: f32) {
    b.extend_from_slice(&v.to_le_bytes());
}

fn put_f64(b: &mut Vec<u8>, v: f64) {
    b.extend_from_slice(&v.to_le_bytes());
}

/// The bytes of a traced view under `key` (what [`parse_view`] reads).
pub fn encode_view(key: u64, v: &ViewCoefficients) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend_from_slice(MAGIC);
    b.extend_from_slice(&key.to_le_bytes());
    for x in [
        v.width as usize,
        v.height as usize,
        v.app.code() as usize,
        v.n,
    ] {
        put_u32(&mut b, x);
    }
    put_u32(&mut b, v.index.len());
    for list in [
        &v.budgets.sh_degrees,
        &v.budgets.haar_details,
        &v.budgets.sg_lobes,
    ] {
        put_u32(&mut b, list.len());
        for &x in list {
            put_u32(&mut b, x);
        }
    }
    b.extend_from_slice(bytemuck::cast_slice(&v.index));
    put_u32(&mut b, v.gt.len());
    for g in &v.gt {
        put_u32(&mut b, g.len());
        for p in g {
            p.iter().for_each(|&x| put_f32(&mut b, x));
        }
    }
    put_u32(&mut b, v.sh.len());
    for m in &v.sh {
        for c in m {
            put_u32(&mut b, c.len());
            c.iter().for_each(|&x| put_f32(&mut b, x));
        }
    }
    put_u32(&mut b, v.haar.len());
    for m in &v.haar {
        for c in m {
            put_f32(&mut b, c.scaling);
            put_u32(&mut b, c.details.len());
            for &(i, x) in &c.details {
                put_u32(&mut b, i as usize);
                put_f32(&mut b, x);
            }
        }
    }
    put_u32(&mut b, v.sg.len());
    for per_budget in &v.sg {
        put_u32(&mut b, per_budget.len());
        for m in per_budget {
            for c in m {
                put_u32(&mut b, c.len());
                for l in c {
                    l.axis.iter().for_each(|&x| put_f64(&mut b, x));
                    put_f64(&mut b, l.sharpness);
                    l.amplitude.iter().for_each(|&x| put_f64(&mut b, x));
                }
            }
        }
    }
    let mut h = crate::hash::FNV_OFFSET;
    fnv(&mut h, &b);
    b.extend_from_slice(&h.to_le_bytes());
    b
}

/// A bounds-checked little-endian reader over a cache file's bytes.
struct Reader<'a> {
    b: &'a [u8],
    at: usize,
    path: &'a Path,
}

impl Reader<'_> {
    fn bad(&self, why: &str) -> Error {
        Error::BadFile {
            path: self.path.to_path_buf(),
            why: format!("{why}: truncated or corrupt view cache"),
        }
    }
    fn take(&mut self, n: usize) -> Result<&[u8]> {
        let end = self
            .at
            .checked_add(n)
            .filter(|&e| e <= self.b.len())
            .ok_or_else(|| self.bad("ends early"))?;
        let s = &self.b[self.at..end];
        self.at = end;
        Ok(s)
    }
    fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(
            self.take(4)?.try_into().expect("4 bytes"),
        ))
    }
    fn f32(&mut self) -> Result<f32> {
        Ok(f32::from_le_bytes(
            self.take(4)?.try_into().expect("4 bytes"),
        ))
    }
    fn f64(&mut self) -> Result<f64> {
        Ok(f64::from_le_bytes(
            self.take(8)?.try_into().expect("8 bytes"),
        ))
    }
    /// A count of items of at least `item_bytes` each: refused when the
    /// bytes left cannot hold them, so a corrupt count allocates nothing.
    fn count(&mut self, item_bytes: usize) -> Result<usize> {
        let n = self.u32()? as usize;
        if n.saturating_mul(item_bytes.max(1)) > self.b.len() - self.at {
            return Err(self.bad("a count larger than the file"));
        }
        Ok(n)
    }
    fn list(&mut self) -> Result<Vec<usize>> {
        let n = self.count(4)?;
        (0..n).map(|_| Ok(self.u32()? as usize)).collect()
    }
    /// The ground truths: per light, RGB per pixel.
    fn ground_truths(&mut self, pixels: usize) -> Result<Vec<Vec<[f32; 3]>>> {
        let lights = self.count(4)?;
        let mut gt = Vec::with_capacity(lights);
        for _ in 0..lights {
            if self.count(12)? != pixels {
                return Err(self.bad("a ground truth of another pixel count"));
            }
            gt.push(
                (0..pixels)
                    .map(|_| Ok([self.f32()?, self.f32()?, self.f32()?]))
                    .collect::<Result<Vec<_>>>()?,
            );
        }
        Ok(gt)
    }
    /// The SH coefficients per map and channel, to the budgets' top degree.
    fn sh_section(&mut self, budgets: &Budgets, maps: usize) -> Result<Vec<[Vec<f32>; 3]>> {
        let sh_len = budgets
            .sh_degrees
            .iter()
            .max()
            .map_or(0, |&l| (l + 1) * (l + 1));
        let sh_maps = self.count(12)?;
        if sh_maps != if sh_len > 0 { maps } else { 0 } {
            return Err(self.bad("SH coefficients for another pixel count"));
        }
        let mut sh = Vec::with_capacity(sh_maps);
        for _ in 0..sh_maps {
            let mut m: [Vec<f32>; 3] = Default::default();
            for c in &mut m {
                if self.count(4)? != sh_len {
                    return Err(self.bad("SH coefficients of another degree"));
                }
                *c = (0..sh_len).map(|_| self.f32()).collect::<Result<_>>()?;
            }
            sh.push(m);
        }
        Ok(sh)
    }
    /// The Haar coefficients per map and channel (details indexed inside an
    /// `n`x`n` map, no more than the budgets keep).
    fn haar_section(
        &mut self,
        budgets: &Budgets,
        maps: usize,
        n: usize,
    ) -> Result<Vec<[HaarChannel; 3]>> {
        let haar_k = budgets.haar_details.iter().copied().max();
        let haar_maps = self.count(24)?;
        if haar_maps != if haar_k.is_some() { maps } else { 0 } {
            return Err(self.bad("Haar coefficients for another pixel count"));
        }
        let mut haar = Vec::with_capacity(haar_maps);
        for _ in 0..haar_maps {
            let mut m = Vec::with_capacity(3);
            for _ in 0..3 {
                let scaling = self.f32()?;
                let k = self.count(8)?;
                if Some(k) > haar_k {
                    return Err(self.bad("more Haar details than the budgets keep"));
                }
                let details = (0..k)
                    .map(|_| {
                        let (i, x) = (self.u32()?, self.f32()?);
                        if i == 0 || i as usize >= n * n {
                            return Err(self.bad("a Haar detail index outside the map"));
                        }
                        Ok((i, x))
                    })
                    .collect::<Result<Vec<_>>>()?;
                m.push(HaarChannel { scaling, details });
            }
            haar.push(m.try_into().map_err(|_| self.bad("three channels"))?);
        }
        Ok(haar)
    }
    /// The SG fits per budget, map and channel.
    #[allow(clippy::type_complexity)]
    fn sg_section(
        &mut self,
        budgets: &Budgets,
        maps: usize,
    ) -> Result<Vec<Vec<[Vec<sg::Lobe>; 3]>>> {
        if self.count(4)? != budgets.sg_lobes.len() {
            return Err(self.bad("SG fits for other budgets"));
        }
        let mut sgc = Vec::with_capacity(budgets.sg_lobes.len());
        for &lobes in &budgets.sg_lobes {
            if self.count(12)? != maps {
                return Err(self.bad("SG fits for another pixel count"));
            }
            let mut per = Vec::with_capacity(maps);
            for _ in 0..maps {
                let mut m: [Vec<sg::Lobe>; 3] = Default::default();
                for c in &mut m {
                    let k = self.count(56)?;
                    if k > lobes {
                        return Err(self.bad("more SG lobes than the budget"));
                    }
                    *c = (0..k).map(|_| self.lobe()).collect::<Result<_>>()?;
                }
                per.push(m);
            }
            sgc.push(per);
        }
        Ok(sgc)
    }
    fn lobe(&mut self) -> Result<sg::Lobe> {
        Ok(sg::Lobe {
            axis: [self.f64()?, self.f64()?, self.f64()?],
            sharpness: self.f64()?,
            amplitude: [self.f64()?, self.f64()?, self.f64()?],
        })
    }
}

/// A view cache file's bytes (`path` names it in errors): the structure of
/// [`encode_view`], every length and index checked.
pub fn parse_view(b: &[u8], path: &Path, key: u64) -> Result<ViewCoefficients> {
    let bad = |why: &str| Error::BadFile {
        path: path.to_path_buf(),
        why: why.to_string(),
    };
    if b.len() < 24 || &b[..8] != MAGIC {
        return Err(bad(
            "not an nbf view cache file, or truncated before its header",
        ));
    }
    let body = b.len() - 8;
    let mut h = crate::hash::FNV_OFFSET;
    fnv(&mut h, &b[..body]);
    if h.to_le_bytes() != b[body..] {
        return Err(bad("checksum mismatch: truncated or corrupt view cache"));
    }
    if b[8..16] != key.to_le_bytes() {
        return Err(bad("written for another key"));
    }
    let mut r = Reader {
        b: &b[..body],
        at: 16,
        path,
    };
    let (width, height) = (r.u32()?, r.u32()?);
    let app = match r.u32()? {
        0 => App::Dpi,
        1 => App::Tpi,
        _ => return Err(r.bad("unknown application")),
    };
    let n = r.u32()? as usize;
    let pixels = r.count(4)?;
    let budgets = Budgets {
        sh_degrees: r.list()?,
        haar_details: r.list()?,
        sg_lobes: r.list()?,
    };
    let index: Vec<u32> = bytemuck::pod_collect_to_vec(r.take(4 * pixels)?);
    let area = width as u64 * height as u64;
    if index.iter().any(|&i| i as u64 >= area) || index.windows(2).any(|w| w[0] >= w[1]) {
        return Err(r.bad("pixel indices outside the image or not increasing"));
    }
    let maps = pixels * app.kinds().len();
    let gt = r.ground_truths(pixels)?;
    let sh = r.sh_section(&budgets, maps)?;
    let haar = r.haar_section(&budgets, maps, n)?;
    let sgc = r.sg_section(&budgets, maps)?;
    if r.at != body {
        return Err(r.bad("bytes after the last section"));
    }
    Ok(ViewCoefficients {
        width,
        height,
        app,
        n,
        index,
        gt,
        budgets,
        sh,
        haar,
        sg: sgc,
    })
}

/// How [`trace_view_coefficients_cached`] got its view.
#[derive(Clone, Debug, Default)]
pub struct ViewCacheUse {
    /// Read from this file (no tracing).
    pub read: Option<PathBuf>,
    /// Traced and written to this file.
    pub written: Option<PathBuf>,
    /// A file that was there and could not be used, and why (traced again).
    pub rejected: Option<String>,
}

/// [`trace_view_coefficients`] through a cache in `cache_dir` (None: no
/// cache). A file read back must match the request's pixels count and
/// budgets as well as its key.
pub fn trace_view_coefficients_cached(
    ctx: &Context,
    req: &ViewRequest,
    batch: usize,
    cache_dir: Option<&Path>,
) -> Result<(ViewCoefficients, ViewCacheUse)> {
    let key = view_key(req);
    read_or_trace(key, cache_dir, req.lights.len(), req.budgets, || {
        trace_view_coefficients(ctx, req, batch)
    })
}

/// The cache key of a surface's coefficients: the scene, the tessellated
/// mesh, the budgets and the fits; no camera, and no light (the points'
/// coefficients are traced without ground truths, which a frame traces
/// per pixel).
pub fn points_key(scene: &Scene, surface: &SurfacePoints, budgets: &Budgets, fit: SgFit) -> u64 {
    let mut h = crate::hash::FNV_OFFSET;
    fnv(&mut h, b"nbf-points-v1");
    hash_scene(&mut h, scene);
    fnv(&mut h, &geometry_key(&surface.mesh).to_le_bytes());
    hash_budgets(&mut h, budgets, fit);
    h
}

/// The basis coefficients of a surface's points (no ground truths)
/// through the cache in `cache_dir`, as [`trace_view_coefficients_cached`].
pub fn trace_point_coefficients_cached(
    ctx: &Context,
    scene: &Scene,
    surface: &SurfacePoints,
    (budgets, fit): (&Budgets, SgFit),
    batch: usize,
    cache_dir: Option<&Path>,
) -> Result<(ViewCoefficients, ViewCacheUse)> {
    let key = points_key(scene, surface, budgets, fit);
    read_or_trace(key, cache_dir, 0, budgets, || {
        let records = crate::precompute::surface::point_records(surface, &scene.bvh());
        trace_point_coefficients(ctx, scene, &records, (&[], budgets, fit), batch)
    })
}

/// The cached coefficients of `key` when the file holds `lights` ground
/// truths and `budgets`, else `trace`'s, written to the cache.
fn read_or_trace(
    key: u64,
    cache_dir: Option<&Path>,
    lights: usize,
    budgets: &Budgets,
    trace: impl FnOnce() -> Result<ViewCoefficients>,
) -> Result<(ViewCoefficients, ViewCacheUse)> {
    let path = cache_dir.map(|d| view_cache_path(d, key));
    let mut used = ViewCacheUse::default();
    if let Some(path) = &path {
        match std::fs::read(path) {
            Ok(b) => match parse_view(&b, path, key) {
                Ok(v) if v.gt.len() == lights && &v.budgets == budgets => {
                    used.read = Some(path.clone());
                    return Ok((v, used));
                }
                Ok(_) => {
                    used.rejected = Some(format!("{}: another request's view", path.display()))
                }
                Err(e) => used.rejected = Some(e.to_string()),
            },
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => used.rejected = Some(format!("{}: {e}", path.display())),
        }
    }
    let v = trace()?;
    if let Some(path) = &path {
        write_atomic(path, &encode_view(key, &v))?;
        used.written = Some(path.clone());
    }
    Ok((v, used))
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let io = |p: &Path| {
        let p = p.to_path_buf();
        move |e| Error::Io { path: p, source: e }
    };
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).map_err(io(d))?;
    }
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    std::fs::write(&tmp, bytes).map_err(io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small view with every section filled: 3 pixels of a 4×2 DPI image,
    /// two lights, SH degree 1, 2 Haar details, one SG budget of 2 lobes.
    fn view() -> ViewCoefficients {
        let index = vec![1u32, 4, 6];
        let f = |i: usize| i as f32 * 0.25 - 1.0;
        ViewCoefficients {
            width: 4,
            height: 2,
            app: App::Dpi,
            n: 8,
            gt: vec![
                (0..3).map(|i| [f(i), f(i + 1), f(i + 2)]).collect(),
                (0..3).map(|i| [f(i + 5), 0.0, -0.0]).collect(),
            ],
            budgets: Budgets {
                sh_degrees: vec![1],
                haar_details: vec![2],
                sg_lobes: vec![2],
            },
            sh: (0..3)
                .map(|p| [0, 1, 2].map(|c| (0..4).map(|k| f(p * 12 + c * 4 + k)).collect()))
                .collect(),
            haar: (0..3)
                .map(|p| {
                    [0, 1, 2].map(|c| HaarChannel {
                        scaling: f(p + c),
                        details: vec![(3 + c as u32, f(p)), (60, f(c))],
                    })
                })
                .collect(),
            sg: vec![
                (0..3)
                    .map(|p| {
                        [0, 1, 2].map(|c| {
                            (0..c.min(2))
                                .map(|k| sg::Lobe {
                                    axis: [0.0, 0.6, 0.8],
                                    sharpness: 1.0 + (p + k) as f64,
                                    amplitude: [0.1, 0.2, c as f64],
                                })
                                .collect()
                        })
                    })
                    .collect(),
            ],
            index,
        }
    }

    fn same(a: &ViewCoefficients, b: &ViewCoefficients) {
        assert_eq!(
            (a.width, a.height, a.app, a.n),
            (b.width, b.height, b.app, b.n)
        );
        assert_eq!(a.index, b.index);
        assert_eq!(a.budgets, b.budgets);
        let bits = |g: &Vec<Vec<[f32; 3]>>| -> Vec<u32> {
            g.iter().flatten().flatten().map(|x| x.to_bits()).collect()
        };
        assert_eq!(bits(&a.gt), bits(&b.gt));
        assert_eq!(a.sh, b.sh);
        for (x, y) in a.haar.iter().flatten().zip(b.haar.iter().flatten()) {
            assert_eq!((x.scaling, &x.details), (y.scaling, &y.details));
        }
        assert_eq!(a.haar.len(), b.haar.len());
        let lobes = |s: &Vec<Vec<[Vec<sg::Lobe>; 3]>>| -> Vec<u64> {
            s.iter()
                .flatten()
                .flatten()
                .flatten()
                .flat_map(|l| {
                    l.axis
                        .iter()
                        .chain(&[l.sharpness])
                        .chain(&l.amplitude)
                        .map(|x| x.to_bits())
                        .collect::<Vec<_>>()
                })
                .collect()
        };
        assert_eq!(lobes(&a.sg), lobes(&b.sg));
        assert_eq!(a.sg.iter().map(Vec::len).sum::<usize>(), 3);
    }

    fn with_checksum(mut b: Vec<u8>) -> Vec<u8> {
        let body = b.len() - 8;
        let mut h = crate::hash::FNV_OFFSET;
        fnv(&mut h, &b[..body]);
        b[body..].copy_from_slice(&h.to_le_bytes());
        b
    }

    #[test]
    fn a_view_round_trips_bit_for_bit() {
        let v = view();
        let b = encode_view(42, &v);
        let back = parse_view(&b, Path::new("v.nbfview"), 42).unwrap();
        same(&v, &back);
    }

    #[test]
    fn damaged_files_and_other_keys_are_refused_not_trusted() {
        let p = Path::new("v.nbfview");
        let b = encode_view(42, &view());
        let e = parse_view(&b, p, 43).unwrap_err().to_string();
        assert!(e.contains("v.nbfview") && e.contains("another key"), "{e}");
        // Every truncation, raw and with a valid checksum over what is left
        // (so the structural checks behind the checksum are reached).
        for len in 0..b.len() {
            assert!(parse_view(&b[..len], p, 42).is_err(), "truncated to {len}");
            if len >= 24 && len < b.len() - 8 {
                let mut t = b[..len].to_vec();
                t.extend_from_slice(&[0; 8]);
                assert!(
                    parse_view(&with_checksum(t), p, 42).is_err(),
                    "cut at {len}"
                );
            }
        }
        // Every single byte of the body changed, checksum fixed: an error
        // or a view whose indices are still valid, never a panic.
        for at in 16..b.len() - 8 {
            let mut t = b.clone();
            t[at] ^= 0xA5;
            if let Ok(v) = parse_view(&with_checksum(t), p, 42) {
                assert!(v.index.iter().all(|&i| i < v.width * v.height));
                let nn = (v.n * v.n) as u32;
                assert!(
                    v.haar
                        .iter()
                        .flatten()
                        .all(|c| c.details.iter().all(|d| d.0 > 0 && d.0 < nn))
                );
            }
        }
        // A changed byte without a fixed checksum is caught by the checksum.
        let mut t = b.clone();
        t[30] ^= 1;
        let e = parse_view(&t, p, 42).unwrap_err().to_string();
        assert!(e.contains("checksum"), "{e}");
    }
}
