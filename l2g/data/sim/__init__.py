"""Grasp simulation in pybullet: the GPNet gripper, one grasp trial, parallel trials.

Outcome codes are the GPNet simulator's (REFERENCE.md), so labels, evaluators and the
released data mean the same thing. INCORRECT_CONTACT is defined by the authors but never
returned, here as there.
"""

SUCCESS = 0
COLLISION_GROUND = 1
COLLISION_OBJECT = 2
UNTOUCHED = 3
INCORRECT_CONTACT = 4
FALLEN = 5
TIMEOUT = 6

OUTCOME_NAMES = (
    "success",
    "collision_ground",
    "collision_object",
    "untouched",
    "incorrect_contact",
    "fallen",
    "timeout",
)
"""OUTCOME_NAMES[code] is the name of an outcome code."""

START_COLLISIONS = (COLLISION_GROUND, COLLISION_OBJECT)
"""Outcomes decided at placement, before the fingers move."""
