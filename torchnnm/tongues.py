"""Following the branches that start at located branch points (internal-resonance tongues).

Two kinds of start:

- a branch point found on the multiplier counts: the bifurcating branch starts along the null
  vector orthogonal to the parent's tangent (:meth:`~torchnnm.continuation.Continuation.switch_state`);
- an internal resonance found by the watch (``event.mode`` set): its tongue usually does not meet
  the backbone (an imperfect passage), so the start is a jump at the tongue's period with mode ``j``
  added (:meth:`~torchnnm.continuation.Continuation.tongue_state`), once with each sign of the
  mode: the two sides of the tongue, with the mode in and out of phase. Each side is followed
  towards growing energy.
"""
from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace

from .continuation import BranchPoint, Continuation, ContinuationConfig, ContinuationState
from .events import Event
from .model import StructuralModel

ENERGY_SHARES = (0.05, 0.2)  # seeded modal energy / event energy, tried in this order


@dataclass(frozen=True)
class SwitchedBranch:
    """A branch started at ``event``: its points (the start first) and why it stopped.

    side : +1 / -1, the sign of the seeded mode on a resonance tongue (0 for a null-vector switch)
    """

    event: Event
    number: int
    points: list[BranchPoint]
    stop_reason: str
    side: int = 0


def resonance_ratio(model: StructuralModel, event: Event) -> int:
    """``k`` of the k:1 internal resonance ``event``: its mode's linear frequency over the NNM's, rounded."""
    if event.mode is None:
        raise ValueError(f"not an internal resonance (no mode): {event.type} {event.detail}")
    return round(float(model.linear_modes().freq_hz[event.mode - 1]) / event.freq_hz)


def _starts(parent: Continuation, event: Event) -> Iterator[tuple[int, ContinuationState | None, str]]:
    """``(side, start state or None, reason if None)`` of every branch to follow from ``event``."""
    if event.mode is None:
        state = parent.switch_state(event)
        yield 0, state, "the branch point did not re-converge"
        return
    for sign in (1, -1):
        state = None
        for share in ENERGY_SHARES:
            state = parent.tongue_state(event, energy_share=share, sign=sign)
            if state is not None:
                break
        yield sign, state, (f"the tongue seed with mode {event.mode} did not converge away from the backbone "
                            f"(energy shares {ENERGY_SHARES})")


def follow_branch_points(
    parent: Continuation,
    events: Sequence[Event],
    config: ContinuationConfig,
    *,
    max_points: int,
    on_point: Callable[[int, BranchPoint], None] | None = None,
) -> Iterator[SwitchedBranch]:
    """Continue, for up to ``max_points`` points each, every branch starting at a located bp or
    at a resonance (located or guessed).

    Branches are numbered 1, 2, ... in the order they are started (a resonance gives two).
    ``on_point(number, point)`` is called as each point converges (storage, progress), so a long
    tongue is written while it is followed. Starts that do not converge are reported with their
    reason in ``stop_reason`` and no points.
    """
    if max_points < 1:
        raise ValueError(f"max_points must be >= 1, got {max_points}")
    tongue_config = replace(config, stop=replace(config.stop, max_points=max_points))
    # A resonance's seed needs only its rough place (a guess too); a null-vector switch a located bp.
    located = [e for e in events if e.type == "bp" and (e.status == "located" or e.mode is not None)]
    number = 0
    for event in located:
        for side, state, reason in _starts(parent, event):
            number += 1
            if state is None:
                yield SwitchedBranch(event, number, [], reason, side)
                continue
            first = state.point
            points = [first]
            if on_point is not None:
                on_point(number, first)
            continuation = Continuation(parent.problem, first.z0, first.period, tongue_config, resume=state)
            for point in continuation:
                points.append(point)
                if on_point is not None:
                    on_point(number, point)
            yield SwitchedBranch(event, number, points, continuation.stop_reason or "interrupted", side)
