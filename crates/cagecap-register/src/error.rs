//! The one error type of `cagecap-register`.

/// Everything that can go wrong while fitting cages or measuring fidelity.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The least-squares layer refused the system (names the unknowns or
    /// the problem: e.g. cage vertices no constraint reaches and no
    /// regularization).
    #[error("cage fit: {0}")]
    Solve(#[from] cagecap_solve::Error),
    /// Mesh or cage geometry or file problem.
    #[error(transparent)]
    Geom(#[from] cagecap_geom::Error),
    /// Coordinates or binding problem.
    #[error(transparent)]
    Cage(#[from] cagecap_cage::Error),
    /// A request that cannot be met with the given data (says what to change).
    #[error("{0}")]
    Invalid(String),
    /// A compressed container that is malformed, with the byte offset.
    #[error("compressed animation: byte {offset}: {message}")]
    Corrupt {
        /// Byte offset of the problem.
        offset: usize,
        /// What is wrong.
        message: String,
    },
}

/// Result with this crate's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;
