//! The TLS layer on its own, over loopback: what a verified client certificate puts into requests of both
//! front-ends, and that bad handshakes and shutdown leave the listener as they should. The routers here are
//! test-only; the real ones are served the same way by `api::server`.

use std::sync::{Arc, Mutex};

use axum::routing::get;
use axum::{Extension, Router};
use lore::api::identity::VerifiedClient;
use lore::api::tls::{self, FrontEnd, GrpcIdentityLayer, TlsServer};
use lore::config::{ClientAuth, TlsFiles};
use tokio::io::AsyncWriteExt;
use tokio::net::TcpListener;
use tonic::transport::server::TcpConnectInfo;

use crate::pki::{Pair, Pki};

fn server(pki: &Pki, auth: ClientAuth) -> Arc<TlsServer> {
    let files = pki.server();
    TlsServer::load(TlsFiles {
        cert: files.cert,
        key: files.key,
        client_ca: Some((pki.ca(), auth)),
    })
    .unwrap()
}

fn client(pki: &Pki, identity: Option<&Pair>) -> reqwest::Client {
    let mut builder = reqwest::Client::builder()
        .add_root_certificate(reqwest::Certificate::from_pem(&pki.ca_pem()).unwrap());
    if let Some(pair) = identity {
        builder = builder.identity(reqwest::Identity::from_pem(&pair.identity_pem()).unwrap());
    }
    builder.build().unwrap()
}

/// Answers with the subject of the verified client, or `anonymous`.
fn whoami() -> Router {
    Router::new().route(
        "/whoami",
        get(|client: Option<Extension<VerifiedClient>>| async move {
            client.map_or("anonymous".to_string(), |Extension(c)| c.subject)
        }),
    )
}

async fn serve_whoami(
    tls: &Arc<TlsServer>,
) -> (
    String,
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<std::io::Result<()>>,
) {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let url = format!(
        "https://localhost:{}/whoami",
        listener.local_addr().unwrap().port()
    );
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let serving = tokio::spawn(tls::serve_http(
        tls.incoming(listener, FrontEnd::Http),
        whoami(),
        async move {
            let _ = stopped.await;
        },
    ));
    (url, stop, serving)
}

async fn text(client: &reqwest::Client, url: &str) -> reqwest::Result<String> {
    client.get(url).send().await?.text().await
}

#[tokio::test]
async fn the_verified_client_reaches_an_http_handler() {
    let pki = Pki::new();
    let tls = server(&pki, ClientAuth::Optional);
    let (url, stop, serving) = serve_whoami(&tls).await;

    let admitted = text(&client(&pki, Some(&pki.client())), &url)
        .await
        .unwrap();
    assert_eq!(admitted, "CN=arm-7");
    // Optional client authentication: no certificate is served anonymously, a bad one is still refused.
    let anonymous = text(&client(&pki, None), &url).await.unwrap();
    assert_eq!(anonymous, "anonymous");
    assert!(text(&client(&pki, Some(&pki.stranger())), &url)
        .await
        .is_err());

    stop.send(()).unwrap();
    serving.await.unwrap().unwrap();
}

#[tokio::test]
async fn a_failed_handshake_leaves_the_listener_serving_and_shutdown_ends_it() {
    let pki = Pki::new();
    let tls = server(&pki, ClientAuth::Required);
    let (url, stop, serving) = serve_whoami(&tls).await;
    let port = url
        .split(':')
        .nth(2)
        .unwrap()
        .split('/')
        .next()
        .unwrap()
        .to_string();

    let mut garbage = tokio::net::TcpStream::connect(format!("127.0.0.1:{port}"))
        .await
        .unwrap();
    garbage.write_all(b"GET / HTTP/1.1\r\n\r\n").await.unwrap();
    // A silent client that never finishes its handshake must not hold up the others either.
    let _idle = tokio::net::TcpStream::connect(format!("127.0.0.1:{port}"))
        .await
        .unwrap();
    assert!(
        text(&client(&pki, None), &url).await.is_err(),
        "required mode"
    );
    let admitted = text(&client(&pki, Some(&pki.client())), &url)
        .await
        .unwrap();
    assert_eq!(admitted, "CN=arm-7");

    stop.send(()).unwrap();
    serving.await.unwrap().unwrap();
    assert!(
        tokio::net::TcpStream::connect(format!("127.0.0.1:{port}"))
            .await
            .is_err(),
        "the port closes when the server stops"
    );
}

/// What a gRPC service saw of one request: the verified client, and whether the peer address was there.
type Seen = (Option<VerifiedClient>, bool);

#[tokio::test]
async fn the_verified_client_and_peer_address_reach_grpc_services() {
    let pki = Pki::new();
    let tls = server(&pki, ClientAuth::Required);
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let port = listener.local_addr().unwrap().port();
    let seen: Arc<Mutex<Vec<Seen>>> = Arc::default();
    let record = {
        let seen = seen.clone();
        tower::util::MapRequestLayer::new(move |request: axum::http::Request<tonic::body::Body>| {
            seen.lock().unwrap().push((
                request.extensions().get::<VerifiedClient>().cloned(),
                request.extensions().get::<TcpConnectInfo>().is_some(),
            ));
            request
        })
    };
    let (_reporter, health) = tonic_health::server::health_reporter();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let serving = tokio::spawn(
        tonic::transport::Server::builder()
            .layer(GrpcIdentityLayer)
            .layer(record)
            .add_service(health)
            .serve_with_incoming_shutdown(tls.incoming(listener, FrontEnd::Grpc), async move {
                let _ = stopped.await;
            }),
    );

    let client = pki.client();
    let config = tonic::transport::ClientTlsConfig::new()
        .ca_certificate(tonic::transport::Certificate::from_pem(pki.ca_pem()))
        .domain_name("localhost")
        .identity(tonic::transport::Identity::from_pem(
            std::fs::read(&client.cert).unwrap(),
            std::fs::read(&client.key).unwrap(),
        ));
    let channel = tonic::transport::Endpoint::from_shared(format!("https://127.0.0.1:{port}"))
        .unwrap()
        .tls_config(config)
        .unwrap()
        .connect()
        .await
        .unwrap();
    tonic_health::pb::health_client::HealthClient::new(channel)
        .check(tonic_health::pb::HealthCheckRequest::default())
        .await
        .unwrap();
    let seen = seen.lock().unwrap().clone();
    assert_eq!(
        seen,
        vec![(
            Some(VerifiedClient {
                subject: "CN=arm-7".into()
            }),
            true
        )]
    );

    stop.send(()).unwrap();
    serving.await.unwrap().unwrap();
}
