"""Peer of `laplacian/cotangent_crane`: libigl's cotmatrix on one mesh.

Usage: cotmatrix.py <mesh.obj>. Loading is excluded from the timing; the last
line printed is {"median_s": <seconds>} over repeated runs.
"""
import json
import sys
import time

import igl
import numpy as np


def main():
    V, F = igl.read_triangle_mesh(sys.argv[1])
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    igl.cotmatrix(V, F)  # warm-up
    times = []
    deadline = time.perf_counter() + 3.0
    while len(times) < 20 or (time.perf_counter() < deadline and len(times) < 500):
        t0 = time.perf_counter()
        igl.cotmatrix(V, F)
        times.append(time.perf_counter() - t0)
    print(f"cotmatrix: {V.shape[0]} vertices, {F.shape[0]} faces, {len(times)} runs", file=sys.stderr)
    print(json.dumps({"median_s": float(np.median(times))}))


if __name__ == "__main__":
    main()
