"""benchmarks/gpu_suite.sh: every group's commands fit the GPU host's 10-minute slot together."""

import os
import re

SUITE = os.path.join(os.path.dirname(__file__), "..", "benchmarks", "gpu_suite.sh")
SLOT_S = 600


def group_limits() -> dict[str, list[int]]:
    """Each `case` group's `run NAME SECONDS ...` time limits (a `${VAR:-N}` limit counts N)."""
    groups: dict[str, list[int]] = {}
    current = None
    for line in open(SUITE).read().splitlines():
        label = re.match(r"^([a-z]+)\)$", line)
        if label:
            current = groups.setdefault(label.group(1), [])
            continue
        limit = re.search(r"\brun \S+ (?:\"\$\{\w+:-)?(\d+)", line)
        if current is not None and limit:
            current.append(int(limit.group(1)))
    return groups


def test_every_group_fits_one_slot():
    groups = group_limits()
    assert {"goals", "peer", "precision", "reproduce"} <= set(groups)
    assert all(groups[g] for g in groups), groups  # each group parsed some commands
    over = {g: sum(v) for g, v in groups.items() if sum(v) > SLOT_S}
    assert not over, f"groups over {SLOT_S} s of time limits: {over}"
