"""Shared by the vision peers: crane loading, the 8-camera ring rig of the
Rust benches (crates/cagecap-vision/tests/common/mod.rs), and a vectorized
NumPy z-buffer rasterizer."""
import numpy as np


def load_obj(path):
    v, f = [], []
    with open(path) as fh:
        for line in fh:
            if line.startswith("v "):
                v.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("f "):
                idx = [int(t.split("/")[0]) - 1 for t in line.split()[1:]]
                for k in range(1, len(idx) - 1):
                    f.append([idx[0], idx[k], idx[k + 1]])
    return np.array(v), np.array(f, dtype=np.int64)


def look_at(eye, target, up, focal, w, h):
    fwd = target - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, up)
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    R = np.stack([right, down, fwd])
    t = -R @ eye
    K = np.array([[focal, 0, (w - 1) / 2], [0, focal, (h - 1) / 2], [0, 0, 1.0]])
    return K, R, t


def ring_rig(V, count=8, w=1600, h=1200):
    lo, hi = V.min(0), V.max(0)
    c = 0.5 * (lo + hi)
    H = hi[1] - lo[1]
    dist = 2.5 * H
    focal = 0.7 * h * dist / H
    cams = []
    for i in range(count):
        az = 2 * np.pi * i / count + 0.1
        el = np.radians(20.0) if i % 2 == 0 else 0.0
        eye = c + dist * np.array([np.cos(el) * np.cos(az), np.sin(el), np.cos(el) * np.sin(az)])
        cams.append(look_at(eye, c, np.array([0.0, 1.0, 0.0]), focal, w, h))
    return cams


def rasterize(V, F, cam, w, h):
    """Vectorized z-buffer: face id per pixel (-1 where empty), pixel
    centres at integer coordinates."""
    K, R, t = cam
    pc = V @ R.T + t
    z = pc[:, 2]
    uv = (pc @ K.T)[:, :2] / z[:, None]
    tri = uv[F]  # (m, 3, 2)
    tz = z[F]
    lo = np.ceil(tri.min(1)).astype(np.int64)
    hi = np.floor(tri.max(1)).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi[:, 0] = np.minimum(hi[:, 0], w - 1)
    hi[:, 1] = np.minimum(hi[:, 1], h - 1)
    nx = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0)
    ny = np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    cnt = nx * ny
    fid = np.repeat(np.arange(len(F)), cnt)
    start = np.repeat(np.cumsum(cnt) - cnt, cnt)
    local = np.arange(cnt.sum()) - start
    px = lo[fid, 0] + local % nx[fid]
    py = lo[fid, 1] + local // nx[fid]
    a, b, c = tri[fid, 0], tri[fid, 1], tri[fid, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    def edge(p, q):
        return ((q[:, 0] - p[:, 0]) * (py - p[:, 1]) - (q[:, 1] - p[:, 1]) * (px - p[:, 0])) / area
    w0, w1, w2 = edge(b, c), edge(c, a), edge(a, b)
    inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0) & (area != 0)
    iz = w0 / tz[fid, 0] + w1 / tz[fid, 1] + w2 / tz[fid, 2]
    pix = (py * w + px)[inside]
    depth = 1.0 / iz[inside]
    faces = fid[inside]
    order = np.lexsort((depth, pix))
    pix, faces = pix[order], faces[order]
    first = np.ones(len(pix), dtype=bool)
    first[1:] = pix[1:] != pix[:-1]
    out = np.full(w * h, -1, dtype=np.int64)
    out[pix[first]] = faces[first]
    return out


def carve_grid(V, res):
    """The peers' voxel grid over the mesh's padded bounding box: cubic cells
    of side `s` = longest extent / (res - 2), `dims` cells per axis (x, y, z)
    and the centre of cell (0, 0, 0) at `origin`."""
    lo, hi = V.min(0), V.max(0)
    s = (hi - lo).max() / (res - 2)
    dims = np.ceil((hi - lo) / s).astype(int) + 2
    return lo - 0.5 * s, s, dims


def inside_all(P, cams, masks, w, h):
    """True where a point projects inside every silhouette (nearest pixel,
    in front of the camera): the visual hull's membership test."""
    occ = np.ones(len(P), dtype=bool)
    for (K, R, t), m in zip(cams, masks):
        pc = P @ R.T + t
        u = np.floor(K[0, 0] * pc[:, 0] / pc[:, 2] + K[0, 2] + 0.5).astype(np.int64)
        v = np.floor(K[1, 1] * pc[:, 1] / pc[:, 2] + K[1, 2] + 0.5).astype(np.int64)
        ok = (u >= 0) & (u < w) & (v >= 0) & (v < h) & (pc[:, 2] > 0)
        hit = np.zeros(len(P), dtype=bool)
        hit[ok] = m[v[ok], u[ok]]
        occ &= hit
    return occ
