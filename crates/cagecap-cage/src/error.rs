//! The one error type of `cagecap-cage`.

use std::path::PathBuf;

/// Everything that can go wrong when building cages, coordinates and
/// bindings. User input never panics; it ends up here saying what was wrong
/// and what to change.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A failure of the geometry layer (reading a mesh, a bad mesh).
    #[error(transparent)]
    Geom(#[from] cagecap_geom::Error),
    /// The cage is not a closed, 2-manifold, consistently oriented triangle
    /// mesh without degenerate faces.
    #[error("invalid cage: {0}")]
    InvalidCage(String),
    /// Coordinates that need enclosure were asked for a template that is
    /// partly outside the cage.
    #[error(
        "{} of {total} template vertices ({:.2}%) lie outside the cage (first: {:?}); \
         enlarge the cage (e.g. `cagecap autocage`) or use mean value coordinates, which extrapolate",
        outside.len(),
        100.0 * outside.len() as f64 / (*total).max(1) as f64,
        &outside[..outside.len().min(8)]
    )]
    NotEnclosed {
        /// Indices of the template vertices outside the cage.
        outside: Vec<usize>,
        /// Number of template vertices.
        total: usize,
    },
    /// A binding file is corrupt, truncated or of another version.
    #[error("{}: byte {offset}: {message}", path.display())]
    BindingFile {
        /// The file.
        path: PathBuf,
        /// Byte offset where the problem was found.
        offset: u64,
        /// What was wrong.
        message: String,
    },
    /// The operating system refused to read or write a file.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A request that cannot be met with the given data (says what to change).
    #[error("{0}")]
    Invalid(String),
}

/// Result with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
