# API server plus a separate worker sharing one data volume (one SQLite database). The worker image
# carries CPU torch, so it runs adaptation jobs as well as ingestion.
services:
  api:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: vnps:latest
    command: ["serve", "--no-worker"]
    ports:
      - "127.0.0.1:8000:8000"
    environment:
      VNPS_AUTH: "true"
      VNPS_MAX_SESSIONS: "32"
    volumes:
      - vnps-data:/data
    restart: unless-stopped

  worker:
    build:
      context: ..
      dockerfile: docker/Dockerfile
      args:
        WITH_TRAINING: "true"
    image: vnps-worker:latest
    command: ["worker"]
    depends_on:
      - api
    volumes:
      - vnps-data:/data
    restart: unless-stopped

volumes:
  vnps-data:
