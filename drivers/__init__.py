"""Byte protocols and transports: pure codecs plus async device classes.

The project speaks MAVLink 2 everywhere. pymavlink picks its wire version from the process-global
MAVLINK20 environment variable when mavutil is first imported, so it is set here, before any driver
imports pymavlink."""

import os

os.environ.setdefault("MAVLINK20", "1")
