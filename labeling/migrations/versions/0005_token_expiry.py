"""Tokens get a public id (to list and revoke them), an optional expiry and a revocation time.

Revision ID: 0005
Revises: 0004
"""

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("tokens") as batch:  # batch: SQLite cannot ALTER a column
        batch.add_column(sa.Column("id", sa.String(16), nullable=True))
        batch.add_column(sa.Column("expires_at", sa.DateTime(timezone=True), nullable=True))
        batch.add_column(sa.Column("revoked_at", sa.DateTime(timezone=True), nullable=True))
    # Existing tokens are named by a prefix of their hash: unique in practice, and it says
    # nothing about the secret.
    op.execute("UPDATE tokens SET id = substr(token_hash, 1, 16)")
    with op.batch_alter_table("tokens") as batch:
        batch.alter_column("id", existing_type=sa.String(16), nullable=False)
        batch.create_unique_constraint("uq_tokens_id", ["id"])


def downgrade() -> None:
    with op.batch_alter_table("tokens") as batch:
        batch.drop_constraint("uq_tokens_id", type_="unique")
        batch.drop_column("revoked_at")
        batch.drop_column("expires_at")
        batch.drop_column("id")
