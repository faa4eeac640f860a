-- Run once, on the first start of an empty PostgreSQL volume: MLflow gets a database of its
-- own. MLflow and contactlab both keep their schema with Alembic, in a table named
-- alembic_version; in one database each would read the other's history as its own.
CREATE DATABASE mlflow OWNER contactlab;
