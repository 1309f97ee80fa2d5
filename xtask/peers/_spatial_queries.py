"""Shared by the spatial peers: the query rule of crates/cagecap-geom/benches/spatial.rs.

For face f, its centroid moved along the unit face normal by
0.02 * diag * ((f mod 5) - 2) / 2. Closest points and inside tests use the
even faces (10 000 points on crane), kNN all faces.
"""
import time

import numpy as np
import trimesh


def load(path):
    return trimesh.load(path, process=False, force="mesh")


def queries(mesh):
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(b - a, c - a)
    n /= np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]
    diag = np.linalg.norm(v.max(axis=0) - v.min(axis=0))
    s = 0.02 * diag * ((np.arange(len(f)) % 5) - 2.0) / 2.0
    return (a + b + c) / 3.0 + s[:, None] * n


def median_time(fn, repeats=7):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))
