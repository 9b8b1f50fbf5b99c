"""ssrloc: how small can an object map get before a robot can no longer localize in it?"""

from .core.errors import (BackendError, CodecError, ContainerError, DatasetError, MapError, OutputError, ResultError,
                          SsrlocError, UsageError)

__version__ = "0.2.0"
__all__ = ["SsrlocError", "UsageError", "DatasetError", "BackendError", "MapError", "CodecError", "ContainerError",
           "OutputError", "ResultError", "__version__"]
