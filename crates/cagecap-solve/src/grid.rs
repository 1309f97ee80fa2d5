//! The 7-point finite-difference Laplacian of a voxel grid, the system of
//! harmonic coordinates (Joshi et al. 2007, "Harmonic coordinates for
//! character articulation", SIGGRAPH; Savoye 2014, §2.2): `−Δu = 0` on the
//! interior cells with Dirichlet values on the rest.

use crate::symmetric::SymmetricMatrix;
use crate::{Error, Result};

/// The interior nodes of a grid and their Laplacian.
#[derive(Debug, Clone)]
pub struct GridLaplacian {
    /// Grid size `[nx, ny, nz]`.
    pub dims: [usize; 3],
    /// Node `x + nx (y + ny z)` → unknown index, or `u32::MAX` off the interior.
    pub index: Vec<u32>,
    /// Unknown → node.
    pub nodes: Vec<usize>,
    /// `L_II`: 6 on the diagonal, −1 between interior face neighbours (the
    /// negated, unscaled 7-point Laplacian, symmetric positive definite when
    /// every connected interior region touches the boundary).
    pub matrix: SymmetricMatrix,
}

/// Builds [`GridLaplacian`] for the nodes with `interior[node] == true`
/// (grid order `x + nx (y + ny z)`). Nodes on the grid's outer layer must
/// not be interior (their neighbours would fall outside the grid).
pub fn grid_laplacian(dims: [usize; 3], interior: &[bool]) -> Result<GridLaplacian> {
    let [nx, ny, nz] = dims;
    if interior.len() != nx * ny * nz {
        return Err(Error::Invalid(format!(
            "mask has {} nodes, grid has {nx} × {ny} × {nz}",
            interior.len()
        )));
    }
    let mut index = vec![u32::MAX; interior.len()];
    let mut nodes = Vec::new();
    for (node, &inside) in interior.iter().enumerate() {
        if inside {
            let (x, y, z) = (node % nx, (node / nx) % ny, node / (nx * ny));
            if x == 0 || y == 0 || z == 0 || x + 1 == nx || y + 1 == ny || z + 1 == nz {
                return Err(Error::Invalid(format!(
                    "interior node ({x}, {y}, {z}) lies on the grid boundary"
                )));
            }
            index[node] = nodes.len() as u32;
            nodes.push(node);
        }
    }
    let strides = [1, nx, nx * ny];
    let mut offsets = Vec::with_capacity(nodes.len() + 1);
    offsets.push(0);
    let mut cols = Vec::with_capacity(nodes.len() * 7);
    let mut vals = Vec::with_capacity(nodes.len() * 7);
    for &node in &nodes {
        let mut row: [(usize, f64); 7] = [(usize::MAX, 0.0); 7];
        let mut len = 0;
        for s in strides.iter().rev() {
            let j = index[node - s];
            if j != u32::MAX {
                row[len] = (j as usize, -1.0);
                len += 1;
            }
        }
        row[len] = (index[node] as usize, 6.0);
        len += 1;
        for s in strides {
            let j = index[node + s];
            if j != u32::MAX {
                row[len] = (j as usize, -1.0);
                len += 1;
            }
        }
        for &(c, v) in &row[..len] {
            cols.push(c);
            vals.push(v);
        }
        offsets.push(cols.len());
    }
    let n = nodes.len();
    Ok(GridLaplacian {
        dims,
        index,
        nodes,
        matrix: SymmetricMatrix {
            n,
            offsets,
            cols,
            vals,
        },
    })
}
