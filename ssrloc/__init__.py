"""ssrloc: how small can an object map get before a robot can no longer localize in it?"""

from .errors import BackendError, CodecError, ContainerError, DatasetError, MapError, SsrlocError, UsageError

__version__ = "0.1.0"
__all__ = ["SsrlocError", "UsageError", "DatasetError", "BackendError", "MapError", "CodecError", "ContainerError"]
