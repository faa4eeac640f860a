"""Uploaded logs into the content-addressed store: logs/<sha256>.bag|.mcap or a folder.

The upload is copied in chunks while it is hashed, never held whole in memory; anything over
the size limit is refused and removed. A rosbag2 folder arrives as a .zip or .tar archive; an
entry that would land outside the folder (absolute, '..', a link) is refused.
"""

from __future__ import annotations

import hashlib
import shutil
import tarfile
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import BinaryIO

from ingest.errors import UnsupportedLogError
from ingest.readers import MCAP_MAGIC, ROSBAG1_MAGIC

CHUNK = 1 << 20


class UploadTooLargeError(Exception):
    pass


class BadArchiveError(UnsupportedLogError):
    pass


@dataclass
class StoredLog:
    path: Path  # the file, or the rosbag2 folder inside the stored archive
    digest: str
    created: bool  # False: the same bytes were uploaded before


def store_upload(source: BinaryIO, logs_dir: Path, limit_bytes: int) -> StoredLog:
    logs_dir.mkdir(parents=True, exist_ok=True)
    incoming = logs_dir / f".incoming-{uuid.uuid4().hex}"
    digest = hashlib.sha256()
    size = 0
    try:
        with incoming.open("wb") as out:
            while chunk := source.read(CHUNK):
                size += len(chunk)
                if size > limit_bytes:
                    raise UploadTooLargeError(f"upload exceeds the {limit_bytes} byte limit")
                digest.update(chunk)
                out.write(chunk)
        kind = sniff(incoming)
        name = digest.hexdigest()
        if kind in ("bag", "mcap"):
            final = logs_dir / f"{name}.{kind}"
            created = not final.exists()
            if created:
                incoming.replace(final)
            return StoredLog(final, name, created)
        folder = logs_dir / name
        created = not folder.exists()
        if created:
            unpack(incoming, kind, folder)
        return StoredLog(rosbag2_root(folder), name, created)
    finally:
        incoming.unlink(missing_ok=True)


def remove_partial_uploads(logs_dir: Path) -> None:
    """On start-up: what an upload or unpack cut short by a dying process left behind."""
    if logs_dir.exists():
        for leftover in [*logs_dir.glob(".incoming-*"), *logs_dir.glob(".unpack-*")]:
            shutil.rmtree(leftover) if leftover.is_dir() else leftover.unlink(missing_ok=True)


def sniff(path: Path) -> str:
    with path.open("rb") as f:
        head = f.read(512)
    if head.startswith(ROSBAG1_MAGIC):
        return "bag"
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if zipfile.is_zipfile(path):
        return "zip"
    if len(head) >= 262 and head[257:262] == b"ustar":
        return "tar"
    if not head:
        raise UnsupportedLogError("the upload is empty")
    raise UnsupportedLogError(
        "not a ROS1 bag (.bag), an MCAP file (.mcap) or a rosbag2 folder as .zip/.tar"
    )


def _check_member(name: str) -> PurePosixPath:
    member = PurePosixPath(name)
    if member.is_absolute() or ".." in member.parts or name.startswith("\\"):
        raise BadArchiveError(f"archive entry {name!r} would escape its folder; refused")
    return member


def unpack(archive: Path, kind: str, folder: Path) -> None:
    """Extract into ``folder`` (via a temporary sibling, so a failure leaves nothing)."""
    staging = folder.with_name(f".unpack-{uuid.uuid4().hex}")
    staging.mkdir()
    try:
        if kind == "zip":
            with zipfile.ZipFile(archive) as zf:
                for info in zf.infolist():
                    member = _check_member(info.filename)
                    if (info.external_attr >> 16) & 0o170000 == 0o120000:
                        raise BadArchiveError(f"archive entry {info.filename!r} is a link; refused")
                    if not info.is_dir():
                        target = staging.joinpath(*member.parts)
                        target.parent.mkdir(parents=True, exist_ok=True)
                        with zf.open(info) as src, target.open("wb") as dst:
                            shutil.copyfileobj(src, dst, CHUNK)
        else:
            with tarfile.open(archive) as tf:
                for info in tf.getmembers():
                    _check_member(info.name)
                    if not (info.isfile() or info.isdir()):
                        raise BadArchiveError(
                            f"archive entry {info.name!r} is not a plain file; refused"
                        )
                tf.extractall(staging, filter="data")
        rosbag2_root(staging)
        staging.rename(folder)
    except (zipfile.BadZipFile, tarfile.TarError, OSError) as err:
        raise BadArchiveError(f"unreadable archive: {err}") from err
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def rosbag2_root(folder: Path) -> Path:
    """The folder holding metadata.yaml: the archive's top level or its single subfolder."""
    if (folder / "metadata.yaml").is_file():
        return folder
    subdirs = [p for p in folder.iterdir() if p.is_dir()]
    if len(subdirs) == 1 and (subdirs[0] / "metadata.yaml").is_file():
        return subdirs[0]
    raise BadArchiveError("the archive holds no rosbag2 folder (no metadata.yaml)")
