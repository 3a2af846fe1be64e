//! The command line's closed choices as clap `ValueEnum`s: clap lists them in
//! `--help`, refuses anything else with the possible values, and each maps to
//! the library's own type in one place.

use clap::ValueEnum;

use nbf::kernels::Precision;
use nbf::kernels::mlp::MlpVariant;
use nbf::nn::LightNorm;
use nbf::precompute::App;
use nbf::render::methods::{Basis, Method};
use nbf::scene::{Scene, Up};

/// `--mlp-variant`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum MlpVariantChoice {
    /// Rows per invocation in private arrays (the CPU shape).
    Invocation,
    /// A workgroup per row tile, activations and weight slices in shared memory.
    Workgroup,
    /// The workgroup tile with VK_NV_cooperative_matrix products.
    Coopmat,
    /// The coopmat kernel with its matrix operations in plain arithmetic.
    CoopmatEmu,
}

impl From<MlpVariantChoice> for MlpVariant {
    fn from(v: MlpVariantChoice) -> MlpVariant {
        match v {
            MlpVariantChoice::Invocation => MlpVariant::Invocation,
            MlpVariantChoice::Workgroup => MlpVariant::Workgroup,
            MlpVariantChoice::Coopmat => MlpVariant::CoopMatrix,
            MlpVariantChoice::CoopmatEmu => MlpVariant::CoopMatrixEmulated,
        }
    }
}

/// `--precision`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum PrecisionChoice {
    /// fp16 storage, fp32 arithmetic.
    #[value(alias = "f16")]
    F16s,
    /// fp16 storage and arithmetic.
    F16a,
    /// fp32 throughout.
    F32,
}

impl From<PrecisionChoice> for Precision {
    fn from(p: PrecisionChoice) -> Precision {
        match p {
            PrecisionChoice::F16s => Precision::F16Storage,
            PrecisionChoice::F16a => Precision::F16Arith,
            PrecisionChoice::F32 => Precision::F32,
        }
    }
}

/// `--up`: a mesh file's up axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum UpChoice {
    Y,
    Z,
}

impl From<UpChoice> for Up {
    fn from(u: UpChoice) -> Up {
        match u {
            UpChoice::Y => Up::Y,
            UpChoice::Z => Up::Z,
        }
    }
}

/// `--app` of the application commands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum AppChoice {
    /// DPI when every material is diffuse, else TPI.
    Auto,
    Dpi,
    Tpi,
}

impl AppChoice {
    pub fn resolve(self, scene: &Scene) -> App {
        match self {
            AppChoice::Auto => scene.app(),
            AppChoice::Dpi => App::Dpi,
            AppChoice::Tpi => App::Tpi,
        }
    }
}

/// An application named outright (`nbf precompute --target`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum AppName {
    Dpi,
    Tpi,
}

impl From<AppName> for App {
    fn from(a: AppName) -> App {
        match a {
            AppName::Dpi => App::Dpi,
            AppName::Tpi => App::Tpi,
        }
    }
}

/// `--light-norm` of the application commands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum LightNormChoice {
    /// The rule the encoder's file records.
    Weights,
    Mean,
    PerChannel,
}

impl LightNormChoice {
    /// The rule asked for (None: the weights').
    pub fn rule(self) -> Option<LightNorm> {
        match self {
            LightNormChoice::Weights => None,
            LightNormChoice::Mean => Some(LightNorm::Mean),
            LightNormChoice::PerChannel => Some(LightNorm::PerChannel),
        }
    }
}

/// `--light-norm` of `nbf train` (a rule, never "the weights'").
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum LightNormRule {
    Mean,
    PerChannel,
}

impl From<LightNormRule> for LightNorm {
    fn from(r: LightNormRule) -> LightNorm {
        match r {
            LightNormRule::Mean => LightNorm::Mean,
            LightNormRule::PerChannel => LightNorm::PerChannel,
        }
    }
}

/// One shading method at equal storage (`nbf animate --methods`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum MethodChoice {
    Neural,
    Sh,
    Wavelet,
    Sg,
}

impl From<MethodChoice> for Method {
    fn from(m: MethodChoice) -> Method {
        match m {
            MethodChoice::Neural => Method::Neural,
            MethodChoice::Sh => equal_storage("sh"),
            MethodChoice::Wavelet => equal_storage("wavelet"),
            MethodChoice::Sg => equal_storage("sg"),
        }
    }
}

fn equal_storage(name: &str) -> Method {
    Method::Basis(Basis::at_equal_storage(name).expect("sh, wavelet and sg are bases"))
}

/// `nbf render --method`: one method, the ground truth, or both of neural
/// and the ground truth.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum RenderMethod {
    Neural,
    Sh,
    Wavelet,
    Sg,
    Gt,
    /// Neural and the ground truth, with the DSSIM between them.
    Both,
}

impl RenderMethod {
    /// The methods this choice shades, in the order they are shaded.
    pub fn methods(self) -> Vec<Method> {
        match self {
            RenderMethod::Neural => vec![Method::Neural],
            RenderMethod::Sh => vec![MethodChoice::Sh.into()],
            RenderMethod::Wavelet => vec![MethodChoice::Wavelet.into()],
            RenderMethod::Sg => vec![MethodChoice::Sg.into()],
            RenderMethod::Gt => vec![Method::GroundTruth],
            RenderMethod::Both => vec![Method::Neural, Method::GroundTruth],
        }
    }

    pub fn name(self) -> String {
        self.to_possible_value()
            .expect("no skipped variants")
            .get_name()
            .to_string()
    }
}

/// `nbf train --head`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum HeadChoice {
    Dpi,
    Tpi,
    /// The rotation net (in the latent space of a fixed encoder).
    Rotation,
}

/// `nbf train --pairs`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum PairsChoice {
    All,
    Diagonal,
}

/// `nbf train --loss`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum LossChoice {
    Relative,
    Shared,
}

/// `nbf dataset --palette`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum PaletteChoice {
    Full,
    Soft,
}

mod train_types {
    use super::*;
    use nbf_train::data::Palette;
    use nbf_train::model::HeadLoss;
    use nbf_train::run::Pairs;

    impl From<PairsChoice> for Pairs {
        fn from(p: PairsChoice) -> Pairs {
            match p {
                PairsChoice::All => Pairs::All,
                PairsChoice::Diagonal => Pairs::Diagonal,
            }
        }
    }

    impl From<LossChoice> for HeadLoss {
        fn from(l: LossChoice) -> HeadLoss {
            match l {
                LossChoice::Relative => HeadLoss::Relative,
                LossChoice::Shared => HeadLoss::Shared,
            }
        }
    }

    impl From<PaletteChoice> for Palette {
        fn from(p: PaletteChoice) -> Palette {
            match p {
                PaletteChoice::Full => Palette::Full,
                PaletteChoice::Soft => Palette::Soft,
            }
        }
    }
}

/// A `WxH` resolution (`--res`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Res {
    pub w: u32,
    pub h: u32,
}

impl std::str::FromStr for Res {
    type Err = String;
    fn from_str(s: &str) -> Result<Res, String> {
        s.split_once(['x', 'X'])
            .and_then(|(a, b)| Some((a.parse::<u32>().ok()?, b.parse::<u32>().ok()?)))
            .filter(|&(w, h)| w > 0 && h > 0)
            .map(|(w, h)| Res { w, h })
            .ok_or_else(|| format!("{s:?}: expected WxH, e.g. 128x128"))
    }
}

impl std::fmt::Display for Res {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}x{}", self.w, self.h)
    }
}
