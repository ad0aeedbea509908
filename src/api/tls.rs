//! TLS for both front-ends, from one set of certificate files: rustls (ring) acceptors, a listener that hands
//! finished handshakes to axum and tonic, and the subject of a verified client certificate carried into every
//! request as [`VerifiedClient`].
//!
//! Handshakes run in their own tasks, so a slow or failing client never holds up the accept loop: a failed
//! handshake is logged at debug and dropped, and the listener goes on.

use std::convert::Infallible;
use std::future::{ready, Future, Ready};
use std::io;
use std::net::SocketAddr;
use std::path::Path;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use axum::serve::{IncomingStream, Listener};
use parking_lot::RwLock;
use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use rustls::server::WebPkiClientVerifier;
use rustls::{RootCertStore, ServerConfig};
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc;
use tokio_rustls::server::TlsStream;
use tokio_rustls::TlsAcceptor;
use tonic::transport::server::{Connected, TcpConnectInfo};

use super::identity::VerifiedClient;
use crate::config::{ClientAuth, TlsFiles};
use crate::error::{Error, Result};

/// A client that has not finished its handshake by then is dropped (guards against idle half-open sockets).
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);
/// Finished handshakes waiting for the server to take them; beyond this, handshaking tasks wait.
const READY_CONNECTIONS: usize = 64;

/// The front-end a TLS configuration is for; they differ only in the application protocol offered (the HTTP
/// server speaks HTTP/1.1, gRPC needs HTTP/2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrontEnd {
    Http,
    Grpc,
}

impl FrontEnd {
    fn alpn(self) -> Vec<Vec<u8>> {
        match self {
            FrontEnd::Http => vec![b"http/1.1".to_vec()],
            FrontEnd::Grpc => vec![b"h2".to_vec()],
        }
    }
}

/// The certificates both front-ends serve with. Each new connection takes the configuration current when it
/// arrives, so [`TlsServer::reload`] affects new connections only.
pub struct TlsServer {
    files: TlsFiles,
    configs: RwLock<Configs>,
}

struct Configs {
    http: Arc<ServerConfig>,
    grpc: Arc<ServerConfig>,
}

impl TlsServer {
    /// Reads the certificate, key and client CA files; any that is unreadable, empty or inconsistent is a
    /// configuration error naming the file.
    pub fn load(files: TlsFiles) -> Result<Arc<Self>> {
        let configs = build(&files)?;
        Ok(Arc::new(Self {
            files,
            configs: RwLock::new(configs),
        }))
    }

    /// Reads the files again and serves new connections with them; on error the old certificates stay in use.
    pub fn reload(&self) -> Result<()> {
        let configs = build(&self.files)?;
        *self.configs.write() = configs;
        tracing::info!(cert = %self.files.cert.display(), "TLS certificates reloaded");
        Ok(())
    }

    /// Whether client certificates are verified (mutual TLS).
    pub fn verifies_clients(&self) -> bool {
        self.files.client_ca.is_some()
    }

    fn acceptor(&self, front_end: FrontEnd) -> TlsAcceptor {
        let configs = self.configs.read();
        TlsAcceptor::from(match front_end {
            FrontEnd::Http => configs.http.clone(),
            FrontEnd::Grpc => configs.grpc.clone(),
        })
    }

    /// Accepts TCP connections on `listener` and yields them once their TLS handshake succeeded.
    pub fn incoming(self: &Arc<Self>, listener: TcpListener, front_end: FrontEnd) -> TlsIncoming {
        let local = listener.local_addr();
        let (ready_tx, ready_rx) = mpsc::channel(READY_CONNECTIONS);
        let server = self.clone();
        let accepting = tokio::spawn(async move {
            loop {
                let (tcp, remote) = match listener.accept().await {
                    Ok(accepted) => accepted,
                    Err(e) => {
                        accept_failed(e).await;
                        continue;
                    }
                };
                let mut tcp = tcp;
                no_delay(&mut tcp);
                let acceptor = server.acceptor(front_end);
                let ready_tx = ready_tx.clone();
                tokio::spawn(async move {
                    if let Some(connection) = handshake(acceptor, tcp, remote).await {
                        // The server stopped taking connections when this fails; the connection just closes.
                        let _ = ready_tx.send(connection).await;
                    }
                });
            }
        });
        TlsIncoming {
            ready: ready_rx,
            local,
            accepting,
        }
    }
}

/// Turns Nagle's algorithm off on an accepted connection. An HTTP/2 answer goes out as several small frames
/// (headers, data, trailers); with Nagle on, the later ones wait for the client's delayed ACK, which adds
/// about 40 ms to every gRPC call.
pub fn no_delay(tcp: &mut TcpStream) {
    if let Err(e) = tcp.set_nodelay(true) {
        tracing::debug!(error = %e, "cannot set TCP_NODELAY");
    }
}

/// The ring provider, whose build needs no C toolchain beyond cc (aws-lc needs CMake). rustls marks it
/// deprecated because it has no post-quantum key exchange; classical X25519 and P-256 remain.
#[allow(deprecated)]
fn crypto_provider() -> Arc<rustls::crypto::CryptoProvider> {
    Arc::new(rustls::crypto::ring::default_provider())
}

fn build(files: &TlsFiles) -> Result<Configs> {
    let provider = crypto_provider();
    let chain = read_certificates(&files.cert, "TLS certificate")?;
    let key = PrivateKeyDer::from_pem_file(&files.key).map_err(|e| {
        Error::Config(format!(
            "cannot read the TLS key {}: {e}",
            files.key.display()
        ))
    })?;
    let verifier = match &files.client_ca {
        None => WebPkiClientVerifier::no_client_auth(),
        Some((ca, auth)) => {
            let mut roots = RootCertStore::empty();
            for certificate in read_certificates(ca, "client CA bundle")? {
                roots.add(certificate).map_err(|e| {
                    Error::Config(format!(
                        "client CA bundle {}: not a usable CA certificate: {e}",
                        ca.display()
                    ))
                })?;
            }
            let builder =
                WebPkiClientVerifier::builder_with_provider(roots.into(), provider.clone());
            let builder = match auth {
                ClientAuth::Required => builder,
                ClientAuth::Optional => builder.allow_unauthenticated(),
            };
            builder
                .build()
                .map_err(|e| Error::Config(format!("client CA bundle {}: {e}", ca.display())))?
        }
    };
    let config = ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| Error::Internal(format!("TLS protocol versions: {e}")))?
        .with_client_cert_verifier(verifier)
        .with_single_cert(chain, key)
        .map_err(|e| {
            Error::Config(format!(
                "TLS key {} does not go with the certificate {}: {e}",
                files.key.display(),
                files.cert.display()
            ))
        })?;
    let for_front_end = |front_end: FrontEnd| {
        let mut config = config.clone();
        config.alpn_protocols = front_end.alpn();
        Arc::new(config)
    };
    Ok(Configs {
        http: for_front_end(FrontEnd::Http),
        grpc: for_front_end(FrontEnd::Grpc),
    })
}

fn read_certificates(path: &Path, what: &str) -> Result<Vec<CertificateDer<'static>>> {
    let unreadable = |e: rustls::pki_types::pem::Error| {
        Error::Config(format!("cannot read the {what} {}: {e}", path.display()))
    };
    let certificates = CertificateDer::pem_file_iter(path)
        .map_err(unreadable)?
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(unreadable)?;
    if certificates.is_empty() {
        return Err(Error::Config(format!(
            "the {what} {} holds no PEM certificate",
            path.display()
        )));
    }
    Ok(certificates)
}

/// Errors of `accept` itself (not of one client): a connection reset before it was taken is nothing, running
/// out of file descriptors is worth a pause so the loop does not spin.
async fn accept_failed(e: io::Error) {
    use io::ErrorKind::{ConnectionAborted, ConnectionRefused, ConnectionReset};
    if !matches!(
        e.kind(),
        ConnectionAborted | ConnectionRefused | ConnectionReset
    ) {
        tracing::warn!(error = %e, "TLS listener cannot accept; retrying");
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
}

async fn handshake(
    acceptor: TlsAcceptor,
    tcp: TcpStream,
    remote: SocketAddr,
) -> Option<TlsConnection> {
    let local = tcp.local_addr().ok();
    let stream = match tokio::time::timeout(HANDSHAKE_TIMEOUT, acceptor.accept(tcp)).await {
        Ok(Ok(stream)) => stream,
        Ok(Err(e)) => {
            tracing::debug!(%remote, error = %e, "TLS handshake failed");
            return None;
        }
        Err(_) => {
            tracing::debug!(%remote, "TLS handshake timed out");
            return None;
        }
    };
    // The verifier has accepted the chain; its leaf names the client.
    let client = stream
        .get_ref()
        .1
        .peer_certificates()
        .and_then(|chain| chain.first())
        .map(|leaf| subject_of(leaf.as_ref()));
    let client = match client {
        None => None,
        Some(Ok(subject)) => {
            tracing::debug!(%remote, %subject, "TLS client certificate verified");
            Some(VerifiedClient { subject })
        }
        Some(Err(e)) => {
            tracing::debug!(%remote, error = %e, "verified client certificate has no readable subject");
            return None;
        }
    };
    if client.is_none() {
        tracing::debug!(%remote, "TLS connection without client certificate");
    }
    Some(TlsConnection {
        stream,
        info: ConnectionInfo {
            tcp: TcpConnectInfo {
                local_addr: local,
                remote_addr: Some(remote),
            },
            client,
        },
    })
}

/// The subject of a DER certificate as an RFC 4514 string (`CN=arm-7,O=Warehouse`): most specific name
/// first, attributes of one multi-valued name joined by `+`.
pub fn subject_of(der: &[u8]) -> Result<String> {
    use x509_parser::objects::{oid2abbrev, oid_registry};
    let (_, certificate) = x509_parser::parse_x509_certificate(der)
        .map_err(|e| Error::InvalidRequest(format!("not an X.509 certificate: {e}")))?;
    let names: Vec<_> = certificate.subject().iter().collect();
    let subject = names
        .iter()
        .rev()
        .map(|name| {
            name.iter()
                .map(|attribute| {
                    let kind = oid2abbrev(attribute.attr_type(), oid_registry())
                        .map(str::to_owned)
                        .unwrap_or_else(|_| attribute.attr_type().to_id_string());
                    let value = match attribute.as_str() {
                        Ok(text) => escape_rfc4514(text),
                        // RFC 4514 writes a value of no string type as `#` and the hex of its encoding.
                        Err(_) => format!("#{}", hex(attribute.as_slice())),
                    };
                    format!("{kind}={value}")
                })
                .collect::<Vec<_>>()
                .join("+")
        })
        .collect::<Vec<_>>()
        .join(",");
    Ok(subject)
}

fn escape_rfc4514(text: &str) -> String {
    let mut escaped = String::with_capacity(text.len());
    let last = text.chars().count().saturating_sub(1);
    for (i, c) in text.chars().enumerate() {
        match c {
            '"' | '+' | ',' | ';' | '<' | '>' | '\\' => {
                escaped.push('\\');
                escaped.push(c);
            }
            '#' if i == 0 => escaped.push_str("\\#"),
            ' ' if i == 0 || i == last => escaped.push_str("\\ "),
            '\0' => escaped.push_str("\\00"),
            c => escaped.push(c),
        }
    }
    escaped
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Connections whose handshake succeeded, for axum ([`Listener`]) and tonic (a `Stream` of connections).
pub struct TlsIncoming {
    ready: mpsc::Receiver<TlsConnection>,
    local: io::Result<SocketAddr>,
    accepting: tokio::task::JoinHandle<()>,
}

impl Drop for TlsIncoming {
    /// The servers drop their listener when they stop accepting; the port closes with it.
    fn drop(&mut self) {
        self.accepting.abort();
    }
}

impl Listener for TlsIncoming {
    type Io = TlsConnection;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        match self.ready.recv().await {
            Some(connection) => {
                let remote = connection
                    .info
                    .tcp
                    .remote_addr
                    .unwrap_or_else(|| SocketAddr::from(([0, 0, 0, 0], 0)));
                (connection, remote)
            }
            // The accept loop only ends when this listener is dropped, so this is never reached while serving.
            None => std::future::pending().await,
        }
    }

    fn local_addr(&self) -> io::Result<Self::Addr> {
        match &self.local {
            Ok(addr) => Ok(*addr),
            Err(e) => Err(io::Error::new(e.kind(), e.to_string())),
        }
    }
}

impl futures::Stream for TlsIncoming {
    type Item = io::Result<TlsConnection>;

    fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        self.ready.poll_recv(cx).map(|next| next.map(Ok))
    }
}

/// One TLS connection whose handshake succeeded, with what it proved about the client.
pub struct TlsConnection {
    stream: TlsStream<TcpStream>,
    info: ConnectionInfo,
}

impl TlsConnection {
    /// The client certificate's subject, when one was verified.
    pub fn verified_client(&self) -> Option<&VerifiedClient> {
        self.info.client.as_ref()
    }
}

/// What tonic attaches to each request of a connection; [`GrpcIdentityLayer`] turns it into the extensions
/// handlers read.
#[derive(Debug, Clone)]
pub struct ConnectionInfo {
    tcp: TcpConnectInfo,
    client: Option<VerifiedClient>,
}

impl Connected for TlsConnection {
    type ConnectInfo = ConnectionInfo;

    fn connect_info(&self) -> ConnectionInfo {
        self.info.clone()
    }
}

impl AsyncRead for TlsConnection {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_read(cx, buf)
    }
}

impl AsyncWrite for TlsConnection {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write(cx, buf)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }
}

/// Serves `service` on each connection of a [`TlsIncoming`] with the connection's [`VerifiedClient`] in every
/// request's extensions (the make-service of `axum::serve`).
#[derive(Clone)]
pub struct HttpIdentity<S>(pub S);

impl<'a, S: Clone> tower::Service<IncomingStream<'a, TlsIncoming>> for HttpIdentity<S> {
    type Response = WithVerifiedClient<S>;
    type Error = Infallible;
    type Future = Ready<std::result::Result<Self::Response, Infallible>>;

    fn poll_ready(&mut self, _cx: &mut Context<'_>) -> Poll<std::result::Result<(), Infallible>> {
        Poll::Ready(Ok(()))
    }

    fn call(&mut self, incoming: IncomingStream<'a, TlsIncoming>) -> Self::Future {
        ready(Ok(WithVerifiedClient {
            inner: self.0.clone(),
            client: incoming.io().verified_client().cloned(),
        }))
    }
}

/// A service with one connection's verified client added to each of its requests.
#[derive(Clone)]
pub struct WithVerifiedClient<S> {
    inner: S,
    client: Option<VerifiedClient>,
}

impl<S, B> tower::Service<axum::http::Request<B>> for WithVerifiedClient<S>
where
    S: tower::Service<axum::http::Request<B>>,
{
    type Response = S::Response;
    type Error = S::Error;
    type Future = S::Future;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<std::result::Result<(), S::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, mut request: axum::http::Request<B>) -> S::Future {
        if let Some(client) = &self.client {
            request.extensions_mut().insert(client.clone());
        }
        self.inner.call(request)
    }
}

/// Layer of the gRPC server: puts the [`VerifiedClient`] of a TLS connection into each request's extensions
/// (where tonic handlers find it with `request.extensions()`), and the peer address where
/// `request.remote_addr()` looks. Requests over plain TCP pass unchanged.
#[derive(Debug, Clone, Copy, Default)]
pub struct GrpcIdentityLayer;

impl<S> tower::Layer<S> for GrpcIdentityLayer {
    type Service = GrpcIdentity<S>;

    fn layer(&self, inner: S) -> GrpcIdentity<S> {
        GrpcIdentity(inner)
    }
}

#[derive(Debug, Clone)]
pub struct GrpcIdentity<S>(S);

impl<S, B> tower::Service<axum::http::Request<B>> for GrpcIdentity<S>
where
    S: tower::Service<axum::http::Request<B>>,
{
    type Response = S::Response;
    type Error = S::Error;
    type Future = S::Future;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<std::result::Result<(), S::Error>> {
        self.0.poll_ready(cx)
    }

    fn call(&mut self, mut request: axum::http::Request<B>) -> S::Future {
        if let Some(info) = request.extensions().get::<ConnectionInfo>().cloned() {
            request.extensions_mut().insert(info.tcp);
            if let Some(client) = info.client {
                request.extensions_mut().insert(client);
            }
        }
        self.0.call(request)
    }
}

/// Serves HTTP until `shutdown` resolves, over TLS; the same graceful shutdown as the plain listener.
pub async fn serve_http(
    incoming: TlsIncoming,
    app: axum::Router,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> io::Result<()> {
    axum::serve(incoming, HttpIdentity(app))
        .with_graceful_shutdown(shutdown)
        .await
}

#[cfg(test)]
mod tests {
    use super::*;

    fn certificate(names: &[(rcgen::DnType, &str)]) -> Vec<u8> {
        let mut params = rcgen::CertificateParams::new(vec!["localhost".into()]).unwrap();
        params.distinguished_name = rcgen::DistinguishedName::new();
        for (kind, value) in names {
            params.distinguished_name.push(kind.clone(), *value);
        }
        let key = rcgen::KeyPair::generate().unwrap();
        params.self_signed(&key).unwrap().der().to_vec()
    }

    #[test]
    fn subject_is_the_rfc4514_string_of_the_certificate_name() {
        let der = certificate(&[(rcgen::DnType::CommonName, "arm-7")]);
        assert_eq!(subject_of(&der).unwrap(), "CN=arm-7");
    }

    #[test]
    fn subject_lists_the_most_specific_name_first_and_escapes_specials() {
        let der = certificate(&[
            (rcgen::DnType::CountryName, "DE"),
            (rcgen::DnType::OrganizationName, "Warehouse, North"),
            (rcgen::DnType::CommonName, "arm-7"),
        ]);
        assert_eq!(
            subject_of(&der).unwrap(),
            "CN=arm-7,O=Warehouse\\, North,C=DE"
        );
    }

    #[test]
    fn subject_of_garbage_is_an_error() {
        assert!(subject_of(b"not a certificate").is_err());
    }

    #[test]
    fn escaping_covers_leading_hash_and_edge_spaces() {
        assert_eq!(escape_rfc4514("#a b "), "\\#a b\\ ");
        assert_eq!(escape_rfc4514(" x"), "\\ x");
        assert_eq!(escape_rfc4514("a+b;c<d>\"e\\"), "a\\+b\\;c\\<d\\>\\\"e\\\\");
    }

    struct Files {
        dir: tempfile::TempDir,
    }

    impl Files {
        fn new() -> Self {
            Self {
                dir: tempfile::tempdir().unwrap(),
            }
        }

        fn write(&self, name: &str, text: &str) -> std::path::PathBuf {
            let path = self.dir.path().join(name);
            std::fs::write(&path, text).unwrap();
            path
        }
    }

    fn server_pair() -> (String, String) {
        let key = rcgen::KeyPair::generate().unwrap();
        let params = rcgen::CertificateParams::new(vec!["localhost".into()]).unwrap();
        (params.self_signed(&key).unwrap().pem(), key.serialize_pem())
    }

    fn tls_files(cert: std::path::PathBuf, key: std::path::PathBuf) -> TlsFiles {
        TlsFiles {
            cert,
            key,
            client_ca: None,
        }
    }

    #[test]
    fn a_matching_certificate_and_key_load() {
        let files = Files::new();
        let (cert, key) = server_pair();
        let server = TlsServer::load(tls_files(
            files.write("c.pem", &cert),
            files.write("k.pem", &key),
        ))
        .unwrap();
        assert!(!server.verifies_clients());
        server.reload().unwrap();
    }

    #[test]
    fn a_key_of_another_certificate_is_refused_naming_both_files() {
        let files = Files::new();
        let (cert, _) = server_pair();
        let (_, other_key) = server_pair();
        let error = TlsServer::load(tls_files(
            files.write("c.pem", &cert),
            files.write("k.pem", &other_key),
        ))
        .err()
        .unwrap()
        .to_string();
        assert!(
            error.contains("k.pem") && error.contains("c.pem"),
            "{error}"
        );
    }

    #[test]
    fn an_unreadable_or_empty_file_is_refused_naming_it() {
        let files = Files::new();
        let (cert, key) = server_pair();
        let key_path = files.write("k.pem", &key);
        let missing = files.dir.path().join("missing.pem");
        let error = TlsServer::load(tls_files(missing, key_path.clone()))
            .err()
            .unwrap()
            .to_string();
        assert!(error.contains("missing.pem"), "{error}");
        let empty = files.write("empty.pem", "");
        let error = TlsServer::load(tls_files(empty, key_path))
            .err()
            .unwrap()
            .to_string();
        assert!(error.contains("empty.pem"), "{error}");
        let error = TlsServer::load(tls_files(
            files.write("c.pem", &cert),
            files.write("nokey.pem", &cert),
        ))
        .err()
        .unwrap()
        .to_string();
        assert!(error.contains("nokey.pem"), "{error}");
    }

    #[test]
    fn a_failed_reload_keeps_the_old_certificates() {
        let files = Files::new();
        let (cert, key) = server_pair();
        let cert_path = files.write("c.pem", &cert);
        let server =
            TlsServer::load(tls_files(cert_path.clone(), files.write("k.pem", &key))).unwrap();
        let before = server.configs.read().http.clone();
        std::fs::write(&cert_path, "").unwrap();
        assert!(server.reload().is_err());
        assert!(Arc::ptr_eq(&before, &server.configs.read().http));
    }
}
