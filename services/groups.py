"""What the services share to run a manifest's groups (services.manifest) in one process:
each group's work on a thread of its own, the main thread left free for the signals,
and one summary of the groups' summaries."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable, Sequence
from dataclasses import fields
from typing import Any, TypeVar

T = TypeVar("T")
R = TypeVar("R")

JOIN_S = 0.05
"""How long the main thread waits on a group's thread before looking at the others."""


def run_groups(
    labels: Sequence[str],
    work: Callable[[int, Callable[[str], None]], R],
    stop: threading.Event,
    all_ready: Callable[[list[str]], None],
) -> list[R | None]:
    """``work(i, ready)`` for each group ``i`` on a thread named by its label; once every
    group has called ``ready(message)``, ``all_ready(messages)`` on this thread. A group
    that fails sets ``stop`` (the others end), and its error is raised here after all
    have ended. The results, in the groups' order."""
    results: list[R | None] = [None] * len(labels)
    errors: list[BaseException] = []
    readies: list[str] = []
    lock = threading.Lock()

    def ready(message: str) -> None:
        with lock:
            readies.append(message)

    def run(i: int) -> None:
        try:
            results[i] = work(i, ready)
        except BaseException as err:  # raised on the main thread, below
            errors.append(err)
            stop.set()

    threads = [
        threading.Thread(target=run, args=(i,), name=label, daemon=True)
        for i, label in enumerate(labels)
    ]
    for t in threads:
        t.start()
    announced = False
    while any(t.is_alive() for t in threads):
        with lock:
            due = not announced and not errors and len(readies) == len(labels)
        if due:
            announced = True
            all_ready(list(readies))
        for t in threads:
            t.join(JOIN_S)
    if errors:
        raise errors[0]
    return results


def merged(out: T, summaries: Iterable[T], longest: tuple[str, ...]) -> T:
    """The groups' summaries (dataclasses) added into ``out``: counts and dicts of counts
    added, lists joined, the fields ``longest`` their largest, anything else the first
    group's that has one."""
    for s in summaries:
        for f in fields(s):  # type: ignore[arg-type]
            mine: Any = getattr(out, f.name)
            theirs: Any = getattr(s, f.name)
            if isinstance(theirs, dict):
                for k, n in theirs.items():
                    mine[k] = mine.get(k, 0) + n
            elif isinstance(theirs, list):
                mine.extend(theirs)
            elif f.name in longest:
                setattr(out, f.name, max(mine, theirs))
            elif isinstance(theirs, int | float) and not isinstance(theirs, bool):
                setattr(out, f.name, mine + theirs)
            elif not mine:
                setattr(out, f.name, theirs)
    return out
