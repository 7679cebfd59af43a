//! The one tower layer every call passes through. It counts the call on its connection's
//! [`Activity`](super::conn::Activity) until the response body ends (for a stream: until the
//! stream ends), so a connection's idle timer only runs while no call is in flight, and it
//! records the call's duration and final gRPC status in `rpc_seconds` when the body ends or is
//! dropped.

use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Instant;

use tonic::transport::server::TcpConnectInfo;

use super::conn::{CallGuard, Registry};
use super::metrics::Metrics;

type Http<B> = tonic::codegen::http::Request<B>;
type HttpResponse<B> = tonic::codegen::http::Response<B>;

/// See the module documentation.
#[derive(Debug, Clone)]
pub(crate) struct CallLayer {
    pub(crate) connections: Arc<Registry>,
    pub(crate) metrics: Arc<Metrics>,
}

impl<S> tower::Layer<S> for CallLayer {
    type Service = Calls<S>;
    fn layer(&self, inner: S) -> Calls<S> {
        Calls {
            inner,
            layer: self.clone(),
        }
    }
}

/// See [`CallLayer`].
#[derive(Debug, Clone)]
pub(crate) struct Calls<S> {
    inner: S,
    layer: CallLayer,
}

impl<S, B, R> tower::Service<Http<B>> for Calls<S>
where
    S: tower::Service<Http<B>, Response = HttpResponse<R>>,
    S::Future: Send + 'static,
{
    type Response = HttpResponse<CallBody<R>>;
    type Error = S::Error;
    type Future =
        Pin<Box<dyn std::future::Future<Output = Result<Self::Response, S::Error>> + Send>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), S::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: Http<B>) -> Self::Future {
        let began = Instant::now();
        let method = req.uri().path().to_owned();
        let ext = req.extensions();
        let active = ext
            .get::<TcpConnectInfo>()
            .or_else(|| {
                ext.get::<tonic::transport::server::TlsConnectInfo<TcpConnectInfo>>()
                    .map(|t| t.get_ref())
            })
            .and_then(|c| c.remote_addr)
            .and_then(|a| self.layer.connections.get(a))
            .map(|a| a.begin());
        let metrics = self.layer.metrics.clone();
        let fut = self.inner.call(req);
        Box::pin(async move {
            let res = fut.await?;
            // A trailers-only answer (an error before any message) carries its status here.
            let code = res
                .headers()
                .get("grpc-status")
                .and_then(|v| v.to_str().ok())
                .map(str::to_owned);
            Ok(res.map(|inner| CallBody {
                inner,
                _active: active,
                record: Some(Record {
                    metrics,
                    method,
                    began,
                    code,
                }),
            }))
        })
    }
}

#[derive(Debug)]
struct Record {
    metrics: Arc<Metrics>,
    method: String,
    began: Instant,
    code: Option<String>,
}

/// A response body that keeps its call counted on its connection and records the call when it
/// ends (or is dropped).
#[derive(Debug)]
pub(crate) struct CallBody<B> {
    inner: B,
    _active: Option<CallGuard>,
    record: Option<Record>,
}

impl<B> Drop for CallBody<B> {
    fn drop(&mut self) {
        if let Some(r) = self.record.take() {
            // No status seen: the client went away before the call ended.
            let code = r.code.as_deref().unwrap_or("cancelled");
            let secs = r.began.elapsed().as_secs_f64();
            r.metrics
                .rpc_seconds
                .with_label_values(&[r.method.as_str(), code])
                .observe(secs);
            // One line per call at debug level (`RUST_LOG=elbowroom=debug`); streams also log
            // their session's start and end at info.
            tracing::debug!(method = %r.method, code, secs, "call");
        }
    }
}

impl<B: http_body::Body + Unpin> http_body::Body for CallBody<B> {
    type Data = B::Data;
    type Error = B::Error;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<http_body::Frame<B::Data>, B::Error>>> {
        let polled = Pin::new(&mut self.inner).poll_frame(cx);
        if let Poll::Ready(Some(Ok(frame))) = &polled
            && let Some(t) = frame.trailers_ref()
            && let Some(code) = t.get("grpc-status").and_then(|v| v.to_str().ok())
            && let Some(r) = self.record.as_mut()
        {
            r.code = Some(code.to_owned());
        }
        polled
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> http_body::SizeHint {
        self.inner.size_hint()
    }
}
