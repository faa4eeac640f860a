# A lab deployment: API + UI, a separate worker, PostgreSQL, MinIO (S3) and an MLflow server.
#   docker compose -f docker/compose.yaml up --build
# tests/api/deployment/test_compose.py checks that this file runs what the tests run (the services, their
# commands and variables); no Docker engine was available to build or start it.
# Change the passwords below (or put them in an .env file) before exposing anything.
name: contactlab

# Raw logs and Delta tables live in MinIO (s3://contactlab/data): writers commit with
# conditional puts and need no shared folder, so api and worker each have a volume of their
# own (uploads in flight, the cache of logs a worker ingests). Jobs are leased in PostgreSQL:
# more workers (`docker compose up --scale worker=3`) share the queue. MLflow's artifacts go to
# s3://mlflow through the MLflow server, whose database is its own (postgres-init.sql).
x-contactlab-env: &contactlab-env
  CONTACTLAB_DATA_DIR: /data
  CONTACTLAB_DATABASE_URL: postgresql+psycopg://contactlab:contactlab@postgres:5432/contactlab
  CONTACTLAB_MLFLOW_URI: http://mlflow:5000
  CONTACTLAB_STORAGE_URL: s3://contactlab/data
  AWS_ENDPOINT_URL: http://minio:9000
  AWS_ACCESS_KEY_ID: contactlab
  AWS_SECRET_ACCESS_KEY: contactlab-secret
  AWS_REGION: us-east-1

services:
  postgres:
    image: postgres:16.4
    environment:
      POSTGRES_USER: contactlab
      POSTGRES_PASSWORD: contactlab
      POSTGRES_DB: contactlab
    volumes:
      - postgres:/var/lib/postgresql/data
      - ./postgres-init.sql:/docker-entrypoint-initdb.d/mlflow.sql:ro
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U contactlab -d contactlab"]
      interval: 5s
      retries: 20

  minio:
    image: minio/minio:RELEASE.2025-04-22T22-12-26Z
    command: server /data --console-address :9001
    environment:
      MINIO_ROOT_USER: contactlab
      MINIO_ROOT_PASSWORD: contactlab-secret
    volumes:
      - minio:/data
    ports:
      - "127.0.0.1:9001:9001"

  buckets:
    image: minio/mc:RELEASE.2025-04-16T18-13-26Z
    depends_on:
      - minio
    entrypoint: >
      /bin/sh -c "until mc alias set lab http://minio:9000 contactlab contactlab-secret; do sleep 1; done;
      mc mb --ignore-existing lab/contactlab lab/mlflow"

  mlflow:
    build:
      context: ..
      dockerfile: docker/mlflow.Dockerfile
    command: >
      mlflow server --host 0.0.0.0 --port 5000 --workers 1
      --backend-store-uri postgresql+psycopg://contactlab:contactlab@postgres:5432/mlflow
      --artifacts-destination s3://mlflow
    environment:
      AWS_ACCESS_KEY_ID: contactlab
      AWS_SECRET_ACCESS_KEY: contactlab-secret
      MLFLOW_S3_ENDPOINT_URL: http://minio:9000
    depends_on:
      postgres:
        condition: service_healthy
      buckets:
        condition: service_completed_successfully

  api:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    command: ["contactlab", "serve", "--host", "0.0.0.0", "--port", "8000", "--no-worker"]
    environment: *contactlab-env
    volumes:
      - api-data:/data
    ports:
      - "127.0.0.1:8000:8000"
    depends_on:
      postgres:
        condition: service_healthy
      buckets:
        condition: service_completed_successfully
      mlflow:
        condition: service_started

  worker:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    command: ["contactlab", "worker"]
    environment: *contactlab-env
    volumes:
      - /data  # its own, per container: nothing is shared but PostgreSQL, MinIO and MLflow
    depends_on:
      postgres:
        condition: service_healthy
      mlflow:
        condition: service_started

volumes:
  postgres:
  minio:
  api-data:
