//! The one error type of `cagecap-solve`.

/// Everything that can go wrong while stating or solving a least-squares
/// problem. No solver returns NaN or infinite values: a system that would
/// produce them ends up here instead.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// Some unknowns appear in no row of any energy with a positive weight,
    /// so nothing determines them.
    #[error("unknowns {} have no constraint and no regularization (add a constraint, a regularization energy, or fix them)", list(.unknowns))]
    Unconstrained {
        /// The unknowns (0-based) that no energy touches.
        unknowns: Vec<usize>,
    },
    /// The normal matrix is numerically singular: the energies touch every
    /// unknown but do not determine all of them (e.g. only differences
    /// between unknowns are constrained).
    #[error("the system is singular{}: the energies do not determine every unknown (add a constraint or a regularization energy)", match .unknown { Some(u) => format!(" at unknown {u}"), None => String::new() })]
    Singular {
        /// The unknown whose pivot vanished, when known.
        unknown: Option<usize>,
    },
    /// A matrix that must be symmetric positive definite has a non-positive
    /// pivot (a negative weight, or a matrix that is not SPD).
    #[error(
        "the matrix is not positive definite (non-positive pivot at unknown {unknown}); weights must be non-negative"
    )]
    NotPositiveDefinite {
        /// The unknown whose pivot was not positive.
        unknown: usize,
    },
    /// Inputs whose sizes or indices do not fit together.
    #[error("invalid problem: {0}")]
    Invalid(String),
    /// NaN or infinity in an input, or produced by a solve.
    #[error("non-finite value: {0}")]
    NonFinite(String),
    /// A refactorization was asked for a problem whose sparsity pattern
    /// differs from the one analysed.
    #[error("the sparsity pattern changed since the symbolic analysis; factorize afresh")]
    PatternChanged,
    /// Memory for the factorization could not be allocated.
    #[error("out of memory while factorizing")]
    OutOfMemory,
}

/// Result with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

fn list(u: &[usize]) -> String {
    const SHOWN: usize = 20;
    let mut s: Vec<String> = u.iter().take(SHOWN).map(|x| x.to_string()).collect();
    if u.len() > SHOWN {
        s.push(format!("… ({} in all)", u.len()));
    }
    s.join(", ")
}
