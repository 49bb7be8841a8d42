"""Shared fixtures: simulated sessions with ground truth."""

from __future__ import annotations

import os

# Detection's compiled loops, compiled at their first call (tests/test_jit.py tests the plain
# ones and the background compile of a first run): set before lightpen is imported.
os.environ.setdefault("LIGHTPEN_JIT", "compile")
# NumPy's BLAS on one thread in each test process (and the commands it runs), unless set: the
# tests run one process per core (pytest-xdist), and each process's BLAS threads on the same
# 2 cores fought over them, spinning: the library's small matrices (an eigh of 30 x 30) took
# 10-90x the CPU of one thread (docs/benchmarks/speed.md). Set before NumPy is imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import dataclasses  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from lightpen.simulate import preset, simulate_session  # noqa: E402


def noise_free(name: str, seed: int = 1, angle_noise: float = 0.0, **changes):
    """A preset session without image noise (angle noise kept if asked)."""
    spec = dataclasses.replace(
        preset(name, seed), pixel_noise=0.0, angle_noise_deg=angle_noise, **changes
    )
    return simulate_session(spec, seed + 1000)


@pytest.fixture
def paper_sim_clean():
    return noise_free("paper-simulation")


@pytest.fixture
def paper_exp_clean():
    return noise_free("paper-experiment", angle_noise=1.0)


def session(name: str, seed: int):
    rng = np.random.default_rng(seed)
    return simulate_session(preset(name, rng), rng)


# The slow set (``pytest -m slow``; ``pytest -m "not slow"`` leaves it out): the statistical
# studies over many sessions and the end-to-end runs of commands on full-size frames, each
# taking several seconds on a 2-core machine (``pytest --durations=60``, docs/benchmarks/
# speed.md). CI runs both sets (.ci/run). A whole module where its shared fixtures are slow.
SLOW_MODULES = {"test_report.py", "test_report_measurement.py"}
SLOW_TESTS = {
    "test_budget.py": {
        "test_a_declared_layout_std_lets_the_images_correct_the_layout",
        "test_a_measurement_carries_the_declared_layout_uncertainty",
        "test_the_total_std_covers_a_layout_off_its_file",
        "test_the_image_noise_is_fitted_apart_from_this_sessions_layout_error",
    },
    "test_camera_calibrate.py": {"test_chessboard_corners_are_found_where_they_project"},
    "test_cli.py": {
        "test_demo_from_pixels",
        "test_reproduce_small",
        "test_simulate_images_then_calibrate_the_folder",
        "test_simulated_images_carry_the_led_diameter_to_calibrate",
    },
    "test_detect_command.py": {"test_without_camera_the_paper_bar_gives_nothing_usable"},
    "test_detect_e2e.py": {"test_paper_experiment_from_pixels_to_tip"},
    "test_detect_images.py": {"test_bad_files_are_rejected_with_reasons"},
    "test_features.py": {"test_weighted_line_circle_sphere_std_match_scatter"},
    "test_fuzz_outputs.py": {"test_existing_output_needs_force_and_is_then_replaced"},
    "test_fuzz_runs.py": {
        "test_pivot_method_reports_an_honest_std",
        "test_ref8_never_reports_a_confident_z_from_in_plane_rotations",
    },
    "test_measure.py": {"test_covariance_is_honest"},
    "test_measure_command.py": {
        "test_images_to_frames_points_and_json",
        "test_led_diameter_from_the_target_file",
        "test_never_overwrites_without_force_and_appends",
        "test_observations_source_and_calibration_covariance",
        "test_overlays_of_measured_frames_show_their_leds",
        "test_video_input",
    },
    "test_measure_run.py": {"test_observations_path_is_honest_over_many_runs"},
    "test_ml.py": {"test_noise_errors_match_reported_std_and_bound"},
    "test_progress.py": {"test_commands_draw_progress_only_on_a_terminal"},
    "test_python_api.py": {
        "test_the_library_gives_the_command_lines_tip",
        "test_the_readme_blocks_run",
    },
    "test_result_files.py": {"test_every_feature_reads_back", "test_the_paper_study_reads_back"},
    "test_serve.py": {
        "test_console_calibrates_a_simulated_pivot_session",
        "test_console_measures_points_writes_them_and_takes_one_by_hand",
        "test_server_pushes_survives_reconnects_and_stops_on_sigterm",
    },
    "test_simulate.py": {"test_simulate_measure_writes_a_run_that_measure_reads"},
    "test_two_step.py": {
        "test_a_slipped_pivot_is_refused_naming_where_the_tip_moved",
        "test_noise_free_gives_true_tip",
        "test_one_bad_led_is_named_not_reported_as_too_little_tilt",
        "test_paper_noise_statistics",
        "test_std_is_honest_over_seeded_sessions",
    },
}


# Fixtures that cost several seconds, by module ("*": session-scoped, any module): the tests
# that use one (directly or through another fixture) are dealt out to one worker together
# (``--dist loadgroup``, the mark ``xdist_group``), so that it is set up once, not once a worker.
SHARED_FIXTURES = {
    "test_budget.py": {"layout_sessions"},  # 40 ml fits: 10 CPU s
    "test_cli.py": {"images4"},  # 22 frames of 5 Mpx rendered and written: 5 CPU s
    "*": {"rendered_session"},  # 22 frames of 5 Mpx rendered and written
}

# The order tests are dealt out in (``--dist loadgroup --no-loadscope-reorder``: a test, or a
# group, at a time to a worker with two or fewer left): the modules without a costly test
# first, in the order collected, so that ``pytest -x`` meets most tests within its first minute;
# then the modules with one, the costliest first, each with its costly tests first, so that the
# two workers finish together (of the fast set or of the slow set: each ranked apart; the slow
# set, which no one runs for its first failure, with its costly modules first).
# A module's tests stay together (its module-scoped fixtures set up once per worker). A cost: CPU
# seconds from ``benchmarks/suite_cpu.py`` (a fresh clone's fast and slow sets, 2026-12-24; the
# browser test's wall time, which waits on its frames); a name without its parameters stands
# for each of its cases. (The first test to detect in a worker also compiles detection's loops,
# about 30 s: not a test's cost, left out.)
COSTLY = {
    "test_jit.py": {
        "test_a_first_run_compiles_nothing_and_the_next_loads_the_background_compile": 40,
        "test_one_compiled_version_of_each_loop_serves_a_frame": 30,
    },
    "test_serve_browser.py": {"test_console_page_measures_takes_points_and_calibrates": 30},
    "test_two_step.py": {
        "test_paper_noise_statistics": 15,
        "test_std_is_honest_over_seeded_sessions": 12,
        "test_noise_free_gives_true_tip": 3,
        "test_one_bad_led_is_named_not_reported_as_too_little_tilt": 3,
    },
    "test_budget.py": {
        "test_the_image_noise_is_fitted_apart_from_this_sessions_layout_error": 12,
        "test_a_declared_layout_std_lets_the_images_correct_the_layout": 11,
        "test_the_total_std_covers_a_layout_off_its_file": 10,
    },
    "test_verify.py": {
        "test_spat_is_honest_on_realistic_pens": 9,
        "test_spat_is_taken_about_the_sessions_estimate_of_the_inputs": 3,
    },
    "test_bounds.py": {"test_crlb_matches_ml_scatter": 9},
    "test_fuzz_runs.py": {
        "test_pivot_method_reports_an_honest_std": 9,
        "test_ref8_never_reports_a_confident_z_from_in_plane_rotations": 4,
    },
    "test_cli.py": {
        "test_simulated_images_carry_the_led_diameter_to_calibrate": 8,
        "test_simulate_images_then_calibrate_the_folder": 8,
        "test_demo_from_pixels": 6,
        "test_demo_of_a_perfect_pen": 4,
        "test_demo_from_points": 3,
        "test_the_readmes_day_runs_as_written_and_is_the_examples": 3,
        "test_refine_target_shows_the_sessions_truth_and_its_bound_rule": 3,
        "test_reproduce_small": 3,
    },
    "test_python_api.py": {
        "test_the_cli_the_api_and_the_console_write_the_same_files": 8,
        "test_the_readme_blocks_run": 8,
        "test_the_library_gives_the_command_lines_tip": 3,
    },
    "test_ml.py": {"test_noise_errors_match_reported_std_and_bound": 6},
    "test_detect_images.py": {"test_bad_files_are_rejected_with_reasons": 6},
    "test_detect_command.py": {
        "test_without_camera_the_paper_bar_gives_nothing_usable": 5,
        "test_calibrate_from_images_writes_overlays": 3,
        "test_frames_with_a_pose_flip_are_marked_in_the_observations": 3,
    },
    "test_detect_e2e.py": {
        "test_paper_experiment_from_pixels_to_tip": 5,
        "test_the_demos_rendered_centres_carry_no_view_dependent_bias": 3,
    },
    "test_measure_run.py": {"test_observations_path_is_honest_over_many_runs": 5},
    "test_bias.py": {"test_the_bias_at_the_truth_is_the_mean_error_of_noise_pairs": 5},
    "test_intervals.py": {
        "test_a_declared_layout_is_profiled_under_its_prior": 5,
        "test_each_end_is_where_the_held_fit_rises_by_t_squared": 3,
    },
    "test_fuzz_outputs.py": {"test_folder_outputs_need_force[demo]": 4},
    "test_serve.py": {
        "test_server_pushes_survives_reconnects_and_stops_on_sigterm": 4,
        "test_serve_simulate_ideal_serves_the_perfect_pen": 4,
        "test_console_calibrates_a_simulated_pivot_session": 3,
    },
    "test_features.py": {"test_weighted_line_circle_sphere_std_match_scatter": 4},
    "test_camera_calibrate.py": {
        "test_chessboard_corners_are_found_where_they_project": 4,
        "test_chessboard_recovers_the_camera": 4,
        "test_circle_grid_recovers_the_camera": 3,
    },
    "test_fuzz_files.py": {"test_simulate_images_onto_a_full_disk_is_one_clean_line": 4},
}


# First of the fast set: a test that compiles detection's loops on a fresh clone (about 30 CPU
# s), so that one worker compiles them while the other runs the quick tests that detect
# nothing; the tests that detect find them in numba's cache. (Without it both workers met a
# test that detects at once and compiled the same loops side by side: 30 and 28 CPU s.)
FIRST = {"test_jit.py": {"test_plain_loops_detect_what_the_compiled_ones_do"}}


def _stale(kind: str, table: dict, seen: dict) -> None:
    """A name in ``table`` that no test of its collected module has any more (a test renamed)
    is an error, so that the table cannot go stale unseen."""
    for module, names in table.items():
        missing = set(names) - seen.get(module, set())
        if module in seen and missing:
            raise pytest.UsageError(
                f"tests/conftest.py {kind} names {sorted(missing)} in {module}, "
                "which has no such test"
            )


@pytest.hookimpl(tryfirst=True)  # before -m deselects by the marks
def pytest_collection_modifyitems(config, items):
    """Mark the slow set (SLOW_TESTS) and put the modules with costly tests last, costliest
    first (COSTLY); a name in either table that its collected module no longer has is an
    error."""
    seen: dict = {}
    cost = {}
    for item in items:
        module = item.path.name
        name = item.originalname if hasattr(item, "originalname") else item.name
        seen.setdefault(module, set()).add(name)
        if module in SLOW_MODULES or name in SLOW_TESTS.get(module, ()):
            item.add_marker(pytest.mark.slow)
        seen[module].add(item.name)
        costs = COSTLY.get(module, {})
        cost[item.nodeid] = costs.get(item.name, costs.get(name, 0))
        for fixture in sorted(SHARED_FIXTURES.get(module, set()) & set(item.fixturenames)):
            item.add_marker(pytest.mark.xdist_group(f"{module}::{fixture}"))
        for fixture in sorted(SHARED_FIXTURES["*"] & set(item.fixturenames)):
            item.add_marker(pytest.mark.xdist_group(fixture))
    top: dict = {}  # a module's costliest test, in the fast set and in the slow set
    first: dict = {}
    for i, item in enumerate(items):
        where = (item.path, item.get_closest_marker("slow") is not None)
        top[where] = max(top.get(where, 0), cost[item.nodeid])
        first.setdefault(item.path, i)

    def order(item):
        slow = item.get_closest_marker("slow") is not None
        m = top[item.path, slow]
        lead = item.name in FIRST.get(item.path.name, ())
        return (
            slow,
            not lead,
            (m == 0) if slow else (m > 0),
            -m,
            first[item.path],
            -cost[item.nodeid],
        )

    items.sort(key=order)  # (stable: else in the order collected)
    # (only where a module was collected whole: a -k or node-id selection sees part)
    if not config.option.keyword and not any("::" in str(a) for a in config.args):
        _stale("SLOW_TESTS", SLOW_TESTS, seen)
        _stale("COSTLY", COSTLY, seen)
        _stale("FIRST", FIRST, seen)


@pytest.fixture(scope="session")
def rendered_session(tmp_path_factory):
    """``lightpen simulate --preset paper-experiment --images --out session``: a folder with the
    session's files, its rendered images (group1/, group2/) and truth.json; read only."""
    from lightpen.cli import main

    out = tmp_path_factory.mktemp("rendered") / "session"
    args = ["simulate", "--preset", "paper-experiment", "--images", "--out", str(out)]
    assert main(args) == 0
    return out
