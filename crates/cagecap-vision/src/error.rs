//! The one error type of `cagecap-vision`.

use std::path::PathBuf;

/// Everything that can go wrong in this crate. User input never panics; a
/// malformed file names the file and the place, a bad camera names the camera.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The operating system refused to read or write a file.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A calibration or capture file was read but is malformed
    /// (`place` is e.g. "line 3" or "line 2, column 17").
    #[error("{}: {place}: {message}", path.display())]
    Parse {
        path: PathBuf,
        place: String,
        message: String,
    },
    /// An image (mask or colour frame) that cannot be decoded or has the wrong shape.
    #[error("{}: {message}", path.display())]
    Image { path: PathBuf, message: String },
    /// A camera whose parameters are unusable (non-finite, non-orthonormal
    /// rotation, size mismatch, sees nothing of the volume).
    #[error("camera {camera:?}: {message}")]
    Camera { camera: String, message: String },
    /// Something a capture folder should hold is not there.
    #[error("{}: {message}", path.display())]
    Missing { path: PathBuf, message: String },
    /// A mesh-layer failure (reading, writing or building a mesh).
    #[error(transparent)]
    Geom(#[from] cagecap_geom::Error),
    /// A request that cannot be met with the given data (says what to change).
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
    pub(crate) fn parse(
        path: impl Into<PathBuf>,
        place: impl Into<String>,
        message: impl Into<String>,
    ) -> Self {
        Error::Parse {
            path: path.into(),
            place: place.into(),
            message: message.into(),
        }
    }
    pub(crate) fn camera(camera: &str, message: impl Into<String>) -> Self {
        Error::Camera {
            camera: camera.to_string(),
            message: message.into(),
        }
    }
    pub(crate) fn image(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Error::Image {
            path: path.into(),
            message: message.into(),
        }
    }
}

/// Result with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
