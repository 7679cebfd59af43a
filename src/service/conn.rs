//! Accepted connections: a cap on how many are open, and an idle timeout.
//!
//! Every accepted TCP stream holds a permit of a semaphore of `max_connections`; a connection
//! accepted while none is left is closed at once. Each connection also carries an [`Activity`]
//! (calls in flight, time of the last call's end), registered under its peer address so the
//! request layer can find it from the `TcpConnectInfo` tonic attaches to every request. A
//! connection with no call in flight for `idle` is closed by its own read side reporting EOF.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::TcpStream;
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tonic::transport::server::{Connected, TcpConnectInfo};

/// The calls of one connection.
#[derive(Debug)]
pub(crate) struct Activity {
    in_flight: AtomicUsize,
    /// Milliseconds since `epoch` when the last call ended (or the connection opened).
    last_ms: AtomicU64,
    epoch: Instant,
}

impl Activity {
    fn new() -> Self {
        Activity {
            in_flight: AtomicUsize::new(0),
            last_ms: AtomicU64::new(0),
            epoch: Instant::now(),
        }
    }

    /// Counts a call until the guard drops.
    pub(crate) fn begin(self: &Arc<Self>) -> CallGuard {
        self.in_flight.fetch_add(1, Ordering::AcqRel);
        CallGuard(self.clone())
    }

    /// When the connection went idle, if it is (no call in flight).
    fn idle_since(&self) -> Option<Instant> {
        (self.in_flight.load(Ordering::Acquire) == 0)
            .then(|| self.epoch + Duration::from_millis(self.last_ms.load(Ordering::Acquire)))
    }
}

/// One call in flight on a connection.
#[derive(Debug)]
pub(crate) struct CallGuard(Arc<Activity>);

impl Drop for CallGuard {
    fn drop(&mut self) {
        let a = &self.0;
        a.last_ms
            .store(a.epoch.elapsed().as_millis() as u64, Ordering::Release);
        a.in_flight.fetch_sub(1, Ordering::AcqRel);
    }
}

/// Open connections by peer address.
#[derive(Debug, Default)]
pub(crate) struct Registry {
    by_peer: Mutex<HashMap<SocketAddr, Arc<Activity>>>,
}

impl Registry {
    /// The activity of the connection from `peer`.
    pub(crate) fn get(&self, peer: SocketAddr) -> Option<Arc<Activity>> {
        self.by_peer
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(&peer)
            .cloned()
    }
}

/// An accepted connection with its permit, activity and idle timer.
pub(crate) struct Conn {
    io: TcpStream,
    _permit: OwnedSemaphorePermit,
    activity: Arc<Activity>,
    registry: Arc<Registry>,
    peer: Option<SocketAddr>,
    idle: Duration,
    timer: Pin<Box<tokio::time::Sleep>>,
}

impl Conn {
    /// Wraps an accepted stream, or `None` (the stream is dropped, closing it) when all
    /// `limit` permits are taken.
    pub(crate) fn accept(
        io: TcpStream,
        limit: &Arc<Semaphore>,
        registry: &Arc<Registry>,
        idle: Duration,
    ) -> Option<Conn> {
        let permit = limit.clone().try_acquire_owned().ok()?;
        let _ = io.set_nodelay(true);
        let peer = io.peer_addr().ok();
        let activity = Arc::new(Activity::new());
        if let Some(p) = peer {
            registry
                .by_peer
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .insert(p, activity.clone());
        }
        Some(Conn {
            io,
            _permit: permit,
            activity,
            registry: registry.clone(),
            peer,
            idle,
            timer: Box::pin(tokio::time::sleep(idle)),
        })
    }

    /// Whether the idle timer says the connection should close now (re-arming it otherwise).
    fn idle_expired(&mut self, cx: &mut Context<'_>) -> bool {
        loop {
            if self.timer.as_mut().poll(cx).is_pending() {
                return false;
            }
            let next = match self.activity.idle_since() {
                Some(since) if since.elapsed() >= self.idle => return true,
                Some(since) => since + self.idle,
                None => Instant::now() + self.idle,
            };
            self.timer.as_mut().reset(next.into());
        }
    }
}

impl Drop for Conn {
    fn drop(&mut self) {
        if let Some(p) = self.peer {
            let mut map = self
                .registry
                .by_peer
                .lock()
                .unwrap_or_else(|p| p.into_inner());
            if map.get(&p).is_some_and(|a| Arc::ptr_eq(a, &self.activity)) {
                map.remove(&p);
            }
        }
    }
}

impl Connected for Conn {
    type ConnectInfo = TcpConnectInfo;
    fn connect_info(&self) -> TcpConnectInfo {
        self.io.connect_info()
    }
}

impl AsyncRead for Conn {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<std::io::Result<()>> {
        match Pin::new(&mut self.io).poll_read(cx, buf) {
            Poll::Pending if self.idle_expired(cx) => {
                // EOF: hyper closes the connection as if the client had.
                Poll::Ready(Ok(()))
            }
            other => other,
        }
    }
}

impl AsyncWrite for Conn {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<std::io::Result<usize>> {
        Pin::new(&mut self.io).poll_write(cx, buf)
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.io).poll_flush(cx)
    }
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.io).poll_shutdown(cx)
    }
    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[std::io::IoSlice<'_>],
    ) -> Poll<std::io::Result<usize>> {
        Pin::new(&mut self.io).poll_write_vectored(cx, bufs)
    }
    fn is_write_vectored(&self) -> bool {
        self.io.is_write_vectored()
    }
}
