//! The flags every lore program that calls a server takes: its key and how to reach it over HTTPS.

use std::path::PathBuf;

use clap::Args;

use crate::http::{self, TlsFiles};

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

    /// Makes every later HTTP request of this process use these files and this key; a file that cannot be
    /// read fails here, before any request.
    pub fn apply(&self) -> anyhow::Result<()> {
        http::use_tls(self.tls())?;
        if let Some(key) = self.api_key.clone() {
            http::set_api_key(key);
        }
        Ok(())
    }
}
