"""Peer of `cargo bench -p cagecap-vision --bench carve`: plain vectorized
NumPy voxel carving of crane frame 0 from the 8-camera ring at 1600x1200
(masks rendered first, not timed): project every voxel centre of an
N^3 grid over the mesh's padded bounding box into each view and AND the
mask lookups. Usage: carve.py <mesh.obj> <resolution>."""
import json, os, sys, time
import numpy as np
sys.path.insert(0, os.path.dirname(__file__))
from _ring import load_obj, ring_rig, rasterize

V, F = load_obj(sys.argv[1])
res = int(sys.argv[2]) if len(sys.argv) > 2 else 128
W, H = 1600, 1200
cams = ring_rig(V)
masks = [(rasterize(V, F, c, W, H) >= 0).reshape(H, W) for c in cams]
lo, hi = V.min(0), V.max(0)
s = (hi - lo).max() / (res - 2)
dims = np.ceil((hi - lo) / s).astype(int) + 2
origin = lo - 0.5 * s

def carve():
    gx, gy, gz = [origin[a] + s * np.arange(dims[a]) for a in range(3)]
    Z, Y, X = np.meshgrid(gz, gy, gx, indexing="ij")
    P = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    occ = np.ones(len(P), dtype=bool)
    for (K, R, t), m in zip(cams, masks):
        pc = P @ R.T + t
        u = np.floor(K[0, 0] * pc[:, 0] / pc[:, 2] + K[0, 2] + 0.5).astype(np.int64)
        v = np.floor(K[1, 1] * pc[:, 1] / pc[:, 2] + K[1, 2] + 0.5).astype(np.int64)
        ok = (u >= 0) & (u < W) & (v >= 0) & (v < H) & (pc[:, 2] > 0)
        hit = np.zeros(len(P), dtype=bool)
        hit[ok] = m[v[ok], u[ok]]
        occ &= hit
    return occ

times = []
for _ in range(3 if res > 128 else 5):
    t0 = time.perf_counter()
    occ = carve()
    times.append(time.perf_counter() - t0)
print(f"{res}: {occ.sum()} voxels kept", file=sys.stderr)
print(json.dumps({"median_s": float(np.median(times))}))
