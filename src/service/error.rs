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
    #[error("unknown {kind} {}; {hint}", echo(name))]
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
    /// A change refused because what it was based on changed meanwhile (another server
    /// changed the world); nothing changed and the call may be retried at once.
    #[error("{0}")]
    Aborted(String),
    /// The server is busy (its compute queue is full) or shutting down; the call may be
    /// retried, after `retry_after_ms` milliseconds when that is given.
    #[error("{reason}")]
    Unavailable {
        /// Why, and what the caller may do.
        reason: String,
        /// A retry hint, sent as `grpc-retry-pushback-ms` in the trailers.
        retry_after_ms: Option<u64>,
    },
    /// The server's compute queue is full: the call is refused before any work is done.
    #[error(
        "compute queue full ({queued} requests waiting, at most {max}); retry in {retry_after_ms} ms"
    )]
    Busy {
        /// Requests waiting when this one arrived.
        queued: usize,
        /// The configured queue length.
        max: usize,
        /// A retry hint, also sent as `grpc-retry-pushback-ms` in the trailers.
        retry_after_ms: u64,
    },
    /// The caller's deadline passed (or it cancelled) before the work was done.
    #[error("deadline exceeded: the work was stopped after {elapsed_ms} ms")]
    DeadlineExceeded {
        /// How long the work ran before it stopped, milliseconds.
        elapsed_ms: u64,
    },
    /// Our own fault (a library error that validation should have prevented).
    #[error("internal error: {0}")]
    Internal(String),
}

/// The longest echo of a request string (robot, world, obstacle names) in a message, characters.
pub const ECHO_CHARS: usize = 64;

/// The longest status message the server sends, bytes: a message is for a human, and a long one
/// would only hit the client's metadata limit instead of saying what went wrong.
pub const MAX_MESSAGE_BYTES: usize = 1024;

/// `s` quoted as `{:?}` would, cut to [`ECHO_CHARS`] characters with `…` when longer, so a client
/// that sends a huge name still gets a readable error.
pub fn echo(s: &str) -> String {
    match s.char_indices().nth(ECHO_CHARS) {
        None => format!("{s:?}"),
        Some((cut, _)) => format!("{:?}…", &s[..cut]),
    }
}

/// `msg` cut to at most [`MAX_MESSAGE_BYTES`] bytes (on a character boundary, with `…`).
pub fn bounded_message(mut msg: String) -> String {
    if msg.len() > MAX_MESSAGE_BYTES {
        let mut cut = MAX_MESSAGE_BYTES - '…'.len_utf8();
        while !msg.is_char_boundary(cut) {
            cut -= 1;
        }
        msg.truncate(cut);
        msg.push('…');
    }
    msg
}

/// How tonic reports a message it could not decode (its prost codec's prefix, followed by the
/// field path and the reason).
const DECODE_PREFIX: &str = "failed to decode Protobuf message";

/// Whether `status` is tonic's report of an undecodable request message (which it sends as
/// `INTERNAL`; the API reserves that for the server's own faults).
pub fn is_decode_error(status: &tonic::Status) -> bool {
    status.code() == tonic::Code::Internal && status.message().starts_with(DECODE_PREFIX)
}

/// A receive error as the status the API promises: an undecodable message is the client's
/// `INVALID_ARGUMENT` (naming the field that could not be decoded), anything else is kept.
pub fn receive_status(status: &tonic::Status) -> tonic::Status {
    if is_decode_error(status) {
        tonic::Status::invalid_argument(bounded_message(format!(
            "malformed message: {}",
            status.message()
        )))
    } else {
        tonic::Status::new(status.code(), bounded_message(status.message().to_owned()))
    }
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
        let msg = bounded_message(e.to_string());
        let retry = |mut s: tonic::Status, ms: u64| {
            if let Ok(v) = ms.to_string().parse() {
                s.metadata_mut().insert("grpc-retry-pushback-ms", v);
            }
            s
        };
        match e {
            Error::InvalidArgument { .. } => tonic::Status::invalid_argument(msg),
            Error::NotFound { .. } => tonic::Status::not_found(msg),
            Error::ResourceExhausted { .. } => tonic::Status::resource_exhausted(msg),
            Error::Unauthenticated(_) => tonic::Status::unauthenticated(msg),
            Error::PermissionDenied(_) => tonic::Status::permission_denied(msg),
            Error::FailedPrecondition(_) => tonic::Status::failed_precondition(msg),
            Error::Aborted(_) => tonic::Status::aborted(msg),
            Error::Unavailable { retry_after_ms, .. } => {
                let s = tonic::Status::unavailable(msg);
                match retry_after_ms {
                    Some(ms) => retry(s, ms),
                    None => s,
                }
            }
            Error::Busy { retry_after_ms, .. } => {
                retry(tonic::Status::resource_exhausted(msg), retry_after_ms)
            }
            Error::DeadlineExceeded { .. } => tonic::Status::deadline_exceeded(msg),
            Error::Internal(_) => tonic::Status::internal(msg),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn echoes_are_cut_to_64_characters_on_a_character_boundary() {
        assert_eq!(echo("iiwa14"), "\"iiwa14\"");
        let long = "é".repeat(100);
        let e = echo(&long);
        assert!(e.ends_with('…'), "{e}");
        assert_eq!(e.chars().filter(|c| *c == 'é').count(), ECHO_CHARS);
        let exact = "x".repeat(ECHO_CHARS);
        assert_eq!(echo(&exact), format!("{exact:?}"));
        let s: tonic::Status = Error::NotFound {
            kind: "robot",
            name: "r".repeat(100_000),
            hint: "h",
        }
        .into();
        assert!(s.message().len() < 200, "{}", s.message().len());
        assert_eq!(s.code(), tonic::Code::NotFound);
    }

    #[test]
    fn long_messages_are_bounded_and_decode_errors_become_invalid_argument() {
        let m = bounded_message("ü".repeat(5000));
        assert!(m.len() <= MAX_MESSAGE_BYTES && m.ends_with('…'));
        let s = receive_status(&tonic::Status::internal(
            "failed to decode Protobuf message: Pose.translation: invalid wire type",
        ));
        assert_eq!(s.code(), tonic::Code::InvalidArgument);
        assert!(s.message().contains("Pose.translation"), "{}", s.message());
        let other = receive_status(&tonic::Status::cancelled("gone"));
        assert_eq!(other.code(), tonic::Code::Cancelled);
        let busy: tonic::Status = Error::Busy {
            queued: 4,
            max: 4,
            retry_after_ms: 250,
        }
        .into();
        assert_eq!(busy.code(), tonic::Code::ResourceExhausted);
        assert_eq!(
            busy.metadata().get("grpc-retry-pushback-ms").unwrap(),
            "250"
        );
    }
}
