//! The live view: what a browser shows of a running server or of a CSV file.
//!
//! - [`live`]: the per-session latest-value snapshot, published by the command path without a
//!   lock or an allocation and read by viewers.
//! - [`scene`]: the JSON of robots, worlds and snapshots the page draws from.
//! - [`page`]: the page itself (hand-written HTML, JavaScript and CSS compiled into the
//!   binary), served by `serve --web-addr` or written self-contained by `elbowroom view`.
//!
//! The HTTP routes are the service's (`service::web`): they check tokens as the gRPC API does.

pub mod live;
pub mod page;
pub mod scene;
