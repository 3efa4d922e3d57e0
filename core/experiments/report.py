"""Experiment reports: metrics.csv, summary.json, report.md and report.html with the results
table, p-values, per-target images and box plots (matplotlib)."""
from __future__ import annotations

import csv
import html
import io
import os

import numpy as np

from ..files import strict_json
from ..files.atomic import atomic_path, atomic_write_text
from ..files.params_io import from_json
from ..files.png import write_png
from ..render.renderer import MoMoRenderer
from .quantitative import format_p, metric_names, summarize_calibration, tutorial_printout

TUTORIAL = {  # the tutorial's published means and p-values (PRT, local, p)
    "IlluminationError": (2.6850, 3.8720, 0.014), "avgShapeError": (2.9166, 2.9856, 0.833),
    "avgTextureError": (0.1088, 0.1797, 0.009), "avgImageError": (0.1505, 0.1777, 0.014),
}


def save_png(path, img):
    """RGB(A) float image → 8-bit PNG (⌊v·255⌋), atomically (core.files.png: no Pillow needed)."""
    write_png(path, img)


def _opaque(img, background=(1.0, 1.0, 1.0)):
    out = np.array(img[..., :3])
    out[img[..., 3] == 0] = background
    return out


def target_images(setup, result, out_dir):
    """Target, both fits, both albedos (ambient white) and both differences for one target."""
    i = result["index"]
    gt = from_json(result["truth_global"])
    target = np.clip(setup.prt.render(gt), 0, 1)
    fits = {"prt": (setup.prt, from_json(result["fit_prt"])), "local": (setup.local, from_json(result["fit_local"]))}
    row = [_opaque(target)]
    for name, (r, p) in fits.items():
        img = r.render(p)
        albedo = _local_of(r).render(p.albedo_view())
        diff = np.zeros_like(img[..., :3])
        m = img[..., 3] == 1
        diff[m] = np.abs(img[m, :3] - target[m, :3]) * 4
        row += [_opaque(img), _opaque(albedo), diff]
    strip = np.concatenate(row, axis=1)
    rel = os.path.join("images", f"target_{i:03d}.png")
    os.makedirs(os.path.join(out_dir, "images"), exist_ok=True)
    save_png(os.path.join(out_dir, rel), strip)
    return rel


def _local_of(renderer):
    """A local renderer of the same model (albedo under ambient white is the plain albedo)."""
    return MoMoRenderer(renderer.model)


def box_plots(results, out_dir):
    try:        # optional: Blender's Python has no matplotlib (the report then has no plots)
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    names = metric_names(results)
    fig, axes = plt.subplots(1, len(names), figsize=(3.2 * len(names), 3.4))
    for ax, m in zip(axes, names):
        a = [r["metrics_prt"][m] for r in results]
        b = [r["metrics_local"][m] for r in results]
        ax.boxplot([a, b])
        ax.set_xticks([1, 2], ["PRT", "local"])
        ax.set_title(m, fontsize=9)
    return _save_figure(plt, fig, out_dir, "boxplots.png")


def _save_figure(plt, fig, out_dir, name):
    """Write a matplotlib figure as out_dir/images/NAME (atomically); its path relative to out_dir."""
    fig.tight_layout()
    rel = os.path.join("images", name)
    os.makedirs(os.path.join(out_dir, "images"), exist_ok=True)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    with atomic_path(os.path.join(out_dir, rel)) as tmp:
        with open(tmp, "wb") as f:
            f.write(buf.getvalue())
    return rel


def calibration_plot(results, out_dir):
    """Coverage per target: PRT vs local, raw and calibrated (matplotlib; None without it)."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(7.5, 3.2), sharey=True)
    for ax, setting in zip(axes, ("raw", "calibrated")):
        data = [[r["calibration"][m][setting]["coverage"] for r in results] for m in ("prt", "local")]
        ax.boxplot(data)
        ax.set_xticks([1, 2], ["PRT", "local"])
        ax.axhline(0.954, color="grey", linestyle="--", linewidth=1)
        ax.set_title(f"2σ coverage, {setting}", fontsize=9)
        ax.set_ylim(0, 1.02)
    return _save_figure(plt, fig, out_dir, "calibration.png")


def write_report(setup, results, summary, settings, wall_seconds, out_dir, title="Quantitative experiment"):
    """metrics.csv, summary.json, with samples calibration.csv, the images and report.md/.html of
    the quantitative experiment in ``out_dir``; returns the path of report.md."""
    rows = [{"target": r["index"], "method": method, **r[f"metrics_{method}"]}
            for r in results for method in ("prt", "local")]
    with atomic_path(os.path.join(out_dir, "metrics.csv")) as tmp:
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=["target", "method", *metric_names(results)])
            w.writeheader()
            w.writerows(rows)
    doc = {"settings": settings, "wall_seconds": wall_seconds, "summary": summary,
           "targets": [{"index": r["index"], "difference_face": r["difference_face"],
                        "difference_light": r["difference_light"], "seconds": r["seconds"]} for r in results]}
    strict_json.write(os.path.join(out_dir, "summary.json"), doc, indent=2)
    images = [target_images(setup, r, out_dir) for r in results]
    plots = box_plots(results, out_dir)
    calibration = summarize_calibration(results)
    cal_plot = None
    if calibration:
        doc["calibration"] = calibration
        doc["calibration_per_target"] = [{"index": r["index"], **r["calibration"]} for r in results]
        strict_json.write(os.path.join(out_dir, "summary.json"), doc, indent=2)
        _write_calibration_csv(results, out_dir)
        cal_plot = calibration_plot(results, out_dir)
    md = [f"# {title}", "", f"{len(results)} targets, {settings['iterations']} iterations, "
          f"{settings['candidates']} candidate faces and lights, wall time {wall_seconds:.0f} s.", "",
          *_results_table(results, summary), "", "```", tutorial_printout(summary), "```", ""]
    if plots:
        md += [f"![box plots]({plots})", ""]
    if calibration:
        md += _calibration_section(calibration, settings, cal_plot)
    md += ["Per target: target · PRT fit · PRT albedo · PRT |difference|×4 · local fit · local albedo · "
           "local |difference|×4", ""]
    for r, img in zip(results, images):
        md += [f"**Target {r['index']}** (face difference {r['difference_face']:.3f}, light difference "
               f"{r['difference_light']:.3f})", "", f"![target {r['index']}]({img})", ""]
    text = "\n".join(md)
    atomic_write_text(os.path.join(out_dir, "report.md"), text)
    atomic_write_text(os.path.join(out_dir, "report.html"), html_page(text, title))
    return os.path.join(out_dir, "report.md")


def _results_table(results, summary) -> list:
    """The report's table: per metric the means and variances, the test's p-value, the tutorial's."""
    md = ["| metric | PRT mean | PRT var | local mean | local var | Wilcoxon p (test) | tutorial PRT / local / p |",
          "|---|---|---|---|---|---|---|"]
    for m in metric_names(results):
        s = summary[m]
        t = TUTORIAL.get(m)
        tut = f"{t[0]} / {t[1]} / {t[2]}" if t else "—"
        md.append(f"| {m} | {s['prt_mean']:.4f} | {s['prt_var']:.4f} | {s['local_mean']:.4f} | {s['local_var']:.4f} "
                  f"| {format_p(s['p_value'])} ({s['test']}) | {tut} |")
    return md


def _write_calibration_csv(results, out_dir):
    with atomic_path(os.path.join(out_dir, "calibration.csv")) as tmp:
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["target", "method", "setting", "coverage", "rank_correlation", "median_std",
                        "median_error"])
            for r in results:
                for method in ("prt", "local"):
                    for setting in ("raw", "calibrated"):
                        c = r["calibration"][method][setting]
                        w.writerow([r["index"], method, setting, c["coverage"], c["rank_correlation"],
                                    c["median_std"], c["median_error"]])


def _calibration_section(calibration, settings, cal_plot) -> list:
    md = ["## Posterior calibration", "",
          f"{settings['samples']} posterior samples per fit (every {settings['sample_every']}th after "
          f"{settings['sample_burn_in']} burn-in iterations). Coverage: share of vertex coordinates whose true "
          "value lies within 2σ of the posterior mean (nominal 0.954), in the placed frame (each sample turned "
          "by its own pose, centred: the face as it lies over the photo, less its position); ρ: Spearman "
          "correlation of per-vertex std and true error. Raw: the independent-pixel likelihood; calibrated: "
          "the default effective pixels. Each fit's own files: `targets/target_NNN/{prt,local}/"
          "uncertainty.png`, `.json`.", "", "| method | setting | coverage | ρ | median std (mm) | median error (mm) |",
          "|---|---|---|---|---|---|"]
    for key, c in calibration.items():
        method, setting = key.split("/")
        md.append(f"| {'PRT' if method == 'prt' else 'local'} | {setting} | {c['coverage']:.3f} | "
                  f"{c['rank_correlation']:.2f} | {c['median_std']:.3f} | {c['median_error']:.2f} |")
    md.append("")
    if cal_plot:
        md += [f"![calibration]({cal_plot})", ""]
    return md


def html_page(md, title):
    """A small, dependency-free rendering of the report's markdown subset."""
    out, in_table, in_code = [f"<!doctype html><meta charset=utf-8><title>{html.escape(title)}</title>",
                              "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto}"
                              "td,th{border:1px solid #ccc;padding:3px 8px}table{border-collapse:collapse}"
                              "img{max-width:100%}</style>"], False, False
    for line in md.splitlines():
        if line.startswith("```"):
            out.append("</pre>" if in_code else "<pre>")
            in_code = not in_code
            continue
        if in_code:
            out.append(html.escape(line))
            continue
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            if set("".join(cells)) <= set("-"):
                continue
            if not in_table:
                out.append("<table>")
                in_table = True
            out.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>")
            continue
        if in_table:
            out.append("</table>")
            in_table = False
        if line.startswith("# "):
            out.append(f"<h1>{html.escape(line[2:])}</h1>")
        elif line.startswith("!["):
            alt, src = line[2:].split("](")
            out.append(f"<p><img alt='{html.escape(alt)}' src='{html.escape(src.rstrip(')'))}'></p>")
        elif line.startswith("**"):
            out.append(f"<p><b>{html.escape(line.strip('*').split('**')[0])}</b>{html.escape(line.split('**')[-1])}</p>")
        elif line:
            out.append(f"<p>{html.escape(line)}</p>")
    if in_table:
        out.append("</table>")
    return "\n".join(out) + "\n"
