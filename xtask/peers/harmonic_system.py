"""Peer of cagecap-solve's `harmonic/factor_solve_141` bench: SciPy `splu`
on the identical 7-point grid Laplacian of the ball inscribed in an s³ grid
(same formula as benches/solve.rs), 141 right-hand sides.

usage: harmonic_system.py [s]   (default 60, ≈ 97 000 unknowns)
prints {"median_s": ..., "factor_s": ..., "solve_s": ..., "n": ...} last.
"""
import json
import sys
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sl


def ball(s):
    c = (s - 1) / 2.0
    r2 = (c - 1.0) ** 2
    z, y, x = np.meshgrid(np.arange(s), np.arange(s), np.arange(s), indexing="ij")
    mask = ((x - c) ** 2 + (y - c) ** 2 + (z - c) ** 2 < r2).ravel()
    idx = -np.ones(s ** 3, dtype=np.int64)
    nodes = np.flatnonzero(mask)
    idx[nodes] = np.arange(len(nodes))
    rows, cols = [np.arange(len(nodes))], [np.arange(len(nodes))]
    vals = [np.full(len(nodes), 6.0)]
    for st in (1, s, s * s):
        for sgn in (-1, 1):
            nb = idx[nodes + sgn * st]
            ok = nb >= 0
            rows.append(np.flatnonzero(ok))
            cols.append(nb[ok])
            vals.append(np.full(ok.sum(), -1.0))
    n = len(nodes)
    A = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    return A


def main():
    s = int(sys.argv[1]) if len(sys.argv) > 1 else 60
    A = ball(s)
    n = A.shape[0]
    r = 141
    deg = np.diff(A.indptr)
    B = np.zeros((n, r))
    rim = np.flatnonzero(deg < 7)
    B[rim, rim % r] = 7 - deg[rim]
    t = time.perf_counter()
    lu = sl.splu(A)
    tf = time.perf_counter() - t
    t = time.perf_counter()
    lu.solve(B)
    ts = time.perf_counter() - t
    print(json.dumps({"median_s": tf + ts, "factor_s": tf, "solve_s": ts, "n": n}))


if __name__ == "__main__":
    main()
