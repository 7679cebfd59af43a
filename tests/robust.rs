//! The service under abuse: malformed bytes, huge names, heavy requests, deadlines, shutdown,
//! silent clients, memory budgets. Each test drives a real server through a real client.

use std::time::Duration;

use elbowroom::service::Limits;
use elbowroom::service::pb;
use elbowroom::service::pb::kinematics_client::KinematicsClient;
use elbowroom::service::pb::robots_client::RobotsClient;
use prost::Message;
use prost::bytes::{Buf, BufMut};
use tonic::Code;
use tonic::codec::{Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};
use tonic::transport::Channel;

use crate::util::server::TestServer;

/// A codec that sends and receives raw message bytes, so a test can put anything on the wire.
#[derive(Debug, Clone, Copy, Default)]
struct RawCodec;

#[derive(Debug, Clone, Copy, Default)]
struct Raw;

impl Encoder for Raw {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn encode(&mut self, item: Vec<u8>, dst: &mut EncodeBuf<'_>) -> Result<(), tonic::Status> {
        dst.put_slice(&item);
        Ok(())
    }
}

impl Decoder for Raw {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn decode(&mut self, src: &mut DecodeBuf<'_>) -> Result<Option<Vec<u8>>, tonic::Status> {
        let mut v = vec![0; src.remaining()];
        src.copy_to_slice(&mut v);
        Ok(Some(v))
    }
}

impl Codec for RawCodec {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = Raw;
    type Decoder = Raw;
    fn encoder(&mut self) -> Raw {
        Raw
    }
    fn decoder(&mut self) -> Raw {
        Raw
    }
}

async fn raw_unary(
    ch: &Channel,
    path: &'static str,
    body: Vec<u8>,
) -> Result<Vec<u8>, tonic::Status> {
    let mut g = tonic::client::Grpc::new(ch.clone());
    g.ready().await.unwrap();
    g.unary(
        tonic::Request::new(body),
        tonic::codegen::http::uri::PathAndQuery::from_static(path),
        RawCodec,
    )
    .await
    .map(tonic::Response::into_inner)
}

const Q: [f64; 7] = [0.3, 0.6, -0.2, 1.1, 0.4, 0.7, -0.3];

async fn flange(ch: &Channel, robot: &str, q: &[f64]) -> pb::Pose {
    KinematicsClient::new(ch.clone())
        .forward_kinematics(pb::ForwardKinematicsRequest {
            robot: robot.into(),
            configurations: vec![pb::Joints { q: q.to_vec() }],
        })
        .await
        .unwrap()
        .into_inner()
        .results[0]
        .base_from_flange
        .unwrap()
}

#[tokio::test]
async fn malformed_protobuf_is_invalid_argument_naming_the_field() {
    let srv = TestServer::start(Limits::default()).await;
    let ch = srv.channel().await;
    // Field 1 (robot, a string) holding bytes that are not UTF-8.
    let e = raw_unary(
        &ch,
        "/elbowroom.v1.Kinematics/ForwardKinematics",
        vec![0x0a, 0x02, 0xff, 0xfe],
    )
    .await
    .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{}", e.message());
    assert!(e.message().contains("robot"), "{}", e.message());
    // A length running past the end of the body.
    let e = raw_unary(
        &ch,
        "/elbowroom.v1.Robots/DescribeRobot",
        vec![0x0a, 0x7f, b'x'],
    )
    .await
    .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{}", e.message());
    // The same well-formed request is answered.
    let ok = pb::DescribeRobotRequest {
        robot: "paper".into(),
    };
    let bytes = raw_unary(
        &ch,
        "/elbowroom.v1.Robots/DescribeRobot",
        ok.encode_to_vec(),
    )
    .await
    .unwrap();
    assert_eq!(pb::RobotInfo::decode(&*bytes).unwrap().name, "paper");
    srv.stop().await;
}

#[tokio::test]
async fn a_bad_message_mid_stream_ends_it_invalid_argument_after_answering_the_rest() {
    let srv = TestServer::start(Limits::default()).await;
    let ch = srv.channel().await;
    let p0 = flange(&ch, "paper", &Q).await;
    let msg = |m: pb::teleop_request::Msg| pb::TeleopRequest { msg: Some(m) }.encode_to_vec();
    let start = msg(pb::teleop_request::Msg::Start(crate::util::server::start(
        "paper", "", &Q,
    )));
    let cmd = |seq| msg(crate::util::server::pose_cmd(seq, p0, 0.01));
    // Field 2 (command) whose length runs past the end of the message.
    let garbage = vec![0x12, 0x40, 0x08];
    let outbound = tokio_stream::iter(vec![start, cmd(1), cmd(2), garbage, cmd(3)]);
    let mut g = tonic::client::Grpc::new(ch.clone());
    g.ready().await.unwrap();
    let mut inbound = g
        .streaming(
            tonic::Request::new(outbound),
            tonic::codegen::http::uri::PathAndQuery::from_static(
                "/elbowroom.v1.Teleop/Teleoperate",
            ),
            RawCodec,
        )
        .await
        .unwrap()
        .into_inner();
    let mut seqs = Vec::new();
    let end = loop {
        match tokio::time::timeout(Duration::from_secs(20), inbound.message())
            .await
            .expect("an answer within 20 s")
        {
            Ok(Some(bytes)) => match pb::TeleopResponse::decode(&*bytes).unwrap().msg {
                Some(pb::teleop_response::Msg::Solution(s)) => seqs.push(s.seq),
                other => panic!("a solution expected, got {other:?}"),
            },
            Ok(None) => panic!("the stream ended OK after {seqs:?}"),
            Err(e) => break e,
        }
    };
    assert_eq!(seqs, [1, 2]);
    assert_eq!(end.code(), Code::InvalidArgument, "{}", end.message());
    assert!(end.message().contains("TeleopRequest"), "{}", end.message());
    srv.stop().await;
}

#[tokio::test]
async fn echoed_names_are_truncated() {
    let srv = TestServer::start(Limits::default()).await;
    let ch = srv.channel().await;
    let name = "r".repeat(100_000);
    let e = RobotsClient::new(ch.clone())
        .describe_robot(pb::DescribeRobotRequest {
            robot: name.clone(),
        })
        .await
        .unwrap_err();
    assert_eq!(
        e.code(),
        Code::NotFound,
        "{}",
        &e.message()[..100.min(e.message().len())]
    );
    assert!(e.message().len() < 256, "{} bytes", e.message().len());
    assert!(
        e.message().contains(&format!("\"{}\"…", &name[..64])),
        "{}",
        e.message()
    );
    srv.stop().await;
}
