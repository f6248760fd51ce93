"""Registration of the study subcommands of ``vgt-sym`` (workspace, resolve, run, report).

Each entry adds one subparser; the studies themselves live in their own modules.
"""

from __future__ import annotations

from . import cases, report, workspace

COMMANDS: list = [workspace.register, cases.register, report.register]
