"""The ``ground`` stage: from a plan's object names to 3D grasp targets in the robot's base frame.

Modules: ``geometry`` (camera maths, frames named), ``masks`` (masks from boxes and depth),
``detectors`` (the interface and the simulator oracle), ``vlm`` and ``boxes`` (vision-language
boxes), ``sam3`` (SAM 3 through transformers), ``select`` (one candidate per name),
``plan_input``, ``calibration``, ``targets`` (the output schema), ``annotate``, ``run``.
"""
