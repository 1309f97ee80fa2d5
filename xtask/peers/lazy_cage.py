"""Peer of `autocage/crane141`: libigl's `lazy_cage` (gptoolbox's
`lazy_cage.m`, after Sellán et al. 2018, "Breaking Good: Fracture Modes for
Realtime Destruction"), re-implemented from the primitives of libigl's
Python bindings 2.6.3, which have no `lazy_cage` of their own.

The algorithm, as in lazy_cage.m: bisect the offset b in [0, |max V - min V|/2]
for 10 iterations; at each b
  1. extract the b-level set of the unsigned distance to the input
     (`igl.offset_surface`, grid of ceil(3.17·sqrt(m)) cells on the longest
     side, m the face budget), keeping only its outer shells (components of
     positive volume, lazy_cage's 'Solid' default);
  2. if it intersects the input, b is too small (lower bound = b);
  3. decimate it to m faces (`igl.qslim`, lazy_cage's default method);
  4. accept (upper bound = b, keep the cage) if the decimated cage encloses
     every input vertex (`igl.fast_winding_number` > 1/2) and intersects no
     input triangle (`igl.tri_tri_intersection_test_3d` on the face pairs a
     box and plane-side test cannot separate), else lower bound = b.
lazy_cage.m ends each accepted step with a self-union (`mesh_boolean`) to
remove the decimated cage's self-intersections; the bindings have no mesh
boolean, so the decimation runs with `block_intersections=True` instead,
and the result's self-intersections are counted and reported.

m = 2·N − 4 faces for a target of N vertices (a closed genus-0 cage).
Usage: lazy_cage.py <mesh.obj> [N=141]. Prints the cage's vertices, faces,
encloses_all, self_intersections and offset, then {"median_s": ...} over
repeated runs (mesh loading excluded).
"""
import json
import math
import sys
import time

import igl
import numpy as np

from _ring import load_obj
from scipy.spatial import cKDTree


def plane_separated(A, B):
    """Per pair: every corner of triangle B strictly on one side of the plane
    of triangle A (A, B: P×3×3)."""
    n = np.cross(A[:, 1] - A[:, 0], A[:, 2] - A[:, 0])
    d = np.einsum("pi,pki->pk", n, B - A[:, None, 0])
    scale = np.linalg.norm(n, axis=1) * np.abs(B - A[:, None, 0]).max(axis=(1, 2))
    eps = 1e-12 * scale[:, None]
    return (d > eps).all(axis=1) | (d < -eps).all(axis=1)


def candidate_pairs(V1, F1, V2, F2, exclude_shared=False):
    """Face pairs (i in F1, j in F2) whose bounding spheres (centroid,
    farthest corner) and boxes overlap and that no plane of either
    separates; with exclude_shared (F1 is F2) only i < j sharing no vertex.
    Broad phase by a k-d tree over F2's centroids."""
    T1, T2 = V1[F1], V2[F2]
    c1, c2 = T1.mean(axis=1), T2.mean(axis=1)
    r1 = np.linalg.norm(T1 - c1[:, None], axis=2).max(axis=1)
    r2 = np.linalg.norm(T2 - c2[:, None], axis=2).max(axis=1)
    near = cKDTree(c2).query_ball_point(c1, r1 + r2.max())
    I = np.repeat(np.arange(len(F1)), [len(n) for n in near]).astype(np.int64)
    J = np.fromiter((j for n in near for j in n), dtype=np.int64, count=len(I))
    keep = np.linalg.norm(c1[I] - c2[J], axis=1) <= r1[I] + r2[J]
    if exclude_shared:
        keep &= J > I
        keep &= ~(F1[I][:, :, None] == F2[J][:, None, :]).any(axis=(1, 2))
    I, J = I[keep], J[keep]
    A, B = T1[I], T2[J]
    keep = (A.min(axis=1) <= B.max(axis=1)).all(axis=1) & (B.min(axis=1) <= A.max(axis=1)).all(axis=1)
    I, J, A, B = I[keep], J[keep], A[keep], B[keep]
    keep = ~(plane_separated(A, B) | plane_separated(B, A))
    return I[keep], J[keep]


def intersecting_pairs(V1, F1, V2, F2, exclude_shared=False, first_only=False):
    I, J = candidate_pairs(V1, F1, V2, F2, exclude_shared)
    hits = 0
    for i, j in zip(I, J):
        a, b = V1[F1[i]], V2[F2[j]]
        hit, _coplanar, _s, _t = igl.tri_tri_intersection_test_3d(
            a[0:1], a[1:2], a[2:3], b[0:1], b[1:2], b[2:3])
        if hit:
            hits += 1
            if first_only:
                return hits
    return hits


def outer_shells(V, F):
    """Faces of the components with positive signed volume."""
    if len(F) == 0:
        return V, F
    _count, comp = igl.facet_components(F)
    T = V[F]
    vol6 = np.einsum("fi,fi->f", T[:, 0], np.cross(T[:, 1], T[:, 2]))
    per = np.bincount(comp, weights=vol6)
    F = F[per[comp] > 0]
    used = np.unique(F)
    remap = np.full(len(V), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return V[used], remap[F]


def lazy_cage(V, F, n_vertices, max_iter=10):
    m = 2 * n_vertices - 4
    gs = math.ceil(math.sqrt(m) * 3.17)
    bounds = [0.0, float(np.linalg.norm(V.max(axis=0) - V.min(axis=0))) / 2]
    best = None
    for _ in range(max_iter):
        b = 0.5 * (bounds[0] + bounds[1])
        SV, SF, _gv, _side, _so = igl.offset_surface(
            V, F, b, gs, igl.SIGNED_DISTANCE_TYPE_UNSIGNED)
        SV, SF = outer_shells(SV, SF)
        if len(SF) == 0 or intersecting_pairs(SV, SF, V, F, first_only=True):
            bounds[0] = b
            continue
        ok, U, G, _J, _I = qslim(SV, SF, m)
        enclosed = len(G) > 0 and bool(
            (igl.fast_winding_number(U, G, V) > 0.5).all())
        if not enclosed or intersecting_pairs(U, G, V, F, first_only=True):
            bounds[0] = b
            continue
        bounds[1] = b
        best = (U, G, b)
    return best


def qslim(V, F, m):
    out = igl.qslim(np.asfortranarray(V), np.asfortranarray(F.astype(np.int32)), m, True)
    if len(out) == 5:
        return out
    U, G, J, I = out
    return len(G) <= m, U, G, J, I


def main():
    V, F = load_obj(sys.argv[1])
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 141
    times = []
    for _ in range(3):
        t = time.perf_counter()
        best = lazy_cage(V, F, n)
        times.append(time.perf_counter() - t)
    if best is None:
        print(json.dumps({"vertices": 0, "faces": 0, "encloses_all": False,
                          "self_intersections": None, "offset": None}))
    else:
        U, G, b = best
        enc = bool((igl.fast_winding_number(U, G, V) > 0.5).all())
        selfx = intersecting_pairs(U, G, U, G, exclude_shared=True)
        diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
        print(json.dumps({"vertices": int(len(U)), "faces": int(len(G)),
                          "encloses_all": enc, "self_intersections": int(selfx),
                          "offset_over_diag": b / diag}))
    print(json.dumps({"median_s": float(np.median(times))}))


if __name__ == "__main__":
    main()
