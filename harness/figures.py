"""An experiment's figures: learning curves (mean over seeds with a 95% Student-t band) and a
performance profile (the fraction of runs scoring above each threshold, with a Clopper-Pearson band).

Curves come from each complete run's metrics.csv, profiles from summary.json; matplotlib (Agg
backend) is imported only when a figure is drawn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harness.atomic import atomic_write
from harness.envs import FAMILIES
from harness.results import ExperimentRuns, Run, complete_values, metric_bounds
from harness.stats import mean_ci, performance_profile


@dataclass(frozen=True)
class FigureLayout:
    """How an experiment's learning curves are drawn: which figure, against what, one panel per what."""

    x: str
    y: str
    xlabel: str
    ylabel: str
    # "reward": one panel per reward setting; "compare": one panel per algorithm against `baseline`; "env": one
    # panel per (env family, reward), each on its family's first metric, `baseline` on the same env as a level
    panels: str
    baseline: str | None = None  # drawn in every panel ("compare") or as a horizontal level ("env")
    second: str | None = None  # "compare": a second baseline beside it in every panel, where the experiment has its cells
    reference: tuple[str, str] | None = None  # (algorithm, reward) drawn as a horizontal line in every panel
    stages: bool = False  # mark stage boundaries (metrics.csv's stage column)


LAYOUTS = {
    "fig11": FigureLayout(
        "env_step", "progress_mean", "env steps", "progress (fraction of level 1-1)", "reward", reference=("random", "none")
    ),
    # both readings of the thesis's e2e baseline, behaviour cloning and RL from the reward (DDPG + HER), in every panel
    "fig12": FigureLayout(
        "episode", "success_rate", "training episodes", "success rate", "compare", baseline="bc-e2e", second="ddpg-her", stages=True
    ),
    # the sequencer's training episodes (its behaviours' own BC episodes come before and are not on the axis); bc-e2e's final
    # success after its 20000 episodes as the reference level
    "cortex": FigureLayout(
        "episode", "success_rate", "sequencer training episodes", "success rate", "reward", reference=("bc-e2e", "sparse")
    ),
    # CartPole's return and MountainCar's flag rate on axes of their own, random's final figure on each env as a level
    "fig11-lite": FigureLayout("env_step", "return_mean", "env steps", "", "env", baseline="random"),
    # every ablation variant of bc-e2e against the baseline as the thesis describes it
    "e2e-ablation": FigureLayout("episode", "success_rate", "training episodes", "success rate", "compare", baseline="bc-e2e:default"),
}
FAILED = ("failed_approach", "failed_manipulate", "failed_retract", "failed_hold")  # bc-e2e's failed-phase shares
STAGE_STYLES = {"manipulate": ("dimgrey", "--"), "retract": ("black", ":")}


def _layout(er: ExperimentRuns) -> FigureLayout:
    if er.experiment.judged_as in LAYOUTS:
        return LAYOUTS[er.experiment.judged_as]
    family = FAMILIES.get(er.cells[0][1])
    metric = family.metric_names[0] if family else "success_rate"
    return FigureLayout("episode", metric, "episodes", metric, "reward")


def curve(runs: list[Run], x: str, y: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mean and 95% interval over seeds on the union of evaluation points; each seed interpolated
    inside its own range only (seeds stop at different points when stages end early)."""
    series = []
    for r in runs:
        m = r.metrics()
        if m.empty or x not in m or y not in m:
            continue
        if "stage" in m:
            m = m[m["stage"] != "final"]
        m = m.dropna(subset=[y]).groupby(x, as_index=False)[y].last()
        series.append((m[x].to_numpy(float), m[y].to_numpy(float)))
    if not series:
        return (np.array([]),) * 4
    grid = np.unique(np.concatenate([s[0] for s in series]))
    table = np.full((len(series), len(grid)), np.nan)
    for i, (xs, ys) in enumerate(series):
        inside = (grid >= xs[0]) & (grid <= xs[-1])
        table[i, inside] = np.interp(grid[inside], xs, ys)
    mean, low, high = (np.full(len(grid), np.nan) for _ in range(3))
    for j in range(len(grid)):
        col = table[:, j][~np.isnan(table[:, j])]
        est = mean_ci(col, metric_bounds(y))
        mean[j], low[j], high[j] = est.mean, est.low, est.high
    return grid, mean, low, high


def _stage_boundaries(runs: list[Run], x: str) -> list[tuple[str, float]]:
    """(stage, x where it began) for every seed: the first evaluation point of each later stage."""
    marks = []
    for r in runs:
        m = r.metrics()
        if m.empty or "stage" not in m:
            continue
        m = m[m["stage"] != "final"]
        previous = None
        for stage, at in zip(m["stage"], m[x], strict=True):
            if previous is not None and stage != previous:
                marks.append((str(stage), float(at)))
            previous = stage
    return marks


def _draw(ax: Any, runs: list[Run], layout: FigureLayout, label: str, colour: str, y: str) -> None:
    grid, mean, low, high = curve(runs, layout.x, y)
    if not len(grid):
        below = sum(t.get_text().endswith("no complete runs") for t in ax.texts)  # one line each, not on top of another
        ax.text(0.5, 0.5 - 0.1 * below, f"{label}: no complete runs", transform=ax.transAxes, ha="center")
        return
    n = sum(r.status == "complete" for r in runs)
    ax.plot(grid, mean, color=colour, label=f"{label} (n={n})")
    ax.fill_between(grid, low, high, color=colour, alpha=0.2, linewidth=0)
    finals = [(r.summary.get("episodes" if layout.x == "episode" else "env_steps"), r.summary.get(y)) for r in runs]
    finals = [(a, b) for a, b in finals if isinstance(a, (int, float)) and isinstance(b, (int, float))]
    if finals and layout.stages:
        ax.scatter(
            *zip(*finals, strict=True), marker="*", s=60, color=colour, zorder=3, label=f"{label}: final, every behaviour (per seed)"
        )


def write_figures(er: ExperimentRuns, folder: Path, measures: dict[tuple[str, str], str] | None = None) -> list[Path]:
    """The experiment's learning curves and performance profile (PNG and SVG, Agg backend); `measures`: the
    metric each (algorithm, reward) cell's claims judge it on, where that is not the family's own."""
    paths = [_write_curves(er, folder)]
    profile = _write_profile(er, folder, measures or {})
    breakdown = _write_breakdown(er, folder)
    return paths + [p for p in (profile, breakdown) if p]


def _final_row(run: Run) -> dict[str, Any] | None:
    m = run.metrics()
    if m.empty or not set(FAILED) <= set(m.columns):
        return None
    return m.iloc[-1].to_dict()


def _write_breakdown(er: ExperimentRuns, folder: Path) -> Path | None:
    """Where the final controller's failed evaluation episodes ended, per cell: the share of episodes
    that succeeded and that failed in each phase (mean over seeds), for runs that record it (bc-e2e)."""
    rows = {c: [row for r in er.runs if r.cell == c and r.status == "complete" and (row := _final_row(r))] for c in er.cells}
    rows = {c: v for c, v in rows.items() if v}
    if not rows:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [f"{c[0]} (n={len(v)})" for c, v in rows.items()]
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(rows) + 2), 3.8))
    bottom = np.zeros(len(rows))
    parts = [("success_rate", "succeeded", "tab:green")] + [
        (k, f"failed in {k.split('_')[1]}", c) for k, c in zip(FAILED, ("tab:red", "tab:orange", "tab:purple", "tab:grey"), strict=True)
    ]
    for key, name, colour in parts:
        share = np.array([np.mean([float(r[key]) for r in v]) for v in rows.values()])
        ax.bar(labels, share, bottom=bottom, color=colour, label=name)
        bottom += share
    ax.set_ylabel("share of the final evaluation's episodes")
    ax.set_ylim(0, 1.02)
    ax.tick_params(axis="x", labelrotation=30, labelsize=7)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    ax.set_title(f"{er.experiment.name} ({er.profile} profile): where the final controller's episodes end (mean over seeds)", fontsize=9)
    fig.tight_layout()
    return _save(fig, folder / f"{er.experiment.name}-phases.png")


def _save(fig: Any, path: Path) -> Path:
    """The figure as PNG at `path` and as SVG beside it (same name, .svg); returns the PNG's path.
    The SVG carries no date and fixed element ids, so the same runs give the same file."""
    import matplotlib.pyplot as plt

    try:
        atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110))  # the temporary name ends in .png: savefig writes PNG
        with plt.rc_context({"svg.hashsalt": "rrlbench", "svg.fonttype": "none"}):
            atomic_write(path.with_suffix(".svg"), lambda tmp: fig.savefig(tmp, metadata={"Date": None}))
    finally:
        plt.close(fig)
    return path


def _write_profile(er: ExperimentRuns, folder: Path, measures: dict[tuple[str, str], str]) -> Path | None:
    """rliable's performance profile of the final figures: for each cell, the fraction of its complete
    runs above tau, tau over the observed range; a second panel on the measures the claims judge,
    where some cell's differs from its family's first metric."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def own(cell: tuple[str, str, str]) -> str:
        family = FAMILIES.get(cell[1])
        return family.metric_names[0] if family else _layout(er).y

    panels = [("final figure: " + ", ".join(dict.fromkeys(own(c) for c in er.cells)), {c: own(c) for c in er.cells})]
    judged = {c: measures.get((c[0], c[2]), own(c)) for c in er.cells}
    if judged != panels[0][1]:
        panels.append(("the measure each cell's claims judge (the thesis's plotted one)", judged))
    scored = {(title, c): complete_values([r for r in er.runs if r.cell == c], m) for title, chosen in panels for c, m in chosen.items()}
    if not any(scored.values()):
        return None
    fig, axes = plt.subplots(1, len(panels), figsize=(6.4 * len(panels), 4.6), squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"] * 4
    for ax, (title, chosen) in zip(axes.flat, panels, strict=True):
        values = [v for c in chosen for v in scored[(title, c)]]
        lo, hi = (min(values), max(values)) if values else (0.0, 1.0)
        taus = np.linspace(min(lo, 0.0), max(hi, 1.0) if hi <= 1.0 else hi, 201)
        for colour, (cell, metric) in zip(colours, chosen.items(), strict=False):
            vals = scored[(title, cell)]
            if not vals:
                continue
            frac, low, high = performance_profile(vals, taus)
            ax.step(taus, frac, where="post", color=colour, label=f"{cell[0]} ({cell[2]}), {metric} (n={len(vals)})")
            ax.fill_between(taus, low, high, step="post", color=colour, alpha=0.06, linewidth=0)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("tau")
        ax.set_ylabel("fraction of runs scoring above tau")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncols=2)
    fig.suptitle(f"{er.experiment.name} ({er.profile} profile): performance profile, 95% Clopper-Pearson band", fontsize=10)
    fig.tight_layout()
    return _save(fig, folder / f"{er.experiment.name}-profile.png")


def _write_curves(er: ExperimentRuns, folder: Path) -> Path:
    """The learning curves: one panel per reward setting, per compared algorithm or per (env, reward)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    layout = _layout(er)
    # (env or None: every env, reward, algorithms drawn, title, metric, reference cell drawn as a level) per panel
    panels: list[tuple[str | None, str, list[str], str, str, tuple[str, str, str] | None]]
    reference = next((c for c in er.cells if layout.reference and (c[0], c[2]) == layout.reference), None)
    bases: list[str] = []  # the compare layout's baselines: drawn in every panel, no panel of their own
    if layout.panels == "compare":
        baseline = layout.baseline
        assert baseline is not None, "a compare layout names its baseline"
        bases = [baseline]
        if layout.second is not None and any(c[0] == layout.second for c in er.cells):
            bases.append(layout.second)
        # the second baseline is drawn once it has a complete run (the committed store may not have its runs yet)
        shown = [b for b in bases if b == baseline or any(r.cell[0] == b and r.status == "complete" for r in er.runs)]
        against = " and ".join(shown)
        panels = [(None, c[2], [*shown, c[0]], f"{c[0]} vs {against}", layout.y, reference) for c in er.cells if c[0] not in bases]
        if not panels:  # a profile that runs the baseline alone (e2e-ablation's thesis profile, so far)
            panels = [(None, c[2], [c[0]], c[0], layout.y, reference) for c in er.cells]
    elif layout.panels == "env":
        panels = []
        for env, reward in dict.fromkeys((c[1], c[2]) for c in er.cells):
            algos = [c[0] for c in er.cells if c[1:] == (env, reward) and c[0] != layout.baseline]
            level = next((c for c in er.cells if c[0] == layout.baseline and c[1] == env), None)
            metric = FAMILIES[env].metric_names[0] if env in FAMILIES else layout.y
            if algos:
                panels.append((env, reward, algos, f"{env}, reward: {reward}", metric, level))
    else:
        rewards = list(dict.fromkeys(c[2] for c in er.cells))
        drawn = [(r, [c[0] for c in er.cells if c[2] == r and (c[0], c[2]) != layout.reference]) for r in rewards]
        panels = [(None, r, algos, f"reward: {r}", layout.y, reference) for r, algos in drawn if algos]
    ncols = 2 if len(panels) == 4 else min(len(panels), 4)
    nrows = math.ceil(len(panels) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.2 * ncols, 3.6 * nrows), sharey=layout.panels != "env", squeeze=False)
    colours = dict(zip(dict.fromkeys(c[0] for c in er.cells), plt.rcParams["axes.prop_cycle"].by_key()["color"] * 4, strict=False))
    for ax, (only, reward, algos, title, metric, level) in zip(axes.flat, panels, strict=False):
        for algo in algos:
            runs = [r for r in er.runs if r.cell[0] == algo and r.cell[2] == reward and only in (None, r.cell[1])]
            _draw(ax, runs, layout, algo, colours[algo], metric)
            if layout.stages and algo not in bases:
                seen = set()
                for stage, at in _stage_boundaries(runs, layout.x):
                    lbl = f"{stage} begins (per seed)" if stage not in seen else None
                    colour, style = STAGE_STYLES.get(stage, ("grey", "-."))
                    ax.axvline(at, color=colour, linestyle=style, linewidth=0.8, label=lbl)
                    seen.add(stage)
        ref = complete_values([r for r in er.runs if r.cell == level], metric) if level else []
        if level and ref:
            est = mean_ci(ref, metric_bounds(metric))
            ax.axhline(est.mean, color="black", linestyle="--", linewidth=1, label=f"{level[0]}, final (n={est.n})")
            if est.n >= 2:
                ax.axhspan(est.low, est.high, color="black", alpha=0.08, linewidth=0)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(layout.xlabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
        if layout.panels == "env":
            ax.set_ylabel(metric)
    if layout.panels != "env":
        for row in axes:
            row[0].set_ylabel(layout.ylabel)
    for ax in list(axes.flat)[len(panels) :]:
        ax.set_visible(False)
    fig.suptitle(f"{er.experiment.name} ({er.profile} profile): mean over seeds, 95% Student-t band", fontsize=10)
    fig.tight_layout()
    return _save(fig, folder / f"{er.experiment.name}.png")
