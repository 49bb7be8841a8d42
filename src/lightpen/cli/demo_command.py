"""``lightpen demo``: the main job on the built-in example, with no arguments."""

from __future__ import annotations

import os

import numpy as np

from ..calibrate import DEFAULT_METHOD, METHODS
from ..errors import DegenerateError
from ..fileio import write_json
from ._common import fmt_vec
from .simulate_command import build_session, write_session


def add_parser(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="simulate the paper's experiment, calibrate it, show the result beside the truth",
        description="Simulate the paper's Section 4 experiment (1900 mm, 11 + 11 images), "
        "calibrate the tip with every method and print each beside the truth.",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--out", metavar="DIR", help="also write the session and results here")
    p.set_defaults(func=run)


def run(args) -> int:
    session = build_session("paper-experiment", args.seed)
    spec, truth = session.spec, session.truth
    if args.out:
        write_session(session, args.out)
    print(
        f"simulated the paper's experiment: {len(session.frames)} frames at "
        f"{np.linalg.norm(truth.pivot):.0f} mm, {spec.pixel_noise} px noise (seed {args.seed})"
    )
    print(f"true tip             {fmt_vec(truth.tip)} mm")
    order = [DEFAULT_METHOD] + [m for m in METHODS if m != DEFAULT_METHOD]
    for m in order:
        try:
            r = METHODS[m](spec.camera, spec.target, session.frames)
        except DegenerateError as exc:
            print(f"{m:<10} failed: {exc.message}")
            continue
        tag = " (default)" if m == DEFAULT_METHOD else ""
        print(
            f"{m + tag:<20} {fmt_vec(r.tip)} mm, error {fmt_vec(r.tip - truth.tip)}, "
            f"std {fmt_vec(r.tip_std)}"
        )
        for w in r.warnings:
            print(f"{'':<21}warning: {w}")
        if args.out:
            write_json(os.path.join(args.out, f"result-{m}.json"), r.to_json())
    if args.out:
        print(f"wrote {args.out}/")
    return 0
