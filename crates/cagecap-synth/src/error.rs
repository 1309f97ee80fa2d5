//! The one error type of `cagecap-synth`.

use std::path::PathBuf;

/// Everything that can go wrong while synthesizing a capture. User input
/// (arguments, mesh sequences) never panics; it ends up here.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Reading or writing a mesh or a sequence failed (the file is named).
    #[error(transparent)]
    Geom(#[from] cagecap_geom::Error),
    /// Writing cameras failed in the vision layer.
    #[error(transparent)]
    Vision(#[from] cagecap_vision::Error),
    /// The operating system refused to create a folder or write a file.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Encoding an image failed.
    #[error("{}: cannot encode PNG: {message}", path.display())]
    Image { path: PathBuf, message: String },
    /// A request that cannot be met (says what to change).
    #[error("{0}")]
    Invalid(String),
}

impl Error {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}

/// Result with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
