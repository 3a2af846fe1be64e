#!/usr/bin/env bash
# Trains the shipped networks (models/) from a fresh clone: data, the joint
# stage (encoder + decoder + DPI head), the second stage (DPI and TPI heads on
# the fixed encoder's latents, in two passes; rotation net in its latent space), the
# evaluation table, and the copy into models/.  Every stage resumes from its
# checkpoint when re-run.  Wall times on the 2-core CI-class machine are in
# docs/training.md.  The weights in models/ were trained with seven passes
# (HEAD_PASSES=7: the second pass on the 4,096 extra lights, a third on the
# 20,480, a fourth on those and 2,048 point lights, a fifth with the last
# layer of the pixels' encoder training beside the DPI head, a sixth the
# fifth again from its weights, a seventh twice as long on a fresh seed);
# HEAD_PASSES=3 to 6 stop earlier.
#
#   JOINT_STEPS=5600 bash scripts/train-models.sh   # the recipe (the shipped run's joint steps)
#   JOINT_STEPS=20000 bash scripts/train-models.sh   # a longer joint stage
#   NBF_BIN=path/to/nbf bash scripts/train-models.sh  # a binary built already
#   HEAD_PASSES=7 bash scripts/train-models.sh   # the shipped weights' head schedule
#
# The head passes keep their latents and targets in nbf's cache folder
# ($NBF_CACHE_DIR, else ~/.cache/nbf; about 3 GB), so a pass reads back what
# an earlier one computed from the same encoder and shards.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
D=${NBF_TRAIN_DIR:-data/t3}
JOINT_STEPS=${JOINT_STEPS:?set JOINT_STEPS (the shipped value is in models/manifest.json, run.steps)}
DPI_STEPS=${DPI_STEPS:-24000}
TPI_STEPS=${TPI_STEPS:-24000}
DPI_STEPS2=${DPI_STEPS2:-48000}
TPI_STEPS2=${TPI_STEPS2:-48000}
DPI_STEPS3=${DPI_STEPS3:-24000}
TPI_STEPS3=${TPI_STEPS3:-24000}
DPI_STEPS4=${DPI_STEPS4:-24000}
TPI_STEPS4=${TPI_STEPS4:-24000}
DPI_STEPS5=${DPI_STEPS5:-24000}
TPI_STEPS5=${TPI_STEPS5:-24000}
DPI_STEPS7=${DPI_STEPS7:-48000}
TPI_STEPS7=${TPI_STEPS7:-48000}
HEAD_PASSES=${HEAD_PASSES:-2}
case $HEAD_PASSES in 2|3|4|5|6|7) ;; *) echo "HEAD_PASSES must be 2 to 7, not $HEAD_PASSES" >&2; exit 2 ;; esac
ROT_STEPS=${ROT_STEPS:-2000}
SHIP=${SHIP:-models}
bash scripts/fetch-data.sh
if [ -n "${NBF_BIN:-}" ]; then
  nbf=$NBF_BIN
else
  cargo build --release
  nbf=target/release/nbf
fi
[ -f "$D/train/manifest.json" ] || $nbf dataset --out "$D/train" --lights 1024 --transport 4096 --seed 1
[ -f "$D/lights/manifest.json" ] || $nbf dataset --out "$D/lights" --lights 4096 --transport 0 --seed 3
# The same stream as lights/ (its first 4,096 lights are those), five times
# as long: the second pass's lights.
[ -f "$D/lights-20k/manifest.json" ] || $nbf dataset --out "$D/lights-20k" --lights 20480 --transport 0 --seed 3
# Point lights (one to three lit texels), for the fourth pass.
if [ "$HEAD_PASSES" -ge 4 ] && [ ! -f "$D/points/manifest.json" ]; then
  $nbf dataset --out "$D/points" --lights 2048 --transport 0 --seed 5 --points 1
fi
[ -f "$D/val/manifest.json" ] || $nbf dataset --out "$D/val" --lights 128 --transport 128 --seed 2 --validation
$nbf train --data "$D/train" --val "$D/val" --out "$D/run" --steps "$JOINT_STEPS" --batch 8 --lr 5e-4 --every 500 --quiet
enc="$D/run/encoder.safetensors"
# One pass of a head in the fixed latent space: head, extra lights, output
# folder, steps, checkpoint interval, then further arguments (--init).  Every
# pass anneals its last 30 % on the same rate.
head_pass() {
  local head=$1 extras=$2 out=$3 steps=$4 every=$5 x
  local -a extra_args=() xs
  IFS=: read -ra xs <<< "$extras"
  for x in "${xs[@]}"; do extra_args+=(--extra-lights "$x"); done
  shift 5
  $nbf train --head "$head" --encoder "$enc" "$@" --data "$D/train" "${extra_args[@]}" --val "$D/val" \
    --out "$out" --steps "$steps" --batch 512 --lr 3e-4 --lr-decay 0.3 --every "$every" --mixes 8192 --quiet
}
head_pass dpi "$D/lights" "$D/heads" "$DPI_STEPS" 500 --init "$D/run/dpi.safetensors"
head_pass tpi "$D/lights" "$D/heads" "$TPI_STEPS" 500
# A second pass of each head from the first one's weights, its own
# schedule again (the heads were still improving at the end of the first),
# on five times the distinct lights (on the first pass's 5,120 they begin
# to learn the lights: docs/training.md, "A second pass on more lights").
if [ "$HEAD_PASSES" = 2 ]; then
  head_pass dpi "$D/lights-20k" "$D/heads2" "$DPI_STEPS2" 2000 --init "$D/heads/fp32/dpi.safetensors"
  head_pass tpi "$D/lights-20k" "$D/heads2" "$TPI_STEPS2" 2000 --init "$D/heads/fp32/tpi.safetensors"
  last="$D/heads2"
else
  # The shipped weights' schedule: the second pass on the first's lights, a
  # third on the long stream ("A third pass on more lights").
  head_pass dpi "$D/lights" "$D/heads2-5k" "$DPI_STEPS2" 2000 --init "$D/heads/fp32/dpi.safetensors"
  head_pass tpi "$D/lights" "$D/heads2-5k" "$TPI_STEPS2" 2000 --init "$D/heads/fp32/tpi.safetensors"
  head_pass dpi "$D/lights-20k" "$D/heads3" "$DPI_STEPS3" 2000 --init "$D/heads2-5k/fp32/dpi.safetensors"
  head_pass tpi "$D/lights-20k" "$D/heads3" "$TPI_STEPS3" 2000 --init "$D/heads2-5k/fp32/tpi.safetensors"
  last="$D/heads3"
  if [ "$HEAD_PASSES" -ge 4 ]; then
    # A fourth pass on the long stream and 2,048 point
    # lights (docs/training.md, "Point lights in a fourth pass").
    head_pass dpi "$D/lights-20k:$D/points" "$D/heads4" "$DPI_STEPS4" 2000 --init "$D/heads3/fp32/dpi.safetensors"
    head_pass tpi "$D/lights-20k:$D/points" "$D/heads4" "$TPI_STEPS4" 2000 --init "$D/heads3/fp32/tpi.safetensors"
    last="$D/heads4"
  fi
  if [ "$HEAD_PASSES" -ge 5 ]; then
    # A fifth pass of the DPI head with the last layer
    # of the pixels' encoder training beside it (the lights keep the
    # encoder), then the TPI head's on that encoder's latents
    # (docs/training.md, "The pixels' encoder tail in a fifth pass").
    head_pass dpi "$D/lights-20k:$D/points" "$D/heads5" "$DPI_STEPS5" 1000 --init "$D/heads4/fp32/dpi.safetensors" --tail 1
    head_pass tpi "$D/lights-20k:$D/points" "$D/heads5" "$TPI_STEPS5" 2000 --init "$D/heads4/fp32/tpi.safetensors" \
      --pixel-encoder "$D/heads5/encoder-pixels.safetensors"
    last="$D/heads5"
  fi
  if [ "$HEAD_PASSES" -ge 6 ]; then
    # The fifth pass again from its own weights, the tail going on from
    # its pixels' encoder ("The pixels' encoder tail in a fifth pass", its
    # sixth-pass row).
    head_pass dpi "$D/lights-20k:$D/points" "$D/heads6" "$DPI_STEPS5" 1000 --init "$D/heads5/fp32/dpi.safetensors" \
      --pixel-encoder "$D/heads5/fp32/encoder-pixels.safetensors" --tail 1
    head_pass tpi "$D/lights-20k:$D/points" "$D/heads6" "$TPI_STEPS5" 2000 --init "$D/heads5/fp32/tpi.safetensors" \
      --pixel-encoder "$D/heads6/encoder-pixels.safetensors"
    last="$D/heads6"
  fi
  if [ "$HEAD_PASSES" = 7 ]; then
    # The shipped weights: the sixth pass again, twice as long and on a
    # fresh seed, so that its batches are not the sixth pass's (the same
    # section, its seventh-pass row).
    head_pass dpi "$D/lights-20k:$D/points" "$D/heads7" "$DPI_STEPS7" 2000 --init "$D/heads6/fp32/dpi.safetensors" \
      --pixel-encoder "$D/heads6/fp32/encoder-pixels.safetensors" --tail 1 --seed 7
    head_pass tpi "$D/lights-20k:$D/points" "$D/heads7" "$TPI_STEPS7" 2000 --init "$D/heads6/fp32/tpi.safetensors" \
      --pixel-encoder "$D/heads7/encoder-pixels.safetensors" --seed 7
    last="$D/heads7"
  fi
fi
$nbf train --head rotation --encoder "$enc" --data "$D/train" --val "$D/val" \
  --out "$last" --steps "$ROT_STEPS" --batch 16 --lr 5e-4 --every 100 --quiet
$nbf eval --run "$D/run" --heads "$last" --val "$D/val" --sg-maps 8 --ship "$SHIP"
