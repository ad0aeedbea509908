//! The protobuf codec of the service. Encoding is prost's; decoding differs in one respect: a request that is
//! not a valid message is the client's mistake (`INVALID_ARGUMENT` with `lore-error-code: invalid_request`),
//! where prost's codec reports `INTERNAL`, which tells a client to retry and an operator to look for a bug.

use std::marker::PhantomData;

use prost::Message;
use tonic::codec::{BufferSettings, Codec, DecodeBuf, Decoder};
use tonic::Status;
use tonic_prost::ProstEncoder;

use super::status::status_of;
use crate::api::shared::public_message;
use crate::error::Error;

#[derive(Debug, Clone)]
pub struct LoreCodec<T, U> {
    _messages: PhantomData<(T, U)>,
}

impl<T, U> Default for LoreCodec<T, U> {
    fn default() -> Self {
        Self {
            _messages: PhantomData,
        }
    }
}

impl<T, U> Codec for LoreCodec<T, U>
where
    T: Message + Send + 'static,
    U: Message + Default + Send + 'static,
{
    type Encode = T;
    type Decode = U;
    type Encoder = ProstEncoder<T>;
    type Decoder = MessageDecoder<U>;

    fn encoder(&mut self) -> Self::Encoder {
        ProstEncoder::new(BufferSettings::default())
    }

    fn decoder(&mut self) -> Self::Decoder {
        MessageDecoder {
            _message: PhantomData,
        }
    }
}

#[derive(Debug, Clone)]
pub struct MessageDecoder<U> {
    _message: PhantomData<U>,
}

impl<U: Message + Default> Decoder for MessageDecoder<U> {
    type Item = U;
    type Error = Status;

    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<U>, Status> {
        U::decode(buf).map(Some).map_err(|e| {
            status_of(&Error::InvalidRequest(public_message(&format!(
                "the message is not a valid protobuf encoding of the request: {e}"
            ))))
        })
    }
}
