"""The runs table on SQLite and PostgreSQL, and migrations matching the models."""

from __future__ import annotations

import uuid

import sqlalchemy as sa
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext

from api.services.ingest import ingest_path
from api.services.settings import Settings
from api.services.workspace import Workspace
from labeling import Base, list_runs, make_engine, migrate
from labeling.db import MIGRATIONS, SCHEMA_REVISION, current_revision


def test_migrations_create_exactly_the_models_schema(tmp_path):
    engine = make_engine(f"sqlite:///{tmp_path / 'db.sqlite'}")
    migrate(engine)
    with engine.connect() as conn:
        assert compare_metadata(MigrationContext.configure(conn), Base.metadata) == []
        assert conn.execute(sa.text("PRAGMA journal_mode")).scalar() == "wal"


def test_schema_revision_constant_is_alembics_head(tmp_path):
    from alembic.config import Config
    from alembic.script import ScriptDirectory

    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS))
    assert ScriptDirectory.from_config(config).get_current_head() == SCHEMA_REVISION
    engine = make_engine(f"sqlite:///{tmp_path / 'db.sqlite'}")
    assert current_revision(engine) is None
    migrate(engine)
    assert current_revision(engine) == SCHEMA_REVISION


def test_ingest_records_runs_in_postgresql(postgres_url, tmp_path, log_file):
    schema = f"t{uuid.uuid4().hex[:10]}"  # a schema of our own, dropped afterwards
    admin = sa.create_engine(postgres_url)
    with admin.begin() as conn:
        conn.execute(sa.text(f"CREATE SCHEMA {schema}"))
    url = sa.make_url(postgres_url).update_query_dict({"options": f"-csearch_path={schema}"})
    try:
        ws = Workspace(
            Settings(data_dir=tmp_path / "data", database_url=url.render_as_string(False))
        )
        (outcome,) = ingest_path(ws, log_file, robot="pg")
        (again,) = ingest_path(ws, log_file, robot="pg")
        with ws.session() as session:
            runs = list_runs(session)
        assert [r.run_id for r in runs] == [outcome.run.run_id]
        assert again.created is False
        assert runs[0].quality["messages"] == outcome.run.quality["messages"] > 0
        ws.close()
    finally:
        with admin.begin() as conn:
            conn.execute(sa.text(f"DROP SCHEMA {schema} CASCADE"))
        admin.dispose()


def upgrade(engine: sa.Engine, revision: str) -> None:
    from alembic import command
    from alembic.config import Config

    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS))
    with engine.begin() as connection:
        config.attributes["connection"] = connection
        command.upgrade(config, revision)


def test_tokens_made_before_expiry_existed_keep_working(database_url, tmp_path):
    """0005 names existing tokens by a hash prefix; they authenticate and never expire."""
    import hashlib

    from labeling import authenticate, list_tokens, revoke_token, session_factory

    engine = make_engine(database_url or f"sqlite:///{tmp_path / 'db.sqlite'}")
    upgrade(engine, "0004")
    digest = hashlib.sha256(b"cl_old").hexdigest()
    with engine.begin() as conn:
        conn.execute(
            sa.text(
                "INSERT INTO tokens (token_hash, name, role, created_at)"
                " VALUES (:h, 'old', 'admin', CURRENT_TIMESTAMP)"
            ),
            {"h": digest},
        )
    migrate(engine)
    with session_factory(engine)() as session, session.begin():
        (row,) = list_tokens(session)
        assert row.id == digest[:16] and row.expires_at is None and row.revoked_at is None
        assert authenticate(session, "cl_old").id == row.id
        revoke_token(session, row.id)
    engine.dispose()
