"""Command lines of egm-dmp and egm-sim: an option's value may start with a minus sign.

Each option that takes a comma-separated list of numbers (and a few that take one
number, in exponent notation) is given a negative first component, spaced from its
option as a user types it; the parsed value must be the numbers given.
"""

from __future__ import annotations

from typing import Any

import pytest

from egm_dmp.cli import build_parser
from sim_server.cli import build_config, build_scenario, parse_args

# (argv, attribute, expected value)
EGM_DMP_CASES: list[tuple[list[str], str, Any]] = [
    (["ctl", "goal", "--position", "-0.1,0.2,0.3"], "position", [-0.1, 0.2, 0.3]),
    (
        ["ctl", "goal", "--orientation", "-0.5,0.5,0.5,0.5"],
        "orientation",
        [-0.5, 0.5, 0.5, 0.5],
    ),
    (
        ["ctl", "start", "reach", "--goal-position", "-.1,-2e-1,0"],
        "goal_position",
        [-0.1, -0.2, 0.0],
    ),
    (
        ["ctl", "start", "reach", "--goal-orientation", "-1,0,0,0"],
        "goal_orientation",
        [-1.0, 0.0, 0.0, 0.0],
    ),
    (["identify", "-o", "f.toml", "--speeds", "-0.1,0.2"], "speeds", "-0.1,0.2"),
    (["identify", "-o", "f.toml", "--amplitude", "-1e-1"], "amplitude", -0.1),
    (["learn", "d.csv", "-o", "d.json", "--tau", "-2.5e0"], "tau", -2.5),
    (["simulate", "--setup", "2", "--out", "o", "--dt", "-4e-3"], "dt", -0.004),
    (["bench-loop", "--wake-early", "-1e-4"], "wake_early", -1e-4),
    (["replay", "s.mcap", "--speed", "-1e0"], "speed", -1.0),
]


@pytest.mark.parametrize(
    ("argv", "attribute", "expected"),
    EGM_DMP_CASES,
    ids=[f"{case[0][0]}-{case[1]}" for case in EGM_DMP_CASES],
)
def test_egm_dmp_options_take_a_negative_first_number(
    argv: list[str], attribute: str, expected: Any
) -> None:
    args = build_parser(argv[0]).parse_args(argv)
    assert getattr(args, attribute) == pytest.approx(expected)


def test_a_negative_goal_still_leaves_the_other_options_alone() -> None:
    args = build_parser("ctl").parse_args(
        [
            "ctl",
            "goal",
            "--position",
            "-0.1,-0.2,-0.3",
            "--arm",
            "left",
            "--orientation",
            "-1,0,0,0",
        ]
    )
    assert (args.arm, args.position, args.orientation) == (
        "left",
        [-0.1, -0.2, -0.3],
        [-1.0, 0.0, 0.0, 0.0],
    )


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["ctl", "goal", "--position", "--arm", "left"], "expected one argument"),
        (["ctl", "goal", "--orientation", "-inf,0,0,0"], "numbers must be finite"),
        (["ctl", "goal", "--position", "-0.1,x,0"], "expected numbers separated by commas"),
        (["ctl", "goal", "--position", "-0.1,0"], "expected 3 numbers"),
    ],
    ids=["option-not-a-value", "infinite", "not-a-number", "too-short"],
)
def test_a_bad_negative_vector_is_a_usage_error_that_says_why(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        build_parser(argv[0]).parse_args(argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_egm_sim_vectors_take_a_negative_first_number() -> None:
    home = "-0.5,-1.2,0.9,0.3,0.4,0.1,-0.2"
    args = parse_args(
        [
            "--home", home,
            "--sensor-pose", "-0.01,0,0.035,1,0,0,0",
            "--tool-com", "-0.02,0,0.04",
            "--sensor-bias", "-1.5,0,0,-0.1,0,0",
            "--sensor-noise", "-0,0",
            "--push", "-1,2,-10,0,0,0,0,0",
            "--tool-mass", "-0e0",
        ]
    )  # fmt: skip
    config = build_config(args)
    assert config.arms[0].home == pytest.approx([float(v) for v in home.split(",")])
    assert config.sensor.pose == pytest.approx([-0.01, 0, 0.035, 1, 0, 0, 0])
    assert config.sensor.tool_com == pytest.approx([-0.02, 0, 0.04])
    assert config.sensor.bias == pytest.approx([-1.5, 0, 0, -0.1, 0, 0])
    (push,) = build_scenario(args).wrenches
    assert (push.start, push.duration) == (-1.0, 2.0)
    assert push.wrench[0] == -10.0


@pytest.mark.parametrize(
    "option",
    [
        "--rate", "--reply-timeout", "--seconds", "--comm-timeout", "--cond-time",
        "--torque-noise", "--joint-noise", "--max-speed-deviation", "--netft-rate",
        "--counts-per-force", "--counts-per-torque", "--netft-stop-at", "--netft-resume-at",
        "--obstacle-until", "--transport-delay", "--friction-scale", "--lead-through-start",
        "--epoch",
    ],
)  # fmt: skip
def test_egm_sim_numbers_take_a_negative_exponent(option: str) -> None:
    args = parse_args([option, "-2.5e-1"])
    assert getattr(args, option[2:].replace("-", "_")) == -0.25
