"""Raw captures of the vehicle's serial devices (the MTi's Xbus, the GPS's NMEA) decoded offline, for
``hrc-auv decode``: ``decode.decode_capture`` and its records."""
