//! Connectivity of a triangle mesh: unique edges, edge–face incidence,
//! one-rings, boundary, manifoldness, orientation, connected components,
//! Euler characteristic and genus.
//!
//! [`Topology::new`] makes one pass over the triangles and a counting sort of
//! the half-edges by their lower vertex (O(m) plus tiny per-vertex sorts), so
//! it costs about as much as reading the faces once. Everything else is
//! answered from the arrays it builds; fans (vertex manifoldness) and
//! connected components are computed on first use and cached.

use crate::TriMesh;
use std::sync::OnceLock;

/// The connectivity of a [`TriMesh`], built once by [`Topology::new`] and
/// shared by every frame of an animation (positions change, connectivity does
/// not).
///
/// Conventions:
/// - an **edge** is an unordered vertex pair stored as `[a, b]` with `a < b`;
///   edges are numbered in lexicographic order of `(a, b)`, so the numbering
///   depends only on the triangles;
/// - triangles with a repeated index (`[i, i, j]`) contribute no edge between
///   equal indices, but their distinct-vertex edges count as usual;
/// - `face_edges(f)[i]` is the edge opposite corner `i` of face `f` (libigl's
///   convention), i.e. joining corners `i+1` and `i+2` (mod 3).
#[derive(Debug, Clone)]
pub struct Topology {
    vertex_count: usize,
    triangles: Vec<[u32; 3]>,
    edges: Vec<[u32; 2]>,
    /// CSR over edges: faces incident to edge `e` are
    /// `edge_face_list[edge_face_offsets[e]..edge_face_offsets[e+1]]`, sorted.
    edge_face_offsets: Vec<u32>,
    edge_face_list: Vec<u32>,
    /// Parallel to `edge_face_list`: whether that face runs the edge as `a → b`.
    edge_face_forward: Vec<bool>,
    face_edges: Vec<[u32; 3]>,
    /// CSR one-rings: neighbours of `v` are
    /// `neighbor_list[neighbor_offsets[v]..neighbor_offsets[v+1]]`, ascending.
    neighbor_offsets: Vec<u32>,
    neighbor_list: Vec<u32>,
    /// Parallel to `neighbor_list`: the edge joining `v` and that neighbour.
    neighbor_edges: Vec<u32>,
    /// Whether each vertex is used by at least one face.
    referenced: Vec<bool>,
    /// Number of fans (face groups connected through edges at the vertex)
    /// around each vertex; 0 for a vertex no face uses. Computed on first use,
    /// so that Laplacians of a fresh mesh do not pay for it.
    fans: OnceLock<Vec<u32>>,
    /// Per-vertex component label and the number of components, on first use.
    components: OnceLock<(Vec<u32>, usize)>,
}

impl Topology {
    /// Builds the connectivity of `mesh` (positions are not looked at).
    pub fn new(mesh: &TriMesh) -> Topology {
        Topology::from_triangles(mesh.vertex_count(), mesh.triangles())
    }

    /// Builds the connectivity of `triangles` over `vertex_count` vertices.
    ///
    /// # Panics
    /// If an index is `>= vertex_count`; a [`TriMesh`] never has one, so
    /// prefer [`Topology::new`] for data that came from a user.
    pub fn from_triangles(vertex_count: usize, triangles: &[[u32; 3]]) -> Topology {
        let n = vertex_count;
        let m = triangles.len();
        assert!(
            triangles.iter().flatten().all(|&i| (i as usize) < n),
            "triangle index out of range"
        );
        // Half-edges (f, corner i): the side opposite corner i, from corner
        // i+1 to corner i+2. Bucket them by their lower vertex.
        let mut bucket_start = vec![0u32; n + 1];
        for t in triangles {
            for i in 0..3 {
                let (a, b) = (t[(i + 1) % 3], t[(i + 2) % 3]);
                if a != b {
                    bucket_start[a.min(b) as usize + 1] += 1;
                }
            }
        }
        for v in 0..n {
            bucket_start[v + 1] += bucket_start[v];
        }
        let half_count = bucket_start[n] as usize;
        // Each entry: (upper vertex, face, corner, forward).
        let mut half = vec![(0u32, 0u32, 0u8, false); half_count];
        let mut fill = bucket_start.clone();
        for (f, t) in triangles.iter().enumerate() {
            for i in 0..3 {
                let (a, b) = (t[(i + 1) % 3], t[(i + 2) % 3]);
                if a != b {
                    let lo = a.min(b) as usize;
                    half[fill[lo] as usize] = (a.max(b), f as u32, i as u8, a < b);
                    fill[lo] += 1;
                }
            }
        }
        drop(fill);

        let mut edges = Vec::with_capacity(half_count / 2 + 1);
        let mut edge_face_offsets = Vec::with_capacity(half_count / 2 + 2);
        let mut edge_face_list = Vec::with_capacity(half_count);
        let mut edge_face_forward = Vec::with_capacity(half_count);
        let mut face_edges = vec![[u32::MAX; 3]; m];
        edge_face_offsets.push(0u32);
        for lo in 0..n {
            let bucket = &mut half[bucket_start[lo] as usize..bucket_start[lo + 1] as usize];
            bucket.sort_unstable_by_key(|&(hi, f, i, _)| (hi, f, i));
            let mut k = 0;
            while k < bucket.len() {
                let hi = bucket[k].0;
                let e = edges.len() as u32;
                edges.push([lo as u32, hi]);
                while k < bucket.len() && bucket[k].0 == hi {
                    let (_, f, i, fwd) = bucket[k];
                    face_edges[f as usize][i as usize] = e;
                    // A face lists an edge twice only when it is degenerate
                    // in a way that repeats a side; keep each face once.
                    if edge_face_list.len() == *edge_face_offsets.last().unwrap() as usize
                        || *edge_face_list.last().unwrap() != f
                    {
                        edge_face_list.push(f);
                        edge_face_forward.push(fwd);
                    }
                    k += 1;
                }
                edge_face_offsets.push(edge_face_list.len() as u32);
            }
        }

        // One-rings from the sorted edge list: walking edges in (a, b) order,
        // every vertex first receives its lower neighbours in ascending order
        // (as the `b` of edges (a, b)), then its upper ones (as their `a`).
        let mut degree = vec![0u32; n + 1];
        for &[a, b] in &edges {
            degree[a as usize + 1] += 1;
            degree[b as usize + 1] += 1;
        }
        for v in 0..n {
            degree[v + 1] += degree[v];
        }
        let neighbor_offsets = degree;
        let mut fill = neighbor_offsets.clone();
        let mut neighbor_list = vec![0u32; 2 * edges.len()];
        let mut neighbor_edges = vec![0u32; 2 * edges.len()];
        for (e, &[a, b]) in edges.iter().enumerate() {
            let s = &mut fill[b as usize];
            neighbor_list[*s as usize] = a;
            neighbor_edges[*s as usize] = e as u32;
            *s += 1;
        }
        for (e, &[a, b]) in edges.iter().enumerate() {
            let s = &mut fill[a as usize];
            neighbor_list[*s as usize] = b;
            neighbor_edges[*s as usize] = e as u32;
            *s += 1;
        }

        let mut referenced = vec![false; n];
        for t in triangles {
            for &i in t {
                referenced[i as usize] = true;
            }
        }

        Topology {
            vertex_count: n,
            triangles: triangles.to_vec(),
            edges,
            edge_face_offsets,
            edge_face_list,
            edge_face_forward,
            face_edges,
            neighbor_offsets,
            neighbor_list,
            neighbor_edges,
            referenced,
            fans: OnceLock::new(),
            components: OnceLock::new(),
        }
    }

    fn compute_fans(&self) -> Vec<u32> {
        let (triangles, edges) = (&self.triangles[..], &self.edges[..]);
        let (edge_face_offsets, edge_face_list) = (&self.edge_face_offsets, &self.edge_face_list);
        let (n, m) = (self.vertex_count, triangles.len());
        // Fans: union the corners of faces that share an edge, at both of the
        // edge's endpoints; a vertex is a single fan when all its corners end
        // up in one set.
        let mut corners = DisjointSets::new(3 * m);
        let corner_of = |f: u32, v: u32| -> usize {
            let t = triangles[f as usize];
            3 * f as usize + t.iter().position(|&x| x == v).unwrap()
        };
        for (e, &[a, b]) in edges.iter().enumerate() {
            let faces =
                &edge_face_list[edge_face_offsets[e] as usize..edge_face_offsets[e + 1] as usize];
            for w in faces.windows(2) {
                for v in [a, b] {
                    corners.union(corner_of(w[0], v), corner_of(w[1], v));
                }
            }
        }
        let mut fans = vec![0u32; n];
        for (f, t) in triangles.iter().enumerate() {
            for (i, &v) in t.iter().enumerate() {
                let c = 3 * f + i;
                // Count a corner only as its set's root, and only the first
                // corner of a vertex repeated within one face.
                if t[..i].contains(&v) {
                    continue;
                }
                if corners.find(c) == c {
                    fans[v as usize] += 1;
                }
            }
        }
        // A root corner may belong to a face where the vertex appears twice
        // (then the root is its first occurrence, counted above), so `fans`
        // counts the distinct sets.

        fans
    }

    fn compute_components(&self) -> (Vec<u32>, usize) {
        let (n, edges) = (self.vertex_count, &self.edges[..]);
        let mut vertex_sets = DisjointSets::new(n);
        for &[a, b] in edges {
            vertex_sets.union(a as usize, b as usize);
        }
        let mut label = vec![u32::MAX; n];
        let mut components = vec![0u32; n];
        let mut component_count = 0usize;
        for v in 0..n {
            let r = vertex_sets.find(v);
            if label[r] == u32::MAX {
                label[r] = component_count as u32;
                component_count += 1;
            }
            components[v] = label[r];
        }

        (components, component_count)
    }

    /// Number of vertices (referenced or not).
    pub fn vertex_count(&self) -> usize {
        self.vertex_count
    }

    /// Number of faces.
    pub fn face_count(&self) -> usize {
        self.triangles.len()
    }

    /// The triangles this topology was built from.
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// Unique undirected edges `[a, b]` with `a < b`, in lexicographic order.
    pub fn edges(&self) -> &[[u32; 2]] {
        &self.edges
    }

    /// Number of unique edges.
    pub fn edge_count(&self) -> usize {
        self.edges.len()
    }

    /// Faces incident to edge `e`, ascending.
    pub fn edge_faces(&self, e: usize) -> &[u32] {
        &self.edge_face_list
            [self.edge_face_offsets[e] as usize..self.edge_face_offsets[e + 1] as usize]
    }

    /// Number of faces incident to each edge.
    pub fn edge_face_counts(&self) -> Vec<u32> {
        self.edge_face_offsets
            .windows(2)
            .map(|w| w[1] - w[0])
            .collect()
    }

    /// For face `f`, the edge opposite each corner: `face_edges(f)[i]` joins
    /// corners `i+1` and `i+2` (mod 3). `u32::MAX` where those two corners are
    /// the same vertex (a degenerate face).
    pub fn face_edges(&self, f: usize) -> [u32; 3] {
        self.face_edges[f]
    }

    /// The one-ring of vertex `v`: its neighbours through an edge, ascending.
    pub fn vertex_neighbors(&self, v: usize) -> &[u32] {
        &self.neighbor_list
            [self.neighbor_offsets[v] as usize..self.neighbor_offsets[v + 1] as usize]
    }

    /// The edges joining `v` to each of [`vertex_neighbors(v)`](Self::vertex_neighbors), in the same order.
    pub fn vertex_neighbor_edges(&self, v: usize) -> &[u32] {
        &self.neighbor_edges
            [self.neighbor_offsets[v] as usize..self.neighbor_offsets[v + 1] as usize]
    }

    /// The one-rings as CSR arrays `(offsets, neighbours)`: the neighbours of
    /// `v` are `neighbours[offsets[v]..offsets[v + 1]]`, ascending.
    pub fn neighbor_csr(&self) -> (&[u32], &[u32]) {
        (&self.neighbor_offsets, &self.neighbor_list)
    }

    /// Number of neighbours of `v` (its valence).
    pub fn degree(&self, v: usize) -> usize {
        (self.neighbor_offsets[v + 1] - self.neighbor_offsets[v]) as usize
    }

    /// Edges used by exactly one face, as indices into [`edges`](Self::edges).
    pub fn boundary_edges(&self) -> Vec<usize> {
        self.edge_face_offsets
            .windows(2)
            .enumerate()
            .filter(|(_, w)| w[1] - w[0] == 1)
            .map(|(e, _)| e)
            .collect()
    }

    /// Whether each vertex is used by at least one face.
    pub fn referenced_vertices(&self) -> &[bool] {
        &self.referenced
    }

    /// Closed (watertight): there is at least one face and every edge is
    /// shared by exactly two faces — trimesh's `is_watertight`.
    pub fn is_closed(&self) -> bool {
        !self.triangles.is_empty() && self.edge_face_offsets.windows(2).all(|w| w[1] - w[0] == 2)
    }

    /// Every edge is used by at most two faces.
    pub fn is_edge_manifold(&self) -> bool {
        self.edge_face_offsets.windows(2).all(|w| w[1] - w[0] <= 2)
    }

    /// Consistently oriented: the mesh is edge-manifold and the two faces of
    /// every interior edge run it in opposite directions (trimesh's
    /// `is_winding_consistent`).
    pub fn is_oriented(&self) -> bool {
        self.is_edge_manifold()
            && self.edge_face_offsets.windows(2).all(|w| {
                let (s, t) = (w[0] as usize, w[1] as usize);
                t - s != 2 || self.edge_face_forward[s] != self.edge_face_forward[s + 1]
            })
    }

    /// Number of fans around each vertex: groups of its incident faces
    /// connected through edges at that vertex; 0 for a vertex no face uses.
    pub fn vertex_fan_counts(&self) -> &[u32] {
        self.fans.get_or_init(|| self.compute_fans())
    }

    /// Every vertex used by a face has its incident faces in one fan (they
    /// are connected to each other through edges at that vertex): no two
    /// cones meet at a vertex. Edge manifoldness is a separate condition,
    /// see [`is_manifold`](Self::is_manifold).
    pub fn is_vertex_manifold(&self) -> bool {
        self.vertex_fan_counts().iter().all(|&c| c <= 1)
    }

    /// Both [`is_edge_manifold`](Self::is_edge_manifold) and
    /// [`is_vertex_manifold`](Self::is_vertex_manifold): every vertex has a
    /// disk or half-disk neighbourhood.
    pub fn is_manifold(&self) -> bool {
        self.is_edge_manifold() && self.is_vertex_manifold()
    }

    /// Per-vertex connected-component label, `0..component_count()`, numbered
    /// in order of each component's lowest vertex. Vertices are connected
    /// through edges; a vertex no face uses is a component of its own. This is
    /// trimesh's `body_count` / `vertices_component_label` convention.
    pub fn components(&self) -> &[u32] {
        &self.components.get_or_init(|| self.compute_components()).0
    }

    /// Number of connected components (see [`components`](Self::components)).
    pub fn component_count(&self) -> usize {
        self.components.get_or_init(|| self.compute_components()).1
    }

    /// Number of components that contain at least one face.
    pub fn face_component_count(&self) -> usize {
        let mut seen = vec![false; self.component_count()];
        for (v, &c) in self.components().iter().enumerate() {
            if self.referenced[v] {
                seen[c as usize] = true;
            }
        }
        seen.iter().filter(|&&s| s).count()
    }

    /// Euler characteristic χ = V − E + F, with V the vertices used by a face
    /// (trimesh's `euler_number`).
    pub fn euler_characteristic(&self) -> i64 {
        let v = self.referenced.iter().filter(|&&r| r).count() as i64;
        v - self.edges.len() as i64 + self.triangles.len() as i64
    }

    /// Total genus of a closed, manifold, consistently oriented mesh: each
    /// component i is a closed orientable surface with χ_i = 2 − 2g_i, so
    /// Σ g_i = (2c − χ) / 2 with c the number of components that have faces.
    /// `None` when the mesh is open, non-manifold or not oriented (the
    /// orientable genus is then undefined).
    pub fn genus(&self) -> Option<i64> {
        if !(self.is_closed() && self.is_manifold() && self.is_oriented()) {
            return None;
        }
        let twice = 2 * self.face_component_count() as i64 - self.euler_characteristic();
        (twice >= 0 && twice % 2 == 0).then_some(twice / 2)
    }
}

/// Union–find with path halving and union by size.
struct DisjointSets {
    parent: Vec<u32>,
    size: Vec<u32>,
}

impl DisjointSets {
    fn new(n: usize) -> Self {
        DisjointSets {
            parent: (0..n as u32).collect(),
            size: vec![1; n],
        }
    }

    fn find(&mut self, mut x: usize) -> usize {
        while self.parent[x] as usize != x {
            let p = self.parent[x] as usize;
            self.parent[x] = self.parent[p];
            x = self.parent[x] as usize;
        }
        x
    }

    fn union(&mut self, a: usize, b: usize) {
        let (mut a, mut b) = (self.find(a), self.find(b));
        if a == b {
            return;
        }
        if self.size[a] < self.size[b] {
            std::mem::swap(&mut a, &mut b);
        }
        self.parent[b] = a as u32;
        self.size[a] += self.size[b];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tetrahedron() {
        let t = Topology::from_triangles(4, &[[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]);
        assert_eq!(t.edges(), &[[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]);
        assert!(t.is_closed() && t.is_manifold() && t.is_oriented());
        assert_eq!(t.euler_characteristic(), 2);
        assert_eq!(t.genus(), Some(0));
        assert_eq!(t.vertex_neighbors(2), &[0, 1, 3]);
        for e in 0..t.edge_count() {
            assert_eq!(t.edge_faces(e).len(), 2);
        }
        let fe = t.face_edges(0); // face [0,2,1]: opposite 0 is {2,1}
        assert_eq!(t.edges()[fe[0] as usize], [1, 2]);
        assert_eq!(t.edges()[fe[1] as usize], [0, 1]);
        assert_eq!(t.edges()[fe[2] as usize], [0, 2]);
    }

    #[test]
    fn bowtie_is_not_vertex_manifold() {
        // Two triangles touching at vertex 0 only.
        let t = Topology::from_triangles(5, &[[0, 1, 2], [0, 3, 4]]);
        assert!(t.is_edge_manifold());
        assert!(!t.is_vertex_manifold());
        assert_eq!(t.vertex_fan_counts()[0], 2);
        assert_eq!(t.component_count(), 1);
        assert_eq!(t.boundary_edges().len(), 6);
        assert_eq!(t.genus(), None);
    }

    #[test]
    fn flipped_face_is_not_oriented_and_isolated_vertex_is_a_component() {
        let t = Topology::from_triangles(5, &[[0, 1, 2], [1, 2, 3]]);
        assert!(!t.is_oriented());
        assert!(t.is_manifold());
        assert_eq!(t.component_count(), 2);
        assert_eq!(t.components(), &[0, 0, 0, 0, 1]);
        assert_eq!(t.euler_characteristic(), 4 - 5 + 2);
    }

    #[test]
    fn three_faces_on_an_edge() {
        let t = Topology::from_triangles(5, &[[0, 1, 2], [1, 0, 3], [0, 1, 4]]);
        assert!(!t.is_edge_manifold());
        assert!(!t.is_closed());
        assert_eq!(t.edge_faces(0), &[0, 1, 2]);
    }
}
