"""A run offline: flown in-process (``simulate``), its log replayed through the vehicle tick (``replay``),
and the files a run folder holds (``files``: nav.csv, truth.csv, run.tlog; ``jsonable`` for its JSON).

Libraries: non-printing, no argparse; ``hrc-auv simulate``, ``replay`` and ``sitl`` are their front-ends.
"""
