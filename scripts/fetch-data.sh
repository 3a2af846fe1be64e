#!/usr/bin/env bash
# Fetches the real data (docs/architecture.md, "Real data") into data/ (git-ignored), pinned and
# SHA-256 checked; idempotent. Needs apt (Debian 12) and npm.
#   data/envmaps/*.exr   CC0 HDRIs (Greg Zaal / HDRI Haven) from blender-data 3.4.1, 1024x512,
#                        DWAB-compressed (the exr crate 1.74 decodes them)
#   data/meshes/bunny.obj   from glmark2-data 2023.01 (34,835 vertices)
#   data/meshes/teapot.js   from the npm package teapot 1.0.0 (public domain)
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
data=$root/data
mkdir -p "$data/envmaps" "$data/meshes" "$data/.download"
cd "$data/.download"

fetch_deb() { # package version sha256
  local f="${1}_${2}_all.deb"
  if [ ! -f "$f" ] || ! echo "$3  $f" | sha256sum -c --quiet - 2>/dev/null; then
    rm -f "$f"
    apt-get download "$1=$2" 2>&1 | grep -v "^W: Download is performed unsandboxed" || true
  fi
  echo "$3  $f" | sha256sum -c --quiet - || { echo "fetch-data: $f: SHA-256 mismatch" >&2; exit 1; }
}

if [ ! -f "$data/envmaps/sunset.exr" ]; then
  fetch_deb blender-data 3.4.1+dfsg-2 5ceaf56a49ba3ded95c751d739aeec3d19e7fad76fba5cb70666986af9303b0e
  dpkg-deb --fsys-tarfile blender-data_3.4.1+dfsg-2_all.deb \
    | tar -x --strip-components=7 -C "$data/envmaps" ./usr/share/blender/datafiles/studiolights/world/
fi
if [ ! -f "$data/meshes/bunny.obj" ]; then
  fetch_deb glmark2-data 2023.01+dfsg-1 14a62322c6131ac9d846f428f06056a1de85caded38c77cb497b73e9ec316bd9
  dpkg-deb --fsys-tarfile glmark2-data_2023.01+dfsg-1_all.deb \
    | tar -x --strip-components=5 -C "$data/meshes" ./usr/share/glmark2/models/bunny.obj
fi
if [ ! -f "$data/meshes/teapot.js" ]; then
  # npm pack only downloads the tarball (no install scripts run).
  [ -f teapot-1.0.0.tgz ] || npm pack --silent teapot@1.0.0 >/dev/null
  echo "ebe7143533ff1a35ea25738b43112d36fd9ae072652bde9b2144057e7218890f  teapot-1.0.0.tgz" | sha256sum -c --quiet -
  tar -xzf teapot-1.0.0.tgz -O package/teapot.js > "$data/meshes/teapot.js"
fi
ls "$data/envmaps" "$data/meshes"
