"""``tcp plugins``: every registered stage by kind and name, and who provides it."""

from __future__ import annotations

from tcp.core import plugins


def list_plugins(argv):

    print(plugins.format_stage_table(plugins.discover_stages()))
    return 0
