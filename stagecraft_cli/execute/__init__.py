"""The ``execute`` stage: kinematics (Pinocchio), motion primitives, safety checks, backends."""
