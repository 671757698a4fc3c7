# VNPS service image: the API server and the ingestion worker run on onnxruntime (no torch).
# Build with --build-arg WITH_TRAINING=true for a worker that also runs adaptation jobs (CPU torch).
FROM python:3.11-slim-bookworm AS runtime

ARG WITH_TRAINING=false

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    VNPS_DATA_DIR=/data \
    VNPS_HOST=0.0.0.0 \
    VNPS_PORT=8000 \
    VNPS_MIGRATIONS_DIR=/srv/vnps/migrations \
    VNPS_STATIC_DIR=/srv/vnps/static

WORKDIR /srv/vnps

# jemalloc: `vnps serve` runs on it when installed (VNPS_ALLOCATOR=auto): freed frame buffers go back
RUN apt-get update \
    && apt-get install -y --no-install-recommends libjemalloc2=5.3.0-1 \
    && rm -rf /var/lib/apt/lists/*

# Install dependencies first (better layer caching), then the package itself.
COPY pyproject.toml README.md ./
COPY app ./app
COPY workers ./workers
RUN pip install "pip>=24,<27" && pip install .  # the package pins its own dependency ranges
# the CPU build of torch from its own index: the default PyPI wheel pulls gigabytes of CUDA libraries
RUN if [ "$WITH_TRAINING" = "true" ]; then \
        pip install --index-url https://download.pytorch.org/whl/cpu "torch==2.13.0" \
        && pip install "onnx==1.23.2"; \
    fi

COPY migrations ./migrations
COPY static ./static

RUN useradd --system --uid 10001 --home-dir /data vnps \
    && mkdir -p /data && chown vnps /data
USER 10001
VOLUME ["/data"]
EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=20s --retries=3 \
    CMD ["python", "-c", "import urllib.request,sys; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4); sys.exit(0)"]

ENTRYPOINT ["vnps"]
CMD ["serve"]
