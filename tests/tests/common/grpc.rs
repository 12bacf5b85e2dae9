//! Speaking gRPC to the cloud by hand: well-formed or malformed messages, for the
//! tests of hostile input.
#![allow(clippy::unwrap_used)]

use bytes::{Buf, BufMut};
use prost::Message;
use semlink_proto::pb::{self, downlink_message, uplink_client::UplinkClient, uplink_message};
use tonic::codec::{Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};
use tonic::Status;

use super::TOKEN;

/// Sends arbitrary bytes as gRPC messages, to speak malformed protobuf.
#[derive(Default, Clone)]
pub struct RawCodec;

impl Codec for RawCodec {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = RawCodec;
    type Decoder = RawCodec;
    fn encoder(&mut self) -> Self::Encoder {
        RawCodec
    }
    fn decoder(&mut self) -> Self::Decoder {
        RawCodec
    }
}

impl Encoder for RawCodec {
    type Item = Vec<u8>;
    type Error = Status;
    fn encode(&mut self, item: Vec<u8>, dst: &mut EncodeBuf<'_>) -> Result<(), Status> {
        dst.put_slice(&item);
        Ok(())
    }
}

impl Decoder for RawCodec {
    type Item = Vec<u8>;
    type Error = Status;
    fn decode(&mut self, src: &mut DecodeBuf<'_>) -> Result<Option<Vec<u8>>, Status> {
        Ok(Some(src.copy_to_bytes(src.remaining()).to_vec()))
    }
}

pub fn hello(width: u32, height: u32) -> pb::SessionHello {
    pb::SessionHello {
        robot_id: "probe".into(),
        color_codec: pb::ColorCodec::Raw as i32,
        depth_codec: pb::DepthCodec::Raw as i32,
        width,
        height,
        run_id: 42,
        ..Default::default()
    }
}

pub async fn connect(url: &str) -> tonic::transport::Channel {
    tonic::transport::Endpoint::from_shared(url.to_string())
        .unwrap()
        .connect()
        .await
        .unwrap()
}

pub fn authed<T>(msg: T) -> tonic::Request<T> {
    let mut req = tonic::Request::new(msg);
    req.metadata_mut()
        .insert("authorization", format!("Bearer {TOKEN}").parse().unwrap());
    req
}

/// Raw gRPC stream of the given byte messages; returns what came back: the
/// decoded downlink messages, then the terminating status if any.
pub async fn raw_stream(
    url: &str,
    messages: Vec<Vec<u8>>,
) -> (Vec<pb::DownlinkMessage>, Option<Status>) {
    let channel = connect(url).await;
    let mut grpc = tonic::client::Grpc::new(channel);
    grpc.ready().await.unwrap();
    let path = tonic::codegen::http::uri::PathAndQuery::from_static("/semlink.v1.Uplink/Stream");
    let outbound = tokio_stream::iter(messages);
    let mut got = Vec::new();
    match grpc.streaming(authed(outbound), path, RawCodec).await {
        Err(status) => (got, Some(status)),
        Ok(resp) => {
            let mut inbound = resp.into_inner();
            loop {
                match inbound.message().await {
                    Ok(Some(bytes)) => {
                        got.push(pb::DownlinkMessage::decode(bytes.as_slice()).unwrap())
                    }
                    Ok(None) => return (got, None),
                    Err(status) => return (got, Some(status)),
                }
            }
        }
    }
}

pub fn frame(width: u32, height: u32, sequence: u64) -> pb::Frame {
    pb::Frame {
        header: Some(pb::FrameHeader {
            sequence,
            rgb_stamp_ns: sequence * 33_000_000,
            depth_stamp_ns: sequence * 33_000_000,
            intrinsics: Some(pb::CameraIntrinsics::from(
                &semlink_proto::Intrinsics::tum_freiburg1(),
            )),
            color_codec: pb::ColorCodec::Raw as i32,
            width,
            height,
            ..Default::default()
        }),
        color: Some(pb::ColorPayload {
            codec: pb::ColorCodec::Raw as i32,
            data: vec![128; (3 * width * height) as usize],
        }),
        depth: Some(pb::DepthPayload {
            codec: pb::DepthCodec::Raw as i32,
            width,
            height,
            data: vec![1; (2 * width * height) as usize],
        }),
    }
}

pub fn up(msg: uplink_message::Msg) -> pb::UplinkMessage {
    pb::UplinkMessage { msg: Some(msg) }
}

/// One session of `msgs`; the acks it got, in order.
pub async fn acks_for(url: &str, msgs: Vec<pb::UplinkMessage>) -> Vec<pb::FrameAck> {
    let mut inbound = UplinkClient::new(connect(url).await)
        .stream(authed(tokio_stream::iter(msgs)))
        .await
        .unwrap()
        .into_inner();
    let mut acks = Vec::new();
    while let Some(m) = inbound.message().await.unwrap() {
        if let Some(downlink_message::Msg::Ack(a)) = m.msg {
            acks.push(a);
        }
    }
    acks
}
