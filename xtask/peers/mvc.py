"""Peer of `mvc/crane141`: mean value coordinates (Ju et al. 2005) of every
mesh vertex in a closed triangle cage, vectorized with NumPy over points and
faces. Usage: mvc.py <mesh.obj> <cage.obj>. Prints {"median_s": ...}."""
import json
import sys
import time

import numpy as np
import trimesh


def mvc(cage_v, cage_f, pts, chunk=2000):
    m = len(cage_v)
    out = np.zeros((len(pts), m))
    nf = len(cage_f)
    # scatter[k][f, cage_f[f, k]] = 1: sums face contributions into vertices.
    scatter = []
    for k in range(3):
        s_k = np.zeros((nf, m))
        s_k[np.arange(nf), cage_f[:, k]] = 1.0
        scatter.append(s_k)
    for s in range(0, len(pts), chunk):
        x = pts[s:s + chunk]
        dv = cage_v[None, :, :] - x[:, None, :]          # P×m×3
        d = np.linalg.norm(dv, axis=2)                    # P×m
        u = dv / d[:, :, None]
        u0, u1, u2 = u[:, cage_f[:, 0]], u[:, cage_f[:, 1]], u[:, cage_f[:, 2]]  # P×F×3
        us = [u0, u1, u2]
        sn, cs, th = [], [], []
        for k in range(3):
            a, b = us[(k + 1) % 3], us[(k + 2) % 3]
            s_ = np.linalg.norm(np.cross(a, b), axis=2)
            c_ = np.einsum("pfi,pfi->pf", a, b)
            sn.append(s_); cs.append(c_); th.append(np.arctan2(s_, c_))
        det = np.einsum("pfi,pfi->pf", u0, np.cross(u1, u2))
        with np.errstate(divide="ignore", invalid="ignore"):
            c = [(cs[k] - cs[(k + 1) % 3] * cs[(k + 2) % 3]) / (sn[(k + 1) % 3] * sn[(k + 2) % 3]) for k in range(3)]
            w = np.zeros((len(x), m))
            for k in range(3):
                kp, km = (k + 1) % 3, (k + 2) % 3
                num = th[k] - c[kp] * th[km] - c[km] * th[kp]
                contrib = num * sn[k] / (d[:, cage_f[:, k]] * det)
                contrib[~np.isfinite(contrib)] = 0.0
                w += contrib @ scatter[k]
        out[s:s + chunk] = w / w.sum(axis=1, keepdims=True)
    return out


def main():
    mesh = trimesh.load(sys.argv[1], process=False)
    cage = trimesh.load(sys.argv[2], process=False)
    pts = np.asarray(mesh.vertices, dtype=float)
    cv = np.asarray(cage.vertices, dtype=float)
    cf = np.asarray(cage.faces, dtype=np.int64)
    times = []
    for _ in range(5):
        t = time.perf_counter()
        w = mvc(cv, cf, pts)
        times.append(time.perf_counter() - t)
    err = np.abs(w @ cv - pts).max()
    print(f"linear precision {err:.3e}", file=sys.stderr)
    print(json.dumps({"median_s": float(np.median(times))}))


main()
