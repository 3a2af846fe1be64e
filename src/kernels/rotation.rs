//! Light rotation in latent space with the rotation net: a batch of lights,
//! recomputed only for the lights whose rotation changed since the last
//! update (skip what a scene doesn't need).

use crate::error::{Error, Result};
use crate::kernels::mlp::{FusedMlp, IndexList, Items};
use crate::kernels::{Precision, Rows};
use crate::nn::{MlpSpec, MlpWeights};
use crate::vk::{Context, Recorder};

/// Rotated latents of several lights, kept on the device.
///
/// Threads: `Send + Sync`; recording takes `&self` (tests/hygiene.rs).
pub struct LightRotator {
    net: FusedMlp,
    latent: usize,
    /// Per light: concat(z, r6), the net's input rows.
    host_x: Vec<f32>,
    x: Rows,
    y: Rows,
    last: Vec<Option<[f32; 6]>>,
    pending: Option<IndexList>,
}

impl LightRotator {
    /// `latents`: the unrotated light latents, one per light (`spec.inputs[0]` wide).
    pub fn new(
        ctx: &Context,
        spec: &MlpSpec,
        weights: &MlpWeights,
        precision: Precision,
        latents: &[Vec<f32>],
    ) -> Result<LightRotator> {
        if spec.inputs.len() != 2 || spec.inputs[1] != 6 || spec.output != spec.inputs[0] {
            return Err(Error::arg(
                spec.name,
                "a rotation net maps concat(z, r6) to a latent as wide as z",
            ));
        }
        let latent = spec.inputs[0];
        let win = latent + 6;
        let n = latents.len().max(1);
        let mut host_x = vec![0f32; n * win];
        for (i, z) in latents.iter().enumerate() {
            if z.len() != latent {
                return Err(Error::arg(
                    spec.name,
                    format!("light {i}: latent of {} values, not {latent}", z.len()),
                ));
            }
            host_x[i * win..i * win + latent].copy_from_slice(z);
        }
        Ok(LightRotator {
            net: FusedMlp::new(ctx, spec, weights, precision, false)?,
            latent,
            host_x,
            x: Rows::new(ctx, "rotation.in", n, win, precision)?,
            y: Rows::new(ctx, "rotation.out", n, latent, precision)?,
            last: vec![None; latents.len()],
            pending: None,
        })
    }

    /// Records the rotation net for the lights whose `r6` (see
    /// [`crate::sphere::rotation`]) differs from the last update, and returns
    /// their indices (empty: nothing was recorded). Call it when the previous
    /// update's work has completed (it rewrites the input rows).
    pub fn record_update(
        &mut self,
        ctx: &Context,
        rec: &mut Recorder<'_>,
        r6: &[[f32; 6]],
    ) -> Result<Vec<u32>> {
        if r6.len() != self.last.len() {
            return Err(Error::arg(
                self.net.name(),
                format!("{} rotations for {} lights", r6.len(), self.last.len()),
            ));
        }
        let win = self.latent + 6;
        let moved: Vec<u32> = (0..r6.len())
            .filter(|&i| self.last[i] != Some(r6[i]))
            .map(|i| i as u32)
            .collect();
        if moved.is_empty() {
            return Ok(moved);
        }
        for &i in &moved {
            let i = i as usize;
            self.host_x[i * win + self.latent..(i + 1) * win].copy_from_slice(&r6[i]);
            self.last[i] = Some(r6[i]);
        }
        self.x.write(ctx, &self.host_x)?;
        let list = IndexList::upload(ctx, &moved)?;
        if moved.len() == self.last.len() {
            self.net.record(rec, &self.x, &self.y, Items::All)?;
        } else {
            self.net
                .record(rec, &self.x, &self.y, Items::Indexed(&list))?;
        }
        self.pending = Some(list);
        Ok(moved)
    }

    /// The rotated latents, one row per light (valid after the update's work completed).
    pub fn latents(&self) -> &Rows {
        &self.y
    }

    /// The rotation network on the device.
    pub fn net(&self) -> &FusedMlp {
        &self.net
    }
}
