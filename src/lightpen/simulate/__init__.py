"""Simulated pivot sessions with ground truth (scenes; rendered images come later)."""

from .scene import (
    PRESETS,
    PoseSpec,
    SceneSpec,
    Session,
    Truth,
    paper_base_rotation,
    paper_camera,
    preset,
    simulate_session,
)

__all__ = [
    "PRESETS",
    "PoseSpec",
    "SceneSpec",
    "Session",
    "Truth",
    "paper_base_rotation",
    "paper_camera",
    "preset",
    "simulate_session",
]
