"""Automatic retraining: the policy and the history of retrains.

Revision ID: 0004
Revises: 0003
"""

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "retrain_policy",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("policy", sa.JSON, nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
    )
    op.create_table(
        "retrain_events",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("reason", sa.String(512), nullable=False),
        sa.Column("new_windows", sa.Integer, nullable=False),
        sa.Column("label_revision", sa.Integer, nullable=False),
        sa.Column("job_id", sa.String(32), nullable=False),
    )


def downgrade() -> None:
    op.drop_table("retrain_events")
    op.drop_table("retrain_policy")
