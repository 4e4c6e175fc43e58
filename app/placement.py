"""The tick's placement rule, alone so that what places readings as the tick does (the sea-trial import) takes it
without the filters: a fix or depth reading goes with the first AHRS sample whose t_s is at least its own, less
``PLACEMENT_TOL_S`` (the sensors' clocks are sampled on the same 10 kHz timeline; this absorbs float rounding
of k * dT)."""

PLACEMENT_TOL_S = 1e-9
