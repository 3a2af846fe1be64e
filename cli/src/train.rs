//! The training commands' arguments (`nbf dataset`, `nbf train`, `nbf eval`)
//! and their dispatch; the stages' code is in training.rs.

use crate::training;
pub use crate::training::TrainOptionsCli;
use nbf::vk::ContextOptions;

use crate::choices::{HeadChoice, LightNormRule, LossChoice, PairsChoice, PaletteChoice};

/// What a training command says in a build without the feature.

#[derive(clap::Args)]
/// Arguments of `nbf dataset`.
pub struct DatasetArgs {
    /// Output folder.
    #[arg(long)]
    pub out: std::path::PathBuf,
    #[arg(long, default_value_t = 512)]
    pub lights: usize,
    #[arg(long, default_value_t = 1024)]
    pub transport: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Map resolution.
    #[arg(long, default_value_t = 128)]
    pub n: usize,
    /// The validation split: held-out HDRIs, the teapot's geometry.
    #[arg(long)]
    pub validation: bool,
    /// Folder of the real HDRIs (scripts/fetch-data.sh).
    #[arg(long, default_value = "data/envmaps")]
    pub envmaps: std::path::PathBuf,
    /// The lights' colours: full (saturated colours and dark channels
    /// too, coloured casts on the real HDRIs) or soft (every channel at
    /// least half of the largest).
    #[arg(long, value_enum, default_value_t = PaletteChoice::Full)]
    pub palette: PaletteChoice,
    /// The share of the procedural lights that are physically based clear
    /// skies (the Preetham model: random turbidity 2-6, sun elevation, sun
    /// disc and ground albedo, the sun and the sky from one atmosphere); 0
    /// leaves the data as without the option.
    #[arg(long, default_value_t = 0.0, value_parser = parse_fraction)]
    pub skies: f64,
    /// The share of the lights (real and procedural) that are point lights:
    /// one to three lit texels over nothing or a faint floor; 0 leaves the
    /// data as without the option.
    #[arg(long, default_value_t = 0.0, value_parser = parse_fraction)]
    pub points: f64,
}

#[derive(clap::Args)]
/// Arguments of `nbf train`.
pub struct TrainArgs {
    /// Training data folder (nbf dataset).
    #[arg(long)]
    pub data: std::path::PathBuf,
    /// Validation data folder (nbf dataset --validation).
    #[arg(long)]
    pub val: std::path::PathBuf,
    #[arg(long)]
    pub out: std::path::PathBuf,
    #[arg(long, default_value_t = 20000)]
    pub steps: usize,
    /// Light/transport pairs per step.
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    #[arg(long, default_value_t = 5e-4)]
    pub lr: f64,
    /// The joint stage and dpi/tpi heads: the last fraction of the steps over which the
    /// learning rate anneals to zero on a half cosine (0: constant). A function of
    /// the step, so a resumed run with the same arguments follows it.
    #[arg(long, default_value_t = 0.0, value_parser = parse_fraction)]
    pub lr_decay: f64,
    /// With --encoder (dpi/tpi): end with one gain per output channel, the ratio of
    /// the head's sums to the targets' on 2^18 training pairs, folded into its last
    /// layer (removes the colour cast of the median-like relative loss). A finished
    /// stage rerun with it fits the gains on its checkpoint's head.
    #[arg(long)]
    pub channel_gains: bool,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Steps between checkpoints and validation.
    #[arg(long, default_value_t = 100)]
    pub every: usize,
    /// dpi (with transport maps), tpi (with visibility and BRDF slices), or rotation
    /// (the rotation net in the latent space of --encoder, which stays fixed).
    #[arg(long, value_enum, default_value_t = HeadChoice::Dpi)]
    pub head: HeadChoice,
    /// A trained encoder (RUN/encoder.safetensors) that stays fixed: the rotation net
    /// works in its latent space; with dpi/tpi only the head trains, on latents and
    /// targets computed once (the fast second stage).
    #[arg(long)]
    pub encoder: Option<std::path::PathBuf>,
    /// With --encoder: the head's starting weights (e.g. the joint run's dpi.safetensors);
    /// seeded He initialisation without.
    #[arg(long)]
    pub init: Option<std::path::PathBuf>,
    /// Joint stage: which light/pixel pairs of a batch are samples: all (batch² per
    /// step) or diagonal (batch per step, as runs before it existed).
    #[arg(long, value_enum, default_value_t = PairsChoice::All)]
    pub pairs: PairsChoice,
    /// With --encoder (dpi/tpi): the encoder of the per-pixel maps, where it is not
    /// --encoder (an earlier stage's encoder-pixels.safetensors); the lights keep
    /// --encoder, whose latent space the rotation net works in.
    #[arg(long)]
    pub pixel_encoder: Option<std::path::PathBuf>,
    /// With --encoder (dpi/tpi): also train the last layer of the pixels' encoder
    /// beside the head, at the head's learning rate times this factor; the stage
    /// writes it as encoder-pixels.safetensors (the lights keep --encoder).
    #[arg(long, value_parser = parse_positive)]
    pub tail: Option<f64>,
    /// With --encoder: extra training lights made as tinted mixtures of three (targets
    /// by linearity, no quadrature), against overfitting to the training lights.
    #[arg(long, default_value_t = 0)]
    pub mixes: usize,
    /// With --encoder: a folder of more training lights (nbf dataset --transport 0)
    /// added to DATA's; repeat it for several.
    #[arg(long)]
    pub extra_lights: Vec<std::path::PathBuf>,
    /// With --encoder (dpi/tpi): the head's loss, relative (|x - y| / (|y| + 0.01) per
    /// channel) or shared (one scale per sample, mean_c |y| + 0.01: no pull towards
    /// low predictions on the channels the latents hold least).
    #[arg(long, value_enum, default_value_t = LossChoice::Relative)]
    pub loss: LossChoice,
    /// How lights are scaled before the encoder sees them: per-channel (each channel
    /// to mean 1; the joint stage's default) or mean (one factor). The joint stage
    /// records it in its encoder's file; with --encoder it is the encoder's rule.
    #[arg(long, value_enum)]
    pub light_norm: Option<LightNormRule>,
    /// With --encoder (dpi/tpi): the head reads the light's exact SH bands 1..=L per
    /// channel beside its latent (0: the latent alone); the shipped heads' degree
    /// without it. A --init head without them starts with zero weights on them.
    #[arg(long, value_parser = clap::value_parser!(u8).range(0..=16))]
    pub light_sh: Option<u8>,
    /// With --encoder (dpi/tpi): the head's hidden widths, comma-separated (e.g.
    /// 512,512,512); without it, those of the --init head, else the shipped heads'
    /// (256,256,256). A narrower --init head grows to them with its outputs kept (new
    /// units feed the rest through zeros). A loader reads them back from the shapes.
    #[arg(long, value_delimiter = ',')]
    pub hidden: Vec<usize>,
    /// Joint stage: weight of a representation-loss term on the decoded maps' energy
    /// in linear units, per 8×8-texel cell and channel (L1 of the cells' means), beside
    /// the μ-law L1 (which barely sees a small sun); 0 leaves the loss as it was.
    #[arg(long, default_value_t = 0.0, value_parser = parse_weight)]
    pub energy: f32,
    /// Joint stage (dpi): a TPI head trains beside the DPI head, so that the encoder
    /// sees visibility and BRDF-slice maps too (loss 0.05·L_ED + L_DPI + L_TPI; writes
    /// tpi.safetensors beside dpi.safetensors). A DPI stage's checkpoint in OUT goes
    /// on as this shared stage, the TPI head from He initialisation
    #[arg(long)]
    pub with_tpi: bool,
    /// With --encoder (dpi/tpi): folder of the latents and targets computed from the
    /// data, per shard, so that a later pass (or the other head on the same lights)
    /// reads them back (default: $NBF_CACHE_DIR, else $XDG_CACHE_HOME/nbf, else
    /// ~/.cache/nbf; a 20,480-light pass writes about 1.2 GB).
    #[arg(long)]
    pub cache: Option<std::path::PathBuf>,
    /// With --encoder: compute the latents and targets again; write no cache.
    #[arg(long)]
    pub no_cache: bool,
    #[arg(long)]
    pub quiet: bool,
}

#[derive(clap::Args)]
/// Arguments of `nbf eval`.
pub struct EvalArgs {
    /// The training output folder.
    #[arg(long)]
    pub run: std::path::PathBuf,
    /// Validation data folder (nbf dataset --validation).
    #[arg(long)]
    pub val: std::path::PathBuf,
    /// Maps the (slow) SG fit runs on.
    #[arg(long, default_value_t = 8)]
    pub sg_maps: usize,
    /// A folder of second-stage heads (dpi/tpi/rotation.safetensors from nbf train
    /// --encoder RUN/encoder.safetensors --out DIR) used instead of RUN's.
    #[arg(long)]
    pub heads: Option<std::path::PathBuf>,
    /// The held-out scene of the shaded-view section, and its view size.
    #[arg(long, default_value = "builtin:teapot")]
    pub view_scene: String,
    #[arg(long, default_value_t = 48)]
    pub view_size: u32,
    /// Also copy the weights to this folder (e.g. models/) with a manifest holding the
    /// run's manifest, this table and the error on the fixed regression set.
    #[arg(long)]
    pub ship: Option<std::path::PathBuf>,
}

/// `nbf dataset`.
pub fn dataset(opts: &ContextOptions, a: DatasetArgs) -> anyhow::Result<()> {
    let DatasetArgs {
        out,
        lights,
        transport,
        seed,
        n,
        validation,
        envmaps,
        palette,
        skies,
        points,
    } = a;
    training::dataset(
        opts,
        &out,
        lights,
        transport,
        seed,
        n,
        validation,
        &envmaps,
        palette.into(),
        skies as f32,
        points as f32,
    )
}

/// `nbf train`: the joint stage, a head in a fixed latent space, or the rotation net.
pub fn train(a: TrainArgs) -> anyhow::Result<()> {
    let TrainArgs {
        data,
        val,
        out,
        steps,
        batch,
        lr,
        lr_decay,
        channel_gains,
        seed,
        every,
        head,
        encoder,
        init,
        pairs,
        mixes,
        extra_lights,
        loss,
        light_norm,
        light_sh,
        hidden,
        pixel_encoder,
        tail,
        energy,
        with_tpi,
        cache,
        no_cache,
        quiet,
    } = a;
    let cache = (!no_cache).then(|| cache.unwrap_or_else(crate::apps::default_cache_dir));
    {
        let t = TrainOptionsCli {
            steps,
            batch,
            lr,
            seed,
            every,
            pairs,
            mixes,
            loss,
            light_norm: light_norm.map(nbf::nn::LightNorm::from),
            light_sh: light_sh.map(usize::from),
            hidden: (!hidden.is_empty()).then_some(hidden),
            lr_decay,
            channel_gains,
            energy,
            with_tpi,
        };
        use nbf_train::product::App;
        if with_tpi && (encoder.is_some() || head != HeadChoice::Dpi) {
            anyhow::bail!(
                "--with-tpi trains a TPI head beside the joint stage's DPI head: \
                 use it without --encoder and with --head dpi"
            );
        }
        if t.hidden.is_some() && (encoder.is_none() || head == HeadChoice::Rotation) {
            anyhow::bail!(
                "--hidden shapes a DPI or TPI head trained alone: use it with --encoder and --head dpi or tpi"
            );
        }
        if (pixel_encoder.is_some() || tail.is_some())
            && (encoder.is_none() || head == HeadChoice::Rotation)
        {
            anyhow::bail!(
                "--pixel-encoder and --tail are for a DPI or TPI head trained alone: use them with --encoder and --head dpi or tpi"
            );
        }
        let app = match head {
            HeadChoice::Rotation => {
                return training::train_rotation_cli(
                    &data,
                    &val,
                    &out,
                    encoder.as_deref(),
                    t,
                    quiet,
                );
            }
            HeadChoice::Dpi => App::Dpi,
            HeadChoice::Tpi => App::Tpi,
        };
        match &encoder {
            Some(enc) => training::train_latent(
                &data,
                &extra_lights,
                &val,
                &out,
                enc,
                init.as_deref(),
                (pixel_encoder.as_deref(), tail),
                cache.as_deref(),
                app,
                t,
                quiet,
            ),
            None => training::train(&data, &val, &out, app, t, quiet),
        }
    }
}

/// `nbf eval`.
pub fn eval(opts: &ContextOptions, a: EvalArgs) -> anyhow::Result<()> {
    let EvalArgs {
        run,
        val,
        sg_maps,
        heads,
        view_scene,
        view_size,
        ship,
    } = a;
    training::eval(
        opts,
        &run,
        &val,
        sg_maps,
        heads.as_deref(),
        (&view_scene, view_size),
        ship.as_deref(),
    )
}

/// A finite weight ≥ 0.
fn parse_weight(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(x) if x.is_finite() && x >= 0.0 => Ok(x),
        _ => Err(format!("{s:?} is not a finite weight >= 0")),
    }
}

/// A finite number > 0.
fn parse_positive(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
        _ => Err(format!("{s:?} is not a finite number > 0")),
    }
}

/// A number in [0, 1].
fn parse_fraction(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if (0.0..=1.0).contains(&x) => Ok(x),
        _ => Err(format!("{s:?} is not a fraction in [0, 1]")),
    }
}
