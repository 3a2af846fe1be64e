#!/usr/bin/env bash
# Compiles every kernel in glsl/ into its precision variants in spv/ (or in the
# folder given as $1, which the stale-spv test uses).  spv/ is committed so that
# users of the crate need no glslang.  Needs glslangValidator (glslang-tools).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
out=${1:-$root/spv}
mkdir -p "$out"
command -v glslangValidator >/dev/null || { echo "glslangValidator not found: apt-get install glslang-tools" >&2; exit 1; }
# One line per kernel: the source, then its variants. A variant is a name
# suffix; each dash-separated part of it defines a macro NBF_<PART>, e.g.
# dense_f16s_wssbo.spv is dense.comp with -DNBF_F16S -DNBF_W_SSBO... (see below);
# mlp_tiled_f16s_coopmat.spv is mlp_tiled.comp with -DNBF_F16S -DNBF_COOPMAT
# (GL_NV_cooperative_matrix, which glslang 12 knows).
kernels=(
  "dense f16s f32 f16a f16s-wssbo f32-wssbo f16a-wssbo"
  "mlp_fused f16s f32 f16a f16s-wssbo f32-wssbo f16a-wssbo"
  "mlp_tiled f16s f32 f16a f16s-coopmat f16s-cmemu"
  "conv2d f16s f32 f16a"
  "sh_dpi f16s f32 f16a"
  "sh_tpi f16s f32 f16a"
  "haar_dpi f16s f32 f16a"
  "haar_tpi f16s f32 f16a"
  "sg_dpi f16s f32 f16a"
  "sg_tpi f16s f32 f16a"
  "bvh_trace closest any"
  "transport_map f16s f32 f16a"
  "camera_hits closest"
  "surface_interp f16s f32 f16a"
)
for line in "${kernels[@]}"; do
  read -r name variants <<<"$line"
  for v in $variants; do
    defs=()
    IFS=- read -ra parts <<<"$v"
    for part in "${parts[@]}"; do
      case $part in
        wssbo) defs+=(-DNBF_W_SSBO) ;;
        *) defs+=(-DNBF_$(echo "$part" | tr a-z A-Z)) ;;
      esac
    done
    glslangValidator --quiet --target-env vulkan1.2 -I"$root/glsl/include" "${defs[@]}" \
      -o "$out/${name}_${v//-/_}.spv" "$root/glsl/$name.comp"
  done
done
# The engine shaders of examples/own_shader/, compiled against the public
# include as an engine compiles its own: one line per module, the source,
# the module's name after example_own_shader_, then its macros. The f32 and
# binding6 modules are also what tests/own_shader.rs shows refused for
# weights of another precision or other bindings.
examples=(
  "own_shader.comp comp_f16s -DNBF_F16S"
  "own_shader.comp comp_f16a -DNBF_F16A"
  "own_shader.comp comp_f32 -DNBF_F32"
  "own_shader.comp comp_f16s_binding6 -DNBF_F16S -DNBF_BINDING=6"
  "own_shader.comp comp_f16s_texel -DNBF_F16S -DNBF_WEIGHTS_TEXEL"
  "own_shader.frag frag_f16s_texel -DNBF_F16S -DNBF_WEIGHTS_TEXEL"
  "own_shader.frag frag_f16s -DNBF_F16S"
  "own_shader.frag frag_f16a -DNBF_F16A"
  "own_shader.frag frag_f32 -DNBF_F32"
  "own_shader.vert vert"
)
for line in "${examples[@]}"; do
  read -r src name defs <<<"$line"
  # shellcheck disable=SC2086 # the macros are separate words
  glslangValidator --quiet --target-env vulkan1.2 -I"$root/glsl/include" $defs \
    -o "$out/example_own_shader_${name}.spv" "$root/examples/own_shader/$src"
done
