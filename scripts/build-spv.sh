#!/usr/bin/env bash
# Compiles every kernel in glsl/ into its precision variants in spv/ (or in the
# folder given as $1, which the stale-spv test uses).  spv/ is committed so that
# users of the crate need no glslang.  Needs glslangValidator (glslang-tools).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
out=${1:-$root/spv}
mkdir -p "$out"
command -v glslangValidator >/dev/null || { echo "glslangValidator not found: apt-get install glslang-tools" >&2; exit 1; }
# kernel  variants
kernels=(
  "dense f16s f32 f16a"
)
for line in "${kernels[@]}"; do
  read -r name variants <<<"$line"
  for v in $variants; do
    def=NBF_$(echo "$v" | tr a-z A-Z)
    glslangValidator --quiet --target-env vulkan1.2 -I"$root/glsl/include" -D"$def" \
      -o "$out/${name}_${v}.spv" "$root/glsl/$name.comp"
  done
done
