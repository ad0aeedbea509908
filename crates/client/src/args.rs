//! The flags every lore program that calls a server takes: its key and how to reach it over HTTPS.

use std::path::PathBuf;

use clap::Args;

use crate::http::{Client, TlsFiles};

#[derive(Args, Debug, Clone, Default)]
pub struct ClientArgs {
    /// PEM CA bundle to trust for the server's certificate (no built-in roots are trusted).
    #[arg(long, global = true, env = "LORE_CA_CERT")]
    pub ca_cert: Option<PathBuf>,
    /// PEM client certificate, for a server that verifies clients (mutual TLS); needs `--client-key`.
    #[arg(long, global = true, env = "LORE_CLIENT_CERT")]
    pub client_cert: Option<PathBuf>,
    /// PEM private key of `--client-cert`.
    #[arg(long, global = true, env = "LORE_CLIENT_KEY")]
    pub client_key: Option<PathBuf>,
    /// API key the client commands send (`authorization: Bearer`); see `lore keys new`.
    #[arg(long, env = "LORE_API_KEY", global = true, hide_env_values = true)]
    pub api_key: Option<String>,
}

impl ClientArgs {
    pub fn tls(&self) -> TlsFiles {
        TlsFiles {
            ca_cert: self.ca_cert.clone(),
            client_cert: self.client_cert.clone(),
            client_key: self.client_key.clone(),
        }
    }

    /// Fails when a TLS file cannot be read or the key cannot be sent, before any command runs.
    pub fn check(&self) -> anyhow::Result<()> {
        self.client("http://localhost").map(drop)
    }

    /// The server at `base`, reached with these files and this key.
    pub fn client(&self, base: &str) -> anyhow::Result<Client> {
        Client::new(base, &self.tls(), self.api_key.as_deref())
    }
}
