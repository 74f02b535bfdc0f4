"""``hme report`` pools only comparable, independent runs and draws every figure readably.

Run directories are written by hand (config.json + metrics.csv, as the runner writes them); the report's
figures are caught before they are closed, so the tests read the colours, texts and title boxes that the
PNGs show.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import matplotlib.colors as mcolors
import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.figure import Figure

from hme.experiments.report import write_report
from hme.fetch.trainer import FetchTrainerConfig
from hme.train.run_dir import MetricsFile, RunPaths, write_json

EPOCHS = 4


def _fetch_run(
    root: Path,
    where: str,
    preset: str,
    seed: int,
    *,
    level: float = 0.5,
    epochs: int = EPOCHS,
    scale: str = "tiny",
    partner: str = "simulated",
    trainer: Mapping[str, Any] | None = None,
    columns: tuple[str, ...] = ("social_fraction", "discovered", "sr_nontrivial"),
    competence: float = 0.2,
) -> Path:
    """A Fetch run directory; ``columns`` picks which optional column families it logs."""
    paths = RunPaths(root / where)
    paths.root.mkdir(parents=True)
    config = {
        "preset": preset,
        "kind": "fetch",
        "seed": seed,
        "scale": scale,
        "epochs": epochs,
        "partner": {"kind": partner},
        "trainer": {"n_blocks": 2, **(trainer or {})},
    }
    write_json(paths.config, config)
    metrics = MetricsFile(paths.metrics)
    for epoch in range(epochs + 1):
        row: dict[str, float] = {
            "epoch": epoch,
            "episodes": 100 * epoch,
            "env_steps": 4000 * epoch,
            "global_sr": level * epoch / epochs + 0.01 * seed,
            "known_goals": epoch + seed,
            "stepping_stones": 2.0 * epoch,
            "sr/C1": 0.2 * epoch / epochs,
        }
        if "social_fraction" in columns:
            row["social_fraction"] = 0.1 + 0.01 * seed
        if "discovered" in columns:
            row |= {"discovered/S3": float(epoch + seed), "discovered/S2&S3": float(epoch)}
        if "sr_nontrivial" in columns:
            row |= {"sr_nontrivial/C1": competence, "sr_nontrivial/S2": competence / 2}
        metrics.append(row)
    return paths.root


def _maze_run(
    root: Path,
    where: str,
    p_percent: int,
    seed: int,
    coverage: float,
    *,
    scale: str = "tiny",
    partner: str = "simulated",
) -> None:
    """A Four Rooms run directory whose coverage and global SR reach ``coverage`` at the last epoch."""
    paths = RunPaths(root / where)
    paths.root.mkdir(parents=True)
    write_json(
        paths.config,
        {
            "preset": f"maze-four-rooms-p{p_percent}",
            "kind": "maze",
            "seed": seed,
            "scale": scale,
            "epochs": 2,
            "partner": {"kind": partner},
            "trainer": {"maze": "four-rooms", "query_probability": p_percent / 100},
        },
    )
    metrics = MetricsFile(paths.metrics)
    for epoch in range(3):
        cells = {f"sr/cell{k}": float(k <= 15 * epoch) for k in range(1, 41)}
        value = coverage * epoch / 2
        metrics.append(
            {"epoch": epoch, "episodes": 4000 * epoch, "global_sr": value, "coverage": value, **cells}
        )


@pytest.fixture
def figures(monkeypatch: pytest.MonkeyPatch) -> Iterator[dict[str, Any]]:
    """The report's figures by file name, kept open after they are saved (``plt.close`` does nothing)."""
    caught: dict[str, Any] = {}
    savefig = Figure.savefig

    def save_and_keep(figure: Figure, fname: Any, *args: Any, **kwargs: Any) -> None:
        savefig(figure, fname, *args, **kwargs)
        caught[Path(fname).name] = figure

    monkeypatch.setattr(Figure, "savefig", save_and_keep)
    monkeypatch.setattr(plt, "close", lambda *args: None)
    yield caught
    monkeypatch.undo()
    for figure in caught.values():
        plt.close(figure)


def _summary(report: Path) -> dict[str, Any]:
    return json.loads((report.parent / "summary.json").read_text())


def _legend_colors(figure: Any) -> dict[str, str]:
    """``{legend label: colour}`` over the figure's axes and figure legends (``(n=k)`` left off)."""
    out: dict[str, str] = {}
    legends = [ax.get_legend() for ax in figure.axes] + list(figure.legends)
    for legend in legends:
        if legend is None:
            continue
        for handle, text in zip(legend.legend_handles, legend.get_texts(), strict=True):
            label = text.get_text().replace("\n", " ").split(" (n=")[0]
            if hasattr(handle, "get_color") and not hasattr(handle, "get_facecolor"):
                color = handle.get_color()
            else:
                color = np.asarray(handle.get_facecolor()).reshape(-1, 4)[0]
            out[label] = mcolors.to_hex(color)
    return out


def _clipped_texts(figure: Any) -> list[str]:
    """The titles, axis labels and legend texts that reach outside the figure (clipped in the PNG)."""
    figure.canvas.draw()
    renderer = figure.canvas.get_renderer()
    box = figure.bbox
    texts = [figure._suptitle] if figure._suptitle is not None else []
    for ax in figure.axes:
        if ax.get_visible():
            texts += [ax.title, ax.xaxis.label, ax.yaxis.label]
    for legend in [ax.get_legend() for ax in figure.axes] + list(figure.legends):
        if legend is not None:
            texts += legend.get_texts()
    clipped = []
    for text in texts:
        if not text.get_text() or not text.get_visible():
            continue
        extent = text.get_window_extent(renderer)
        if (
            extent.x0 < box.x0 - 1
            or extent.x1 > box.x1 + 1
            or extent.y0 < box.y0 - 1
            or extent.y1 > box.y1 + 1
        ):
            clipped.append(text.get_text())
    return clipped


# ------------------------------------------------------------------------------------------- grouping
def test_copies_of_one_run_count_as_one_seed(tmp_path: Path) -> None:
    """Five copies of one run are one seed: no n = 5, no t-test, the dropped copies are named."""
    for seed in range(3):
        _fetch_run(tmp_path, f"individual/seed{seed}", "individual", seed, level=0.4)
    _fetch_run(tmp_path, "hme-50/seed0", "hme-50", 0, level=0.8)
    for copy in range(3):
        _fetch_run(tmp_path, f"copies/{copy}/hme-50/seed0", "hme-50", 0, level=0.8)
    longest = _fetch_run(tmp_path, "longer/hme-50/seed0", "hme-50", 0, level=0.8, epochs=EPOCHS + 1)
    with pytest.warns(
        UserWarning, match=r"left out, a duplicate of .*longer/hme-50/seed0 \(seed 0"
    ) as caught:
        report = write_report(tmp_path, reference="individual")
    assert len([w for w in caught if "duplicate" in str(w.message)]) == 4
    summary = _summary(report)
    assert summary["groups"]["hme-50"] == [str(longest)]  # the run with the most epochs is kept
    assert {entry["kept"] for entry in summary["dropped_duplicates"]} == {str(longest)}
    assert len(summary["dropped_duplicates"]) == 4 and summary["settings"]["hme-50"]["seeds"] == [0]
    sr = summary["final"]["global_sr"]
    assert sr["hme-50"]["values"] == pytest.approx([0.8]) and sr["hme-50"]["p"] is None
    assert len(sr["individual"]["values"]) == 3
    markdown = report.read_text()
    assert "| hme-50 | 1 | 5 | 0.8 (n = 1) |" in markdown  # one seed (its last epoch), no "± 0"
    assert "0.8 ± 0" not in markdown
    assert "No t-test for `hme-50`: a single seed" in markdown
    assert "Left out as duplicates" in markdown
    for copy in range(3):
        assert f"`copies/{copy}/hme-50/seed0` (seed 0, kept `longer/hme-50/seed0`)" in markdown
    assert "`hme-50/seed0` (seed 0, kept `longer/hme-50/seed0`)" in markdown


def test_a_human_partner_run_is_not_pooled_with_simulated_runs(tmp_path: Path, figures: dict) -> None:
    for seed in (0, 1):
        _maze_run(tmp_path, f"sim/p10/seed{seed}", 10, seed, 0.4 + 0.05 * seed)
        _maze_run(tmp_path, f"sim/p0/seed{seed}", 0, seed, 0.3 + 0.05 * seed)
    _maze_run(tmp_path, "human/p10/seed0", 10, 0, 0.9, partner="human")  # same preset, scale, seed
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # not a duplicate: another partner
        report = write_report(tmp_path, reference="maze-four-rooms-p0")
    summary = _summary(report)
    assert set(summary["groups"]) == {
        "maze-four-rooms-p0",
        "maze-four-rooms-p10",
        "maze-four-rooms-p10+human",
    }
    assert summary["settings"]["maze-four-rooms-p10+human"] == {
        "preset": "maze-four-rooms-p10",
        "scale": "tiny",
        "partner": "human",
        "seeds": [0],
    }
    assert summary["final"]["coverage"]["maze-four-rooms-p10"]["values"] == pytest.approx([0.4, 0.45])
    assert summary["final"]["coverage"]["maze-four-rooms-p10+human"]["values"] == pytest.approx([0.9])
    assert summary["final"]["coverage"]["maze-four-rooms-p10"]["p"] is not None  # same setting: tested
    markdown = report.read_text()
    assert "| maze-four-rooms-p10+human | maze | tiny, shortened" in markdown and "| human | 0 |" in markdown
    assert "Separated by partner: runs answered by a human (`+human`)" in markdown
    assert "No t-test for `maze-four-rooms-p10+human`: another scale or partner" in markdown
    # Figure 7: the human run has a panel of its own, not a share of the p = 10 % curve
    fig7 = figures["fig7_global_sr.png"]
    titles = [ax.get_title() for ax in fig7.axes]
    assert titles == ["four-rooms", "four-rooms+human"]
    simulated, human = fig7.axes
    assert [line.get_label() for line in human.get_lines()] == ["SP 10 % (n=1)"]
    p10 = next(line for line in simulated.get_lines() if line.get_label().startswith("SP 10 %"))
    assert p10.get_label() == "SP 10 % (n=2)" and p10.get_ydata()[-1] == pytest.approx(0.425)
    assert (tmp_path / "report" / "fig8_four-rooms_human.png").is_file()


def test_tiny_and_paper_runs_are_separate_groups_and_figures(tmp_path: Path, figures: dict) -> None:
    for seed in (0, 1):
        _maze_run(tmp_path, f"tiny/p0/seed{seed}", 0, seed, 0.2 + 0.1 * seed)
        _maze_run(tmp_path, f"tiny/p10/seed{seed}", 10, seed, 0.3 + 0.1 * seed)
        _maze_run(tmp_path, f"paper/p0/seed{seed}", 0, seed, 0.85 + 0.05 * seed, scale="paper")
        _maze_run(tmp_path, f"paper/p10/seed{seed}", 10, seed, 1.0, scale="paper")
    report = write_report(tmp_path)
    summary = _summary(report)
    assert list(summary["groups"]) == [
        "maze-four-rooms-p0@paper",
        "maze-four-rooms-p0@tiny",
        "maze-four-rooms-p10@paper",
        "maze-four-rooms-p10@tiny",
    ]
    assert summary["reference"] == "maze-four-rooms-p0@paper"
    assert summary["final"]["coverage"]["maze-four-rooms-p10@tiny"]["values"] == pytest.approx([0.3, 0.4])
    assert summary["final"]["coverage"]["maze-four-rooms-p0@tiny"]["p"] is None  # another scale: untested
    assert summary["final"]["coverage"]["maze-four-rooms-p10@paper"]["p"] is not None
    markdown = report.read_text()
    assert "Separated by scale: the runs have scales paper, tiny" in markdown
    assert "No t-test for `maze-four-rooms-p0@tiny`, `maze-four-rooms-p10@tiny`: another scale" in markdown
    # Figures 7 and 8: one panel / figure per scale, each curve over its own scale's runs only
    fig7 = figures["fig7_global_sr.png"]
    assert [ax.get_title() for ax in fig7.axes] == ["four-rooms@paper", "four-rooms@tiny"]
    for name, last in (
        ("fig8_four-rooms_tiny.png", [0.25, 0.35]),
        ("fig8_four-rooms_paper.png", [0.875, 1.0]),
    ):
        coverage = next(ax for ax in figures[name].axes if ax.get_title().startswith("coverage"))
        assert [line.get_ydata()[-1] for line in coverage.get_lines()] == pytest.approx(last)
        for band in coverage.collections:  # mean + std within [0, 1] once scales are apart
            assert band.get_paths()[0].vertices[:, 1].max() <= 1.0 + 1e-9
    # one colour per condition: a group's curve in the generic figure and in Figures 7-8
    generic = _legend_colors(figures["curve_coverage.png"])
    for setting in ("tiny", "paper"):
        panel = _legend_colors(figures[f"fig8_four-rooms_{setting}.png"])
        assert panel["SP 0 %"] == generic[f"maze-four-rooms-p0@{setting}"]
        assert panel["SP 10 %"] == generic[f"maze-four-rooms-p10@{setting}"]
    assert len(set(generic.values())) == 4
    with pytest.raises(ValueError, match=r"'maze-four-rooms-p10' has 2 groups \(maze-four-rooms-p10@paper, "):
        write_report(tmp_path, reference="maze-four-rooms-p10")
    assert _summary(write_report(tmp_path, reference="maze-four-rooms-p10@tiny"))["reference"] == (
        "maze-four-rooms-p10@tiny"
    )


def test_configurations_that_differ_are_separate_groups(tmp_path: Path) -> None:
    default_gamma = FetchTrainerConfig().sac.gamma
    for seed in (0, 1, 2):
        _fetch_run(tmp_path, f"default/seed{seed}", "individual", seed)
    # a config written before a field existed reads as its default; physics threads do not change results
    _fetch_run(tmp_path, "explicit/seed3", "individual", 3, trainer={"sac": {"gamma": default_gamma}})
    _fetch_run(tmp_path, "threads/seed4", "individual", 4, trainer={"physics_threads": 1})
    for seed in (0, 1):  # the same seeds with another discount: not copies, another condition
        _fetch_run(tmp_path, f"gamma/seed{seed}", "individual", seed, trainer={"sac": {"gamma": 0.9}})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        report = write_report(tmp_path)
    summary = _summary(report)
    assert {name: s["seeds"] for name, s in summary["settings"].items()} == {
        "individual [common]": [0, 1, 2, 3, 4],
        "individual [sac.gamma=0.9]": [0, 1],
    }
    markdown = report.read_text()
    assert "Separated by configuration: the `individual` runs differ in `trainer.sac.gamma`" in markdown
    assert f"| individual [common] | 0, 1, 2, 3, 4 | {default_gamma} |" in markdown
    assert "| individual [sac.gamma=0.9] | 0, 1 | 0.9 |" in markdown
    assert summary["final"]["global_sr"]["individual [sac.gamma=0.9]"]["p"] is not None  # an ablation: tested


# -------------------------------------------------------------------------------------------- figures
def test_figures_keep_one_colour_per_condition_and_no_clipped_title(tmp_path: Path, figures: dict) -> None:
    """``individual`` logs neither discoveries nor competence, so the figures that draw only some presets
    would shift the colours of the others; none of the three presets reaches competence."""
    for seed in (0, 1):
        _fetch_run(tmp_path, f"hme-50/seed{seed}", "hme-50", seed, level=0.8)
        _fetch_run(tmp_path, f"individual/seed{seed}", "individual", seed, columns=())
    _fetch_run(tmp_path, "social/seed0", "social", 0, level=0.9)
    write_json(tmp_path / "sweep.json", {"presets": ["hme-50", "individual", "social"]})
    report = write_report(tmp_path)
    markdown = report.read_text()
    expected = {
        "curve_global_sr.png",
        "fig2a_global_sr.png",
        "fig2b_stepping_stones.png",
        "fig3_discoveries.png",
        "fig5_final_counts.png",
        "fig_time_to_competence.png",
        "fig4_sr_per_class.png",
    }
    assert expected <= set(figures)
    colors: dict[str, set[str]] = {}
    for name, figure in figures.items():
        if name == "fig4_sr_per_class.png":  # its curves are classes, one colour per class
            continue
        for label, color in _legend_colors(figure).items():
            colors.setdefault(label, set()).add(color)
    assert set(colors) == {"hme-50", "individual", "social"}
    assert all(len(seen) == 1 for seen in colors.values()), colors
    assert len({next(iter(seen)) for seen in colors.values()}) == 3
    assert {"hme-50", "social"} == set(_legend_colors(figures["fig3_discoveries.png"]))  # drawn without one
    # nothing reached: the axes say so instead of standing empty
    competence = figures["fig_time_to_competence.png"]
    texts = [text.get_text() for ax in competence.axes for text in ax.texts]
    assert any(text.startswith("not reached") for text in texts), texts
    assert "| C1 | not reached (0/2) | not reached (0/1) |" in markdown
    # no title, label or legend reaches outside its figure
    for name, figure in figures.items():
        assert _clipped_texts(figure) == [], name
    # a single run has no spread to show
    assert "| social | 1 | 4 | 0.9 (n = 1) |" in markdown
    table2 = markdown.split("## Fetch: Table 2", 1)[1].split("\n## ", 1)[0]
    assert "| global SR | 0.805 ± 0.00707 | 0.505 ± 0.00707 (p=" in table2 and "*) | 0.9 (n = 1) |" in table2
    assert "| % social episodes | 10.5 ± 0.707 | 0 ± 0 (p=" in table2 and "*) | 10 (n = 1) |" in table2


def test_long_titles_and_many_groups_stay_inside_the_figure(tmp_path: Path, figures: dict) -> None:
    """Many groups with long labels (configuration variants): the legend moves below the axes, wrapped, and
    the figure grows to hold it."""
    for k, updates in enumerate((10, 20, 30, 40, 50, 60, 70, 80)):
        trainer = {
            "updates_per_cycle": updates,
            "rollout_length": 20 + k,
            "sac": {"batch_size": 64 * (k + 1)},
        }
        _fetch_run(tmp_path, f"u{updates}/seed0", "individual", 0, trainer=trainer, competence=0.6)
    report = write_report(tmp_path)
    assert "individual [" in report.read_text()
    for name, figure in figures.items():
        assert _clipped_texts(figure) == [], name
    assert figures["curve_global_sr.png"].legends  # below the axes, for the whole figure
    assert figures["curve_global_sr.png"].get_figheight() > 4
