"""benchmarks/lifting_compare.py on recorded lifting runs: the numbers the lifting README cites at
323 200 env steps, and the 3-block minimum's verdicts, come out of the committed rows; bad budgets, labels
and block counts are refused."""

from __future__ import annotations

import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import lifting_compare
from learning_curves import read_run

ROOT = Path(__file__).resolve().parents[1]
RUNS = ROOT / "benchmarks" / "results" / "fetch_lifting"


def test_the_table_cuts_every_run_at_the_same_budget() -> None:
    below = lifting_compare.cut(read_run(RUNS / "below_held_future_s0"), 323_200)
    perceived = lifting_compare.cut(read_run(RUNS / "perceived_below_held_future_s0"), 323_200)
    assert below[-1]["env_steps"] == perceived[-1]["env_steps"] == 323_200
    lines = lifting_compare.table(["below", "perceived"], [below, perceived])
    assert len(lines) == 4
    below_row, perceived_row = (line.split(" | ") for line in lines[2:])
    assert below_row[2:4] == ["0.400", "0.350 / 0.220"]
    assert below_row[8] == "coplanar 0, held 61, below 3"
    assert perceived_row[2] == "0.175"
    assert perceived_row[8] == "coplanar 0, held 41, below 0"


def test_reach_gives_env_steps_and_wall_time_or_not_reached() -> None:
    rows = read_run(RUNS / "below_held_future_s0")
    assert lifting_compare.reach(rows, "sr_nontrivial/C1", 0.8).startswith("643,200 (")
    assert lifting_compare.reach(rows, "sr_nontrivial/S2", 0.5) == "not reached"


def test_a_budget_below_the_first_row_and_wrong_labels_are_refused(tmp_path: Path) -> None:
    with pytest.raises(SystemExit, match="below a run's first row"):
        lifting_compare.cut(read_run(RUNS / "below_held_future_s0"), -1)
    script = ROOT / "benchmarks" / "lifting_compare.py"
    done = subprocess.run(
        [sys.executable, str(script), str(RUNS / "below_held_future_s0"), "--label", "a", "b"],
        capture_output=True,
        text=True,
    )
    assert done.returncode != 0
    assert "--label needs 1 labels" in done.stderr
    out = tmp_path / "compare.md"
    subprocess.run(
        [sys.executable, str(script), str(RUNS / "below_held_future_s0"), "--out", str(out)], check=True
    )
    assert "1,003,200" in out.read_text()


def test_the_3block_minimum_is_judged_from_the_rows(tmp_path: Path) -> None:
    """Within 1 M env steps the stack-build-goal run meets S2 and P3, not S3; its rows past that budget
    meet all three parts."""
    run = RUNS / "b3_stackpair_gap_build_stack_s0"
    within = lifting_compare.cut(read_run(run), 998_400)
    assert lifting_compare.minimum_3blocks(within) == {
        "S2 reaches": True,
        "S3 last 3": False,
        "P3 last 3": True,
    }
    line = lifting_compare.table_3blocks(["build stack"], [within])[2].split(" | ")
    assert line[1:7] == ["998,400", "0.933", line[3], "0.683 / 0.775", "0.017 / 0.050", "0.133 / 0.225"]
    assert line[3].startswith("886,400 (")
    assert line[7] == "coplanar 1, stack 13, stack_held 57, pair_held 0"
    assert line[-1] == "S2 reaches yes, S3 last 3 no, P3 last 3 yes |"
    extended = tmp_path / "extended"
    extended.mkdir()
    shutil.copy(run / "metrics_extended.csv", extended / "metrics.csv")
    past = lifting_compare.cut(read_run(extended), 1_126_400)
    assert all(lifting_compare.minimum_3blocks(past).values())
    assert lifting_compare.table_3blocks(["past"], [past])[2].endswith("| yes |")


def test_a_mean_at_the_bar_meets_it_whatever_the_order_of_the_rows() -> None:
    """0.125, 0.075, 0.1 and 0.075, 0.1, 0.125 have the mean 0.1 up to one ulp, on either side."""
    for p3 in ((0.125, 0.075, 0.1), (0.075, 0.1, 0.125)):
        rows = [
            {"env_steps": float(i), "sr_nontrivial/S2": 0.5, "sr_nontrivial/S3": 0.1, "sr_nontrivial/P3": v}
            for i, v in enumerate(p3)
        ]
        assert lifting_compare.minimum_3blocks(rows) == {
            "S2 reaches": True,
            "S3 last 3": True,
            "P3 last 3": True,
        }
    rows = [
        {"env_steps": 0.0, "sr_nontrivial/S2": 0.475, "sr_nontrivial/S3": 0.075, "sr_nontrivial/P3": 0.075}
    ]
    assert not any(lifting_compare.minimum_3blocks(rows).values())


def test_the_3block_table_refuses_a_2block_run() -> None:
    script = ROOT / "benchmarks" / "lifting_compare.py"
    done = subprocess.run(
        [sys.executable, str(script), str(RUNS / "below_held_future_s0"), "--blocks", "3"],
        capture_output=True,
        text=True,
    )
    assert done.returncode != 0
    assert "--blocks 3 needs 3-block runs; no sr_nontrivial/S3 in below_held_future_s0" in done.stderr


@pytest.mark.parametrize("name", ["minimum_3blocks.md", "minimum_3blocks_curves.md"])
def test_the_committed_3block_minimum_table_is_what_its_command_gives(tmp_path: Path, name: str) -> None:
    """The 3-block tables the lifting README cites for its verdicts (all runs; the runs of the figure) are
    regenerated from the committed rows by the command in their first line."""
    committed = (RUNS / name).read_text()
    command = shlex.split(committed.splitlines()[0].removeprefix("Command: `").removesuffix("`"))
    assert command[:2] == ["python", "benchmarks/lifting_compare.py"]
    out = tmp_path / "again.md"
    args = list(command[2:])
    args[args.index("--out") + 1] = str(out)
    if "--figure" in args:  # drawn into the temporary folder, not over the committed figure
        args[args.index("--figure") + 1] = str(tmp_path / "again.png")
    subprocess.run([sys.executable, str(ROOT / command[1]), *args], check=True, cwd=ROOT, capture_output=True)
    assert out.read_text().splitlines()[2:] == committed.splitlines()[2:]


def test_the_3block_figure_draws_the_minimum_and_needs_three_blocks(tmp_path: Path) -> None:
    """The figure reads the extended rows where a run has them and is refused for the 2-block table."""
    script = ROOT / "benchmarks" / "lifting_compare.py"
    extended = RUNS / "b3_stackpair_gap_build_stack_s0"
    assert (extended / lifting_compare.EXTENDED_ROWS).is_file()
    figure = tmp_path / "minimum.png"
    drawn = lifting_compare.figure_3blocks(["extended"], [extended], 998_400, figure)
    assert figure.stat().st_size > 10_000
    extended_rows = read_run(extended, lifting_compare.EXTENDED_ROWS)
    assert extended_rows[-1]["env_steps"] > 998_400 >= read_run(extended)[-1]["env_steps"]
    for ax in drawn.axes:  # S2, S3, P3: the run's line goes to its last extended row
        (line,) = ax.get_lines()[:1]
        assert line.get_xdata()[-1] == extended_rows[-1]["env_steps"]
    s3 = drawn.axes[1].get_lines()[0].get_ydata()
    assert max(s3) >= lifting_compare.MINIMUM_3BLOCKS["S3 last 3"]  # past the budget, S3 got there
    done = subprocess.run(
        [sys.executable, str(script), str(RUNS / "below_held_future_s0"), "--figure", str(figure)],
        capture_output=True,
        text=True,
    )
    assert done.returncode != 0
    assert "--figure draws the 3-block minimum's curves; it needs --blocks 3, got 2" in done.stderr
