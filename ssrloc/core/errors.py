"""One exception tree for the whole project.

Every error names what was wrong: the file, the record (line, object id) or the argument.
"""

from __future__ import annotations


class SsrlocError(Exception):
    """Base of every error ssrloc raises on purpose. `param`: the parameter it is about, by its library name
    (`dims`, `obs_sigma_m`); the CLI shows it as the flag the user typed (`--dims`)."""

    def __init__(self, message: str = "", param: str | None = None):
        self.param, self.message = param, message
        super().__init__(f"{param}: {message}" if param else message)

    def __reduce__(self):  # raised in a worker process (eval's pool, a Ray task): the same error in the caller
        return type(self), (self.message, self.param)


class UsageError(SsrlocError, ValueError):
    """An impossible argument or option combination (names the argument)."""


class DatasetError(SsrlocError):
    """A dataset on disk is malformed: names the file and, where known, the line."""


class BackendError(SsrlocError):
    """An unknown or unusable model backend (feature, caption, LM, text embedder)."""


class MapError(SsrlocError):
    """An object map folder is missing files or is internally inconsistent."""


class CodecError(SsrlocError):
    """A text or vector stream does not decode to what was encoded (never returns wrong data)."""


class ContainerError(SsrlocError):
    """A `.ssrz` container or `.ssrc` codec file is truncated, corrupted or made by an incompatible codec."""


class OutputError(SsrlocError):
    """An output cannot be written: it exists (without --overwrite), it is an input, or the disk refused."""


class ResultError(SsrlocError):
    """A computation produced no usable result (an empty map, no detections, a NaN): never reported as success."""


class FederatedError(SsrlocError):
    """Federated training lost a node (killed, crashed, unreachable) or the nodes disagree: no codec is written."""
