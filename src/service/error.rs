//! The service's error type and its one mapping onto gRPC status codes.

/// Why a request was refused. Outcomes (unreachable, no safe elbow, …) are not errors.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// A malformed request: the field path and what is wrong with it.
    #[error("{field}: {reason}")]
    InvalidArgument {
        /// The offending field, e.g. `base_from_flange.rotation`.
        field: String,
        /// What is wrong, with the allowed range.
        reason: String,
    },
    /// An unknown robot or world.
    #[error("unknown {kind} {name:?}; {hint}")]
    NotFound {
        /// `robot` or `world`.
        kind: &'static str,
        /// The name asked for.
        name: String,
        /// Where to look for valid names.
        hint: &'static str,
    },
    /// A configured limit would be exceeded.
    #[error("{limit} limit is {max}, request needs {requested}")]
    ResourceExhausted {
        /// Which limit (`sessions`, `obstacles per world`, `path length`, …).
        limit: &'static str,
        /// The configured maximum.
        max: usize,
        /// What the request would need.
        requested: usize,
    },
    /// Tokens are configured and the call carries none, a malformed one, or an unknown one.
    #[error("{0}")]
    Unauthenticated(#[from] crate::access::token::AuthError),
    /// The token is valid but lacks a permission on a robot (or world).
    #[error("{0}")]
    PermissionDenied(#[from] crate::access::Denied),
    /// The request conflicts with the server's state: a robot's command lease held by another
    /// session, or a world that does not admit the robot.
    #[error("{0}")]
    FailedPrecondition(String),
    /// A resource the server depends on is not available (the world store).
    #[error("{0}")]
    Unavailable(String),
    /// Our own fault (a library error that validation should have prevented).
    #[error("internal error: {0}")]
    Internal(String),
}

impl Error {
    /// An [`Error::InvalidArgument`] for `field`.
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::InvalidArgument {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

impl From<Error> for tonic::Status {
    fn from(e: Error) -> Self {
        let msg = e.to_string();
        match e {
            Error::InvalidArgument { .. } => tonic::Status::invalid_argument(msg),
            Error::NotFound { .. } => tonic::Status::not_found(msg),
            Error::ResourceExhausted { .. } => tonic::Status::resource_exhausted(msg),
            Error::Unauthenticated(_) => tonic::Status::unauthenticated(msg),
            Error::PermissionDenied(_) => tonic::Status::permission_denied(msg),
            Error::FailedPrecondition(_) => tonic::Status::failed_precondition(msg),
            Error::Unavailable(_) => tonic::Status::unavailable(msg),
            Error::Internal(_) => tonic::Status::internal(msg),
        }
    }
}
