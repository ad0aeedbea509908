//! What the transport proved about a caller before any key is looked at: the subject of a client certificate
//! that the TLS layer verified against the configured CA. The TLS acceptor puts it into each request's
//! extensions (HTTP and gRPC alike); access control may take it as the caller's name.

/// A client certificate the server verified (mutual TLS).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct VerifiedClient {
    /// The certificate's subject as an RFC 4514 string, e.g. `CN=arm-7,O=Warehouse`.
    pub subject: String,
}
