"""The paper's Section 3 simulation study, run again: its figures beside ours."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from ..calibrate.details import TwoStepDetails
from ..calibrate.ref8 import calibrate_ref8_with_raw
from ..calibrate.two_step import calibrate_two_step
from ..errors import check_array
from ..fileio import json_document, read_json, to_jsonable
from .scene import paper_simulation_spec, simulate_session

__all__ = ["PAPER_FIGURES", "PaperStudy", "run_paper_study"]

PAPER_FIGURES = {
    "corrected_tip_std_mm": [0.044, 0.026, 0.122],
    "dxdy_std_over_runs_mm": [0.033, 0.030],
    "dxdy_mean_mm": [1.0, 1.0],
    "dz_eq8_mm": -0.960,
    "T_y_beta0_mm": 150.020,
    "T_y_beta30_mm": 149.540,
    "ref8_dz": "no correct value (Fig. 4)",
}
"""The paper's Section 3 figures (simulation with tip error (1, 1, -1) mm, 20 runs)."""


@dataclass(frozen=True)
class PaperStudy:
    """Results of ``runs`` simulated sessions of the paper's Section 3.

    All arrays are per run: ``repeatability`` (runs, 3) the std of the corrected T'_k of group 1;
    ``dxdy`` (runs, 2) step 1's corrections; ``dz_eq8`` and ``dz_slope`` (runs,) step 2's z error
    by eq (8) on the beta = 0 and 30 deg frames and by the least-squares slope; ``ty_ends``
    (runs, 2) T''_y at those two frames; ``ref8`` (runs, 3) Ref. [8]'s raw LM corrections
    (dx, dy, dz) and ``ref8_z_flagged`` the number of runs in which it reported z unobservable.
    """

    runs: int
    seed: int
    n_group1: int
    repeatability: np.ndarray
    dxdy: np.ndarray
    dz_eq8: np.ndarray
    dz_slope: np.ndarray
    ty_ends: np.ndarray
    ref8: np.ndarray
    ref8_z_flagged: int
    paper: dict = field(default_factory=lambda: dict(PAPER_FIGURES))

    def summary(self) -> dict:
        """Paper and ours side by side, JSON-ready."""
        r8 = self.ref8
        ours = {
            "corrected_tip_std_mm": self.repeatability.mean(axis=0),
            "corrected_tip_std_range_mm": [
                self.repeatability.min(axis=0),
                self.repeatability.max(axis=0),
            ],
            "dxdy_std_over_runs_mm": self.dxdy.std(axis=0, ddof=1),
            "dxdy_mean_mm": self.dxdy.mean(axis=0),
            "dz_eq8_mm": float(self.dz_eq8.mean()),
            "dz_eq8_std_mm": float(self.dz_eq8.std(ddof=1)),
            "dz_slope_mm": float(self.dz_slope.mean()),
            "dz_slope_std_mm": float(self.dz_slope.std(ddof=1)),
            "T_y_beta0_mm": float(self.ty_ends[:, 0].mean()),
            "T_y_beta30_mm": float(self.ty_ends[:, 1].mean()),
            "ref8_corrections_mean_mm": r8.mean(axis=0),
            "ref8_corrections_std_mm": r8.std(axis=0, ddof=1),
            "ref8_dz_range_mm": [float(r8[:, 2].min()), float(r8[:, 2].max())],
            "ref8_runs_z_flagged": self.ref8_z_flagged,
        }
        return {
            "runs": self.runs,
            "seed": self.seed,
            "images_group1": self.n_group1,
            "paper": self.paper,
            "ours": ours,
        }

    def to_json(self) -> dict:
        """The file ``lightpen reproduce --out`` writes: :meth:`summary` and the per-run values
        it comes from (``format: lightpen-paper-study``)."""
        per_run = {name: getattr(self, name) for name in _PER_RUN}
        doc = {"format": "lightpen-paper-study", "version": 1, **self.summary()}
        return to_jsonable(doc | {"per_run": per_run})

    @classmethod
    def from_json(cls, doc: dict, source: str | None = None) -> PaperStudy:
        """The study a :meth:`to_json` document holds.

        Raises
        ------
        InputError
            If ``doc`` is not a paper study.
        """
        with json_document(doc, "lightpen-paper-study", "lightpen paper study", source):
            runs, per_run = int(doc["runs"]), doc["per_run"]
            arrays = {
                name: check_array(per_run[name], name, (runs, *shape), source)
                for name, shape in _PER_RUN.items()
            }
            if not isinstance(doc["paper"], dict):
                raise TypeError
            return cls(
                runs=runs, seed=int(doc["seed"]), n_group1=int(doc["images_group1"]),
                ref8_z_flagged=int(doc["ours"]["ref8_runs_z_flagged"]), paper=dict(doc["paper"]),
                **arrays,
            )  # fmt: skip

    @classmethod
    def load(cls, path) -> PaperStudy:
        """Read the JSON of ``lightpen reproduce --out``."""
        path = os.fspath(path)
        return cls.from_json(read_json(path), path)


_PER_RUN = {"repeatability": (3,), "dxdy": (2,), "dz_eq8": (), "dz_slope": (), "ty_ends": (2,),
            "ref8": (3,)}  # fmt: skip


def run_paper_study(runs: int = 20, seed: int = 0, n_group1: int = 11, progress=None) -> PaperStudy:
    """Simulate the paper's Section 3 ``runs`` times and calibrate each session.

    Parameters
    ----------
    runs : int
        Number of simulated sessions (the paper uses 20).
    seed : int
        Seed of the whole study; run i uses the i-th child of ``np.random.SeedSequence(seed)``.
    n_group1 : int
        Images in group 1 (the paper does not say; 11 as in its experiment by default).
    progress : callable, optional
        Called as ``progress(done, runs)`` after each run.
    """
    children = np.random.SeedSequence(seed).spawn(runs)
    rep, dxdy, dz8, dzs, ty, r8 = [], [], [], [], [], []
    flagged = 0
    for child in children:
        rng = np.random.default_rng(child)
        spec = paper_simulation_spec(rng, n_group1=n_group1)
        session = simulate_session(spec, rng)
        res = calibrate_two_step(spec.camera, spec.target, session.frames)
        d = res.details
        assert isinstance(d, TwoStepDetails)  # what calibrate_two_step returns
        rep.append(d.repeatability_mm)
        dxdy.append([d.dx, d.dy])
        dz8.append(d.dz_eq8)
        dzs.append(d.dz)
        g2 = d.group2
        i0, i1 = int(np.argmin(g2["sin_beta"])), int(np.argmax(g2["sin_beta"]))
        ty.append([g2["T_y"][i0], g2["T_y"][i1]])
        ref, raw = calibrate_ref8_with_raw(spec.camera, spec.target, session.frames)
        r8.append(raw)  # the raw LM values, also where z is flagged (the result has no z)
        flagged += int(any(w.startswith("z of the tip") for w in ref.warnings))
        if progress is not None:
            progress(len(rep), runs)
    return PaperStudy(
        runs=runs,
        seed=seed,
        n_group1=n_group1,
        repeatability=np.array(rep),
        dxdy=np.array(dxdy),
        dz_eq8=np.array(dz8),
        dz_slope=np.array(dzs),
        ty_ends=np.array(ty),
        ref8=np.array(r8),
        ref8_z_flagged=flagged,
    )
