"""Candidate locations from the sensor geometry (torchnnm.diagnose.sensor_geometry), counted by hand
on a small layout: a wing tip tank on each side of the plane y = 0, attached at a front and a rear
point, plus a fuselage sensor."""
from __future__ import annotations

import numpy as np
import pytest

from torchnnm.diagnose.candidates import Location
from torchnnm.diagnose.sensor_geometry import locations_from_geometry

# wing and tank side of four attachments (coincident nodes), then a fuselage sensor and a lateral one
LABELS = ["1:3", "11:3", "2:3", "12:3", "3:3", "13:3", "4:3", "14:3", "20:3", "1:2"]
COORDINATES = np.array([
    [4.0, 4.8, 0.0], [4.0, 4.8, 0.0], [4.6, 4.8, 0.0], [4.6, 4.8, 0.0],
    [4.0, -4.8, 0.0], [4.0, -4.8, 0.0], [4.6, -4.8, 0.0], [4.6, -4.8, 0.0],
    [6.0, 0.0, 0.5], [4.0, 4.8, 0.0],
])


def test_pairs_groups_and_grounds_of_a_tip_tank_layout():
    locations = locations_from_geometry(LABELS, COORDINATES, radius=1.0)
    pairs = {loc for loc in locations if len(loc) == 2 and isinstance(loc[0], str)}
    groups = [frozenset(loc) for loc in locations if not isinstance(loc[0], str)]
    grounds = [loc for loc in locations if len(loc) == 1]
    # per side: the 4 vertical sensors pair up in C(4, 2) = 6 ways within 1 m; none across the
    # 9.6 m span, none with the fuselage (2.9 m away); "1:2" has no same-direction partner
    assert len(pairs) == 12
    assert {("1:3", "11:3"), ("2:3", "12:3"), ("3:3", "13:3"), ("4:3", "14:3")} <= pairs
    assert not any("20:3" in pair or "1:2" in pair for pair in pairs)
    # congruent (up to sign and the y-mirror): the 4 zero-length attachments; the 8 chordwise pairs
    # of 0.6 m (wing-wing, tank-tank and crossed, on both sides)
    assert sorted(len(group) for group in groups) == [4, 8]
    assert frozenset({("1:3", "11:3"), ("2:3", "12:3"), ("3:3", "13:3"), ("4:3", "14:3")}) in groups
    assert grounds == [(label,) for label in LABELS]
    # every entry is a valid location of diagnose
    assert all(Location.parse(loc) for loc in locations)


def test_without_a_mirror_the_two_sides_still_group_when_their_separations_agree():
    locations = locations_from_geometry(LABELS, COORDINATES, radius=1.0, mirror_axis=None)
    groups = sorted(len(loc) for loc in locations if not isinstance(loc[0], str))
    assert groups == [4, 8]  # the separations here are along x, so the mirror changes nothing
    skewed = COORDINATES.copy()
    skewed[6:8, 1] = -4.5  # the left rear attachment moved 0.3 m inboard
    with_mirror = locations_from_geometry(LABELS, skewed, radius=1.0)
    # the zero-length group stays; the chordwise pairs split by side (0.6 m along x against 0.6, 0.3)
    assert sorted(len(loc) for loc in with_mirror if not isinstance(loc[0], str)) == [4, 4, 4]


@pytest.mark.parametrize("labels, coordinates, radius, message", [
    (LABELS, COORDINATES[:3], 1.0, r"coordinates: expected shape \(10, 3\)"),
    (LABELS, COORDINATES, 0.0, "radius"),
    (["13"] + LABELS[1:], COORDINATES, 1.0, "'node:direction'"),
])
def test_bad_input_names_the_argument(labels, coordinates, radius, message):
    with pytest.raises(ValueError, match=message):
        locations_from_geometry(labels, coordinates, radius)
