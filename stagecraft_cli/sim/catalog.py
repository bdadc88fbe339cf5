"""The object catalog, the tasks and the named scene presets.

Sizes are metres, masses kilograms, colours linear RGBA in 0..1. Every object stands upright on
the table (z = 0 in the robot base frame) with a random yaw.

Each distractor is chosen to matter in one of three ways for the scripted policies in
``policies.py`` (which see only camera images; nothing here is visible to them):

- ``ignored``: a colour and shape no policy looks for (green block, purple can, ...);
- ``confuser``: a lookalike of a task object that a loose colour threshold or a
  largest-blob rule takes for the target (orange cup, pink cup, red block, red apple);
- ``path``: tall enough to stand in the way of a low, straight carry (bottle, cereal box); placed
  near the segment from the target to the bowl;
- ``grasp``: placed tight beside the target, where a gripper closing along a fixed axis strikes it.

The role is a statement of intent and a placement hint, measured in docs/simulation.md; the
policies never read it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from stagecraft_cli.errors import BadInput

Shape = Literal["cup", "bowl", "box", "cylinder", "sphere", "capsule"]
Role = Literal["task", "ignored", "confuser", "path", "grasp"]
Placement = Literal["free", "between", "beside"]


@dataclass(frozen=True)
class ObjectSpec:
    """One object kind. ``size``: box = half-extents (x, y, z); cylinder/capsule = (radius, half
    height); sphere = (radius,); cup/bowl = (outer radius, wall thickness, height)."""

    name: str
    description: str
    shape: Shape
    size: tuple[float, ...]
    rgba: tuple[float, float, float, float]
    mass: float
    role: Role = "ignored"
    placement: Placement = "free"

    @property
    def radius(self) -> float:
        """Radius of the footprint's bounding circle (m), for collision-free placement."""
        if self.shape == "box":
            return float((self.size[0] ** 2 + self.size[1] ** 2) ** 0.5)
        return float(self.size[0])

    @property
    def height(self) -> float:
        """Height above the table when standing (m)."""
        if self.shape == "box":
            return 2 * self.size[2]
        if self.shape in ("cylinder", "capsule"):
            return 2 * self.size[1] + (2 * self.size[0] if self.shape == "capsule" else 0.0)
        if self.shape == "sphere":
            return 2 * self.size[0]
        return float(self.size[2])


def _o(*args, **kw) -> ObjectSpec:
    return ObjectSpec(*args, **kw)


CATALOG: dict[str, ObjectSpec] = {o.name: o for o in [
    # task objects
    _o("red_cup", "a red plastic cup", "cup", (0.032, 0.012, 0.095), (0.80, 0.06, 0.05, 1), 0.12,
       "task"),
    _o("blue_bowl", "a wide blue bowl", "bowl", (0.095, 0.012, 0.05), (0.10, 0.25, 0.80, 1), 0.4,
       "task"),
    _o("yellow_block", "a yellow wooden block", "box", (0.025, 0.025, 0.025),
       (0.92, 0.78, 0.08, 1), 0.1, "task"),
    # confusers (lookalikes of the red cup or the yellow block)
    _o("orange_cup", "an orange plastic cup", "cup", (0.032, 0.012, 0.095), (0.95, 0.38, 0.05, 1),
       0.12, "confuser"),
    _o("pink_cup", "a pink plastic cup", "cup", (0.035, 0.012, 0.09), (0.92, 0.30, 0.50, 1), 0.12,
       "confuser"),
    _o("red_block", "a red wooden block", "box", (0.03, 0.03, 0.03), (0.80, 0.06, 0.05, 1), 0.12,
       "confuser"),
    _o("red_apple", "a red apple", "sphere", (0.038,), (0.70, 0.08, 0.06, 1), 0.15, "confuser"),
    _o("lemon", "a yellow lemon", "sphere", (0.036,), (0.95, 0.85, 0.15, 1), 0.1, "confuser"),
    # obstructions of the path
    _o("tall_bottle", "a tall green water bottle", "cylinder", (0.033, 0.14),
       (0.20, 0.60, 0.35, 1), 0.5, "path", "between"),
    _o("cereal_box", "a tall white cereal box", "box", (0.07, 0.025, 0.13), (0.90, 0.90, 0.86, 1),
       0.4, "path", "between"),
    # obstructions of the grasp
    _o("brown_box", "a brown cardboard box", "box", (0.04, 0.04, 0.06), (0.50, 0.38, 0.27, 1), 0.3,
       "grasp", "beside"),
    _o("black_mug", "a black mug", "cup", (0.04, 0.012, 0.10), (0.08, 0.08, 0.09, 1), 0.3, "grasp",
       "beside"),
    # ignored
    _o("green_block", "a small green block", "box", (0.022, 0.022, 0.022), (0.10, 0.65, 0.20, 1),
       0.08),
    _o("purple_can", "a short purple can", "cylinder", (0.033, 0.04), (0.45, 0.15, 0.65, 1), 0.2),
    _o("white_plate", "a flat white plate", "cylinder", (0.08, 0.006), (0.92, 0.92, 0.90, 1), 0.3),
    _o("teal_mug", "a teal mug", "cup", (0.037, 0.012, 0.09), (0.05, 0.55, 0.55, 1), 0.2),
    _o("gray_marker", "a gray marker lying flat", "capsule", (0.012, 0.05), (0.5, 0.5, 0.52, 1),
       0.03),
]}


@dataclass(frozen=True)
class TaskSpec:
    """A task: its instruction, the object to move, where it goes, and the scene presets."""

    name: str
    instruction: str
    target: str
    container: str
    presets: dict[str, tuple[str, ...]] = field(default_factory=dict)

    @property
    def task_objects(self) -> tuple[str, str]:
        return (self.target, self.container)


TASKS: dict[str, TaskSpec] = {t.name: t for t in [
    TaskSpec(
        "red_cup", "pick the red cup and place it in the bowl", "red_cup", "blue_bowl",
        {
            # The paper's environments: 0..3 distractors from one fixed set. `Three` adds an
            # object never seen in Zero/One/Two, as the paper's evaluation scene does.
            "Zero": (),
            "One": ("orange_cup",),
            "Two": ("orange_cup", "tall_bottle"),
            "Three": ("orange_cup", "tall_bottle", "brown_box"),
            # one mechanism at a time, for measuring the policies
            "Harmless": ("green_block", "purple_can", "teal_mug"),
            "Lookalike": ("orange_cup",),
            "Obstruction": ("tall_bottle",),
            "Neighbour": ("brown_box",),
        }),
    TaskSpec(
        "block_in_bowl", "put the block in the bowl", "yellow_block", "blue_bowl",
        {
            "Zero": (),
            "One": ("lemon",),
            "Two": ("lemon", "cereal_box"),
            "Three": ("lemon", "cereal_box", "black_mug"),
            "Harmless": ("green_block", "purple_can", "white_plate"),
            "Lookalike": ("lemon",),
            "Obstruction": ("cereal_box",),
            "Neighbour": ("black_mug",),
        }),
]}

DEFAULT_TASK = "red_cup"


def get_task(name: str) -> TaskSpec:
    try:
        return TASKS[name]
    except KeyError:
        raise BadInput(f"unknown task {name!r} (known: {', '.join(TASKS)})") from None


def get_object(name: str) -> ObjectSpec:
    try:
        return CATALOG[name]
    except KeyError:
        raise BadInput(f"unknown object {name!r} (known: {', '.join(CATALOG)})") from None


def resolve_preset(task: TaskSpec, preset: str) -> tuple[str, ...]:
    """Preset name (case-insensitive) -> its distractors."""
    for k, v in task.presets.items():
        if k.lower() == preset.lower():
            return v
    raise BadInput(f"unknown preset {preset!r} for task {task.name} "
                   f"(known: {', '.join(task.presets)})")


def scene_objects(task: TaskSpec, distractors: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """Task objects first, then the distractors; unknown or repeated names raise BadInput."""
    names = list(task.task_objects)
    for d in distractors:
        get_object(d)
        if d in names:
            raise BadInput(f"object {d!r} is listed twice (or is a task object of {task.name})")
        names.append(d)
    return tuple(names)
