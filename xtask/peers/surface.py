"""Peer of `cargo bench -p cagecap-vision --bench carve -- carve/surface_256`:
polygonization plus silhouette-aware smoothing of the crane frame 0 visual
hull from the 8-camera ring at 1600x1200, in vectorized NumPy / SciPy.
Carving (as in carve.py) and the masks are not timed. Timed: the boundary
faces of the occupied voxels as triangle pairs ("cuberille", vertices at
voxel corners, merged by np.unique), then 2 rounds of two umbrella
Laplacian steps (lambda = 0.5, sparse adjacency) and a projection of every
vertex along its area-weighted normal onto the silhouette cones: the
nearest of the offsets 1/16, 1/8, 1/4, 1/2, 1, 3/2, 2 voxels where "inside
every silhouette" changes brackets the change, bisection narrows it to
1/32 voxel (all vertices at once, view by view). The same steps as ours,
on a different (voxel-face) surface: NumPy has no marching cubes without
scikit-image. Usage: surface.py <mesh.obj> [resolution]."""
import json, os, sys, time
import numpy as np
import scipy.sparse as sp
sys.path.insert(0, os.path.dirname(__file__))
from _ring import carve_grid, inside_all, load_obj, ring_rig, rasterize

V, F = load_obj(sys.argv[1])
res = int(sys.argv[2]) if len(sys.argv) > 2 else 256
W, H = 1600, 1200
cams = ring_rig(V)
masks = [(rasterize(V, F, c, W, H) >= 0).reshape(H, W) for c in cams]
origin, s, dims = carve_grid(V, res)


def inside(P):
    return inside_all(P, cams, masks, W, H)


gx, gy, gz = [origin[a] + s * np.arange(dims[a]) for a in range(3)]
Z, Y, X = np.meshgrid(gz, gy, gx, indexing="ij")
occ = inside(np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)).reshape(dims[2], dims[1], dims[0])
occ[0], occ[-1], occ[:, 0], occ[:, -1], occ[:, :, 0], occ[:, :, -1] = [False] * 6


def polygonize(occ):
    nz, ny, nx = occ.shape
    cy, cx = ny + 1, nx + 1
    corner = lambda k, j, i: (k * cy + j) * cx + i
    quads = []
    for axis in range(3):
        a = np.moveaxis(occ, axis, 0)
        d = a[1:] != a[:-1]
        out = a[:-1][d]  # the lower voxel is the inside one: face points up the axis
        idx = np.argwhere(d)
        l = idx[:, 0] + 1  # face plane index along the axis
        u, w = idx[:, 1], idx[:, 2]
        q = np.stack([[l, u, w], [l, u + 1, w], [l, u + 1, w + 1], [l, u, w + 1]])  # (4, 3, m)
        # (3, 4, m): coordinates in the moved frame, then back to (k, j, i).
        kji = np.moveaxis(q, 1, 0)[[[0, 1, 2], [1, 0, 2], [1, 2, 0]][axis]]
        c = corner(*kji)  # (4, m)
        c = np.where(out[None, :] ^ (axis != 1), c, c[::-1])
        quads.append(c.T)
    quads = np.concatenate(quads)
    tris = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    used, tris = np.unique(tris, return_inverse=True)
    tris = tris.reshape(-1, 3)
    i = used % cx
    j = (used // cx) % cy
    k = used // (cx * cy)
    P = origin - 0.5 * s + s * np.stack([i, j, k], axis=1)
    return P, tris


def smooth(P, T, rounds=2, lam=0.5):
    n = len(P)
    e = np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]])
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    A = ((A + A.T) > 0).astype(np.float64)
    deg = np.asarray(A.sum(1)).ravel()
    inc = sp.csr_matrix((np.ones(3 * len(T)), (T.ravel(), np.repeat(np.arange(len(T)), 3))), shape=(n, len(T)))
    brackets = np.array([0.0625, 0.125, 0.25, 0.5, 1.0, 1.5, 2.0]) * s
    for _ in range(rounds):
        for _ in range(2):
            P = P + lam * ((A @ P) / deg[:, None] - P)
        fn = np.cross(P[T[:, 1]] - P[T[:, 0]], P[T[:, 2]] - P[T[:, 0]])
        N = inc @ fn
        N /= np.maximum(np.linalg.norm(N, axis=1), 1e-300)[:, None]
        s0 = inside(P)
        d = np.where(s0, 1.0, -1.0)
        a = np.zeros(n)
        b = np.full(n, np.nan)
        todo = np.arange(n)
        for f in brackets:
            x = P[todo] + (d[todo] * f)[:, None] * N[todo]
            ch = inside(x) != s0[todo]
            b[todo[ch]] = d[todo[ch]] * f
            a[todo[~ch]] = d[todo[~ch]] * f
            todo = todo[~ch]
        found = np.flatnonzero(~np.isnan(b))
        a, b = a[found], b[found]
        while True:
            go = np.abs(b - a) > s / 32
            if not go.any():
                break
            m = 0.5 * (a + b)
            x = P[found[go]] + m[go][:, None] * N[found[go]]
            same = inside(x) == s0[found[go]]
            a[np.flatnonzero(go)[same]] = m[go][same]
            b[np.flatnonzero(go)[~same]] = m[go][~same]
        P[found] += (0.5 * (a + b))[:, None] * N[found]
    return P


times = []
for _ in range(3):
    t0 = time.perf_counter()
    P, T = polygonize(occ)
    P = smooth(P, T)
    times.append(time.perf_counter() - t0)
print(f"{res}: {len(P)} vertices, {len(T)} triangles", file=sys.stderr)
print(json.dumps({"median_s": float(np.median(times))}))
