# The MLflow tracking server of compose.yaml: the stock image has neither a PostgreSQL driver
# nor boto3, so this one installs MLflow with both, at the versions the tests run
# (tests/api/test_compose.py keeps these pins equal to the installed ones).
#   docker build -f docker/mlflow.Dockerfile -t contactlab-mlflow docker
FROM python:3.11-slim

ARG MLFLOW_VERSION=3.18.0
ARG PSYCOPG_VERSION=3.3.10
ARG BOTO3_VERSION=1.45.1
ENV PIP_NO_CACHE_DIR=1 PYTHONUNBUFFERED=1

RUN pip install "mlflow==${MLFLOW_VERSION}" "psycopg[binary]==${PSYCOPG_VERSION}" \
        "boto3==${BOTO3_VERSION}" \
    && useradd --create-home mlflow
USER mlflow
EXPOSE 5000
CMD ["mlflow", "server", "--host", "0.0.0.0", "--port", "5000"]
