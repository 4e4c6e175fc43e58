"""The offline analysis libraries: evaluation over seeds, campaigns, the one-page run report, the ideal
estimator's bound, EM evaluation, the current sweep, the autopilot's step response, the golden log.

Non-printing (progress through callbacks), no argparse; each refuses input with its own
``tools.errors.InputError`` subclass, worded in its parameters' names. The ``hrc-auv`` front-ends in
``tools/cli`` parse, call these and print.
"""
