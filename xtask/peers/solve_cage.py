"""Peer of cagecap-solve's `cage/*` benches: NumPy/SciPy dense normal
equations on the identical system (same formulas as benches/solve.rs).

usage: solve_cage.py dense|top16|resolve
prints {"median_s": ...} as the last line.
"""
import json
import sys
import time

import numpy as np
import scipy.linalg as sla

N, M = 141, 4000


def weights(top=None):
    k = np.arange(M)[:, None]
    i = np.arange(N)[None, :]
    w = 1.5 + np.sin(0.37 * k + 1.13 * i)
    if top is not None:
        # keep the `top` largest per row (ties broken by lower index, as in Rust)
        order = np.lexsort((np.broadcast_to(i, w.shape), -w), axis=1)
        mask = np.zeros_like(w, dtype=bool)
        np.put_along_axis(mask, order[:, :top], True, axis=1)
        w = np.where(mask, w, 0.0)
    return w / w.sum(axis=1, keepdims=True)


def laplacian():
    L = np.eye(N)
    for i in range(N):
        for d in (1, N - 1, 7, N - 7):
            L[i, (i + d) % N] -= 0.25
    return L


def targets(shift):
    j = np.arange(M * 3)
    return np.cos(0.1 * (j // 3) + (j % 3) + shift).reshape(M, 3)


def median(f, reps):
    f()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def main():
    mode = sys.argv[1] if len(sys.argv) > 1 else "dense"
    A = weights(16 if mode == "top16" else None)
    L = laplacian()
    beta = 0.1

    def form_factor():
        return sla.cho_factor(A.T @ A + beta * (L.T @ L), lower=True)

    if mode in ("dense", "top16"):
        m = median(form_factor, 50)
    elif mode == "resolve":
        c = form_factor()
        B = targets(0.5)
        m = median(lambda: sla.cho_solve(c, A.T @ B), 200)
    else:
        raise SystemExit(f"unknown mode {mode}")
    print(json.dumps({"median_s": m}))


if __name__ == "__main__":
    main()
