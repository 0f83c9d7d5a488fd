"""The campaign report: self-contained HTML (figures embedded as base64 PNG), Markdown, booktabs LaTeX.

Per robot × scenario cell: a table of controllers, DARC's paired ratios against the others
with bootstrap 95 % intervals and win shares (:mod:`~darc_cli.campaigns.stats`), and figures —
RMS distributions per controller, ratio distributions, the representative runs' error norm
over time (read from their run.mcap), DARC's θ̂ against θ with its bounds, and RMS against
torque RMS. The report states the environment and the command that reproduces it.
Rows the environment failed (a full disk, a lost worker) are not results: they are left out of
every statistic and listed apart, under "Not run: environment errors", with their reasons.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from darc_cli.campaigns.stats import cell_stats, controller_order
from darc_cli.campaigns.table import read_rows
from darc_cli.campaigns.worker import is_environment
from darc_cli.errors import DarcError

__all__ = ["controller_rows", "excitation_labels", "excited_parameters", "fmt", "html_table", "interval", "md_table",
           "plot_kind", "png_bytes", "slug", "spread", "theta_panels", "write_report"]

_COLOURS = {"pd": "#1f77b4", "nonlinear": "#ff7f0e", "computed-torque": "#2ca02c", "darc": "#d62728",
            "slotine-li": "#9467bd", "dcal": "#8c564b", "arc": "#e377c2"}


def slug(text: str) -> str:
    import re

    return re.sub(r"_+", "_", "".join(c if c.isalnum() or c in "+-" else "_" for c in text)).strip("_")


def fmt(x: float, spec: str = ".3f") -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def spread(x: float | None, n: int, spec: str = ".3f") -> str:
    """A spread (std, IQR, an interval's width) of ``n`` samples: "–" below two, where there is none."""
    return "–" if n < 2 else fmt(x, spec)


def interval(low: float | None, high: float | None, n: int, spec: str = ".3f") -> str:
    """``[low, high]`` of ``n`` samples, or "–" below two (one sample has no interval, not a zero-width one)."""
    if n < 2 or low is None or high is None or math.isnan(low) or math.isnan(high):
        return "–"
    return f"[{format(low, spec)}, {format(high, spec)}]"


def plot_kind(n: int) -> str:
    """How a figure draws ``n`` samples of one series: a box from two on, a single marker for one, nothing for none."""
    return "box" if n >= 2 else "marker" if n == 1 else "none"


# ---------------------------------------------------------------- figures


def png_bytes(fig: Any) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def _figure(**kw: Any) -> tuple[Any, Any]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(**({"figsize": (6.4, 3.6)} | kw))


def _series_ticks(ax: Any, labels: list[str], counts: list[int]) -> None:
    """One tick per series, named with its sample count (a single marker is one sample, not a distribution)."""
    ax.set_xticks(range(1, len(labels) + 1), [f"{name}\nn = {n}" for name, n in zip(labels, counts, strict=True)])


def _boxes_or_markers(ax: Any, data: list[list[float]], colours: list[str]) -> None:
    """Series ``i`` at x = i + 1: a box where it has two samples or more (:func:`plot_kind`), else a marker."""
    boxed = [i for i, d in enumerate(data) if plot_kind(len(d)) == "box"]
    if boxed:
        box = ax.boxplot([data[i] for i in boxed], positions=[i + 1 for i in boxed], patch_artist=True,
                         showmeans=True)
        for patch, i in zip(box["boxes"], boxed, strict=True):
            patch.set_facecolor(colours[i])
            patch.set_alpha(0.5)
    for i, d in enumerate(data):
        if plot_kind(len(d)) == "marker":
            ax.plot([i + 1], d, "D", ms=7, color=colours[i], markeredgecolor="k")


def _fig_distributions(runs: list[dict[str, Any]], controllers: list[str]) -> bytes | None:
    data = [[r["position_rms_mm"] for r in runs if r["controller"] == c and r["status"] == "complete"]
            for c in controllers]
    if not any(data):
        return None
    fig, ax = _figure()
    keep = [(c, d) for c, d in zip(controllers, data, strict=True) if d]
    _boxes_or_markers(ax, [d for _, d in keep], [_COLOURS.get(c, "#999999") for c, _ in keep])
    _series_ticks(ax, [c for c, _ in keep], [len(d) for _, d in keep])
    ax.set_xlim(0.5, len(keep) + 0.5)
    ax.set_ylabel("position error RMS [mm]")
    one = all(plot_kind(len(d)) == "marker" for _, d in keep)
    ax.set_title("one sample per controller (n = 1): its value" if one else "distribution per controller")
    ax.grid(alpha=0.3)
    return png_bytes(fig)


def _fig_ratios(ratios: dict[str, dict[str, Any]]) -> bytes | None:
    keep = [(ref, r["values"]) for ref, r in ratios.items() if r["values"]]
    if not keep:
        return None
    fig, ax = _figure()
    _boxes_or_markers(ax, [v for _, v in keep], ["#d62728"] * len(keep))
    for i, (_, v) in enumerate(keep, start=1):
        if plot_kind(len(v)) == "box":
            ax.plot(np.full(len(v), i) + np.linspace(-0.08, 0.08, len(v)), v, ".", color="#d62728", alpha=0.5)
    ax.axhline(1.0, color="k", lw=0.8, ls="--")
    ax.set_yscale("log")
    _series_ticks(ax, [f"darc / {ref}" for ref, _ in keep], [len(v) for _, v in keep])
    ax.set_xlim(0.5, len(keep) + 0.5)
    ax.set_ylabel("paired RMS ratio (< 1: DARC better)")
    ax.set_title("per-sample ratios")
    ax.grid(alpha=0.3, which="both")
    return png_bytes(fig)


def _fig_effort(runs: list[dict[str, Any]], controllers: list[str]) -> bytes | None:
    groups = [(c, [r for r in runs if r["controller"] == c and r["status"] == "complete"]) for c in controllers]
    groups = [(c, ok) for c, ok in groups if ok]
    if sum(len(ok) for _, ok in groups) < 2:
        return None  # one run: its two numbers are in the table, a plot of one dot says nothing more
    fig, ax = _figure()
    for c, ok in groups:
        ax.scatter([r["torque_rms"] for r in ok], [r["position_rms_mm"] for r in ok], s=14 if len(ok) > 1 else 40,
                   alpha=0.7, label=f"{c} (n = {len(ok)})", color=_COLOURS.get(c),
                   marker="o" if plot_kind(len(ok)) == "box" else "D")
    ax.set_xlabel("torque RMS [N·m]")
    ax.set_ylabel("position error RMS [mm]")
    ax.set_title("accuracy against effort")
    ax.legend()
    ax.grid(alpha=0.3)
    return png_bytes(fig)


def _read(folder: Path, key: str) -> Any:
    from darc_cli.recorders.mcap_reader import read_mcap

    path = folder / "runs" / key / "run.mcap"
    if not path.exists():
        return None
    try:
        return read_mcap(path)
    except DarcError:
        return None


def _fig_time(folder: Path, reps: dict[str, str], controllers: list[str]) -> bytes | None:
    fig, ax = _figure()
    drawn = False
    for c in controllers:
        run = _read(folder, reps[c]) if c in reps else None
        if run is None:
            continue
        drawn = True
        err = np.linalg.norm(run.arrays["p_d"] - run.arrays["p"], axis=1) * 1e3
        step = max(1, err.size // 3000)
        ax.plot(run.arrays["t"][::step], err[::step], lw=0.9, label=c, color=_COLOURS.get(c))
    if not drawn:
        return None
    ax.set_xlabel("t [s]")
    ax.set_ylabel("‖p_d − p‖ [mm]")
    ax.set_yscale("log")
    ax.set_title("representative runs (median sample)")
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    return png_bytes(fig)


def excitation_labels(run_folder: Path, names: tuple[str, ...], widths: np.ndarray) -> list[str] | None:
    """Per parameter of θ, its group in the run summary's terms — "excited", "barely excited", "not excited"
    (:func:`~darc_cli.identification.excitation_groups`, docs/design.md §8) — by darc's identifiability
    diagnostic of the run's own desired path (what ``darc trajectories check`` prints), each parameter scaled
    by its bound width. None when the reference cannot be rebuilt from the run's config.toml or names other
    parameters."""
    from darc_cli.identification import excitation, excitation_groups
    from darc_cli.simulation import prepare

    try:
        ex = excitation(prepare(run_folder / "config.toml").desired, widths)
    except (DarcError, OSError):
        return None
    if ex.names != tuple(names):
        return None
    group = {n: g for g, members in excitation_groups(ex).items() for n in members}
    return [group[n] for n in ex.names]


def excited_parameters(run_folder: Path, names: tuple[str, ...], widths: np.ndarray) -> np.ndarray | None:
    """Per parameter of θ, whether the run's desired path excites it (:func:`excitation_labels` "excited")."""
    labels = excitation_labels(run_folder, names, widths)
    return None if labels is None else np.array([g == "excited" for g in labels])


def theta_panels(score: np.ndarray, excited: np.ndarray, panels: int = 4) -> np.ndarray:
    """Which parameters the θ̂ figure draws, in order: the excited ones first, each group by ``score``, highest first."""
    return np.lexsort((-np.asarray(score, dtype=float), ~np.asarray(excited, dtype=bool)))[:panels]


def _fig_theta(folder: Path, reps: dict[str, str]) -> bytes | None:
    run = _read(folder, reps["darc"]) if "darc" in reps else None
    if run is None or not run.parameter_names:
        return None
    names = list(run.parameter_names)
    true = run.arrays["theta_true"]
    width = np.maximum(run.theta_max - run.theta_min, 1e-12)
    # the parameters whose truth differs most from the nominal start (relative to their bound width) say most
    score = np.abs(true - run.arrays["theta_hat"][0]).max(axis=0) / width
    score[[i for i, n in enumerate(names) if n == "payload.m"]] = np.inf  # the mass first: the headline estimate
    labels = excitation_labels(folder / "runs" / reps["darc"], run.parameter_names, width)
    known = labels is not None
    labels = labels or ["excited"] * len(names)
    excited = np.array([g == "excited" for g in labels])
    order = theta_panels(score, excited)
    fig, axes = _figure(nrows=2, ncols=2, figsize=(8, 5), sharex=True)
    t = run.arrays["t"]
    step = max(1, t.size // 3000)
    for ax, i in zip(axes.ravel(), order, strict=False):
        ax.plot(t[::step], run.arrays["theta_hat"][::step, i], color="#d62728", lw=1, label="θ̂")
        ax.plot(t[::step], true[::step, i], color="k", lw=1, ls="--", label="θ")
        ax.axhline(run.theta_min[i], color="#888888", lw=0.8, ls=":")
        ax.axhline(run.theta_max[i], color="#888888", lw=0.8, ls=":", label="bounds")
        if excited[i]:
            ax.set_title(names[i], fontsize=9)
        else:  # the path carries little or no information on it: θ̂ need not approach θ
            ax.set_title(f"{names[i]} ({labels[i]})", fontsize=9, color="#888888")
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(order):]:
        ax.set_visible(False)
    axes.ravel()[0].legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    how = "excited parameters first" if known else "excitation unknown"
    fig.suptitle(f"DARC estimates against the truth (representative run; {how})")
    return png_bytes(fig)


# ---------------------------------------------------------------- tables


_HEAD = ("controller", "runs", "failed", "RMS mean ± std [mm]", "median [mm]", "p95 [mm]", "max [mm]",
         "orient. RMS [mrad]", "torque RMS [N·m]", "saturated [%]")


def controller_rows(stats: dict[str, Any]) -> list[list[str]]:
    rows = []
    for c, s in stats.items():
        n = s["runs"] - s["failures"]  # the completed runs the statistics are of
        rows.append([c, str(s["runs"]), str(s["failures"]), f"{fmt(s['rms_mean'])} ± {spread(s['rms_std'], n)}",
                     fmt(s["rms_median"]), fmt(s["rms_p95"]), fmt(s["max_error"]), fmt(s["rotation_rms"]),
                     fmt(s["torque_rms"], ".2f"), fmt(100 * s["saturation"], ".2f")])
    return rows


_RATIO_HEAD = ("comparison", "pairs", "ratio (geo. mean)", "95 % CI", "median", "DARC wins")


def _ratio_rows(ratios: dict[str, Any]) -> list[list[str]]:
    return [[f"darc / {ref}", str(r["n"]), fmt(r["geomean"]),
             interval(r["low"], r["high"], r["n"]),
             fmt(r["median"]), "–" if r["n"] == 0 else f"{100 * r['wins']:.0f} %"] for ref, r in ratios.items()]


def _headline(cells: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    refs = controller_order({ref for c in cells.values() for ref in c["ratios"]})
    head = ["cell", *(f"darc/{ref} [95 % CI] (wins)" for ref in refs)]
    rows = []
    for cell, c in cells.items():
        row = [cell]
        for ref in refs:
            r = c["ratios"].get(ref)
            if not r or r["n"] == 0:
                row.append("–")
            elif r["n"] == 1:
                row.append(f"{r['geomean']:.3f} (1 pair: no interval)")
            else:
                row.append(f"{r['geomean']:.3f} {interval(r['low'], r['high'], r['n'])} "
                           f"({100 * r['wins']:.0f} % of {r['n']})")
        rows.append(row)
    return head, rows


_ENV_HEAD = ("cell", "controller", "runs", "reason")
_ENV_TITLE = "Not run: environment errors"


def _environment_rows(rows: list[dict[str, Any]]) -> list[list[str]]:
    """The rows the environment failed, one line per cell, controller and reason."""
    counts: dict[tuple[str, str, str], int] = {}
    for r in rows:
        what = (str(r["cell"]), str(r["controller"]), f"{r['status']}: {r.get('stop_reason') or ''}")
        counts[what] = counts.get(what, 0) + 1
    return [[cell, ctrl, str(n), reason] for (cell, ctrl, reason), n in sorted(counts.items())]


def _environment_note(n: int, env: dict[str, Any]) -> str:
    command = str(env.get("command") or "darc campaign run <spec>")
    again = command if "--resume" in command else f"{command} --resume"
    return (f"{n} runs were not run: the machine failed them (a full or read-only disk, memory, a lost worker), "
            f"not their controller, so they are in no statistic above. `{again}` runs them.")


def md_table(head: list[str] | tuple[str, ...], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def html_table(head: list[str] | tuple[str, ...], rows: list[list[str]], cls: str) -> str:
    h = "".join(f"<th>{html.escape(x)}</th>" for x in head)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(x)}</td>" for x in r) + "</tr>" for r in rows)
    return f'<table class="{cls}"><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>'


def _tex(text: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("_", r"\_"), ("#", r"\#"),
                 ("±", r"$\pm$"), ("·", r"$\cdot$"), ("–", "--"), ("[", "{[}"), ("]", "{]}")):
        text = text.replace(a, b)
    return text


def _latex_table(head: list[str] | tuple[str, ...], rows: list[list[str]], caption: str, label: str) -> str:
    cols = "l" + "r" * (len(head) - 1)
    lines = [r"\begin{table}[t]", r"\centering", rf"\caption{{{_tex(caption)}}}", rf"\label{{{label}}}",
             rf"\begin{{tabular}}{{{cols}}}", r"\toprule", " & ".join(_tex(h) for h in head) + r" \\", r"\midrule"]
    lines += [" & ".join(_tex(x) for x in r) + r" \\" for r in rows]
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}", ""]
    return "\n".join(lines)


# ---------------------------------------------------------------- assembly


_CSS = """body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.6em 0 1.2em}th,td{border-bottom:1px solid #ddd;padding:.25em .6em;
text-align:right}th:first-child,td:first-child{text-align:left}thead th{border-bottom:2px solid #444}
img{max-width:48%;margin:.3em}code,pre{background:#f4f4f4;padding:.1em .3em}h2{margin-top:2em}"""


def _environment_lines(env: dict[str, Any], folder: Path) -> list[tuple[str, str]]:
    versions = env.get("versions", {})
    return [
        ("darc", str(versions.get("darc", "?"))),
        ("git commit", str(env.get("git_commit") or "none (not a git checkout)")),
        ("libraries", ", ".join(f"{k} {v}" for k, v in versions.items() if k != "darc")),
        ("python", str(env.get("python", "?"))),
        ("machine", str(env.get("machine", "?"))),
        ("reproduce the runs", str(env.get("command", "?"))),
        ("reproduce this report", f"darc campaign report {folder}"),
    ]


def write_report(folder: Path, *, html: str | Path | None = None, markdown: str | Path | None = None,
                 latex: str | Path | None = None) -> dict[str, Any]:
    """Write the report files; returns ``{"cells": statistics, "written": [paths]}``."""
    folder = Path(folder)
    rows = read_rows(folder)
    if not rows:
        raise DarcError(f"{folder}/runs.parquet has no rows yet", "run the campaign (darc campaign run … --resume)")
    not_run = [r for r in rows if is_environment(r)]
    rows = [r for r in rows if not is_environment(r)]  # results only: a full disk is not a controller's failure
    env = _load_json(folder / "environment.json")
    spec = _load_json(folder / "spec.json")
    reps = _load_json(folder / "representatives.json")
    cells = cell_stats(rows)
    html_path = Path(html) if html else folder / "report.html"
    md_path = Path(markdown) if markdown else folder / "report.md"
    figures_dir = md_path.parent / "figures"
    figures: dict[str, list[tuple[str, bytes]]] = {}
    for cell, c in cells.items():
        runs = [r for r in rows if r["cell"] == cell]
        ctrl = list(c["controllers"])
        made = [("distribution", _fig_distributions(runs, ctrl)), ("ratios", _fig_ratios(c["ratios"])),
                ("error-vs-time", _fig_time(folder, reps.get(cell, {}), ctrl)),
                ("theta", _fig_theta(folder, reps.get(cell, {}))), ("rms-vs-torque", _fig_effort(runs, ctrl))]
        figures[cell] = [(name, png) for name, png in made if png is not None]
    written: list[Path] = []
    figures_dir.mkdir(parents=True, exist_ok=True)
    for cell, figs in figures.items():
        for name, png in figs:
            (figures_dir / f"{slug(cell)}-{name}.png").write_bytes(png)
    title = f"Campaign {spec.get('name', folder.name)}"
    head, headline = _headline(cells)
    env_lines = _environment_lines(env, folder)
    n_failed = sum(r["status"] != "complete" for r in rows)
    apart = f"; {len(not_run)} not run: environment errors, listed apart" if not_run else ""
    intro = (f"{len(rows)} runs ({n_failed} failed{apart}) in {len(cells)} cells. Ratios are DARC's position RMS "
             "over the other controller's on the same sample (same plant and seed), summarized by their geometric "
             "mean with a bootstrap 95 % interval; a pair counts only if both runs completed.")
    env_rows = _environment_rows(not_run)
    env_note = _environment_note(len(not_run), env) if not_run else ""
    # Markdown
    md = [f"# {title}", "", spec.get("description", "") or "", "", intro, "", "## Headline", "",
          md_table(head, headline), ""]
    if not_run:
        md += [f"## {_ENV_TITLE}", "", env_note, "", md_table(_ENV_HEAD, env_rows), ""]
    for cell, c in cells.items():
        md += [f"## {cell}", "", md_table(_HEAD, controller_rows(c["controllers"])), ""]
        if c["ratios"]:
            md += [md_table(_RATIO_HEAD, _ratio_rows(c["ratios"])), ""]
        for name, _ in figures[cell]:
            rel = os.path.relpath(figures_dir / f"{slug(cell)}-{name}.png", md_path.parent)
            md.append(f"![{cell} {name}]({rel})")
        md.append("")
    md += ["## Environment", ""] + [f"- **{k}**: `{v}`" for k, v in env_lines] + [""]
    md_path.parent.mkdir(parents=True, exist_ok=True)
    md_path.write_text("\n".join(md))
    written.append(md_path)
    # HTML
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{_esc(title)}</title><style>{_CSS}</style>"
             f"</head><body><h1>{_esc(title)}</h1><p>{_esc(spec.get('description', ''))}</p><p>{_esc(intro)}</p>",
             "<h2>Headline</h2>", html_table(head, headline, "headline")]
    if not_run:
        parts += [f"<h2>{_esc(_ENV_TITLE)}</h2><p>{_esc(env_note)}</p>",
                  html_table(_ENV_HEAD, env_rows, "environment")]
    for cell, c in cells.items():
        parts += [f"<h2>{_esc(cell)}</h2>", html_table(_HEAD, controller_rows(c["controllers"]), "controllers")]
        if c["ratios"]:
            parts.append(html_table(_RATIO_HEAD, _ratio_rows(c["ratios"]), "ratios"))
        reasons = sorted({x for s in c["controllers"].values() for x in s["failure_reasons"]})
        if reasons:
            parts.append("<p>Failures: " + "; ".join(_esc(x) for x in reasons) + "</p>")
        for name, png in figures[cell]:
            data = base64.b64encode(png).decode()
            parts.append(f'<img alt="{_esc(cell)} {name}" src="data:image/png;base64,{data}">')
    parts += ["<h2>Environment</h2><ul>"] + [f"<li><b>{_esc(k)}</b>: <code>{_esc(v)}</code></li>"
                                              for k, v in env_lines] + ["</ul></body></html>"]
    html_path.parent.mkdir(parents=True, exist_ok=True)
    html_path.write_text("\n".join(parts))
    written.append(html_path)
    if latex is not None:
        tex_dir = Path(latex)
        tex_dir.mkdir(parents=True, exist_ok=True)
        path = tex_dir / "headline.tex"
        path.write_text(_latex_table(head, headline, f"{title}: paired RMS ratios", "tab:campaign-headline"))
        written.append(path)
        for cell, c in cells.items():
            path = tex_dir / f"{slug(cell)}.tex"
            body = _latex_table(_HEAD, controller_rows(c["controllers"]), cell, f"tab:{slug(cell)}")
            if c["ratios"]:
                body += _latex_table(_RATIO_HEAD, _ratio_rows(c["ratios"]), f"{cell}: paired ratios",
                                     f"tab:{slug(cell)}-ratios")
            path.write_text(body)
            written.append(path)
    return {"cells": cells, "written": written, "figures": {c: [n for n, _ in f] for c, f in figures.items()},
            "not_run": env_rows}


def _esc(text: Any) -> str:
    return html.escape(str(text))


def _load_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError, RecursionError):  # unreadable, not JSON, or nested past Python's stack
        return {}
