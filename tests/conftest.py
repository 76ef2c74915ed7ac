"""The ``e2e`` and ``slow`` marks.

``tests/unit/`` holds the unit tests, ``tests/e2e/`` the end-to-end tests, ``tests/support/``
the peers and helpers both use (on ``sys.path`` through pyproject's ``pythonpath``).

``e2e``: every test under ``tests/e2e/``, and the tests listed in :data:`E2E_TESTS`: the test
starts a process (egm-sim or egm-dmp, the session-log writer process, or any other Python
interpreter). A test not marked ``e2e`` that starts one fails, with a message that says to
list it below.

``slow``: the test starts no process but runs a whole closed loop for seconds of robot time
(the paper's setups, real-time runs of the simulator, whole commands). A slow test is marked
``e2e`` as well, so that ``python3 -m pytest -m "not e2e"`` is the quick run of the unit tests
(under a minute on two cores) and ``python3 -m pytest`` runs everything."""

from __future__ import annotations

import multiprocessing.process
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

# A compiled kernel that falls back to the Python reference is a bug: under the suite it
# raises (here and in every process the tests start, which inherit the environment).
os.environ["EGM_DMP_KERNEL_FALLBACK"] = "raise"

#: Single tests that start processes, in modules whose other tests do not
#: (``module::function``; every parametrization of the function).
E2E_TESTS = frozenset(
    {
        "test_bench_loop.py::test_short_run_answers_every_message_in_both_phases",
        "test_cli_offline.py::test_console_script_entry_point",
        "test_codec.py::test_refuses_non_upb_backend",
        "test_config.py::test_run_with_a_bad_config_exits_2_naming_the_field",
        "test_compiled_kernels.py::test_the_code_generator_starts_without_scipy_blas_and_the_kernels_load",
        "test_daemon_loop.py::test_a_library_caller_sees_log_lines_only_if_it_configures_logging",
        "test_daemon_loop.py::test_import_is_cheap_and_every_public_name_resolves",
        "test_daemon_loop.py::test_the_daemon_writes_its_own_session_log_with_the_dmp",
        "test_egm_proto.py::test_committed_code_is_freshly_generated",
        "test_record.py::test_any_session_log_longest_session_and_moving_arm",
        "test_record.py::test_learn_refuses_a_recording_without_motion",
        "test_record.py::test_record_learn_simulate_round_trip",
        "test_record.py::test_recording_logs_the_measured_tcp_pose",
        "test_session_log.py::test_read_session_gives_the_time_series",
        "test_sim_cli.py::test_subprocess_lockstep_run_with_truth_log",
    }
)

#: Tests that start no process but take a second or more (``module::function``).
SLOW_TESTS = frozenset(
    {
        "test_cli_offline.py::test_bench_json",
        "test_cli_offline.py::test_learn_then_simulate_reproduces_the_demo",
        "test_cli_offline.py::test_simulate_reports_non_convergence",
        "test_cli_offline.py::test_simulate_setup1_summarises_all_trials",
        "test_coupling.py::test_sideways_push_of_q_c_beyond_pi",
        "test_figures.py::test_quaternion_sphere_figure",
        "test_fuzz_codec.py::test_structured_fields",
        "test_identify_loop.py::test_an_ideal_robot_is_identified_exactly_and_ends_where_it_started",
        "test_safety_limits.py::test_impossible_measured_joints_are_rejected_not_echoed",
        "test_safety_limits.py::test_planned_joints_never_jump_over_udp",
        "test_safety_limits.py::test_random_states_torques_and_goals_keep_every_limit",
        "test_sensor_wrench.py::test_static_push_is_estimated_within_tolerance",
        "test_session_log.py::test_plot_writes_pngs",
        "test_setups.py::test_setup1_every_release_decays_exponentially",
        "test_setups.py::test_setups_without_perturbation_converge",
        "test_sim_realtime.py::test_real_time_run_sends_about_250_messages_per_second",
        "test_sim_session.py::test_comm_timeout_ends_the_session_and_a_new_one_restarts_seqno",
        "test_sim_session.py::test_scenario_restart_starts_a_second_session",
        "test_wrench.py::test_free_motion_reads_as_no_contact",
        "test_wrench.py::test_sim_server_free_motion_with_uncertain_friction",
    }
)

#: Every test below this folder is end to end.
_E2E_DIR = Path(__file__).resolve().parent / "e2e"

#: Where this interpreter and the console scripts (egm-dmp, egm-sim) live.
_BIN = Path(sys.executable).parent


def _key(item: pytest.Item) -> str:
    return f"{item.path.name}::{getattr(item, 'originalname', item.name)}"


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark the listed tests (before ``-m`` selects)."""
    for item in items:
        key = _key(item)
        slow = key in SLOW_TESTS or item.get_closest_marker("slow") is not None
        if key in SLOW_TESTS:
            item.add_marker(pytest.mark.slow)
        if _E2E_DIR in item.path.parents or key in E2E_TESTS or slow:
            item.add_marker(pytest.mark.e2e)


@pytest.fixture(autouse=True)
def _no_process_unless_e2e(
    request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch
) -> Iterator[None]:
    """Fail a test that starts a Python process without the ``e2e`` mark."""
    if request.node.get_closest_marker("e2e") is not None:
        yield
        return
    started: list[str] = []
    popen_init = subprocess.Popen.__init__
    process_start = multiprocessing.process.BaseProcess.start

    def checked_popen_init(self: subprocess.Popen[Any], args: Any, *a: Any, **k: Any) -> None:
        argv = [args] if isinstance(args, (str, bytes, Path)) else list(args)
        program = Path(str(argv[0]).split()[0]) if argv else Path()
        if program.parent == _BIN or program.name.startswith(("python", "egm-")):
            started.append(" ".join(map(str, argv))[:200])
        popen_init(self, args, *a, **k)

    def checked_start(self: multiprocessing.process.BaseProcess) -> None:
        started.append(f"multiprocessing process {self.name}")
        process_start(self)

    monkeypatch.setattr(subprocess.Popen, "__init__", checked_popen_init)
    monkeypatch.setattr(multiprocessing.process.BaseProcess, "start", checked_start)
    yield
    if started:
        pytest.fail(
            f"{request.node.nodeid} starts a process ({started[0]}) but is not marked e2e: "
            "move it to tests/e2e/ or add it to E2E_TESTS in tests/conftest.py",
            pytrace=False,
        )
