"""Errors raised while reading, decoding and windowing logs.

Every ``IngestError`` is the user's input being unusable: the CLI turns it into exit 2, the
HTTP API into a 4xx, each with the one-line message.
"""

from dataset.errors import BadInputError


class IngestError(BadInputError):
    """The log cannot be ingested; the message says why in one line."""


class UnsupportedLogError(IngestError):
    """Not a ROS1 bag, rosbag2 folder or MCAP file, or one that is truncated or corrupt."""


class NoPandaTopicError(IngestError):
    """The log holds no topic with a Panda state message type (or not the one asked for)."""


class InvalidLogError(IngestError):
    """The log decodes but its content is unusable: NaN values, a clock jumping backwards."""


class ReaderNotOpenError(Exception):
    """A reader was used before ``open()`` or after ``close()``: a bug in the caller."""


class BagFormatError(Exception):
    """ROS1 bag bytes that break the format; the reader re-raises it as UnsupportedLogError."""


class LayoutError(Exception):
    """The sample message does not match its definition (truncated or wrong type)."""
