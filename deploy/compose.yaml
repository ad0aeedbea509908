# docker compose up -d   (see deploy/README.md)
# The service binds all interfaces inside the container, so it refuses to start without API keys: create
# deploy/secrets/api-keys.toml first (`lore keys new --name NAME --role ROLE` prints a key once and the line to
# add; see docs/security.md). The file reaches the container as a secret, never as an image layer or variable.
services:
  lore:
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    image: lore:latest
    ports:
      - "8080:8080"
      - "50051:50051"
    environment:
      RUST_LOG: info
      LORE_LOG_FORMAT: json
      LORE_API_KEYS: /run/secrets/lore-api-keys
      # TLS (docs/security.md): add the certificate and key (and a client CA for mutual TLS) as secrets below
      # and name them:
      # LORE_TLS_CERT: /run/secrets/lore-tls-cert
      # LORE_TLS_KEY: /run/secrets/lore-tls-key
      # LORE_TLS_CLIENT_CA: /run/secrets/lore-tls-client-ca
    secrets:
      - lore-api-keys
    volumes:
      - lore-data:/var/lib/lore
    stop_grace_period: 30s
    restart: unless-stopped
secrets:
  lore-api-keys:
    file: ./secrets/api-keys.toml
volumes:
  lore-data:
