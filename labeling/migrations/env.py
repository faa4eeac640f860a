"""Alembic environment: runs on the connection handed over by ``labeling.db.migrate``.

The one history covers every table declared on ``Base``: the label store's, and the job tables
``api.jobs.models`` declares on it. Upgrading runs the migration scripts alone; the metadata is
for comparing models with the schema, where the caller has imported the job models too.
"""

from alembic import context

from labeling.models import Base

connection = context.config.attributes["connection"]
context.configure(connection=connection, target_metadata=Base.metadata)
with context.begin_transaction():
    context.run_migrations()
