//! The classical bases' per-pixel work on the device, so that run-time
//! comparisons with the neural basis happen on the same device: SH double and
//! triple products (`glsl/sh_dpi.comp`, `glsl/sh_tpi.comp`), the Haar-wavelet
//! sparse double product and tripling-theorem triple product
//! (`glsl/haar_dpi.comp`, `glsl/haar_tpi.comp`) and the spherical-Gaussian
//! double and triple products (`glsl/sg_dpi.comp`, `glsl/sg_tpi.comp`).
//! Each launcher sits next to its scalar
//! reference, which runs the CPU implementation of [`crate::basis`] on exactly
//! the values the kernel reads (rounded to the storage type).
//!
//! Per frame a launcher takes the light (`set_light`); per pixel it reads a
//! transport (or visibility and BRDF) record uploaded by its
//! `upload_*` helper, and writes RGB as [`Rows`] of 3 columns, the layout
//! the DPI/TPI networks write. Per-pixel records keep every channel padded to
//! a multiple of 8 stored values, so that no texel straddles two channels.

use crate::basis::{haar, sg, sh};
use crate::error::{Error, Result};
use crate::kernels::{Precision, Rows, SaturationCounter, spv_variants, variant_desc};
use crate::vk::{Binding, Buffer, Context, KernelDesc, Recorder};

/// Invocations per workgroup (local_size_x); one invocation per pixel.
pub const WORKGROUP_SIZE: u32 = crate::kernels::ITEMS_PER_WORKGROUP;
const PUSH_SIZE: u32 = 4;

static SH_DPI: [(Precision, &str, &[u8]); 3] = spv_variants!("sh_dpi");
static SH_TPI: [(Precision, &str, &[u8]); 3] = spv_variants!("sh_tpi");
static HAAR_DPI: [(Precision, &str, &[u8]); 3] = spv_variants!("haar_dpi");
static HAAR_TPI: [(Precision, &str, &[u8]); 3] = spv_variants!("haar_tpi");
static SG_DPI: [(Precision, &str, &[u8]); 3] = spv_variants!("sg_dpi");
static SG_TPI: [(Precision, &str, &[u8]); 3] = spv_variants!("sg_tpi");

use Binding::{Storage, TexelRgba32Uint as Texel};
/// t, y, saturation counter, light.
const SH_DPI_BINDINGS: &[Binding] = &[Texel, Storage, Storage, Storage];
/// v, b, y, saturation counter, light product matrices.
const SH_TPI_BINDINGS: &[Binding] = &[Texel, Texel, Storage, Storage, Storage];
/// values, indices, y, saturation counter, light coefficients.
const HAAR_DPI_BINDINGS: &[Binding] = &[Texel, Texel, Storage, Storage, Texel];
/// v values, v indices, b values, b indices, y, saturation counter, light
/// coefficients and square values.
const HAAR_TPI_BINDINGS: &[Binding] = &[Texel, Texel, Texel, Texel, Storage, Storage, Texel];
/// t, y, saturation counter, light lobes.
const SG_DPI_BINDINGS: &[Binding] = &[Texel, Storage, Storage, Storage];
/// v, b, y, saturation counter, light lobes.
const SG_TPI_BINDINGS: &[Binding] = &[Texel, Texel, Storage, Storage, Storage];

/// Every baseline module of precision `p` (for `nbf info` and the interface tests).
pub fn descs(p: Precision) -> [KernelDesc; 6] {
    [
        variant_desc(&SH_DPI, p, SH_DPI_BINDINGS, PUSH_SIZE),
        variant_desc(&SH_TPI, p, SH_TPI_BINDINGS, PUSH_SIZE),
        variant_desc(&HAAR_DPI, p, HAAR_DPI_BINDINGS, PUSH_SIZE),
        variant_desc(&HAAR_TPI, p, HAAR_TPI_BINDINGS, PUSH_SIZE),
        variant_desc(&SG_DPI, p, SG_DPI_BINDINGS, PUSH_SIZE),
        variant_desc(&SG_TPI, p, SG_TPI_BINDINGS, PUSH_SIZE),
    ]
}

/// A per-channel width rounded up to whole texels of 8 stored values.
pub fn pad8(w: usize) -> usize {
    w.div_ceil(8).max(1) * 8
}

/// The light as the kernels see it: fp32, except that the fp16-arithmetic
/// variants convert it to fp16 on load.
fn light_round(p: Precision, v: f64) -> f64 {
    match p {
        Precision::F16Arith => p.round(v as f32) as f64,
        _ => v as f32 as f64,
    }
}

fn store_round(p: Precision, v: f64) -> f64 {
    p.round(v as f32) as f64
}

/// Refuses a kernel shape whose invocations would run more loop iterations
/// than the device allows (llvmpipe ends them silently past its limit: the
/// frame would be wrong, not slow).
fn check_loop_iterations(ctx: &Context, kernel: &str, shape: &str, iterations: u64) -> Result<()> {
    match ctx.caps().loop_iteration_limit() {
        Some(limit) if iterations > limit => Err(Error::Limit {
            what: format!(
                "kernel {kernel}: {shape} runs {iterations} loop iterations per invocation, which"
            ),
            limit_name: "of llvmpipe's loop iterations per invocation (Mesa's LP_MAX_TGSI_LOOP_ITERATIONS; loops past it end silently)",
            limit,
        }),
        _ => Ok(()),
    }
}

fn not_finite(kernel: &str, what: &str) -> Error {
    Error::arg(kernel, format!("{what} is not finite"))
}

/// Uploads `n` records of 3 channels × `w` values (`data`, channel-major per
/// record) as rows of 3 × [`pad8`]`(w)` values, each channel zero padded.
fn channel_rows(
    ctx: &Context,
    name: &str,
    data: &[f32],
    n: usize,
    w: usize,
    precision: Precision,
) -> Result<Rows> {
    if data.len() != n * 3 * w {
        return Err(Error::arg(
            name,
            format!("{} values given for {n} records of 3 x {w}", data.len()),
        ));
    }
    let w8 = pad8(w);
    let mut padded = vec![0f32; n * 3 * w8];
    for (r, src) in data.chunks_exact(w).enumerate() {
        padded[r * w8..r * w8 + w].copy_from_slice(src);
    }
    rows_of(ctx, name, &padded, n, 3 * w8, precision)
}

/// `Rows::upload`, but also for 0 rows (a 1-row buffer with `n` = 0, since
/// a buffer cannot be empty).
fn rows_of(
    ctx: &Context,
    name: &str,
    data: &[f32],
    n: usize,
    cols: usize,
    precision: Precision,
) -> Result<Rows> {
    if n == 0 {
        let mut rows = Rows::new(ctx, name, 1, cols, precision)?;
        rows.n = 0;
        return Ok(rows);
    }
    Rows::upload(ctx, name, data, n, cols, precision)
}

/// Checks one per-pixel input and the RGB output.
fn check_rows(kernel: &str, x: &Rows, cols: usize, y: &Rows, p: Precision) -> Result<()> {
    Rows::check_io(kernel, x, y, cols, 3, p)
}

/// What every baseline launcher holds besides its shape: the frame's light
/// (or light product matrix) and the saturation counter, and how it records.
struct PixelKernel {
    light: Buffer,
    saturated: SaturationCounter,
}

impl PixelKernel {
    fn new(ctx: &Context, light_name: &str, light_bytes: u64) -> Result<PixelKernel> {
        Ok(PixelKernel {
            light: ctx.create_buffer(light_name, light_bytes)?,
            saturated: SaturationCounter::new(ctx)?,
        })
    }

    /// Records `desc` over `n` pixels: per-pixel bindings, then the counter and the light.
    fn record(
        &self,
        rec: &mut Recorder<'_>,
        desc: &KernelDesc,
        spec: &[(u32, u32)],
        per_row: &[(&Buffer, u64, Binding)],
        n: usize,
    ) -> Result<()> {
        let pipe = rec.context().pipeline(desc, spec)?;
        crate::kernels::record_items(
            rec,
            &pipe,
            desc.name,
            per_row,
            &[self.saturated.binding(), self.light.whole()],
            n,
        )
    }
}

/// A reference result: the value and the sum of the magnitudes of its terms
/// (what rounding errors scale with).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RefRgb {
    pub rgb: [f64; 3],
    pub abs: [f64; 3],
}

impl RefRgb {
    /// The largest excess of |got − rgb| over a tolerance of `rel_terms` × abs
    /// + `rel_out` × |rgb| over the channels (≤ 0 means within tolerance).
    pub fn excess(&self, got: &[f32], rel_terms: f64, rel_out: f64) -> f64 {
        (0..3)
            .map(|c| {
                (got[c] as f64 - self.rgb[c]).abs()
                    - rel_terms * self.abs[c]
                    - rel_out * self.rgb[c].abs()
            })
            .fold(f64::NEG_INFINITY, f64::max)
    }
}

/// Flattens per-pixel SH coefficients (3 channels of (l_max+1)² each) into
/// the channel-major layout the SH kernels read.
fn flatten_sh(kernel: &str, pixels: &[[Vec<f64>; 3]], c: usize) -> Result<Vec<f32>> {
    let mut flat = Vec::with_capacity(pixels.len() * 3 * c);
    for (i, px) in pixels.iter().enumerate() {
        for ch in px {
            if ch.len() != c {
                return Err(Error::arg(
                    kernel,
                    format!("pixel {i}: {} coefficients, not {c}", ch.len()),
                ));
            }
            flat.extend(ch.iter().map(|&v| v as f32));
        }
    }
    Ok(flat)
}

// ---------------------------------------------------------------- SH DPI

/// SH double product per pixel: `rgb[c] = Σ_k T[c][k] L[c][k]`.
///
/// Threads: `Send + Sync`; recording takes `&self` (tests/hygiene.rs).
pub struct ShDpi {
    l_max: usize,
    c: usize,
    precision: Precision,
    k: PixelKernel,
}

impl ShDpi {
    pub fn new(ctx: &Context, l_max: usize, precision: Precision) -> Result<ShDpi> {
        let c = sh::count(l_max);
        let me = ShDpi {
            l_max,
            c,
            precision,
            k: PixelKernel::new(ctx, "sh_dpi.light", (3 * pad8(c) * 4) as u64)?,
        };
        ctx.pipeline(&me.desc(), &me.spec())?;
        Ok(me)
    }
    fn desc(&self) -> KernelDesc {
        variant_desc(&SH_DPI, self.precision, SH_DPI_BINDINGS, PUSH_SIZE)
    }
    fn spec(&self) -> Vec<(u32, u32)> {
        vec![(0, WORKGROUP_SIZE), (1, pad8(self.c) as u32)]
    }
    pub fn name(&self) -> &'static str {
        self.desc().name
    }
    pub fn coefficients(&self) -> usize {
        self.c
    }

    /// The frame's light: 3 channels of (l_max+1)² coefficients. Call it when
    /// earlier work reading the light has completed.
    pub fn set_light(&self, ctx: &Context, light: &[Vec<f64>; 3]) -> Result<()> {
        let flat = flatten_sh(self.name(), std::slice::from_ref(light), self.c)?;
        if flat.iter().any(|v| !v.is_finite()) {
            return Err(not_finite(self.name(), "a light coefficient"));
        }
        let c8 = pad8(self.c);
        let mut padded = vec![0f32; 3 * c8];
        for ch in 0..3 {
            padded[ch * c8..ch * c8 + self.c].copy_from_slice(&flat[ch * self.c..][..self.c]);
        }
        ctx.upload(&self.k.light, 0, &padded)
    }

    /// Per-pixel transport coefficients as the kernel's rows.
    pub fn upload_transport(
        &self,
        ctx: &Context,
        name: &str,
        pixels: &[[Vec<f64>; 3]],
    ) -> Result<Rows> {
        let flat = flatten_sh(name, pixels, self.c)?;
        channel_rows(ctx, name, &flat, pixels.len(), self.c, self.precision)
    }

    /// Records the shading of every row of `t` into `y` (3 columns).
    pub fn record(&self, rec: &mut Recorder<'_>, t: &Rows, y: &Rows) -> Result<()> {
        check_rows(self.name(), t, 3 * pad8(self.c), y, self.precision)?;
        self.k.record(
            rec,
            &self.desc(),
            &self.spec(),
            &[
                (&t.buffer, t.row_bytes(), Texel),
                (&y.buffer, y.row_bytes(), Storage),
            ],
            t.n,
        )
    }

    /// Values saturated on store since the last call (after the work completed).
    pub fn take_saturated(&self, ctx: &Context) -> Result<u32> {
        self.k.saturated.take(ctx)
    }

    /// Scalar reference: [`sh::dpi`] per channel on the values the kernel reads.
    pub fn reference(&self, light: &[Vec<f64>; 3], pixels: &[[Vec<f64>; 3]]) -> Vec<RefRgb> {
        let p = self.precision;
        let l = light
            .clone()
            .map(|ch| ch.iter().map(|&v| light_round(p, v)).collect::<Vec<_>>());
        pixels
            .iter()
            .map(|px| {
                let t = px
                    .clone()
                    .map(|ch| ch.iter().map(|&v| store_round(p, v)).collect::<Vec<_>>());
                RefRgb {
                    rgb: [0, 1, 2].map(|c| sh::dpi(&l[c], &t[c])),
                    abs: [0, 1, 2]
                        .map(|c| l[c].iter().zip(&t[c]).map(|(a, b)| (a * b).abs()).sum()),
                }
            })
            .collect()
    }

    pub fn l_max(&self) -> usize {
        self.l_max
    }
}

// ---------------------------------------------------------------- SH TPI

/// SH triple product per pixel: `rgb[c] = Σ_ijk G_ijk L[c][i] V[c][j] B[c][k]`
/// through the light's product matrix, computed once per frame.
///
/// Threads: `Send + Sync`; recording takes `&self` (tests/hygiene.rs).
pub struct ShTpi {
    c: usize,
    precision: Precision,
    gaunt: sh::Gaunt,
    /// Per channel C×C (unpadded), the last light's product matrix.
    matrix: Vec<f64>,
    k: PixelKernel,
}

impl ShTpi {
    pub fn new(ctx: &Context, l_max: usize, precision: Precision) -> Result<ShTpi> {
        let c = sh::count(l_max);
        let c8 = pad8(c);
        // sh_tpi.comp per channel: two passes over the B and V words, and per
        // V coefficient a row dot over the B words (the j loop is unrolled).
        let words = (c8 / precision.storage_per_uvec4()) as u64;
        let per = precision.storage_per_uvec4() as u64;
        check_loop_iterations(
            ctx,
            "sh_tpi",
            &format!("degree {l_max} in {precision:?}"),
            3 * (2 * words + words * per * words),
        )?;
        let me = ShTpi {
            c,
            precision,
            gaunt: sh::Gaunt::new(l_max),
            matrix: vec![0.0; 3 * c * c],
            k: PixelKernel::new(ctx, "sh_tpi.light_matrix", (3 * c8 * c8 * 4) as u64)?,
        };
        ctx.pipeline(&me.desc(), &me.spec())?;
        Ok(me)
    }
    fn desc(&self) -> KernelDesc {
        variant_desc(&SH_TPI, self.precision, SH_TPI_BINDINGS, PUSH_SIZE)
    }
    fn spec(&self) -> Vec<(u32, u32)> {
        vec![(0, WORKGROUP_SIZE), (1, pad8(self.c) as u32)]
    }
    pub fn name(&self) -> &'static str {
        self.desc().name
    }

    /// The frame's light: builds `M[c][j][k] = Σ_i G_ijk L[c][i]` from the
    /// sparse Gaunt table (every distinct ordering of each stored entry) and
    /// uploads it. Call it when earlier work reading the light has completed.
    pub fn set_light(&mut self, ctx: &Context, light: &[Vec<f64>; 3]) -> Result<()> {
        let flat = flatten_sh(self.name(), std::slice::from_ref(light), self.c)?;
        if flat.iter().any(|v| !v.is_finite()) {
            return Err(not_finite(self.name(), "a light coefficient"));
        }
        let (c, c8, p) = (self.c, pad8(self.c), self.precision);
        let l: Vec<f64> = flat.iter().map(|&v| light_round(p, v as f64)).collect();
        self.matrix.iter_mut().for_each(|v| *v = 0.0);
        for &(a, b, e, g) in &self.gaunt.entries {
            let (a, b, e) = (a as usize, b as usize, e as usize);
            let mut perms = [
                (a, b, e),
                (a, e, b),
                (b, a, e),
                (b, e, a),
                (e, a, b),
                (e, b, a),
            ];
            perms.sort_unstable();
            let mut last = None;
            for &(i, j, k) in &perms {
                if last == Some((i, j, k)) {
                    continue;
                }
                last = Some((i, j, k));
                for ch in 0..3 {
                    self.matrix[(ch * c + j) * c + k] += g * l[ch * c + i];
                }
            }
        }
        let mut padded = vec![0f32; 3 * c8 * c8];
        for ch in 0..3 {
            for j in 0..c {
                for k in 0..c {
                    padded[(ch * c8 + j) * c8 + k] = self.matrix[(ch * c + j) * c + k] as f32;
                }
            }
        }
        ctx.upload(&self.k.light, 0, &padded)
    }

    /// Per-pixel visibility or BRDF coefficients as the kernel's rows.
    pub fn upload_coefficients(
        &self,
        ctx: &Context,
        name: &str,
        pixels: &[[Vec<f64>; 3]],
    ) -> Result<Rows> {
        let flat = flatten_sh(name, pixels, self.c)?;
        channel_rows(ctx, name, &flat, pixels.len(), self.c, self.precision)
    }

    /// Records the relighting of every pixel: visibility rows `v`, BRDF rows
    /// `b`, RGB into `y`.
    pub fn record(&self, rec: &mut Recorder<'_>, v: &Rows, b: &Rows, y: &Rows) -> Result<()> {
        let cols = 3 * pad8(self.c);
        check_rows(self.name(), v, cols, y, self.precision)?;
        check_rows(self.name(), b, cols, y, self.precision)?;
        self.k.record(
            rec,
            &self.desc(),
            &self.spec(),
            &[
                (&v.buffer, v.row_bytes(), Texel),
                (&b.buffer, b.row_bytes(), Texel),
                (&y.buffer, y.row_bytes(), Storage),
            ],
            v.n,
        )
    }

    pub fn take_saturated(&self, ctx: &Context) -> Result<u32> {
        self.k.saturated.take(ctx)
    }

    /// Scalar reference: [`sh::Gaunt::tpi`] per channel on the values the
    /// kernel reads (independent of the product matrix); `abs` is
    /// Σ_jk |V_j| |M_jk| |B_k| of the last light's matrix.
    pub fn reference(
        &self,
        light: &[Vec<f64>; 3],
        vis: &[[Vec<f64>; 3]],
        brdf: &[[Vec<f64>; 3]],
    ) -> Vec<RefRgb> {
        let (p, c) = (self.precision, self.c);
        let l = light
            .clone()
            .map(|ch| ch.iter().map(|&v| light_round(p, v)).collect::<Vec<_>>());
        let round = |px: &[Vec<f64>; 3]| {
            px.clone()
                .map(|ch| ch.iter().map(|&v| store_round(p, v)).collect::<Vec<_>>())
        };
        vis.iter()
            .zip(brdf)
            .map(|(v, b)| {
                let (v, b) = (round(v), round(b));
                RefRgb {
                    rgb: [0, 1, 2].map(|ch| self.gaunt.tpi(&l[ch], &v[ch], &b[ch])),
                    abs: [0, 1, 2].map(|ch| {
                        let m = &self.matrix[ch * c * c..(ch + 1) * c * c];
                        (0..c)
                            .map(|j| {
                                v[ch][j].abs()
                                    * (0..c).map(|k| (m[j * c + k] * b[ch][k]).abs()).sum::<f64>()
                            })
                            .sum()
                    }),
                }
            })
            .collect()
    }
}

// ---------------------------------------------------------------- Haar DPI

/// Detail indices must be strictly increasing (the `Sparse` contract): a
/// repeated index would be summed by the kernel but not by [`haar::dpi`].
fn check_increasing(kernel: &str, what: &str, s: &haar::Sparse) -> Result<()> {
    match s.details.windows(2).position(|w| w[0].0 >= w[1].0) {
        Some(k) => Err(Error::arg(
            kernel,
            format!(
                "{what}: detail indices are not strictly increasing at entry {}",
                k + 1
            ),
        )),
        None => Ok(()),
    }
}

/// Per-pixel kept wavelet coefficients on the device: values (storage type)
/// and u16 indices in the same layout, the scaling coefficient first (index 0).
pub struct HaarTransport {
    pub values: Rows,
    pub indices: Buffer,
    /// (index, value) pairs per channel, padded to 8.
    pub pairs8: usize,
    /// The octahedral resolution the indices refer to.
    pub n_map: usize,
    /// The index of the padding slots: 0 for the double product (a pair
    /// (0, 0) adds nothing), 0xffff for the triple product (the sorted search
    /// ends there).
    pub pad: u16,
}

/// Checks one sparse channel against a kernel's map resolution and slots.
fn check_sparse(
    kernel: &str,
    what: &str,
    s: &haar::Sparse,
    n_map: usize,
    pairs8: usize,
) -> Result<()> {
    if s.n != n_map {
        return Err(Error::arg(
            kernel,
            format!(
                "{what}: coefficients of a {0}x{0} map, the kernel was made for {n_map}x{n_map}",
                s.n
            ),
        ));
    }
    if s.details.len() + 1 > pairs8 {
        return Err(Error::arg(
            kernel,
            format!(
                "{what}: {} details, the kernel keeps at most {}",
                s.details.len(),
                pairs8 - 1
            ),
        ));
    }
    let n2 = (n_map * n_map) as u32;
    if let Some(&(i, _)) = s.details.iter().find(|&&(i, _)| i == 0 || i >= n2) {
        return Err(Error::arg(
            kernel,
            format!("{what}: detail index {i} outside 1..{n2}"),
        ));
    }
    check_increasing(kernel, what, s)?;
    if !s.scaling.is_finite() || s.details.iter().any(|d| !d.1.is_finite()) {
        return Err(not_finite(kernel, &format!("{what}: a coefficient")));
    }
    Ok(())
}

/// Per-pixel kept coefficients as a [`HaarTransport`]: per channel the
/// scaling coefficient (index 0), the details in index order, then `pad`.
#[allow(clippy::too_many_arguments)]
fn haar_upload(
    ctx: &Context,
    kernel: &str,
    name: &str,
    pixels: &[[haar::Sparse; 3]],
    n_map: usize,
    pairs8: usize,
    pad: u16,
    precision: Precision,
) -> Result<HaarTransport> {
    let n = pixels.len();
    let p8 = pairs8;
    let mut values = vec![0f32; n * 3 * p8];
    let mut indices = vec![pad; n.max(1) * 3 * p8];
    for (i, px) in pixels.iter().enumerate() {
        for (ch, s) in px.iter().enumerate() {
            check_sparse(
                kernel,
                &format!("{name} pixel {i} channel {ch}"),
                s,
                n_map,
                p8,
            )?;
            let e0 = (i * 3 + ch) * p8;
            values[e0] = s.scaling as f32;
            indices[e0] = 0;
            for (k, &(idx, v)) in s.details.iter().enumerate() {
                values[e0 + 1 + k] = v as f32;
                indices[e0 + 1 + k] = idx as u16;
            }
        }
    }
    Ok(HaarTransport {
        values: rows_of(ctx, name, &values, n, 3 * p8, precision)?,
        indices: ctx.buffer_from(&format!("{name}.indices"), &indices)?,
        pairs8: p8,
        n_map,
        pad,
    })
}

/// A sparse channel with its values rounded by `r`.
fn haar_rounded(s: &haar::Sparse, r: impl Fn(f64) -> f64) -> haar::Sparse {
    haar::Sparse {
        n: s.n,
        scaling: r(s.scaling),
        details: s.details.iter().map(|&(i, v)| (i, r(v))).collect(),
    }
}

/// Haar-wavelet sparse double product per pixel.
///
/// Threads: `Send + Sync`; recording takes `&self` (tests/hygiene.rs).
pub struct HaarDpi {
    pairs8: usize,
    n_map: usize,
    precision: Precision,
    k: PixelKernel,
}

impl HaarDpi {
    /// `n_map`: the octahedral resolution (a power of two, at most 256 so that
    /// indices fit 16 bits); `k`: details kept per channel (pixels may keep fewer).
    pub fn new(ctx: &Context, n_map: usize, k: usize, precision: Precision) -> Result<HaarDpi> {
        if !n_map.is_power_of_two() || n_map > 256 {
            return Err(Error::arg(
                "haar_dpi",
                format!("map resolution {n_map}: a power of two up to 256 (16-bit indices)"),
            ));
        }
        let me = HaarDpi {
            pairs8: pad8(1 + k),
            n_map,
            precision,
            k: PixelKernel::new(ctx, "haar_dpi.light", (n_map * n_map * 16) as u64)?,
        };
        ctx.pipeline(&me.desc(), &me.spec())?;
        Ok(me)
    }
    fn desc(&self) -> KernelDesc {
        variant_desc(&HAAR_DPI, self.precision, HAAR_DPI_BINDINGS, PUSH_SIZE)
    }
    fn spec(&self) -> Vec<(u32, u32)> {
        vec![(0, WORKGROUP_SIZE), (1, self.pairs8 as u32)]
    }
    pub fn name(&self) -> &'static str {
        self.desc().name
    }

    /// The frame's light (its kept coefficients, any number of them) as the
    /// dense coefficient array the kernel gathers from.
    pub fn set_light(&self, ctx: &Context, light: &[haar::Sparse; 3]) -> Result<()> {
        let n2 = self.n_map * self.n_map;
        let mut dense = vec![[0f32; 4]; n2];
        for (ch, s) in light.iter().enumerate() {
            if s.n != self.n_map || !s.scaling.is_finite() {
                return Err(Error::arg(
                    self.name(),
                    format!(
                        "light channel {ch}: a {0}x{0} map (the kernel's is {1}x{1}) or a scaling coefficient that is not finite",
                        s.n, self.n_map
                    ),
                ));
            }
            check_increasing(self.name(), &format!("light channel {ch}"), s)?;
            dense[0][ch] = s.scaling as f32;
            for &(i, v) in &s.details {
                if i as usize >= n2 || !v.is_finite() {
                    return Err(Error::arg(
                        self.name(),
                        format!("light: detail {i} = {v} unusable"),
                    ));
                }
                dense[i as usize][ch] = v as f32;
            }
        }
        ctx.upload(&self.k.light, 0, &dense)
    }

    /// Per-pixel kept transport coefficients as the kernel's two buffers.
    pub fn upload_transport(
        &self,
        ctx: &Context,
        name: &str,
        pixels: &[[haar::Sparse; 3]],
    ) -> Result<HaarTransport> {
        haar_upload(
            ctx,
            self.name(),
            name,
            pixels,
            self.n_map,
            self.pairs8,
            0,
            self.precision,
        )
    }

    pub fn record(&self, rec: &mut Recorder<'_>, t: &HaarTransport, y: &Rows) -> Result<()> {
        if t.pairs8 != self.pairs8 || t.n_map != self.n_map || t.pad != 0 {
            return Err(Error::arg(
                self.name(),
                "transport uploaded for another wavelet kernel",
            ));
        }
        check_rows(self.name(), &t.values, 3 * self.pairs8, y, self.precision)?;
        self.k.record(
            rec,
            &self.desc(),
            &self.spec(),
            &[
                (&t.values.buffer, t.values.row_bytes(), Texel),
                (&t.indices, (3 * self.pairs8 * 2) as u64, Texel),
                (&y.buffer, y.row_bytes(), Storage),
            ],
            t.values.n,
        )
    }

    pub fn take_saturated(&self, ctx: &Context) -> Result<u32> {
        self.k.saturated.take(ctx)
    }

    /// Scalar reference: [`haar::dpi`] per channel on the values the kernel reads.
    pub fn reference(
        &self,
        light: &[haar::Sparse; 3],
        pixels: &[[haar::Sparse; 3]],
    ) -> Vec<RefRgb> {
        let p = self.precision;
        let l = light
            .clone()
            .map(|s| haar_rounded(&s, |v| light_round(p, v)));
        pixels
            .iter()
            .map(|px| {
                let t = px.clone().map(|s| haar_rounded(&s, |v| store_round(p, v)));
                let abs = |a: &haar::Sparse, b: &haar::Sparse| {
                    haar::dpi(&haar_rounded(a, f64::abs), &haar_rounded(b, f64::abs))
                };
                RefRgb {
                    rgb: [0, 1, 2].map(|c| haar::dpi(&l[c], &t[c])),
                    abs: [0, 1, 2].map(|c| abs(&l[c], &t[c])),
                }
            })
            .collect()
    }
}

// ---------------------------------------------------------------- Haar TPI

/// Haar-wavelet triple product per pixel by the tripling theorem
/// (`glsl/haar_tpi.comp`): the light dense, the pixel's visibility and BRDF
/// coefficients sparse and searched.
///
/// Threads: `Send + Sync`; recording takes `&self` (tests/hygiene.rs).
pub struct HaarTpi {
    pairs8: usize,
    n_map: usize,
    precision: Precision,
    k: PixelKernel,
}

impl HaarTpi {
    /// `n_map`: the octahedral resolution (a power of two from 2 to 128, so
    /// that every index is below the padding's 0xffff); `k`: details kept
    /// per channel (pixels may keep fewer).
    pub fn new(ctx: &Context, n_map: usize, k: usize, precision: Precision) -> Result<HaarTpi> {
        if !n_map.is_power_of_two() || !(2..=128).contains(&n_map) {
            return Err(Error::arg(
                "haar_tpi",
                format!("map resolution {n_map}: a power of two from 2 to 128"),
            ));
        }
        // The kernel's search runs 11 fixed steps (2048 slots), and its two
        // passes over the details are its only loops: 6 (k + 1) iterations.
        if pad8(1 + k) > 2048 {
            return Err(Error::arg(
                "haar_tpi",
                format!("{k} details: the kernel keeps at most 2047"),
            ));
        }
        let texels = n_map * n_map + (n_map * n_map - 1) / 3;
        let me = HaarTpi {
            pairs8: pad8(1 + k),
            n_map,
            precision,
            k: PixelKernel::new(ctx, "haar_tpi.light", (texels * 16) as u64)?,
        };
        ctx.pipeline(&me.desc(), &me.spec())?;
        Ok(me)
    }
    fn desc(&self) -> KernelDesc {
        variant_desc(&HAAR_TPI, self.precision, HAAR_TPI_BINDINGS, PUSH_SIZE)
    }
    fn spec(&self) -> Vec<(u32, u32)> {
        vec![
            (0, WORKGROUP_SIZE),
            (1, self.pairs8 as u32),
            (2, self.n_map as u32),
        ]
    }
    pub fn name(&self) -> &'static str {
        self.desc().name
    }

    /// The light as the kernel reads it: its coefficients rounded to fp32
    /// (every variant reads them so).
    fn light_f32(&self, light: &[haar::Sparse; 3]) -> Result<[haar::Sparse; 3]> {
        for (ch, s) in light.iter().enumerate() {
            // The pixels' checks, without their slot limit (the light is dense).
            let what = format!("light channel {ch}");
            check_sparse(self.name(), &what, s, self.n_map, usize::MAX)?;
        }
        Ok(light.clone().map(|s| haar_rounded(&s, |v| v as f32 as f64)))
    }

    /// The frame's light (its kept coefficients, any number of them): the
    /// dense coefficients, then [`haar::square_values`] of each channel.
    pub fn set_light(&self, ctx: &Context, light: &[haar::Sparse; 3]) -> Result<()> {
        let light = self.light_f32(light)?;
        let n2 = self.n_map * self.n_map;
        let mut texels = vec![[0f32; 4]; n2 + (n2 - 1) / 3];
        for (ch, s) in light.iter().enumerate() {
            texels[0][ch] = s.scaling as f32;
            for &(i, v) in &s.details {
                texels[i as usize][ch] = v as f32;
            }
            for (t, v) in texels[n2..].iter_mut().zip(haar::square_values(s)) {
                t[ch] = v as f32;
            }
        }
        ctx.upload(&self.k.light, 0, &texels)
    }

    /// Per-pixel kept visibility (or BRDF) coefficients as the kernel's two
    /// buffers (sorted, padded with index 0xffff).
    pub fn upload(
        &self,
        ctx: &Context,
        name: &str,
        pixels: &[[haar::Sparse; 3]],
    ) -> Result<HaarTransport> {
        haar_upload(
            ctx,
            self.name(),
            name,
            pixels,
            self.n_map,
            self.pairs8,
            0xffff,
            self.precision,
        )
    }

    pub fn record(
        &self,
        rec: &mut Recorder<'_>,
        v: &HaarTransport,
        b: &HaarTransport,
        y: &Rows,
    ) -> Result<()> {
        for t in [v, b] {
            if t.pairs8 != self.pairs8 || t.n_map != self.n_map || t.pad != 0xffff {
                return Err(Error::arg(
                    self.name(),
                    "coefficients uploaded for another wavelet kernel",
                ));
            }
            check_rows(self.name(), &t.values, 3 * self.pairs8, y, self.precision)?;
        }
        if v.values.n != b.values.n {
            return Err(Error::arg(
                self.name(),
                format!(
                    "{} visibility rows but {} BRDF rows",
                    v.values.n, b.values.n
                ),
            ));
        }
        let idx_bytes = (3 * self.pairs8 * 2) as u64;
        self.k.record(
            rec,
            &self.desc(),
            &self.spec(),
            &[
                (&v.values.buffer, v.values.row_bytes(), Texel),
                (&v.indices, idx_bytes, Texel),
                (&b.values.buffer, b.values.row_bytes(), Texel),
                (&b.indices, idx_bytes, Texel),
                (&y.buffer, y.row_bytes(), Storage),
            ],
            v.values.n,
        )
    }

    pub fn take_saturated(&self, ctx: &Context) -> Result<u32> {
        self.k.saturated.take(ctx)
    }

    /// Scalar reference: [`haar::tpi`] per channel on the values the kernel
    /// reads (the light in fp32, the pixels' in the storage type); `abs` is
    /// [`haar::tpi_magnitude`], the sum of the terms' magnitudes.
    pub fn reference(
        &self,
        light: &[haar::Sparse; 3],
        vis: &[[haar::Sparse; 3]],
        brdf: &[[haar::Sparse; 3]],
    ) -> Result<Vec<RefRgb>> {
        let l = self.light_f32(light)?;
        let p = self.precision;
        Ok(vis
            .iter()
            .zip(brdf)
            .map(|(v, b)| {
                let v = v.clone().map(|s| haar_rounded(&s, |x| store_round(p, x)));
                let b = b.clone().map(|s| haar_rounded(&s, |x| store_round(p, x)));
                RefRgb {
                    rgb: [0, 1, 2].map(|c| haar::tpi(&l[c], &v[c], &b[c])),
                    abs: [0, 1, 2].map(|c| haar::tpi_magnitude(&l[c], &v[c], &b[c])),
                }
            })
            .collect())
    }
}

// ---------------------------------------------------------------- SG DPI

/// Signed octahedral encoding of a unit vector into [-1, 1]² (Meyer et al.
/// 2010): how a transport lobe's axis is stored in 2 numbers.
pub fn oct_encode(d: [f64; 3]) -> [f64; 2] {
    let s = d[0].abs() + d[1].abs() + d[2].abs();
    let (x, y) = (d[0] / s, d[1] / s);
    let sign = |v: f64| if v >= 0.0 { 1.0 } else { -1.0 };
    if d[2] < 0.0 {
        [(1.0 - y.abs()) * sign(x), (1.0 - x.abs()) * sign(y)]
    } else {
        [x, y]
    }
}

/// The inverse of [`oct_encode`], as `sg_dpi.comp` decodes it.
pub fn oct_decode(e: [f64; 2]) -> [f64; 3] {
    let sign = |v: f64| if v >= 0.0 { 1.0 } else { -1.0 };
    let mut d = [e[0], e[1], 1.0 - e[0].abs() - e[1].abs()];
    if d[2] < 0.0 {
        let (x, y) = (d[0], d[1]);
        d[0] = (1.0 - y.abs()) * sign(x);
        d[1] = (1.0 - x.abs()) * sign(y);
    }
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    d.map(|v| v / n)
}

fn check_lobe(kernel: &str, what: &str, l: &sg::Lobe, ch: usize) -> Result<()> {
    let ok = l.axis.iter().all(|v| v.is_finite())
        && l.sharpness.is_finite()
        && l.sharpness >= 0.0
        && l.amplitude[ch].is_finite()
        && (l.axis[0].abs() + l.axis[1].abs() + l.axis[2].abs()) > 0.0;
    if ok {
        Ok(())
    } else {
        Err(Error::arg(
            kernel,
            format!(
                "{what}: a lobe needs a non-zero finite axis, finite sharpness >= 0 and a finite amplitude"
            ),
        ))
    }
}

/// The light's lobes as `sg_lobe.glsl` reads them: (λ μ, λ), (a, 0, 0, 0).
fn sg_light_data(
    kernel: &str,
    light: &[Vec<sg::Lobe>; 3],
    light_lobes: usize,
) -> Result<Vec<[f32; 4]>> {
    let mut data = vec![[0f32; 4]; 3 * light_lobes * 2];
    for (ch, lobes) in light.iter().enumerate() {
        if lobes.len() != light_lobes {
            return Err(Error::arg(
                kernel,
                format!(
                    "light channel {ch}: {} lobes, the kernel takes {light_lobes}",
                    lobes.len(),
                ),
            ));
        }
        for (k, l) in lobes.iter().enumerate() {
            check_lobe(kernel, &format!("light channel {ch} lobe {k}"), l, ch)?;
            let n = (l.axis[0] * l.axis[0] + l.axis[1] * l.axis[1] + l.axis[2] * l.axis[2]).sqrt();
            let w = l.axis.map(|a| (l.sharpness * a / n) as f32);
            data[2 * (ch * light_lobes + k)] = [w[0], w[1], w[2], l.sharpness as f32];
            data[2 * (ch * light_lobes + k) + 1] = [l.amplitude[ch] as f32, 0.0, 0.0, 0.0];
        }
    }
    Ok(data)
}

/// Per-pixel lobes (`pixels[i][c]`: the lobes of channel c, their
/// amplitude[c]) as rows of 3 × `j2` lobes of 4 stored numbers.
fn sg_rows(
    ctx: &Context,
    kernel: &str,
    name: &str,
    pixels: &[[Vec<sg::Lobe>; 3]],
    j2: usize,
    precision: Precision,
) -> Result<Rows> {
    let w = 4 * j2;
    let mut flat = vec![0f32; pixels.len() * 3 * w];
    for (i, px) in pixels.iter().enumerate() {
        for (ch, lobes) in px.iter().enumerate() {
            if lobes.len() > j2 {
                return Err(Error::arg(
                    name,
                    format!(
                        "pixel {i} channel {ch}: {} lobes, the kernel takes at most {j2}",
                        lobes.len(),
                    ),
                ));
            }
            for (k, l) in lobes.iter().enumerate() {
                check_lobe(
                    kernel,
                    &format!("{name} pixel {i} channel {ch} lobe {k}"),
                    l,
                    ch,
                )?;
                let e = oct_encode(l.axis);
                let o = (i * 3 + ch) * w + 4 * k;
                flat[o..o + 4].copy_from_slice(&[
                    e[0] as f32,
                    e[1] as f32,
                    l.sharpness as f32,
                    l.amplitude[ch] as f32,
                ]);
            }
        }
    }
    channel_rows(ctx, name, &flat, pixels.len(), w, precision)
}

/// The light's lobes as the kernels read them (fp32, unit axes).
fn sg_ref_light(light: &[Vec<sg::Lobe>; 3]) -> [Vec<sg::Lobe>; 3] {
    light.clone().map(|ls| {
        ls.iter()
            .map(|l| sg::Lobe {
                axis: {
                    let n = l.axis.iter().map(|a| a * a).sum::<f64>().sqrt();
                    l.axis.map(|a| a / n)
                },
                sharpness: l.sharpness as f32 as f64,
                amplitude: l.amplitude.map(|a| a as f32 as f64),
            })
            .collect()
    })
}

/// A pixel's lobes as the kernels read them: stored values rounded, axes
/// decoded from the rounded octahedral coordinates.
fn sg_ref_stored(p: Precision, px: &[Vec<sg::Lobe>; 3]) -> [Vec<sg::Lobe>; 3] {
    let r = |v: f64| store_round(p, v);
    px.clone().map(|ls| {
        ls.iter()
            .map(|l| {
                let e = oct_encode(l.axis).map(|v| r(v as f32 as f64));
                sg::Lobe {
                    axis: oct_decode(e),
                    sharpness: r(l.sharpness),
                    amplitude: l.amplitude.map(r),
                }
            })
            .collect()
    })
}

fn sg_abs_amp(ls: &[sg::Lobe]) -> Vec<sg::Lobe> {
    ls.iter()
        .map(|l| sg::Lobe {
            amplitude: l.amplitude.map(f64::abs),
            ..*l
        })
        .collect()
}

/// What the SG launchers share: the lobe counts, the light and the pipeline.
struct SgShape {
    /// Lobes per map and channel, rounded up to even.
    j2: usize,
    light_lobes: usize,
    precision: Precision,
    k: PixelKernel,
    desc: KernelDesc,
}

impl SgShape {
    #[allow(clippy::too_many_arguments)]
    fn new(
        ctx: &Context,
        table: &'static [(Precision, &'static str, &'static [u8])],
        bindings: &'static [Binding],
        light_name: &str,
        lobes: usize,
        light_lobes: usize,
        precision: Precision,
    ) -> Result<SgShape> {
        let me = SgShape {
            j2: lobes.max(1).div_ceil(2) * 2,
            light_lobes,
            precision,
            k: PixelKernel::new(ctx, light_name, (3 * light_lobes * 32) as u64)?,
            desc: variant_desc(table, precision, bindings, PUSH_SIZE),
        };
        ctx.pipeline(&me.desc, &me.spec())?;
        Ok(me)
    }
    fn spec(&self) -> Vec<(u32, u32)> {
        vec![
            (0, WORKGROUP_SIZE),
            (1, self.j2 as u32),
            (2, self.light_lobes as u32),
        ]
    }
    fn set_light(&self, ctx: &Context, light: &[Vec<sg::Lobe>; 3]) -> Result<()> {
        let data = sg_light_data(self.desc.name, light, self.light_lobes)?;
        ctx.upload(&self.k.light, 0, &data)
    }
    fn rows(&self, ctx: &Context, name: &str, pixels: &[[Vec<sg::Lobe>; 3]]) -> Result<Rows> {
        sg_rows(ctx, self.desc.name, name, pixels, self.j2, self.precision)
    }
    fn record(
        &self,
        rec: &mut Recorder<'_>,
        per_row: &[(&Buffer, u64, Binding)],
        n: usize,
    ) -> Result<()> {
        self.k.record(rec, &self.desc, &self.spec(), per_row, n)
    }
}

/// Spherical-Gaussian double product per pixel (closed form per lobe pair).
///
/// Threads: `Send + Sync`; recording takes `&self` (tests/hygiene.rs).
pub struct SgDpi(SgShape);

impl SgDpi {
    /// `lobes`: transport lobes per channel (pixels may have fewer);
    /// `light_lobes`: lobes per channel of the light.
    pub fn new(
        ctx: &Context,
        lobes: usize,
        light_lobes: usize,
        precision: Precision,
    ) -> Result<SgDpi> {
        if light_lobes == 0 {
            return Err(Error::arg("sg_dpi", "a light of 0 lobes"));
        }
        let s = SgShape::new(
            ctx,
            &SG_DPI,
            SG_DPI_BINDINGS,
            "sg_dpi.light",
            lobes,
            light_lobes,
            precision,
        )?;
        Ok(SgDpi(s))
    }
    pub fn name(&self) -> &'static str {
        self.0.desc.name
    }

    /// The frame's light: `light[c]` the lobes of channel c (their `amplitude[c]`).
    pub fn set_light(&self, ctx: &Context, light: &[Vec<sg::Lobe>; 3]) -> Result<()> {
        self.0.set_light(ctx, light)
    }

    /// Per-pixel transport lobes (`pixels[i][c]`: the lobes of channel c,
    /// their `amplitude[c]`) as the kernel's rows: 4 stored numbers per lobe.
    pub fn upload_transport(
        &self,
        ctx: &Context,
        name: &str,
        pixels: &[[Vec<sg::Lobe>; 3]],
    ) -> Result<Rows> {
        self.0.rows(ctx, name, pixels)
    }

    pub fn record(&self, rec: &mut Recorder<'_>, t: &Rows, y: &Rows) -> Result<()> {
        check_rows(self.name(), t, 3 * 4 * self.0.j2, y, self.0.precision)?;
        self.0.record(
            rec,
            &[
                (&t.buffer, t.row_bytes(), Texel),
                (&y.buffer, y.row_bytes(), Storage),
            ],
            t.n,
        )
    }

    pub fn take_saturated(&self, ctx: &Context) -> Result<u32> {
        self.0.k.saturated.take(ctx)
    }

    /// Scalar reference: [`sg::dpi`] per channel on the lobes the kernel
    /// reads (stored values rounded, axes decoded from the rounded octahedral
    /// coordinates); `abs` is the same sum of magnitudes (every term is
    /// positive but for the amplitudes' signs).
    pub fn reference(
        &self,
        light: &[Vec<sg::Lobe>; 3],
        pixels: &[[Vec<sg::Lobe>; 3]],
    ) -> Vec<RefRgb> {
        let l = sg_ref_light(light);
        pixels
            .iter()
            .map(|px| {
                let t = sg_ref_stored(self.0.precision, px);
                RefRgb {
                    rgb: [0, 1, 2].map(|c| sg::dpi(&l[c], &t[c])[c]),
                    abs: [0, 1, 2].map(|c| sg::dpi(&sg_abs_amp(&l[c]), &sg_abs_amp(&t[c]))[c]),
                }
            })
            .collect()
    }
}

// ---------------------------------------------------------------- SG TPI

/// Spherical-Gaussian triple product per pixel (closed form per lobe
/// triple; a visibility lobe times a BRDF lobe is one lobe).
///
/// Threads: `Send + Sync`; recording takes `&self` (tests/hygiene.rs).
pub struct SgTpi(SgShape);

impl SgTpi {
    /// `lobes`: visibility and BRDF lobes per channel (pixels may have
    /// fewer); `light_lobes`: lobes per channel of the light.
    pub fn new(
        ctx: &Context,
        lobes: usize,
        light_lobes: usize,
        precision: Precision,
    ) -> Result<SgTpi> {
        // The light's lobes are written out (64 at most); the lobe pairs loop:
        // 3 (J² + 2J) iterations, within llvmpipe's 65,535 up to 128 lobes.
        if light_lobes == 0 || light_lobes > 64 || lobes > 128 {
            return Err(Error::arg(
                "sg_tpi",
                format!(
                    "{lobes} lobes with a light of {light_lobes}: the kernel takes 1 to 64 light lobes and at most 128 per map"
                ),
            ));
        }
        let s = SgShape::new(
            ctx,
            &SG_TPI,
            SG_TPI_BINDINGS,
            "sg_tpi.light",
            lobes,
            light_lobes,
            precision,
        )?;
        Ok(SgTpi(s))
    }
    pub fn name(&self) -> &'static str {
        self.0.desc.name
    }

    /// The frame's light: `light[c]` the lobes of channel c (their `amplitude[c]`).
    pub fn set_light(&self, ctx: &Context, light: &[Vec<sg::Lobe>; 3]) -> Result<()> {
        self.0.set_light(ctx, light)
    }

    /// Per-pixel visibility (or BRDF) lobes as the kernel's rows, as
    /// [`SgDpi::upload_transport`].
    pub fn upload_lobes(
        &self,
        ctx: &Context,
        name: &str,
        pixels: &[[Vec<sg::Lobe>; 3]],
    ) -> Result<Rows> {
        self.0.rows(ctx, name, pixels)
    }

    pub fn record(&self, rec: &mut Recorder<'_>, v: &Rows, b: &Rows, y: &Rows) -> Result<()> {
        let cols = 3 * 4 * self.0.j2;
        check_rows(self.name(), v, cols, y, self.0.precision)?;
        check_rows(self.name(), b, cols, y, self.0.precision)?;
        if v.n != b.n {
            return Err(Error::arg(
                self.name(),
                format!("{} visibility rows but {} BRDF rows", v.n, b.n),
            ));
        }
        self.0.record(
            rec,
            &[
                (&v.buffer, v.row_bytes(), Texel),
                (&b.buffer, b.row_bytes(), Texel),
                (&y.buffer, y.row_bytes(), Storage),
            ],
            v.n,
        )
    }

    pub fn take_saturated(&self, ctx: &Context) -> Result<u32> {
        self.0.k.saturated.take(ctx)
    }

    /// Scalar reference: [`sg::tpi`] per channel on the lobes the kernel
    /// reads; `abs` the same sum over the amplitudes' magnitudes.
    pub fn reference(
        &self,
        light: &[Vec<sg::Lobe>; 3],
        vis: &[[Vec<sg::Lobe>; 3]],
        brdf: &[[Vec<sg::Lobe>; 3]],
    ) -> Vec<RefRgb> {
        let l = sg_ref_light(light);
        vis.iter()
            .zip(brdf)
            .map(|(v, b)| {
                let (v, b) = (
                    sg_ref_stored(self.0.precision, v),
                    sg_ref_stored(self.0.precision, b),
                );
                RefRgb {
                    rgb: [0, 1, 2].map(|c| sg::tpi(&l[c], &v[c], &b[c])[c]),
                    abs: [0, 1, 2].map(|c| {
                        sg::tpi(&sg_abs_amp(&l[c]), &sg_abs_amp(&v[c]), &sg_abs_amp(&b[c]))[c]
                    }),
                }
            })
            .collect()
    }
}
