//! Certificates for TLS tests, made afresh in a temporary directory: a CA, a server certificate for
//! `localhost` and 127.0.0.1, a client certificate `CN=arm-7` of that CA, and a client certificate of a
//! different CA.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};

pub struct Pki {
    dir: tempfile::TempDir,
}

/// A certificate and its key, as PEM files.
pub struct Pair {
    pub cert: PathBuf,
    pub key: PathBuf,
}

impl Pair {
    /// The certificate followed by its key, as reqwest's `Identity::from_pem` wants them.
    pub fn identity_pem(&self) -> Vec<u8> {
        let mut pem = std::fs::read(&self.cert).unwrap();
        pem.extend(std::fs::read(&self.key).unwrap());
        pem
    }
}

fn new_ca(name: &str) -> (String, Issuer<'static, KeyPair>) {
    let mut params = CertificateParams::new(Vec::<String>::new()).unwrap();
    params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    params.distinguished_name = DistinguishedName::new();
    params.distinguished_name.push(DnType::CommonName, name);
    params.key_usages = vec![
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::CrlSign,
        KeyUsagePurpose::DigitalSignature,
    ];
    let key = KeyPair::generate().unwrap();
    let pem = params.self_signed(&key).unwrap().pem();
    (pem, Issuer::new(params, key))
}

impl Pki {
    pub fn new() -> Self {
        let dir = tempfile::tempdir().unwrap();
        let (ca_pem, ca) = new_ca("lore test CA");
        let (stranger_ca_pem, stranger_ca) = new_ca("some other CA");
        std::fs::write(dir.path().join("ca.pem"), ca_pem).unwrap();
        std::fs::write(dir.path().join("other-ca.pem"), stranger_ca_pem).unwrap();
        let pki = Self { dir };
        pki.leaf("server", &["localhost", "127.0.0.1"], "localhost", &ca);
        pki.leaf("arm-7", &[], "arm-7", &ca);
        pki.leaf("stranger", &[], "arm-7", &stranger_ca);
        pki
    }

    fn leaf(&self, file: &str, names: &[&str], common_name: &str, issuer: &Issuer<'_, KeyPair>) {
        let names: Vec<String> = names.iter().map(|n| n.to_string()).collect();
        let mut params = CertificateParams::new(names).unwrap();
        params.distinguished_name = DistinguishedName::new();
        params
            .distinguished_name
            .push(DnType::CommonName, common_name);
        let key = KeyPair::generate().unwrap();
        let cert = params.signed_by(&key, issuer).unwrap();
        std::fs::write(self.path(&format!("{file}.pem")), cert.pem()).unwrap();
        std::fs::write(self.path(&format!("{file}-key.pem")), key.serialize_pem()).unwrap();
    }

    pub fn path(&self, file: &str) -> PathBuf {
        self.dir.path().join(file)
    }

    pub fn dir(&self) -> &Path {
        self.dir.path()
    }

    /// The CA that signed the server's and `arm-7`'s certificates.
    pub fn ca(&self) -> PathBuf {
        self.path("ca.pem")
    }

    pub fn ca_pem(&self) -> Vec<u8> {
        std::fs::read(self.ca()).unwrap()
    }

    pub fn server(&self) -> Pair {
        self.pair("server")
    }

    /// `CN=arm-7`, signed by [`Pki::ca`].
    pub fn client(&self) -> Pair {
        self.pair("arm-7")
    }

    /// Also `CN=arm-7`, but signed by a CA the server does not trust.
    pub fn stranger(&self) -> Pair {
        self.pair("stranger")
    }

    fn pair(&self, name: &str) -> Pair {
        Pair {
            cert: self.path(&format!("{name}.pem")),
            key: self.path(&format!("{name}-key.pem")),
        }
    }
}
