"""``lightpen reproduce``: the paper's Section 3 simulation study beside the paper's figures."""

from __future__ import annotations

from ..errors import InputError
from ..fileio import write_json
from ..simulate.paper_study import run_paper_study
from . import COMMANDS
from ._common import add_force_argument, check_outputs, fmt_vec, report_written, seed_type
from .progress import Progress

MAX_RUNS = 1000  # the paper used 20, benchmarks/tip_calibration.py 500
MAX_IMAGES = 1000


def add_parser(sub) -> None:
    p = sub.add_parser(
        "reproduce",
        help=COMMANDS["reproduce"],
        description="Simulate the paper's Section 3 study (tip error (1, 1, -1) mm, 0.05 px, "
        "11 + 11 images per run) and print its figures beside ours.",
    )
    p.add_argument("--runs", type=int, default=20, help="number of runs (default 20, as the paper)")
    p.add_argument("--seed", type=seed_type, default=0, help="random seed (default 0)")
    p.add_argument(
        "--group1-images",
        type=int,
        default=11,
        metavar="N",
        help="images in group 1 (the paper does not say; default 11 as in its experiment)",
    )
    p.add_argument("--out", metavar="FILE", help="write the figures as JSON")
    add_force_argument(p)
    p.set_defaults(func=run)


def run(args) -> int:
    if not 3 <= args.runs <= MAX_RUNS:
        raise InputError(f"must be between 3 and {MAX_RUNS}, got {args.runs}", "--runs")
    if not 3 <= args.group1_images <= MAX_IMAGES:
        raise InputError(
            f"must be between 3 and {MAX_IMAGES}, got {args.group1_images}", "--group1-images"
        )
    check_outputs({"--out": args.out}, [], force=args.force)
    with Progress("reproduce") as progress:
        study = run_paper_study(args.runs, args.seed, args.group1_images, progress)
    s = study.summary()
    print(format_table(s))
    if args.out:
        write_json(args.out, study.to_json())
        report_written([args.out])
    return 0


def format_table(s: dict) -> str:
    p, o = s["paper"], s["ours"]
    rows = [
        ("corrected-tip std (x, y, z) mm", fmt_vec(p["corrected_tip_std_mm"], 3),
         fmt_vec(o["corrected_tip_std_mm"], 3) + " mean over runs"),
        ("dx, dy std over runs mm", fmt_vec(p["dxdy_std_over_runs_mm"], 3),
         fmt_vec(o["dxdy_std_over_runs_mm"], 3)),
        ("dx, dy mean mm (true 1, 1)", fmt_vec(p["dxdy_mean_mm"], 3),
         fmt_vec(o["dxdy_mean_mm"], 3)),
        ("dz by eq (8) mm (true -1)", f"{p['dz_eq8_mm']:.3f}",
         f"{o['dz_eq8_mm']:.3f} +/- {o['dz_eq8_std_mm']:.3f}"),
        ("dz by LS slope mm", "-", f"{o['dz_slope_mm']:.3f} +/- {o['dz_slope_std_mm']:.3f}"),
        ("T''_y at beta 0, 30 deg mm", f"{p['T_y_beta0_mm']:.3f}, {p['T_y_beta30_mm']:.3f}",
         f"{o['T_y_beta0_mm']:.3f}, {o['T_y_beta30_mm']:.3f}"),
        ("Ref.[8] dx, dy, dz mean mm", "~1, ~1, wrong (Fig. 4)",
         fmt_vec(o["ref8_corrections_mean_mm"], 3)),
        ("Ref.[8] dx, dy, dz std mm", "-", fmt_vec(o["ref8_corrections_std_mm"], 3)),
        ("Ref.[8] runs with z flagged", "-", f"{o['ref8_runs_z_flagged']} of {s['runs']}"),
    ]  # fmt: skip
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows + [("", "paper")])
    head = f"ours ({s['runs']} runs, seed {s['seed']}, {s['images_group1']} + 11 images)"
    out = [f"{'':{w0}}  {'paper':{w1}}  {head}"]
    out += [f"{a:{w0}}  {b:{w1}}  {c}" for a, b, c in rows]
    return "\n".join(out)
