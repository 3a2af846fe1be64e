//! Haar wavelets: the sparse double product (`glsl/haar_dpi.comp`) and the
//! tripling-theorem triple product (`glsl/haar_tpi.comp`).

use super::*;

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
    /// The kept values, one row per pixel.
    pub values: Rows,
    /// Their u16 indices, in the same layout.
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
    /// The kernel variant's name (the profile label).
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

    /// Records the shading of the pixels of `t` into `y` (RGB).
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

    /// Values clamped to the fp16 range since the last call (and resets the count).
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
    /// The kernel variant's name (the profile label).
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

    /// Records the shading of the pixels into `y` (RGB).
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

    /// Values clamped to the fp16 range since the last call (and resets the count).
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
