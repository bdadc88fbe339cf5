"""StageCraft: stage the scene before a robot policy runs."""

__version__ = "0.1.0"
