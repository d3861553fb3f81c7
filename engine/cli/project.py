"""``pglab info``: summary of a project folder."""
from __future__ import annotations

from ._common import load_project, table


def cmd_info(a):
    p = load_project(a.project)
    s = p.summary()
    print(table([[k, v] for k, v in s.items()], ["item", "count"]))
    return s


def add_commands(add) -> None:
    p = add("info", cmd_info, "summarise a project folder")
    p.add_argument("project")
