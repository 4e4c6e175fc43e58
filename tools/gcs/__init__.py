"""The ground-station client: a synchronous MAVLink ground station for scripts and tests (``client``), and what
``hrc-auv gcs`` does with it (``session``: fly a plan to its end, set parameters, a status line).

``GcsClient`` and its errors are here; ``GcsError`` and its subclasses say what the vehicle answered (or that
it did not), never what a command line was.
"""

from tools.gcs.client import (
    CommandRefusedError,
    GcsClient,
    GcsError,
    GcsLinkError,
    GcsTimeoutError,
    MissionUploadError,
    ParamRefusedError,
)

__all__ = ["CommandRefusedError", "GcsClient", "GcsError", "GcsLinkError", "GcsTimeoutError", "MissionUploadError",
           "ParamRefusedError"]
