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
    volumes:
      - lore-data:/var/lib/lore
    stop_grace_period: 30s
    restart: unless-stopped
volumes:
  lore-data:
