# contactlab: the API, web UI and worker, CPU-only.
#   docker build -f docker/Dockerfile -t contactlab .
# TORCH_INDEX_URL may point pip at a CPU-only torch wheel index (the default index serves a
# CUDA build of several GB on Linux).
FROM python:3.11-slim

ARG TORCH_VERSION=2.13.0
ARG TORCH_INDEX_URL=""
ENV PIP_NO_CACHE_DIR=1 PYTHONUNBUFFERED=1 CONTACTLAB_DATA_DIR=/data

WORKDIR /app
RUN if [ -n "$TORCH_INDEX_URL" ]; then \
        pip install --index-url "$TORCH_INDEX_URL" "torch==${TORCH_VERSION}"; \
    else \
        pip install "torch==${TORCH_VERSION}"; \
    fi
COPY pyproject.toml README.md constraints.txt ./
COPY dataset ./dataset
COPY ingest ./ingest
COPY labeling ./labeling
COPY trainer ./trainer
COPY api ./api
RUN pip install -c constraints.txt ".[train]"

RUN useradd --create-home contactlab && mkdir -p /data && chown contactlab /data
USER contactlab
VOLUME /data
EXPOSE 8000
CMD ["contactlab", "serve", "--host", "0.0.0.0", "--port", "8000", "--no-worker"]
