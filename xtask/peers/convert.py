"""Peer of cagecap-register's `convert/crane_175_all_convert` bench: the
book's conversion (Savoye 2014 §3.3) with every vertex constrained and
α = 0 in NumPy/SciPy with BLAS: G = WᵀW, Cholesky, C = G⁻¹ Wᵀ P for all
frames at once, reconstruction W C. W is a seeded positive
partition-of-unity matrix of the same shape as the bench's MVC weights
(10 002 × 141): the timing does not depend on its values, and computing
MVC here is not what is compared. Frames are the real sequence.

usage: convert.py <sequence folder> [cage vertices, default 141]
prints {"median_s": ...} as the last line (median of 7 runs, load excluded).
"""
import glob
import json
import os
import sys
import time

import numpy as np
import scipy.linalg as sla


def read_vertices(path):
    with open(path) as f:
        rows = [l.split()[1:4] for l in f if l.startswith("v ")]
    return np.asarray(rows, dtype=np.float64)


def main():
    folder = sys.argv[1]
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 141
    files = sorted(glob.glob(os.path.join(folder, "*.obj")))
    frames = np.stack([read_vertices(p) for p in files])  # F × N × 3
    F, N, _ = frames.shape
    P = np.ascontiguousarray(frames.transpose(1, 0, 2).reshape(N, 3 * F))
    rng = np.random.default_rng(0)
    W = rng.random((N, n)) ** 4
    W /= W.sum(axis=1, keepdims=True)

    def convert():
        c = sla.cho_factor(W.T @ W, lower=True)
        C = sla.cho_solve(c, W.T @ P)
        return W @ C

    convert()
    ts = []
    for _ in range(7):
        t = time.perf_counter()
        convert()
        ts.append(time.perf_counter() - t)
    print(json.dumps({"median_s": float(np.median(ts))}))


if __name__ == "__main__":
    main()
