//! Spherical Gaussians: the closed-form double and triple products
//! (`glsl/sg_dpi.comp`, `glsl/sg_tpi.comp`).

use super::*;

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
    /// The kernel variant's name (the profile label).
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

    /// Records the shading of the rows of `t` (per-pixel lobes) into `y` (RGB).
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

    /// Values clamped to the fp16 range since the last call (and resets the count).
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
    /// The kernel variant's name (the profile label).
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

    /// Records the shading of the rows of `v` and `b` (visibility and BRDF lobes) into `y` (RGB).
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

    /// Values clamped to the fp16 range since the last call (and resets the count).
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
