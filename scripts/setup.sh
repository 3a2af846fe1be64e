#!/usr/bin/env bash
# What nbf needs on a Debian 12 machine: the Vulkan loader, lavapipe (Mesa's
# CPU Vulkan driver), the Khronos validation layer, vulkaninfo, glslang and
# the SPIR-V tools; and a Rust toolchain (rustup) when cargo is missing.
# Works as root and, through sudo, as a user; refreshes the package lists
# first (a fresh machine may have none).
set -euo pipefail

if [ "$(id -u)" -eq 0 ]; then
  as_root=()
elif command -v sudo >/dev/null 2>&1; then
  as_root=(sudo)
else
  echo "setup: run as root, or install sudo: the packages need root to install" >&2
  exit 1
fi

export DEBIAN_FRONTEND=noninteractive
"${as_root[@]}" apt-get update -qq
"${as_root[@]}" env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
  libvulkan1 mesa-vulkan-drivers vulkan-tools vulkan-validationlayers \
  glslang-tools spirv-tools ca-certificates curl >/dev/null
echo "setup: Vulkan packages installed"

if ! command -v cargo >/dev/null 2>&1 && [ ! -x "$HOME/.cargo/bin/cargo" ]; then
  # Debian 12's rustc (1.63) is older than the crate's edition needs.
  "${as_root[@]}" env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
    build-essential >/dev/null
  curl --proto '=https' --tlsv1.2 -sSf https://sh.rustup.rs | sh -s -- -y --profile minimal
  echo "setup: Rust installed by rustup; open a new shell or run: . \"\$HOME/.cargo/env\""
fi
