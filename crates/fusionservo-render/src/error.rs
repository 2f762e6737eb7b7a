//! Errors of the renderer: each message says what was wrong and what was expected.

use std::fmt;

/// Invalid mesh, texture, camera or pose given to the renderer.
#[derive(Debug, Clone, PartialEq)]
pub enum RenderError {
    /// A mesh or texture whose arrays are empty, of the wrong length, out of range or not finite.
    InvalidMesh(String),
    /// Intrinsics, image size or camera pose outside their domain.
    InvalidCamera(String),
}

impl fmt::Display for RenderError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RenderError::InvalidMesh(m) | RenderError::InvalidCamera(m) => f.write_str(m),
        }
    }
}

impl std::error::Error for RenderError {}
