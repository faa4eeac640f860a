# A lab deployment: API + UI, a separate worker, PostgreSQL, MinIO (S3) and an MLflow server.
# The MLflow image needs psycopg2 and boto3 for this backend and artifact store; pin an image
# that has them (or build one FROM it) before relying on this file.
#   docker compose -f docker/compose.yaml up --build
# Change the passwords below (or put them in an .env file) before exposing anything.
name: contactlab

# Raw logs and Delta tables live in MinIO (s3://contactlab/data); the "data" volume keeps the
# local writer locks and the cache of logs a worker ingests. Table writers take turns through
# those locks, so api and worker share the volume. MLflow's artifacts go to s3://mlflow through
# the MLflow server.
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
    image: postgres:16
    environment:
      POSTGRES_USER: contactlab
      POSTGRES_PASSWORD: contactlab
      POSTGRES_DB: contactlab
    volumes:
      - postgres:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U contactlab -d contactlab"]
      interval: 5s
      retries: 20

  minio:
    image: minio/minio:latest
    command: server /data --console-address :9001
    environment:
      MINIO_ROOT_USER: contactlab
      MINIO_ROOT_PASSWORD: contactlab-secret
    volumes:
      - minio:/data
    ports:
      - "127.0.0.1:9001:9001"

  buckets:
    image: minio/mc:latest
    depends_on:
      - minio
    entrypoint: >
      /bin/sh -c "until mc alias set lab http://minio:9000 contactlab contactlab-secret; do sleep 1; done;
      mc mb --ignore-existing lab/contactlab lab/mlflow"

  mlflow:
    image: ghcr.io/mlflow/mlflow:latest
    command: >
      mlflow server --host 0.0.0.0 --port 5000
      --backend-store-uri postgresql://contactlab:contactlab@postgres:5432/contactlab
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
      - data:/data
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
      - data:/data
    depends_on:
      postgres:
        condition: service_healthy
      mlflow:
        condition: service_started

volumes:
  postgres:
  minio:
  data:
