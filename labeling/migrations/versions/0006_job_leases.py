"""Jobs get a lease (a claim token and an expiry), and one live job per kind and key.

Revision ID: 0006
Revises: 0005
"""

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None

LIVE = sa.text("state != 'failed'")


def upgrade() -> None:
    with op.batch_alter_table("jobs") as batch:  # batch: SQLite cannot ALTER a table in place
        batch.add_column(sa.Column("claim_token", sa.String(32), nullable=True))
        batch.add_column(sa.Column("lease_expires_at", sa.DateTime(timezone=True), nullable=True))
    # Jobs left running have no lease: the first worker to look fails them, with the reason.
    # Live duplicates of one key (a race the old lock-based submit could lose) keep the newest.
    op.execute(
        "UPDATE jobs SET state = 'failed', error = 'superseded by a newer job with the same key'"
        " WHERE state != 'failed' AND id NOT IN (SELECT id FROM (SELECT id, ROW_NUMBER() OVER"
        " (PARTITION BY kind, key ORDER BY created_at DESC, id) AS n FROM jobs"
        " WHERE state != 'failed') AS ranked WHERE n = 1)"
    )
    op.create_index(
        "uq_jobs_live_key",
        "jobs",
        ["kind", "key"],
        unique=True,
        sqlite_where=LIVE,
        postgresql_where=LIVE,
    )


def downgrade() -> None:
    op.drop_index("uq_jobs_live_key", table_name="jobs")
    with op.batch_alter_table("jobs") as batch:
        batch.drop_column("lease_expires_at")
        batch.drop_column("claim_token")
