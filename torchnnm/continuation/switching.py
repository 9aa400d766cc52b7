"""Branch switching: continue the family that bifurcates at a located branch point."""
from __future__ import annotations

from ..events import Event
from .config import ContinuationConfig
from .controller import BranchPoint, Continuation


def branch_from_event(
    parent: Continuation, event: Event, config: ContinuationConfig, *, direction: int = 1
) -> tuple[BranchPoint, Continuation] | None:
    """The bifurcating branch at ``event`` (a located ``bp``) as its first point and an iterator.

    The iterator yields the points after the first one; ``None`` when the branch point does not
    re-converge. ``direction`` (+1 / -1) chooses which half of the new branch to follow.
    """
    if event.type != "bp":
        raise ValueError(f"branch switching needs a 'bp' event, got {event.type!r}")
    state = parent.switch_state(event, direction=direction)
    if state is None:
        return None
    continuation = Continuation(parent.problem, state.point.z0, state.point.period, config, resume=state)
    return state.point, continuation
