"""Index label revisions by run and start, for overlap checks.

Revision ID: 0003
Revises: 0002
"""

from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_index("ix_label_revisions_run_span", "label_revisions", ["run_id", "start_ns"])


def downgrade() -> None:
    op.drop_index("ix_label_revisions_run_span", "label_revisions")
