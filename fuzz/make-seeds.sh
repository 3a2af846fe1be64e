#!/usr/bin/env bash
# Regenerates the committed seed corpus of the fuzz targets (fuzz/corpus/),
# small valid and nearly valid inputs of each reader. Needs target/release/nbf.
set -euo pipefail
cd "$(dirname "$0")"
nbf=../target/release/nbf
c=corpus
rm -rf "$c" && mkdir -p "$c"/{weights,mesh_obj,mesh_ply,cache,envmap,surface}
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT

# weights: the shipped files' headers (the JSON the loader parses first) and
# a file with no tensors.
for f in dpi rotation encoder; do head -c 3000 ../models/$f.safetensors > "$c/weights/$f-head"; done
python3 - "$c/weights/empty-tensors" <<'PY'
import struct, sys
h = b'{"__metadata__":{"format":"pt"}}'
open(sys.argv[1], 'wb').write(struct.pack('<Q', len(h)) + h)
PY
python3 - "$c/weights/one-tensor" <<'PY'
import struct, sys, json
h = json.dumps({"dpi.layers.0.weight": {"dtype": "F16", "shape": [2, 2], "data_offsets": [0, 8]}}).encode()
open(sys.argv[1], 'wb').write(struct.pack('<Q', len(h)) + h + bytes(8))
PY

# meshes: a cube with quads, normals and a material; a tetrahedron in PLY
# (ascii and binary).
cat > "$c/mesh_obj/cube.obj" <<'OBJ'
mtllib cube.mtl
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 0 0 1
v 1 0 1
v 1 1 1
v 0 1 1
vn 0 0 -1
vn 0 0 1
usemtl red
f 1//1 4//1 3//1 2//1
f 5//2 6//2 7//2 8//2
f 1 2 6 5
f 2 3 7 6
f 3 4 8 7
f 4 1 5 8
OBJ
printf 'v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n' > "$c/mesh_obj/triangle.obj"
cat > "$c/mesh_ply/tetra-ascii.ply" <<'PLY'
ply
format ascii 1.0
element vertex 4
property float x
property float y
property float z
element face 4
property list uchar int vertex_indices
end_header
0 0 0
1 0 0
0 1 0
0 0 1
3 0 2 1
3 0 1 3
3 1 2 3
3 0 3 2
PLY
python3 - "$c/mesh_ply/tetra-binary.ply" <<'PY'
import struct, sys
hdr = b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nproperty float nx\nproperty float ny\nproperty float nz\nelement face 4\nproperty list uchar int vertex_indices\nend_header\n"
v = [(0,0,0),(1,0,0),(0,1,0),(0,0,1)]
body = b"".join(struct.pack('<6f', *p, *p) for p in v)
for f in [(0,2,1),(0,1,3),(1,2,3),(0,3,2)]:
    body += struct.pack('<B3i', 3, *f)
open(sys.argv[1], 'wb').write(hdr + body)
PY

# cache: a real latent cache (3x3 view of the sphere), and the render's EXR.
NBF_CACHE_DIR="$tmp/cache" "$nbf" render --scene builtin:sphere --res 3x3 --method neural \
  --quiet --out "$tmp/out" >/dev/null
cp "$tmp"/cache/*.nbflat "$c/cache/sphere-3x3.nbflat"
"$nbf" render --scene builtin:sphere --res 8x4 --method gt --no-cache --quiet --out "$tmp/out" >/dev/null
# envmap: the first byte picks the reader (even: .hdr, odd: .exr).
{ printf '\001'; cat "$tmp/out/render-gt.exr"; } > "$c/envmap/small.exr"
python3 - "$c/envmap/small.hdr" <<'PY'
import sys
w, h = 8, 4
px = bytes([128, 100, 60, 129]) * (w * h)
data = b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y %d +X %d\n" % (h, w) + px
open(sys.argv[1], 'wb').write(b"\x00" + data)
PY
ls -l "$c"/*

# surface: a baked surface file of one triangle (3 points, one material,
# latents of 192), valid, and the same cut short.
mkdir -p "$c/surface"
python3 - "$c/surface" <<'PY'
import struct, sys
def fnv(b, h=0xcbf29ce484222325):
    for x in b:
        h ^= x
        h = (h * 0x100000001b3) & 0xFFFFFFFFFFFFFFFF
    return h
f32 = lambda *v: struct.pack('<%df' % len(v), *v)
u32 = lambda *v: struct.pack('<%dI' % len(v), *v)
pos = f32(0, 0, 0, 1, 0, 0, 0, 1, 0)
nrm = f32(0, 0, 1) * 3
tri, mid = u32(0, 1, 2), u32(0)
geo = fnv(pos + tri + mid)
body = (b'NBFSURF\x01' + struct.pack('<QQ', 0x1234, geo) + u32(3, 1, 1, 192) + f32(0.5) + u32(0)
        + f32(3, -3, 2, 0, 0, 0, 40) + pos + nrm + nrm + u32(0, 0, 0) + tri + mid
        + f32(0.8, 0.8, 0.8, 0.5, 0, 0.5) + struct.pack('<e', 0.25) * (3 * 192))
full = body + struct.pack('<Q', fnv(body))
open(sys.argv[1] + '/triangle.nbfsurf', 'wb').write(full)
open(sys.argv[1] + '/triangle-cut.nbfsurf', 'wb').write(full[:len(full) // 2])
PY
