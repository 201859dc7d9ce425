"""Contact report and contact ratio on slabs touching a box."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from model.metrics.contact import PART_NAMES, contact_ratio, contact_report


def _box(extents_m, centre_m):
    mesh = trimesh.creation.box(extents=extents_m)
    mesh.apply_translation(centre_m)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def _two_slab_hand(gap_m: float):
    """An 'index finger' slab over the top face of the box and a far 'palm' slab."""
    finger_v, finger_f = _box((0.02, 0.02, 0.01), (0.0, 0.0, 0.02 + 0.005 + gap_m))
    palm_v, palm_f = _box((0.02, 0.02, 0.01), (0.0, 0.10, 0.0))
    vertices = np.concatenate([finger_v, palm_v])
    faces = np.concatenate([finger_f, palm_f + len(finger_v)])
    parts = np.concatenate([np.full(len(finger_v), 2), np.zeros(len(palm_v), dtype=int)])
    return vertices, faces, parts


OBJECT = _box((0.04, 0.04, 0.04), (0.0, 0.0, 0.0))  # top face at z = 2 cm


def test_slab_touching_box_on_one_finger():
    hand_v, hand_f, parts = _two_slab_hand(gap_m=0.0)
    report = contact_report(hand_v, hand_f, parts, *OBJECT)
    assert report.in_contact
    assert report.per_part == {name: name == "index" for name in PART_NAMES}
    assert report.fingers_in_contact == 1
    assert abs(report.min_distance_m) < 1e-9
    # Exactly the four bottom corners of the finger slab touch.
    bottom = np.flatnonzero(np.isclose(hand_v[:, 2], 0.02) & (parts == 2))
    np.testing.assert_array_equal(report.contact_vertex_ids, bottom)
    assert len(bottom) == 4


def test_threshold_decides_a_1mm_gap():
    hand_v, hand_f, parts = _two_slab_hand(gap_m=0.001)
    near = contact_report(hand_v, hand_f, parts, *OBJECT, threshold_m=0.002)
    strict = contact_report(hand_v, hand_f, parts, *OBJECT, threshold_m=0.0005)
    assert near.in_contact and near.fingers_in_contact == 1
    assert not strict.in_contact and strict.fingers_in_contact == 0
    assert near.min_distance_m == pytest.approx(0.001, abs=1e-9)


def test_penetrating_vertices_are_in_contact_with_negative_distance():
    hand_v, hand_f, parts = _two_slab_hand(gap_m=-0.003)
    report = contact_report(hand_v, hand_f, parts, *OBJECT, threshold_m=0.0)
    assert report.in_contact
    assert report.min_distance_m == pytest.approx(-0.003, abs=1e-9)


def test_without_parts_only_global_contact():
    hand_v, hand_f, _ = _two_slab_hand(gap_m=0.0)
    report = contact_report(hand_v, hand_f, None, *OBJECT)
    assert report.in_contact and report.per_part == {} and report.fingers_in_contact == 0


def test_contact_ratio_percent():
    hand_v, hand_f, parts = _two_slab_hand(gap_m=0.0)
    touching = contact_report(hand_v, hand_f, parts, *OBJECT)
    apart = contact_report(*_two_slab_hand(gap_m=0.01)[:2], None, *OBJECT)
    assert not apart.in_contact
    assert contact_ratio([touching, apart, True, touching]) == pytest.approx(75.0)
    assert math.isnan(contact_ratio([]))
