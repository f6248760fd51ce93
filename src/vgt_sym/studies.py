"""Registration of the study subcommands of ``vgt-sym`` (workspace, resolve, run, report).

Each entry adds one subparser; the studies themselves live in their own modules.
"""

from __future__ import annotations

from . import cases, report, resolve_cli, workspace

COMMANDS: list = [workspace.register, resolve_cli.register, cases.register, report.register]
