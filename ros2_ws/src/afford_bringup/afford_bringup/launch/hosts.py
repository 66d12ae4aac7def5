"""Simulated hosts: Linux network namespaces joined by veth links to a bridge."""

from __future__ import annotations

import os
import shutil
import subprocess


def hosts_refused() -> str | None:
    """Why simulated hosts cannot be made here (None: they can)."""
    if os.geteuid() != 0:
        return "simulated hosts need root (ip netns)"
    if shutil.which("ip") is None:
        return "simulated hosts need the `ip` command (iproute2)"
    probe = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True)
    if probe.returncode != 0:
        return f"ip netns is refused here: {probe.stderr.strip() or probe.returncode}"
    return None
