//! MLP weights in safetensors files (fp16, bf16 or fp32).
//!
//! Tensor names: `{prefix}.layers.{i}.weight` and `{prefix}.layers.{i}.bias`
//! for i = 0..layers-1, `prefix` usually the spec's name (`dpi`, `tpi`,
//! `rotation`, `encoder`, `decoder`). Shapes are PyTorch's: nn.Linear
//! [out, in], Conv2d [out, in, k, k], ConvTranspose2d [in, out, k, k]; biases [out]. Every way a file can be wrong is an [`Error::Weights`] naming
//! the file and, where there is one, the tensor.

use std::path::Path;

use safetensors::{Dtype, SafeTensors};

use super::{ConvNetSpec, ConvWeights, MlpSpec, MlpWeights};
use crate::error::{Error, Result};

/// Storage type for [`MlpWeights::save`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WeightsDtype {
    /// fp16.
    F16,
    /// fp32.
    F32,
}

fn tensor_names(prefix: &str, layer: usize) -> (String, String) {
    (
        format!("{prefix}.layers.{layer}.weight"),
        format!("{prefix}.layers.{layer}.bias"),
    )
}

impl MlpWeights {
    /// Loads the weights of `spec` stored under `prefix` from a safetensors file.
    pub fn load(path: &Path, prefix: &str, spec: &MlpSpec) -> Result<MlpWeights> {
        Self::from_bytes(&read_file(path)?, path, prefix, spec)
    }

    /// As [`MlpWeights::load`], from the file's bytes (`path` names it in errors).
    pub fn from_bytes(
        bytes: &[u8],
        path: &Path,
        prefix: &str,
        spec: &MlpSpec,
    ) -> Result<MlpWeights> {
        let shapes: Vec<_> = spec
            .layers()
            .iter()
            .map(|l| (vec![l.m, l.k], l.m))
            .collect();
        Ok(MlpWeights {
            layers: read_layers(bytes, path, prefix, &shapes)?,
        })
    }

    /// Writes the weights (to a temporary file, then renamed: never a half-written file).
    pub fn save(
        &self,
        path: &Path,
        prefix: &str,
        spec: &MlpSpec,
        dtype: WeightsDtype,
    ) -> Result<()> {
        self.check(spec)?;
        let mut tensors = Vec::new();
        for (i, (shape, (w, b))) in spec.layers().iter().zip(&self.layers).enumerate() {
            let (wn, bn) = tensor_names(prefix, i);
            tensors.push((wn, vec![shape.m, shape.k], encode(w, dtype)));
            tensors.push((bn, vec![shape.m], encode(b, dtype)));
        }
        // A head with light features records their degree, so that a loader
        // builds the matching spec (see [`head_light_sh`]).
        let l = spec.light_sh.to_string();
        let meta = [(MlpSpec::LIGHT_SH_KEY, l.as_str())];
        let meta: &[(&str, &str)] = if spec.light_sh > 0 { &meta } else { &[] };
        save_tensors_with(path, dtype, &tensors, meta)
    }

    /// Loads a shading head whose spec is `base` with the light-feature
    /// degree its file records (see [`head_light_sh`]); returns the spec too.
    pub fn load_head(path: &Path, prefix: &str, base: &MlpSpec) -> Result<(MlpWeights, MlpSpec)> {
        Self::head_from_bytes(&read_file(path)?, path, prefix, base)
    }

    /// As [`MlpWeights::load_head`], from the file's bytes.
    pub fn head_from_bytes(
        bytes: &[u8],
        path: &Path,
        prefix: &str,
        base: &MlpSpec,
    ) -> Result<(MlpWeights, MlpSpec)> {
        let spec = head_spec(bytes, path, prefix, base)?;
        Ok((Self::from_bytes(bytes, path, prefix, &spec)?, spec))
    }
}

/// The spec of the head a file holds: `base` with the light-feature degree
/// the file records ([`head_light_sh`]) and the hidden widths of its layers'
/// weights (`{prefix}.layers.{i}.weight`, [out, in]), so that a head trained
/// wider or deeper than the shipped one loads as it was trained. The inputs
/// and the output stay `base`'s: a file whose first or last layer does not
/// fit them is refused when its weights are read.
pub fn head_spec(bytes: &[u8], path: &Path, prefix: &str, base: &MlpSpec) -> Result<MlpSpec> {
    let spec = base.with_light_sh(head_light_sh(bytes, path)?);
    let Ok(st) = SafeTensors::deserialize(bytes) else {
        // The weights' reader names what is wrong with the file.
        return Ok(spec);
    };
    let mut outs = Vec::new();
    while let Ok(t) = st.tensor(&tensor_names(prefix, outs.len()).0) {
        match t.shape() {
            [m, _] => outs.push(*m),
            _ => return Ok(spec),
        }
    }
    if outs.len() < 2 {
        return Ok(spec);
    }
    spec.with_hidden(&outs[..outs.len() - 1])
        .map_err(|e| Error::Weights {
            path: path.to_path_buf(),
            tensor: tensor_names(prefix, 0).0,
            why: e.to_string(),
        })
}

/// The light-feature degree a head's file records in its metadata
/// ([`MlpSpec::LIGHT_SH_KEY`]; 0 when absent).
pub fn head_light_sh(bytes: &[u8], path: &Path) -> Result<usize> {
    match metadata_value(bytes, MlpSpec::LIGHT_SH_KEY) {
        None => Ok(0),
        Some(v) => v
            .parse::<usize>()
            .ok()
            .filter(|&l| l <= 16)
            .ok_or_else(|| Error::Weights {
                path: path.to_path_buf(),
                tensor: String::new(),
                why: format!(
                    "metadata {} = {v:?} is not a light-feature degree (0..=16)",
                    MlpSpec::LIGHT_SH_KEY
                ),
            }),
    }
}

impl ConvWeights {
    /// Loads the weights of a convolutional network stored under `prefix`.
    pub fn load(path: &Path, prefix: &str, spec: &ConvNetSpec) -> Result<ConvWeights> {
        Self::from_bytes(&read_file(path)?, path, prefix, spec)
    }

    /// [`ConvWeights::load`] from the file's bytes (`path` names it in errors).
    pub fn from_bytes(
        bytes: &[u8],
        path: &Path,
        prefix: &str,
        spec: &ConvNetSpec,
    ) -> Result<ConvWeights> {
        let shapes: Vec<_> = spec
            .layers
            .iter()
            .map(|l| (conv_weight_shape(l), l.cout))
            .collect();
        Ok(ConvWeights {
            layers: read_layers(bytes, path, prefix, &shapes)?,
        })
    }

    /// Writes the weights atomically (temporary file, then rename).
    pub fn save(
        &self,
        path: &Path,
        prefix: &str,
        spec: &ConvNetSpec,
        dtype: WeightsDtype,
    ) -> Result<()> {
        self.save_with_metadata(path, prefix, spec, dtype, &[])
    }

    /// As [`ConvWeights::save`], with `(key, value)` pairs in the file's
    /// safetensors metadata (an encoder's [`crate::nn::LightNorm`]).
    pub fn save_with_metadata(
        &self,
        path: &Path,
        prefix: &str,
        spec: &ConvNetSpec,
        dtype: WeightsDtype,
        metadata: &[(&str, &str)],
    ) -> Result<()> {
        let mut tensors = Vec::new();
        for (i, (l, (w, b))) in spec.layers.iter().zip(&self.layers).enumerate() {
            let (wn, bn) = tensor_names(prefix, i);
            tensors.push((wn, conv_weight_shape(l), encode(w, dtype)));
            tensors.push((bn, vec![l.cout], encode(b, dtype)));
        }
        save_tensors_with(path, dtype, &tensors, metadata)
    }
}

impl ConvWeights {
    /// Writes an encoder (tensors under `encoder`) with the light
    /// normalisation it was trained on in the file's metadata.
    pub fn save_encoder(
        &self,
        path: &Path,
        spec: &ConvNetSpec,
        dtype: WeightsDtype,
        norm: crate::nn::LightNorm,
    ) -> Result<()> {
        let meta = [(crate::nn::LightNorm::METADATA_KEY, norm.as_str())];
        self.save_with_metadata(path, "encoder", spec, dtype, &meta)
    }
}

/// The value of `key` in a safetensors file's metadata; None when the file
/// has no such entry (or no readable header: the tensor reader reports that).
pub fn metadata_value(bytes: &[u8], key: &str) -> Option<String> {
    let (_, meta) = SafeTensors::read_metadata(bytes).ok()?;
    meta.metadata().as_ref()?.get(key).cloned()
}

/// The light normalisation an encoder's file records (the mean rule when it
/// records none: files written before the rule was recorded used it); an
/// unknown name is an error naming the file.
pub fn encoder_light_norm(bytes: &[u8], path: &Path) -> Result<crate::nn::LightNorm> {
    use crate::nn::LightNorm;
    match metadata_value(bytes, LightNorm::METADATA_KEY) {
        None => Ok(LightNorm::Mean),
        Some(v) => LightNorm::parse(&v).ok_or_else(|| Error::Weights {
            path: path.to_path_buf(),
            tensor: String::new(),
            why: format!(
                "metadata {} = {v:?} is not a known light normalisation (mean, per-channel)",
                LightNorm::METADATA_KEY
            ),
        }),
    }
}

impl ConvWeights {
    /// Loads an encoder (tensors under `encoder`) and the light
    /// normalisation its file records, reading the file once.
    pub fn load_encoder(
        path: &Path,
        spec: &ConvNetSpec,
    ) -> Result<(ConvWeights, crate::nn::LightNorm)> {
        let bytes = read_file(path)?;
        Ok((
            Self::from_bytes(&bytes, path, "encoder", spec)?,
            encoder_light_norm(&bytes, path)?,
        ))
    }
}

fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(Error::io(path))
}

/// Reads `{prefix}.layers.{i}.weight` / `.bias` for each (weight shape, bias length).
fn read_layers(
    bytes: &[u8],
    path: &Path,
    prefix: &str,
    shapes: &[(Vec<usize>, usize)],
) -> Result<Vec<(Vec<f32>, Vec<f32>)>> {
    let err = |tensor: &str, why: String| Error::Weights {
        path: path.to_path_buf(),
        tensor: tensor.to_string(),
        why,
    };
    if bytes.is_empty() {
        return Err(err("", "the file is empty, not a safetensors file".into()));
    }
    let st = SafeTensors::deserialize(bytes).map_err(|e| {
        err(
            "",
            format!("not a readable safetensors file (truncated or corrupt?): {e}"),
        )
    })?;
    shapes
        .iter()
        .enumerate()
        .map(|(i, (wshape, bias))| {
            let (wn, bn) = tensor_names(prefix, i);
            let w = read_tensor(&st, &wn, wshape).map_err(|why| err(&wn, why))?;
            let b = read_tensor(&st, &bn, &[*bias]).map_err(|why| err(&bn, why))?;
            Ok((w, b))
        })
        .collect()
}

fn conv_weight_shape(l: &crate::nn::ConvShape) -> Vec<usize> {
    if l.transposed {
        vec![l.cin, l.cout, l.kernel, l.kernel]
    } else {
        vec![l.cout, l.cin, l.kernel, l.kernel]
    }
}

fn save_tensors_with(
    path: &Path,
    dtype: WeightsDtype,
    tensors: &[(String, Vec<usize>, Vec<u8>)],
    metadata: &[(&str, &str)],
) -> Result<()> {
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = tensors
        .iter()
        .map(|(n, s, data)| {
            safetensors::tensor::TensorView::new(dtype_of(dtype), s.clone(), data)
                .map(|v| (n.clone(), v))
                .map_err(|e| Error::Weights {
                    path: path.to_path_buf(),
                    tensor: n.clone(),
                    why: e.to_string(),
                })
        })
        .collect::<Result<_>>()?;
    let info = (!metadata.is_empty()).then(|| {
        metadata
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect()
    });
    let bytes = safetensors::serialize(views, info).map_err(|e| Error::Weights {
        path: path.to_path_buf(),
        tensor: String::new(),
        why: e.to_string(),
    })?;
    write_atomic(path, &bytes)
}

fn dtype_of(d: WeightsDtype) -> Dtype {
    match d {
        WeightsDtype::F16 => Dtype::F16,
        WeightsDtype::F32 => Dtype::F32,
    }
}

fn encode(v: &[f32], d: WeightsDtype) -> Vec<u8> {
    match d {
        WeightsDtype::F32 => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        WeightsDtype::F16 => v
            .iter()
            .flat_map(|&x| half::f16::from_f32(x).to_le_bytes())
            .collect(),
    }
}

fn read_tensor(
    st: &SafeTensors<'_>,
    name: &str,
    shape: &[usize],
) -> std::result::Result<Vec<f32>, String> {
    let t = st.tensor(name).map_err(|_| {
        let mut have: Vec<&str> = st.names();
        have.sort_unstable();
        have.truncate(8);
        format!(
            "missing (the file has {} tensors: {}{})",
            st.len(),
            have.join(", "),
            if st.len() > 8 { ", ..." } else { "" }
        )
    })?;
    if t.shape() != shape {
        return Err(format!(
            "shape {:?}, the network needs {:?}",
            t.shape(),
            shape
        ));
    }
    let data = t.data();
    let values: Vec<f32> = match t.dtype() {
        Dtype::F32 => data
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
        Dtype::F16 => data
            .chunks_exact(2)
            .map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32())
            .collect(),
        Dtype::BF16 => data
            .chunks_exact(2)
            .map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f32())
            .collect(),
        other => return Err(format!("dtype {other:?}; nbf reads F16, BF16 or F32")),
    };
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        let count = values.iter().filter(|v| !v.is_finite()).count();
        return Err(format!(
            "{count} non-finite value(s), the first at flat index {i} ({})",
            values[i]
        ));
    }
    Ok(values)
}

pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    let io = |source| Error::Io {
        path: path.to_path_buf(),
        source,
    };
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    let r = std::fs::File::create(&tmp)
        .and_then(|mut f| f.write_all(bytes).and_then(|_| f.sync_all()))
        .and_then(|_| std::fs::rename(&tmp, path));
    if r.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    r.map_err(io)
}
