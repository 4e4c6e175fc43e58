"""The vocabulary every layer speaks: the typed, timestamped messages on the bus and in the logs
(``messages``), the local-tangent-plane geometry (``geo``), how a setting is declared (``schema``) and the
drivers' own link settings (``link_settings``), the depth-from-pressure convention (``pressure``) and the
truth's column layout of the run files (``truth_columns``).

It sits below the drivers and imports nothing else of the project, so a driver can produce an
``ImuSample`` or a ``GpsFix``, or know its own settings, without depending on the app that consumes it.
"""
