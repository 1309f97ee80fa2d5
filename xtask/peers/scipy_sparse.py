"""Peer of cagecap-solve's `cage/top16_sparse_path` bench: SciPy sparse
normal equations (sparse AᵀWA + Laplacian, then `splu`) on the identical
top-16 system of benches/solve.rs.

usage: scipy_sparse.py
prints {"median_s": ...} as the last line.
"""
import json
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sl

from solve_cage import laplacian, weights  # noqa: E402  (same folder)


def main():
    A = sp.csr_matrix(weights(16))
    L = sp.csr_matrix(laplacian())

    def form_factor():
        N = (A.T @ A + 0.1 * (L.T @ L)).tocsc()
        return sl.splu(N)

    form_factor()
    ts = []
    for _ in range(50):
        t = time.perf_counter()
        form_factor()
        ts.append(time.perf_counter() - t)
    print(json.dumps({"median_s": float(np.median(ts))}))


if __name__ == "__main__":
    main()
