//! The gRPC client of a lore server: a channel with the command's TLS files, and its API key on every call
//! through an interceptor, so no call can forget it.

use anyhow::Context;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint, Identity};

use crate::TlsFiles;
use lore_proto::RecognitionClient;

/// Answers larger than tonic's 4 MiB default: a frame of many objects with their top-k lists.
const MAX_ANSWER_BYTES: usize = 64 << 20;

/// Adds `authorization: Bearer KEY` to every request, when there is a key.
#[derive(Clone, Default)]
pub struct Bearer(Option<MetadataValue<Ascii>>);

impl Bearer {
    pub fn new(api_key: Option<&str>) -> anyhow::Result<Self> {
        let value = api_key
            .map(|k| format!("Bearer {k}").parse())
            .transpose()
            .context("the API key is not a valid metadata value")?;
        Ok(Self(value))
    }
}

impl tonic::service::Interceptor for Bearer {
    fn call(
        &mut self,
        mut request: tonic::Request<()>,
    ) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(value) = &self.0 {
            request
                .metadata_mut()
                .insert("authorization", value.clone());
        }
        Ok(request)
    }
}

/// The recognition service of one server, with its key on every call.
pub type Recognition = RecognitionClient<InterceptedService<Channel, Bearer>>;

/// Connects to `url` (`http://…`, or `https://…` with `tls`), sending `api_key` with every call.
pub async fn connect(
    url: &str,
    tls: &TlsFiles,
    api_key: Option<&str>,
) -> anyhow::Result<Recognition> {
    let bearer = Bearer::new(api_key)?;
    let mut endpoint = Endpoint::from_shared(url.to_string())
        .with_context(|| format!("`{url}` is not a gRPC URL"))?;
    if url.starts_with("https://") {
        let mut config = ClientTlsConfig::new();
        if let Some(ca) = tls.ca_pem()? {
            config = config.ca_certificate(Certificate::from_pem(ca));
        }
        if let Some((cert, key)) = tls.identity_pem()? {
            config = config.identity(Identity::from_pem(cert, key));
        }
        endpoint = endpoint
            .tls_config(config)
            .context("the TLS files do not make a client configuration")?;
    }
    let channel = endpoint
        .connect()
        .await
        .with_context(|| format!("connecting to {url}"))?;
    Ok(RecognitionClient::with_interceptor(channel, bearer)
        .max_decoding_message_size(MAX_ANSWER_BYTES))
}
