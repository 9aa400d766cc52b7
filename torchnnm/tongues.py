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

import torch

from .continuation import BranchPoint, Continuation, ContinuationConfig, ContinuationState
from .events import Event
from .model import StructuralModel

ENERGY_SHARES = (0.05, 0.2)  # seeded modal energy / event energy, tried in this order


@dataclass(frozen=True)
class SwitchedBranch:
    """A branch started at ``event``: its points (the start first) and why it stopped.

    side : +1 / -1, the sign of the seeded mode on a resonance tongue (0 for a null-vector switch)
    n_resumed : points that were stored before a resume (``points`` holds the new ones)
    """

    event: Event
    number: int
    points: list[BranchPoint]
    stop_reason: str
    side: int = 0
    n_resumed: int = 0


def resonance_ratio(model: StructuralModel, event: Event) -> int:
    """``k`` of the k:1 internal resonance ``event``: its mode's linear frequency over the NNM's, rounded."""
    if event.mode is None:
        raise ValueError(f"not an internal resonance (no mode): {event.type} {event.detail}")
    return round(float(model.linear_modes().freq_hz[event.mode - 1]) / event.freq_hz)


def _sides(event: Event) -> tuple[int, ...]:
    """The branches an event starts: one null-vector switch at a bp, both sides of a resonance tongue."""
    return (0,) if event.mode is None else (1, -1)


def _start(parent: Continuation, event: Event, side: int) -> tuple[ContinuationState | None, str]:
    """Start state of the branch ``side`` of ``event`` (or ``None``) and the reason when there is none."""
    if event.mode is None:
        return parent.switch_state(event), "the branch point did not re-converge"
    state = None
    for share in ENERGY_SHARES:
        state = parent.tongue_state(event, energy_share=share, sign=side)
        if state is not None:
            break
    return state, (f"the tongue seed with mode {event.mode} did not converge away from the backbone "
                   f"(energy shares {ENERGY_SHARES})")


@dataclass(frozen=True)
class StoredTongue:
    """A switched branch already in storage (a resumed run).

    n_points : points stored; complete : it had stopped (then it is not recomputed)
    stop_reason : the stored reason of a complete one
    state : continuation state after its last point (an incomplete one goes on from there)
    watch_origin : its first orbit and frequency (the resonance watch's origin)
    """

    n_points: int
    complete: bool
    stop_reason: str = ""
    state: ContinuationState | None = None
    watch_origin: tuple[torch.Tensor, float] | None = None


def follow_branch_points(
    parent: Continuation,
    events: Sequence[Event],
    config: ContinuationConfig,
    *,
    max_points: int,
    on_point: Callable[[int, BranchPoint], None] | None = None,
    stored: Callable[[int], StoredTongue | None] | None = None,
) -> Iterator[SwitchedBranch]:
    """Continue, for up to ``max_points`` points each, every branch starting at a located bp or
    at a resonance (located, guessed or bracketed).

    Branches are numbered 1, 2, ... in the order they are started (a resonance gives two).
    ``on_point(number, point)`` is called as each point converges (storage, progress), so a long
    tongue is written while it is followed. Starts that do not converge are reported with their
    reason in ``stop_reason`` and no points. ``stored(number)`` gives what a resumed run holds of
    branch ``number``: a complete one is reported (``points`` empty, ``n_resumed`` set), an
    incomplete one continues from its last point, as the uninterrupted run would.
    """
    if max_points < 1:
        raise ValueError(f"max_points must be >= 1, got {max_points}")
    tongue_config = replace(config, stop=replace(config.stop, max_points=max_points))
    # A resonance's seed needs only its rough place (guessed or bracketed will do); a null-vector
    # switch needs a located bp.
    located = [e for e in events if e.type == "bp" and (e.status == "located" or e.mode is not None)]
    number = 0
    for event in located:
        for side in _sides(event):
            number += 1
            kept = stored(number) if stored is not None else None
            if kept is not None and kept.complete:
                yield SwitchedBranch(event, number, [], kept.stop_reason, side, kept.n_points)
                continue
            if kept is not None:
                state, origin, points = kept.state, kept.watch_origin, []
            else:
                state, reason = _start(parent, event, side)
                if state is None:
                    yield SwitchedBranch(event, number, [], reason, side)
                    continue
                origin, points = None, [state.point]
                if on_point is not None:
                    on_point(number, state.point)
            first = state.point
            continuation = Continuation(parent.problem, first.z0, first.period, tongue_config, resume=state,
                                        watch_origin=origin)
            for point in continuation:
                points.append(point)
                if on_point is not None:
                    on_point(number, point)
            yield SwitchedBranch(event, number, points, continuation.stop_reason or "interrupted", side,
                                 kept.n_points if kept is not None else 0)
