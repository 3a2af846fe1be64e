//! Shading in an engine's own shader: the DPI or TPI network as a GLSL
//! function, `vec3 nbf_shade(uint item)` in `glsl/include/nbf_shade.glsl`,
//! that an engine's compute or fragment shader calls per pixel or point
//! where its lighting already happens — no dispatch of nbf's, no buffer of
//! per-pixel colours between nbf and the engine.
//!
//! nbf's side ([`ShaderNet`]): the weights uploaded in the include's
//! layout, the per-frame light term `c = W_light z_light + b0` computed on
//! the device from the light row that [`crate::NeuralShading`] or
//! [`crate::render::baked::BakedScene`] keeps there, and what the engine
//! puts into its own pipeline: three descriptor bindings
//! ([`ShaderNet::layout_bindings`], [`ShaderNet::buffer_infos`]), twelve
//! specialization constants ([`ShaderNet::specialization`]) and a check of
//! its SPIR-V against all of these ([`ShaderNet::check_module`]), to call
//! before creating the pipeline: a shader compiled with other bindings or
//! another precision macro is refused there with the macro named, rather
//! than drawing a wrong image. `examples/own_shader.rs` is a worked engine
//! pass (a compute shader and a fragment shader of a render pass).

mod spirv;

use ash::vk;

use crate::error::{Error, Result};
use crate::kernels::mlp::{FusedMlp, MlpVariant};
use crate::kernels::{Precision, Rows};
use crate::nn::models::Models;
use crate::nn::{MlpSpec, MlpWeights};
use crate::precompute::App;
use crate::render::light_path::LightPath;
use crate::vk::{Context, Recorder};
use spirv::ModuleFacts;

/// The folder of nbf's GLSL includes, `nbf_shade.glsl` among them: give it
/// to glslang (`-I`) when compiling a shader that includes it.
pub const INCLUDE_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/glsl/include");

/// The text of `nbf_shade.glsl`.
pub const NBF_SHADE_GLSL: &str = include_str!("../../glsl/include/nbf_shade.glsl");

/// Every file `nbf_shade.glsl` needs, by the name it includes it under: for
/// an engine that compiles shaders at run time (shaderc's include callback,
/// say) rather than from [`INCLUDE_DIR`].
pub const INCLUDE_FILES: [(&str, &str); 3] = [
    ("nbf_shade.glsl", NBF_SHADE_GLSL),
    (
        "precision.glsl",
        include_str!("../../glsl/include/precision.glsl"),
    ),
    (
        "activation.glsl",
        include_str!("../../glsl/include/activation.glsl"),
    ),
];

/// Descriptor bindings the include takes: weights, biases, light term.
pub const BINDINGS: u32 = 3;
/// Specialization constants the engine sets (`NBF_CONSTANT_ID` + 0..=10);
/// + 11 is the compiled precision, which [`ShaderNet::check_module`] reads.
pub const CONSTANTS: u32 = 11;
const STORAGE_CONSTANT: u32 = 11;
/// The names of the include's three buffer blocks, in binding order.
const BLOCK_NAMES: [&str; 3] = ["nbf_w", "nbf_b", "nbf_c"];

/// Where an engine's shader put the include's resources: the values of its
/// macros `NBF_SET`, `NBF_BINDING` and `NBF_CONSTANT_ID` (all 0 when the
/// shader leaves them undefined), and whether it defines
/// `NBF_WEIGHTS_TEXEL`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ShaderInterface {
    /// `NBF_SET`: the descriptor set of the three bindings.
    pub set: u32,
    /// `NBF_BINDING`: the first of the three bindings.
    pub first_binding: u32,
    /// `NBF_CONSTANT_ID`: the first of the twelve specialization ids.
    pub first_constant_id: u32,
    /// `NBF_WEIGHTS_TEXEL`: the weights bound as a uniform texel buffer
    /// ([`ShaderNet::weights_view`]) rather than a storage buffer.
    pub texel_weights: bool,
}

/// Specialization constants for an engine's pipeline: nbf's, to which the
/// engine may add its own.
#[derive(Clone, Debug, Default)]
pub struct Specialization {
    entries: Vec<vk::SpecializationMapEntry>,
    data: Vec<u8>,
}

impl Specialization {
    fn push_word(&mut self, id: u32, word: u32) {
        self.entries.push(
            vk::SpecializationMapEntry::default()
                .constant_id(id)
                .offset(self.data.len() as u32)
                .size(4),
        );
        self.data.extend_from_slice(&word.to_le_bytes());
    }

    /// Adds one of the engine's own 32-bit constants; an error where the id
    /// is one nbf's constants already take.
    pub fn push(&mut self, id: u32, value: u32) -> Result<()> {
        if self.entries.iter().any(|e| e.constant_id == id) {
            return Err(Error::arg(
                "specialization",
                format!("constant id {id} is taken (nbf's constants are NBF_CONSTANT_ID + 0..=11)"),
            ));
        }
        self.push_word(id, value);
        Ok(())
    }

    /// The map entries.
    pub fn entries(&self) -> &[vk::SpecializationMapEntry] {
        &self.entries
    }

    /// The constants' bytes.
    pub fn data(&self) -> &[u8] {
        &self.data
    }

    /// The `VkSpecializationInfo` for a pipeline stage.
    pub fn info(&self) -> vk::SpecializationInfo<'_> {
        vk::SpecializationInfo::default()
            .map_entries(&self.entries)
            .data(&self.data)
    }
}

/// The DPI or TPI network set up for an engine's shader: its weights on the
/// device in the layout of `nbf_shade.glsl`, and the light term the shader
/// reads, recomputed by [`ShaderNet::record_light_term`] whenever the light
/// or its rotation changed.
///
/// Threads: `Send + Sync`; every method takes `&self`.
pub struct ShaderNet {
    net: FusedMlp,
    /// An R32G32B32A32_UINT view of the weights (`None` where they exceed
    /// maxTexelBufferElements).
    view: Option<WeightsView>,
}

/// A buffer view destroyed with its owner.
struct WeightsView {
    device: ash::Device,
    view: vk::BufferView,
}

impl Drop for WeightsView {
    fn drop(&mut self) {
        // SAFETY: the view is ours; engines wait for their work to finish
        // before dropping the ShaderNet whose view their descriptors use.
        unsafe { self.device.destroy_buffer_view(self.view, None) };
    }
}

impl ShaderNet {
    /// Uploads `weights` of `spec` (a shading network whose input segment 0
    /// is the light's: [`crate::nn::NetSpec::dpi`] or `tpi`) at `precision`.
    pub fn new(
        ctx: &Context,
        spec: &MlpSpec,
        weights: &MlpWeights,
        precision: Precision,
    ) -> Result<ShaderNet> {
        // The per-invocation kernel's weights and light term; its per-row
        // pipeline is the engine's shader's job, so none is built.
        let net = FusedMlp::upload(ctx, spec, weights, precision, true, MlpVariant::Invocation)?;
        let Some((w, _, _)) = net.invocation_buffers() else {
            return Err(Error::arg(
                spec.name,
                "the per-invocation kernel layout was not available for this network",
            ));
        };
        let view = if w.size() <= ctx.limits().max_texel_buffer_elements * 16 {
            let info = vk::BufferViewCreateInfo::default()
                .buffer(w.raw())
                .format(vk::Format::R32G32B32A32_UINT)
                .offset(0)
                .range(vk::WHOLE_SIZE);
            // SAFETY: a live buffer made with texel-buffer usage, its size
            // within the limit checked above.
            let view = unsafe { ctx.device().create_buffer_view(&info, None) }
                .map_err(Error::vk("vkCreateBufferView"))?;
            Some(WeightsView {
                device: ctx.device().clone(),
                view,
            })
        } else {
            None
        };
        Ok(ShaderNet { net, view })
    }

    /// The DPI or TPI network of `models`.
    pub fn for_app(
        ctx: &Context,
        models: &Models,
        app: App,
        precision: Precision,
    ) -> Result<ShaderNet> {
        let (spec, w) = match app {
            App::Dpi => (&models.spec.dpi, &models.dpi),
            App::Tpi => (&models.spec.tpi, &models.tpi),
        };
        Self::new(ctx, spec, w, precision)
    }

    /// The precision of the uploaded weights: the shader is compiled with
    /// the macro of [`precision_macro`] of it.
    pub fn precision(&self) -> Precision {
        self.net.precision
    }

    /// Inputs per item that `nbf_input` gives (192 for DPI, 384 for TPI).
    pub fn input_width(&self) -> usize {
        self.net.row_input_width()
    }

    /// Records the light term from the light's live row (after the light's
    /// own [`LightPath::record`] in the same or an earlier submission), then
    /// a barrier from that write to shader reads in `readers` (the stages of
    /// the engine's pass that call `nbf_shade`).
    pub fn record_light_term(
        &self,
        rec: &mut Recorder<'_>,
        light: &LightPath,
        readers: vk::PipelineStageFlags,
    ) -> Result<()> {
        light.check_recorded()?;
        self.record_light_term_from_row(rec, light.row(), readers)
    }

    /// [`ShaderNet::record_light_term`] from a light row of the caller's
    /// own: one fp32 row of the network's light segment (its latent, then
    /// its light features where the network has them).
    pub fn record_light_term_from_row(
        &self,
        rec: &mut Recorder<'_>,
        light_row: &Rows,
        readers: vk::PipelineStageFlags,
    ) -> Result<()> {
        self.net.record_light(rec, light_row)?;
        rec.compute_to_shader_read_barrier(readers);
        Ok(())
    }

    /// The include's three bindings for the engine's descriptor set
    /// layout, visible to `stages`: storage buffers, the first a uniform
    /// texel buffer with `iface.texel_weights`.
    pub fn layout_bindings(
        iface: &ShaderInterface,
        stages: vk::ShaderStageFlags,
    ) -> [vk::DescriptorSetLayoutBinding<'static>; 3] {
        std::array::from_fn(|i| {
            let ty = if i == 0 && iface.texel_weights {
                vk::DescriptorType::UNIFORM_TEXEL_BUFFER
            } else {
                vk::DescriptorType::STORAGE_BUFFER
            };
            vk::DescriptorSetLayoutBinding::default()
                .binding(iface.first_binding + i as u32)
                .descriptor_type(ty)
                .descriptor_count(1)
                .stage_flags(stages)
        })
    }

    /// The weights' texel view for a shader with `NBF_WEIGHTS_TEXEL`
    /// (binding `NBF_BINDING` + 0); `None` where the weights exceed the
    /// device's maxTexelBufferElements (bind them as a storage buffer).
    pub fn weights_view(&self) -> Option<vk::BufferView> {
        self.view.as_ref().map(|v| v.view)
    }

    /// The buffers for the bindings, in binding order: weights (for a
    /// storage-buffer binding), biases, light term.
    pub fn buffer_infos(&self) -> [vk::DescriptorBufferInfo; 3] {
        let (w, b, c) = self.net.invocation_buffers().expect("checked in new");
        [w, b, &c.buffer].map(|buf| {
            vk::DescriptorBufferInfo::default()
                .buffer(buf.raw())
                .offset(0)
                .range(vk::WHOLE_SIZE)
        })
    }

    /// nbf's specialization constants for the engine's pipeline: layers,
    /// widths, activations, the widest hidden layer and the LeakyReLU slope
    /// at `iface.first_constant_id` + 0..=10.
    pub fn specialization(&self, iface: &ShaderInterface) -> Specialization {
        let widths = self.net.kernel_widths();
        let nl = widths.len() - 1;
        let hmax = widths[1..nl]
            .iter()
            .map(|w| w.next_multiple_of(16))
            .max()
            .unwrap_or(16);
        let spec = &self.net.spec;
        let mut words = vec![nl as u32];
        words.extend((0..6).map(|i| widths.get(i).copied().unwrap_or(8) as u32));
        words.extend([
            spec.hidden_act.code(),
            spec.output_act.code(),
            hmax as u32,
            self.net.slope().to_bits(),
        ]);
        let mut s = Specialization::default();
        for (i, w) in words.into_iter().enumerate() {
            s.push_word(iface.first_constant_id + i as u32, w);
        }
        s
    }

    /// Checks an engine's SPIR-V module (`name`: how errors call it) that
    /// includes `nbf_shade.glsl` against `iface` and these weights: the
    /// three blocks at `iface`'s set and bindings, the constants at its
    /// first id, and the precision macro it was compiled with matching the
    /// weights' storage. Call it before creating the pipeline.
    pub fn check_module(&self, name: &str, spv: &[u8], iface: &ShaderInterface) -> Result<()> {
        let err = |why: String| Error::ShaderInterface {
            shader: name.to_string(),
            why,
        };
        let f = ModuleFacts::scan(spv).ok_or_else(|| err("not a SPIR-V module".into()))?;
        let id = iface.first_constant_id;
        let storage = f
            .spec_default(id + STORAGE_CONSTANT)
            .filter(|_| f.has_spec(id));
        let Some(bits) = storage else {
            return Err(err(format!(
                "no nbf_shade.glsl constants at ids {id}..={}: compiled with another NBF_CONSTANT_ID than {id}, or without the include",
                id + STORAGE_CONSTANT
            )));
        };
        let want = 8 * self.precision().storage_bytes() as u32;
        if bits != want {
            return Err(err(format!(
                "compiled for {bits}-bit storage ({}), but the weights are stored in {want} bits: compile it with {}",
                if bits == 32 {
                    "NBF_F32"
                } else {
                    "NBF_F16S or NBF_F16A"
                },
                precision_macro(self.precision())
            )));
        }
        for (i, block) in BLOCK_NAMES.iter().enumerate() {
            let at = (Some(iface.set), Some(iface.first_binding + i as u32));
            match f.binding_of(block) {
                None => {
                    return Err(err(format!(
                        "declares no {block} block: its debug names were stripped, or it does not include nbf_shade.glsl"
                    )));
                }
                Some(got) if got != at => {
                    return Err(err(format!(
                        "binds {block} at set {} binding {}, the interface at set {} binding {}: NBF_SET and NBF_BINDING differ from the Rust side's",
                        show(got.0),
                        show(got.1),
                        iface.set,
                        iface.first_binding + i as u32
                    )));
                }
                Some(_) => {}
            }
        }
        let texel =
            f.storage_class_of(BLOCK_NAMES[0]) == Some(spirv::STORAGE_CLASS_UNIFORM_CONSTANT);
        if texel != iface.texel_weights {
            return Err(err(format!(
                "binds the weights as a {}, the interface as a {}: NBF_WEIGHTS_TEXEL differs from ShaderInterface::texel_weights",
                if texel {
                    "texel buffer"
                } else {
                    "storage buffer"
                },
                if iface.texel_weights {
                    "texel buffer"
                } else {
                    "storage buffer"
                },
            )));
        }
        if texel && self.view.is_none() {
            return Err(err(
                "binds the weights as a texel buffer, but they exceed the device's maxTexelBufferElements: compile it without NBF_WEIGHTS_TEXEL".into(),
            ));
        }
        Ok(())
    }
}

/// The macro an engine's shader defines for weights of `p`.
pub fn precision_macro(p: Precision) -> &'static str {
    match p {
        Precision::F16Storage => "NBF_F16S",
        Precision::F16Arith => "NBF_F16A",
        Precision::F32 => "NBF_F32",
    }
}

fn show(v: Option<u32>) -> String {
    v.map_or("(none)".into(), |x| x.to_string())
}
