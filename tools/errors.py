"""The one exception every offline library raises for an input it refuses.

A library (evaluation, campaign, identification, the ground-station client, ...) says what is wrong in its
own terms: the parameter by its Python name, the value, the allowed range, the file. It never words the
message as a command-line option, because it is also called from tests, notebooks and other libraries. The
``hrc-auv`` dispatcher prints any ``InputError`` as one line and exits with status 2 (bad input), so a
front-end need not catch and re-raise. Each library subclasses it with its own name (``IdentifyError``,
``CampaignSpecError``, ...), so a caller can tell them apart.
"""

from __future__ import annotations


class InputError(ValueError):
    """An input a library refuses: nothing was done or half-written; the message names what and why."""
