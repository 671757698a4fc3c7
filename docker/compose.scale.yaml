# At scale: PostgreSQL + pgvector holds the regions, vectors, job queue, API keys and the live feed; two API
# replicas and two workers share it and one data volume (uploads and working rasters). A load balancer in
# front of the API must keep a WebSocket on the replica that accepted it (a stream's session lives there);
# every other request may go to either.
services:
  db:
    image: pgvector/pgvector:pg16
    environment:
      POSTGRES_USER: vnps
      POSTGRES_PASSWORD: vnps
      POSTGRES_DB: vnps
    volumes:
      - vnps-db:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U vnps -d vnps"]
      interval: 5s
      timeout: 5s
      retries: 12
    restart: unless-stopped

  api:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: vnps:latest
    command: ["serve", "--no-worker"]
    deploy:
      replicas: 2
    ports:
      - "127.0.0.1:8000-8001:8000"
    environment:
      VNPS_AUTH: "true"
      VNPS_MAX_SESSIONS: "32"
      VNPS_DATABASE_URL: postgresql://vnps:vnps@db/vnps
    depends_on:
      db:
        condition: service_healthy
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
    deploy:
      replicas: 2
    environment:
      VNPS_DATABASE_URL: postgresql://vnps:vnps@db/vnps
    depends_on:
      db:
        condition: service_healthy
    volumes:
      - vnps-data:/data
    restart: unless-stopped

volumes:
  vnps-data:
  vnps-db:
