"""Peer of `cargo bench -p cagecap-vision --bench carve`: plain vectorized
NumPy voxel carving of crane frame 0 from the 8-camera ring at 1600x1200
(masks rendered first, not timed): project every voxel centre of an
N^3 grid over the mesh's padded bounding box into each view and AND the
mask lookups. Usage: carve.py <mesh.obj> <resolution>."""
import json, os, sys, time
import numpy as np
sys.path.insert(0, os.path.dirname(__file__))
from _ring import carve_grid, inside_all, load_obj, ring_rig, rasterize

V, F = load_obj(sys.argv[1])
res = int(sys.argv[2]) if len(sys.argv) > 2 else 128
W, H = 1600, 1200
cams = ring_rig(V)
masks = [(rasterize(V, F, c, W, H) >= 0).reshape(H, W) for c in cams]
origin, s, dims = carve_grid(V, res)

def carve():
    gx, gy, gz = [origin[a] + s * np.arange(dims[a]) for a in range(3)]
    Z, Y, X = np.meshgrid(gz, gy, gx, indexing="ij")
    return inside_all(np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1), cams, masks, W, H)

times = []
for _ in range(3 if res > 128 else 5):
    t0 = time.perf_counter()
    occ = carve()
    times.append(time.perf_counter() - t0)
print(f"{res}: {occ.sum()} voxels kept", file=sys.stderr)
print(json.dumps({"median_s": float(np.median(times))}))
