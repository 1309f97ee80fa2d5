//! Against SciPy (`scipy.sparse.linalg.spsolve`, `lsqr`) on the same matrices.
mod common;

use cagecap_solve::grid::grid_laplacian;
use cagecap_solve::{Factorization, Method, SparseCholesky};
use cagecap_testkit::json;
use common::{random_problem, rel_diff};

#[test]
fn spsolve_agrees_on_a_grid_laplacian() {
    let Some(oracle) = cagecap_testkit::oracle() else {
        return;
    };
    let s = 14;
    let mask: Vec<bool> = (0..s * s * s)
        .map(|i| {
            let (x, y, z) = (i % s, (i / s) % s, i / (s * s));
            (1..s - 1).contains(&x)
                && (1..s - 1).contains(&y)
                && (1..s - 1).contains(&z)
                && !(x > 7 && y > 7)
        })
        .collect();
    let g = grid_laplacian([s, s, s], &mask).unwrap();
    let a = &g.matrix;
    let r = 3;
    let b: Vec<f64> = (0..a.n * r)
        .map(|i| ((i * 7919) % 101) as f64 / 50.0 - 1.0)
        .collect();
    let mut x = b.clone();
    SparseCholesky::factorize(a)
        .unwrap()
        .solve_columns_in_place(&mut x, r)
        .unwrap();
    let out = oracle.run(
        "import scipy.sparse as sp, scipy.sparse.linalg as sl\n\
         n = data['n']\n\
         A = sp.csr_matrix((data['vals'], data['cols'], data['offsets']), shape=(n, n))\n\
         B = np.array(data['b']).reshape(data['r'], n).T\n\
         out(sl.spsolve(A.tocsc(), B).T.ravel())",
        &json!({"n": a.n, "offsets": a.offsets, "cols": a.cols, "vals": a.vals, "b": b, "r": r}),
    );
    let theirs: Vec<f64> = serde_json::from_value(out).unwrap();
    assert!(rel_diff(&x, &theirs) < 1e-10, "{}", rel_diff(&x, &theirs));
}

#[test]
fn lsqr_agrees_on_a_stacked_problem() {
    let Some(oracle) = cagecap_testkit::oracle() else {
        return;
    };
    let p = random_problem(77, 60, 120, 4, 3, 0);
    let x = Factorization::new(&p, Method::Sparse)
        .unwrap()
        .solve(&p)
        .unwrap();
    // Stack Γ^½A and Γ^½B as one CSR matrix for SciPy.
    let (mut offsets, mut cols, mut vals, mut rhs) =
        (vec![0usize], Vec::new(), Vec::new(), Vec::new());
    for e in &p.energies {
        for k in 0..e.rows.nrows() {
            let s = e.row_weight(k).sqrt();
            let (cs, vs) = e.rows.row(k);
            cols.extend(cs.iter().map(|&c| c as usize));
            vals.extend(vs.iter().map(|v| v * s));
            offsets.push(cols.len());
            rhs.extend(e.rhs[k * 3..k * 3 + 3].iter().map(|v| v * s));
        }
    }
    let out = oracle.run(
        "import scipy.sparse as sp, scipy.sparse.linalg as sl\n\
         m = len(data['offsets']) - 1\n\
         A = sp.csr_matrix((data['vals'], data['cols'], data['offsets']), shape=(m, data['n']))\n\
         B = np.array(data['rhs']).reshape(m, 3)\n\
         X = np.stack([sl.lsqr(A, B[:, c], atol=1e-15, btol=1e-15, iter_lim=100000)[0] for c in range(3)], axis=1)\n\
         out(X.ravel())",
        &json!({"n": p.n_unknowns, "offsets": offsets, "cols": cols, "vals": vals, "rhs": rhs}),
    );
    let theirs: Vec<f64> = serde_json::from_value(out).unwrap();
    assert!(rel_diff(&x, &theirs) < 1e-8, "{}", rel_diff(&x, &theirs));
}
