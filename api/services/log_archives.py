"""What an uploaded log is, read from its first bytes, and unpacking a rosbag2 folder sent as
a .zip or .tar into the upload's staging folder.

An entry that would land outside the folder (absolute, '..', a link) is refused, and so is an
archive that expands past its size or entry cap, counted as bytes are written.
"""

from __future__ import annotations

import tarfile
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import IO

from ingest.errors import UnsupportedLogError
from ingest.readers import MCAP_MAGIC, ROSBAG1_MAGIC, SNIFF_BYTES, csv_header_line

from .errors import UploadTooLargeError

# How much of an upload is read or buffered at a time: the unit of disk writes and hashing, so
# memory per upload stays this size whatever the file's.
UPLOAD_CHUNK_BYTES = 1 << 20


class BadArchiveError(UnsupportedLogError):
    """An archive that is unreadable, escapes its folder, or holds too many entries."""


@dataclass(frozen=True)
class ArchiveLimits:
    max_bytes: int  # what all entries may expand to together
    max_files: int


def sniff(path: Path) -> str:
    with path.open("rb") as f:
        head = f.read(SNIFF_BYTES)
    if head.startswith(ROSBAG1_MAGIC):
        return "bag"
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if zipfile.is_zipfile(path):
        return "zip"
    if len(head) >= 262 and head[257:262] == b"ustar":
        return "tar"
    if csv_header_line(head) is not None:  # which CSV layout, check_log says
        return "csv"
    if not head:
        raise UnsupportedLogError("the upload is empty")
    raise UnsupportedLogError(
        "not a ROS1 bag (.bag), an MCAP file (.mcap), a rosbag2 folder as .zip/.tar or the "
        "authors' CSV recording (.csv)"
    )


def _check_member(name: str) -> PurePosixPath:
    member = PurePosixPath(name)
    if member.is_absolute() or ".." in member.parts or name.startswith("\\"):
        raise BadArchiveError(f"archive entry {name!r} would escape its folder; refused")
    return member


class _Budget:
    """What an archive may still expand to; counted as bytes are written, not from headers."""

    def __init__(self, limits: ArchiveLimits) -> None:
        self.limits, self.files, self.bytes = limits, 0, 0

    def entry(self) -> None:
        self.files += 1
        if self.files > self.limits.max_files:
            raise BadArchiveError(f"the archive holds more than {self.limits.max_files} entries")

    def spend(self, n: int) -> None:
        self.bytes += n
        if self.bytes > self.limits.max_bytes:
            raise UploadTooLargeError(
                f"the archive expands past the {self.limits.max_bytes} byte limit"
            )


def _extract(src: IO[bytes], folder: Path, member: PurePosixPath, budget: _Budget) -> None:
    target = folder.joinpath(*member.parts)
    target.parent.mkdir(parents=True, exist_ok=True)
    with target.open("wb") as dst:
        while chunk := src.read(UPLOAD_CHUNK_BYTES):
            budget.spend(len(chunk))
            dst.write(chunk)


def unpack(archive: Path, kind: str, folder: Path, limits: ArchiveLimits) -> None:
    """Extract into ``folder`` (inside the upload's staging folder, removed on any failure)."""
    folder.mkdir()
    budget = _Budget(limits)
    try:
        if kind == "zip":
            with zipfile.ZipFile(archive) as zf:
                for info in zf.infolist():
                    member = _check_member(info.filename)
                    if (info.external_attr >> 16) & 0o170000 == 0o120000:
                        raise BadArchiveError(f"archive entry {info.filename!r} is a link; refused")
                    budget.entry()
                    if not info.is_dir():
                        with zf.open(info) as src:
                            _extract(src, folder, member, budget)
        else:
            with tarfile.open(archive) as tf:
                for entry in tf:  # one header at a time: a million entries is not a million objects
                    member = _check_member(entry.name)
                    if not (entry.isfile() or entry.isdir()):
                        raise BadArchiveError(
                            f"archive entry {entry.name!r} is not a plain file; refused"
                        )
                    budget.entry()
                    if entry.isfile():
                        content = tf.extractfile(entry)
                        assert content is not None  # a regular file always has content
                        _extract(content, folder, member, budget)
    except (
        zipfile.BadZipFile,
        tarfile.TarError,
        zlib.error,
        EOFError,
        NotImplementedError,
        RuntimeError,
    ) as err:  # RuntimeError: an encrypted zip
        raise BadArchiveError(f"unreadable archive: {err}") from err
    except OSError as err:  # its message would name server paths; the reason is enough
        raise BadArchiveError(f"unreadable archive: {err.strerror or type(err).__name__}") from err


def rosbag2_root(folder: Path) -> Path:
    """The folder holding metadata.yaml: the archive's top level or its single subfolder."""
    if (folder / "metadata.yaml").is_file():
        return folder
    subdirs = [p for p in folder.iterdir() if p.is_dir()]
    if len(subdirs) == 1 and (subdirs[0] / "metadata.yaml").is_file():
        return subdirs[0]
    raise BadArchiveError("the archive holds no rosbag2 folder (no metadata.yaml)")
