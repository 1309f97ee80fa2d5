"""Peer of `harmonic/crane141_64`: harmonic coordinates on a regular grid
(64 nodes along the cage's longest axis, cubic cells) with SciPy: nodes
classified by trimesh `contains`, Dirichlet values on the outside nodes next
to the inside ones from the hat functions at their closest cage point, a
sparse 7-point Laplacian factorized once with `splu` and solved for every
cage vertex, trilinear interpolation at the mesh vertices.
Usage: harmonic.py <mesh.obj> <cage.obj> [nodes]. Prints {"median_s": ...}."""
import json
import sys
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import trimesh


def harmonic(cage, pts, res):
    cv = np.asarray(cage.vertices)
    cf = np.asarray(cage.faces)
    m = len(cv)
    lo, hi = cv.min(0), cv.max(0)
    h = (hi - lo).max() / (res - 1)
    origin = lo - 2.5 * h
    dims = (np.ceil((hi - lo) / h).astype(int) + 6)
    gi = np.stack(np.meshgrid(*[np.arange(n) for n in dims], indexing="ij"), -1).reshape(-1, 3)
    nodes = origin + gi * h
    inside = cage.contains(nodes)
    idx = -np.ones(len(nodes), dtype=np.int64)
    idx[inside] = np.arange(inside.sum())
    lin = lambda g: (g[:, 0] * dims[1] + g[:, 1]) * dims[2] + g[:, 2]
    n_in = int(inside.sum())
    rows, cols, vals = [np.arange(n_in)], [np.arange(n_in)], [np.full(n_in, 6.0)]
    ins = gi[inside]
    bnodes = {}
    b_rows, b_ids = [], []
    for off in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)):
        nb = ins + off
        nid = lin(nb)
        nin = inside[nid]
        rows.append(np.arange(n_in)[nin]); cols.append(idx[nid[nin]]); vals.append(-np.ones(nin.sum()))
        b_rows.append(np.arange(n_in)[~nin]); b_ids.append(nid[~nin])
    A = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n_in, n_in))
    b_rows = np.concatenate(b_rows); b_ids = np.concatenate(b_ids)
    uniq, inv = np.unique(b_ids, return_inverse=True)
    cp, _, tri = trimesh.proximity.closest_point(cage, nodes[uniq])
    bary = trimesh.triangles.points_to_barycentric(cage.triangles[tri], cp)
    G = sp.csr_matrix((bary.ravel(), (np.repeat(np.arange(len(uniq)), 3), cf[tri].ravel())), shape=(len(uniq), m))
    B = sp.csr_matrix((np.ones(len(b_rows)), (b_rows, inv)), shape=(n_in, len(uniq))) @ G
    lu = spla.splu(A)
    X = lu.solve(B.toarray())
    full = np.zeros((len(nodes), m))
    full[inside] = X
    full[uniq] = G.toarray()
    q = (pts - origin) / h
    base = np.floor(q).astype(int)
    f = q - base
    W = np.zeros((len(pts), m))
    for c in range(8):
        d = np.array([(c >> 0) & 1, (c >> 1) & 1, (c >> 2) & 1])
        wt = np.prod(np.where(d == 1, f, 1 - f), axis=1)
        W += wt[:, None] * full[lin(base + d)]
    return W


def main():
    mesh = trimesh.load(sys.argv[1], process=False)
    cage = trimesh.load(sys.argv[2], process=False)
    res = int(sys.argv[3]) if len(sys.argv) > 3 else 64
    pts = np.asarray(mesh.vertices)
    times = []
    for _ in range(3):
        t = time.perf_counter()
        W = harmonic(cage, pts, res)
        times.append(time.perf_counter() - t)
    diag = np.linalg.norm(pts.max(0) - pts.min(0))
    err = np.linalg.norm(W @ np.asarray(cage.vertices) - pts, axis=1).max() / diag
    print(f"linear precision {err:.3e} of diag, min weight {W.min():.3e}", file=sys.stderr)
    print(json.dumps({"median_s": float(np.median(times))}))


main()
