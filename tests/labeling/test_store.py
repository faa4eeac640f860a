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
    import api.jobs.models  # noqa: F401  # declares the job tables on the same Base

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


def test_jobs_from_before_leases_are_failed_once_and_duplicates_keep_the_newest(
    database_url, tmp_path
):
    """0006: a job left running has no lease, so the first look fails it with the reason; of
    live jobs sharing a key (which the unique index now forbids) the newest stays."""
    from api.jobs import queue
    from api.jobs.models import Job
    from labeling import session_factory

    engine = make_engine(database_url or f"sqlite:///{tmp_path / 'db.sqlite'}")
    upgrade(engine, "0005")
    rows = [  # id, key, state, created
        ("old-running", "k1", "running", "2026-01-01 00:00:00"),
        ("dup-older", "k2", "queued", "2026-01-01 00:00:00"),
        ("dup-newer", "k2", "succeeded", "2026-01-02 00:00:00"),
    ]
    with engine.begin() as conn:
        for job_id, key, state, created in rows:
            conn.execute(
                sa.text(
                    "INSERT INTO jobs (id, kind, key, state, progress, params, created_at,"
                    " updated_at) VALUES (:id, 'train', :key, :state, 0, '{}', :at, :at)"
                ),
                {"id": job_id, "key": key, "state": state, "at": created},
            )
    migrate(engine)
    with session_factory(engine)() as session, session.begin():
        assert queue.expire_lapsed(session) == ["old-running"]
    with session_factory(engine)() as session, session.begin():
        jobs = {j.id: j for j in session.scalars(sa.select(Job))}
        assert queue.expire_lapsed(session) == []  # once
    assert jobs["old-running"].state == "failed"
    assert "before job leases existed" in jobs["old-running"].error
    assert (jobs["dup-older"].state, jobs["dup-newer"].state) == ("failed", "succeeded")
    assert jobs["dup-older"].error == "superseded by a newer job with the same key"
    engine.dispose()
