"""Peer of `cargo bench -p cagecap-vision --bench rasterize`: a vectorized
NumPy z-buffer rasterizer on crane frame 0, camera 0 of the 8-camera ring
at 1600x1200. Usage: rasterize.py <mesh.obj>. Prints {"median_s": ...}."""
import json, os, sys, time
import numpy as np
sys.path.insert(0, os.path.dirname(__file__))
from _ring import load_obj, ring_rig, rasterize

V, F = load_obj(sys.argv[1])
cam = ring_rig(V)[0]
times = []
for _ in range(7):
    t0 = time.perf_counter()
    ids = rasterize(V, F, cam, 1600, 1200)
    times.append(time.perf_counter() - t0)
print(f"covered pixels: {(ids >= 0).sum()}", file=sys.stderr)
print(json.dumps({"median_s": float(np.median(times))}))
