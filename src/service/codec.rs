//! The protobuf codec of every elbowroom service and client: prost's, except that a message
//! of [`OFFLOAD_BYTES`] or more is decoded or encoded with the runtime's other work handed to
//! another thread first (`tokio::task::block_in_place`).
//!
//! Why: tonic decodes a request inside the call's own task and encodes a response inside the
//! connection's, both on the runtime threads that also carry every Teleop stream. A
//! 100 000-waypoint `PlanPath` is about 8 MB each way, and turning it into (or from) protobuf
//! holds a runtime thread for milliseconds — on two cores, two such calls stall every stream for
//! that long. Handing the thread's queued tasks to a fresh worker before such a message keeps
//! the streams moving while it is converted. On a current-thread runtime (tests, small tools)
//! there is no other worker, and the message is converted in place as prost would.

use std::marker::PhantomData;

use prost::Message;
use prost::bytes::Buf;
use tonic::Status;
use tonic::codec::{DecodeBuf, Decoder, EncodeBuf, Encoder};

/// Messages at least this large (bytes on the wire) are converted off the runtime's queue.
pub(crate) const OFFLOAD_BYTES: usize = 256 * 1024;

/// Runs `f` on this thread, for a message of `len` bytes from [`OFFLOAD_BYTES`] on after
/// handing the runtime worker's other tasks to another thread (when this is a multi-thread
/// runtime's worker).
fn off_the_streams<R>(len: usize, f: impl FnOnce() -> R) -> R {
    use tokio::runtime::{Handle, RuntimeFlavor};
    match Handle::try_current() {
        Ok(h) if len >= OFFLOAD_BYTES && h.runtime_flavor() == RuntimeFlavor::MultiThread => {
            tokio::task::block_in_place(f)
        }
        _ => f(),
    }
}

/// See the module documentation.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Codec<T, U>(PhantomData<(T, U)>);

impl<T, U> Default for Codec<T, U> {
    fn default() -> Self {
        Codec(PhantomData)
    }
}

impl<T, U> tonic::codec::Codec for Codec<T, U>
where
    T: Message + Send + 'static,
    U: Message + Default + Send + 'static,
{
    type Encode = T;
    type Decode = U;
    type Encoder = MessageEncoder<T>;
    type Decoder = MessageDecoder<U>;

    fn encoder(&mut self) -> Self::Encoder {
        MessageEncoder(PhantomData)
    }

    fn decoder(&mut self) -> Self::Decoder {
        MessageDecoder(PhantomData)
    }
}

/// The encoder of [`Codec`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct MessageEncoder<T>(PhantomData<T>);

impl<T: Message> Encoder for MessageEncoder<T> {
    type Item = T;
    type Error = Status;

    fn encode(&mut self, item: T, buf: &mut EncodeBuf<'_>) -> Result<(), Status> {
        let len = item.encoded_len();
        off_the_streams(len, || {
            // `EncodeBuf` grows on demand, so prost's "not enough space" cannot happen.
            buf.reserve(len);
            item.encode(buf)
                .map_err(|e| Status::internal(format!("encoding a reply: {e}")))
        })
    }
}

/// The decoder of [`Codec`]; its errors are prost's, as tonic reports them (mapped to
/// `INVALID_ARGUMENT` at the service boundary).
#[derive(Debug, Clone, Copy)]
pub(crate) struct MessageDecoder<U>(PhantomData<U>);

impl<U: Message + Default> Decoder for MessageDecoder<U> {
    type Item = U;
    type Error = Status;

    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<U>, Status> {
        let len = buf.remaining();
        // The message is one contiguous run of tonic's buffer: decoded from a plain slice, each
        // field read is a slice step instead of a `BytesMut` advance with its bookkeeping
        // (`BytesMut::advance_unchecked` was the largest single item of a 10⁵-point cloud's
        // decode with one `Vec3` message a point).
        let r = if buf.chunk().len() == len {
            let bytes = buf.chunk();
            let r = off_the_streams(len, || U::decode(bytes).map(Some));
            buf.advance(len);
            r
        } else {
            off_the_streams(len, || U::decode(&mut *buf).map(Some))
        };
        r.map_err(|e| Status::internal(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::pb;

    /// Small and large messages round-trip through the codec exactly as through prost, on a
    /// current-thread runtime (converted in place) and on a multi-thread one (large ones
    /// converted off the queue).
    #[test]
    fn messages_round_trip_on_both_runtime_flavours() {
        let small = pb::Joints {
            q: vec![0.1, -0.2, 0.3, 1.0, 2.0, -3.0, 0.5],
        };
        let large = pb::Joints {
            q: (0..OFFLOAD_BYTES / 4).map(|i| i as f64 * 1e-3).collect(),
        };
        assert!(large.encoded_len() >= OFFLOAD_BYTES);
        let check = move || {
            for m in [&small, &large] {
                let bytes = m.encode_to_vec();
                let back = off_the_streams(bytes.len(), || pb::Joints::decode(&*bytes)).unwrap();
                assert_eq!(&back, m);
            }
        };
        tokio::runtime::Builder::new_current_thread()
            .build()
            .unwrap()
            .block_on(async { check.clone()() });
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .build()
            .unwrap()
            .block_on(async { tokio::spawn(async move { check() }).await.unwrap() });
    }
}
