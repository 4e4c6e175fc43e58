"""Sea-trial recordings made without the app, turned into a run folder ``hrc-auv replay`` reads.

``readers``: the MTi's raw Xbus capture, an NMEA 0183 log, a ground-station tlog of the autopilot, each
decoded by the drivers' own code. ``importer``: the streams put on one timeline and written as the app's
recorder writes a run (run.tlog, config.json, summary.json).
"""
