"""The tune folder's report (docs/tuning.md §5): report.md (figures in figures/) and a self-contained
report.html, in the campaign report's style: per study the optimization history, the best gains
with every budget term and the one that binds, the defaults beside them, and the held-out
evaluation (tuned against default gains, and across controllers, with bootstrap 95 % intervals).
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path
from typing import Any

from darc_cli.campaigns.report import fmt, html_table, interval, md_table, png_bytes, slug
from darc_cli.tuning.budget import Evaluation, binding
from darc_cli.tuning.outputs import best_trial, read_trials
from darc_cli.tuning.spec import TuneSpec

__all__ = ["pareto", "ratio_ci", "write_report"]


def _history(rows: list[dict[str, Any]], study: str) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mine = sorted((r for r in rows if r["study"] == study and r["state"] == "COMPLETE"), key=lambda r: r["number"])
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ok = [(r["number"], r["objective"]) for r in mine if r["feasible"]]
    bad = [(r["number"], r["objective"]) for r in mine if not r["feasible"] and r["objective"] is not None]
    if ok:
        ax.plot(*zip(*ok, strict=True), "o", ms=4, label="feasible")
        best, line = math.inf, []
        for r in mine:
            if r["feasible"]:
                best = min(best, r["objective"])
            line.append(best if math.isfinite(best) else math.nan)
        ax.step([r["number"] for r in mine], line, where="post", color="k", lw=1, label="best so far")
    if bad:
        ax.plot(*zip(*bad, strict=True), "x", color="#d62728", ms=4, label="over budget")
    ax.set_yscale("log")
    ax.set_xlabel("trial")
    ax.set_ylabel("objective (mm)")
    ax.set_title(study)
    if ok or bad:
        ax.legend(fontsize=7)
    return png_bytes(fig)


def _terms(terms: dict[str, Any]) -> list[str]:
    return [fmt(terms.get("noise"), ".2f"), fmt(100 * (terms.get("saturation") or 0.0), ".2f"),
            fmt(terms.get("robust"), ".2f")]


def _best_rows(spec: TuneSpec, rows: list[dict[str, Any]], defaults: dict[str, Any]) -> list[list[str]]:
    out = []
    for study in dict.fromkeys(r["study"] for r in rows):
        d = defaults.get(study, {})
        best = best_trial(rows, study)
        n = sum(1 for r in rows if r["study"] == study and r["state"] == "COMPLETE")
        feasible = sum(1 for r in rows if r["study"] == study and r["feasible"])
        if best is None:
            out.append([study, f"{feasible}/{n}", fmt(d.get("objective")), "–", "–", "–", "–", "no feasible trial"])
            continue
        terms = {k.removeprefix("budget."): v for k, v in best.items() if k.startswith("budget.")}
        ev = Evaluation(best["objective"], math.nan, math.nan,
                        {k: (v if v is not None else math.nan) for k, v in terms.items()}, [])
        gains = ", ".join(f"{g} = {_vec(v)}" for g, v in json.loads(best["gains"]).items())
        out.append([study, f"{feasible}/{n}", fmt(d.get("objective")), fmt(best["objective"]),
                    *_terms(terms), f"{binding(spec, ev)}; trial {best['number']}: {gains}"])
    return out


def _vec(v: Any) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"
    return f"{v:.4g}"


def ratio_ci(s: dict[str, Any]) -> str:
    """A paired ratio as "geomean [low, high] (n=…)"; one pair has no interval ("–")."""
    if not s or s.get("n", 0) == 0:
        return "–"
    ci = interval(s.get("low"), s.get("high"), s["n"])  # one pair: no interval, "–"
    return f"{fmt(s['geomean'])} {ci} (n={s['n']})"


def _holdout_tables(stats: dict[str, Any]) -> list[tuple[str, list[str], list[list[str]]]]:
    tables = []
    for cell, entry in stats.get("cells", {}).items():
        ref = entry["reference"]
        head = ["controller", "tuned / default", f"{ref} / it, tuned", f"{ref} / it, default"]
        rows = []
        for law, s in entry["tuned_vs_default"].items():
            vs = entry["vs_reference"].get(law, {})
            rows.append([law, ratio_ci(s), ratio_ci(vs.get("tuned", {})), ratio_ci(vs.get("default", {}))])
        tables.append((cell, head, rows))
    return tables


def _check_section(check: dict[str, Any]) -> tuple[str, list[str], list[list[str]]]:
    """The random-search check's text, header and rows (check.json, written by darc tune check)."""
    tol = check.get("tolerance", 0.05)
    text = (f"A plain random search (Optuna's RandomSampler) of {check.get('factor', 4)}× each study's trials over "
            f"the same space, under the same budget (`darc tune check`). The tuned value holds when random / tuned "
            f"≥ {1 - tol:g}: random finds nothing better by more than {tol:.0%}.")
    head = ["study", "tuned best (trials)", "random best (trials)", "random / tuned", f"within {tol:.0%}"]
    rows = []
    for study, r in check.get("studies", {}).items():
        rows.append([study, f"{fmt(r['tuned_best'])} ({r['tuned_feasible']}/{r['tuned_trials']} feasible)",
                     f"{fmt(r['random_best'])} ({r['random_feasible']}/{r['random_trials']} feasible)",
                     fmt(r["ratio"], ".3f"), "yes" if r["within"] else "no: beaten"])
    return text, head, rows


def pareto(rows: list[dict[str, Any]], study: str) -> list[dict[str, Any]]:
    """The feasible trials of ``study`` no other beats on both objective (lower) and delay margin (higher)."""
    ok = [r for r in rows if r["study"] == study and r["feasible"] and r.get("delay_margin_s") is not None
          and r["objective"] is not None]
    front = [r for r in ok if not any(o["objective"] <= r["objective"] and o["delay_margin_s"] >= r["delay_margin_s"]
                                      and (o["objective"], o["delay_margin_s"]) != (r["objective"], r["delay_margin_s"])
                                      for o in ok)]
    return sorted(front, key=lambda r: (r["delay_margin_s"], r["objective"], r["number"]))


def _pareto_rows(rows: list[dict[str, Any]]) -> list[list[str]]:
    out = []
    for study in dict.fromkeys(r["study"] for r in rows):
        for r in pareto(rows, study):
            gains = ", ".join(f"{g} = {_vec(v)}" for g, v in json.loads(r["gains"]).items())
            out.append([study, str(r["number"]), fmt(r["objective"]), fmt(1e3 * r["delay_margin_s"], "g"), gains])
    return out


def write_report(folder: Path) -> list[Path]:
    """report.md (+ figures/) and report.html of a tune folder."""
    rows = read_trials(folder / "trials.parquet")
    spec = TuneSpec.model_validate(json.loads((folder / "spec.json").read_text(encoding="utf-8")))
    defaults = json.loads((folder / "defaults.json").read_text(encoding="utf-8"))["defaults"]
    stats_path = folder / "holdout.json"
    stats = json.loads(stats_path.read_text(encoding="utf-8")) if stats_path.exists() else {}
    b = spec.budget
    velocity = f" and velocity estimated at {b.robust_velocity_cutoff:g} Hz" if b.robust_velocity_cutoff else ""
    ref = f" run with {', '.join(f'{k} = {json.dumps(v)}' for k, v in b.reference.items())}" if b.reference else ""
    budget = (f"torque-rate RMS ≤ {b.noise_multiple:g}× the default-gain PD's{ref} in each cell; "
              f"{'saturation allowed' if b.saturation else 'no saturated step'}; with {b.robust_delay * 1e3:g} ms "
              f"actuation delay{velocity}"
              f", RMS ≤ {b.robust_multiple:g}× nominal")
    head = ["study", "feasible / trials", "default objective", "best objective", "noise ×PD", "saturated %",
            "robust ×nominal", "binds; best gains"]
    best = _best_rows(spec, rows, defaults)
    figures = {study: _history(rows, study) for study in dict.fromkeys(r["study"] for r in rows)}
    (folder / "figures").mkdir(exist_ok=True)
    sampling = (f"{f', {spec.startup_trials} startup trials' if spec.startup_trials else ''}"
                f"{f', the last {spec.polish:.0%} polished around the best' if spec.polish else ''}")
    md = [f"# Tuning {spec.name}", "", f"Sampler {spec.sampler}{sampling}, seed {spec.seed}, {spec.trials} trials per "
          f"study (batch {spec.batch}); objective: geometric mean of position RMS over the training cells"
          f"{f' + {spec.objective.orientation_weight:g} × rotation RMS' if spec.objective.orientation_weight else ''}.",
          "", f"Budget: {budget}.", "", "## Best gains", "", md_table(head, best), ""]
    page = [f"<h1>Tuning {html.escape(spec.name)}</h1><p>Budget: {html.escape(budget)}.</p><h2>Best gains</h2>",
            html_table(head, best, "best")]
    md += ["## Optimization history", ""]
    page.append("<h2>Optimization history</h2>")
    for study, png in figures.items():
        name = f"history_{slug(study)}.png"
        (folder / "figures" / name).write_bytes(png)
        md += [f"![{study}](figures/{name})", ""]
        page.append(f'<img alt="{html.escape(study)}" src="data:image/png;base64,{base64.b64encode(png).decode()}">')
    if stats:
        md += ["## Held-out cells", "", "Paired ratios of position RMS (geometric mean, bootstrap 95 % interval); "
               "< 1: the first is better.", ""]
        page.append("<h2>Held-out cells</h2>")
        for cell, h, r in _holdout_tables(stats):
            md += [f"### {cell}", "", md_table(h, r), ""]
            page += [f"<h3>{html.escape(cell)}</h3>", html_table(h, r, "holdout")]
    if spec.objective.delay_margin is not None:
        text = (f"Feasible trials no other beats on both objective and delay margin (the largest of "
                f"{', '.join(f'{1e3 * d:g}' for d in spec.objective.delay_margin)} ms up to which every training run "
                f"keeps RMS ≤ {b.robust_multiple:g}× nominal).")
        h = ["study", "trial", "objective (mm)", "delay margin (ms)", "gains"]
        r = _pareto_rows(rows)
        md += ["## Pareto fronts", "", text, "", md_table(h, r), ""]
        page += ["<h2>Pareto fronts</h2>", f"<p>{html.escape(text)}</p>", html_table(h, r, "pareto")]
    check_path = folder / "check.json"
    if check_path.exists():
        text, h, r = _check_section(json.loads(check_path.read_text(encoding="utf-8")))
        md += ["## Search check", "", text, "", md_table(h, r), ""]
        page += ["<h2>Search check</h2>", f"<p>{html.escape(text)}</p>", html_table(h, r, "check")]
    md_path, html_path = folder / "report.md", folder / "report.html"
    md_path.write_text("\n".join(md) + "\n", encoding="utf-8")
    html_path.write_text("<!doctype html><meta charset='utf-8'><title>darc tune</title>"
                         "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}"
                         "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px}</style>"
                         + "\n".join(page) + "\n", encoding="utf-8")
    return [md_path, html_path]
