//! Spherical harmonics: the double product (`glsl/sh_dpi.comp`, a dot
//! product per pixel) and the triple product (`glsl/sh_tpi.comp`, the light
//! folded into a product matrix once per frame).

use super::*;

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
    /// The kernel for SH to degree `l_max`.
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
    /// The kernel variant's name (the profile label).
    pub fn name(&self) -> &'static str {
        self.desc().name
    }
    /// Coefficients per channel ((l_max + 1)²).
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

    /// The highest band.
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
    /// The kernel for SH to degree `l_max`.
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
    /// The kernel variant's name (the profile label).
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

    /// Values clamped to the fp16 range since the last call (and resets the count).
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
