"""Option values shared by the ``hrc-auv`` subcommands: one syntax, one parser, one wording per kind.

A **seed list** (``1-20``, ``3``, ``1-5,9,12-13``) is read by ``tools.analysis.seeds.parse_seed_list``;
argparse options take it through ``seed_list`` (``type=seed_list``), so a bad value is a usage error
(exit status 2) naming the option.
"""

from __future__ import annotations

import argparse

from app.config import Config, ConfigError, load_config
from tools.analysis.seeds import SeedListError, parse_seed_list
from tools.cli import ToolError


def seed_list(text: str) -> list[int]:
    """``parse_seed_list`` as an argparse ``type=``: argparse prefixes the option's name to the message
    and exits with status 2."""
    try:
        return parse_seed_list(text)
    except SeedListError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def config_from_args(args: argparse.Namespace) -> Config:
    """The vehicle config a subcommand's ``--config`` and ``--profile`` name; a refused one is a usage error
    (exit status 2) with the schema's message: the key, the value and what is allowed."""
    try:
        return load_config(args.config, profiles=args.profile)
    except ConfigError as e:
        raise ToolError(str(e)) from None
