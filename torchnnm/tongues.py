"""Following the branches that bifurcate at located branch points (internal-resonance tongues)."""
from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace

from .continuation import BranchPoint, Continuation, ContinuationConfig, branch_from_event
from .events import Event


@dataclass(frozen=True)
class SwitchedBranch:
    """A branch started at ``event``: its points (the branch point first) and why it stopped."""

    event: Event
    number: int
    points: list[BranchPoint]
    stop_reason: str


def follow_branch_points(
    parent: Continuation,
    events: Sequence[Event],
    config: ContinuationConfig,
    *,
    max_points: int,
    on_point: Callable[[int, BranchPoint], None] | None = None,
) -> Iterator[SwitchedBranch]:
    """Continue, for up to ``max_points`` points each, every branch bifurcating at a located bp.

    ``on_point(number, point)`` is called as each point converges (storage, progress), so a
    long tongue is written while it is followed. Branch points that do not re-converge are
    skipped with their reason in ``stop_reason``.
    """
    if max_points < 1:
        raise ValueError(f"max_points must be >= 1, got {max_points}")
    tongue_config = replace(config, stop=replace(config.stop, max_points=max_points))
    located = [e for e in events if e.type == "bp" and e.status == "located"]
    for number, event in enumerate(located, start=1):
        switched = branch_from_event(parent, event, tongue_config)
        if switched is None:
            yield SwitchedBranch(event, number, [], "the branch point did not re-converge")
            continue
        first, continuation = switched
        points = [first]
        if on_point is not None:
            on_point(number, first)
        for point in continuation:
            points.append(point)
            if on_point is not None:
                on_point(number, point)
        yield SwitchedBranch(event, number, points, continuation.stop_reason or "interrupted")
