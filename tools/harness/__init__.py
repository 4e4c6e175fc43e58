"""The SITL and the app as processes, for ``hrc-auv sitl``, ``hrc-auv soak``, the benches and the system tests.

- ``processes``: a free UDP port, a child started in its own session and stopped cleanly, the SITL's JSON
  lines, the app's lives (``Apps``);
- ``progress``: what the progress line shows and its rendering on a stream;
- ``faults``: the faults acted on outside the simulator (gcs-loss, app-kill) and the fault table;
- ``sitl``: one SITL run (``SitlOptions`` -> ``run_sitl``): the commands, the watch, the results;
- ``soak``: the long lockstep run, its checks and figures;
- ``warmup``: the numba kernels compiled once before many processes want them.

Nothing here prints to the terminal: progress goes through callbacks, refusals are ``HarnessError``.
"""

from tools.harness.processes import HarnessError, JsonLines, free_udp_port, start_process, stop_process

__all__ = ["HarnessError", "JsonLines", "free_udp_port", "start_process", "stop_process"]
