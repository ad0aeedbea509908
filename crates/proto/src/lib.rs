//! lore's gRPC contract, generated from `proto/lore/v1/lore.proto`: the messages both sides exchange and the
//! client. The server (the `lore` service) generates its side over these same messages.

pub mod pb {
    tonic::include_proto!("lore.v1");

    /// The encoded descriptor set of the contract, comments included, for the reflection service.
    pub const FILE_DESCRIPTOR_SET: &[u8] =
        include_bytes!(concat!(env!("OUT_DIR"), "/lore_descriptor.bin"));
}

pub use pb::recognition_client::RecognitionClient;
