"""The vocabulary every layer speaks: the typed, timestamped messages on the bus and in the logs
(``messages``) and the local-tangent-plane geometry (``geo``).

It sits below the drivers and imports nothing else of the project, so a driver can produce an
``ImuSample`` or a ``GpsFix`` without depending on the app that consumes it.
"""
