//! The shipped default weights (`models/`, fp16 safetensors, embedded in the
//! library so an engine needs no files): the encoder E and the decoder D
//! (trained jointly with a DPI head by `nbf train`), the DPI, TPI and
//! rotation networks trained in E's fixed latent space, and the pixels'
//! encoder (E with its last layer trained beside the DPI head), these four
//! in the second stage (`scripts/train-models.sh` reproduces them,
//! `models/manifest.json` holds the steps, losses and validation metrics). A user passes their own with
//! [`Models::load`]. Their fp32 masters (`models/fp32/`, not embedded) are
//! read by [`Models::load_masters`].

use std::path::Path;

use crate::error::Result;
use crate::nn::{ConvWeights, LightNorm, MlpWeights, NetSpec};

static ENCODER: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/models/encoder.safetensors"
));
static DECODER: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/models/decoder.safetensors"
));
static DPI: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/models/dpi.safetensors"
));
static TPI: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/models/tpi.safetensors"
));
static ROTATION: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/models/rotation.safetensors"
));
static PIXEL_ENCODER: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/models/encoder-pixels.safetensors"
));
/// The file of a folder's per-pixel encoder, where it has its own
/// ([`Models::pixel_encoder`]).
pub const PIXEL_ENCODER_FILE: &str = "encoder-pixels.safetensors";
/// [`PIXEL_ENCODER_FILE`]'s name without its extension (a network's name in
/// a models folder's manifest).
pub const PIXEL_ENCODER_NAME: &str = "encoder-pixels";

/// The manifest shipped with the weights (JSON).
pub static MANIFEST: &str =
    include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/models/manifest.json"));

/// A set of trained weights for [`NetSpec::default`] (the heads with the
/// light features their files record).
#[derive(Clone, Debug)]
pub struct Models {
    /// The networks' shapes (the heads' widths from their files).
    pub spec: NetSpec,
    /// The lights' encoder (the per-pixel maps go through
    /// [`Models::pixel_encoder`]).
    pub encoder: ConvWeights,
    /// The decoder (reconstruction and training only).
    pub decoder: ConvWeights,
    /// The DPI head.
    pub dpi: MlpWeights,
    /// The TPI head.
    pub tpi: MlpWeights,
    /// The rotation network.
    pub rotation: MlpWeights,
    /// The encoder of the per-pixel maps where it differs from `encoder`
    /// (its last layer trained beside the DPI head: the shipped weights'
    /// on the training set, a scene bake's for its view; the lights keep
    /// `encoder`, whose latent space the rotation net works in). None: the
    /// pixels' maps go through `encoder` too.
    pub pixel_encoder: Option<ConvWeights>,
    /// How lights are scaled before this encoder sees them (recorded in the
    /// encoder file's metadata).
    pub light_norm: LightNorm,
}

impl Models {
    /// The weights shipped in `models/`.
    pub fn shipped() -> Result<Models> {
        let mut spec = NetSpec::default();
        let p = Path::new("models (embedded)");
        let enc_path = p.join("encoder.safetensors");
        let (dpi, dpi_spec) =
            MlpWeights::head_from_bytes(DPI, &p.join("dpi.safetensors"), "dpi", &spec.dpi)?;
        let (tpi, tpi_spec) =
            MlpWeights::head_from_bytes(TPI, &p.join("tpi.safetensors"), "tpi", &spec.tpi)?;
        spec.dpi = dpi_spec;
        spec.tpi = tpi_spec;
        Ok(Models {
            dpi,
            tpi,
            encoder: ConvWeights::from_bytes(ENCODER, &enc_path, "encoder", &spec.encoder)?,
            light_norm: crate::nn::encoder_light_norm(ENCODER, &enc_path)?,
            decoder: ConvWeights::from_bytes(
                DECODER,
                &p.join("decoder.safetensors"),
                "decoder",
                &spec.decoder,
            )?,
            rotation: MlpWeights::from_bytes(
                ROTATION,
                &p.join("rotation.safetensors"),
                "rotation",
                &spec.rotation,
            )?,
            pixel_encoder: Some(ConvWeights::from_bytes(
                PIXEL_ENCODER,
                &p.join(PIXEL_ENCODER_FILE),
                "encoder",
                &spec.encoder,
            )?),
            spec,
        })
    }

    /// Weights from a folder laid out as `models/` (what `nbf train` writes):
    /// encoder.safetensors, decoder.safetensors, dpi.safetensors,
    /// tpi.safetensors, rotation.safetensors, and where a bake wrote one,
    /// the pixels' own encoder (`PIXEL_ENCODER_FILE`).
    /// The heads' light features are what their files record (see
    /// [`crate::nn::head_light_sh`]), so folders of either kind load.
    pub fn load(dir: &Path) -> Result<Models> {
        let mut m = Models::load_files(
            &dir.join("encoder.safetensors"),
            &dir.join("decoder.safetensors"),
            &dir.join("dpi.safetensors"),
            Some(&dir.join("tpi.safetensors")),
            Some(&dir.join("rotation.safetensors")),
        )?;
        let p = dir.join(PIXEL_ENCODER_FILE);
        m.pixel_encoder = p
            .exists()
            .then(|| ConvWeights::load(&p, "encoder", &m.spec.encoder))
            .transpose()?;
        Ok(m)
    }

    /// Weights from their files, as [`Models::load`] reads a folder's; a
    /// TPI head or rotation net not given is the shipped one (a training
    /// run without them still renders DPI, which runs neither unrotated).
    pub fn load_files(
        encoder: &Path,
        decoder: &Path,
        dpi: &Path,
        tpi: Option<&Path>,
        rotation: Option<&Path>,
    ) -> Result<Models> {
        let mut spec = NetSpec::default();
        let (encoder, light_norm) = ConvWeights::load_encoder(encoder, &spec.encoder)?;
        let (dpi, dpi_spec) = MlpWeights::load_head(dpi, "dpi", &spec.dpi)?;
        let (tpi, tpi_spec) = match tpi {
            Some(p) => MlpWeights::load_head(p, "tpi", &spec.tpi)?,
            None => {
                let s = Models::shipped()?;
                (s.tpi, s.spec.tpi)
            }
        };
        spec.dpi = dpi_spec;
        spec.tpi = tpi_spec;
        let rotation = match rotation {
            Some(p) => MlpWeights::load(p, "rotation", &spec.rotation)?,
            None => Models::shipped()?.rotation,
        };
        Ok(Models {
            encoder,
            light_norm,
            decoder: ConvWeights::load(decoder, "decoder", &spec.decoder)?,
            dpi,
            tpi,
            rotation,
            pixel_encoder: None,
            spec,
        })
    }

    /// The encoder of the per-pixel maps (the precompute's).
    pub fn pixel_encoder(&self) -> &ConvWeights {
        self.pixel_encoder.as_ref().unwrap_or(&self.encoder)
    }

    /// The fp32 masters of a weights folder (`DIR/fp32/`, as `nbf train`
    /// and `nbf eval --ship` write them beside the fp16 files): the
    /// starting point for fine-tuning without a training checkpoint. None
    /// when the folder has no fp32/.
    pub fn load_masters(dir: &Path) -> Result<Option<Models>> {
        let masters = dir.join("fp32");
        if !masters.is_dir() {
            return Ok(None);
        }
        Models::load(&masters).map(Some)
    }

    /// A number at the top level of the shipped manifest (the regression
    /// sets' errors, for one), if present.
    pub fn manifest_value(key: &str) -> Option<f64> {
        let v: serde_json::Value = serde_json::from_str(MANIFEST).ok()?;
        v.get(key)?.as_f64()
    }
}
