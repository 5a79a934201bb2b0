"""Which agent process hosts which vehicles: agent groups.

An agent process hosts a *group* of one or more vehicles' agents on one Zenoh session and steps them
in the group's vehicle order; its group id (gid) is its first vehicle. One vehicle per group is one
process per agent (``ProcessHost`` by default). Where the agents are placed never changes a result.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass


def pack_groups(names: Sequence[str], per_process: int) -> list[list[str]]:
    """The vehicles in scenario order, in chunks of ``per_process`` (the last one may be shorter)."""
    if isinstance(per_process, bool) or not isinstance(per_process, int) or per_process < 1:
        raise ValueError(f"agents per process = {per_process!r} is not valid (valid: an integer >= 1)")
    names = list(names)
    return [names[i : i + per_process] for i in range(0, len(names), per_process)]


def group_label(vehicles: Iterable[str]) -> str:
    """``A+B+C``: a group in log file names and messages."""
    return "+".join(vehicles)


def normalize_groups(groups: Sequence[Sequence[str]]) -> list[list[str]]:
    """``groups`` as lists of names; refuses a group that is empty, a bare string, or not names."""
    if isinstance(groups, str) or not isinstance(groups, Sequence):
        raise ValueError(f"groups = {groups!r} is not valid (valid: a list of lists of vehicle names)")
    out = []
    for i, group in enumerate(groups):
        if isinstance(group, str) or not isinstance(group, Sequence) or not group:
            raise ValueError(
                f"groups[{i}] = {group!r} is not valid (valid: a non-empty list of vehicle names, "
                'e.g. [["L", "F1"], ["F2", "F3"]])'
            )
        if not all(isinstance(n, str) for n in group):
            raise ValueError(f"groups[{i}] = {group!r}: every entry must be a vehicle name (a string)")
        out.append(list(group))
    return out


def check_groups(groups: Sequence[Sequence[str]], names: Sequence[str]) -> list[list[str]]:
    """The groups, checked against the run's vehicles: every vehicle in exactly one group, no name
    that is not in the run. The error names the vehicles at fault and lists the valid names."""
    groups = normalize_groups(groups)
    valid = ", ".join(names)
    known = set(names)
    problems = []
    unknown = [n for g in groups for n in g if n not in known]
    if unknown:
        problems.append(f"{', '.join(map(repr, unknown))} not in the run")
    seen: dict[str, int] = {}
    for i, group in enumerate(groups):
        for n in group:
            if n in seen and n in known:
                where = f"groups {seen[n]} and {i}" if seen[n] != i else f"group {i} twice"
                problems.append(f"{n!r} in {where}")
            seen.setdefault(n, i)
    missing = [n for n in names if n not in seen]
    if missing:
        problems.append(f"{', '.join(map(repr, missing))} in no group")
    if problems:
        raise ValueError(
            f"agent groups {groups} do not place every vehicle exactly once: "
            f"{'; '.join(problems)} (valid vehicles: {valid})"
        )
    return groups


@dataclass(frozen=True)
class AgentGroup:
    """One agent process as it announced itself (READY): its vehicles in stepping order, pid, host."""

    vehicles: tuple[str, ...]
    pid: int | None
    host: str

    @property
    def gid(self) -> str:
        return self.vehicles[0]

    def where(self) -> str:
        """``pid 123 on host-b`` (plus ``, hosting L, F1`` for a group of several vehicles)."""
        text = f"pid {self.pid} on {self.host}"
        return text + (f", hosting {', '.join(self.vehicles)}" if len(self.vehicles) > 1 else "")

    def lost(self, how: str) -> str:
        """The reason of a failure of this process's vehicles: ``how`` it was found lost."""
        return f"agent process exited/lost ({how}; {self.where()})"
