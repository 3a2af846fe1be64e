//! The light's path on the device, owned by one type: the normalised map
//! uploaded, encoded to its latent, turned by the rotation net, joined by
//! the light features the shading net takes, into the light row whose
//! first-layer term every consumer (the per-pixel net of
//! [`crate::NeuralShading`], the surface renderer, [`crate::render::baked::BakedScene`],
//! an engine's own shader through [`crate::shade::ShaderNet`]) computes
//! from it.
//!
//! State: a light is uploaded (host writes), then [`LightPath::record`]
//! records whatever the requested rotation still needs — the encoding of a
//! light uploaded since, the rotation net when the rotation changed — and
//! says what it recorded. [`LightPath::generation`] changes whenever the
//! live light row does, so a consumer that caches work derived from it
//! (the surface renderer's per-point colours) compares one number.

use crate::error::{Error, Result};
use crate::kernels::encoder::{Encoder, EncoderScratch};
use crate::kernels::mlp::{FusedMlp, Items, MlpVariant};
use crate::kernels::{Precision, Rows};
use crate::nn::MlpSpec;
use crate::nn::light_features::LightFeatures;
use crate::nn::models::Models;
use crate::sphere::octahedral::SphericalMap;
use crate::vk::{Context, Profile, Recorder};

use super::shading::check_light;

/// What one [`LightPath::record`] recorded into the command buffer.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LightRecorded {
    /// The encoding of a light uploaded since the last record.
    pub encoded: bool,
    /// The rotation net (the rotation differed from the one it last ran for).
    pub rotated: bool,
    /// The live light row changed (a new light, or another rotation), so
    /// whatever was computed from the previous one must be computed again.
    pub row_changed: bool,
}

impl LightRecorded {
    /// Whether any dispatch or copy was recorded (a barrier must then
    /// separate it from the row's readers).
    pub fn any(self) -> bool {
        self.encoded || self.rotated
    }
}

/// Device ms of the light's work run by [`LightPath::prepare`].
#[derive(Clone, Copy, Debug, Default)]
pub struct LightTimes {
    /// The encoder (0 when no light was waiting for it).
    pub encode: f64,
    /// The rotation net (0 when the rotation had not changed).
    pub rotation: f64,
}

/// The light's encoding, rotation and features for one shading net, with
/// the state of what has been recorded.
///
/// Threads: `Send + Sync`; what changes state takes `&mut self`.
pub struct LightPath {
    n: usize,
    latent: usize,
    encoder: Encoder,
    scratch: EncoderScratch,
    light_map: Rows,
    z_light: Rows,
    rotation: FusedMlp,
    /// The rotation net's input: the light's latent (copied on the device
    /// from the encoder's output), then the rotation's 6D code.
    rot_in: Rows,
    z_rot: Rows,
    /// The net's light features (none when its spec has none), those of the
    /// current light, and the net's light rows — latent then features,
    /// unrotated and rotated — when it has features.
    features: LightFeatures,
    f_host: Vec<f32>,
    light_rows: Option<[Rows; 2]>,
    light_norm: crate::nn::LightNorm,
    /// The factors divided out of the current light, per channel.
    scale: [f64; 3],
    /// A light was uploaded and its encoding is not recorded yet.
    encode_pending: bool,
    /// The rotation the rotated row holds (None: none computed for this light).
    rotated_for: Option<[f32; 6]>,
    /// Whether the live row is the rotated one.
    live_rotated: bool,
    generation: u64,
}

impl LightPath {
    /// The path for the shading net `net_spec` of `models` (its light
    /// features, if any, follow the latent in the row). The light's path
    /// runs in fp32: the first-layer light term takes an fp32 row, and its
    /// cost is once per light, not per pixel.
    pub fn new(
        ctx: &Context,
        models: &Models,
        net_spec: &MlpSpec,
        variant: MlpVariant,
    ) -> Result<LightPath> {
        let spec = &models.spec;
        let n = spec.encoder.map_size;
        let f32p = Precision::F32;
        let encoder = Encoder::new(ctx, &spec.encoder, &models.encoder, f32p)?;
        let scratch = encoder.scratch(ctx, 1)?;
        let features = LightFeatures::new(net_spec, n);
        // Rows the device fills only in part are zeroed once, padding
        // included.
        let zeroed = |name, cols| -> Result<Rows> {
            let r = Rows::new(ctx, name, 1, cols, f32p)?;
            r.write(ctx, &vec![0.0; cols])?;
            Ok(r)
        };
        let light_rows = if features.width() > 0 {
            let row = |name| zeroed(name, net_spec.inputs[0]);
            Some([row("render.light_row")?, row("render.light_row_rotated")?])
        } else {
            None
        };
        let rotation =
            FusedMlp::with_variant(ctx, &spec.rotation, &models.rotation, f32p, false, variant)?;
        Ok(LightPath {
            n,
            latent: spec.latent,
            encoder,
            scratch,
            light_map: Rows::new(ctx, "render.light", n * n, 3, f32p)?,
            z_light: Rows::new(ctx, "render.z_light", 1, spec.latent, f32p)?,
            rotation,
            rot_in: zeroed("render.rot_in", spec.latent + 6)?,
            z_rot: Rows::new(ctx, "render.z_rot", 1, spec.latent, f32p)?,
            features,
            f_host: Vec::new(),
            light_rows,
            light_norm: models.light_norm,
            scale: [1.0; 3],
            encode_pending: false,
            rotated_for: None,
            live_rotated: false,
            generation: 0,
        })
    }

    /// Uploads a new light — its normalised map and its light features,
    /// computed on the host from the map — without encoding it: the next
    /// [`LightPath::record`] records the encoding (an engine's command
    /// buffer can hold the light change and its frame).
    pub fn upload(&mut self, ctx: &Context, light: &SphericalMap) -> Result<()> {
        check_light(light, self.n, "render light")?;
        let mut m = light.clone();
        let scale = self.light_norm.normalize(&mut m);
        let flat: Vec<f32> = m.rgb.iter().flatten().copied().collect();
        self.light_map.write(ctx, &flat)?;
        self.f_host = self.features.of(std::slice::from_ref(&m)).remove(0);
        if let Some([row, _]) = &self.light_rows {
            // The latent's columns are the encoder's, copied in on the device.
            row.write(ctx, &[&vec![0.0; self.latent][..], &self.f_host].concat())?;
        }
        self.scale = scale;
        self.rotated_for = None;
        self.live_rotated = false;
        self.encode_pending = true;
        Ok(())
    }

    /// Records what the light row for the rotation `r6` (None: unrotated)
    /// still needs, all on the device: the encoding of a light uploaded
    /// since the last call, its latent copied into the rotation net's input
    /// and the light row, then, when `r6` differs from the rotation last
    /// computed, the 6D code written into the command buffer, the rotation
    /// net, and its output and the rotated light features copied into the
    /// rotated light row. Barriers are placed between these steps and after
    /// them. Afterwards [`LightPath::row`] is the row for `r6`.
    pub fn record(
        &mut self,
        rec: &mut Recorder<'_>,
        r6: Option<[f32; 6]>,
    ) -> Result<LightRecorded> {
        let encoded = self.record_encoding(rec)?;
        let rotated = match r6 {
            Some(r) if self.rotated_for != Some(r) => {
                self.record_rotation(rec, r)?;
                true
            }
            _ => false,
        };
        let selected = self.select(r6.is_some());
        if encoded || rotated {
            self.generation += 1;
        }
        Ok(LightRecorded {
            encoded,
            rotated,
            row_changed: encoded || rotated || selected,
        })
    }

    /// Runs [`LightPath::record`] for `r6` on `ctx`, the encoding and the
    /// rotation each timed apart; nothing runs for what is already done.
    pub fn prepare(&mut self, ctx: &Context, r6: Option<[f32; 6]>) -> Result<LightTimes> {
        let mut t = LightTimes::default();
        if self.encode_pending {
            t.encode = ms(&ctx.run(|rec| self.record(rec, None).map(|_| ()))?);
        }
        if r6.is_some_and(|r| self.rotated_for != Some(r)) {
            t.rotation = ms(&ctx.run(|rec| self.record(rec, r6).map(|_| ()))?);
        }
        self.select(r6.is_some());
        Ok(t)
    }

    /// Makes the rotated row (or the unrotated one) the live one; whether
    /// that changed it (and so the generation).
    fn select(&mut self, rotated: bool) -> bool {
        let changed = self.live_rotated != rotated;
        if changed {
            self.live_rotated = rotated;
            self.generation += 1;
        }
        changed
    }

    /// The encoding's part of [`LightPath::record`], when a light waits for it.
    fn record_encoding(&mut self, rec: &mut Recorder<'_>) -> Result<bool> {
        if !self.encode_pending {
            return Ok(false);
        }
        self.encoder
            .record(rec, &self.light_map, &self.scratch, &self.z_light)?;
        rec.compute_to_transfer_barrier();
        self.z_light
            .record_copy_into(rec, &self.rot_in, 0, self.latent)?;
        if let Some([row, _]) = &self.light_rows {
            self.z_light.record_copy_into(rec, row, 0, self.latent)?;
        }
        rec.transfer_to_compute_barrier();
        self.encode_pending = false;
        Ok(true)
    }

    /// The rotation's part of [`LightPath::record`].
    fn record_rotation(&mut self, rec: &mut Recorder<'_>, r: [f32; 6]) -> Result<()> {
        let rot = rotation_of(&r)?;
        // Earlier dispatches of this command buffer may still read the rows
        // written here.
        rec.compute_to_transfer_barrier();
        self.rot_in.record_write(rec, self.latent, &r)?;
        rec.transfer_to_compute_barrier();
        self.rotation
            .record(rec, &self.rot_in, &self.z_rot, Items::All)?;
        if let Some([_, row]) = &self.light_rows {
            rec.compute_to_transfer_barrier();
            self.z_rot.record_copy_into(rec, row, 0, self.latent)?;
            row.record_write(rec, self.latent, &self.features.rotate(&self.f_host, &rot))?;
            rec.transfer_to_compute_barrier();
        }
        self.rotated_for = Some(r);
        Ok(())
    }

    /// Forgets the last rotation, so that the next rotated record reruns
    /// the rotation net (to time it, or after the net's weights changed).
    pub fn forget_rotation(&mut self) {
        self.rotated_for = None;
    }

    /// The device row a shading net's light segment reads: the light's
    /// latent (then its features, where the net has them) for the rotation
    /// of the last [`LightPath::record`]. Valid once that record has run.
    pub fn row(&self) -> &Rows {
        match (&self.light_rows, self.live_rotated) {
            (Some([_, row]), true) => row,
            (Some([row, _]), false) => row,
            (None, true) => &self.z_rot,
            (None, false) => &self.z_light,
        }
    }

    /// An error unless the light's encoding has been recorded: what reads
    /// [`LightPath::row`] calls it first.
    pub fn check_recorded(&self) -> Result<()> {
        if self.encode_pending {
            return Err(Error::arg(
                "render",
                "the light was uploaded but its encoding not recorded: LightPath::record comes first",
            ));
        }
        Ok(())
    }

    /// A number that changes whenever the live row does (a new light
    /// encoded, another rotation): work derived from the row is current
    /// while this number is the one it was derived under.
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// The light row for `r6`, computed by the same kernels and precision
    /// as a frame and read back: E(light) unrotated, else the rotation net's
    /// R(E(light), r6), then the light features (rotated exactly) when the
    /// net has them. A scene bake trains the shading net on exactly these
    /// inputs (a frame reads nothing back).
    pub fn read_row(&mut self, ctx: &Context, r6: Option<[f32; 6]>) -> Result<Vec<f32>> {
        self.prepare(ctx, r6)?;
        let (rows, features) = match r6 {
            None => (&self.z_light, self.f_host.clone()),
            Some(r) => (
                &self.z_rot,
                self.features.rotate(&self.f_host, &rotation_of(&r)?),
            ),
        };
        let mut z = rows.read(ctx)?;
        z.truncate(self.latent);
        z.extend(features);
        Ok(z)
    }

    /// The factors the current light was divided by, per channel (see
    /// [`crate::nn::LightNorm`]; 0 for a channel the light lacks).
    pub fn scale(&self) -> [f64; 3] {
        self.scale
    }

    /// How lights are scaled before encoding them (the weights' rule).
    pub fn light_norm(&self) -> crate::nn::LightNorm {
        self.light_norm
    }

    /// Values the encoder and the rotation net saturated on store (fp16
    /// range) since the last call (after the work completed).
    pub fn take_saturated(&self, ctx: &Context) -> Result<u32> {
        Ok(self.encoder.take_saturated(ctx)? + self.rotation.take_saturated(ctx)?)
    }
}

fn ms(p: &Profile) -> f64 {
    p.total_ns() * 1e-6
}

/// The rotation a 6D code encodes, or an error naming it.
fn rotation_of(r: &[f32; 6]) -> Result<crate::sphere::rotation::Mat3> {
    crate::sphere::rotation::from_r6(r).ok_or_else(|| {
        Error::arg(
            "render",
            format!("{r:?} encodes no rotation (6D code of two parallel or zero columns)"),
        )
    })
}
