//! Generated closed test shapes, as plain arrays (positions, triangles) so
//! every crate's tests can build its own `TriMesh` from them (the testkit
//! depends on no cagecap crate).

use std::collections::HashMap;
use std::f64::consts::TAU;

/// A triangle mesh as plain arrays.
pub type Shape = (Vec<[f64; 3]>, Vec<[u32; 3]>);

const ICOSAHEDRON_FACES: [[u32; 3]; 20] = [
    [0, 11, 5],
    [0, 5, 1],
    [0, 1, 7],
    [0, 7, 10],
    [0, 10, 11],
    [1, 5, 9],
    [5, 11, 4],
    [11, 10, 2],
    [10, 7, 6],
    [7, 1, 8],
    [3, 9, 4],
    [3, 4, 2],
    [3, 2, 6],
    [3, 6, 8],
    [3, 8, 9],
    [4, 9, 5],
    [2, 4, 11],
    [6, 2, 10],
    [8, 6, 7],
    [9, 8, 1],
];

/// The regular icosahedron with circumradius `r`, outward oriented
/// (12 vertices, 20 faces).
pub fn icosahedron(r: f64) -> Shape {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let s = r / (1.0 + t * t).sqrt();
    let v = [
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ]
    .iter()
    .map(|p: &[f64; 3]| p.map(|c| c * s))
    .collect();
    (v, ICOSAHEDRON_FACES.to_vec())
}

/// Icosphere of radius `r`: the icosahedron midpoint-subdivided `levels`
/// times (each triangle into four), vertices projected to the sphere.
/// Outward oriented, closed, genus 0; `10·4^levels + 2` vertices.
pub fn icosphere(levels: usize, r: f64) -> Shape {
    let (mut p, mut f) = icosahedron(1.0);
    for _ in 0..levels {
        let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
        let mut next = Vec::with_capacity(f.len() * 4);
        for &[a, b, c] in &f {
            let mut m = |i: u32, j: u32| {
                *mid.entry((i.min(j), i.max(j))).or_insert_with(|| {
                    let (x, y) = (p[i as usize], p[j as usize]);
                    p.push([0, 1, 2].map(|k| 0.5 * (x[k] + y[k])));
                    (p.len() - 1) as u32
                })
            };
            let (ab, bc, ca) = (m(a, b), m(b, c), m(c, a));
            next.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        f = next;
    }
    for q in &mut p {
        let l = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
        *q = q.map(|c| c * r / l);
    }
    (p, f)
}

/// Torus around the z axis: a tube of radius `small` around a circle of
/// radius `big`, `nu × nv` quads split in two. Outward oriented, closed,
/// genus 1.
pub fn torus(big: f64, small: f64, nu: u32, nv: u32) -> Shape {
    let mut p = Vec::with_capacity((nu * nv) as usize);
    for i in 0..nu {
        let u = i as f64 / nu as f64 * TAU;
        for j in 0..nv {
            let v = j as f64 / nv as f64 * TAU;
            let r = big + small * v.cos();
            p.push([r * u.cos(), r * u.sin(), small * v.sin()]);
        }
    }
    let id = |i: u32, j: u32| (i % nu) * nv + (j % nv);
    let mut f = Vec::with_capacity((2 * nu * nv) as usize);
    for i in 0..nu {
        for j in 0..nv {
            let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
            f.push([a, b, c]);
            f.push([a, c, d]);
        }
    }
    (p, f)
}

/// Unit latitude–longitude sphere around `center`: `n + 1` rings of `2n`
/// vertices from pole to pole (the poles repeated, so the polar triangles
/// are degenerate slivers — a test of robustness, not a closed manifold).
pub fn uv_sphere(n: usize, center: [f64; 3]) -> Shape {
    let mut p = Vec::with_capacity((n + 1) * 2 * n);
    for i in 0..=n {
        let th = std::f64::consts::PI * i as f64 / n as f64;
        for j in 0..2 * n {
            let ph = std::f64::consts::PI * j as f64 / n as f64;
            p.push([
                center[0] + th.sin() * ph.cos(),
                center[1] + th.cos(),
                center[2] + th.sin() * ph.sin(),
            ]);
        }
    }
    let m = 2 * n;
    let mut t = Vec::with_capacity(2 * n * m);
    for i in 0..n {
        for j in 0..m {
            let a = (i * m + j) as u32;
            let b = (i * m + (j + 1) % m) as u32;
            let c = ((i + 1) * m + j) as u32;
            let d = ((i + 1) * m + (j + 1) % m) as u32;
            t.push([a, c, b]);
            t.push([b, c, d]);
        }
    }
    (p, t)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every undirected edge is used once in each direction: closed and
    /// consistently oriented.
    fn closed_oriented(f: &[[u32; 3]]) -> bool {
        let mut directed: HashMap<(u32, u32), usize> = HashMap::new();
        for t in f {
            for k in 0..3 {
                *directed.entry((t[k], t[(k + 1) % 3])).or_default() += 1;
            }
        }
        directed
            .iter()
            .all(|(&(a, b), &n)| n == 1 && directed.get(&(b, a)) == Some(&1))
    }

    fn signed_volume((p, f): &Shape) -> f64 {
        f.iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| p[i as usize]);
                (a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
                    + a[2] * (b[0] * c[1] - b[1] * c[0]))
                    / 6.0
            })
            .sum()
    }

    #[test]
    fn shapes_are_closed_outward_with_the_right_counts() {
        let s = icosphere(3, 2.0);
        assert_eq!(s.0.len(), 10 * 64 + 2);
        assert!(closed_oriented(&s.1));
        let sphere = 4.0 / 3.0 * std::f64::consts::PI * 8.0;
        let v = signed_volume(&s);
        assert!(v > 0.95 * sphere && v < sphere, "{v}");
        let t = torus(2.0, 0.5, 48, 24);
        assert!(closed_oriented(&t.1));
        let exact = 2.0 * std::f64::consts::PI.powi(2) * 2.0 * 0.25;
        assert!((signed_volume(&t) - exact).abs() < 0.02 * exact);
        let i = icosahedron(1.0);
        assert!(
            i.0.iter()
                .all(|q| ((q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt() - 1.0).abs() < 1e-12)
        );
        assert!(signed_volume(&i) > 0.0);
    }
}

/// The L-shaped prism `([0,2]² minus (1,2]²) × [0,1]` (12 vertices, 20
/// faces), outward oriented: a small non-convex cage whose inner walls lie
/// on the planes `x = 1`, `y = 1`.
pub fn l_prism() -> Shape {
    let outline = [
        [0.0, 0.0],
        [2.0, 0.0],
        [2.0, 1.0],
        [1.0, 1.0],
        [1.0, 2.0],
        [0.0, 2.0],
    ];
    let mut p = Vec::new();
    for z in [0.0, 1.0] {
        for o in outline {
            p.push([o[0], o[1], z]);
        }
    }
    let mut f: Vec<[u32; 3]> = Vec::new();
    // Caps: the L split into four triangles fanned from corner 0; the
    // bottom one reversed to face −z.
    for t in [[0u32, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 5]] {
        f.push([t[0], t[2], t[1]]);
        f.push([t[0] + 6, t[1] + 6, t[2] + 6]);
    }
    for a in 0..6u32 {
        let b = (a + 1) % 6;
        f.push([a, b, b + 6]);
        f.push([a, b + 6, a + 6]);
    }
    (p, f)
}
