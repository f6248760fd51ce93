"""Registration of the study subcommands of ``vgt-sym`` (workspace, resolve, run, report).

Each entry is a function that adds one subparser; the studies themselves live in their modules.
"""

from __future__ import annotations

COMMANDS: list = []
