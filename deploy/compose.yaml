# docker compose up -d   (see deploy/README.md)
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
      # TLS (docs/security.md): mount the certificates read-only and name them, e.g.
      # LORE_TLS_CERT: /run/secrets/lore/server.pem
      # LORE_TLS_KEY: /run/secrets/lore/server-key.pem
      # LORE_TLS_CLIENT_CA: /run/secrets/lore/client-ca.pem   # mutual TLS
    volumes:
      - lore-data:/var/lib/lore
      # - ./certs:/run/secrets/lore:ro
    stop_grace_period: 30s
    restart: unless-stopped
volumes:
  lore-data:
