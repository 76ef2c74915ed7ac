"""egm-dmp learn / simulate / bench: the command-line contract, in-process and as a script."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from egm_dmp.cli import main
from egm_dmp.dmp import quaternion as quat
from egm_dmp.dmp.trajectory_io import read_columns_csv, read_demo_csv, write_demo_csv
from egm_dmp.offline.demos import resample_pose, synthetic_demo

ORIGIN = (0.25, -0.3, 0.2)


@pytest.fixture(scope="module")
def demo_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("demo") / "demo.csv"
    # A robot that reports w >= 0: the file has hemisphere jumps.
    write_demo_csv(path, *synthetic_demo(0.5 * math.pi, flip_signs=True, origin=ORIGIN))
    return path


def _bad_file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    return path


HEADER = "t,x,y,z,qw,qx,qy,qz\n"
ROW = "{t},0.3,-0.2,0.25,1,0,0,0\n"


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        (None, "no such file"),
        ("t,x,y,z,qw,qx,qy\n" + "0,0,0,0,1,0,0\n" * 20, "bad header"),
        (
            HEADER
            + "".join(ROW.format(t=k) for k in range(5))
            + "5,nan,0,0,1,0,0,0\n"
            + "".join(ROW.format(t=k) for k in range(6, 20)),
            "non-finite",
        ),
        (HEADER + "".join(ROW.format(t=k) for k in range(3)), "too few rows"),
        (HEADER + "".join(ROW.format(t=k) for k in range(10)) + ROW.format(t=3), "not strictly"),
        (HEADER + "".join(ROW.format(t=k) for k in range(10)) + "10,0,0,0,2,0,0,0\n", "norm"),
        (
            HEADER + "".join(ROW.format(t=k) for k in range(10)) + "10,a,0,0,1,0,0,0\n",
            "not a number",
        ),
    ],
)
def test_learn_rejects_bad_demonstrations(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str | None, needle: str
) -> None:
    path = tmp_path / "missing.csv" if content is None else _bad_file(tmp_path, content)
    code = main(["learn", str(path), "-o", str(tmp_path / "dmp.json")])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1
    assert needle in err and str(path) in err
    assert not (tmp_path / "dmp.json").exists()


def test_demo_csv_round_trip(tmp_path: Path) -> None:
    t, p, q = synthetic_demo(1.2 * math.pi, n=50, flip_signs=True)
    write_demo_csv(tmp_path / "d.csv", t, p, q)
    t2, p2, q2 = read_demo_csv(tmp_path / "d.csv")
    np.testing.assert_allclose(t2, t, atol=1e-12)
    np.testing.assert_allclose(p2, p, atol=1e-12)
    np.testing.assert_allclose(q2, q, atol=1e-11)


def test_learn_then_simulate_reproduces_the_demo(
    demo_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    dmp_path = tmp_path / "dmp.json"
    assert main(["learn", str(demo_csv), "-o", str(dmp_path), "--basis", "50"]) == 0
    assert dmp_path.is_file()
    out = tmp_path / "sim"
    code = main(["simulate", "--dmp", str(dmp_path), "--perturb", "none", "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 0
    assert "converged (every xi norm < 0.001): yes" in printed
    cols = read_columns_csv(out / "trajectory.csv")
    for key in (
        "t",
        "yc_x",
        "yc_y",
        "yc_z",
        "qc_w",
        "qc_x",
        "qc_y",
        "qc_z",
        "ya_x",
        "ya_y",
        "ya_z",
        "qa_w",
        "qa_x",
        "qa_y",
        "qa_z",
        "tau_a",
    ):
        assert key in cols
    t_d, p_d, q_d = read_demo_csv(demo_csv)
    mask = cols["t"] <= t_d[-1]
    p_ref, q_ref = resample_pose(cols["t"][mask], t_d, p_d, q_d)
    y_a = np.column_stack([cols[f"ya_{c}"] for c in "xyz"])[mask]
    q_a = np.column_stack([cols[f"qa_{c}"] for c in "wxyz"])[mask]
    pos = np.linalg.norm(y_a - p_ref, axis=1)
    rot = [quat.so3_angle(a, b) for a, b in zip(q_a, q_ref, strict=True)]
    assert np.max(pos) < 1e-3  # measured 0.43 mm (4 ms hold of the ideal robot)
    assert max(rot) < 5e-3
    np.testing.assert_allclose(y_a[0], ORIGIN, atol=1e-9)
    for name in ("state_norms.png", "quaternion_spheres.png"):
        assert (out / name).stat().st_size > 10_000
    summary = json.loads((out / "summary.json").read_text())
    assert summary["converged"] is True and summary["max_tau_ratio"] < 1.01


def test_simulate_reports_non_convergence(
    demo_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    dmp_path = tmp_path / "dmp.json"
    assert main(["learn", str(demo_csv), "-o", str(dmp_path)]) == 0
    code = main(
        ["simulate", "--dmp", str(dmp_path), "--out", str(tmp_path / "o"), "--duration", "1.0"]
    )
    assert code == 1
    assert "converged (every xi norm < 0.001): no" in capsys.readouterr().out
    assert main(["simulate", "--dmp", str(tmp_path / "nope.json"), "--out", str(tmp_path)]) == 2


def test_simulate_setup1_summarises_all_trials(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(
        ["simulate", "--setup", "1", "--trials", "5", "--trial", "2", "--out", str(tmp_path)]
    )
    printed = capsys.readouterr().out
    assert code == 0
    assert "converged 5/5" in printed
    assert len(json.loads((tmp_path / "summary.json").read_text())["trials"]) == 5
    assert (tmp_path / "trajectory.csv").is_file()


def test_bench_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--json", "--repeats", "1", "--steps", "100", "--no-compare"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["machine"]["cpu_count"] >= 1
    assert 0.0 < result["ours"]["learn_s"] < 1.0
    assert result["movement_primitives_status"] == "skipped"
    assert len(result["ours"]["reproduction"]) == 5  # 0.5π … 1.9π: the loop is not vacuous
    for errors in result["ours"]["reproduction"].values():
        assert errors["max_pos_m"] < 1e-4 and errors["max_rot_rad"] < 1e-3


def test_console_script_entry_point(demo_csv: Path, tmp_path: Path) -> None:
    script = Path(sys.executable).with_name("egm-dmp")
    proc = subprocess.run(
        [str(script), "learn", str(demo_csv), "-o", str(tmp_path / "d.json")],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "d.json").is_file()
    assert "learned" in proc.stdout


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--contact", "netft"], "--contact netft"),
        (["--contact", "egm_force", "--friction", "friction.toml"], "--friction"),
    ],
)
def test_the_bimanual_demo_refuses_what_it_cannot_use_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], needle: str
) -> None:
    from egm_dmp.cli import main

    code = main(["demo", "--setup", "bimanual", "--out", str(tmp_path / "out"), *extra])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1
    assert needle in err and "--setup bimanual" in err
    assert not (tmp_path / "out").exists()  # nothing was started
