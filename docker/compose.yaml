# API server plus a separate ingestion worker sharing one data volume (one SQLite database).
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
    image: vnps:latest
    command: ["worker"]
    depends_on:
      - api
    volumes:
      - vnps-data:/data
    restart: unless-stopped

volumes:
  vnps-data:
