"""Simulated pivot sessions with ground truth (scenes; rendered images come later)."""

from .scene import (
    PRESETS,
    PoseSpec,
    SceneSpec,
    Session,
    Truth,
    paper_base_rotation,
    paper_camera,
    paper_simulation_spec,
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
    "paper_simulation_spec",
    "preset",
    "simulate_session",
]
