# The MLflow tracking server of compose.yaml: the stock image has neither a PostgreSQL driver
# nor boto3, so this one installs MLflow with both, at the versions of constraints.txt, the
# file the tests' environment is installed with (tests/api/test_compose.py checks both).
#   docker build -f docker/mlflow.Dockerfile -t contactlab-mlflow .
FROM python:3.11-slim

ENV PIP_NO_CACHE_DIR=1 PYTHONUNBUFFERED=1

COPY constraints.txt /tmp/constraints.txt
RUN pip install -c /tmp/constraints.txt mlflow "psycopg[binary]" boto3 \
    && useradd --create-home mlflow
USER mlflow
EXPOSE 5000
CMD ["mlflow", "server", "--host", "0.0.0.0", "--port", "5000"]
